"""The planner on real DEMs: what each tactic buys over the shortest path, within limits.

For many random endpoint pairs on real ridge-and-valley terrain (the embedded USGS
Jacksboro DEM and crops of the shared SRTM tiles), covert paths must run lower and farther
from the ridges than the shortest path, surveillance paths higher and farther from the
valleys; every path keeps the slope limit, reaches the goal, and stays within a stated
factor of the shortest path's length.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from planner import read_terrain
from planner.errors import NoPathError
from planner.params import SearchParams
from planner.pipeline import plan_path, prepare_terrain
from planner.pipeline_types import Method, PlanRequest
from planner.search import arc_allowed
from planner.tactics import Tactic
from planner.types import Terrain

pytestmark = pytest.mark.slow

PAIRS = 10
SLOPE_LIMIT_DEG = 30.0
LENGTH_FACTOR = 1.6  # a tactical path is at most 60 % longer than the shortest drivable one


def crop(terrain: Terrain, rows: slice, cols: slice) -> Terrain:
    """A window of a real raster (same frame and georeference)."""
    return replace(
        terrain,
        elevation_m=terrain.elevation_m[rows, cols],
        valid=terrain.valid[rows, cols],
        x_m=terrain.x_m[rows, cols],
        y_m=terrain.y_m[rows, cols],
    )


def _jacksboro() -> Terrain:
    from matplotlib import cbook

    data = Path(cbook.get_sample_data("jacksboro_fault_dem.npz", asfileobj=False)).read_bytes()
    terrain = read_terrain(data, name="jacksboro_fault_dem.npz")
    assert isinstance(terrain, Terrain)
    return terrain


@pytest.fixture(scope="module", params=["jacksboro", "boulder", "bigtujunga"])
def model(request, shared_dem_dir):
    if request.param == "jacksboro":
        terrain = _jacksboro()
    elif request.param == "boulder":
        path = shared_dem_dir / "boulder_srtmgl3_3arcsec.asc"
        full = read_terrain(path.read_bytes(), name=path.name, crs="EPSG:4326")
        terrain = crop(full, slice(200, 500), slice(100, 400))  # foothills to the high peaks
    else:
        path = shared_dem_dir / "srtm_bigtujunga30m_utm11.tif"
        full = read_terrain(path.read_bytes(), name=path.name)
        terrain = crop(full, slice(150, 450), slice(300, 700))
    assert isinstance(terrain, Terrain)
    return request.param, prepare_terrain(terrain)


def _drivable(model, max_slope_deg: float) -> np.ndarray:
    """(V,) bool: the vertices of the largest region the chords within the limit connect."""
    ok = arc_allowed(model.mesh, model.graph, max_slope_deg=max_slope_deg, polygons=())
    n = model.mesh.n_vertices
    chords = coo_matrix((np.ones(int(ok.sum())), (model.graph.tails[ok], model.graph.heads[ok])),
                        shape=(n, n))  # fmt: skip
    _, label = connected_components(chords, directed=False)
    return label == np.bincount(label).argmax()


def _pairs(model, seed: int = 7, *, max_slope_deg: float = 90.0):
    """Random endpoint pairs 30 % of the tile apart, both in the largest drivable region.

    On steep tiles most random pairs are walled apart by the slope limit: the planner's
    ``NoPathError`` is then the true answer, tested elsewhere, and costs time here.
    """
    rng = np.random.default_rng(seed)
    xy = model.mesh.vertices[:, :2]
    lo, hi = np.percentile(xy, 10, axis=0), np.percentile(xy, 90, axis=0)
    drivable = _drivable(model, max_slope_deg)
    while True:
        start, goal = rng.uniform(lo, hi), rng.uniform(lo, hi)
        if np.hypot(*(goal - start)) <= 0.3 * np.hypot(*(hi - lo)):
            continue
        faces, _ = model.locator.locate(np.array([start, goal]))
        if (faces >= 0).all() and drivable[model.mesh.faces[faces]].all():
            yield tuple(start), tuple(goal)


@pytest.mark.parametrize("tactic", [Tactic.COVERT, Tactic.SURVEIL])
def test_tactics_buy_what_they_promise(model, tactic):
    name, prepared = model
    rho_e = prepared.mesh.mean_edge_length_m
    params = SearchParams(max_slope_deg=SLOPE_LIMIT_DEG)
    lower, farther, ratios, methods, tried = [], [], [], [], 0
    for start, goal in _pairs(prepared, max_slope_deg=SLOPE_LIMIT_DEG):
        if len(ratios) == PAIRS or tried > 4 * PAIRS:
            break
        tried += 1
        try:
            path = plan_path(
                prepared,
                PlanRequest(start_xy_m=start, goal_xy_m=goal, tactic=tactic, params=params),
            )
        except NoPathError:
            continue  # walled in by the slope limit: a true answer, not a failure
        np.testing.assert_allclose(path.xyz_m[0, :2], start, atol=1e-6)
        np.testing.assert_allclose(path.xyz_m[-1, :2], goal, atol=1e-6)
        assert path.report.max_slope_deg <= SLOPE_LIMIT_DEG + 1e-9
        # which method ran is recorded, and a fallback always says why
        assert path.method in (Method.POTENTIAL, Method.GLOBAL)
        assert (path.method is Method.GLOBAL) == (path.fallback_reason is not None)
        if "shortest_within_limits" not in path.baselines:
            # the descent found a way over faces within the limit where the global
            # planner's chords (each within it end to end) found none: no fair yardstick
            continue
        methods.append(path.method)
        shortest = path.baselines["shortest_within_limits"]  # the same limits: a fair yardstick
        lower.append(path.report.mean_relative_height_m < shortest.mean_relative_height_m)
        farther.append(path.report.mean_obstacle_distance_m > shortest.mean_obstacle_distance_m)
        ratios.append(path.report.length_m / shortest.length_m)
        assert shortest.length_m >= path.baselines["shortest"].length_m * 0.99
        assert np.hypot(*np.diff(path.xyz_m[:, :2], axis=0).T).max() < 3 * rho_e  # continuous
    assert len(ratios) >= PAIRS // 2, f"{name}: too few reachable pairs ({len(ratios)})"
    share_lower = float(np.mean(lower))
    if tactic is Tactic.COVERT:
        assert share_lower >= 0.8, (
            f"{name}: covert ran lower than the shortest path in {share_lower:.0%}"
        )
    else:
        assert share_lower <= 0.3, (
            f"{name}: surveil ran lower than the shortest path in {share_lower:.0%}"
        )
    assert np.mean(farther) >= 0.8, (
        f"{name}: farther from the avoided lines in {np.mean(farther):.0%}"
    )
    assert max(ratios) <= LENGTH_FACTOR
    # Which method ran, asserted so that a change is seen and the README's figure is
    # updated with it. Measured: the descent (passes opened, goal distance around the
    # walls) reaches the goal within the limits on about a third of these pairs, but its
    # routes cost 16-101 % more under the tactic's cost than the least-cost path, so
    # auto kept it on 1 of these 58 paths (a Boulder surveil pair).
    assert methods.count(Method.POTENTIAL) <= 2, f"{name}: {methods}"
