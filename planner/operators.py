"""Discrete differential operators on triangle meshes (scipy.sparse).

Conventions follow Crane et al., "Digital Geometry Processing with Discrete Exterior
Calculus" (SIGGRAPH course 2013): the cotan Laplacian ``L`` is positive semi-definite
(``L @ 1 == 0``) and the lumped mass ``M`` holds one third of the area of the faces
around each vertex, so ``M^-1 L`` approximates ``-Delta``.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix, diags

from planner.types import FloatArray, IndexArray


def corner_cotangents(vertices: FloatArray, faces: IndexArray) -> FloatArray:
    """Return the cotangent of each face's interior angle at each of its corners.

    Parameters
    ----------
    vertices : ndarray of shape (V, 3) or (V, 2), float64
        Positions, metres.
    faces : ndarray of shape (F, 3), int64

    Returns
    -------
    ndarray of shape (F, 3), float64
        Column k is the cotangent at corner ``faces[:, k]``, the angle facing the edge
        between the other two corners. Degenerate faces give 0 rather than inf, so they
        drop out of the operators instead of poisoning them.
    """
    p = vertices[faces]  # (F, 3, D)
    cot = np.empty((len(faces), 3))
    for k in range(3):  # three corners: vectorised over faces
        u = p[:, (k + 1) % 3] - p[:, k]
        v = p[:, (k + 2) % 3] - p[:, k]
        dot = np.einsum("ij,ij->i", u, v)
        if p.shape[2] == 2:
            cross = np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
        else:
            cross = np.linalg.norm(np.cross(u, v), axis=1)
        cot[:, k] = np.divide(
            dot, cross, out=np.zeros_like(dot), where=cross > 1e-12 * (dot**2 + 1)
        )
    return cot


def cotan_laplacian(vertices: FloatArray, faces: IndexArray) -> csr_matrix:
    """Return the cotan Laplacian, a (V, V) symmetric positive semi-definite CSR matrix.

    ``L[i, j] = -(cot a_ij + cot b_ij) / 2`` for an edge (i, j) with opposite angles
    ``a_ij, b_ij``; the diagonal makes each row sum to zero. Dimensionless.
    """
    n = len(vertices)
    cot = corner_cotangents(vertices, faces)
    # corner k faces edge (k+1, k+2)
    i = np.concatenate([faces[:, (k + 1) % 3] for k in range(3)])
    j = np.concatenate([faces[:, (k + 2) % 3] for k in range(3)])
    w = 0.5 * np.concatenate([cot[:, k] for k in range(3)])
    half = coo_matrix((-w, (i, j)), shape=(n, n))
    off = (half + half.T).tocsr()
    diagonal = -np.asarray(off.sum(axis=1), dtype=np.float64).ravel()
    return csr_matrix(off + diags(diagonal))


def face_areas(vertices: FloatArray, faces: IndexArray) -> FloatArray:
    """Return triangle areas, ndarray of shape (F,), float64, square metres (2-D or 3-D)."""
    p = vertices[faces]
    u, v = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    if p.shape[2] == 2:
        return np.asarray(0.5 * np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]), dtype=np.float64)
    return np.asarray(0.5 * np.linalg.norm(np.cross(u, v), axis=1), dtype=np.float64)


def lumped_mass(vertices: FloatArray, faces: IndexArray) -> FloatArray:
    """Return the barycentric lumped mass, ndarray of shape (V,), float64, square metres.

    A third of each incident face's area; use ``scipy.sparse.diags(m)`` for the matrix.
    """
    third = np.repeat(face_areas(vertices, faces) / 3.0, 3)
    return np.bincount(faces.ravel(), weights=third, minlength=len(vertices)).astype(np.float64)
