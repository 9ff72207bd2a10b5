"""Planning on a real Dask cluster: ``distributed.LocalCluster`` with worker processes.

The peer is Dask itself (scheduler, nannies, worker processes), never a stand-in: each
assertion about where work ran is read from the scheduler's side, by a scheduler plugin
that records every task transition.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from starlette.testclient import TestClient

from service.config import Settings
from service.main import create_app
from tests.service.conftest import LOCAL, local_lonlat, make_settings, upload, wait_for
from tests.service.test_replan import CROP, DATUM, Grid, replan_args, wait_done

distributed = pytest.importorskip("distributed", reason="the dask extra is not installed")
dask = pytest.importorskip("dask")

pytestmark = pytest.mark.timeout(300)

REPO = Path(__file__).resolve().parents[2]


class Recorder(distributed.diagnostics.plugin.SchedulerPlugin):
    """Every task transition the scheduler makes, with the worker it involves."""

    name = "ridgevalley-test-recorder"

    def __init__(self, scheduler: Any) -> None:
        self.scheduler = scheduler
        self.lock = threading.Lock()
        self.events: list[tuple[str, str, str, str | None]] = []

    def transition(self, key: Any, start: str, finish: str, *args: Any, **kwargs: Any) -> None:
        worker = kwargs.get("worker")
        if finish == "processing":
            ts = self.scheduler.tasks.get(key)
            worker = ts.processing_on.address if ts is not None and ts.processing_on else None
        with self.lock:
            self.events.append((str(key), start, finish, worker))

    def ran(self, prefix: str) -> dict[str, list[str]]:
        """Task key -> the workers it was processing on, in order, for keys with `prefix`."""
        out: dict[str, list[str]] = {}
        with self.lock:
            for key, _, finish, worker in self.events:
                if key.startswith(prefix) and finish == "processing" and worker:
                    out.setdefault(key, []).append(worker)
        return out

    def finished(self, prefix: str) -> dict[str, str]:
        """Task key -> the worker that sent its result, for keys with `prefix`."""
        with self.lock:
            return {
                key: str(worker)
                for key, start, finish, worker in self.events
                if key.startswith(prefix) and start == "processing" and finish == "memory"
            }


NO_TRIM = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}
"""The worker setting the README gives operators (the nanny's default slows plans; it
also leaks into this process's environment, and so into every later worker pool)."""


@pytest.fixture(scope="module")
def cluster() -> Iterator[tuple[Any, Recorder]]:
    """Two worker processes, one thread each, with nannies (a killed worker comes back)."""
    with (
        dask.config.set(NO_TRIM),
        distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            memory_limit="4GiB",
            dashboard_address=":0",
            worker_dashboard_address=":0",
        ) as local,
    ):
        recorder = Recorder(local.scheduler)
        local.scheduler.add_plugin(recorder)
        yield local, recorder


def dask_settings(tmp_path: Path, address: str, **overrides: Any) -> Settings:
    return make_settings(tmp_path, dask_scheduler=address, **overrides)


def health_when(client: TestClient, state: str, *, timeout_s: float = 30) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        executor = client.get("/v1/health").json()["executor"]
        if executor["state"] == state and (state != "connected" or executor["threads"]):
            return dict(executor)
        time.sleep(0.1)
    raise AssertionError(f"executor never {state}: {executor}")


def worker_pids(address: str) -> dict[str, int]:
    with distributed.Client(address, set_as_default=False) as c:
        return dict(c.run(os.getpid))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def plan_body(tile: dict[str, Any], fy: float = 0.5, **extra: Any) -> dict[str, Any]:
    return {
        "tile_id": tile["id"],
        "start": local_lonlat(tile, 0.15, fy),
        "goal": local_lonlat(tile, 0.85, fy),
        "profile": "ardupilot-copter",
        **extra,
    }


def test_plans_through_the_api_run_on_dask_workers_and_match_the_local_pool(
    tmp_path: Path, cluster: tuple[Any, Recorder], client_for: Any
) -> None:
    local, recorder = cluster
    client = client_for(dask_settings(tmp_path / "dask", local.scheduler_address))
    executor = health_when(client, "connected")
    assert executor["kind"] == "dask"
    assert executor["address"] == local.scheduler_address
    assert executor["workers"] == 2 and executor["threads"] == 2
    assert executor["worker_memory_limit_bytes"] == 4 * 2**30

    tile = upload(client, CROP.npz(), name="crop.npz", vertical_datum=DATUM)
    locations = [
        client.post("/v1/plans", json=plan_body(tile, fy)).headers["location"]
        for fy in (0.3, 0.4, 0.5, 0.6)
    ]
    plans = [wait_for(client, location) for location in locations]
    assert [p["status"] for p in plans] == ["done"] * 4, [p.get("error") for p in plans]
    # The scheduler ran each plan once, on one of its workers.
    ids = {p["id"] for p in plans}
    finished = recorder.finished("ridgevalley-plan-")
    mine = {k: w for k, w in finished.items() if k.split("-")[2] in ids}
    assert len(mine) == 4
    assert set(mine.values()) <= set(local.scheduler.workers)
    # Progress came back through the runner: every stage is accounted for.
    stages = {s["name"]: s["state"] for s in plans[0]["progress"]["stages"]}
    assert stages["path"] == "done" and stages["mesh"] in ("done", "cached")
    # The tile went to the cluster once, with the stage rows the first plan computed.
    executor = client.get("/v1/health").json()["executor"]
    assert executor["tiles_held"] == 1
    assert executor["advice"] is None  # the workers run without the nanny's trim setting
    assert executor["sent_bytes"] < 3 * len(CROP.npz()) + 50 * 2**20

    # A planner failure comes back with its code and its structured hint.
    steep = plan_body(tile, 0.5, method="global", search={"max_slope_deg": 1.0})
    failed = wait_for(client, client.post("/v1/plans", json=steep).headers["location"])
    assert failed["status"] == "failed" and failed["error"]["code"] == "no_path"
    assert failed["error"]["connecting_slope_deg"] > 1.0

    # The same request on the local pool plans the same path.
    local_client = client_for(make_settings(tmp_path / "local"))
    local_tile = upload(local_client, CROP.npz(), name="crop.npz", vertical_datum=DATUM)
    location = local_client.post("/v1/plans", json=plan_body(local_tile, 0.4)).headers["location"]
    assert wait_for(local_client, location)["status"] == "done"
    here = local_client.get(f"{location}/path").json()
    there = client.get(f"{locations[1]}/path").json()
    assert here == there


def test_a_worker_killed_mid_plan_and_the_plan_finishes_on_the_other(
    tmp_path: Path, cluster: tuple[Any, Recorder], client_for: Any
) -> None:
    local, recorder = cluster
    client = client_for(dask_settings(tmp_path, local.scheduler_address))
    health_when(client, "connected")
    # The whole demo DEM: long enough (several seconds cold) to be caught mid-plan.
    demo = Grid.demo()
    tile = upload(client, demo.npz(), name="jacksboro.npz", vertical_datum=DATUM)
    location = client.post("/v1/plans", json=plan_body(tile)).headers["location"]
    plan_id = location.rsplit("/", 1)[1]
    prefix = f"ridgevalley-plan-{plan_id}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        plan = client.get(location).json()
        running = [s for s in plan["progress"].get("stages", []) if s["state"] == "running"]
        if recorder.ran(prefix) and running and running[0]["name"] in ("features", "fields"):
            break
        time.sleep(0.05)
    else:
        raise AssertionError(f"the plan never ran its features on a worker: {plan}")
    (victim,) = next(iter(recorder.ran(prefix).values()))
    os.kill(worker_pids(local.scheduler_address)[victim], signal.SIGKILL)

    plan = wait_for(client, location, timeout_s=180)
    assert plan["status"] == "done", plan
    assert plan["attempts"] == 1  # the executor or the scheduler retried it, not the queue
    # It ran first on the victim; once more elsewhere (rerun by the scheduler, or, when
    # the tile's only copy died with the victim, resubmitted with the tile sent again),
    # and exactly one run produced the result.
    ran = recorder.ran(prefix)
    assert ran[min(ran)][0] == victim
    ((key, finisher),) = recorder.finished(prefix).items()
    assert finisher != victim and ran[key][-1] == finisher
    assert client.get(f"{location}/mission").status_code == 200
    # Restarted by its nanny: the cluster has two workers again.
    deadline = time.monotonic() + 60
    while len(local.scheduler.workers) < 2 and time.monotonic() < deadline:
        time.sleep(0.2)
    assert len(local.scheduler.workers) == 2


def test_replan_once_fans_20_standing_missions_over_both_workers(
    tmp_path: Path, cluster: tuple[Any, Recorder]
) -> None:
    local, recorder = cluster
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    settings = make_settings(tmp_path, terrain_inbox=inbox)
    with TestClient(create_app(settings), base_url=LOCAL) as client:
        upload(client, CROP.npz(), name="crop.npz", vertical_datum=DATUM)
        missions = []
        for i, fy in enumerate(np.linspace(0.15, 0.85, 20)):
            body = {
                "name": f"route {i}", "start": CROP.at(0.1 + 0.01 * (i % 4), fy),
                "goal": CROP.at(0.9, fy), "profile": "ardupilot-copter",
            }  # fmt: skip
            response = client.post("/v1/standing-missions", json=body)
            assert response.status_code == 201, response.text
            missions.append(response.json()["id"])
        for mission_id in missions:
            wait_done(client, mission_id, 1)
    # New terrain under every mission: the whole crop, surveyed again 5 m higher.
    (inbox / "crop-v2.npz").write_bytes(
        Grid(CROP.elevation + 5.0, CROP.west, CROP.north, CROP.step).npz()
    )
    before = set(recorder.finished("ridgevalley-plan-"))
    result = subprocess.run(
        [sys.executable, "-m", "service.cli", *replan_args(settings),
         "--dask-scheduler", local.scheduler_address],
        cwd=REPO, capture_output=True, text=True, timeout=280, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr + result.stdout
    report = json.loads(result.stdout)
    assert report["status"] == "done"
    settled = report["settled"]
    assert len(settled) == 20 and all(s["status"] == "done" for s in settled), settled
    ran = {k: w for k, w in recorder.finished("ridgevalley-plan-").items() if k not in before}
    assert len(ran) == 20
    per_worker = {w: sum(1 for v in ran.values() if v == w) for w in set(ran.values())}
    assert len(per_worker) == 2, per_worker  # both workers planned
    assert min(per_worker.values()) >= 3, per_worker


def test_health_advises_on_workers_that_trim_memory_after_every_array(
    tmp_path: Path, client_for: Any
) -> None:
    with dask.config.set(NO_TRIM), distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0",
        env={"MALLOC_TRIM_THRESHOLD_": "65536"},
    ) as trimming:  # fmt: skip
        client = client_for(dask_settings(tmp_path, trimming.scheduler_address))
        deadline = time.monotonic() + 30
        while (advice := client.get("/v1/health").json()["executor"]["advice"]) is None:
            assert time.monotonic() < deadline, "no advice"
            time.sleep(0.1)
        assert "1 of 1 Dask workers run with MALLOC_TRIM_THRESHOLD_=65536" in advice
        assert "pre-spawn-environ.MALLOC_TRIM_THRESHOLD_: null" in advice


def test_unreachable_scheduler_keeps_plans_queued_until_it_comes(
    tmp_path: Path, client_for: Any, crest_tif: bytes
) -> None:
    port = free_port()
    client = client_for(dask_settings(tmp_path, f"tcp://127.0.0.1:{port}"))
    executor = health_when(client, "unreachable")
    assert "cannot reach the Dask scheduler" in executor["detail"]
    tile = upload(client, crest_tif, name="crest.tif")
    location = client.post("/v1/plans", json=plan_body(tile)).headers["location"]
    time.sleep(1.5)
    assert client.get(location).json()["status"] == "queued"
    with distributed.LocalCluster(
        scheduler_port=port, n_workers=1, threads_per_worker=1, processes=False,
        dashboard_address=":0",
    ):  # fmt: skip
        plan = wait_for(client, location, timeout_s=60)
        assert plan["status"] == "done", plan
        assert health_when(client, "connected")["workers"] == 1


def test_fallback_plans_locally_while_the_scheduler_is_away(
    tmp_path: Path, client_for: Any, crest_tif: bytes
) -> None:
    client = client_for(
        dask_settings(tmp_path, f"tcp://127.0.0.1:{free_port()}", dask_fallback_local=True)
    )
    executor = health_when(client, "unreachable")
    assert executor["fallback_local"] is True
    tile = upload(client, crest_tif, name="crest.tif")
    plan = wait_for(client, client.post("/v1/plans", json=plan_body(tile)).headers["location"])
    assert plan["status"] == "done", plan


def test_time_limit_cancel_and_features_on_dask(
    tmp_path: Path, cluster: tuple[Any, Recorder], client_for: Any
) -> None:
    local, recorder = cluster
    client = client_for(dask_settings(tmp_path, local.scheduler_address, plan_timeout_s=0.5))
    health_when(client, "connected")
    demo = upload(client, Grid.demo().npz(), name="jacksboro.npz", vertical_datum=DATUM)
    plan = wait_for(client, client.post("/v1/plans", json=plan_body(demo)).headers["location"])
    assert plan["status"] == "failed" and plan["error"]["code"] == "timeout", plan
    # The worker's own deadline stopped it (the runner's, a grace later, did not need to).
    assert "the plan's time limit is 0.5 s" in plan["error"]["detail"], plan["error"]

    crop = upload(client, CROP.npz(), name="crop.npz", vertical_datum=DATUM)
    before = len(recorder.finished("ridgevalley-features-"))
    response = client.get(f"/v1/tiles/{crop['id']}/features", params={"min_height_m": 5})
    assert response.status_code == 200, response.text
    assert response.json()["type"] == "FeatureCollection"
    assert len(recorder.finished("ridgevalley-features-")) == before + 1


def test_cancel_stops_a_plan_running_on_dask(
    tmp_path: Path, cluster: tuple[Any, Recorder], client_for: Any
) -> None:
    local, recorder = cluster
    client = client_for(dask_settings(tmp_path, local.scheduler_address))
    health_when(client, "connected")
    # Pixel-level detail on the whole demo, unsmoothed: a mesh no earlier test built, so
    # no worker holds its model (the workers keep the models of earlier tests' demo
    # plans, and a plan on one ran in about 1 s, all stages cached, before the cancel)
    tile = upload(client, Grid.demo().npz(), name="jacksboro.npz", vertical_datum=DATUM)
    body = plan_body(tile, 0.45, mesh={"simplify_m": 0, "smooth_m": 0})
    location = client.post("/v1/plans", json=body).headers["location"]
    prefix = f"ridgevalley-plan-{location.rsplit('/', 1)[1]}"
    # cancel as soon as the worker is computing the tile's stages (about 5 s of work),
    # not a fixed time after it started
    wait_running_on_a_worker(client, location, recorder)
    cancelled = client.delete(location)
    assert cancelled.status_code == 200, cancelled.text
    assert cancelled.json()["error"]["code"] == "cancelled"
    # The attempt saw the stop at its next progress check and gave its thread back.
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        states = {
            ts.state for key, ts in local.scheduler.tasks.items() if str(key).startswith(prefix)
        }
        busy = sum(len(ws.processing) for ws in local.scheduler.workers.values())
        if not states and busy == 0:
            break
        time.sleep(0.1)
    assert not states and busy == 0, (states, busy)
    assert client.get(location).json()["status"] == "failed"
    # ... and on the workers' side too: no thread is still computing it.
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        executing = executing_tasks(local.scheduler_address)
        if not any(executing.values()):
            break
        time.sleep(0.2)
    assert not any(executing.values()), executing


def executing_tasks(address: str) -> dict[str, int]:
    """Worker address -> tasks its threads are running now (the worker's own count)."""

    def count(dask_worker: Any) -> int:
        return int(dask_worker.state.executing_count)

    with distributed.Client(address, set_as_default=False) as c:
        return dict(c.run(count))


def wait_running_on_a_worker(client: TestClient, location: str, recorder: Recorder) -> None:
    prefix = f"ridgevalley-plan-{location.rsplit('/', 1)[1]}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        plan = client.get(location).json()
        running = [s for s in plan["progress"].get("stages", []) if s["state"] == "running"]
        if recorder.ran(prefix) and running and running[0]["name"] in ("features", "fields"):
            return
        time.sleep(0.05)
    raise AssertionError(f"the plan never got going on a worker: {plan}")


def test_the_only_worker_killed_mid_plan_and_the_plan_waits_for_its_restart(
    tmp_path: Path, client_for: Any
) -> None:
    # One worker: the tile's only copy dies with it, and the resubmission finds no
    # worker until the nanny has restarted one. Neither is the plan's fault.
    with dask.config.set(NO_TRIM), distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0",
    ) as single:  # fmt: skip
        recorder = Recorder(single.scheduler)
        single.scheduler.add_plugin(recorder)
        client = client_for(dask_settings(tmp_path, single.scheduler_address))
        health_when(client, "connected")
        tile = upload(client, Grid.demo().npz(), name="jacksboro.npz", vertical_datum=DATUM)
        location = client.post("/v1/plans", json=plan_body(tile)).headers["location"]
        wait_running_on_a_worker(client, location, recorder)
        (pid,) = worker_pids(single.scheduler_address).values()
        os.kill(pid, signal.SIGKILL)
        plan = wait_for(client, location, timeout_s=180)
        assert plan["status"] == "done", plan
        # Resubmitted to the restarted worker (uncharged), or, if the data could not be
        # sent again meanwhile, charged one attempt for the death (as a local worker's)
        # and planned again once the nanny had a worker up.
        assert plan["attempts"] in (1, 2), plan


def test_a_plan_over_the_workers_memory_limit_ends_worker_lost(
    tmp_path: Path, client_for: Any
) -> None:
    # The demo plan peaks near 640 MiB in a worker; this one's nanny ends it at 95 % of
    # 400 MiB (imported, a worker holds about 200 MiB).
    with dask.config.set(NO_TRIM), distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, memory_limit="400MiB",
        dashboard_address=":0",
    ) as small:  # fmt: skip
        client = client_for(dask_settings(tmp_path, small.scheduler_address, max_attempts=1))
        executor = health_when(client, "connected")
        assert executor["worker_memory_limit_bytes"] == 400 * 2**20
        tile = upload(client, Grid.demo().npz(), name="jacksboro.npz", vertical_datum=DATUM)
        plan = wait_for(
            client, client.post("/v1/plans", json=plan_body(tile)).headers["location"],
            timeout_s=180,
        )  # fmt: skip
        assert plan["status"] == "failed", plan
        assert plan["error"]["code"] == "worker_lost", plan["error"]
        assert "memory limit" in plan["error"]["detail"]


def test_scheduler_lost_mid_plan_the_plan_waits_and_runs_on_the_next(
    tmp_path: Path, client_for: Any
) -> None:
    port = free_port()
    with dask.config.set(NO_TRIM):
        first = distributed.LocalCluster(
            scheduler_port=port, n_workers=1, threads_per_worker=1, processes=True,
            dashboard_address=":0",
        )  # fmt: skip
    try:
        recorder = Recorder(first.scheduler)
        first.scheduler.add_plugin(recorder)
        client = client_for(dask_settings(tmp_path, f"tcp://127.0.0.1:{port}"))
        health_when(client, "connected")
        tile = upload(client, Grid.demo().npz(), name="jacksboro.npz", vertical_datum=DATUM)
        location = client.post("/v1/plans", json=plan_body(tile)).headers["location"]
        wait_running_on_a_worker(client, location, recorder)
    finally:
        first.close()
    # Not the plan's fault: back in the queue, uncharged, while health says why.
    executor = health_when(client, "unreachable")
    assert executor["detail"], executor
    deadline = time.monotonic() + 30
    while (plan := client.get(location).json())["status"] != "queued":
        assert time.monotonic() < deadline, plan
        time.sleep(0.1)
    with dask.config.set(NO_TRIM), distributed.LocalCluster(
        scheduler_port=port, n_workers=1, threads_per_worker=1, processes=True,
        dashboard_address=":0",
    ):  # fmt: skip
        plan = wait_for(client, location, timeout_s=180)
        assert plan["status"] == "done", plan
        # Uncharged: a closing cluster loses its workers a moment before its scheduler,
        # and the runner looks again before it blames the plan.
        assert plan["attempts"] == 1, plan


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"dask_scheduler": "tcp://10.0.0.7:8786"}, "refusing plain-TCP"),
        ({"dask_scheduler": "tls://10.0.0.7:8786"}, "needs dask_tls_ca_file"),
        ({"dask_scheduler": "10.0.0.7:8786"}, "bad dask_scheduler"),
        ({"dask_tls_ca_file": "ca.pem"}, "dask_scheduler is not"),
        (
            {
                "dask_scheduler": "tls://10.0.0.7:8786",
                "dask_tls_ca_file": "no-ca.pem",
                "dask_tls_cert_file": "no-cert.pem",
                "dask_tls_key_file": "no-key.pem",
            },
            "not found: no-ca.pem, no-cert.pem, no-key.pem",
        ),
    ],
)
def test_insecure_or_bad_scheduler_settings_are_refused(
    tmp_path: Path, overrides: dict[str, Any], message: str
) -> None:
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match=message):
        make_settings(tmp_path, **overrides)
    if "tcp://" in overrides.get("dask_scheduler", ""):
        allowed = make_settings(tmp_path, **overrides, dask_allow_plaintext=True)
        assert allowed.dask_scheduler == overrides["dask_scheduler"]


def test_tls_scheduler_with_the_operators_certificates(
    tmp_path: Path, client_for: Any, crest_tif: bytes
) -> None:
    security = distributed.Security.temporary()
    files = {}
    for name, pem in (
        ("ca", security.tls_ca_file), ("cert", security.tls_client_cert),
        ("key", security.tls_client_key),
    ):  # fmt: skip
        files[name] = tmp_path / f"{name}.pem"
        files[name].write_text(pem)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, security=security,
        protocol="tls://", dashboard_address=":0",
    ) as tls_cluster:  # fmt: skip
        address = tls_cluster.scheduler_address
        assert address.startswith("tls://")
        client = client_for(
            dask_settings(
                tmp_path, address, dask_tls_ca_file=files["ca"],
                dask_tls_cert_file=files["cert"], dask_tls_key_file=files["key"],
            )
        )  # fmt: skip
        assert health_when(client, "connected")["workers"] == 1
        tile = upload(client, crest_tif, name="crest.tif")
        plan = wait_for(client, client.post("/v1/plans", json=plan_body(tile)).headers["location"])
        assert plan["status"] == "done", plan
        # The same scheduler over plain TCP (no certificates) does not let us in.
        plain = client_for(dask_settings(tmp_path / "plain", address.replace("tls://", "tcp://")))
        assert "cannot reach" in health_when(plain, "unreachable")["detail"]
