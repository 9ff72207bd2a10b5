"""Smooth gradients of scalar vertex fields for the steepest-descent planner.

The paper (Page et al. 2006, eq. 9) takes the force inside a triangle from a quadratic
fitted over the triangle and its three edge-neighbours: six vertices, six coefficients.
A piecewise-constant per-face gradient would make the descent path jagged (spec
section 6); the quadratic's gradient varies linearly inside the face and nearly
continuously across its edges.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import InvalidInputError
from planner.types import FloatArray, IndexArray, Mesh

__all__ = ["FaceQuadratics", "face_neighbour_vertices", "fit_face_quadratics"]

# Weight of the curvature penalty that keeps the fit defined where fewer than six
# points exist (boundary faces); complete stencils get a million times less, only to
# stay solvable when their six points lie on a conic.
_RIDGE = 1e-6


@dataclass(frozen=True, eq=False)
class FaceQuadratics:
    """A quadratic ``f(x, y)`` per face in the face's own tangent frame.

    ``f = c0 + c1 x + c2 y + c3 x^2 / 2 + c4 x y + c5 y^2 / 2`` with ``(x, y)`` the
    position relative to the face centroid along ``axes``, divided by ``scale_m``.

    Attributes
    ----------
    origin_m : ndarray of shape (F, 3), float64
        Face centroids, local ENU metres.
    axes : ndarray of shape (F, 2, 3), float64
        Orthonormal in-plane directions (first along the face's first edge).
    scale_m : ndarray of shape (F,), float64
        Mean edge length of each face, metres: the unit of ``(x, y)``.
    coefficients : ndarray of shape (F, 6), float64
        ``c0 .. c5`` in field units.
    """

    origin_m: FloatArray
    axes: FloatArray
    scale_m: FloatArray
    coefficients: FloatArray

    def value(self, faces: Any, points_m: Any) -> FloatArray:
        """Return the fitted field at points, ndarray of shape (P,), field units.

        Parameters
        ----------
        faces : array_like of shape (P,), int
            Face holding each point.
        points_m : array_like of shape (P, 3), float
            Points in (or near) those faces, local ENU metres.
        """
        f, x, y = self._local(faces, points_m)
        c = self.coefficients[f]
        return np.asarray(
            c[:, 0]
            + c[:, 1] * x
            + c[:, 2] * y
            + 0.5 * c[:, 3] * x * x
            + c[:, 4] * x * y
            + 0.5 * c[:, 5] * y * y,
            dtype=np.float64,
        )

    def gradient(self, faces: Any, points_m: Any) -> FloatArray:
        """Return the surface gradient of the fitted field, ndarray of shape (P, 3).

        Parameters
        ----------
        faces : array_like of shape (P,), int
            Face holding each point.
        points_m : array_like of shape (P, 3), float
            Points in (or near) those faces, local ENU metres.

        Returns
        -------
        ndarray of shape (P, 3), float64
            Field units per metre, in the plane of each face (local ENU frame). The
            descent force is its negative.
        """
        f, x, y = self._local(faces, points_m)
        c = self.coefficients[f]
        gx = (c[:, 1] + c[:, 3] * x + c[:, 4] * y) / self.scale_m[f]
        gy = (c[:, 2] + c[:, 4] * x + c[:, 5] * y) / self.scale_m[f]
        axes = self.axes[f]
        return np.asarray(gx[:, None] * axes[:, 0] + gy[:, None] * axes[:, 1], dtype=np.float64)

    def _local(self, faces: Any, points_m: Any) -> tuple[IndexArray, FloatArray, FloatArray]:
        f = np.asarray(faces, dtype=np.int64).reshape(-1)
        p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        if len(f) != len(p):
            raise InvalidInputError(f"need one face per point, got {len(f)} and {len(p)}")
        if f.size and not (f.min() >= 0 and f.max() < len(self.scale_m)):
            raise InvalidInputError("faces must index the fitted mesh")
        d = p - self.origin_m[f]
        axes = self.axes[f]
        s = self.scale_m[f]
        x = np.einsum("pd,pd->p", d, axes[:, 0]) / s
        y = np.einsum("pd,pd->p", d, axes[:, 1]) / s
        return f, x, y


def face_neighbour_vertices(mesh: Mesh) -> IndexArray:
    """Return each face's three corners and the far corner across each of its edges.

    Returns
    -------
    ndarray of shape (F, 6), int64
        Columns 0-2: ``faces``; column 3 + j: the corner opposite edge (j, j + 1) in the
        other face on that edge, or -1 on a boundary (or the first of several faces on
        a non-manifold edge).
    """
    faces = mesh.faces
    n_faces = len(faces)
    a = faces.ravel()
    b = faces[:, [1, 2, 0]].ravel()
    opposite = faces[:, [2, 0, 1]].ravel()  # corner facing half-edge (j, j + 1)
    key = np.minimum(a, b) * mesh.n_vertices + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    same = np.flatnonzero(sorted_key[1:] == sorted_key[:-1])  # pairs (order[i], order[i+1])
    across = np.full(3 * n_faces, -1, dtype=np.int64)
    first, second = order[same], order[same + 1]
    across[first] = opposite[second]
    across[second] = opposite[first]
    return np.column_stack([faces, across.reshape(n_faces, 3)])


def fit_face_quadratics(mesh: Mesh, values: Any) -> FaceQuadratics:
    """Fit the paper's local quadratic (eq. 9) of a vertex field on every face.

    Parameters
    ----------
    mesh : Mesh
    values : array_like of shape (V,), float
        The field at the vertices (e.g. the potential U); must be finite.

    Returns
    -------
    FaceQuadratics
        Interpolates the six stencil values where a face has three edge-neighbours;
        on boundary faces the least-curvature quadratic through the available points.
        Reproduces any quadratic field of the plane exactly (up to round-off).

    Raises
    ------
    InvalidInputError
        If `values` has the wrong length or is not finite.
    """
    u = np.asarray(values, dtype=np.float64).reshape(-1)
    if u.shape != (mesh.n_vertices,):
        raise InvalidInputError(f"values must have shape ({mesh.n_vertices},), got {u.shape}")
    if not np.isfinite(u).all():
        raise InvalidInputError("values must be finite (clamp np.inf before fitting)")
    stencil = face_neighbour_vertices(mesh)  # (F, 6)
    present = stencil >= 0
    corner = mesh.vertices[mesh.faces]  # (F, 3, 3)
    origin = corner.mean(axis=1)
    edge = corner[:, 1] - corner[:, 0]
    normal = mesh.face_normals
    e1 = edge / np.maximum(np.linalg.norm(edge, axis=1, keepdims=True), 1e-300)
    e2 = np.cross(normal, e1)
    axes = np.stack([e1, e2], axis=1)
    scale = np.linalg.norm(corner[:, [1, 2, 0]] - corner, axis=2).mean(axis=1)
    scale = np.where(scale > 0, scale, 1.0)
    d = mesh.vertices[np.where(present, stencil, 0)] - origin[:, None, :]  # (F, 6, 3)
    x = np.einsum("fkd,fd->fk", d, e1) / scale[:, None]
    y = np.einsum("fkd,fd->fk", d, e2) / scale[:, None]
    design = np.stack([np.ones_like(x), x, y, 0.5 * x * x, x * y, 0.5 * y * y], axis=2)
    weight = present.astype(np.float64)
    target = np.where(present, u[np.where(present, stencil, 0)], 0.0)
    # Weighted ridge normal equations, (F, 6, 6): exact interpolation as _RIDGE -> 0.
    normal_eq = np.einsum("fk,fki,fkj->fij", weight, design, design)
    ridge = np.where(present.all(axis=1), _RIDGE * 1e-6, _RIDGE)
    normal_eq[:, [3, 4, 5], [3, 4, 5]] += ridge[:, None]
    rhs = np.einsum("fk,fki,fk->fi", weight, design, target)
    coefficients = np.linalg.solve(normal_eq, rhs[..., None])[..., 0]
    return FaceQuadratics(origin_m=origin, axes=axes, scale_m=scale, coefficients=coefficients)
