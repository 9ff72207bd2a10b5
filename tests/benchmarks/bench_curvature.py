"""Curvature and ridge/valley benchmark (issue 3): accuracy against libigl, SRTM tile timing.

Run: ``.venv/bin/python -m pytest tests/benchmarks/bench_curvature.py -m bench -s``
(``libigl`` is a test-only extra: ``pip install libigl``; its comparison skips without it).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from planner.curvature import principal_curvatures
from planner.features import extract_features
from planner.mesh import build_mesh
from planner.params import MeshParams
from planner.terrain import read_terrain
from planner.types import FloatArray, Mesh, Terrain
from tests.planner.test_curvature import angle_deg, exact_curvature

pytestmark = pytest.mark.bench

CELL_M = 30.0
N = 512
# Analytic terrain: six sinusoid pairs, wavelengths 8..160 cells (240 m .. 4.8 km).
_WAVES = [
    (8.0, 6.0, 0.3),
    (13.0, 12.0, 1.1),
    (21.0, 25.0, 2.0),
    (40.0, 60.0, 0.7),
    (75.0, 120.0, 2.6),
    (160.0, 250.0, 1.7),
]


def analytic(x: FloatArray, y: FloatArray) -> FloatArray:
    """Height in metres of the synthetic terrain at local (x, y) metres."""
    z = np.zeros_like(x)
    for i, (cells, amp_m, phase) in enumerate(_WAVES):
        k = 2 * np.pi / (cells * CELL_M)
        angle = 0.7 * i + 0.3
        u = x * np.cos(angle) + y * np.sin(angle)
        v = -x * np.sin(angle) + y * np.cos(angle)
        z += amp_m * np.sin(k * u + phase) * np.cos(0.6 * k * v - phase)
    return z


def _median(run: Callable[[], object], repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def _errors(
    mesh: Mesh, k_max: FloatArray, k_min: FloatArray, t_max: FloatArray
) -> tuple[float, float]:
    """Median direction error (deg) where the curvatures differ, median relative error."""
    xy = mesh.vertices[:, :2]
    inside = ((xy > 10 * CELL_M) & (xy < (N - 11) * CELL_M)).all(axis=1)
    x, y = xy[inside, 0], xy[inside, 1]
    true_max, true_min, true_t, _ = exact_curvature(analytic, x, y)
    scale = np.abs(np.r_[true_max, true_min]).mean()
    distinct = (true_max - true_min) > 0.5 * scale  # directions are defined
    direction = np.median(angle_deg(t_max[inside], true_t)[distinct])
    rel = np.r_[np.abs(k_max[inside] - true_max), np.abs(k_min[inside] - true_min)]
    rel /= np.r_[np.abs(true_max), np.abs(true_min)] + 0.1 * scale
    return float(direction), float(np.median(rel))


def test_accuracy_against_libigl() -> None:
    xs = CELL_M * np.arange(N)
    x, y = np.meshgrid(xs, xs[::-1])
    mesh = build_mesh(Terrain.from_grid(analytic(x, y), CELL_M), MeshParams(smooth_m=0))
    rows = []
    for label, kwargs in (
        ("ours grid (auto)", {}),
        ("ours cubic fit 1-ring", {"method": "fit"}),
        ("ours cubic fit 2-ring", {"method": "fit", "rings": 2}),
    ):
        c = principal_curvatures(mesh, **kwargs)  # type: ignore[arg-type]
        seconds = _median(lambda kw=kwargs: principal_curvatures(mesh, **kw))  # type: ignore[arg-type]
        rows.append((label, seconds, *_errors(mesh, c.k_max_per_m, c.k_min_per_m, c.t_max)))
    try:
        import igl
    except ImportError:
        igl = None
    if igl is not None:
        v, f = np.ascontiguousarray(mesh.vertices), np.ascontiguousarray(mesh.faces)
        pd1, _, pv1, pv2, _ = igl.principal_curvature(v, f, radius=2)
        seconds = _median(lambda: igl.principal_curvature(v, f, radius=2))
        # libigl's sign follows its own normal orientation: score both readings, keep
        # the better (its directions do not depend on the sign).
        readings = [_errors(mesh, -pv2, -pv1, pd1), _errors(mesh, pv1, pv2, pd1)]
        best = min(readings, key=lambda r: r[1])
        rows.append(("libigl principal_curvature r=2", seconds, *best))
    print(f"\n512 x 512 analytic terrain ({mesh.n_vertices} vertices), medians of 3 runs:")
    for label, seconds, direction, rel in rows:
        text = f"  {label:32s} {seconds:6.2f} s  direction {direction:5.2f} deg  "
        print(text + f"curvature {100 * rel:5.1f} %")
    ours = rows[0]
    assert ours[2] < 5.0  # issue target: median direction error under 5 degrees


def test_srtm_tile_curvature_and_lines(shared_dem: Callable[[str], Path]) -> None:
    path = shared_dem("N00E010.hgt")
    terrain = read_terrain(path.read_bytes(), name=path.name)
    mesh = build_mesh(terrain, MeshParams())  # the planning mesh, for its size only
    seconds = []
    for _ in range(3):
        stamps: list[tuple[str, float]] = []
        start = time.perf_counter()
        # the lines are found on the raster at its feature scale, not on the mesh
        lines = extract_features(
            terrain, progress=lambda s, f, log=stamps: log.append((s, time.perf_counter()))
        )
        seconds.append(time.perf_counter() - start)
        stages = {s: round(t - start, 2) for s, t in stamps}
    text = (
        f"\nN00E010.hgt ({mesh.n_vertices} cells): scale, curvature + derivatives + lines "
        f"median {np.median(seconds):.2f} s of {np.round(seconds, 2).tolist()}; last run's "
        f"stage starts {stages}; {lines.n_lines} lines"
    )
    print(text)
    assert np.median(seconds) < 10.0  # issue target
