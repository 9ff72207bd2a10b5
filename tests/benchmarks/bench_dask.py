"""Benchmark: 40 plans on 4 tiles through the API, local pool against a 2-worker Dask cluster.

The same ``ridgevalley serve`` (uvicorn on 127.0.0.1, a fresh SQLite file each) is run
twice on this machine: once with its local pool of 2 worker processes, once pointed at a
``distributed.LocalCluster`` of 2 worker processes with 1 thread each (the same 2 cores).
Each run uploads 4 tiles (150 x 150-cell windows of the demo DEM, cold caches) and posts
40 plans at once (10 per tile, distinct endpoints, both tactics), then polls each to its
end. It prints, for both, the wall time, the throughput, each plan's latency from its POST
to ``done`` (median and p95) and, for Dask, the bytes the API host sent to the cluster;
the ratio is the overhead of the distributed path.

Run with ``make bench`` (or ``pytest tests/benchmarks/bench_dask.py -m bench -s``). The
Dask workers import the installed ridgevalley: run it on the checkout ``make install``
installed.
"""

from __future__ import annotations

import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.benchmarks.bench_service import _p95, _plan
from tests.service.conftest import local_lonlat
from tests.service.test_cli_serve import Server
from tests.service.test_replan import DATUM, Grid

distributed = pytest.importorskip("distributed", reason="the dask extra is not installed")
dask = pytest.importorskip("dask")

pytestmark = [pytest.mark.bench, pytest.mark.timeout(1200)]

PLANS = 40
WINDOWS = ((0, 0), (0, 250), (190, 0), (190, 250))  # north-west corners (row, col)
SIDE = 150


def _tiles(client: httpx.Client) -> list[dict[str, Any]]:
    tiles = []
    for row, col in WINDOWS:
        grid = Grid.demo(slice(row, row + SIDE), slice(col, col + SIDE))
        response = client.post(
            "/v1/tiles", content=grid.npz(),
            params={"name": f"demo-{row}-{col}.npz", "vertical_datum": DATUM},
        )  # fmt: skip
        assert response.status_code in (200, 201), response.text
        tiles.append(response.json())
    return tiles


def _body(tiles: list[dict[str, Any]], i: int) -> dict[str, object]:
    tile, k = tiles[i % len(tiles)], i // len(tiles)
    return {
        "tile_id": tile["id"], "method": "global", "profile": "ardupilot-copter",
        "tactic": "covert" if k % 2 else "surveil",
        "start": local_lonlat(tile, 0.15 + 0.02 * k, 0.2 + 0.04 * k),
        "goal": local_lonlat(tile, 0.85 - 0.02 * k, 0.75 - 0.03 * k),
    }  # fmt: skip


def _run(db: Path, env: dict[str, str]) -> dict[str, Any]:
    server = Server(db, env=env, workers=2).start()
    try:
        with server.client() as client:
            tiles = _tiles(client)
            started = time.perf_counter()
            with ThreadPoolExecutor(PLANS) as pool:
                results = list(pool.map(lambda i: _plan(client, _body(tiles, i)), range(PLANS)))
            wall_s = time.perf_counter() - started
            failed = [p.get("error") for _, p in results if p["status"] != "done"]
            assert not failed, failed
            executor = client.get("/v1/health").json()["executor"]
    finally:
        server.stop()
    latencies = [s for s, _ in results]
    return {
        "wall_s": wall_s,
        "per_min": 60 * PLANS / wall_s,
        "median_s": statistics.median(latencies),
        "p95_s": _p95(latencies),
        "executor": executor,
    }


def test_local_pool_against_a_two_worker_dask_cluster(tmp_path: Path) -> None:
    local = _run(tmp_path / "local.sqlite3", {})
    # The workers as the README starts them: without the nanny's MALLOC_TRIM_THRESHOLD_.
    no_trim = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}
    with dask.config.set(no_trim), distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, memory_limit="4GiB",
        dashboard_address=":0",
    ) as cluster:  # fmt: skip
        on_dask = _run(
            tmp_path / "dask.sqlite3", {"RIDGEVALLEY_DASK_SCHEDULER": cluster.scheduler_address}
        )
    assert local["executor"]["kind"] == "local" and on_dask["executor"]["kind"] == "dask"
    print(f"\n{PLANS} plans on {len(WINDOWS)} tiles of {SIDE} x {SIDE} cells, cold caches")
    for name, run in (("local pool (2 processes)", local), ("Dask (2 workers x 1)", on_dask)):
        print(
            f"  {name:26s} wall {run['wall_s']:6.1f} s  {run['per_min']:5.1f} plans/min  "
            f"latency median {run['median_s']:5.1f} s  p95 {run['p95_s']:5.1f} s"
        )
    sent = on_dask["executor"]["sent_bytes"]
    print(f"  sent to the cluster: {sent / 2**20:.1f} MiB (tiles and cached stages, each once)")
    print(f"  Dask / local wall time: {on_dask['wall_s'] / local['wall_s']:.2f}")
