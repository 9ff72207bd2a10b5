"""Benchmark: the 1201 x 1201 SRTM tile from bytes to mesh (target < 2 s, < 1 GB).

Run with ``make bench`` (or ``pytest tests/benchmarks/bench_mesh.py -m bench -s``).
"""

from __future__ import annotations

import time
import tracemalloc
from pathlib import Path

import pytest

from planner import MeshParams, build_mesh, read_terrain

pytestmark = pytest.mark.bench


def _measure(data: bytes, params: MeshParams, repeats: int = 7) -> tuple[list[float], float, int]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        mesh = build_mesh(read_terrain(data, name="N00E010.hgt"), params)
        _ = mesh.mean_edge_length_m, mesh.vertex_normals, mesh.adjacency
        times.append(time.perf_counter() - start)
    tracemalloc.start()
    mesh = build_mesh(read_terrain(data, name="N00E010.hgt"), params)
    _ = mesh.mean_edge_length_m, mesh.vertex_normals, mesh.adjacency
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return sorted(times), peak / 2**20, mesh.n_vertices


def test_mesh_of_the_srtm_tile(shared_dem) -> None:
    data = Path(shared_dem("N00E010.hgt")).read_bytes()
    print()
    for label, params in [
        ("full grid", MeshParams()),
        ("TIN, 1 m error", MeshParams(simplify_m=1.0)),
        ("TIN, 5 m error", MeshParams(simplify_m=5.0)),
    ]:
        times, peak_mb, vertices = _measure(data, params)
        # This VM's fresh-memory page faults vary run to run (a 400 MB fill takes 0.2 to
        # 1.4 s): print the spread, not only one figure.
        print(
            f"SRTM 1201x1201 bytes -> mesh, {label:15s}: median {times[len(times) // 2]:5.2f} s, "
            f"best {times[0]:5.2f} s, worst {times[-1]:5.2f} s of {len(times)}; "
            f"peak {peak_mb:6.0f} MB (tracemalloc), {vertices:,} vertices"
        )
