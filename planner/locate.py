"""Where plan-view points lie on a terrain mesh, and what the surface holds there.

A terrain mesh is a height field: every point (x, y) of its footprint lies in exactly
one face seen from above. :class:`SurfaceLocator` finds that face for many points at
once (a k-d tree of face centroids, then exact barycentric tests on the nearest
candidates) and interpolates vertex fields there. Build one per mesh and reuse it.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from planner.types import BoolArray, FloatArray, IndexArray, Mesh

_NEXT = np.array([1, 2, 0])
"""Each corner's opposite edge: the edge functions rolled by one."""

_INSIDE_TOLERANCE = -1e-9
"""Barycentric weights this far below 0 still count as inside (points on an edge)."""

COLUMNWISE_POINTS = 5_000
"""Point-in-face tests of at least this many points go a candidate column at a time."""

PARALLEL_QUERY_POINTS = 20_000
"""k-d tree queries of at least this many points run on every core."""


def query_workers(n_points: int) -> int:
    """Return the ``workers`` of a k-d tree query of `n_points`: -1 (all cores) or 1.

    A query's answers do not depend on its threads. Big batches (every line point of a
    tile, every unreached vertex) go about twice as fast on two cores; small ones run
    in one, where starting threads would cost more than it saves.
    """
    return -1 if n_points >= PARALLEL_QUERY_POINTS else 1


class SurfaceLocator:
    """Point location and interpolation on one mesh, in plan view.

    Parameters
    ----------
    mesh : Mesh
        Faces counter-clockwise seen from +z (as every planner mesh is).
    candidates : int, default 32
        Most face centroids tested per point. Points are first tested against their 4
        nearest centroids (enough on grids), the rest against `candidates`. A point that
        no candidate holds is reported as off the mesh (outside, or in a hole); on TINs
        with long slivers raise it.
    """

    def __init__(self, mesh: Mesh, *, candidates: int = 32) -> None:
        self.mesh = mesh
        self._k = max(1, min(candidates, len(mesh.faces)))
        corners = mesh.vertices[mesh.faces][:, :, :2]  # (F, 3, 2)
        self._tree = cKDTree(corners.mean(axis=1))
        # Edge functions of each face: point p is inside when all three are >= 0.
        self._a = corners
        self._edge = np.roll(corners, -1, axis=1) - corners  # (F, 3, 2)
        twice_area = self._edge[:, 0, 0] * (-self._edge[:, 2, 1]) - self._edge[:, 0, 1] * (
            -self._edge[:, 2, 0]
        )
        self._twice_area = np.where(np.abs(twice_area) > 0, twice_area, np.inf)

    def locate(
        self, xy_m: FloatArray, *, near: IndexArray | None = None
    ) -> tuple[IndexArray, FloatArray]:
        """Return the face holding each point and its barycentric coordinates.

        Parameters
        ----------
        xy_m : ndarray of shape (N, 2), float64
            Plan positions, local ENU metres.
        near : ndarray of shape (N,), int64, optional
            A face at or next to each point (-1: none known), e.g. where the point was
            before a small move: that face and the three across its edges are tested
            first, and only the points none of them holds go to the search. A point on
            an edge may then get the other face holding it.

        Returns
        -------
        faces : ndarray of shape (N,), int64
            Face index, or -1 where the point is off the mesh.
        barycentric : ndarray of shape (N, 3), float64
            Weights of the face's corners (NaN where off the mesh).
        """
        xy = np.atleast_2d(np.asarray(xy_m, dtype=np.float64))
        if near is not None:
            hint = np.asarray(near, dtype=np.int64).reshape(-1)
            if hint.shape != (len(xy),):
                raise ValueError(f"near needs one face per point ({len(xy)}), got {hint.shape}")
            around = self.face_neighbours[np.maximum(hint, 0)]
            cand = np.where(hint[:, None] >= 0, np.column_stack([hint, around]), -1)
            faces, weights = self._test(xy, cand)
            miss = np.flatnonzero(faces < 0)
            if len(miss):
                faces[miss], weights[miss] = self.locate(xy[miss])
            return faces, weights
        faces, weights = self._locate(xy, min(4, self._k))
        miss = np.flatnonzero(faces < 0)
        if len(miss) and self._k > 4:
            faces[miss], weights[miss] = self._locate(xy[miss], self._k)
        return faces, weights

    def _locate(self, xy: FloatArray, k: int) -> tuple[IndexArray, FloatArray]:
        _, cand = self._tree.query(xy, k=k, workers=query_workers(len(xy)))
        return self._test(xy, np.asarray(cand, dtype=np.int64).reshape(len(xy), k))

    def _test(self, xy: FloatArray, cand: IndexArray) -> tuple[IndexArray, FloatArray]:
        """Return the first of each point's candidate faces (N, k) that holds it (-1: none).

        Many points (at least :data:`COLUMNWISE_POINTS`) are tested a candidate column at
        a time, each on the points no earlier one holds: most points lie in one of their
        first candidates, so the (N, k, 3) edge functions of every candidate are never
        formed (half the time for every line point of a full tile). Fewer points are
        tested against all their candidates in one step, where the steps would cost more
        than they save. The arithmetic of each test is the same either way, and so are
        the faces and weights.
        """
        if len(xy) < COLUMNWISE_POINTS:
            return self._first_holding(xy, cand)
        faces = np.full(len(xy), -1, dtype=np.int64)
        weights = np.full((len(xy), 3), np.nan)
        todo = np.arange(len(xy))
        for column in range(cand.shape[1]):
            if not todo.size:
                break
            face, found = self._first_holding(xy[todo], cand[todo, column : column + 1])
            inside = face >= 0
            faces[todo[inside]] = face[inside]
            weights[todo[inside]] = found[inside]
            todo = todo[~inside]
        return faces, weights

    def _first_holding(self, xy: FloatArray, cand: IndexArray) -> tuple[IndexArray, FloatArray]:
        """:meth:`_test` of all candidates (N, k) at once."""
        valid = cand >= 0
        cand = np.maximum(cand, 0)
        # (N, k, 3) signed edge functions; the barycentric weight of corner j is the
        # edge function of the edge opposite j, divided by twice the face area.
        a = self._a[cand]  # (N, k, 3, 2)
        e = self._edge[cand]
        rel = xy[:, None, None, :] - a
        cross = e[..., 0] * rel[..., 1] - e[..., 1] * rel[..., 0]  # (N, k, 3)
        bary = cross[..., _NEXT] / self._twice_area[cand][..., None]
        inside: BoolArray = np.asarray((bary >= _INSIDE_TOLERANCE).all(axis=2)) & valid
        hit = np.any(inside, axis=1)
        first = np.argmax(inside, axis=1)
        rows = np.arange(len(xy))
        faces = np.where(hit, cand[rows, first], -1)
        weights = np.clip(bary[rows, first], 0.0, None)
        weights /= weights.sum(axis=1, keepdims=True)
        weights[~hit] = np.nan
        return faces.astype(np.int64), weights

    def interpolate(self, values: FloatArray, xy_m: FloatArray) -> FloatArray:
        """Return `values` (V,) interpolated at plan points `xy_m` (N, 2); NaN off the mesh."""
        return self.interpolate_at(values, *self.locate(xy_m))

    def interpolate_at(self, values: FloatArray, faces: IndexArray, bary: FloatArray) -> FloatArray:
        """Return `values` (V,) at points already located (:meth:`locate`'s output); NaN off."""
        out = np.full(len(faces), np.nan)
        on = faces >= 0
        out[on] = np.einsum("ij,ij->i", bary[on], values[self.mesh.faces[faces[on]]])
        return out

    @cached_property
    def face_neighbours(self) -> IndexArray:
        """Faces across each face edge j (corner j to j+1), (F, 3) int64, -1 for none."""
        return face_neighbours(self.mesh.faces, self.mesh.n_vertices)


def face_neighbours(faces: IndexArray, n_vertices: int) -> IndexArray:
    """Return the face across each face edge, ndarray of shape (F, 3), int64 (-1: none).

    Edge j of face f runs from corner j to corner j + 1. Faces sharing an edge in
    opposite directions (a consistently oriented manifold) are neighbours; an edge with
    more than two faces pairs the first two found.
    """
    n_faces = len(faces)
    a = faces.ravel()
    b = faces[:, [1, 2, 0]].ravel()
    key = np.minimum(a, b) * np.int64(n_vertices) + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    same = sorted_key[1:] == sorted_key[:-1]
    left, right = order[:-1][same], order[1:][same]
    out = np.full(3 * n_faces, -1, dtype=np.int64)
    out[left] = right // 3
    out[right] = left // 3
    return out.reshape(n_faces, 3)
