"""Geodesic distance on the full 1201 x 1201 SRTM tile, side by side with potpourri3d.

Run ``.venv/bin/python -m pytest tests/benchmarks/bench_geodesic.py -m bench -s``
(``-s`` shows the figures). Prints median wall seconds of build and query, peak RSS, and
the far-corner distance of each method, so the heat method's far-field loss shows.
"""

from __future__ import annotations

import resource
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner.geodesic import GeodesicSolver
from planner.mesh import build_mesh
from planner.params import MeshParams
from planner.types import Mesh, Terrain

pytestmark = pytest.mark.bench

REPEATS = 3


def _median_s(run: Callable[[], Any], repeats: int = REPEATS) -> tuple[float, Any]:
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = run()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def _peak_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # kB on Linux


@pytest.fixture(scope="module")
def tile(shared_dem: Callable[[str], Path]) -> Mesh:
    z = np.fromfile(shared_dem("N00E010.hgt"), dtype=">i2").reshape(1201, 1201).astype(np.float64)
    return build_mesh(Terrain.from_grid(z, (92.6, 92.6)), MeshParams(smooth_m=0))


@pytest.mark.timeout(1800)  # the heat method's factorisation alone takes minutes
def test_bench_geodesic_tile(tile: Mesh) -> None:
    corner, centre = 0, tile.n_vertices // 2
    far = tile.n_vertices - 1
    rows: list[tuple[str, float, float, float]] = []

    build_s, solver = _median_s(lambda: GeodesicSolver(tile), repeats=1)
    query_s, u = _median_s(lambda: solver.distance_m([corner]))
    rows.append(("ridgevalley group marching, corner source", build_s, query_s, u[far]))
    bounded_s, _ = _median_s(lambda: solver.distance_m([centre], until_reached=[corner + 600]))
    rows.append(("  bounded: goal at centre, stop 600 cells away", 0.0, bounded_s, np.nan))
    band_s, _ = _median_s(
        lambda: solver.distance_m([centre], max_distance_m=4 * tile.mean_edge_length_m * 1.5)
    )
    rows.append(("  bounded: obstacle band 1.5 rho_o", 0.0, band_s, np.nan))
    ridgevalley_gb = _peak_gb()

    pp3d = pytest.importorskip("potpourri3d")
    fmm_build_s, marcher = _median_s(
        lambda: pp3d.MeshFastMarchingDistanceSolver(tile.vertices, tile.faces), repeats=1
    )
    face0 = int(np.flatnonzero((tile.faces == corner).any(axis=1))[0])
    bary = (tile.faces[face0] == corner).astype(float).tolist()  # the corner as a point
    fmm_s, d_fmm = _median_s(lambda: np.ravel(marcher.compute_distance([[(face0, bary)]])))
    rows.append(("potpourri3d fast marching", fmm_build_s, fmm_s, d_fmm[far]))
    marcher = None  # free its memory before the heat method's factorisation
    heat_build_s, heat = _median_s(
        # use_robust=False: the intrinsic-Delaunay variant takes over 5 minutes here.
        lambda: pp3d.MeshHeatMethodDistanceSolver(tile.vertices, tile.faces, use_robust=False),
        repeats=1,
    )
    heat_s, d_heat = _median_s(lambda: heat.compute_distance(corner))
    rows.append(("potpourri3d heat method", heat_build_s, heat_s, d_heat[far]))

    lines = [
        f"\n1201 x 1201 tile: {tile.n_vertices:,} vertices, {len(tile.faces):,} faces, "
        f"median of {REPEATS} queries",
        f"{'method':58s} {'build s':>8s} {'query s':>8s} {'far corner m':>13s}",
    ]
    lines += [f"{name:58s} {b:8.2f} {q:8.3f} {d:13.1f}" for name, b, q, d in rows]
    lines.append(
        f"peak RSS: {ridgevalley_gb:.2f} GB after ridgevalley, {_peak_gb():.2f} GB after all"
    )
    print("\n".join(lines))
    assert np.isfinite(u).all()
