"""Geodesic distance against exact values: plane, sphere, line sources, real terrain."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner.errors import InvalidInputError, PlanningTimeout
from planner.geodesic import GeodesicSolver, geodesic_distance_m
from planner.mesh import build_mesh
from planner.params import MeshParams
from planner.types import Mesh, Terrain

SRTM = "N00E010.hgt"
SRTM_SPACING_M = (92.6, 92.6)


def grid_mesh(z: np.ndarray, spacing_m: float | tuple[float, float], **kw: object) -> Mesh:
    return build_mesh(Terrain.from_grid(z, spacing_m, **kw), MeshParams(smooth_m=0))  # type: ignore[arg-type]


def srtm(path: Path) -> np.ndarray:
    return np.fromfile(path, dtype=">i2").reshape(1201, 1201).astype(np.float64)


def relative_error(u: np.ndarray, exact: np.ndarray) -> np.ndarray:
    mask = exact > 0
    return np.abs(u[mask] - exact[mask]) / exact[mask]


@pytest.fixture(scope="module")
def pygeodesic() -> Any:
    """The exact polyhedral geodesic (MMP) of pygeodesic, a test-only reference."""
    return pytest.importorskip(
        "pygeodesic.geodesic", reason="exact reference: pip install pygeodesic"
    )


@pytest.fixture(scope="module")
def plane() -> Mesh:
    """81 x 61 vertices, 10 m grid, flat."""
    return grid_mesh(np.zeros((61, 81)), 10.0)


# -- plane -------------------------------------------------------------------------------


def test_plane_point_source_is_euclidean(plane: Mesh) -> None:
    source = 30 * 81 + 35
    exact = np.linalg.norm(plane.vertices - plane.vertices[source], axis=1)
    u = GeodesicSolver(plane).distance_m([source])
    assert u[source] == 0.0
    assert relative_error(u, exact).mean() < 0.005
    assert relative_error(u, exact).max() < 0.03
    # Never shorter than the straight line (up to the float32 geometry).
    assert (u >= exact * (1 - 1e-6)).all()


def test_blocked_vertices_are_gone_round(plane: Mesh) -> None:
    """A wall x = 400 m from y = 0 to 450 m: behind it the distance runs round its end."""
    x, y = plane.vertices[:, 0], plane.vertices[:, 1]
    wall = (np.abs(x - 400.0) < 1.0) & (y <= 450.0)
    source = int(np.argmin(np.hypot(x - 300.0, y - 100.0)))
    u = GeodesicSolver(plane).distance_m([source], blocked=wall)
    assert np.isinf(u[wall]).all()
    corner = (400.0, 460.0)  # the wave turns round the wall's end, one row above it
    behind = (np.abs(y - 100.0) < 1.0) & (np.abs(x - 500.0) < 1.0)
    exact = np.hypot(corner[0] - 300.0, corner[1] - 100.0) + np.hypot(500.0 - 400.0, 460.0 - 100.0)
    assert u[behind][0] == pytest.approx(exact, rel=0.03)
    assert u[behind][0] > 1.5 * 200.0  # the straight 200 m is cut off
    free = GeodesicSolver(plane).distance_m([source])
    assert free[behind][0] == pytest.approx(200.0, rel=0.01)
    with pytest.raises(InvalidInputError, match="one flag per vertex"):
        GeodesicSolver(plane).distance_m([source], blocked=wall[:-1])


def test_heap_ordered_limit_is_exact_on_a_plane(plane: Mesh) -> None:
    # With tiny groups the march is ordinary fast marching, whose virtual-source update
    # reproduces planar point-source distances exactly.
    source = 30 * 81 + 35
    exact = np.linalg.norm(plane.vertices - plane.vertices[source], axis=1)
    u = GeodesicSolver(plane, group_width=0.01).distance_m([source])
    np.testing.assert_allclose(u, exact, rtol=1e-6, atol=1e-6)


def test_tilted_plane_is_euclidean_in_3d() -> None:
    rows, cols = np.indices((50, 60), dtype=np.float64)
    mesh = grid_mesh(0.3 * cols * 20.0 + 0.1 * rows * 20.0, 20.0)
    exact = np.linalg.norm(mesh.vertices - mesh.vertices[0], axis=1)
    u = geodesic_distance_m(mesh, [0])
    assert relative_error(u, exact).mean() < 0.005


def test_point_inside_a_face(plane: Mesh) -> None:
    solver = GeodesicSolver(plane)
    face = 2000
    bary = np.array([[0.2, 0.5, 0.3]])
    point = bary @ plane.vertices[plane.faces[face]]
    exact = np.linalg.norm(plane.vertices - point, axis=1)
    u = solver.distance_to_points_m([face], bary)
    assert relative_error(u, exact).mean() < 0.005
    np.testing.assert_allclose(u[plane.faces[face]], exact[plane.faces[face]], atol=1e-9)


def test_non_uniform_tin_with_a_hole() -> None:
    """A random Delaunay TIN of a plane with a round hole: Euclidean where visible."""
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(7)
    xy = np.vstack([rng.uniform(0, 1000, (3000, 2)), [[0, 0], [1000, 0], [0, 1000], [1000, 1000]]])
    ring = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    xy = np.vstack([xy, 500 + 120 * np.c_[np.cos(ring), np.sin(ring)]])  # the hole's rim
    faces = Delaunay(xy).simplices
    centre, radius = np.array([500.0, 500.0]), 120.0
    keep = np.linalg.norm(xy[faces].mean(axis=1) - centre, axis=1) > radius
    mesh = Mesh(vertices=np.c_[xy, np.zeros(len(xy))], faces=faces[keep])
    source = int(np.argmin(np.linalg.norm(xy - [150.0, 500.0], axis=1)))
    u = GeodesicSolver(mesh).distance_m([source])
    euclid = np.linalg.norm(mesh.vertices - mesh.vertices[source], axis=1)
    # Closest approach of each source-vertex segment to the hole centre.
    s = xy[source]
    d = xy - s
    t = np.clip(((centre - s) @ d.T) / np.maximum((d * d).sum(axis=1), 1e-12), 0, 1)
    miss = np.linalg.norm(s + t[:, None] * d - centre, axis=1)
    on_mesh = np.isfinite(u)
    visible = on_mesh & (miss > radius + 15.0)
    shadow = on_mesh & (miss < radius - 15.0) & (xy[:, 0] > 700.0)
    assert visible.sum() > 1000 and shadow.sum() > 50
    assert relative_error(u[visible], euclid[visible]).mean() < 0.01
    # Behind the hole the path goes round it: at least the tangent-and-arc length.
    dist_c = np.linalg.norm(xy[shadow] - centre, axis=1)
    ds = np.linalg.norm(s - centre)
    tangent = np.sqrt(ds**2 - radius**2) + np.sqrt(dist_c**2 - radius**2)
    angle = np.arccos(np.clip(((xy[shadow] - centre) @ (s - centre)) / (dist_c * ds), -1, 1))
    arc = radius * (angle - np.arccos(radius / ds) - np.arccos(radius / dist_c))
    around = tangent + np.maximum(arc, 0)
    assert (u[shadow] >= 0.99 * around).all()
    assert np.mean(u[shadow] / around - 1) < 0.02


# -- sphere ------------------------------------------------------------------------------


def test_sphere_great_circle() -> None:
    import trimesh

    radius_m = 1000.0
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=radius_m)
    mesh = Mesh(vertices=sphere.vertices, faces=sphere.faces)
    unit = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    exact = radius_m * np.arccos(np.clip(unit @ unit[0], -1, 1))
    u = GeodesicSolver(mesh).distance_m([0])
    rel = relative_error(u, exact)
    assert rel.mean() < 0.01
    antipode = exact > 0.95 * np.pi * radius_m
    assert relative_error(u[antipode], exact[antipode]).mean() < 0.01


# -- line sources ------------------------------------------------------------------------


def test_polyline_band_on_a_plane(plane: Mesh) -> None:
    """Distance to a bent polyline: accurate to < 0.05 rho_e within rho_o = 4 rho_e."""
    line = np.array([[52.0, 13.0, 0.0], [301.0, 347.0, 0.0], [733.0, 421.0, 0.0]])
    u = GeodesicSolver(plane).distance_to_polylines_m([line])
    xy = plane.vertices
    exact = np.min([_segment_distance(xy, a, b) for a, b in itertools.pairwise(line)], axis=0)
    rho_e = plane.mean_edge_length_m
    band = exact < 4 * rho_e
    assert band.sum() > 300
    assert np.abs(u - exact)[band].mean() < 0.05 * rho_e
    assert (u >= 0).all()
    assert relative_error(u, exact).mean() < 0.01


def test_a_polyline_and_its_segments_apart_give_the_same_field(plane: Mesh) -> None:
    # Consecutive segments share their end samples once, measured to both segments; a
    # line given as separate two-point pieces samples every end twice. The fields must
    # be bit-identical (the march starts from the smaller offset either way).
    rng = np.random.default_rng(8)
    x = np.cumsum(rng.uniform(5.0, 60.0, 40)) + 30.0
    line = np.column_stack([x, 300.0 + np.cumsum(rng.normal(0.0, 25.0, 40)), np.zeros(40)])
    solver = GeodesicSolver(plane)
    whole = solver.distance_to_polylines_m([line, line[[5]]])  # and a single point
    apart = solver.distance_to_polylines_m([*itertools.pairwise(line), line[[5]]])
    np.testing.assert_array_equal(whole, apart)
    assert np.isfinite(whole).all()


def test_polyline_along_an_oblique_ridge() -> None:
    """A straight crest on z = H exp(-s^2 / 2 sigma^2): the distance is the profile's arc length.

    The surface is a generalised cylinder (developable), so the geodesic distance from
    the crest line is the arc length of the height profile across it.
    """
    h_m, sigma_m, cell_m = 25.0, 80.0, 20.0
    normal = np.array([np.cos(0.4), np.sin(0.4)])
    rows, cols = np.indices((61, 61), dtype=np.float64)
    x, y = cols * cell_m, (60 - rows) * cell_m
    across = (x - 600.0) * normal[0] + (y - 600.0) * normal[1]
    mesh = grid_mesh(h_m * np.exp(-(across**2) / (2 * sigma_m**2)), cell_m)
    along = np.array([-normal[1], normal[0]])
    t = np.linspace(-900.0, 900.0, 400)
    crest = np.c_[600.0 + t * along[0], 600.0 + t * along[1], np.full_like(t, h_m)]
    u = GeodesicSolver(mesh).distance_to_polylines_m([crest])
    s = (mesh.vertices[:, 0] - 600.0) * normal[0] + (mesh.vertices[:, 1] - 600.0) * normal[1]
    fine = np.linspace(0.0, 1.2 * np.abs(s).max(), 20001)
    slope = -fine / sigma_m**2 * h_m * np.exp(-(fine**2) / (2 * sigma_m**2))
    step = np.hypot(np.diff(fine), np.diff(fine) * 0.5 * (slope[1:] + slope[:-1]))
    arc = np.concatenate([[0.0], np.cumsum(step)])
    exact = np.interp(np.abs(s), fine, arc)
    rho_e = mesh.mean_edge_length_m
    band = exact < 4 * rho_e
    assert band.sum() > 300
    assert np.abs(u - exact)[band].mean() < 0.05 * rho_e


def test_vertex_line_sources_against_exact(
    shared_dem: Callable[[str], Path], pygeodesic: Any
) -> None:
    mesh = grid_mesh(srtm(shared_dem(SRTM))[300:400, 300:400], SRTM_SPACING_M)
    cells = mesh.vertex_cell
    assert cells is not None
    row, col = divmod(cells, 100)
    sources = np.flatnonzero((np.abs(row - col * 0.6 - 20) < 0.5) | ((col == 70) & (row > 40)))
    exact, _ = pygeodesic.PyGeodesicAlgorithmExact(mesh.vertices, mesh.faces).geodesicDistances(
        sources.astype(np.int32), None
    )
    # A set of vertices is many point sources: the virtual point-source update would
    # invent sources between them (measured: 0.10 rho_e too short in the band); the
    # plane-wave update is used. Measured 0.061 rho_e in the band, 1.4 % overall (the
    # near field of a vertex staircase); polylines (test above) meet 0.05 rho_e.
    u = GeodesicSolver(mesh).distance_m(sources, front="plane")
    assert (u[sources] == 0).all()
    rho_e = mesh.mean_edge_length_m
    band = (exact > 0) & (exact < 4 * rho_e)
    assert np.abs(u - exact)[band].mean() < 0.075 * rho_e
    assert relative_error(u, exact).mean() < 0.02


# -- real terrain ------------------------------------------------------------------------


def test_real_patch_against_exact_polyhedral_geodesic(
    shared_dem: Callable[[str], Path], pygeodesic: Any
) -> None:
    mesh = grid_mesh(srtm(shared_dem(SRTM))[300:421, 300:421], SRTM_SPACING_M)
    source = 60 * 121 + 60
    exact, _ = pygeodesic.PyGeodesicAlgorithmExact(mesh.vertices, mesh.faces).geodesicDistances(
        np.array([source], dtype=np.int32), None
    )
    u = GeodesicSolver(mesh).distance_m([source])
    assert u[source] == 0 and (u >= 0).all()
    assert relative_error(u, exact).mean() < 0.01  # measured 0.2 %
    chord = np.linalg.norm(mesh.vertices - mesh.vertices[source], axis=1)
    assert (u >= chord * (1 - 1e-3)).all()


def test_tin_with_holes_against_exact(shared_dem: Callable[[str], Path], pygeodesic: Any) -> None:
    z = srtm(shared_dem(SRTM))[500:620, 500:620]
    rows, cols = np.indices(z.shape)
    valid = ~((np.hypot(rows - 60, cols - 80) < 9) | ((rows > 20) & (rows < 30) & (cols < 50)))
    terrain = Terrain.from_grid(z, SRTM_SPACING_M, valid=valid)
    mesh = build_mesh(terrain, MeshParams(smooth_m=0, simplify_m=10.0))
    assert mesh.n_vertices < 0.6 * z.size  # really non-uniform
    source = int(np.argmin(np.linalg.norm(mesh.vertices[:, :2] - [3000.0, 5000.0], axis=1)))
    exact, _ = pygeodesic.PyGeodesicAlgorithmExact(mesh.vertices, mesh.faces).geodesicDistances(
        np.array([source], dtype=np.int32), None
    )
    u = GeodesicSolver(mesh).distance_m([source])
    reached = np.isfinite(u)
    assert reached.sum() > 0.99 * mesh.n_vertices
    assert relative_error(u[reached], exact[reached]).mean() < 0.01


def test_far_end_of_a_tile_long_band(shared_dem: Callable[[str], Path], pygeodesic: Any) -> None:
    """The far field, 1,700 edge lengths out along the tile's diagonal (spec section 9)."""
    z = srtm(shared_dem(SRTM))
    rows, cols = np.indices(z.shape)
    mesh = grid_mesh(z, SRTM_SPACING_M, valid=np.abs(rows - cols) <= 10)
    source = 0  # the north-west corner cell
    exact, _ = pygeodesic.PyGeodesicAlgorithmExact(mesh.vertices, mesh.faces).geodesicDistances(
        np.array([source], dtype=np.int32), None
    )
    u = GeodesicSolver(mesh).distance_m([source])
    far = exact > 0.8 * exact.max()
    assert relative_error(u, exact).mean() < 0.01
    assert relative_error(u[far], exact[far]).mean() < 0.01


@pytest.mark.slow
def test_far_corner_of_the_full_tile(shared_dem: Callable[[str], Path], pygeodesic: Any) -> None:
    """Full 1201 x 1201 tile: the corner-to-corner distance within 1 % of the exact one.

    Reference: the exact geodesic on the diagonal band of +-30 cells, an upper bound of the
    full mesh's exact distance that equals it when the geodesic stays in the band.
    """
    z = srtm(shared_dem(SRTM))
    rows, cols = np.indices(z.shape)
    band = grid_mesh(z, SRTM_SPACING_M, valid=np.abs(rows - cols) <= 30)
    reference_m, _ = pygeodesic.PyGeodesicAlgorithmExact(
        band.vertices, band.faces
    ).geodesicDistance(0, band.n_vertices - 1)
    full = grid_mesh(z, SRTM_SPACING_M)
    u = GeodesicSolver(full).distance_m([0])
    assert np.isfinite(u).all() and u.min() == 0
    assert abs(u[-1] / reference_m - 1) < 0.01
    chord = np.linalg.norm(full.vertices[-1] - full.vertices[0])
    assert u[-1] > chord


# -- bounds, hooks, errors ---------------------------------------------------------------


def test_bounded_queries_match_the_full_one(plane: Mesh) -> None:
    solver = GeodesicSolver(plane)
    full = solver.distance_m([0])
    bounded = solver.distance_m([0], max_distance_m=250.0)
    reached = np.isfinite(bounded)
    assert (full[~reached] > 250.0).all()
    assert (full[reached] <= 250.0 + solver.group_delta_m).all()
    np.testing.assert_array_equal(bounded[reached], full[reached])
    target = 20 * 81 + 30
    until = solver.distance_m([0], until_reached=[target], beyond_m=30.0)
    assert until[target] == full[target]
    assert np.isfinite(until).sum() < plane.n_vertices
    assert (until[np.isfinite(until)] <= full[target] + 30.0 + solver.group_delta_m).all()


def test_multi_source_is_the_minimum(plane: Mesh) -> None:
    solver = GeodesicSolver(plane)
    a, b = solver.distance_m([100]), solver.distance_m([4000])
    both = solver.distance_m([100, 4000])
    np.testing.assert_allclose(both, np.minimum(a, b), rtol=0.01)
    offset = solver.distance_m([100], initial_m=[25.0])
    assert offset[100] == 25.0
    # A head start is read as a virtual source 25 m further back, not as an exact
    # Dijkstra offset: within a fifth of the head start of a + 25 (measured 3.5 m).
    assert (offset >= a - 1e-6).all()
    assert np.abs(offset - a - 25.0).max() < 5.0


def test_disconnected_part_stays_unreached() -> None:
    valid = np.ones((20, 30), dtype=bool)
    valid[:, 14:16] = False
    mesh = grid_mesh(np.zeros((20, 30)), 10.0, valid=valid)
    u = GeodesicSolver(mesh).distance_m([0])
    assert np.isinf(u[mesh.vertices[:, 0] > 150.0]).all()
    assert np.isfinite(u[mesh.vertices[:, 0] < 130.0]).all()


def test_should_stop_raises_timeout(plane: Mesh) -> None:
    with pytest.raises(PlanningTimeout, match="geodesic"):
        GeodesicSolver(plane).distance_m([0], should_stop=lambda: True)


@pytest.mark.parametrize(
    ("sources", "kwargs"),
    [
        ([], {}),
        ([-1], {}),
        ([10**9], {}),
        ([1.5], {}),
        ([0, 1], {"initial_m": [0.0]}),
        ([0], {"initial_m": [-1.0]}),
        ([0], {"max_distance_m": -5.0}),
        ([0], {"until_reached": [10**9]}),
    ],
)
def test_bad_queries_are_rejected(
    plane: Mesh, sources: list[float], kwargs: dict[str, object]
) -> None:
    with pytest.raises(InvalidInputError):
        GeodesicSolver(plane).distance_m(sources, **kwargs)


def test_bad_group_width_is_rejected(plane: Mesh) -> None:
    with pytest.raises(InvalidInputError):
        GeodesicSolver(plane, group_width=0.0)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def test_polyline_segments_of_many_lines_are_each_lines_own() -> None:
    """All lines' segments at once: each line's pairs, a point alone paired with itself."""
    from planner.geodesic import _polyline_segments

    rng = np.random.default_rng(21)
    lines = [rng.normal(0.0, 100.0, (int(n), 3)) for n in rng.choice([1, 2, 3, 7, 40], 200)]
    starts, ends, follows = _polyline_segments(lines)
    want_s, want_e, want_f = [], [], []
    for line in lines:
        pts = np.vstack([line, line]) if len(line) == 1 else line
        want_s.append(pts[:-1])
        want_e.append(pts[1:])
        want_f.append(np.arange(len(pts) - 1) > 0)
    np.testing.assert_array_equal(starts, np.concatenate(want_s))
    np.testing.assert_array_equal(ends, np.concatenate(want_e))
    np.testing.assert_array_equal(follows, np.concatenate(want_f))
    for bad, why in (
        ([], "at least one polyline point"),
        ([np.zeros((2, 3)), np.zeros((0, 3))], "at least one point"),
        ([np.array([[0.0, 0.0, np.nan]])], "finite"),
    ):
        with pytest.raises(InvalidInputError, match=why):
            _polyline_segments(bad)
