"""service.work: limits, progress, liveness, and the decode worker's bounds."""

from __future__ import annotations

import asyncio
import contextlib
import os
import resource
import sqlite3
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from service.storage.store import Store
from service.work.runner import JobRunner, ServiceBusyError
from service.work.worker import ProgressTracker, RemotePlannerError, memory_limit, process_alive
from tests.service.conftest import local_lonlat, make_settings, upload, wait_for


def test_memory_limit_applies_to_the_block_only() -> None:
    before = resource.getrlimit(resource.RLIMIT_AS)
    with memory_limit(1 << 40):
        hard = before[1]
        expected = 1 << 40 if hard == resource.RLIM_INFINITY else min(1 << 40, hard)
        assert resource.getrlimit(resource.RLIMIT_AS)[0] == expected
    assert resource.getrlimit(resource.RLIMIT_AS) == before


def test_process_alive_tells_the_dead_and_the_zombies() -> None:
    assert process_alive(os.getpid())
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    deadline = time.monotonic() + 10
    while process_alive(child.pid) and time.monotonic() < deadline:
        time.sleep(0.01)  # exits, then lingers as a zombie until reaped
    assert not process_alive(child.pid)
    child.wait()
    assert not process_alive(child.pid)


def test_progress_is_fenced_by_the_lease(tmp_path: Path) -> None:
    with Store.open(tmp_path / "t.sqlite3") as store:
        store.migrate()
        store.create_plan(plan_id="p", request_key="k", tile_id="t", request={}, created_by=None)
        store.claim_next("lease")
        tracker = ProgressTracker(store, "p", "lease", interval_s=0.0)
        tracker("mesh", "running", 0.5)
        tracker("mesh", "done")
        stored = store.get_plan("p").progress
        assert stored["stages"]["mesh"]["state"] == "done"
        assert stored["stages"]["mesh"]["seconds"] >= 0
        store.recover_interrupted()  # a new service took the plan back
        tracker("features", "running", 0.1)
        assert tracker.lost


def test_planner_errors_survive_the_trip_back_from_a_worker() -> None:
    import pickle

    error = pickle.loads(pickle.dumps(RemotePlannerError("point_off_terrain", "start is off")))
    assert (error.code, str(error)) == ("point_off_terrain", "start is off")
    with pytest.raises(ValueError, match="start is off"):  # an InvalidInputError
        raise error


def test_the_api_meshes_a_large_raster_as_the_cli_does() -> None:
    """``simplify_m`` null: the planner's size rule (5 m TIN over 1 M cells), not the full grid."""
    from types import SimpleNamespace
    from typing import cast

    from planner.params import MeshParams
    from service import schemas
    from service.storage.store import TileRecord

    def tile(rows: int, cols: int) -> TileRecord:
        return cast(TileRecord, SimpleNamespace(metadata={"size": {"rows": rows, "cols": cols}}))

    create = schemas.PlanCreate(tile_id="t", start=(0.0, 0.0), goal=(1.0, 1.0))
    assert schemas.mesh_params(create.mesh, tile(1201, 1201)) == MeshParams.for_cells(1201 * 1201)
    assert schemas.mesh_params(create.mesh, tile(1201, 1201)).simplify_m == 5.0
    assert schemas.mesh_params(create.mesh, tile(400, 400)).simplify_m is None
    full = create.model_copy(update={"mesh": schemas.MeshParamsIn(simplify_m=0)})
    assert schemas.mesh_params(full.mesh, tile(1201, 1201)).simplify_m is None
    tin = create.model_copy(update={"mesh": schemas.MeshParamsIn(simplify_m=2.0)})
    assert schemas.mesh_params(tin.mesh, tile(400, 400)).simplify_m == 2.0
    vertices = cast(TileRecord, SimpleNamespace(metadata={"size": {"vertices": 9, "faces": 8}}))
    assert schemas.mesh_params(create.mesh, vertices).simplify_m is None  # a TIN stays as it is


def test_the_decode_worker_is_bounded_in_time_and_in_waiting(tmp_path: Path) -> None:
    """A decode over its time is killed; one that cannot get the worker is told to retry."""
    settings = make_settings(tmp_path, workers=1)

    async def scenario() -> tuple[Any, Any, Any]:
        store = Store(settings.database_path)
        store.migrate()
        async with JobRunner(settings, store) as jobs:
            slow = asyncio.create_task(jobs.decode(time.sleep, 5.0, timeout_s=1.0))
            await asyncio.sleep(0.1)  # the slow one has the worker
            waiting = await asyncio.gather(
                jobs.decode(time.sleep, 0.0, timeout_s=0.3), return_exceptions=True
            )
            overran = await asyncio.gather(slow, return_exceptions=True)
            after = await jobs.decode(len, b"abc", timeout_s=30.0)  # a fresh worker
        store.close()
        return waiting[0], overran[0], after

    waiting, overran, after = asyncio.run(scenario())
    assert isinstance(waiting, ServiceBusyError) and waiting.code == "busy"
    assert waiting.retry_after_s >= 1
    assert isinstance(overran, TimeoutError)
    assert after == 3


def test_a_request_waiting_for_a_busy_worker_waits_a_bounded_time(tmp_path: Path) -> None:
    """Feature lines and previews share the plan workers: their wait for one is bounded."""
    settings = make_settings(tmp_path, workers=1)

    async def scenario() -> tuple[Any, float, Any]:
        store = Store(settings.database_path)
        store.migrate()
        async with JobRunner(settings, store) as jobs:
            busy = asyncio.create_task(jobs.call(time.sleep, 1.5, timeout_s=30.0))
            await asyncio.sleep(0.3)  # it has the one worker
            started = time.monotonic()
            waiting = await asyncio.gather(
                jobs.call(len, b"ab", timeout_s=0.3), return_exceptions=True
            )
            waited = time.monotonic() - started
            await busy
            after = await jobs.call(len, b"abc", timeout_s=30.0)  # the slot came back
        store.close()
        return waiting[0], waited, after

    waiting, waited, after = asyncio.run(scenario())
    assert isinstance(waiting, ServiceBusyError) and waiting.code == "busy"
    assert waited < 1.0
    assert after == 3


def _cache_reads(db: Path) -> dict[str, float]:
    """Each stage-cache entry's last use (a worker loading a model reads it)."""
    with contextlib.closing(sqlite3.connect(db)) as conn:
        return dict(conn.execute("SELECT key, last_used_at FROM stage_cache").fetchall())


def _record_worker_pids(db: Path) -> None:
    """Keep each plan's worker pid (the plan row forgets it when the plan ends)."""
    with contextlib.closing(sqlite3.connect(db)) as conn, conn:
        conn.executescript(
            "CREATE TABLE ran_on (plan_id TEXT, pid INTEGER);"
            " CREATE TRIGGER keep_pid AFTER UPDATE OF worker_pid ON plans"
            " WHEN NEW.worker_pid IS NOT NULL"
            " BEGIN INSERT INTO ran_on VALUES (NEW.id, NEW.worker_pid); END;"
        )


def _worker_pid(db: Path, plan_id: str) -> int:
    with contextlib.closing(sqlite3.connect(db)) as conn:
        (pid,) = conn.execute("SELECT pid FROM ran_on WHERE plan_id = ?", (plan_id,)).fetchone()
    return int(pid)


def _post(client: Any, tile: dict[str, Any], fx: float) -> str:
    body = {
        "tile_id": tile["id"], "method": "global", "profile": "ardupilot-copter",
        "start": local_lonlat(tile, fx, 0.3), "goal": local_lonlat(tile, 1.0 - fx, 0.7),
    }  # fmt: skip
    response = client.post("/v1/plans", json=body)
    assert response.status_code == 202, response.text
    return str(response.json()["id"])


def _idle(client: Any, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while client.get("/v1/health").json()["busy_workers"]:
        assert time.monotonic() < deadline, "the workers stayed busy"
        time.sleep(0.05)


@pytest.mark.parametrize("warm", [True, False])
def test_plans_on_a_tile_run_on_workers_that_hold_its_model(
    tmp_path: Path, client_for: Any, crest_tif: bytes, warm: bool
) -> None:
    """After the first plan on a tile, no plan there loads the model from the cache again.

    With ``warm_workers`` the idle worker loads it at once, so two plans at a time both
    plan from memory. Without, the next plan goes to the worker that holds the model,
    though the other one is free as well.
    """
    # no queue polls: only a POST wakes the dispatcher, which then takes the slot that has
    # waited longest (the other worker's), so a plan lands on the holder by choice alone
    settings = make_settings(tmp_path, workers=2, warm_workers=warm, poll_interval_s=60.0)
    db = settings.database_path
    client = client_for(settings)
    _record_worker_pids(db)
    tile = upload(client, crest_tif, name="crest.tif")
    first = _post(client, tile, 0.1)
    assert wait_for(client, f"/v1/plans/{first}")["status"] == "done"
    _idle(client)  # a warm-up, if any, is over
    before = _cache_reads(db)
    if warm:
        ids = [_post(client, tile, 0.15), _post(client, tile, 0.2)]  # both workers at once
        assert all(wait_for(client, f"/v1/plans/{i}")["status"] == "done" for i in ids)
        assert len({_worker_pid(db, i) for i in ids}) == 2
    else:
        for fx in (0.15, 0.2, 0.25):  # one at a time, both workers free each time
            plan_id = _post(client, tile, fx)
            assert wait_for(client, f"/v1/plans/{plan_id}")["status"] == "done"
            assert _worker_pid(db, plan_id) == _worker_pid(db, first)
    assert _cache_reads(db) == before, "a worker loaded the model from the stage cache again"
