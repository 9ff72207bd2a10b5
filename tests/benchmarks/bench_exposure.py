"""Exposure: what the covert tactic buys against line of sight, and what it costs in time.

Run with ``make bench`` (or ``pytest tests/benchmarks/bench_exposure.py -m bench -s``).

Prints, on the shipped demo DEM and the shared real DEMs, for random endpoint pairs
(seed 5, a 2 m vehicle, no slope limit so every pair has a path):

- without observers: the covert route's exposure to the report's seeded random
  observers against the straight line's (share of pairs where it is lower, mean ratio);
- with three observers that see most of the straight line: the observer-aware route's
  exposure to them against the straight line's (share of pairs at most 0.3 of it), its
  length against the straight length, and whether it reached the goal;
- timings: one viewshed of a 1201 x 1201 tile, a cold plan of a full tile with and
  without the exposure grade, and a warm plan with three observers.
"""

from __future__ import annotations

import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from planner import read_terrain
from planner.errors import NoPathError
from planner.params import ExposureParams, SearchParams
from planner.pipeline import TerrainModel, plan_path, prepare_terrain
from planner.pipeline_types import PlanRequest
from planner.types import Terrain
from planner.visibility import Observer, SightGrid, line_of_sight, viewshed
from tests.benchmarks.terrains import shipped_terrains

pytestmark = [pytest.mark.bench, pytest.mark.timeout(3600)]

PAIRS = int(os.environ.get("RIDGEVALLEY_BENCH_PAIRS", "10"))
FREE = SearchParams(max_slope_deg=90.0)


def _terrains(shared_dem_dir: Path) -> dict[str, Terrain]:
    return shipped_terrains(shared_dem_dir, with_srtm_tile=False)


def _pairs(
    model: TerrainModel, rng: np.random.Generator, n: int
) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """`n` random pairs on valid ground, at least a third of the tile apart."""
    grid = model.sight_grid
    xy = model.mesh.vertices[:, :2]
    lo, hi = np.percentile(xy, 10, axis=0), np.percentile(xy, 90, axis=0)
    out = []
    while len(out) < n:
        a, b = rng.uniform(lo, hi), rng.uniform(lo, hi)
        if np.hypot(*(b - a)) < 0.3 * np.hypot(*(hi - lo)):
            continue
        if not grid.inside(grid.index_of(np.array([a, b]))).all():
            continue
        out.append(((float(a[0]), float(a[1])), (float(b[0]), float(b[1]))))
    return out


def _watchers(
    model: TerrainModel, line: np.ndarray, rng: np.random.Generator
) -> tuple[Observer, ...]:
    """Three observers (of 200 random candidates) that together see most of `line`."""
    grid = model.sight_grid
    h, w = grid.shape
    rc = np.column_stack([rng.uniform(0, h - 1, 600), rng.uniform(0, w - 1, 600)])
    rc = rc[grid.inside(rc)][:200]
    candidates = tuple(Observer(tuple(p), eye_m=2.0) for p in grid.local_of(rc))  # type: ignore[arg-type]
    seen = line_of_sight(grid, candidates, line[:: max(1, len(line) // 300)])
    chosen: list[int] = []
    covered = np.zeros(seen.shape[1], dtype=bool)
    for _ in range(3):  # greedy cover
        gain = (seen & ~covered).sum(axis=1)
        gain[chosen] = -1
        best = int(np.argmax(gain))
        chosen.append(best)
        covered |= seen[best]
    return tuple(replace(candidates[i], label=f"watcher {k + 1}") for k, i in enumerate(chosen))


def test_covert_exposure(shared_dem_dir: Path) -> None:
    print(f"\ncovert vs straight: exposure on {PAIRS} random pairs per DEM (seed 5, 2 m vehicle)")
    print("  no observers: share of pairs where the covert route is seen less than the")
    print("  straight line, mean and median of the ratio, ratio of the mean shares;")
    print("  3 watchers: share of pairs at <= 0.3 of the straight line's exposure to them")
    print("  and <= 2x its length, mean exposure ratio, longest route / straight length,")
    print("  pairs that reached the goal")
    print(
        f"{'terrain':30s} {'lower':>6s} {'mean':>6s} {'median':>7s} {'means':>6s}   "
        f"{'ok':>6s} {'ratio':>6s} {'length':>7s} {'reached':>7s}"
    )
    for name, terrain in _terrains(shared_dem_dir).items():
        model = prepare_terrain(terrain)
        rng = np.random.default_rng(5)
        ratios, given, lengths, reached = [], [], [], 0
        for start, goal in _pairs(model, rng, PAIRS):
            request = PlanRequest(start_xy_m=start, goal_xy_m=goal, params=FREE)
            try:
                path = plan_path(model, request)
            except NoPathError:
                continue
            mine, straight = path.report.exposure, path.baselines["straight"].exposure
            assert mine is not None and straight is not None
            ratios.append((mine.seen_share, straight.seen_share))
            line = path.baseline_xyz_m["straight"][:, :2]
            watchers = _watchers(model, line, rng)
            try:
                aware = plan_path(model, replace(request, observers=watchers))
            except NoPathError:
                continue
            reached += 1
            a, b = aware.report.observer_exposure, aware.baselines["straight"].observer_exposure
            assert a is not None and b is not None
            given.append(a.seen_share / max(b.seen_share, 1e-9))
            lengths.append(aware.report.length_m / aware.baselines["straight"].length_m)
        pairs = np.array(ratios)
        mine_s, straight_s = pairs[:, 0], pairs[:, 1]
        seen = straight_s > 0  # a ratio needs a straight line somebody sees
        r = mine_s[seen] / straight_s[seen]
        g, stretch = np.array(given), np.array(lengths)
        joint = np.mean((g <= 0.3) & (stretch <= 2.0))  # the three conditions at once
        print(
            f"{name:30s} {np.mean(mine_s < straight_s):6.0%} {r.mean():6.2f} "
            f"{np.median(r):7.2f} {mine_s.mean() / straight_s.mean():6.2f}   "
            f"{joint:6.0%} {g.mean():6.2f} {np.max(lengths):6.2f}x "
            f"{reached:3d}/{len(ratios)}"
        )


def test_exposure_timings(shared_dem_dir: Path) -> None:
    path = shared_dem_dir / "N00E010.hgt"
    if not path.is_file():
        pytest.skip(f"{path} is not there (the shared DEMs sit beside the repository)")
    terrain = read_terrain(path.read_bytes(), name=path.name)
    assert isinstance(terrain, Terrain)
    grid = SightGrid.from_terrain(terrain)
    h, w = grid.shape
    print(f"\nexposure timings on {path.name} ({h} x {w})")
    for rc in ((h // 2, w // 2), (5, 5)):
        observer = Observer(tuple(grid.local_of(np.array([rc], float))[0]), eye_m=2.0)  # type: ignore[arg-type]
        times = []
        for _ in range(3):
            started = time.perf_counter()
            viewshed(grid, observer)
            times.append(time.perf_counter() - started)
        print(f"  viewshed from cell {rc}: {np.median(times):.3f} s (median of 3)")
    started = time.perf_counter()
    model = prepare_terrain(terrain)
    prepare_s = time.perf_counter() - started
    started = time.perf_counter()
    index = model.visibility  # the tile's visibility index: once per tile, then cached
    index_s = time.perf_counter() - started
    assert index.shape == (model.mesh.n_vertices,)
    start = tuple(grid.local_of(np.array([[h * 0.3, w * 0.2]]))[0])
    goal = tuple(grid.local_of(np.array([[h * 0.7, w * 0.8]]))[0])
    request = PlanRequest(start_xy_m=start, goal_xy_m=goal, params=FREE)  # type: ignore[arg-type]
    off = replace(request, exposure=ExposureParams(random_count=0))
    started = time.perf_counter()
    plan_path(model, off)  # builds the search graph and the point location too
    first_s = time.perf_counter() - started
    started = time.perf_counter()
    plan_path(model, off)
    plain_s = time.perf_counter() - started
    started = time.perf_counter()
    graded = plan_path(model, request)
    grade_s = time.perf_counter() - started - plain_s
    line = graded.baseline_xyz_m["straight"][:, :2]
    watchers = _watchers(model, line, np.random.default_rng(1))
    aware = replace(request, observers=watchers)
    started = time.perf_counter()
    plan_path(model, aware)
    cold_obs_s = time.perf_counter() - started
    started = time.perf_counter()
    plan_path(model, aware)
    warm_obs_s = time.perf_counter() - started
    cold = prepare_s + first_s  # a cold plan without anything exposure adds
    print(f"  cold plan without exposure: {cold:.2f} s (prepare {prepare_s:.2f} s)")
    print(
        f"  exposure adds {index_s + grade_s:.2f} s to it ({(index_s + grade_s) / cold:.0%}): "
        f"the visibility index {index_s:.2f} s (once per tile), the grade {grade_s:.2f} s"
    )
    print(
        f"  3 observers, viewsheds computed: {cold_obs_s:.2f} s; viewsheds kept: {warm_obs_s:.2f} s"
    )
