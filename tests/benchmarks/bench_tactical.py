"""Tactical terrain at the mission's scale: line density per resolution, auto-method share.

Run with ``make bench`` (or ``pytest tests/benchmarks/bench_tactical.py -m bench -s``).
Prints, for the shipped and the shared real DEMs: the selected feature scale, the line
density (km of line per km2) at the source resolution and at 3x coarser cells, and how
often ``--method auto`` ends with the paper's descent on random endpoint pairs (both
tactics), with the reasons it fell back.
"""

from __future__ import annotations

import re
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from planner.errors import NoPathError
from planner.features import extract_features
from planner.mesh import block_mean
from planner.params import SearchParams
from planner.pipeline import plan_path, prepare_terrain
from planner.pipeline_types import Method, PlanRequest
from planner.tactics import Tactic
from planner.types import Terrain
from tests.benchmarks.terrains import shipped_terrains

pytestmark = pytest.mark.bench

PAIRS = 10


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
