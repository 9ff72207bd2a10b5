"""Least-cost paths over the surface that cannot be trapped (``docs/algorithm.md`` 7).

The surface becomes a graph whose arcs are short straight chords on the terrain: for a
raster mesh the 16-neighbour stencil (8 neighbours plus knight moves), whose shortest
paths are within about 1 % of surface geodesics (spec section 9, against 17 % for the
mesh's own edges); for a TIN its edges plus the diagonal across every convex pair of
faces. Vehicle limits are hard: arcs steeper than the slope limit, or touching a no-go
area, are not in the graph. Dijkstra's algorithm (scipy.sparse.csgraph, compiled) then
finds the least-cost path for any cost per metre, and :func:`relax_path` straightens
the graph's zigzag into a smooth curve without breaking the limits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.path import Path as PolygonPath
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order, dijkstra, minimum_spanning_tree

from planner.errors import NoPathError
from planner.locate import SurfaceLocator, face_neighbours
from planner.motion import GroundMotion
from planner.types import BoolArray, FloatArray, IndexArray, Mesh

# Half of the 16-neighbour stencil (row, col offsets); the other half is the reverse arcs.
_STENCIL = ((0, 1), (1, 0), (1, 1), (1, -1), (1, 2), (2, 1), (2, -1), (1, -2))

CHORD_CHUNK = 1 << 20
"""Chords measured or timed at once by :func:`surface_graph` and :func:`entry_pace`
(bounds their temporaries to ~100 MB each)."""


@dataclass(frozen=True, eq=False)
class SurfaceGraph:
    """Undirected chords over the surface, each listed once.

    Attributes
    ----------
    tails, heads : ndarray of shape (A,), int64
        Vertex indices of each chord's ends.
    length_m : ndarray of shape (A,), float64
        3-D chord length on the source terrain (``Mesh.raw_z_m``), metres.
    slope_deg : ndarray of shape (A,), float64
        Grade of the chord on the source terrain, degrees from horizontal.
    ground_slope_deg : ndarray of shape (A,), float64
        Steepest terrain the chord crosses: the largest slope of the source-terrain
        faces around its ends (and, for chords longer than one cell, around the
        vertices it passes), degrees. Every face a chord crosses is among them.
    """

    tails: IndexArray
    heads: IndexArray
    length_m: FloatArray
    slope_deg: FloatArray
    ground_slope_deg: FloatArray


def face_slopes_deg(mesh: Mesh) -> FloatArray:
    """Return the slope of each face of the source terrain (``raw_z_m``), (F,) degrees.

    Faces go :data:`CHORD_CHUNK` at a time: their corner coordinates all at once,
    (F, 3, 3) float64, are 2.3x the size of a full grid's chord arrays.
    """
    real = np.column_stack([mesh.vertices[:, :2], mesh.raw_z_m])
    faces = mesh.faces
    out = np.empty(len(faces))
    for lo in range(0, len(faces), CHORD_CHUNK):
        p = real[faces[lo : lo + CHORD_CHUNK]]
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        out[lo : lo + CHORD_CHUNK] = np.degrees(
            np.arctan2(np.hypot(n[:, 0], n[:, 1]), np.abs(n[:, 2]))
        )
    return out


def vertex_slopes_deg(mesh: Mesh, face_slope_deg: FloatArray) -> FloatArray:
    """Return the steepest face slope around each vertex, (V,) degrees."""
    out = np.zeros(mesh.n_vertices)
    for k in range(3):  # three corners, vectorised over faces
        np.maximum.at(out, mesh.faces[:, k], face_slope_deg)
    return out


def surface_graph(mesh: Mesh, face_slope_deg: FloatArray | None = None) -> SurfaceGraph:
    """Return the chord graph of `mesh` (16-neighbour stencil on full raster grids).

    `face_slope_deg` is :func:`face_slopes_deg` of the mesh when the caller has it.
    The chords' lengths and grades are computed :data:`CHORD_CHUNK` chords at a time: a
    full 1201 x 1201 grid has 11.5 M chords, and their temporaries all at once took
    about 2.9 GB on top of the tile (the peak of a full-grid plan).
    """
    pairs = _grid_pairs(mesh) if mesh.is_full_grid else _tin_pairs(mesh)
    tails, heads = pairs
    # the vehicle drives the real terrain: lengths and grades from the source heights
    real = np.column_stack([mesh.vertices[:, :2], mesh.raw_z_m])
    if face_slope_deg is None:
        face_slope_deg = face_slopes_deg(mesh)
    around = vertex_slopes_deg(mesh, face_slope_deg)
    vertex_of = _grid_vertex_of(mesh) if mesh.is_full_grid else None
    n = len(tails)
    length_m, slope_deg, ground_deg = np.empty(n), np.empty(n), np.empty(n)
    for lo in range(0, n, CHORD_CHUNK):
        sl = slice(lo, min(n, lo + CHORD_CHUNK))
        t, h = tails[sl], heads[sl]
        step = real[h] - real[t]
        plan = np.hypot(step[:, 0], step[:, 1])
        slope = np.arctan2(np.abs(step[:, 2]), plan)
        ground = np.maximum(around[t], around[h])
        if vertex_of is not None:
            # grade of each half-chord too: the chord is draped over the faces it crosses
            mid, via = _grid_midpoint_heights(mesh, t, h, vertex_of)
            ground = np.maximum(ground, np.maximum(around[via[:, 0]], around[via[:, 1]]))
            half = 0.5 * plan
            for m in (mid[:, 0], mid[:, 1]):
                slope = np.maximum(slope, np.arctan2(np.abs(m - mesh.raw_z_m[t]), half))
                slope = np.maximum(slope, np.arctan2(np.abs(mesh.raw_z_m[h] - m), half))
        length_m[sl] = np.linalg.norm(step, axis=1)
        slope_deg[sl] = np.degrees(slope)
        ground_deg[sl] = ground
    return SurfaceGraph(
        tails=tails,
        heads=heads,
        length_m=length_m,
        slope_deg=slope_deg,
        ground_slope_deg=ground_deg,
    )


def _grid_pairs(mesh: Mesh) -> tuple[IndexArray, IndexArray]:
    assert mesh.vertex_cell is not None
    assert mesh.grid_shape is not None
    h, w = mesh.grid_shape
    vertex_of = np.full((h + 2, w + 4), -1, dtype=np.int64)  # padded: no bounds checks
    rows, cols = mesh.vertex_cell // w, mesh.vertex_cell % w
    vertex_of[rows, cols + 2] = np.arange(mesh.n_vertices)
    tails, heads = [], []
    for dr, dc in _STENCIL:  # eight offsets: vectorised over all vertices
        target = vertex_of[rows + dr, cols + 2 + dc]
        ok = target >= 0
        # a chord longer than one cell must not jump over a hole: the cells it passes
        # through (the bounding box of the move) must all be on the mesh
        for rr in range(0, dr + 1):
            for cc in range(min(0, dc), max(0, dc) + 1):
                ok &= vertex_of[rows + rr, cols + 2 + cc] >= 0
        tails.append(np.flatnonzero(ok))
        heads.append(target[ok])
    return np.concatenate(tails), np.concatenate(heads)


def _grid_vertex_of(mesh: Mesh) -> IndexArray:
    """(H * W,) int64: the vertex at each raster cell of a full-grid mesh, -1 for none."""
    assert mesh.vertex_cell is not None
    assert mesh.grid_shape is not None
    h, w = mesh.grid_shape
    vertex_of = np.full(h * w, -1, dtype=np.int64)
    vertex_of[mesh.vertex_cell] = np.arange(mesh.n_vertices)
    return vertex_of


def _grid_midpoint_heights(
    mesh: Mesh, tails: IndexArray, heads: IndexArray, vertex_of: IndexArray | None = None
) -> tuple[FloatArray, IndexArray]:
    """Highest and lowest surface height a grid chord can have at its midpoint, (A, 2).

    Also returns, (A, 2) int64, the two vertices whose edge (or diagonal) holds the
    midpoint: with the chord's ends they are corners of every face the chord crosses.

    A chord between raster neighbours crosses faces: its midpoint lies on the quad's
    other diagonal (a diagonal move) or on the edge between the two cells it passes
    (a knight move). Both candidate heights are returned, so a grade test of the two
    half-chords is conservative whichever way the quad was split. `vertex_of` is
    :func:`_grid_vertex_of` of the mesh, for callers that go chunk by chunk.
    """
    assert mesh.vertex_cell is not None
    assert mesh.grid_shape is not None
    w = mesh.grid_shape[1]
    if vertex_of is None:
        vertex_of = _grid_vertex_of(mesh)
    z = mesh.raw_z_m
    ct, ch = mesh.vertex_cell[tails], mesh.vertex_cell[heads]
    r, c = ct // w, ct % w
    dr, dc = ch // w - r, ch % w - c  # stencil moves: dr >= 0
    # diagonal (1, +-1): the quad's other diagonal, cells (r, c+dc) and (r+1, c);
    # knight (1, +-2): the edge (r, c+dc/2)-(r+1, c+dc/2); knight (2, +-1): the edge
    # (r+1, c)-(r+1, c+dc); axis moves: the chord itself.
    ar = np.where(dr == 2, r + 1, r)
    ac = np.where(np.abs(dc) == 2, c + dc // 2, np.where(dr == 2, c, c + dc))
    br = np.where(dr == 0, r, r + 1)
    bc = np.where(np.abs(dc) == 2, c + dc // 2, np.where(dr == 2, c + dc, c))
    axis = (dr == 0) | (dc == 0)
    a = np.where(axis, ct, ar * w + ac)
    b = np.where(axis, ch, br * w + bc)
    va, vb = vertex_of[a], vertex_of[b]
    mid_other = 0.5 * (z[va] + z[vb])
    mid_chord = 0.5 * (z[tails] + z[heads])
    bounds = np.column_stack([np.maximum(mid_other, mid_chord), np.minimum(mid_other, mid_chord)])
    return bounds, np.column_stack([va, vb])


def _tin_pairs(mesh: Mesh) -> tuple[IndexArray, IndexArray]:
    edges = mesh.edges
    nbr = face_neighbours(mesh.faces, mesh.n_vertices)
    f, j = np.nonzero(nbr > np.arange(len(mesh.faces))[:, None])  # each shared edge once
    g = nbr[f, j]
    a, b = mesh.faces[f, j], mesh.faces[f, (j + 1) % 3]
    p = mesh.faces[f, (j + 2) % 3]  # far corner of f
    # far corner of g: the one that is neither a nor b
    gf = mesh.faces[g]
    q = np.where(
        (gf[:, 0] != a) & (gf[:, 0] != b),
        gf[:, 0],
        np.where((gf[:, 1] != a) & (gf[:, 1] != b), gf[:, 1], gf[:, 2]),
    )
    xy = mesh.vertices[:, :2]

    def side(o: IndexArray, u: IndexArray, v: IndexArray) -> FloatArray:
        d1, d2 = xy[u] - xy[o], xy[v] - xy[o]
        return np.asarray(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0], dtype=np.float64)

    # the diagonal p-q stays inside the two faces when the quad a-q-b-p is convex
    convex = (side(p, q, a) * side(p, q, b) < 0) & (side(a, b, p) * side(a, b, q) < 0)
    tails = np.concatenate([edges[:, 0], p[convex]])
    heads = np.concatenate([edges[:, 1], q[convex]])
    return tails, heads


def blocked_vertices(mesh: Mesh, polygons: tuple[FloatArray, ...]) -> BoolArray:
    """Return (V,) bool: vertices inside any no-go polygon (plan view)."""
    blocked = np.zeros(mesh.n_vertices, dtype=bool)
    for polygon in polygons:
        blocked |= PolygonPath(polygon).contains_points(mesh.vertices[:, :2])
    return blocked


def arc_allowed(
    mesh: Mesh, graph: SurfaceGraph, *, max_slope_deg: float, polygons: tuple[FloatArray, ...]
) -> BoolArray:
    """Return (A,) bool: chords on ground within the slope limit that touch no no-go polygon.

    A chord touches a polygon when an end lies inside it or the chord meets one of its
    edges (touching counts), so a strip narrower than a cell is not jumped.
    """
    ok = (graph.ground_slope_deg <= max_slope_deg) & (graph.slope_deg <= max_slope_deg)
    if polygons:
        blocked = blocked_vertices(mesh, polygons)
        ok &= ~blocked[graph.tails] & ~blocked[graph.heads]
        p, q = mesh.vertices[graph.tails, :2], mesh.vertices[graph.heads, :2]
        for polygon in polygons:
            ok &= ~segments_meet_polygon(p, q, polygon)
    return ok


def gentlest_slope_deg(
    graph: SurfaceGraph,
    n_vertices: int,
    usable: BoolArray,
    sources: IndexArray,
    targets: IndexArray,
) -> float | None:
    """Return the smallest slope limit at which a target can be reached from a source.

    The bottleneck (minimax) path: of all routes over the `usable` chords, the one whose
    steepest chord is the least steep; a chord is within a limit ``L`` when both its
    grade and the ground it crosses are (as :func:`arc_allowed` decides), so its weight
    is ``max(slope_deg, ground_slope_deg)``. The minimax path between two vertices runs
    along the minimum spanning tree, so one tree (Kruskal, in scipy) answers it.

    Parameters
    ----------
    graph : SurfaceGraph
    n_vertices : int
    usable : ndarray of shape (A,), bool
        Chords open whatever the slope (off the no-go areas).
    sources, targets : ndarray of int64
        The vertices a route may start from and end at (the endpoints' face corners).

    Returns
    -------
    float or None
        Degrees; None when no limit connects them (no-go areas or holes in the way).
    """
    weight = np.maximum(graph.slope_deg, graph.ground_slope_deg)
    keep = usable & np.isfinite(weight)
    kept_weight = weight[keep]
    # The tree depends only on the order of the weights: give it ranks 1..A (exact, and
    # never zero, which scipy's sparse graphs would drop), read the slope back by rank,
    # and hang the ends on two extra nodes by cheaper links, so any corner may be used.
    order = np.argsort(kept_weight, kind="stable")
    rank = np.empty(len(order), dtype=np.float64)
    rank[order] = np.arange(1, len(order) + 1, dtype=np.float64)
    s_node, t_node = n_vertices, n_vertices + 1
    tails = np.concatenate([graph.tails[keep], np.full(len(sources), s_node), targets])
    heads = np.concatenate([graph.heads[keep], sources, np.full(len(targets), t_node)])
    links = np.full(len(sources) + len(targets), 0.5)
    values = np.concatenate([rank, links])
    n = n_vertices + 2
    tree = minimum_spanning_tree(csr_matrix((values, (tails, heads)), shape=(n, n)))
    tree = (tree + tree.T).tocsr()
    _, pred = breadth_first_order(tree, s_node, directed=False, return_predecessors=True)
    if pred[t_node] < 0:
        return None
    path = [t_node]
    while path[-1] != s_node:
        path.append(int(pred[path[-1]]))
    route = np.asarray(path, dtype=np.int64)
    steps = np.asarray(tree[route[:-1], route[1:]]).ravel()
    inner = steps[steps >= 1.0]  # the chords, not the two links
    return float(kept_weight[order[int(inner.max()) - 1]]) if inner.size else 0.0


def tenth_at_least(value: float) -> float:
    """Return the smallest multiple of 0.1 that is not below `value` (as a float)."""
    limit = math.ceil(value * 10) / 10
    while limit < value:  # value * 10 rounded down in floating point
        limit = (round(limit * 10) + 1) / 10
    return limit


def segments_meet_polygon(p: FloatArray, q: FloatArray, polygon: FloatArray) -> BoolArray:
    """Return (N,) bool: which plan segments ``p[i] -> q[i]`` meet an edge of `polygon`.

    `p` and `q` are (N, 2) metres, `polygon` an (M, 2) ring (closed or not); touching
    counts as meeting. The segments near the polygon's box are sorted by their western
    end once; each edge then tests only those whose x-range can reach it (a
    ``searchsorted`` window, as wide as the longest segment), so the cost is about
    ``N log N + M x window`` and a long thin strip across a 1201 x 1201 grid takes
    seconds, not minutes.
    """
    ring = np.asarray(polygon, dtype=np.float64)[:, :2]
    lo_p, hi_p = np.minimum(p, q), np.maximum(p, q)
    near = np.all(hi_p >= ring.min(axis=0), axis=1) & np.all(lo_p <= ring.max(axis=0), axis=1)
    hit = np.zeros(len(p), dtype=bool)
    idx = np.flatnonzero(near)
    if len(idx) == 0:
        return hit
    idx = idx[np.argsort(lo_p[idx, 0], kind="stable")]
    sp, sq, slo, shi = p[idx], q[idx], lo_p[idx], hi_p[idx]
    west = slo[:, 0]
    reach = float((shi[:, 0] - slo[:, 0]).max())  # the widest segment's x extent
    met = np.zeros(len(idx), dtype=bool)

    def orient(o: FloatArray, u: FloatArray, v: FloatArray) -> FloatArray:
        return np.sign((u[..., 0] - o[..., 0]) * (v[..., 1] - o[..., 1])
                       - (u[..., 1] - o[..., 1]) * (v[..., 0] - o[..., 0]))  # fmt: skip

    for a, b in zip(ring, np.roll(ring, -1, axis=0), strict=True):
        if np.array_equal(a, b):
            continue  # the closing vertex of a closed ring
        e_lo, e_hi = np.minimum(a, b), np.maximum(a, b)
        # segments whose western end lies in [edge west - reach, edge east] may reach it
        window = slice(
            int(np.searchsorted(west, e_lo[0] - reach, side="left")),
            int(np.searchsorted(west, e_hi[0], side="right")),
        )
        w_lo, w_hi = slo[window], shi[window]
        boxes = np.all(w_hi >= e_lo, axis=1) & np.all(w_lo <= e_hi, axis=1)
        if not boxes.any():
            continue
        cand = np.flatnonzero(boxes) + window.start
        c_p, c_q = sp[cand], sq[cand]
        o1, o2 = orient(a, b, c_p), orient(a, b, c_q)
        o3, o4 = orient(c_p, c_q, a), orient(c_p, c_q, b)
        met[cand[(o1 * o2 <= 0) & (o3 * o4 <= 0)]] = True
    hit[idx] = met
    return hit


@dataclass(frozen=True, eq=False)
class GraphMatrix:
    """The chord graph's sparse structure, both directions, built once per mesh.

    Attributes
    ----------
    indptr, indices : ndarray, int32
        CSR structure of the (V, V) arc matrix.
    arc : ndarray of shape (2A,), int32
        The chord behind each stored entry, so per-request weights of the A chords
        fill the matrix without rebuilding it.
    forward : ndarray of shape (2A,), bool
        True where the entry runs from the chord's tail to its head (directed
        weights such as travel time, :func:`entry_pace`).
    """

    indptr: NDArray[np.int32]
    indices: NDArray[np.int32]
    arc: NDArray[np.int32]
    forward: NDArray[np.bool_]

    @classmethod
    def of(cls, graph: SurfaceGraph, n_vertices: int) -> GraphMatrix:
        """Build the structure of `graph` on `n_vertices` vertices."""
        # int32 throughout (V and 2A stay below 2**31): a full 1201 x 1201 grid has 23 M
        # entries, and int64 temporaries here took about 1 GB
        n = len(graph.tails)
        rows = np.concatenate([graph.tails, graph.heads]).astype(np.int32)
        cols = np.concatenate([graph.heads, graph.tails]).astype(np.int32)
        order = np.lexsort((cols, rows))
        counts = np.bincount(rows, minlength=n_vertices)
        del rows
        indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        indices = cols[order]
        del cols
        forward = order < n  # entry i < n runs tail -> head of chord i, entry n + i back
        arc = (order % n).astype(np.int32)  # the chord of entry i is i mod n
        return cls(indptr=indptr, indices=indices, arc=arc, forward=forward)


def entry_pace(
    mesh: Mesh, graph: SurfaceGraph, matrix: GraphMatrix, motion: GroundMotion
) -> FloatArray:
    """(2A,) travel time per metre of each directed entry of `matrix`, in ``1 / v_top`` units.

    ``v_top / v(grade)`` (>= 1) of the chord on the raw heights, its grade signed in
    its direction of travel (a chord is uphill one way, downhill the other). A grid
    chord is timed as two halves through its midpoint, at the slower of the midpoint's
    two possible heights (:func:`_grid_midpoint_heights`), so one over a bump between
    level ends is not timed as flat. Chords are timed :data:`CHORD_CHUNK` at a time.
    """
    z = mesh.raw_z_m
    n = len(graph.tails)
    ahead, back = np.empty(n), np.empty(n)
    vertex_of = _grid_vertex_of(mesh) if mesh.is_full_grid else None
    for lo in range(0, n, CHORD_CHUNK):
        sl = slice(lo, min(n, lo + CHORD_CHUNK))
        tails, heads = graph.tails[sl], graph.heads[sl]
        z_tail, z_head = z[tails], z[heads]
        rise = z_head - z_tail
        length = graph.length_m[sl]
        run = np.sqrt(np.maximum(length * length - rise * rise, 0.0))
        if not mesh.is_full_grid:  # a TIN's chords are its edges: straight on the surface
            ahead[sl], back[sl] = motion.pace(run, rise), motion.pace(run, -rise)
            continue
        mids, _ = _grid_midpoint_heights(mesh, tails, heads, vertex_of)
        half = 0.5 * run
        a = b = np.ones_like(run)
        for m in mids.T:
            up, down = m - z_tail, z_head - m  # the two halves' rises, tail to head
            first, second = np.hypot(half, up), np.hypot(half, down)
            there = first * motion.pace(half, up) + second * motion.pace(half, down)
            again = second * motion.pace(half, -down) + first * motion.pace(half, -up)
            with np.errstate(divide="ignore", invalid="ignore"):
                a = np.fmax(a, there / length)  # fmax: a zero-length chord stays at 1
                b = np.fmax(b, again / length)
        ahead[sl], back[sl] = a, b
    return np.where(matrix.forward, ahead[matrix.arc], back[matrix.arc])


_LIMIT_TRIES = 3
"""Cost limits tried (each twice the last) before the search runs unbounded."""


def least_cost_path(
    mesh: Mesh,
    graph: SurfaceGraph,
    matrix: GraphMatrix,
    allowed: BoolArray,
    cost_per_m: FloatArray,
    start: tuple[IndexArray, FloatArray],
    goal: tuple[IndexArray, FloatArray],
    *,
    entry_pace: FloatArray | None = None,
) -> IndexArray:
    """Return the vertex sequence of the least-cost path from start to goal.

    Parameters
    ----------
    mesh : Mesh
    graph : SurfaceGraph
    matrix : GraphMatrix
        ``GraphMatrix.of(graph, V)``, kept between requests.
    allowed : ndarray of shape (A,), bool
        Chords the vehicle may use.
    cost_per_m : ndarray of shape (V,), float64
        Cost per metre of travel at each vertex (>= 1); a chord costs its length times
        the mean of its ends.
    start, goal : (ndarray of shape (3,), int64, ndarray of shape (3,), float64)
        The corners of the face holding each endpoint and their plan distances to it,
        metres. The search starts from all three start corners at once; the goal
        corner with the least total cost (search cost plus its last metres) ends it.
        Starting at a corner rather than the exact point costs at most one edge of
        optimality, and the endpoints themselves are joined to the path straight.
    entry_pace : ndarray of shape (2A,), float64, optional
        A factor per stored (directed) entry of `matrix`, e.g. :func:`entry_pace`: the
        cost is then per unit of time, not length. None: 1.

    Returns
    -------
    ndarray of shape (K,), int64
        Vertices from a start corner to a goal corner.

    Raises
    ------
    NoPathError
        If the goal cannot be reached within the limits.
    """
    # in place: on a full grid each (A,) temporary is ~90 MB (the halving is exact, so
    # the order of the products does not change a bit)
    weight = cost_per_m[graph.tails]
    weight += cost_per_m[graph.heads]
    weight *= 0.5
    weight *= graph.length_m
    weight[~allowed] = np.inf
    n = mesh.n_vertices
    entries = weight[matrix.arc]
    del weight
    if entry_pace is not None:
        entries *= entry_pace
    csr = csr_matrix((entries, matrix.indices, matrix.indptr), shape=(n, n))
    (s_corners, _), (g_corners, g_dist) = start, goal
    # The search stops at a cost limit, raised until the goal lies within it: a corner
    # left out costs more than the limit, so the best one inside is the best of all (and
    # its predecessors are the unbounded search's). A first limit of 1.2 times the
    # straight length at the endpoints' cost leaves out half the tile or more.
    xy = mesh.vertices[:, :2]
    straight_m = float(np.hypot(*(xy[g_corners].mean(axis=0) - xy[s_corners].mean(axis=0))))
    ends_cost = 0.5 * float(cost_per_m[s_corners].mean() + cost_per_m[g_corners].mean())
    limits = [1.2 * straight_m * ends_cost * 2.0**k for k in range(_LIMIT_TRIES)] + [np.inf]
    for limit in limits:
        dist, pred, _ = dijkstra(
            csr, directed=True, indices=s_corners, return_predecessors=True, min_only=True,
            limit=limit,
        )  # fmt: skip
        total = dist[g_corners] + g_dist * cost_per_m[g_corners]
        if float(np.min(total)) <= limit:
            break
    if not np.isfinite(total).any():
        raise NoPathError(
            "the goal cannot be reached from the start within the vehicle's limits "
            "(slope limit, no-go areas or the terrain's holes wall it in)"
        )
    node = int(g_corners[np.argmin(total)])
    path = [node]
    while pred[node] >= 0:
        node = int(pred[node])
        path.append(node)
    return np.asarray(path[::-1], dtype=np.int64)


def relax_path(
    xy_m: FloatArray,
    locator: SurfaceLocator,
    ok_at: BoolArray | None,
    *,
    max_shift_m: float,
    iterations: int = 30,
) -> FloatArray:
    """Straighten a graph path's zigzag into a smooth curve, keeping it admissible.

    Jacobi smoothing of the interior points in plan view (each moves halfway towards
    the midpoint of its neighbours per iteration), each point held within `max_shift_m`
    of where the graph put it, so the tactic's choice of route stays; a point whose new
    place is off the terrain or in a blocked area (`ok_at` on the mesh vertices of its
    face) goes back.

    Parameters
    ----------
    xy_m : ndarray of shape (P, 2), float64
        The path, endpoints first and last (they never move).
    locator : SurfaceLocator
    ok_at : ndarray of shape (V,), bool, optional
        Vertices a point's face may use (None: all).
    max_shift_m : float
        Largest distance a point may move from its graph position.

    Returns
    -------
    ndarray of shape (P, 2), float64
    """
    original = np.asarray(xy_m, dtype=np.float64)
    if len(original) < 3:
        return original.copy()
    path = original.copy()
    # where each point is: a point moves less than a face per sweep, so its face or one
    # next to it holds it again (three times faster than searching afresh)
    held, _ = locator.locate(path)
    for _ in range(iterations):  # a few sweeps over the path, each vectorised
        target = path.copy()
        target[1:-1] = 0.5 * path[1:-1] + 0.25 * (path[:-2] + path[2:])
        offset = target - original
        far = np.linalg.norm(offset, axis=1)
        scale = np.where(far > max_shift_m, max_shift_m / np.maximum(far, 1e-12), 1.0)
        target = original + offset * scale[:, None]
        faces, _ = locator.locate(target, near=held)
        good = faces >= 0
        if ok_at is not None:
            corners = locator.mesh.faces[np.maximum(faces, 0)]
            good &= ok_at[corners].all(axis=1)
        path = np.where(good[:, None], target, path)
        held = np.where(good, faces, held)
    return path


def densify_all(lines: Sequence[FloatArray], spacing_m: float) -> tuple[FloatArray, list[int]]:
    """:func:`densify` every line at once: ``(points (sum P_i', D), sizes [P_i'])``.

    The points of all densified lines, stacked in order, and how many each line has; the
    same values as densifying each line alone (one pass over thousands of lines).
    """
    if not lines:
        return np.zeros((0, 2)), []
    xy = np.vstack([np.asarray(line, dtype=np.float64) for line in lines])
    counts = np.array([len(line) for line in lines], dtype=np.int64)
    last = np.cumsum(counts) - 1  # each line's last point
    seg = np.diff(xy, axis=0)
    inner = np.ones(len(seg), dtype=bool)  # segments within a line, not across two
    inner[last[:-1]] = False
    n = np.maximum(np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / spacing_m).astype(np.int64), 1)
    n = np.where(inner, n, 0)
    idx = np.repeat(np.arange(len(seg)), n)
    first = np.repeat(np.cumsum(n) - n, n)
    t = (np.arange(len(idx)) - first) / n[idx]
    pieces = xy[idx] + t[:, None] * seg[idx]
    # each line's pieces, then its last point: insert the last points in order
    line_of_segment = np.repeat(np.arange(len(lines)), counts)[:-1]
    per_line = np.bincount(line_of_segment, weights=n, minlength=len(lines)).astype(np.int64)
    ends = np.cumsum(per_line)
    points = np.insert(pieces, ends, xy[last], axis=0)
    return points, [int(k) for k in per_line + 1]


def densify(xy_m: FloatArray, spacing_m: float) -> FloatArray:
    """Return the polyline with extra points so that no plan segment exceeds `spacing_m`."""
    xy = np.asarray(xy_m, dtype=np.float64)
    if len(xy) < 2:
        return xy.copy()
    seg = np.diff(xy, axis=0)
    n = np.maximum(np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / spacing_m).astype(np.int64), 1)
    idx = np.repeat(np.arange(len(seg)), n)
    first = np.repeat(np.cumsum(n) - n, n)
    t = (np.arange(len(idx)) - first) / n[idx]
    return np.vstack([xy[idx] + t[:, None] * seg[idx], xy[-1:]])
