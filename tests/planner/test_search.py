"""The global planner's graph and search against independent constructions and scipy's Dijkstra."""

from __future__ import annotations

import itertools
import tracemalloc

import numpy as np
import pytest
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import Delaunay

from planner import search
from planner.errors import NoPathError
from planner.locate import SurfaceLocator
from planner.mesh import build_mesh, orient_up
from planner.params import MeshParams
from planner.search import (
    GraphMatrix,
    SurfaceGraph,
    arc_allowed,
    blocked_vertices,
    densify,
    densify_all,
    face_slopes_deg,
    gentlest_slope_deg,
    least_cost_path,
    relax_path,
    surface_graph,
    tenth_at_least,
    vertex_slopes_deg,
)
from planner.types import BoolArray, FloatArray, IndexArray, Mesh, Terrain

CELL_M = 10.0
# The 16-neighbour stencil, written out in full: axis, diagonal and knight moves.
MOVES_16 = [
    (dr, dc)
    for dr, dc in itertools.product(range(-2, 3), repeat=2)
    if sorted((abs(dr), abs(dc))) in ([0, 1], [1, 1], [1, 2])
]


def grid_mesh(z: FloatArray, *, smooth_m: float | None = 0.0) -> Mesh:
    return build_mesh(Terrain.from_grid(z, CELL_M), MeshParams(smooth_m=smooth_m))


def hills(h: int, w: int) -> FloatArray:
    """Smooth hills of a few metres: grades of up to about 30 degrees on 10 m cells."""
    rows, cols = np.indices((h, w), dtype=np.float64)
    return np.asarray(
        6.0 * np.sin(cols / 1.7) * np.cos(rows / 2.3) + 0.8 * rows + 0.05 * cols**2,
        dtype=np.float64,
    )


def chord_set(graph: SurfaceGraph) -> set[tuple[int, int]]:
    ends = zip(graph.tails.tolist(), graph.heads.tolist(), strict=True)
    pairs = {(min(a, b), max(a, b)) for a, b in ends}
    assert len(pairs) == len(graph.tails)  # each chord listed once
    return pairs


def expected_grid_chords(mesh: Mesh) -> set[tuple[int, int]]:
    """Every 16-neighbour move whose cells (the bounding box of the move) are all on the mesh."""
    assert mesh.vertex_cell is not None and mesh.grid_shape is not None
    w = mesh.grid_shape[1]
    vertex_at = {divmod(int(c), w): v for v, c in enumerate(mesh.vertex_cell)}
    out = set()
    for (r, c), v in vertex_at.items():
        for dr, dc in MOVES_16:
            u = vertex_at.get((r + dr, c + dc))
            box = itertools.product(
                range(min(r, r + dr), max(r, r + dr) + 1), range(min(c, c + dc), max(c, c + dc) + 1)
            )
            if u is not None and all(cell in vertex_at for cell in box):
                out.add((min(u, v), max(u, v)))
    return out


def chord_weights(mesh: Mesh, pairs: IndexArray, cost_per_m: FloatArray) -> FloatArray:
    """The documented weight of a chord: 3-D length on the source heights x mean end cost."""
    p = np.column_stack([mesh.vertices[:, :2], mesh.raw_z_m])
    length = np.linalg.norm(p[pairs[:, 1]] - p[pairs[:, 0]], axis=1)
    return np.asarray(length * 0.5 * (cost_per_m[pairs[:, 0]] + cost_per_m[pairs[:, 1]]))


def oracle_cost(
    mesh: Mesh,
    pairs: IndexArray,
    cost_per_m: FloatArray,
    start: tuple[IndexArray, FloatArray],
    goal: tuple[IndexArray, FloatArray],
) -> float:
    """Least total cost by scipy's Dijkstra on a matrix built here from the chord pairs."""
    n = mesh.n_vertices
    w = chord_weights(mesh, pairs, cost_per_m)
    a, b = pairs.T
    matrix = coo_matrix((np.r_[w, w], (np.r_[a, b], np.r_[b, a])), shape=(n, n)).tocsr()
    dist = dijkstra(matrix, directed=True, indices=start[0], min_only=True)
    g_corners, g_dist = goal
    return float(np.min(dist[g_corners] + g_dist * cost_per_m[g_corners]))


def path_cost(
    mesh: Mesh, path: IndexArray, cost_per_m: FloatArray, goal: tuple[IndexArray, FloatArray]
) -> float:
    pairs = np.column_stack([path[:-1], path[1:]])
    last = goal[1][list(goal[0]).index(int(path[-1]))] * cost_per_m[path[-1]]
    return float(chord_weights(mesh, pairs, cost_per_m).sum() + last)


def endpoint(mesh: Mesh, xy: tuple[float, float]) -> tuple[IndexArray, FloatArray]:
    """(corners, plan distances) of the face holding `xy`, as the pipeline passes them."""
    face = int(SurfaceLocator(mesh).locate(np.array([xy]))[0][0])
    assert face >= 0
    corners = mesh.faces[face].copy()
    return corners, np.hypot(*(mesh.vertices[corners, :2] - xy).T)


def point_in_polygon(points: FloatArray, polygon: FloatArray) -> BoolArray:
    """Even-odd ray casting, one point at a time (the oracle of matplotlib's contains_points)."""
    out = np.zeros(len(points), dtype=bool)
    n = len(polygon)
    for i, (x, y) in enumerate(points):
        inside = False
        for k in range(n):
            (x0, y0), (x1, y1) = polygon[k], polygon[(k + 1) % n]
            if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
                inside = not inside
        out[i] = inside
    return out


# -- the chord graph ---------------------------------------------------------------------


def test_full_grid_graph_is_the_16_neighbour_stencil() -> None:
    h, w = 7, 9
    mesh = grid_mesh(hills(h, w))
    graph = surface_graph(mesh)
    assert chord_set(graph) == expected_grid_chords(mesh)
    # counted by hand: per unordered move kind, the positions it fits in
    count = (
        h * (w - 1) + (h - 1) * w  # axis
        + 2 * (h - 1) * (w - 1)  # diagonals
        + 2 * (h - 1) * (w - 2) + 2 * (h - 2) * (w - 1)  # knight moves
    )  # fmt: skip
    assert len(graph.tails) == count


def test_grid_chords_never_jump_over_a_hole() -> None:
    z = hills(9, 11)
    z[4, 5] = np.nan
    z[2, 1:3] = np.nan
    mesh = grid_mesh(z)
    graph = surface_graph(mesh)
    assert chord_set(graph) == expected_grid_chords(mesh)
    # and, as plan segments, every chord lies over faces of the mesh
    locator = SurfaceLocator(mesh)
    t = np.linspace(0.0, 1.0, 41)[:, None, None]
    a, b = mesh.vertices[graph.tails, :2], mesh.vertices[graph.heads, :2]
    samples = (a + t * (b - a)).reshape(-1, 2)
    assert (locator.locate(samples)[0] >= 0).all()


def test_chord_lengths_and_grades_use_the_source_heights() -> None:
    z = hills(8, 8)
    mesh = grid_mesh(z, smooth_m=15.0)  # smoothed analysis surface, raw heights kept
    assert np.abs(mesh.vertices[:, 2] - mesh.raw_z_m).max() > 0.5
    graph = surface_graph(mesh)
    pairs = np.column_stack([graph.tails, graph.heads])
    ones = np.ones(mesh.n_vertices)
    np.testing.assert_allclose(graph.length_m, chord_weights(mesh, pairs, ones), rtol=1e-12)
    dz = np.abs(mesh.raw_z_m[graph.heads] - mesh.raw_z_m[graph.tails])
    plan = np.hypot(*(mesh.vertices[graph.heads, :2] - mesh.vertices[graph.tails, :2]).T)
    # at least the end-to-end grade (half-chords can only be steeper)
    assert (graph.slope_deg >= np.degrees(np.arctan2(dz, plan)) - 1e-9).all()


def test_on_a_plane_every_grade_is_the_planes() -> None:
    a, b = 0.3, -0.2  # dz/dx, dz/dy
    rows, cols = np.indices((6, 8), dtype=np.float64)
    x, y = cols * CELL_M, (5 - rows) * CELL_M
    mesh = grid_mesh(a * x + b * y)
    graph = surface_graph(mesh)
    step = mesh.vertices[graph.heads] - mesh.vertices[graph.tails]
    grade = np.degrees(np.arctan2(np.abs(step[:, 2]), np.hypot(step[:, 0], step[:, 1])))
    np.testing.assert_allclose(graph.slope_deg, grade, atol=1e-9)
    plane_deg = np.degrees(np.arctan(np.hypot(a, b)))
    np.testing.assert_allclose(face_slopes_deg(mesh), plane_deg, atol=1e-9)
    np.testing.assert_allclose(graph.ground_slope_deg, plane_deg, atol=1e-9)
    # a slope limit is about the ground, not the direction of travel: even chords along
    # the contour lines are out when the plane itself is too steep
    none = arc_allowed(mesh, graph, max_slope_deg=plane_deg - 0.1, polygons=())
    every = arc_allowed(mesh, graph, max_slope_deg=plane_deg + 0.1, polygons=())
    assert not none.any()
    assert every.all()


def test_a_diagonal_chord_is_graded_over_the_other_diagonal() -> None:
    """A spike on the quad's other diagonal makes the diagonal chord as steep as its half-chord
    up to the spike's half height, whichever way the quad was split."""
    z = np.zeros((4, 4))
    z[1, 2] = 8.0  # spike at row 1, col 2
    mesh = grid_mesh(z)
    graph = surface_graph(mesh)
    w = 4
    tail, head = 1 * w + 1, 2 * w + 2  # (1, 1) -> (2, 2): the other diagonal (1, 2)-(2, 1)
    k = int(np.flatnonzero((graph.tails == tail) & (graph.heads == head))[0])
    half_plan = 0.5 * np.sqrt(2.0) * CELL_M
    assert graph.slope_deg[k] == pytest.approx(np.degrees(np.arctan(4.0 / half_plan)))
    # and the ground under it is as steep as the steepest face at the spike
    at_spike = face_slopes_deg(mesh)[(mesh.faces == 1 * w + 2).any(axis=1)].max()
    assert graph.ground_slope_deg[k] >= at_spike - 1e-12


def test_ground_slope_covers_every_face_a_chord_crosses() -> None:
    z = hills(8, 9)
    z[3, 4] += 9.0  # one sharp bump
    mesh = grid_mesh(z)
    graph = surface_graph(mesh)
    slopes = face_slopes_deg(mesh)
    locator = SurfaceLocator(mesh)
    t = np.linspace(0.005, 0.995, 60)[:, None, None]
    a, b = mesh.vertices[graph.tails, :2], mesh.vertices[graph.heads, :2]
    faces = locator.locate((a + t * (b - a)).reshape(-1, 2))[0].reshape(len(t), -1)
    assert (faces >= 0).all()
    crossed = slopes[faces].max(axis=0)  # (A,) steepest face met along each chord
    assert (graph.ground_slope_deg >= crossed - 1e-9).all()
    # the grade of each half-chord on the actual mesh is bounded by slope_deg too
    mid = 0.5 * (a + b)
    z_mid = locator.interpolate(mesh.raw_z_m, mid)
    half = 0.5 * np.hypot(*(b - a).T)
    for end in (graph.tails, graph.heads):
        grade = np.degrees(np.arctan2(np.abs(z_mid - mesh.raw_z_m[end]), half))
        assert (graph.slope_deg >= grade - 1e-9).all()


def test_face_and_vertex_slopes_against_plane_fits() -> None:
    mesh = grid_mesh(hills(6, 7), smooth_m=12.0)  # raw heights differ from the surface
    got = face_slopes_deg(mesh)
    for f, tri in enumerate(mesh.faces):
        p = np.column_stack([mesh.vertices[tri, :2], np.ones(3)])
        gx, gy, _ = np.linalg.solve(p, mesh.raw_z_m[tri])
        assert got[f] == pytest.approx(np.degrees(np.arctan(np.hypot(gx, gy))), abs=1e-9)
    around = vertex_slopes_deg(mesh, got)
    for v in range(mesh.n_vertices):
        assert around[v] == got[(mesh.faces == v).any(axis=1)].max()


def test_tin_graph_is_edges_plus_diagonals_of_convex_face_pairs() -> None:
    rng = np.random.default_rng(5)
    xy = np.vstack([[[0, 0], [500, 0], [500, 400], [0, 400]], rng.uniform(0, [500, 400], (60, 2))])
    vertices = np.column_stack([xy, 0.02 * xy[:, 0] + rng.normal(0.0, 1.0, len(xy))])
    triangles = np.asarray(Delaunay(xy).simplices, dtype=np.int64)
    mesh = Mesh(vertices=vertices, faces=orient_up(vertices, triangles))
    assert not mesh.is_full_grid
    expected = {tuple(e) for e in mesh.edges.tolist()}
    by_edge: dict[tuple[int, int], list[int]] = {}
    for f, tri in enumerate(mesh.faces.tolist()):
        for j in range(3):
            u, v = tri[j], tri[(j + 1) % 3]
            by_edge.setdefault((min(u, v), max(u, v)), []).append(f)
    n_diagonals = 0
    for (a, b), users in by_edge.items():
        if len(users) != 2:
            continue
        p, q = (next(v for v in mesh.faces[f] if v not in (a, b)) for f in users)
        # the quad a-q-b-p is convex iff its diagonals p-q and a-b cross inside both:
        # p + s (q - p) = a + t (b - a) with 0 < s, t < 1
        matrix = np.column_stack([xy[q] - xy[p], xy[a] - xy[b]])
        s, t = np.linalg.solve(matrix, xy[a] - xy[p])
        if 0 < s < 1 and 0 < t < 1:
            expected.add((min(p, q), max(p, q)))
            n_diagonals += 1
    graph = surface_graph(mesh)
    assert chord_set(graph) == expected
    assert n_diagonals > 50  # a Delaunay TIN: most face pairs are convex


def test_chords_measured_in_chunks_equal_all_at_once(monkeypatch: pytest.MonkeyPatch) -> None:
    z = hills(9, 11)
    z[4, 5] = np.nan  # a hole: chunk edges fall among chords that skip it
    mesh = grid_mesh(z)
    whole = surface_graph(mesh)
    monkeypatch.setattr(search, "CHORD_CHUNK", 7)
    chunked = surface_graph(mesh)
    for name in ("tails", "heads", "length_m", "slope_deg", "ground_slope_deg"):
        np.testing.assert_array_equal(getattr(chunked, name), getattr(whole, name))


def test_the_graph_of_a_full_grid_is_built_in_bounded_memory(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A full 1201 x 1201 grid has 11.5 M chords: built all at once, their temporaries
    # took ~2.9 GB over the tile and a service worker hit its limit. In chunks, the
    # working memory is a few (A,) arrays: the result, the chord pairs, the matrix.
    mesh = grid_mesh(hills(300, 300))
    monkeypatch.setattr(search, "CHORD_CHUNK", 1 << 14)
    tracemalloc.start()
    try:
        graph = surface_graph(mesh)
        built = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        matrix = GraphMatrix.of(graph, mesh.n_vertices)
        matrixed = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    chord_array = 8 * len(graph.tails)  # bytes of one (A,) float64 or int64 array
    # the result holds five such arrays (measured peak 6.3); all at once, the chords
    # and the faces' corners took 29 at the peak
    assert built[1] < 8 * chord_array, built[1] / chord_array
    # the matrix holds 2A int32 indices and arcs and 2A flags (2.3 arrays, 3.3 with
    # int64 arcs); building it peaks at 6.4 arrays (11.4 with int64 temporaries)
    matrix_bytes = sum(a.nbytes for a in (matrix.indptr, matrix.indices, matrix.arc))
    assert matrix_bytes + matrix.forward.nbytes < 2.5 * chord_array
    assert matrixed[1] - built[0] < 8 * chord_array, (matrixed[1] - built[0]) / chord_array


def test_graph_matrix_holds_both_directions_of_every_chord() -> None:
    mesh = grid_mesh(hills(6, 7))
    graph = surface_graph(mesh)
    matrix = GraphMatrix.of(graph, mesh.n_vertices)
    weight = np.random.default_rng(2).uniform(1.0, 2.0, len(graph.tails))
    n = mesh.n_vertices
    got = csr_matrix((weight[matrix.arc], matrix.indices, matrix.indptr), shape=(n, n))
    t, h = graph.tails, graph.heads
    want = coo_matrix((np.r_[weight, weight], (np.r_[t, h], np.r_[h, t])), shape=(n, n))
    np.testing.assert_array_equal(got.toarray(), want.toarray())
    assert got.has_sorted_indices
    assert matrix.indptr.dtype == np.int32
    assert matrix.indices.dtype == np.int32


# -- least-cost paths --------------------------------------------------------------------


@pytest.fixture(scope="module")
def hilly() -> Mesh:
    return grid_mesh(hills(12, 14))


def test_least_cost_path_is_optimal_against_dijkstra(hilly: Mesh) -> None:
    mesh = hilly
    graph = surface_graph(mesh)
    matrix = GraphMatrix.of(graph, mesh.n_vertices)
    cost = np.random.default_rng(11).uniform(1.0, 4.0, mesh.n_vertices)
    start, goal = endpoint(mesh, (13.0, 7.0)), endpoint(mesh, (124.0, 103.0))
    allowed = np.ones(len(graph.tails), dtype=bool)
    path = least_cost_path(mesh, graph, matrix, allowed, cost, start, goal)
    assert path[0] in start[0]
    assert path[-1] in goal[0]
    chords = expected_grid_chords(mesh)
    assert all((min(a, b), max(a, b)) in chords for a, b in itertools.pairwise(path.tolist()))
    best = oracle_cost(mesh, np.array(sorted(chords)), cost, start, goal)
    assert path_cost(mesh, path, cost, goal) == pytest.approx(best, rel=1e-12)


def test_on_a_flat_plane_a_knight_line_is_straight_and_euclidean() -> None:
    mesh = grid_mesh(np.zeros((8, 13)))
    graph = surface_graph(mesh)
    matrix = GraphMatrix.of(graph, mesh.n_vertices)
    ones = np.ones(mesh.n_vertices)
    w = 13
    # from vertex (row 7, col 0) to (row 2, col 10): five knight moves (-1, +2)
    s, g = 7 * w + 0, 2 * w + 10
    start = (np.array([s, s, s]), np.zeros(3))
    goal = (np.array([g, g, g]), np.zeros(3))
    allowed = np.ones(len(graph.tails), dtype=bool)
    path = least_cost_path(mesh, graph, matrix, allowed, ones, start, goal)
    assert path.tolist() == [s - k * (w - 2) for k in range(6)]
    length = np.linalg.norm(np.diff(mesh.vertices[path], axis=0), axis=1).sum()
    assert length == pytest.approx(np.hypot(100.0, 50.0))


def test_slope_limited_path_is_optimal_on_the_allowed_chords(hilly: Mesh) -> None:
    mesh = hilly
    graph = surface_graph(mesh)
    matrix = GraphMatrix.of(graph, mesh.n_vertices)
    allowed = arc_allowed(mesh, graph, max_slope_deg=20.0, polygons=())
    assert 0.2 < allowed.mean() < 0.95  # the limit bites, but leaves a way
    start, goal = endpoint(mesh, (13.0, 7.0)), endpoint(mesh, (124.0, 103.0))
    cost = np.ones(mesh.n_vertices)
    path = least_cost_path(mesh, graph, matrix, allowed, cost, start, goal)
    ok = {
        (min(a, b), max(a, b))
        for a, b, keep in zip(graph.tails.tolist(), graph.heads.tolist(), allowed, strict=True)
        if keep
    }
    assert all((min(a, b), max(a, b)) in ok for a, b in itertools.pairwise(path.tolist()))
    best = oracle_cost(mesh, np.array(sorted(ok)), cost, start, goal)
    assert path_cost(mesh, path, cost, goal) == pytest.approx(best, rel=1e-12)
    free = least_cost_path(mesh, graph, matrix, np.ones_like(allowed), cost, start, goal)
    assert path_cost(mesh, free, cost, goal) <= best


NO_GO = np.array([[42.0, -5.0], [63.0, -5.0], [63.0, 86.0], [101.0, 86.0], [101.0, 97.0],
                  [42.0, 97.0]])  # fmt: skip  # an L, corners off the grid points


def test_the_goal_corner_is_chosen_by_search_cost_plus_last_metres() -> None:
    mesh = grid_mesh(np.zeros((8, 13)))
    graph = surface_graph(mesh)
    w = 13
    start = (np.array([7 * w, 7 * w + 1, 6 * w]), np.zeros(3))  # south-west corner
    near, far = 3 * w + 10, 3 * w + 9  # the goal lies on `near`; `far` is closer to the start
    goal = (np.array([near, far, 2 * w + 10]), np.array([0.0, CELL_M, CELL_M]))
    path = least_cost_path(
        mesh,
        graph,
        GraphMatrix.of(graph, mesh.n_vertices),
        np.ones(len(graph.tails), dtype=bool),
        np.ones(mesh.n_vertices),
        start,
        goal,
    )
    assert path[-1] == near


def test_blocked_vertices_are_those_inside_the_polygons(hilly: Mesh) -> None:
    triangle = np.array([[100.0, 10.0], [135.0, 20.0], [110.0, 55.0]])
    got = blocked_vertices(hilly, (NO_GO, triangle))
    xy = hilly.vertices[:, :2]
    want = point_in_polygon(xy, NO_GO) | point_in_polygon(xy, triangle)
    np.testing.assert_array_equal(got, want)
    assert 10 < got.sum() < hilly.n_vertices // 2
    assert not blocked_vertices(hilly, ()).any()


def test_paths_avoid_no_go_areas(hilly: Mesh) -> None:
    mesh = hilly
    graph = surface_graph(mesh)
    matrix = GraphMatrix.of(graph, mesh.n_vertices)
    allowed = arc_allowed(mesh, graph, max_slope_deg=90.0, polygons=(NO_GO,))
    a, b = mesh.vertices[graph.tails, :2], mesh.vertices[graph.heads, :2]
    # an independent oracle: 201 points along each chord, any inside the polygon
    t = np.linspace(0.0, 1.0, 201)[:, None, None]
    samples = (a + t * (b - a)).reshape(-1, 2)
    touches = point_in_polygon(samples, NO_GO).reshape(len(t), -1).any(axis=0)
    assert not (allowed & touches).any()  # no allowed chord enters the area
    grazing = ~allowed & ~touches  # refused, yet no sample inside: clips a corner between samples
    assert grazing.sum() <= 0.02 * (~allowed).sum()
    start, goal = endpoint(mesh, (13.0, 7.0)), endpoint(mesh, (124.0, 47.0))
    cost = np.ones(mesh.n_vertices)
    path = least_cost_path(mesh, graph, matrix, allowed, cost, start, goal)
    assert not blocked_vertices(mesh, (NO_GO,))[path].any()
    free = least_cost_path(mesh, graph, matrix, np.ones_like(allowed), cost, start, goal)
    assert blocked_vertices(mesh, (NO_GO,))[free].any()  # the wall was in the way
    assert path_cost(mesh, path, cost, goal) > path_cost(mesh, free, cost, goal) + 10.0


@pytest.mark.parametrize("tries", [1, 3])
def test_the_cost_limits_give_the_unbounded_searchs_path(
    hilly: Mesh, monkeypatch: pytest.MonkeyPatch, tries: int
) -> None:
    """A wall with a gap at its far end: the least-cost way is a detour far beyond the
    first limits (1.2 x the straight length at the endpoints' cost), so the search raises
    them, and the path must be the one the unbounded search (no limits tried) finds."""
    mesh = hilly
    graph = surface_graph(mesh)
    matrix = GraphMatrix.of(graph, mesh.n_vertices)
    wall = np.array([[64.0, -10.0], [76.0, -10.0], [76.0, 95.0], [64.0, 95.0]])
    allowed = arc_allowed(mesh, graph, max_slope_deg=90.0, polygons=(wall,))
    cost = np.random.default_rng(5).uniform(1.0, 4.0, mesh.n_vertices)
    searched: list[float] = []
    real = search.dijkstra

    def counted(*args: object, **kwargs: float) -> object:
        searched.append(kwargs["limit"])
        return real(*args, **kwargs)

    paths = {}
    for k in (0, tries):  # 0: unbounded at once, the oracle
        monkeypatch.setattr(search, "_LIMIT_TRIES", k)
        monkeypatch.setattr(search, "dijkstra", counted)
        searched.clear()
        for goal_xy in [(124.0, 47.0), (30.0, 20.0)]:
            start, goal = endpoint(mesh, (13.0, 7.0)), endpoint(mesh, goal_xy)
            paths[k, goal_xy] = least_cost_path(mesh, graph, matrix, allowed, cost, start, goal)
        if k:
            # the detour overran the first limit (and, with one try, ran unbounded);
            # the short route was found within the first limit
            assert len(searched) >= 3 and searched[1] > searched[0]
            assert searched[-1] < searched[0]
            assert (searched[1] == np.inf) == (k == 1)
    for goal_xy in [(124.0, 47.0), (30.0, 20.0)]:
        np.testing.assert_array_equal(paths[tries, goal_xy], paths[0, goal_xy])


def test_a_wall_across_the_tile_means_no_path(hilly: Mesh) -> None:
    graph = surface_graph(hilly)
    wall = np.array([[64.0, -10.0], [76.0, -10.0], [76.0, 200.0], [64.0, 200.0]])
    allowed = arc_allowed(hilly, graph, max_slope_deg=90.0, polygons=(wall,))
    with pytest.raises(NoPathError):
        least_cost_path(
            hilly,
            graph,
            GraphMatrix.of(graph, hilly.n_vertices),
            allowed,
            np.ones(hilly.n_vertices),
            endpoint(hilly, (13.0, 7.0)),
            endpoint(hilly, (124.0, 103.0)),
        )


def test_a_no_go_strip_between_grid_points_is_not_crossed() -> None:
    mesh = grid_mesh(np.zeros((5, 8)))  # x 0-70 m, y 0-40 m
    strip = np.array([[31.0, -5.0], [39.0, -5.0], [39.0, 45.0], [31.0, 45.0]])  # across the tile
    graph = surface_graph(mesh)
    allowed = arc_allowed(mesh, graph, max_slope_deg=90.0, polygons=(strip,))
    w = 8
    west, east = (np.full(3, 2 * w), np.zeros(3)), (np.full(3, 2 * w + 7), np.zeros(3))
    with pytest.raises(NoPathError):
        least_cost_path(
            mesh,
            graph,
            GraphMatrix.of(graph, mesh.n_vertices),
            allowed,
            np.ones(mesh.n_vertices),
            west,
            east,
        )


# -- straightening and resampling --------------------------------------------------------


def polyline_length(xy: FloatArray) -> float:
    return float(np.hypot(*np.diff(xy, axis=0).T).sum())


def test_relax_path_never_lengthens_a_free_path_and_keeps_its_ends() -> None:
    mesh = grid_mesh(np.zeros((12, 14)))
    locator = SurfaceLocator(mesh)
    rng = np.random.default_rng(4)
    for _ in range(5):
        xy = np.column_stack([np.linspace(5, 125, 30), 55 + rng.uniform(-40, 40, 30)])
        out = relax_path(xy, locator, None, max_shift_m=1e6)  # no shift limit: pure smoothing
        assert polyline_length(out) <= polyline_length(xy) + 1e-9
        np.testing.assert_array_equal(out[[0, -1]], xy[[0, -1]])
    # a straight, evenly sampled line is a fixed point
    line = np.column_stack([np.linspace(5, 125, 25), np.linspace(3, 100, 25)])
    np.testing.assert_allclose(relax_path(line, locator, None, max_shift_m=5.0), line, atol=1e-9)
    # too short to smooth: returned as a copy
    two = line[:2].copy()
    again = relax_path(two, locator, None, max_shift_m=5.0)
    np.testing.assert_array_equal(again, two)
    assert again is not two


def test_relax_path_respects_its_shift_limit_and_admissible_ground() -> None:
    z = np.zeros((12, 14))
    z[5:7, 6:8] = np.nan  # a hole the path bends around
    mesh = grid_mesh(z)
    locator = SurfaceLocator(mesh)
    ok_at = ~blocked_vertices(mesh, (NO_GO,))
    # a zigzag along the allowed vertices, hugging the hole
    rng = np.random.default_rng(8)
    allowed_xy = mesh.vertices[ok_at, :2]
    xy = allowed_xy[np.argsort(allowed_xy[:, 0] + 0.01 * allowed_xy[:, 1])][::3]
    xy = xy[rng.permutation(len(xy))[:40]]
    xy = xy[np.argsort(xy[:, 0])]
    out = relax_path(xy, locator, ok_at, max_shift_m=7.0)
    assert (np.hypot(*(out - xy).T) <= 7.0 + 1e-9).all()
    faces, _ = locator.locate(out)
    moved = np.any(out != xy, axis=1)
    assert moved.sum() > 10
    # every point that moved is on the mesh, on a face whose corners are all admissible
    assert (faces[moved] >= 0).all()
    assert ok_at[mesh.faces[faces[moved]]].all()


def test_relax_path_does_not_cut_a_corner_off_the_terrain() -> None:
    z = np.zeros((12, 14))  # x 0-130 m, y 0-110 m
    z[:6, 7:] = np.nan  # no data north-east of (70 m, 60 m): an L-shaped tile
    mesh = grid_mesh(z)  # whose inner corner is the diagonal (60, 60)-(70, 50) m
    locator = SurfaceLocator(mesh)
    # a path hugging that corner a metre inside: smoothing pulls its bends across
    xy = densify(np.array([[59.0, 105.0], [59.0, 61.0], [69.0, 49.0], [125.0, 49.0]]), 2.0)
    assert (locator.locate(xy)[0] >= 0).all()
    out = relax_path(xy, locator, None, max_shift_m=30.0)
    assert (locator.locate(out)[0] >= 0).all()
    assert np.hypot(*(out - xy).T).max() > 1.0  # it did round the corner off


def test_densify_caps_the_spacing_and_keeps_the_corners() -> None:
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 0.0], [13.0, 4.0], [-20.0, 4.0]])
    out = densify(xy, 3.0)
    steps = np.hypot(*np.diff(out, axis=0).T)
    assert steps.max() <= 3.0 + 1e-12
    # per segment: ceil(length / spacing) equal steps (at least one), the corners kept
    lengths = np.hypot(*np.diff(xy, axis=0).T)
    counts = np.maximum(np.ceil(lengths / 3.0), 1).astype(int)
    assert len(out) == counts.sum() + 1
    corners = np.r_[0, np.cumsum(counts)]
    np.testing.assert_allclose(out[corners], xy, atol=1e-12)
    for k, (a, b) in enumerate(itertools.pairwise(corners)):
        np.testing.assert_allclose(steps[a:b], lengths[k] / counts[k], atol=1e-12)
    # the extra points lie on their segments
    for k, (a, b) in enumerate(itertools.pairwise(corners)):
        d = xy[k + 1] - xy[k]
        rel = out[a:b] - xy[k]
        assert np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]).max() <= 1e-9


def test_densify_carries_heights_and_single_points() -> None:
    xyz = np.array([[0.0, 0.0, 100.0], [0.0, 10.0, 120.0]])
    out = densify(xyz, 2.5)
    np.testing.assert_allclose(out[:, 1], [0.0, 2.5, 5.0, 7.5, 10.0])
    np.testing.assert_allclose(out[:, 2], [100.0, 105.0, 110.0, 115.0, 120.0])  # linear in z
    one = np.array([[3.0, 4.0]])
    np.testing.assert_array_equal(densify(one, 1.0), one)


def test_densify_all_is_densify_of_each_line_stacked() -> None:
    rng = np.random.default_rng(7)
    for _ in range(100):
        lines = [
            rng.normal(size=(int(k), 3)) * rng.uniform(0.1, 50.0)
            for k in rng.integers(1, 12, size=rng.integers(1, 8))
        ]  # single points among them
        spacing = float(rng.uniform(0.5, 20.0))
        points, sizes = densify_all(lines, spacing)
        alone = [densify(line, spacing) for line in lines]
        assert sizes == [len(a) for a in alone]
        np.testing.assert_array_equal(points, np.vstack(alone))  # the same values, bit for bit
    assert densify_all([], 1.0)[1] == []


def _graph(tails: list[int], heads: list[int], slopes: list[float]) -> SurfaceGraph:
    n = len(tails)
    return SurfaceGraph(
        tails=np.array(tails, dtype=np.int64), heads=np.array(heads, dtype=np.int64),
        length_m=np.ones(n), slope_deg=np.array(slopes), ground_slope_deg=np.zeros(n),
    )  # fmt: skip


def test_gentlest_slope_is_the_minimax_path_to_the_last_digit() -> None:
    # 0-1-2-3 climbs at most 30.000000000000004; the direct 0-3 chord is 45.00000000000001
    slopes = [10.0, 30.000000000000004, 5.0, 45.00000000000001]
    graph = _graph([0, 1, 2, 0], [1, 2, 3, 3], slopes)
    usable = np.ones(4, dtype=bool)
    one, three = np.array([0]), np.array([3])
    needed = gentlest_slope_deg(graph, 4, usable, one, three)
    assert needed == slopes[1]  # exact: what arc_allowed compares with
    limit = tenth_at_least(needed)
    assert limit >= needed and limit == pytest.approx(30.1)
    # and that limit opens the route, by the rule arc_allowed applies
    assert all(s <= limit for s in slopes[:3])
    # the middle chord closed (a no-go area): only the steep chord is left
    usable[1] = False
    assert gentlest_slope_deg(graph, 4, usable, one, three) == slopes[3]
    usable[3] = False
    assert gentlest_slope_deg(graph, 4, usable, one, three) is None


@pytest.mark.parametrize(
    ("value", "expected"),
    [(30.0, 30.0), (30.000000000000004, 30.1), (45.00000000000001, 45.1), (63.5, 63.5),
     (63.50000000000001, 63.6), (20.00000000005, 20.1), (0.3, 0.3), (0.0, 0.0)],
)  # fmt: skip
def test_the_hinted_limit_is_never_below_the_slope_it_must_admit(
    value: float, expected: float
) -> None:
    limit = tenth_at_least(value)
    assert limit >= value
    assert limit == pytest.approx(expected)
