"""Benchmark: cold and warm plans on the 1201 x 1201 SRTM tile (issue 4 targets).

Cold: bytes -> mesh -> features -> obstacle fields -> path (target < 20 s, < 3 GB).
Warm: a new start and goal on the prepared tile (target < 1 s). Printed side by side with
potpourri3d's heat-method solver build and query on the same mesh.

Run with ``make bench`` or ``pytest tests/benchmarks/bench_plan.py -m bench -s``.
"""

from __future__ import annotations

import resource
import time
from pathlib import Path

import numpy as np
import pytest

from planner import MeshParams, PlanRequest, SearchParams, plan_path, prepare_terrain, read_terrain
from planner.errors import NoPathError, PointOffTerrainError

pytestmark = [pytest.mark.bench, pytest.mark.timeout(1800)]


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


@pytest.mark.parametrize(
    ("label", "mesh_params"),
    [("default: 5 m TIN", None), ("full grid", MeshParams())],
)
def test_cold_and_warm_plans_on_the_srtm_tile(shared_dem, label, mesh_params) -> None:
    data = Path(shared_dem("N00E010.hgt")).read_bytes()
    print(f"\n-- {label}")
    start = time.perf_counter()
    terrain = read_terrain(data, name="N00E010.hgt")
    model = prepare_terrain(terrain, mesh_params=mesh_params)
    prepared = time.perf_counter()
    rng = np.random.default_rng(3)
    xy = model.mesh.vertices[:, :2]
    lo, hi = np.percentile(xy, 5, axis=0), np.percentile(xy, 95, axis=0)

    def one_plan() -> tuple[float, str]:
        while True:
            a, b = rng.uniform(lo, hi), rng.uniform(lo, hi)
            request = PlanRequest(start_xy_m=tuple(a), goal_xy_m=tuple(b), params=SearchParams())
            t0 = time.perf_counter()
            try:
                path = plan_path(model, request)
            except (NoPathError, PointOffTerrainError):
                continue
            return time.perf_counter() - t0, path.method.value

    first, method = one_plan()
    cold = time.perf_counter() - start
    print(f"cold plan (read, mesh, features, fields, path): {cold:6.2f} s "
          f"(prepare {prepared - start:.2f} s, first path {first:.2f} s, {method}); "
          f"{model.mesh.n_vertices:,} vertices, {model.features.n_lines:,} lines")  # fmt: skip
    warm = [one_plan() for _ in range(5)]
    times = sorted(t for t, _ in warm)
    print(f"warm plan, new endpoints: median {times[2]:.2f} s, max {times[-1]:.2f} s "
          f"(methods {[m for _, m in warm]})")  # fmt: skip
    print(f"peak RSS of the process so far {_peak_rss_mb():,.0f} MB")
    if mesh_params is not None:
        return  # the peer once, on the default mesh

    # The peer: potpourri3d's fast marching on the same mesh (its heat method takes
    # minutes to factorise a 1.44 M-vertex mesh here: see bench_geodesic.py).
    import potpourri3d as pp3d

    t0 = time.perf_counter()
    marcher = pp3d.MeshFastMarchingDistanceSolver(model.mesh.vertices, model.mesh.faces)
    built = time.perf_counter() - t0
    t0 = time.perf_counter()
    marcher.compute_distance([[(0, [1.0, 0.0, 0.0])]])
    query = time.perf_counter() - t0
    print(f"potpourri3d fast marching, same mesh: build {built:.1f} s, one query {query:.2f} s")
