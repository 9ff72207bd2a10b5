"""Benchmark: a full 1201 x 1201 SRTM tile planned through the API at the default limits.

Uploads ``N00E010.hgt`` (from ``../shared/data/dem``) to an app on TestClient and plans
covert on it twice: on the default TIN, then on the full grid (``mesh.simplify_m: 0``,
1.44 M vertices); between them, two warm plans on the TIN with new endpoints (``auto``
and ``global``). Prints each plan's status, wall time from POST to its end and its stage
times, and for a plan stopped by the resident-memory limit, the error the user reads.
Default settings except ``plan_timeout_s`` (600 s, so that the time limit does not end
the measurement first).

Run with ``pytest tests/benchmarks/bench_full_tile_service.py -m bench -s``.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from starlette.testclient import TestClient

from service.main import create_app
from tests.conftest import SHARED_DEM_DIR
from tests.service.conftest import LOCAL, local_lonlat, make_settings, upload, wait_for

pytestmark = [pytest.mark.bench, pytest.mark.timeout(1800)]

TILE = SHARED_DEM_DIR / "N00E010.hgt"


@pytest.mark.skipif(not TILE.is_file(), reason=f"{TILE} is absent (../shared is not beside)")
def test_full_srtm_tile_on_the_default_tin_and_the_full_grid(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, plan_timeout_s=600)
    with TestClient(create_app(settings), base_url=LOCAL) as client:
        tile = upload(client, TILE.read_bytes(), name=TILE.name)
        print(f"\n{TILE.name}, covert, plan_memory_mb {settings.plan_memory_mb}")
        for i, (name, mesh) in enumerate((("default TIN", {}), ("full grid", {"simplify_m": 0}))):
            body = {
                "tile_id": tile["id"], "tactic": "covert", "profile": "ardupilot-copter",
                "start": local_lonlat(tile, 0.2, 0.3 + 0.1 * i),
                "goal": local_lonlat(tile, 0.8, 0.7), "mesh": mesh,
            }  # fmt: skip
            started = time.perf_counter()
            response = client.post("/v1/plans", json=body)
            assert response.status_code == 202, response.text
            plan = wait_for(client, response.headers["location"], timeout_s=900)
            wall_s = time.perf_counter() - started
            stages = ", ".join(
                f"{s['name']} {s['seconds']:.1f} s"
                for s in plan["progress"]["stages"]
                if s["seconds"] is not None
            )
            print(f"  {name:12s} {plan['status']:6s} {wall_s:6.1f} s  ({stages})")
            if plan["status"] != "done":
                print(f"    {plan['error']['code']}: {plan['error']['detail']}")
            if i == 0:  # warm: new endpoints on the cached TIN, the worker holding it
                for method, fx in (("auto", 0.25), ("global", 0.3)):
                    warm = {**body, "method": method, "start": local_lonlat(tile, fx, 0.35)}
                    started = time.perf_counter()
                    location = client.post("/v1/plans", json=warm).headers["location"]
                    again = client.get(location, params={"wait_s": 60}).json()
                    took_s = time.perf_counter() - started
                    status = again["status"]
                    print(f"  warm {method:7s} {status:6s} {took_s:6.2f} s  ({_stages(again)})")
        assert plan["status"] in ("done", "failed")


def _stages(plan: dict[str, object]) -> str:
    stages = plan["progress"]["stages"]  # type: ignore[index]
    return ", ".join(f"{s['name']} {s['seconds']:.2f} s" for s in stages if s["seconds"])
