"""Per-vertex principal curvatures, directions and curvature derivatives.

Method: the cubic-order fit of Goldfeather & Interrante, "A novel cubic-order algorithm
for approximating principal direction vectors" (ACM TOG 23(1), 2004), as restated in
``docs/algorithm.md`` section 2. At each vertex ``v`` with unit normal ``N`` and tangent
frame ``(X, Y)`` every neighbour ``p_i`` with normal ``n_i`` gives three equations for

    f(x, y) = A/2 x^2 + B x y + C/2 y^2 + D x^3 + E x^2 y + F x y^2 + G y^3:

``f(x_i, y_i) = z_i``, ``f_x(x_i, y_i) = -a_i / c_i`` and ``f_y(x_i, y_i) = -b_i / c_i``
with ``(x_i, y_i, z_i)`` and ``(a_i, b_i, c_i)`` the neighbour's position and normal in
the local frame. Local coordinates are divided by the mean neighbour distance ``s``
before the fit (otherwise height and slope equations are unbalanced; spec section 2)
and the coefficients scaled back: second-order terms by ``1/s``, cubic terms by ``1/s^2``.

Sign convention (spec section 2): with the normal pointing up, curvature is minus the
second derivative of height, so a crest has positive curvature across it: the principal
curvatures are the eigenvalues of ``-W``, ``W = [[A, B], [B, C]]``, and the derivatives
are ``e = dk/dT = -C(T, T, T)`` with ``C(t, t, t) = 6 (D t1^3 + E t1^2 t2 + F t1 t2^2 +
G t2^3)`` the derivative tensor (Rusinkiewicz 2004).

Vectorisation: vertices are grouped by neighbourhood size ``K``; inside a group the
``(n, 3K, 7)`` design matrices of a chunk of vertices are built at once, the normal
equations are the batched products ``R^T R`` and one ``np.linalg.solve`` on ``(n, 7, 7)``
solves them. The Python loops run over distinct neighbourhood sizes and memory chunks,
never over vertices.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.sparse import csr_matrix, identity

from planner.errors import InvalidInputError
from planner.types import BoolArray, Curvature, FloatArray, IndexArray, Mesh

__all__ = [
    "MeshTopology",
    "fitted_normals",
    "mesh_topology",
    "neighbourhoods",
    "principal_curvatures",
    "tangent_frames",
]

_LOG = logging.getLogger(__name__)

#: Vertices per chunk: consecutive vertices share cache lines (grid and TIN vertices
#: are numbered in raster or spatial order) and the temporaries stay near 1 MB.
_CHUNK_VERTICES = 8192
#: Neighbour normals are clamped to at least this cosine to the vertex normal (~84
#: degrees) before their slopes -a/c enter the fit.
_MIN_NORMAL_COS = 0.1
#: Raster rows per block of the finite-difference path.
_GRID_BLOCK_ROWS = 32
#: Tikhonov weight relative to the mean diagonal of the scaled normal equations: keeps
#: vertices with two neighbours (mesh corners, 6 equations for 7 unknowns) solvable.
_RIDGE = 1e-12


@dataclass(frozen=True, eq=False)
class MeshTopology:
    """Edges, face-edge incidence, boundary and one-ring of a mesh, in one bundle.

    The pieces are :class:`planner.types.Mesh`'s cached properties, so the curvature and
    feature stages share them with the rest of the planner instead of rebuilding them.

    Attributes
    ----------
    edges : ndarray of shape (E, 2), int64
        Unique undirected edges, each row sorted (``edges[:, 0] < edges[:, 1]``).
    face_edges : ndarray of shape (F, 3), int64
        Column k is the edge between corners k and (k + 1) % 3 of each face.
    edge_faces : ndarray of shape (E,), int64
        Number of faces using each edge (1 on the boundary, 2 inside).
    boundary : ndarray of shape (V,), bool
        Vertices on the outer boundary or on a hole.
    ring : scipy.sparse.csr_matrix of shape (V, V)
        One-ring adjacency; ``ring.indices[ring.indptr[v]:ring.indptr[v + 1]]`` are the
        neighbours of ``v``, sorted.
    """

    edges: IndexArray
    face_edges: IndexArray
    edge_faces: IndexArray
    boundary: BoolArray
    ring: csr_matrix


def mesh_topology(mesh: Mesh) -> MeshTopology:
    """Return the :class:`MeshTopology` of `mesh`, from the mesh's own cached topology.

    Raster meshes know their edges from the grid (no sort); the face-edge map is a
    binary search over them (:attr:`planner.types.Mesh.face_edges`).
    """
    return MeshTopology(
        edges=mesh.edges,
        face_edges=mesh.face_edges,
        edge_faces=mesh.edge_face_counts,
        boundary=mesh.boundary_vertices,
        ring=mesh.adjacency,
    )


def neighbourhoods(topology: MeshTopology, rings: int) -> csr_matrix:
    """Return the `rings`-ring neighbourhood of every vertex, a (V, V) CSR pattern.

    Row v lists the vertices within `rings` edges of v (v itself excluded), sorted.
    """
    if rings < 1:
        raise InvalidInputError(f"rings must be >= 1, got {rings}")
    one = topology.ring.astype(np.int32)
    reach = one.copy()
    n = one.shape[0]
    with_self = one + identity(n, dtype=np.int32, format="csr")
    for _ in range(rings - 1):  # a few sparse products, not a loop over vertices
        reach = (reach + identity(n, dtype=np.int32, format="csr")) @ with_self
    reach = reach.tocsr()
    reach.setdiag(0)
    reach.eliminate_zeros()
    reach.sort_indices()
    return csr_matrix(reach)  # no copy; typed for the stubs


def tangent_frames(normals: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Return orthonormal tangent axes ``(X, Y)``, each (V, 3), with ``X x Y = N``.

    ``X`` is east (or north, where the normal is within 25 degrees of east) projected
    onto the tangent plane. The choice commutes with mirroring z -> -z (X' = R X for
    N' = -R N, R = diag(1, 1, -1)), which keeps the inverted terrain's fit an exact
    mirror of the original's.
    """
    reference = np.zeros_like(normals)
    use_north = np.abs(normals[:, 0]) > 0.9
    reference[~use_north, 0] = 1.0
    reference[use_north, 1] = 1.0
    x_axis = reference - np.einsum("ij,ij->i", reference, normals)[:, None] * normals
    x_axis /= np.linalg.norm(x_axis, axis=1, keepdims=True)
    y_axis = np.cross(normals, x_axis)
    return x_axis, y_axis


def _padded_chunks(
    hood: csr_matrix, subset: IndexArray | None = None
) -> Iterator[tuple[IndexArray, IndexArray, IndexArray]]:
    """Yield ``(ids, nbr, degree)`` for chunks of `subset` (default: every vertex).

    ``nbr`` (n, K) lists each vertex's neighbours from `hood`, K the largest degree in
    the chunk; short rows are padded with the vertex itself (local offset 0, which
    every fit below ignores without a mask). Chunks hold consecutive vertices, which
    share cache lines: grid and TIN vertices are numbered in raster or spatial order.
    """
    subset = np.arange(hood.shape[0], dtype=np.int64) if subset is None else subset
    degree = np.diff(hood.indptr).astype(np.int64)
    last = max(len(hood.indices) - 1, 0)
    for lo in range(0, len(subset), _CHUNK_VERTICES):  # memory chunks, not vertices
        ids = subset[lo : lo + _CHUNK_VERTICES]
        slots = np.arange(int(degree[ids].max()))
        inside = slots < degree[ids, None]
        at = np.minimum(hood.indptr[ids, None] + slots, last)
        nbr = np.where(inside, hood.indices[at], ids[:, None]).astype(np.int64)
        yield ids, nbr, degree[ids]


def fitted_normals(mesh: Mesh, topology: MeshTopology | None = None) -> FloatArray:
    """Return unit up normals (V, 3) from a least-squares quadric fit over two rings.

    For meshes without raster normals. Area-weighted face normals are only first-order
    accurate on irregular triangulations, and the cubic fit inherits their error in its
    third-order terms (measured on a jittered Delaunay mesh: median e_max error 460 %
    with a one-ring fit, against 0.5 % with exact normals). Fitting
    ``z = a x + b y + c x^2/2 + d x y + e y^2/2`` to the heights of the two-ring in the
    frame of the area-weighted normal and tilting that normal by the fitted gradient
    ``(a, b)`` is exact for quadrics, so the error drops to second order.
    """
    topology = topology or mesh_topology(mesh)
    first = mesh.vertex_normals if mesh.normals is None else _area_normals(mesh)
    x_axis, y_axis = tangent_frames(first)
    frames = np.stack([x_axis, y_axis, first], axis=1)
    normals = np.empty_like(first)
    for ids, nbr, degree in _padded_chunks(neighbourhoods(topology, 2)):
        frame_t = np.ascontiguousarray(frames[ids].transpose(0, 2, 1))
        local = np.matmul(mesh.vertices[nbr] - mesh.vertices[ids][:, None, :], frame_t)
        scale = np.linalg.norm(local, axis=2).sum(axis=1) / np.maximum(degree, 1)
        scale = np.where(scale > 0, scale, 1.0)
        local /= scale[:, None, None]
        x, y, z = local[..., 0], local[..., 1], local[..., 2]
        xx, xy, yy = x * x, x * y, y * y
        design = np.stack([x, y, 0.5 * xx, xy, 0.5 * yy, xx * x, xx * y, x * yy, yy * y], axis=2)
        design_t = np.ascontiguousarray(design.transpose(0, 2, 1))
        lhs = np.matmul(design_t, design)
        lhs += (_RIDGE * np.trace(lhs, axis1=1, axis2=2) / 9.0 + 1e-300)[:, None, None] * np.eye(9)
        grad = np.linalg.solve(lhs, np.matmul(design_t, z[..., None]))[:, :2, 0]
        tilted = np.einsum("nk,nkd->nd", np.column_stack([-grad, np.ones(len(ids))]), frames[ids])
        normals[ids] = tilted / np.linalg.norm(tilted, axis=1, keepdims=True)
    return normals


def _area_normals(mesh: Mesh) -> FloatArray:
    """Area-weighted vertex normals (V, 3), ignoring any given ``mesh.normals``."""
    return Mesh(vertices=mesh.vertices, faces=mesh.faces).vertex_normals


def principal_curvatures(
    mesh: Mesh,
    *,
    rings: int = 1,
    method: Literal["auto", "fit", "grid"] = "auto",
    topology: MeshTopology | None = None,
) -> Curvature:
    """Estimate principal curvatures, directions and their derivatives at every vertex.

    Parameters
    ----------
    mesh : Mesh
        Any triangle mesh in local ENU metres (grid, TIN, with boundaries and holes).
        The fit uses ``mesh.normals`` when given (a raster's central-difference
        normals, nearly exact), otherwise :func:`fitted_normals`.
    rings : int, default 1
        Neighbourhood of the cubic fit: the vertices within this many edges.
    method : {"auto", "fit", "grid"}, default "auto"
        ``"fit"``: the cubic fit at every vertex. ``"grid"``: for meshes made from a
        raster (``mesh.vertex_cell`` set), central differences on the raster at every
        vertex with a complete 5 x 5 stencil and the fit at the others (raster border,
        around holes); ``rings`` then only applies to those. ``"auto"``: ``"grid"``
        when the mesh comes from a raster and ``rings == 1``, else ``"fit"``.
    topology : MeshTopology, optional
        Reuse a topology already built for `mesh`.

    Returns
    -------
    Curvature
        ``k_max_per_m >= k_min_per_m`` (1/m, crest positive), unit directions (V, 3) in
        local ENU and derivatives ``e_max_per_m2``, ``e_min_per_m2`` (1/m^2).

    Raises
    ------
    InvalidInputError
        If ``method="grid"`` is asked of a mesh without ``vertex_cell``.
    """
    if method not in ("auto", "fit", "grid"):
        raise InvalidInputError(f"method must be 'auto', 'fit' or 'grid', got {method!r}")
    from_raster = mesh.vertex_cell is not None and mesh.grid_shape is not None
    if method == "grid" and not from_raster:
        raise InvalidInputError("method='grid' needs a mesh built from a raster (vertex_cell)")
    n = mesh.n_vertices
    fields = np.zeros((n, 12))  # k_max, k_min, t_max (3), t_min (3), e_max, e_min, spare
    todo = np.arange(n, dtype=np.int64)
    normals = mesh.normals
    if method == "grid" or (method == "auto" and from_raster and rings == 1):
        grid_fields, done = _grid_fields(mesh)
        fields[done] = grid_fields
        todo = np.flatnonzero(~done)
    if normals is None:
        normals = fitted_normals(mesh, topology)
    if len(todo):
        topology = topology or mesh_topology(mesh)
        hood = topology.ring if rings == 1 else neighbourhoods(topology, rings)
        fields[todo] = _fit_fields(mesh.vertices, normals, hood, todo)
    return Curvature(
        k_max_per_m=fields[:, 0],
        k_min_per_m=fields[:, 1],
        t_max=fields[:, 2:5],
        t_min=fields[:, 5:8],
        e_max_per_m2=fields[:, 8],
        e_min_per_m2=fields[:, 9],
        normals=normals,
    )


def _fit_fields(
    points: FloatArray, normals: FloatArray, hood: csr_matrix, subset: IndexArray
) -> FloatArray:
    """Cubic fit at the vertices `subset` (m,); returns their (m, 12) curvature fields."""
    x_axis, y_axis = tangent_frames(normals[subset])
    frames = np.empty((len(normals), 3, 3))
    frames[subset] = np.stack([x_axis, y_axis, normals[subset]], axis=1)  # rows X, Y, N
    coeffs = np.zeros((len(normals), 7))
    scale = np.ones(len(normals))
    for ids, nbr, degree in _padded_chunks(hood, subset):
        coeffs[ids], scale[ids] = _fit_cubic(points, normals, frames[ids], ids, nbr, degree)
    return _from_coefficients(coeffs[subset], scale[subset], x_axis, y_axis)


def _grid_fields(mesh: Mesh) -> tuple[FloatArray, BoolArray]:
    """Curvature from central differences on the source raster (spec section 9).

    The raster is a parametric surface ``P(row, col)``: with ``P_u, P_v`` (columns,
    rows) and the second differences, the fundamental forms ``I`` and ``II`` give the
    principal curvatures as the eigenvalues of ``-I^-1 II`` (crest positive, normal
    up) exactly, also on curvilinear (geographic) grids. The derivatives are the
    central differences of the ``k_max`` and ``k_min`` rasters along the principal
    directions: ``e = grad_uv(k) . (du, dv)`` with ``T = du P_u + dv P_v``.

    Returns the (D, 12) fields of the vertices where the 5 x 5 stencil is complete
    and the (V,) mask of those D vertices.
    """
    if mesh.vertex_cell is None or mesh.grid_shape is None:
        raise InvalidInputError("grid curvature needs a mesh built from a raster")
    h, w = mesh.grid_shape
    # Positions as component planes with a 2-cell NaN border: a stencil that leaves
    # the raster or touches a hole turns NaN, which marks the vertex for the fit.
    grid = np.full((3, h * w), np.nan)
    grid[:, mesh.vertex_cell] = mesh.vertices.T
    padded = np.full((3, h + 4, w + 4), np.nan)
    padded[:, 2:-2, 2:-2] = grid.reshape(3, h, w)
    fields = np.empty((h, w, 12))
    for lo in range(0, h, _GRID_BLOCK_ROWS):  # row blocks keep temporaries in cache
        hi = min(h, lo + _GRID_BLOCK_ROWS)
        fields[lo:hi] = _grid_block(padded[:, lo : hi + 4]).transpose(1, 2, 0)
    fields_v = fields.reshape(h * w, 12)[mesh.vertex_cell]
    done = np.asarray(np.isfinite(fields_v).all(axis=1), dtype=np.bool_)
    return fields_v[done], done


def _grid_block(p: FloatArray) -> FloatArray:
    """Curvature fields (12, B, W) of the rows 2..B+1 of a (3, B + 4, W + 4) block."""
    centre = p[:, 1:-1, 1:-1]
    p_u = 0.5 * (p[:, 1:-1, 2:] - p[:, 1:-1, :-2])  # along columns, (3, B+2, W+2)
    p_v = 0.5 * (p[:, 2:, 1:-1] - p[:, :-2, 1:-1])  # along rows
    p_uu = p[:, 1:-1, 2:] - 2.0 * centre + p[:, 1:-1, :-2]
    p_vv = p[:, 2:, 1:-1] - 2.0 * centre + p[:, :-2, 1:-1]
    p_uv = 0.25 * (p[:, 2:, 2:] - p[:, 2:, :-2] - p[:, :-2, 2:] + p[:, :-2, :-2])
    normal = _cross(p_u, p_v)
    with np.errstate(invalid="ignore", divide="ignore"):
        normal /= np.sqrt(_dot(normal, normal)) * np.sign(normal[2])
        e_, f_, g_ = _dot(p_u, p_u), _dot(p_u, p_v), _dot(p_v, p_v)
        # -II: crest-positive second fundamental form.
        a, b, c = -_dot(p_uu, normal), -_dot(p_uv, normal), -_dot(p_vv, normal)
        det = e_ * g_ - f_ * f_
        mean = (a * g_ + c * e_ - 2.0 * b * f_) / (2.0 * det)
        gauss = (a * c - b * b) / det
        radius = np.sqrt(np.maximum(mean * mean - gauss, 0.0))
        k_max, k_min = mean + radius, mean - radius
        # Eigenvector (du, dv) of (-II) v = k I v for k_max: either row of -II - k I
        # gives one; take the larger. At umbilics both vanish: any direction, P_u.
        off = b - k_max * f_
        r1_u, r1_v = -off, a - k_max * e_
        r2_u, r2_v = c - k_max * g_, -off
        use_r1 = r1_u * r1_u + r1_v * r1_v >= r2_u * r2_u + r2_v * r2_v
        du, dv = np.where(use_r1, r1_u, r2_u), np.where(use_r1, r1_v, r2_v)
        umbilic = du * du + dv * dv == 0
        du, dv = np.where(umbilic, 1.0, du), np.where(umbilic, 0.0, dv)
        length = np.sqrt(du * du * e_ + 2.0 * du * dv * f_ + dv * dv * g_)  # |T| in metres
        du, dv = du / length, dv / length
        t_max = du * p_u + dv * p_v
        t_min = _cross(normal, t_max)
        # (du, dv) of T_min: solve I (du, dv) = (T.P_u, T.P_v).
        tu, tv = _dot(t_min, p_u), _dot(t_min, p_v)
        du_min, dv_min = (g_ * tu - f_ * tv) / det, (e_ * tv - f_ * tu) / det
    out = np.empty((12, p.shape[1] - 4, p.shape[2] - 4))
    inner = (slice(1, -1), slice(1, -1))
    out[0], out[1] = k_max[inner], k_min[inner]
    out[2:5], out[5:8] = t_max[(slice(None), *inner)], t_min[(slice(None), *inner)]
    # Derivatives: central differences of the k rasters along (du, dv).
    for row, k, uu, vv in ((8, k_max, du, dv), (9, k_min, du_min, dv_min)):
        out[row] = 0.5 * (
            (k[1:-1, 2:] - k[1:-1, :-2]) * uu[inner] + (k[2:, 1:-1] - k[:-2, 1:-1]) * vv[inner]
        )
    out[10:] = 0.0
    return out


def _dot(a: FloatArray, b: FloatArray) -> FloatArray:
    """Dot product of component-major vector fields (3, ...) -> (...)."""
    out: FloatArray = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    return out


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Cross product of component-major vector fields (3, ...) -> (3, ...)."""
    return np.stack(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


# The fit's three equation rows as monomials: for each of the 7 unknowns A..G,
# (coefficient, power of x, power of y) in f, f_x and f_y.
_ROW_MONOMIALS = (
    ((0.5, 2, 0), (1.0, 1, 1), (0.5, 0, 2), (1.0, 3, 0), (1.0, 2, 1), (1.0, 1, 2), (1.0, 0, 3)),
    ((1.0, 1, 0), (1.0, 0, 1), (0.0, 0, 0), (3.0, 2, 0), (2.0, 1, 1), (1.0, 0, 2), (0.0, 0, 0)),
    ((0.0, 0, 0), (1.0, 1, 0), (1.0, 0, 1), (0.0, 0, 0), (1.0, 2, 0), (2.0, 1, 1), (3.0, 0, 2)),
)


def _moment_tables() -> tuple[FloatArray, FloatArray]:
    """Express the normal equations through neighbour moments.

    Every entry of ``R^T R`` is a combination of the moments ``M[p, q] = sum_k x_k^p
    y_k^q`` (p, q <= 6) and every entry of ``R^T b`` one of ``Mr[row, p, q] = sum_k
    r_row,k x_k^p y_k^q`` (p, q <= 3) with ``r_row`` the right-hand sides ``z``,
    ``-a/c``, ``-b/c``. Returns the (49, 49) and (7, 48) matrices that map the
    flattened ``M`` and ``Mr`` to the flattened ``R^T R`` and to ``R^T b``.
    """
    to_lhs = np.zeros((49, 49))
    to_rhs = np.zeros((7, 48))
    for row, terms in enumerate(_ROW_MONOMIALS):
        for i, (ci, pi, qi) in enumerate(terms):
            to_rhs[i, row * 16 + pi * 4 + qi] += ci
            for j, (cj, pj, qj) in enumerate(terms):
                to_lhs[i * 7 + j, (pi + pj) * 7 + (qi + qj)] += ci * cj
    return to_lhs, to_rhs


_TO_LHS, _TO_RHS = _moment_tables()


def _fit_cubic(
    points: FloatArray,
    normals: FloatArray,
    frames: FloatArray,
    ids: IndexArray,
    nbr: IndexArray,
    degree: IndexArray,
) -> tuple[FloatArray, FloatArray]:
    """Fit the scaled cubic at vertices `ids` (n,) with neighbours `nbr` (n, K).

    `frames` (n, 3, 3) holds the rows ``X, Y, N`` of each vertex. Rows of `nbr` with
    fewer than K neighbours (`degree`, (n,)) are padded with the vertex itself: at local
    (0, 0, 0) every moment below vanishes, so the padding needs no mask.

    Returns the scaled coefficients (n, 7) ``A..G`` and the scale ``s`` (n,), metres.
    The normal equations are accumulated as neighbour moments (``_moment_tables``) by
    two batched matrix products with K as the inner dimension, ~8x faster than
    forming the (n, 3K, 7) design matrices.
    """
    n, k = nbr.shape
    frame_t = np.ascontiguousarray(frames.transpose(0, 2, 1))
    local = np.matmul(points[nbr] - points[ids][:, None, :], frame_t)  # (n, K, 3) metres
    scale = np.linalg.norm(local, axis=2).sum(axis=1) / np.maximum(degree, 1)
    scale = np.where(scale > 0, scale, 1.0)
    local /= scale[:, None, None]
    x, y, z = (np.ascontiguousarray(local[..., i]) for i in range(3))
    normal_local = np.matmul(normals[nbr], frame_t)  # (n, K, 3): a, b, c
    # Normals within ~6 degrees of the tangent plane would give unbounded slopes; a
    # height field has none, and clamping keeps the rows unweighted (one moment set).
    c = np.maximum(normal_local[..., 2], _MIN_NORMAL_COS)
    powers = np.empty((2, 7, n, k))  # x^p and y^q, p, q = 0..6, power-major (contiguous)
    powers[:, 0] = 1.0
    for p in range(1, 7):  # seven powers
        np.multiply(powers[0, p - 1], x, out=powers[0, p])
        np.multiply(powers[1, p - 1], y, out=powers[1, p])
    x_pow = powers[0].transpose(1, 0, 2)  # (n, p, K)
    y_pow = powers[1].transpose(1, 2, 0)  # (n, K, q)
    moments = np.matmul(x_pow, y_pow).reshape(n, 49)  # M[p, q]
    sides = np.stack([z, -normal_local[..., 0] / c, -normal_local[..., 1] / c], axis=1)
    weighted = (sides[:, :, None, :] * x_pow[:, None, :4, :]).reshape(n, 12, k)
    side_moments = np.matmul(weighted, y_pow[..., :4]).reshape(n, 48)  # Mr[row, p, q]
    normal_matrix = (moments @ _TO_LHS.T).reshape(n, 7, 7)
    normal_rhs = side_moments @ _TO_RHS.T
    ridge = _RIDGE * np.trace(normal_matrix, axis1=1, axis2=2) / 7.0 + 1e-300
    normal_matrix += ridge[:, None, None] * np.eye(7)
    solved = np.linalg.solve(normal_matrix, normal_rhs[..., None])[..., 0]
    return solved, scale


def _from_coefficients(
    coeffs: FloatArray,
    scale: FloatArray,
    x_axis: FloatArray,
    y_axis: FloatArray,
) -> FloatArray:
    """Turn scaled fit coefficients (m, 7) into the (m, 12) curvature fields.

    Columns: k_max, k_min, t_max (3), t_min (3), e_max, e_min, two zeros.
    """
    second = coeffs[:, :3] / scale[:, None]  # A, B, C in 1/m
    cubic = coeffs[:, 3:] / (scale * scale)[:, None]  # D, E, F, G in 1/m^2
    # Shape operator in the crest-positive convention: -W.
    a, b, c = -second[:, 0], -second[:, 1], -second[:, 2]
    mean = 0.5 * (a + c)
    half_diff = 0.5 * (a - c)
    radius = np.hypot(half_diff, b)
    theta = 0.5 * np.arctan2(b, half_diff)  # eigenvector of -W for k_max
    t1, t2 = np.cos(theta), np.sin(theta)
    d, e, f, g = cubic.T

    def derivative(u: FloatArray, v: FloatArray) -> FloatArray:
        # e = -C(t, t, t) = -6 (D u^3 + E u^2 v + F u v^2 + G v^3)
        out: FloatArray = -6.0 * (((d * u + e * v) * u + f * v * v) * u + g * v * v * v)
        return out

    fields = np.zeros((len(coeffs), 12))
    fields[:, 0], fields[:, 1] = mean + radius, mean - radius
    fields[:, 2:5] = t1[:, None] * x_axis + t2[:, None] * y_axis
    fields[:, 5:8] = -t2[:, None] * x_axis + t1[:, None] * y_axis
    fields[:, 8], fields[:, 9] = derivative(t1, t2), derivative(-t2, t1)
    return fields
