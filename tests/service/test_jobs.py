"""service.jobs pieces that need no worker pool: limits, progress, liveness."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import pytest

from service.jobs import ProgressTracker, RemotePlannerError, memory_limit, process_alive
from service.store import Store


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
    from service.store import TileRecord

    def tile(rows: int, cols: int) -> TileRecord:
        return cast(TileRecord, SimpleNamespace(metadata={"size": {"rows": rows, "cols": cols}}))

    create = schemas.PlanCreate(tile_id="t", start=(0.0, 0.0), goal=(1.0, 1.0))
    assert schemas.mesh_params(create, tile(1201, 1201)) == MeshParams.for_cells(1201 * 1201)
    assert schemas.mesh_params(create, tile(1201, 1201)).simplify_m == 5.0
    assert schemas.mesh_params(create, tile(400, 400)).simplify_m is None
    full = create.model_copy(update={"mesh": schemas.MeshParamsIn(simplify_m=0)})
    assert schemas.mesh_params(full, tile(1201, 1201)).simplify_m is None
    tin = create.model_copy(update={"mesh": schemas.MeshParamsIn(simplify_m=2.0)})
    assert schemas.mesh_params(tin, tile(400, 400)).simplify_m == 2.0
    vertices = cast(TileRecord, SimpleNamespace(metadata={"size": {"vertices": 9, "faces": 8}}))
    assert schemas.mesh_params(create, vertices).simplify_m is None  # a TIN stays as it is
