"""Benchmark: the real service (uvicorn on 127.0.0.1, SQLite in a temp dir, 2 workers).

1. cold vs cached: the first plan on a fresh tile (mesh, lines, distance fields, path)
   against a second plan on the same tile with new endpoints (path only);
2. 20 concurrent plans (distinct endpoints) on the cached tile: latency of each from its
   POST to ``done``, median and p95, and the throughput. Clients wait with one
   ``GET /v1/plans/{id}?wait_s=30`` each; ``RIDGEVALLEY_BENCH_POLL_S=0.1`` makes them poll
   every 0.1 s instead (the figures recorded before ``wait_s`` existed).

Run with ``make bench`` (or ``pytest tests/benchmarks/bench_service.py -m bench -s``).
All traffic is loopback; the request count is fixed (22 plans).
"""

from __future__ import annotations

import os
import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest

from service.cli.files import DemoDEM
from tests.service.conftest import local_lonlat
from tests.service.test_cli_serve import Server

pytestmark = [pytest.mark.bench, pytest.mark.timeout(600)]

CONCURRENT = 20
POLL_S = float(os.environ.get("RIDGEVALLEY_BENCH_POLL_S", "0"))
"""0: clients wait for each plan with ``GET ...?wait_s=30``; else they poll this often."""


def _plan(client: httpx.Client, body: dict[str, object]) -> tuple[float, dict[str, object]]:
    start = time.perf_counter()
    response = client.post("/v1/plans", json=body)
    assert response.status_code == 202, response.text
    location = response.headers["location"]
    while True:
        if POLL_S:
            time.sleep(POLL_S)
        # one request answered at the plan's end (wait_s), or a poll every POLL_S
        plan = client.get(location, params={"wait_s": 0 if POLL_S else 30}).json()
        if plan["status"] in ("done", "failed"):
            return time.perf_counter() - start, plan


def _p95(values: list[float]) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(0.95 * (len(ordered) - 1)))]


def test_cold_cached_and_concurrent_plans(tmp_path: Path) -> None:
    server = Server(tmp_path / "bench.sqlite3", workers=2).start()
    try:
        with server.client() as client:
            tile = client.post(
                "/v1/tiles", content=DemoDEM.path().read_bytes(),
                params={"name": DemoDEM.name, "vertical_datum": "NAVD88"},
            ).json()  # fmt: skip

            def body(i: int) -> dict[str, object]:
                # Distinct endpoints for every i (equal requests would be deduplicated).
                return {
                    "tile_id": tile["id"], "method": "global", "profile": "px4-multicopter",
                    "tactic": "covert" if i % 2 else "surveil",
                    "start": local_lonlat(tile, 0.15 + 0.01 * i, 0.2 + 0.03 * i),
                    "goal": local_lonlat(tile, 0.8 - 0.005 * i, 0.75 - 0.02 * i),
                }  # fmt: skip

            cold_s, cold = _plan(client, body(20))
            cached_s, cached = _plan(client, body(21))
            assert cold["status"] == cached["status"] == "done"
            stage_s = {s["name"]: s["seconds"] for s in cold["progress"]["stages"]}

            started = time.perf_counter()
            with ThreadPoolExecutor(CONCURRENT) as pool:
                results = list(pool.map(lambda i: _plan(client, body(i)), range(CONCURRENT)))
            wall_s = time.perf_counter() - started
            latencies = [s for s, _ in results]
            in_worker = [
                sum(st["seconds"] or 0.0 for st in p["progress"]["stages"]) for _, p in results
            ]
            assert all(p["status"] == "done" for _, p in results), [p["error"] for _, p in results]
    finally:
        server.stop()

    print(f"\nridgevalley service on {DemoDEM.name} ({tile['size']['rows']} x "
          f"{tile['size']['cols']} cells), 2 workers, 2 cores; clients "
          f"{f'poll every {POLL_S:g} s' if POLL_S else 'wait (wait_s)'}")  # fmt: skip
    print(f"  cold plan (first on the tile):   {cold_s:6.2f} s   stages: {stage_s}")
    print(
        f"  cached plan (new endpoints):     {cached_s:6.2f} s   ({cold_s / cached_s:.1f}x faster)"
    )
    median = statistics.median(latencies)
    single_s = sum(st["seconds"] or 0.0 for st in cached["progress"]["stages"])
    print(f"  {CONCURRENT} concurrent plans, cached tile: median {median:.2f} s,"
          f" p95 {_p95(latencies):.2f} s, max {max(latencies):.2f} s;"
          f" wall {wall_s:.2f} s ({CONCURRENT / wall_s:.2f} plans/s);"
          f" time in a worker per plan: median {statistics.median(in_worker):.2f} s,"
          f" cached single plan {single_s:.2f} s")  # fmt: skip
    assert cached_s < cold_s
