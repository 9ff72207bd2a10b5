"""Ridge and valley lines of a terrain mesh (paper III-C; Ohtake, Belyaev & Seidel 2004).

A ridge is a line where the maximal curvature ``k_max`` has a maximum along its own
direction ``T_max`` and dominates: ``e_max = 0``, ``de_max/dT_max < 0``,
``k_max > |k_min|`` (``docs/algorithm.md`` section 3; crest-positive sign convention of
section 2). A valley is a ridge of the mirrored terrain z -> -z, so both come from the
one function :func:`ridge_lines`, fed with :meth:`planner.types.Curvature.inverted` for
valleys.

On the mesh (each step vectorised over edges, faces or graph nodes):

1. flag interior vertices with ``k_max > |k_min|``;
2. on every edge with both ends flagged, orient ``T_max`` of the far end like the near
   one (negating its ``e_max`` for this edge only), and mark a crossing where
   ``e_max`` changes sign (0 counts as positive) and the sign says "maximum"; the point
   is the linear zero of ``e_max`` on the edge;
3. join the two crossings of a triangle by a segment (three: each to the centroid),
   chain the segments into polylines with a graph search, and bridge fragment ends
   that lie within one edge and point at each other;
4. keep the polylines whose strength (integral of ``k_max``) reaches the threshold of
   :class:`planner.params.FeatureParams`; the mesh vertices nearest to them become the
   sources of the distance fields.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from planner.curvature import MeshTopology, mesh_topology, principal_curvatures
from planner.locate import query_workers
from planner.mesh import _smooth_tin, block_mean, build_mesh
from planner.params import FeatureParams, MeshParams
from planner.scale import select_feature_scale
from planner.types import (
    BoolArray,
    Curvature,
    FeatureLines,
    FloatArray,
    IndexArray,
    Mesh,
    Terrain,
)

__all__ = [
    "LineSet",
    "analysis_mesh",
    "extract_features",
    "features_geojson",
    "interior_vertices",
    "invert_mesh",
    "ridge_lines",
    "salience_threshold",
]

Progress = Callable[[str, float], None]
_MIRROR = np.array([1.0, 1.0, -1.0])
#: |e_max| below this fraction of its 99th percentile is round-off: treated as 0.
_ROUNDOFF = 1e-6


def _no_progress(stage: str, fraction: float) -> None:
    """Ignore progress reports."""


@dataclass(frozen=True, eq=False)
class LineSet:
    """Polylines of one kind before or after the salience filter (internal result).

    Attributes
    ----------
    points_m : ndarray of shape (P, 3), float64
        Points in the frame of the mesh the lines were found on, metres.
    offsets : ndarray of shape (L + 1,), int64
        Line i is ``points_m[offsets[i]:offsets[i + 1]]``.
    strength : ndarray of shape (L,), float64
        Integral of ``k_max`` along each line (trapezoid rule), dimensionless.
    length_m : ndarray of shape (L,), float64
        3-D length of each line, metres.
    nearest_vertex : ndarray of shape (P,), int64
        For each point on an edge, the nearer end of that edge; -1 for centroid points.
    """

    points_m: FloatArray
    offsets: IndexArray
    strength: FloatArray
    length_m: FloatArray
    nearest_vertex: IndexArray

    @property
    def n_lines(self) -> int:
        """L."""
        return len(self.offsets) - 1

    def select(self, keep: BoolArray) -> LineSet:
        """Return the lines where `keep` ((L,) bool) is True."""
        sizes = np.diff(self.offsets)
        point_keep = np.repeat(keep, sizes)
        return LineSet(
            points_m=self.points_m[point_keep],
            offsets=np.r_[0, np.cumsum(sizes[keep])].astype(np.int64),
            strength=self.strength[keep],
            length_m=self.length_m[keep],
            nearest_vertex=self.nearest_vertex[point_keep],
        )

    def vertices(self) -> IndexArray:
        """Return the sorted unique mesh vertices nearest to the lines, (S,) int64."""
        near = self.nearest_vertex
        return np.unique(near[near >= 0]).astype(np.int64)


def invert_mesh(mesh: Mesh) -> Mesh:
    """Return the mirrored terrain z -> -z (heights, raw heights and normals).

    Faces keep their order: mirroring z does not change the plan view, so they stay
    counter-clockwise seen from +z, and the up normal ``(nx, ny, nz)`` becomes
    ``(-nx, -ny, nz)``.
    """
    normals = None if mesh.normals is None else mesh.normals * -_MIRROR
    return Mesh(
        vertices=mesh.vertices * _MIRROR,
        faces=mesh.faces,
        raw_z_m=None if mesh.raw_z_m is None else -mesh.raw_z_m,
        normals=normals,
        vertex_cell=mesh.vertex_cell,
        grid_shape=mesh.grid_shape,
        georef=mesh.georef,
    )


def _mean_edge_length_m(points_m: FloatArray, topology: MeshTopology) -> float:
    """``rho_e``: mean 3-D edge length, metres."""
    a, b = topology.edges.T
    return float(np.linalg.norm(points_m[b] - points_m[a], axis=1).mean())


SAMPLES_PER_SCALE = 3.0
"""Lines are found on a grid of at most ``sigma / 3`` spacing: after a Gaussian of width
``sigma`` the heights hold nothing finer (a wave at that spacing's Nyquist is damped to
``exp(-9 pi^2 / 2)``), and a central second difference of a wave of number ``1 / sigma``
is within 0.5 % of exact there (``sinc^2(1/6)``)."""


def salience_threshold(params: FeatureParams, scale_m: float) -> float:
    """Return the strength a line needs to be kept, ``k_ref * L_min`` (dimensionless).

    ``k_ref = min_height_m / sigma**2`` (1/m) is the crest curvature of a Gaussian ridge
    of that height and width; ``L_min = min_length_scales * sigma`` (m).
    """
    return float(params.min_height_m / scale_m**2 * params.min_length_scales * scale_m)


def analysis_mesh(terrain: Terrain | Mesh, scale_m: float) -> Mesh:
    """Return the surface the lines are found on: the terrain smoothed at `scale_m`.

    A raster is block-averaged to a spacing of at most ``scale_m / 3`` and smoothed by the
    remaining width on that grid, so the cost follows the feature scale, not the cell
    count (Big Tujunga, 643 x 1197 cells of 30 m at its 642 m scale, is analysed on
    91 x 171 blocks of 7 cells). A TIN is smoothed on itself by heat diffusion of its raw
    heights.
    """
    if isinstance(terrain, Mesh):
        return _smooth_tin(terrain, scale_m)  # diffuses the raw heights, not the mesh's z
    dy_m, dx_m = terrain.spacing_m
    cell_m = float(np.sqrt(dx_m * dy_m))
    block = max(1, int(scale_m / (SAMPLES_PER_SCALE * cell_m)))
    coarse = block_mean(terrain, block)
    # a b x b block mean is a kernel of variance (b^2 - 1) / 12 cells^2: smooth the rest
    residual = np.sqrt(max(scale_m**2 - (block * block - 1) / 12.0 * cell_m**2, 0.0))
    return build_mesh(coarse, MeshParams(smooth_m=residual))


def interior_vertices(
    mesh: Mesh, topology: MeshTopology, band_m: float, *, min_hole_m: float = 0.0
) -> BoolArray:
    """Return (V,) bool: vertices at least `band_m` (plan distance) from the mesh boundary.

    The boundary is the tile border and every no-data hole; within a band of the
    smoothing scale the kernel sees past the edge, so lines there stray (issue 11 reported
    up to 165 m off the crest on an analytic ridge field before this band existed). Holes
    whose plan extent is under `min_hole_m` (a TIN's dropped slivers, a few missing
    cells) barely change a surface smoothed at a larger scale, and get no band.
    """
    boundary = topology.boundary
    if band_m <= 0 or not boundary.any():
        return np.ones(mesh.n_vertices, dtype=bool)
    xy = mesh.vertices[:, :2]
    edges = topology.edges
    loop_edges = edges[boundary[edges[:, 0]] & boundary[edges[:, 1]]]
    n = mesh.n_vertices
    graph = coo_matrix(
        (np.ones(len(loop_edges)), (loop_edges[:, 0], loop_edges[:, 1])), shape=(n, n)
    )
    _, label = connected_components(graph, directed=False)
    ids = np.flatnonzero(boundary)
    lab = label[ids]
    # plan extent of each boundary loop: the diagonal of its bounding box
    lo = np.full((label.max() + 1, 2), np.inf)
    hi = np.full((label.max() + 1, 2), -np.inf)
    np.minimum.at(lo, lab, xy[ids])
    np.maximum.at(hi, lab, xy[ids])
    extent = np.hypot(*(hi - lo).T)
    edge = ids[extent[lab] >= min_hole_m]
    if not len(edge):
        return np.ones(n, dtype=bool)
    distance, _ = cKDTree(xy[edge]).query(
        xy, distance_upper_bound=band_m, workers=query_workers(len(xy))
    )
    return np.asarray(~np.isfinite(distance), dtype=bool)


def extract_features(
    terrain: Terrain | Mesh,
    params: FeatureParams | None = None,
    *,
    progress: Progress | None = None,
) -> FeatureLines:
    """Find the salient ridge and valley lines of a terrain at its feature scale.

    Parameters
    ----------
    terrain : Terrain or Mesh
        A raster tile (the lines are found on its own grid, whatever mesh the plan
        uses, so a full grid and its TIN share them), or a TIN in local ENU metres. Pass
        a raster as the Terrain, not as a mesh made from it: a mesh is smoothed by heat
        diffusion over its vertices, which takes minutes at a million of them.
    params : FeatureParams, optional
        Feature scale, salience threshold and fragment joining; defaults to
        ``FeatureParams()`` (the scale chosen from the terrain).
    progress : callable(stage: str, fraction: float), optional
        Called with a stage name and the fraction done (0..1) of the whole extraction.

    Returns
    -------
    FeatureLines
        Ridges first, then valleys; points in local ENU metres; ``scale_m`` the feature
        scale used.
    """
    params = params or FeatureParams()
    report = progress or _no_progress
    report("scale", 0.0)
    if params.feature_scale_m is not None:
        scale_m, selected = params.feature_scale_m, False
    else:
        scale_m, selected = select_feature_scale(terrain).scale_m, True
    report("smoothing", 0.05)
    if params.presmoothed:
        mesh = terrain if isinstance(terrain, Mesh) else build_mesh(terrain, MeshParams(smooth_m=0))
    else:
        mesh = analysis_mesh(terrain, scale_m)
    report("topology", 0.1)
    topology = mesh_topology(mesh)
    rho_e = _mean_edge_length_m(mesh.vertices, topology)
    report("curvature", 0.2)
    curvature = principal_curvatures(mesh, rings=params.rings, topology=topology)
    threshold = salience_threshold(params, scale_m)
    allowed = interior_vertices(mesh, topology, params.border_scales * scale_m, min_hole_m=scale_m)
    report("ridges", 0.6)
    ridges = ridge_lines(mesh.vertices, curvature, topology, params, rho_e=rho_e, allowed=allowed)
    ridges = ridges.select(ridges.strength >= threshold)
    report("valleys", 0.8)
    valleys = ridge_lines(
        mesh.vertices * _MIRROR,
        curvature.inverted(),
        topology,
        params,
        rho_e=rho_e,
        allowed=allowed,
    )
    valleys = valleys.select(valleys.strength >= threshold)
    report("done", 1.0)
    return FeatureLines(
        points_m=np.concatenate([ridges.points_m, valleys.points_m * _MIRROR]),
        offsets=np.r_[ridges.offsets, ridges.offsets[-1] + valleys.offsets[1:]],
        kind=np.array(["ridge"] * ridges.n_lines + ["valley"] * valleys.n_lines, dtype="<U6"),
        strength=np.r_[ridges.strength, valleys.strength],
        length_m=np.r_[ridges.length_m, valleys.length_m],
        ridge_vertices=ridges.vertices(),
        valley_vertices=valleys.vertices(),
        scale_m=scale_m,
        scale_selected=selected,
        threshold=threshold,
    )


def ridge_lines(
    points_m: FloatArray,
    curvature: Curvature,
    topology: MeshTopology,
    params: FeatureParams | None = None,
    *,
    rho_e: float | None = None,
    allowed: BoolArray | None = None,
) -> LineSet:
    """Return every ridge line of a surface, unfiltered (valleys: pass the mirror image).

    Parameters
    ----------
    points_m : ndarray of shape (V, 3), float64
        Vertex positions, metres (mirrored in z for valleys).
    curvature : Curvature
        Of the same surface (:meth:`Curvature.inverted` for valleys).
    topology : MeshTopology
        Of the mesh (:func:`planner.curvature.mesh_topology`).
    params : FeatureParams, optional
        Only the joining parameters are used here.
    rho_e : float, optional
        Mean edge length in metres, if already known.
    allowed : ndarray of shape (V,), bool, optional
        Where lines may run: crossings whose nearer edge end is not allowed are
        dropped, and lines split there (e.g. :func:`interior_vertices`).

    Returns
    -------
    LineSet
        All polylines with their strength; filter with :func:`salience_threshold`.
    """
    params = params or FeatureParams()
    nodes = _edge_crossings(points_m, curvature, topology)
    pos, k, near, seg = _face_segments(topology, nodes)
    if allowed is not None and len(seg):
        node_ok = np.where(near >= 0, allowed[np.maximum(near, 0)], True)
        seg = seg[node_ok[seg].all(axis=1)]
    rho_e = rho_e or _mean_edge_length_m(points_m, topology)
    seg = _contract_zero_segments(pos, seg, 1e-9 * rho_e)
    bridges = _join_ends(
        pos,
        seg,
        params.join_distance_edges * rho_e,
        math.cos(math.radians(params.join_angle_deg)),
    )
    return _chain(pos, k, near, np.concatenate([seg, bridges]))


@dataclass(frozen=True)
class _Crossings:
    """Zero crossings of ``e_max`` on edges.

    ``edge`` (C,) edge ids, ``point`` (C, 3) metres, ``k`` (C,) interpolated ``k_max``
    in 1/m, ``near`` (C,) the nearer end vertex of each edge and ``on_vertex`` (C,) the
    vertex a crossing sits exactly on (-1 if inside the edge).
    """

    edge: IndexArray
    point: FloatArray
    k: FloatArray
    near: IndexArray
    on_vertex: IndexArray


def _edge_crossings(points_m: FloatArray, c: Curvature, topology: MeshTopology) -> _Crossings:
    """Step 1 and 2: flag vertices and find the maxima crossings on edges."""
    flagged = ~topology.boundary & (c.k_max_per_m > np.abs(c.k_min_per_m))
    edges = topology.edges
    candidate = np.flatnonzero(flagged[edges[:, 0]] & flagged[edges[:, 1]])
    i, j = edges[candidate, 0], edges[candidate, 1]
    t_i = c.t_max[i]
    # Round-off guard: on a crest through vertices (symmetric terrain, a TIN whose
    # vertices sit on the crest) e_max is 0 up to 1e-15..1e-9 relative noise (round-off,
    # the fit's Tikhonov term), whose random signs would fragment the line. Values below
    # 1e-6 of the typical size are 0: that moves a crossing by at most ~1e-6 edge.
    e_all = c.e_max_per_m2
    tiny = _ROUNDOFF * float(np.percentile(np.abs(e_all), 99)) if len(e_all) else 0.0
    e_max = np.where(np.abs(e_all) <= tiny, 0.0, e_all)
    # Orient T_max(j) like T_max(i) for this edge only; e_max is odd in T.
    same_way = np.einsum("ij,ij->i", t_i, c.t_max[j]) >= 0
    e_i = e_max[i]
    e_j = np.where(same_way, e_max[j], -e_max[j])
    step = points_m[j] - points_m[i]
    ahead_i = np.einsum("ij,ij->i", step, t_i)  # along T_max(i), i -> j
    ahead_j = -np.einsum("ij,ij->i", step, c.t_max[j])  # along T_max(j), j -> i
    zero_i, zero_j = e_i == 0, e_j == 0
    # Both ends non-zero: a sign change where k_max rises from i towards j (maximum).
    general = ~zero_i & ~zero_j & ((e_i > 0) != (e_j > 0)) & (e_i * ahead_i > 0)
    # One end exactly on the line (e = 0): the crossing is that vertex when k_max rises
    # towards it from the other end, a test that does not depend on how T_max is
    # oriented. The spec's "0 counts as positive" gives one crossing per such edge
    # but on one side only, chosen by the arbitrary orientation, which broke lines on
    # TINs whose vertices sit on a crest; every crossing at a vertex becomes one node
    # (``_face_segments``), so there is still one point per vertex, never a pair.
    at_i = zero_i & ~zero_j & (e_max[j] * ahead_j > 0)
    at_j = zero_j & ~zero_i & (e_i * ahead_i > 0)
    hit = general | at_i | at_j
    i, j, e_i, e_j, step = i[hit], j[hit], e_i[hit], e_j[hit], step[hit]
    w = np.abs(e_i) / (np.abs(e_i) + np.abs(e_j))  # 0 at_i, 1 at_j
    point = points_m[i] + w[:, None] * step
    k = c.k_max_per_m[i] + w * (c.k_max_per_m[j] - c.k_max_per_m[i])
    on_vertex = np.where(w == 0, i, np.where(w == 1, j, -1))
    return _Crossings(candidate[hit], point, k, np.where(w <= 0.5, i, j), on_vertex)


def _face_segments(
    topology: MeshTopology, crossings: _Crossings
) -> tuple[FloatArray, FloatArray, IndexArray, IndexArray]:
    """Step 3a: segments inside triangles between crossing nodes.

    Returns node positions (N, 3), node curvature (N,), node nearest vertex (N,) (-1 for
    centroids) and segments (S, 2) of node ids. Crossing c is node c; a triangle with
    three crossings adds three copies of its centroid, one per spoke, so every node
    has degree <= 2 and a branch leaves three fragment ends for the joining step.
    """
    n_edges = len(topology.edges)
    # Crossings exactly on one vertex are one node: the first crossing at that vertex.
    n_cross = len(crossings.edge)
    node_id = np.arange(n_cross, dtype=np.int64)
    at = np.flatnonzero(crossings.on_vertex >= 0)
    if len(at):
        _, first, back = np.unique(crossings.on_vertex[at], return_index=True, return_inverse=True)
        node_id[at] = at[first][back]
    node_of_edge = np.full(n_edges, -1, dtype=np.int64)
    node_of_edge[crossings.edge] = node_id
    per_face = np.sort(node_of_edge[topology.face_edges], axis=1)  # (F, 3), -1 first
    # Two edges of a face crossed at their common vertex are one crossing.
    per_face[:, 1:][per_face[:, 1:] == per_face[:, :-1]] = -1
    per_face = np.sort(per_face, axis=1)
    count = (per_face >= 0).sum(axis=1)
    two = per_face[count == 2]
    two = np.sort(two, axis=1)[:, 1:]  # drop the -1
    three = per_face[count == 3]
    centre = crossings.point[three].mean(axis=1)  # (F3, 3)
    centre_k = crossings.k[three].mean(axis=1)
    copies = n_cross + np.arange(3 * len(three)).reshape(-1, 3)
    spokes = np.stack([three.ravel(), copies.ravel()], axis=1)
    pos = np.concatenate([crossings.point, np.repeat(centre, 3, axis=0)])
    k = np.concatenate([crossings.k, np.repeat(centre_k, 3)])
    near = np.concatenate([crossings.near, np.full(3 * len(three), -1, dtype=np.int64)])
    segments = np.concatenate([two, spokes]).astype(np.int64)
    segments = segments[segments[:, 0] != segments[:, 1]]  # two crossings at one vertex
    return pos, k, near, segments


def _contract_zero_segments(pos: FloatArray, segments: IndexArray, tol_m: float) -> IndexArray:
    """Merge the nodes of segments shorter than `tol_m` and drop those segments.

    Where a line runs through a vertex (``e_max = 0`` there), every edge from that
    vertex to a negative neighbour has its crossing at the vertex, and the triangles
    between those edges give zero-length segments. Their nodes are one point: merged
    (connected components of the zero-length segments), the fan becomes one node of
    degree <= 2. Returns the remaining segments (S', 2) in representative node ids;
    any node still above degree 2 keeps its first two segments.
    """
    length = np.linalg.norm(pos[segments[:, 1]] - pos[segments[:, 0]], axis=1)
    zero = length <= tol_m
    if zero.any():
        n = len(pos)
        pairs = segments[zero]
        graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        _, label = connected_components(graph, directed=False)
        representative = np.full(label.max() + 1, n, dtype=np.int64)
        np.minimum.at(representative, label, np.arange(n))
        segments = representative[label][segments[~zero]]
        segments = segments[segments[:, 0] != segments[:, 1]]
    # Two triangles can give the same segment (both sides of an edge along the line).
    if len(segments):
        ordered = np.sort(segments, axis=1)
        key = np.unique(ordered[:, 0] * len(pos) + ordered[:, 1])  # 1-D: fast
        segments = np.column_stack([key // len(pos), key % len(pos)]).astype(np.int64)
    # Guard the chaining's degree <= 2 invariant: drop a node's third and later segments.
    ends = segments.ravel()
    order = np.argsort(ends, kind="stable")
    rank = np.empty(len(ends), dtype=np.int64)
    sorted_ends = ends[order]
    starts = np.r_[0, np.flatnonzero(sorted_ends[1:] != sorted_ends[:-1]) + 1]
    rank[order] = np.arange(len(ends)) - np.repeat(starts, np.diff(np.r_[starts, len(ends)]))
    keep = (rank.reshape(-1, 2) < 2).all(axis=1)
    return segments[keep]


def _degree(n_nodes: int, segments: IndexArray) -> IndexArray:
    return np.bincount(segments.ravel(), minlength=n_nodes).astype(np.int64)


def _join_ends(
    pos: FloatArray, segments: IndexArray, max_gap_m: float, min_cos: float
) -> IndexArray:
    """Step 3b: bridge fragment ends within `max_gap_m` whose directions agree.

    An end is a node of degree 1; its outward direction points from its neighbour to
    it. Two ends join when their outward directions are opposed within the angle and
    the gap between them runs along both (within the angle too); each end takes its
    nearest such partner when the choice is mutual. Returns bridges (B, 2).
    """
    degree = _degree(len(pos), segments)
    ends = np.flatnonzero(degree == 1)
    if len(ends) < 2 or max_gap_m <= 0:
        return np.zeros((0, 2), dtype=np.int64)
    other = np.zeros(len(pos), dtype=np.int64)  # the one neighbour of each end
    other[segments[:, 0]] = segments[:, 1]
    other[segments[:, 1]] = segments[:, 0]
    out = pos[ends] - pos[other[ends]]
    out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)
    pairs = cKDTree(pos[ends]).query_pairs(max_gap_m, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    a, b = pairs[:, 0], pairs[:, 1]
    gap = pos[ends[b]] - pos[ends[a]]
    dist = np.linalg.norm(gap, axis=1)
    unit = gap / np.maximum(dist, 1e-300)[:, None]
    opposed = -np.einsum("ij,ij->i", out[a], out[b]) >= min_cos
    tiny = dist <= 1e-9 * max_gap_m  # coincident ends (a branch point): direction only
    along = tiny | (
        (np.einsum("ij,ij->i", unit, out[a]) >= min_cos)
        & (-np.einsum("ij,ij->i", unit, out[b]) >= min_cos)
    )
    ok = opposed & along
    a, b = a[ok], b[ok]
    # Score: gap first, then straightness (coincident branch ends tie on the gap).
    score = dist[ok] / max_gap_m - np.einsum("ij,ij->i", out[a], -out[b]) * 1e-3
    both = np.r_[a, b]
    partner = np.r_[b, a]
    order = np.lexsort((np.r_[score, score], both))
    first = np.ones(len(order), dtype=bool)
    first[1:] = both[order][1:] != both[order][:-1]
    best = np.full(len(ends), -1, dtype=np.int64)
    best[both[order][first]] = partner[order][first]
    mutual = best[a] == b
    mutual &= best[b] == a
    return np.stack([ends[a[mutual]], ends[b[mutual]]], axis=1).astype(np.int64)


def _chain(pos: FloatArray, k: FloatArray, near: IndexArray, segments: IndexArray) -> LineSet:
    """Step 3c: order the nodes of every path or cycle of the segment graph into lines.

    Every node has degree <= 2, so each connected component is a path or a cycle. A
    cycle is cut at its smallest node (one incident segment removed) and closed again
    by repeating that node. Breadth-first distances from a virtual source attached to
    each component's start give the order of the nodes along every line at once.
    """
    n = len(pos)
    degree = _degree(n, segments)
    if len(segments) == 0:
        return _empty_lines()
    graph = coo_matrix((np.ones(len(segments)), (segments[:, 0], segments[:, 1])), shape=(n, n))
    n_comp, label = connected_components(graph, directed=False)
    used = degree > 0
    nodes_per = np.bincount(label[used], minlength=n_comp)
    segs_per = np.bincount(label[segments[:, 0]], minlength=n_comp)
    cycle = (segs_per == nodes_per) & (nodes_per > 0)
    # Start: the smallest end of a path, the smallest node of a cycle.
    start = np.full(n_comp, n, dtype=np.int64)
    is_start_candidate = used & ((degree == 1) | cycle[label])
    np.minimum.at(start, label[is_start_candidate], np.flatnonzero(is_start_candidate))
    has_line = start < n
    # Cut each cycle at its start: drop the first segment that touches the start node.
    seg_label = label[segments[:, 0]]
    touches = cycle[seg_label] & (
        (segments[:, 0] == start[seg_label]) | (segments[:, 1] == start[seg_label])
    )
    cut_rows = np.flatnonzero(touches)
    _, first_cut = np.unique(seg_label[cut_rows], return_index=True)
    keep_seg = np.ones(len(segments), dtype=bool)
    keep_seg[cut_rows[first_cut]] = False
    kept = segments[keep_seg]
    source = n
    starts = start[has_line]
    rows = np.r_[kept[:, 0], kept[:, 1], np.full(len(starts), source)]
    cols = np.r_[kept[:, 1], kept[:, 0], starts]
    walk = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n + 1, n + 1)).tocsr()
    depth = dijkstra(walk, directed=True, indices=np.array([source]), unweighted=True)[0, :n]
    on_line = np.isfinite(depth) & used
    node_ids = np.flatnonzero(on_line)
    node_ids = node_ids[np.lexsort((depth[node_ids], label[node_ids]))]
    # Close the cycles: repeat the start node after the last one.
    line_label = label[node_ids]
    boundaries = np.flatnonzero(np.r_[line_label[1:] != line_label[:-1], True])
    closing = cycle[line_label[boundaries]]
    insert_at = boundaries[closing] + 1
    closing_node = start[line_label[boundaries[closing]]]
    node_ids = np.insert(node_ids, insert_at, closing_node)
    line_label = label[node_ids]
    change = np.flatnonzero(line_label[1:] != line_label[:-1]) + 1
    offsets = np.r_[0, change, len(node_ids)].astype(np.int64)
    points = pos[node_ids]
    # Trapezoid integrals along each line (segments that cross lines are masked out).
    step = np.linalg.norm(np.diff(points, axis=0), axis=1)
    same = line_label[1:] == line_label[:-1]
    step = np.where(same, step, 0.0)
    mid_k = 0.5 * (k[node_ids][1:] + k[node_ids][:-1])
    seg_line = np.cumsum(np.r_[0, ~same])[:-1] if len(same) else np.zeros(0, np.int64)
    n_lines = len(offsets) - 1
    length = np.bincount(seg_line, weights=step, minlength=n_lines).astype(np.float64)
    strength = np.bincount(seg_line, weights=step * mid_k, minlength=n_lines).astype(np.float64)
    lines = LineSet(points, offsets, strength, length, near[node_ids])
    return lines.select(np.diff(offsets) >= 2)


def _empty_lines() -> LineSet:
    return LineSet(
        points_m=np.zeros((0, 3)),
        offsets=np.zeros(1, dtype=np.int64),
        strength=np.zeros(0),
        length_m=np.zeros(0),
        nearest_vertex=np.zeros(0, dtype=np.int64),
    )


def features_geojson(
    features: FeatureLines,
    to_lonlat: Callable[[FloatArray, FloatArray], tuple[Any, Any]],
    *,
    decimals: int = 7,
) -> dict[str, Any]:
    """Return the lines as an RFC 7946 GeoJSON FeatureCollection (a JSON-ready dict).

    Parameters
    ----------
    features : FeatureLines
        Lines in local ENU metres.
    to_lonlat : callable(x_m, y_m) -> (lon_deg, lat_deg)
        Local ENU metres to WGS84 degrees, arrays in and out (e.g.
        ``LocalFrame.to_lonlat``).
    decimals : int, default 7
        Decimal places of the degrees (7: about 1 cm).

    Returns
    -------
    dict
        ``{"type": "FeatureCollection", "features": [...]}``; each feature is a
        LineString of ``[lon, lat]`` positions (RFC 7946 order; no altitude, because
        the heights are not above the WGS84 ellipsoid) with properties ``kind``
        (``"ridge"`` or ``"valley"``), ``strength`` (dimensionless) and ``length_m``.
        Strict JSON: a number that is not finite is None.
    """
    lon, lat = to_lonlat(features.points_m[:, 0], features.points_m[:, 1])
    coords = np.round(np.column_stack([np.asarray(lon), np.asarray(lat)]), decimals)
    # strict JSON: a position a projection could not take (inf) is None; checked once for
    # the whole array, since walking every number in Python took seconds on a full tile
    odd = np.flatnonzero(~np.isfinite(coords).all(axis=1))
    out: list[dict[str, Any]] = []
    for i, (lo, hi) in enumerate(zip(features.offsets[:-1], features.offsets[1:], strict=True)):
        # One feature per line: building the JSON objects is inherently per line.
        positions = coords[lo:hi].tolist()
        if len(odd) and np.any((odd >= lo) & (odd < hi)):
            positions = [[v if math.isfinite(v) else None for v in p] for p in positions]
        out.append(
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": positions},
                "properties": {
                    "kind": str(features.kind[i]),
                    "strength": _finite(round(float(features.strength[i]), 6)),
                    "length_m": _finite(round(float(features.length_m[i]), 3)),
                },
            }
        )
    return {"type": "FeatureCollection", "features": out}


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None
