"""Line of sight, viewsheds and route exposure against oracles.

Oracles: a wall between observer and target; a paraboloid dome and a flat Earth with
known horizons; a brute-force walk along each sight line (with a bilinear written out
here, independent of the ``map_coordinates`` the planner reads the grid with) on random
crops of real DEMs; and the exact line of sight itself for the ray-fan viewshed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner.errors import PointOffTerrainError
from planner.exposure import random_observers
from planner.params import ExposureParams
from planner.types import Terrain
from planner.visibility import (
    EARTH_RADIUS_M,
    Observer,
    SightGrid,
    SightOptions,
    bilinear,
    exposure_of_route,
    line_of_sight,
    viewshed,
    visibility_index,
)


def grid_of(z: np.ndarray, cell: float = 10.0) -> SightGrid:
    return SightGrid.from_terrain(Terrain.from_grid(z, cell))


def at(grid: SightGrid, row: float, col: float) -> tuple[float, float]:
    x, y = grid.local_of(np.array([[row, col]]))[0]
    return float(x), float(y)


# -- exact line of sight -------------------------------------------------------------------


def test_a_wall_hides_what_is_behind_it_and_nothing_in_front() -> None:
    z = np.zeros((40, 100))
    z[:, 50] = 10.0  # a wall 10 m high along column 50
    grid = grid_of(z)
    observer = Observer(at(grid, 20, 10), eye_m=2.0)
    cols = np.arange(11, 100)
    targets = np.array([at(grid, 20, c) for c in cols])
    seen = line_of_sight(grid, (observer,), targets, SightOptions(target_m=2.0))[0]
    # in front of the wall (and its sloping foot at 49-50) in sight, behind it hidden ...
    assert seen[cols <= 49].all()
    # ... until the wall's shadow ends: the sight line over its top (10 m at column 50,
    # eye 2 m at column 10) clears a 2 m target only beyond column 50 + 40 * 8 / -8: never
    assert not seen[cols >= 51].any()
    tall = line_of_sight(grid, (Observer(at(grid, 20, 10), eye_m=20.0),), targets)[0]
    # from 20 m the shadow behind a 10 m wall 40 cells away reaches 40 * 8 / 10 cells
    shadow = cols[(cols > 50) & ~tall]
    assert shadow.min() == 51 and abs(shadow.max() - (50 + 40 * 8 / 10)) <= 1


def test_the_horizon_of_a_dome_is_where_geometry_puts_it() -> None:
    radius_m, n, cell = 2000.0, 401, 10.0
    rows, cols = np.indices((n, n))
    r_m = np.hypot(rows - 200, cols - 200) * cell
    grid = grid_of(500.0 - r_m**2 / (2 * radius_m), cell)
    observer = Observer(at(grid, 200, 200), eye_m=2.0)
    horizon = 2 * np.sqrt(2 * radius_m * 2.0)  # eye 2 m, target 2 m: sqrt(2 R h) each
    xy = np.column_stack([grid.local_of(np.column_stack([rows.ravel(), cols.ravel()]))])
    seen = line_of_sight(grid, (observer,), xy)[0].reshape(n, n)
    assert seen[r_m < horizon - cell].all()
    assert not seen[r_m > horizon + cell].any()


def test_earth_curvature_puts_the_horizon_of_a_flat_tile_at_its_textbook_distance() -> None:
    grid = grid_of(np.zeros((301, 301)), 100.0)
    observer = Observer(at(grid, 150, 150), eye_m=2.0)
    far = np.array([at(grid, 150, 150 + k) for k in (90, 105)])  # 9 km and 10.5 km
    flat = line_of_sight(grid, (observer,), far)[0]
    assert flat.all()  # off by default: a flat tile is seen to its edge
    curved = line_of_sight(grid, (observer,), far, SightOptions(curvature_coefficient=1.0))[0]
    horizon = 2 * np.sqrt(2 * EARTH_RADIUS_M * 2.0)  # 10.1 km
    assert horizon == pytest.approx(10_102, abs=1)
    assert curved.tolist() == [True, False]
    # with visible-light refraction (k = 1/7) the horizon lies farther: 10.9 km
    refracted = line_of_sight(grid, (observer,), far, SightOptions(curvature_coefficient=0.85714))[
        0
    ]
    assert refracted.tolist() == [True, True]


def test_range_and_no_data() -> None:
    z = np.zeros((50, 50))
    valid = np.ones((50, 50), dtype=bool)
    valid[:, 40:] = False
    grid = SightGrid.from_terrain(Terrain.from_grid(z, 10.0, valid=valid))
    near, far, void = at(grid, 25, 20), at(grid, 25, 35), at(grid, 25, 45)
    observer = Observer(at(grid, 25, 10), eye_m=2.0, range_m=150.0)
    seen = line_of_sight(grid, (observer,), np.array([near, far, void]))[0]
    assert seen.tolist() == [True, False, False]  # 100 m in range, 250 m beyond, no data
    with pytest.raises(PointOffTerrainError, match="observer 1"):
        line_of_sight(grid, (Observer(void),), np.array([near]))
    with pytest.raises(PointOffTerrainError):
        viewshed(grid, Observer((-5000.0, 0.0)))


def _shared_crops(shared_dem_dir: Path) -> list[tuple[str, SightGrid]]:
    from planner import read_terrain

    out = []
    for name, crs in (
        ("srtm_bigtujunga30m_utm11.tif", None),
        ("boulder_srtmgl3_3arcsec.asc", "EPSG:4326"),
        ("N00E010.hgt", None),
    ):
        path = shared_dem_dir / name
        if not path.is_file():
            pytest.skip(f"{path} is not there (the shared DEMs sit beside the repository)")
        terrain = read_terrain(path.read_bytes(), name=name, crs=crs)
        assert isinstance(terrain, Terrain)
        out.append((name, SightGrid.from_terrain(terrain)))
    return out


def _bilinear_by_hand(z: np.ndarray, r: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The four corners of each point's cell, blended (points clamped to the grid)."""
    h, w = z.shape
    r, c = np.clip(r, 0, h - 1), np.clip(c, 0, w - 1)
    r0, c0 = np.minimum(np.floor(r).astype(int), h - 2), np.minimum(np.floor(c).astype(int), w - 2)
    u, v = r - r0, c - c0
    top = (1 - v) * z[r0, c0] + v * z[r0, c0 + 1]
    bottom = (1 - v) * z[r0 + 1, c0] + v * z[r0 + 1, c0 + 1]
    return (1 - u) * top + u * bottom


def test_bilinear_reads_the_grid_as_its_corners_blend() -> None:
    rng = np.random.default_rng(8)
    z = rng.normal(0, 100, (37, 53)).cumsum(axis=0)
    r, c = rng.uniform(-2, 38, (40, 30)), rng.uniform(-2, 54, (40, 30))  # some off the grid
    r[0, :3], c[0, :3] = 36.0, [52.0, 0.0, 17.5]  # on the last row and column
    got = bilinear(z, r, c)
    assert got.shape == r.shape and got.dtype == np.float64
    np.testing.assert_allclose(got, _bilinear_by_hand(z, r, c), rtol=1e-12, atol=1e-9)
    assert bilinear(z, 36.0, 52.0) == z[-1, -1]  # scalars, and the far corner exactly
    column = bilinear(z, r[:, :1], c[:1, :])  # (40, 1) with (1, 30): they broadcast
    np.testing.assert_allclose(column, _bilinear_by_hand(z, *np.broadcast_arrays(r[:, :1], c[:1])))
    assert bilinear(np.eye(3, dtype=bool), 0.5, 0.5) == 0.5  # a mask reads as its share


def _brute_force(grid: SightGrid, a: np.ndarray, b: np.ndarray, eye: float, tgt: float) -> bool:
    """Walk the sight line a -> b (row, col) at 64 samples per cell."""
    n = int(64 * np.abs(b - a).sum()) + 2
    t = np.linspace(0.0, 1.0, n)
    points = a[:, None] + t[None, :] * (b - a)[:, None]
    ground = _bilinear_by_hand(grid.z_m, points[0], points[1])
    za, zb = ground[0] + eye, ground[-1] + tgt
    return bool((ground[1:-1] - (za + t[1:-1] * (zb - za)) <= 1e-9).all())


def test_line_of_sight_equals_a_brute_force_walk_on_real_crops(shared_dem_dir: Path) -> None:
    rng = np.random.default_rng(4)
    for name, grid in _shared_crops(shared_dem_dir):
        h, w = grid.shape
        corner = rng.integers(0, [h - 120, w - 120])
        rc = corner + rng.uniform(0, 119, (60, 2))
        observers = tuple(Observer(at(grid, *p), eye_m=2.0) for p in rc[:6])
        targets = grid.local_of(rc[6:])
        exact = line_of_sight(grid, observers, targets)
        brute = np.array([[_brute_force(grid, o, t, 2.0, 2.0) for t in rc[6:]] for o in rc[:6]])
        # sampling can only miss a block, never invent one: where the exact line of
        # sight says visible, so does the walk ...
        assert not (exact & ~brute).any(), name
        # ... and it misses almost none (a grazing peak between two samples)
        assert (brute & ~exact).mean() <= 0.01, name
        assert 0.01 < exact.mean() < 0.95, name  # neither trivially open nor closed


def test_the_viewshed_agrees_with_the_exact_line_of_sight(shared_dem_dir: Path) -> None:
    rng = np.random.default_rng(9)
    for name, grid in _shared_crops(shared_dem_dir):
        h, w = grid.shape
        r0, c0 = rng.integers(0, [h - 200, w - 200])
        sub = SightGrid.from_positions(
            grid.z_m[r0 : r0 + 200, c0 : c0 + 200],
            grid.valid[r0 : r0 + 200, c0 : c0 + 200],
            *np.meshgrid(np.arange(200.0) * grid.cell_m[1], -np.arange(200.0) * grid.cell_m[0]),
        )
        observer = Observer(at(sub, 100.3, 99.6), eye_m=5.0)
        fan = viewshed(sub, observer)
        cells = np.indices((200, 200)).reshape(2, -1).T.astype(float)
        exact = line_of_sight(sub, (observer,), sub.local_of(cells))[0].reshape(200, 200)
        agree = (fan == exact).mean()
        assert agree >= 0.99, (name, agree)  # measured 0.997 on the demo
        assert 0.01 < exact.mean() < 0.98, name


def test_a_viewshed_in_range_is_cropped_to_its_range() -> None:
    rng = np.random.default_rng(2)
    z = np.cumsum(np.cumsum(rng.normal(size=(120, 120)), axis=0), axis=1) * 0.2
    grid = grid_of(z)
    unlimited = viewshed(grid, Observer(at(grid, 60, 60), eye_m=3.0))
    limited = viewshed(grid, Observer(at(grid, 60, 60), eye_m=3.0, range_m=300.0))
    rows, cols = np.indices(z.shape)
    inside = np.hypot(rows - 60, cols - 60) * 10.0 <= 300.0
    # the cropped fan has fewer rays, so cells grazing a horizon may read another one;
    # on this rough surface both agree with the exact line of sight on >= 97 % of cells
    # (measured 98.6 % uncropped, 97.7 % cropped)
    cells = np.indices(z.shape).reshape(2, -1).T.astype(float)
    exact = line_of_sight(grid, (Observer(at(grid, 60, 60), eye_m=3.0),), grid.local_of(cells))
    exact = exact[0].reshape(z.shape)
    assert (unlimited[inside] == exact[inside]).mean() >= 0.97
    assert (limited[inside] == exact[inside]).mean() >= 0.97
    assert not limited[~inside].any()


# -- exposure ------------------------------------------------------------------------------


def test_exposure_of_a_route_half_behind_a_wall() -> None:
    z = np.zeros((60, 120))
    z[30, 40:] = 30.0  # a wall along row 30 from column 40 east
    grid = grid_of(z)
    observer = Observer(at(grid, 10, 60), eye_m=2.0)  # north of the wall
    # a route along row 45 (south of the wall) from column 0 to column 119
    route = np.array([at(grid, 45, 0), at(grid, 45, 119)])
    exposure = exposure_of_route(grid, (observer,), route)
    # seen where the sight line passes west of the wall's end: columns up to about 25
    assert 0.15 < exposure.seen_share < 0.30
    assert exposure.longest_exposed_m == pytest.approx(exposure.exposed_m)
    assert exposure.stretches_m[0][0] == pytest.approx(0.0)
    assert exposure.per_observer_share == (pytest.approx(exposure.seen_share),)
    hidden = exposure_of_route(grid, (observer,), np.array([at(grid, 45, 60), at(grid, 45, 119)]))
    assert hidden.seen_share == 0.0 and hidden.stretches_m == ()


def test_random_observers_are_seeded_and_stand_on_valid_ground() -> None:
    valid = np.ones((100, 100), dtype=bool)
    valid[:, :30] = False
    grid = SightGrid.from_terrain(Terrain.from_grid(np.zeros((100, 100)), 10.0, valid=valid))
    params = ExposureParams(random_count=40)
    a, b = at(grid, 50, 35), at(grid, 50, 90)
    first = random_observers(grid, a, b, params)
    assert first == random_observers(grid, a, b, params) and len(first) == 40
    assert grid.inside(grid.index_of(np.array([o.xy_m for o in first]))).all()
    other = random_observers(grid, a, b, ExposureParams(random_count=40, random_seed=1))
    assert first != other
    span = np.hypot(b[0] - a[0], b[1] - a[1])
    xy = np.array([o.xy_m for o in first])
    t = np.clip((xy - a) @ (np.subtract(b, a)) / span**2, 0, 1)
    off = np.hypot(*(xy - (np.asarray(a) + t[:, None] * np.subtract(b, a))).T)
    assert off.max() <= 0.5 * span + 1e-6


def test_the_visibility_index_is_high_on_a_summit_and_low_in_a_pit() -> None:
    n = 121
    rows, cols = np.indices((n, n))
    cone = np.maximum(0.0, 60.0 - 3.0 * np.hypot(rows - 40, cols - 40))  # straight flanks
    pit = -40.0 * np.exp(-0.5 * (np.hypot(rows - 85, cols - 85) / 6.0) ** 2)
    grid = grid_of(cone + pit)
    index = visibility_index(grid, range_m=800.0, eye_m=2.0)
    assert index[40, 40] > 0.9  # a cone's top sees, and is seen from, all around
    assert index[85, 85] < 0.3  # the bottom of a pit is seen only from its rim
    assert index[5, 100] > 0.6  # the open plain: all but what the cone and pit hide
    assert ((index >= 0) & (index <= 1)).all()


def test_random_observers_keep_their_count_when_the_stadium_overhangs_the_tile() -> None:
    grid = grid_of(np.zeros((100, 100)))
    params = ExposureParams(random_count=100, random_spread=10.0)
    observers = random_observers(grid, at(grid, 10, 10), at(grid, 90, 90), params)
    assert len(observers) == 100  # the whole tile is in the stadium: found, not given up
    assert grid.inside(grid.index_of(np.array([o.xy_m for o in observers]))).all()


def test_no_data_does_not_look_hidden_to_the_visibility_index() -> None:
    from planner.exposure import tile_visibility
    from planner.mesh import build_mesh
    from planner.params import MeshParams

    valid = np.ones((120, 120), dtype=bool)
    valid[40:80, 40:80] = False  # a hole in a flat plane: every valid cell is in view
    terrain = Terrain.from_grid(np.zeros((120, 120)), 30.0, valid=valid)
    index = tile_visibility(SightGrid.from_terrain(terrain), build_mesh(terrain, MeshParams()))
    assert index.min() > 0.97  # measured 0.67 at the hole's edge before masking


def test_a_route_of_many_vertices_is_sampled_within_the_bound() -> None:
    grid = grid_of(np.zeros((100, 100)))
    x = np.linspace(0.0, 990.0, 3000)
    route = np.column_stack([x, np.full_like(x, 500.0)])
    exposure = exposure_of_route(grid, (Observer(at(grid, 10, 10)),), route, max_samples=500)
    assert exposure.samples <= 500 and exposure.seen_share == 1.0
