"""Tactical terrain at the mission's scale: line density per resolution, auto-method share.

Run with ``make bench`` (or ``pytest tests/benchmarks/bench_tactical.py -m bench -s``).
Prints, for the shipped and the shared real DEMs: the selected feature scale, the line
density (km of line per km2) at the source resolution and at 3x coarser cells; how far
apart the covert paths planned on the two resolutions, and on the full grid and its
TIN, lie; and how often ``--method auto`` ends with the paper's descent on random
endpoint pairs (both tactics), with the reasons it fell back.
"""

from __future__ import annotations

import re
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from planner.errors import NoPathError, PointOffTerrainError
from planner.features import extract_features
from planner.mesh import block_mean
from planner.params import MeshParams, SearchParams
from planner.pipeline import TerrainModel, plan_path, prepare_terrain
from planner.pipeline_types import Method, PlanRequest
from planner.tactics import Tactic
from planner.types import Terrain
from tests.benchmarks.terrains import shipped_terrains
from tests.planner.planning_terrains import mean_gap_m

pytestmark = pytest.mark.bench

PAIRS = 10
PATH_PAIRS = 6


def _terrains(shared_dem_dir: Path) -> dict[str, Terrain]:
    return shipped_terrains(shared_dem_dir, with_srtm_tile=True)


def _density(terrain: Terrain) -> tuple[float, float, int]:
    lines = extract_features(terrain)
    area_km2 = terrain.valid.sum() * np.prod(terrain.spacing_m) / 1e6
    return lines.scale_m, float(lines.length_m.sum() / 1000 / area_km2), lines.n_lines


def test_line_density_per_resolution(shared_dem_dir: Path) -> None:
    print("\nfeature scale and line density (km of ridge + valley line per km2)")
    print(f"{'terrain':32s} {'cell':>6s} {'scale':>7s} {'lines':>6s} {'density':>8s} {'time':>6s}")
    for name, terrain in _terrains(shared_dem_dir).items():
        for factor in (1, 3):
            t = terrain if factor == 1 else block_mean(terrain, factor)
            started = time.perf_counter()
            scale, density, n = _density(t)
            cell = float(np.sqrt(np.prod(t.spacing_m)))
            print(
                f"{name:32s} {cell:5.0f}m {scale:6.0f}m {n:6d} {density:8.3f} "
                f"{time.perf_counter() - started:5.1f}s"
            )


def _pairs(model, rng):
    xy = model.mesh.vertices[:, :2]
    lo, hi = np.percentile(xy, 10, axis=0), np.percentile(xy, 90, axis=0)
    while True:
        start, goal = rng.uniform(lo, hi), rng.uniform(lo, hi)
        if np.hypot(*(goal - start)) > 0.3 * np.hypot(*(hi - lo)):
            yield (float(start[0]), float(start[1])), (float(goal[0]), float(goal[1]))


def test_auto_method_share(shared_dem_dir: Path) -> None:
    print(f"\n--method auto on {PAIRS} random pairs per tactic (seed 11, ground vehicle, 30 deg)")
    total, potential, rejected = 0, 0, 0
    # the descent's routes auto did not keep, beside the least-cost ones, by figures the
    # cost does not see: TPI on the raw heights (per tactic) and covert exposure
    judged: dict[str, list[tuple[float, float, float, float]]] = {t.value: [] for t in Tactic}
    for name, terrain in _terrains(shared_dem_dir).items():
        if terrain.elevation_m.size > 1_000_000:
            continue  # the full SRTM tile: see bench_plan.py
        model = prepare_terrain(terrain)
        rng = np.random.default_rng(11)
        pairs = _pairs(model, rng)
        for tactic in Tactic:
            used, reasons = Counter(), Counter()
            for _ in range(PAIRS):
                start, goal = next(pairs)
                request = PlanRequest(
                    start_xy_m=start,
                    goal_xy_m=goal,
                    tactic=tactic,
                    params=SearchParams(max_slope_deg=30.0),
                )
                try:
                    path = plan_path(model, request)
                except NoPathError:
                    used["no path"] += 1
                    continue
                used[path.method.value] += 1
                if path.descent:
                    used[f"  by the {path.descent} descent"] += 1
                if path.fallback_reason and "descent reached the goal" in path.fallback_reason:
                    rejected += 1
                    descent = plan_path(model, replace(request, method=Method.POTENTIAL))
                    judged[tactic.value].append(
                        (
                            descent.report.mean_relative_height_m,
                            path.report.mean_relative_height_m,
                            _seen(descent),
                            _seen(path),
                        )
                    )
                if path.fallback_reason:
                    # one key per kind of reason: numbers vary per pair
                    reasons[
                        re.sub(r"\d+(\.\d+)?", "N", path.fallback_reason.split(" (near")[0])
                    ] += 1
            total += sum(v for k, v in used.items() if not k.startswith(" "))
            potential += used[Method.POTENTIAL.value]
            print(f"  {name:30s} {tactic.value:8s} {dict(used)}  fell back: {dict(reasons)}")
    print(f"the paper's descent produced {potential} of {total} paths ({potential / total:.0%})")
    print(
        f"it reached the goal within the limits on {potential + rejected} of {total}; auto "
        f"took the least-cost path instead on {rejected}, where the descent's route cost more"
    )
    for tactic_name, rows in judged.items():
        if rows:
            tpi_d, tpi_g, seen_d, seen_g = np.mean(np.array(rows), axis=0)
            print(
                f"  those {len(rows)} {tactic_name} routes: mean TPI {tpi_d:+.1f} m (descent) "
                f"vs {tpi_g:+.1f} m (least-cost); seen {seen_d:.3f} vs {seen_g:.3f} of the route"
            )


def _seen(path) -> float:
    exposure = path.report.exposure
    return float("nan") if exposure is None else float(exposure.seen_share)


def test_covert_path_across_resolutions_and_meshes(shared_dem_dir: Path) -> None:
    # Issue 11's check: the covert path planned on the fine and on a 3x coarser version
    # of one terrain, and on the full grid and its 5 m TIN, should differ by under 5 % of
    # the straight length (mean distance between the paths). Aircraft first (no slope
    # limit: the network and the cost alone), then a ground vehicle at the default 25 deg,
    # where a coarser DEM also knows gentler slopes.
    print(f"\ncovert paths, {PATH_PAIRS} random pairs per DEM (seed 7), mean distance "
          "between the paths / straight length")  # fmt: skip
    for name, terrain in _terrains(shared_dem_dir).items():
        if terrain.elevation_m.size > 1_000_000:
            continue  # the full SRTM tile: see bench_plan.py
        fine = prepare_terrain(terrain)
        coarse = prepare_terrain(block_mean(terrain, 3))
        tin = prepare_terrain(terrain, mesh_params=MeshParams(simplify_m=5.0))
        print(f"  {name:30s} scale {fine.features.scale_m:4.0f} / {coarse.features.scale_m:4.0f} m")
        for slope_deg in (90.0, 25.0):
            if slope_deg < 90 and terrain.elevation_m.size > 500_000:
                # on Big Tujunga at 25 deg most random pairs cannot be driven, and a plan on
                # its full grid that ends in no_path takes 4-9 s; the demo shows the effect
                print(f"    max slope {slope_deg:2.0f} deg: not run on a DEM this large")
                continue
            started = time.perf_counter()
            gaps = _path_gaps(terrain, fine, coarse, tin, SearchParams(max_slope_deg=slope_deg))
            print(f"    max slope {slope_deg:2.0f} deg ({time.perf_counter() - started:5.1f} s)")
            for label, key in (("fine vs 3x coarser", "coarse"), ("full grid vs 5 m TIN", "tin")):
                g = np.array(gaps[key])
                print(f"      {label:22s} median {np.median(g):.3f}, mean {g.mean():.3f}, "
                      f"max {g.max():.3f}, under 0.05 in {np.mean(g < 0.05):.0%}")  # fmt: skip


def _path_gaps(
    terrain: Terrain,
    fine: TerrainModel,
    coarse: TerrainModel,
    tin: TerrainModel,
    params: SearchParams,
) -> dict[str, list[float]]:
    """Per pair, the fine path's mean distance to the coarse and the TIN path / straight."""
    rng = np.random.default_rng(7)
    xy = coarse.mesh.vertices[:, :2]
    lo, hi = np.percentile(xy, 10, axis=0), np.percentile(xy, 90, axis=0)
    step_m = 0.25 * float(np.sqrt(np.prod(terrain.spacing_m)))
    gaps: dict[str, list[float]] = {"coarse": [], "tin": []}
    while len(gaps["coarse"]) < PATH_PAIRS:
        a, b = rng.uniform(lo, hi), rng.uniform(lo, hi)
        straight_m = float(np.hypot(*(b - a)))
        if straight_m < 0.3 * float(np.hypot(*(hi - lo))):
            continue
        request = PlanRequest(
            start_xy_m=(float(a[0]), float(a[1])),
            goal_xy_m=(float(b[0]), float(b[1])),
            tactic=Tactic.COVERT,
            params=params,
        )
        try:
            on_fine, on_coarse, on_tin = (plan_path(m, request) for m in (fine, coarse, tin))
        except (NoPathError, PointOffTerrainError):
            continue
        gaps["coarse"].append(mean_gap_m(on_fine.xyz_m, on_coarse.xyz_m, step_m) / straight_m)
        gaps["tin"].append(mean_gap_m(on_fine.xyz_m, on_tin.xyz_m, step_m) / straight_m)
    return gaps
