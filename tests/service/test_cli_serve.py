"""The real service: ``python -m service.cli.serve`` (uvicorn on 127.0.0.1, SQLite in tmp_path).

Everything goes over HTTP with httpx, like a ground-control station would: upload a real
shared DEM, plan covert and surveil, download every mission format, upload to the
simulated autopilot; then the durability cases: the service killed mid-plan and
restarted, and a worker process killed mid-plan (retried, then failed at the limit).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from pymavlink.dialects.v20 import common as mav

from service.cli.serve import banner
from service.config import Settings
from tests.mavlink.sim_autopilot import SimAutopilot, SimConfig
from tests.service.conftest import TOKEN, local_lonlat

ROOT = Path(__file__).resolve().parents[2]
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class Server:
    """One ``ridgevalley serve`` process on 127.0.0.1 (its own session, so it is cleaned up)."""

    def __init__(self, db: Path, *, env: dict[str, str] | None = None, workers: int = 2) -> None:
        self.db, self.env, self.workers = db, env or {}, workers
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.process: subprocess.Popen[str] | None = None
        self.log = db.parent / f"server-{self.port}.log"
        self._log_fp: Any = None

    def start(self) -> Server:
        env = {**os.environ, "RIDGEVALLEY_POLL_INTERVAL_S": "0.1", **self.env}
        self._log_fp = self.log.open("w")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "service.cli.serve", "--host", "127.0.0.1",
             "--port", str(self.port), "--db", str(self.db), "--workers", str(self.workers),
             "--log-level", "warning"],
            cwd=ROOT, env=env, stdout=self._log_fp, stderr=subprocess.STDOUT, text=True,
            start_new_session=True,
        )  # fmt: skip
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            assert self.process.poll() is None, self.log.read_text()
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"{self.url}/v1/health", timeout=1).status_code == 200:
                    return self
            time.sleep(0.1)
        raise AssertionError(f"server did not start: {self.log.read_text()}")

    def kill(self) -> None:
        """kill -9 the server process only (its workers are orphaned, as in a crash)."""
        assert self.process is not None
        self.process.kill()
        self.process.wait(10)

    def stop(self) -> None:
        if self.process is None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.process.pid, signal.SIGKILL)  # the server's own session
        self.process.wait(10)
        self.process = None
        self._log_fp.close()

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers=AUTH, timeout=60)


@pytest.fixture
def servers() -> Iterator[list[Server]]:
    started: list[Server] = []
    yield started
    for server in started:
        server.stop()
    for pid in orphan_pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    orphan_pids.clear()


orphan_pids: list[int] = []


def upload_demo(client: httpx.Client, data: bytes) -> dict[str, Any]:
    params = {"name": "jacksboro.npz", "vertical_datum": "NAVD88"}
    response = client.post("/v1/tiles", content=data, params=params)
    assert response.status_code == 201, response.text
    return dict(response.json())


def db_plan(db: Path, plan_id: str) -> dict[str, Any]:
    with contextlib.closing(sqlite3.connect(db, timeout=30)) as conn:
        conn.row_factory = sqlite3.Row
        return dict(conn.execute("SELECT * FROM plans WHERE id = ?", (plan_id,)).fetchone())


def wait(client: httpx.Client, location: str, *, timeout_s: float = 150) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        plan = client.get(location).json()
        if plan["status"] in ("done", "failed"):
            return dict(plan)
        time.sleep(0.1)
    raise AssertionError(f"{location} did not finish: {plan}")


def wait_running(db: Path, plan_id: str, *, timeout_s: float = 60) -> dict[str, Any]:
    """Wait until a worker process has started on the plan; return the row."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        row = db_plan(db, plan_id)
        if row["status"] == "running" and row["worker_pid"]:
            return row
        time.sleep(0.02)
    raise AssertionError(f"plan {plan_id} never started: {db_plan(db, plan_id)}")


def test_banner_says_open_mode_and_url() -> None:
    text = banner(Settings(database_path=Path("x.db"), port=8123))
    assert "http://127.0.0.1:8123/v1" in text and "OPEN development mode" in text
    text = banner(Settings(database_path=Path("x.db"), tokens={"ops": TOKEN}))
    assert "bearer tokens (1 operator(s)" in text


def test_serve_refuses_open_mode_off_loopback(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "service.cli.serve", "--host", "0.0.0.0", "--db",
         str(tmp_path / "x.db")],
        capture_output=True, text=True, timeout=60, cwd=ROOT, check=False,
        env={k: v for k, v in os.environ.items() if not k.startswith("RIDGEVALLEY_")},
    )  # fmt: skip
    assert result.returncode == 2
    assert "error [invalid_config]" in result.stderr and "127.0.0.1" in result.stderr


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_real_server_real_dem_covert_surveil_missions_and_vehicle(
    tmp_path: Path, servers: list[Server], shared_dem
) -> None:
    dem = shared_dem("srtm_bigtujunga30m_utm11.tif")
    config = SimConfig(autopilot=mav.MAV_AUTOPILOT_PX4, capacity=800, heartbeat_interval_s=0.2)
    with SimAutopilot.udp_server(config) as sim:
        vehicles = {"uav1": {"connection": f"udpout:127.0.0.1:{sim.port}",
                             "profile": "px4-multicopter"}}  # fmt: skip
        env = {"RIDGEVALLEY_TOKENS": json.dumps({"ops": TOKEN}),
               "RIDGEVALLEY_VEHICLES": json.dumps(vehicles)}  # fmt: skip
        server = Server(tmp_path / "rv.sqlite3", env=env).start()
        servers.append(server)
        assert httpx.get(f"{server.url}/v1/tiles").status_code == 401
        with server.client() as client:
            with dem.open("rb") as fp:
                # SRTM heights are orthometric on the EGM96 geoid (the README of the data).
                response = client.post(
                    "/v1/tiles",
                    files={"file": (dem.name, fp)},
                    data={"vertical_datum": "EGM96 geoid"},
                )
            assert response.status_code == 201, response.text
            tile = response.json()
            assert tile["crs"] == "EPSG:32611" and tile["size"] == {"rows": 643, "cols": 1197}
            again = client.post(
                "/v1/tiles",
                content=dem.read_bytes(),
                params={"name": dem.name, "vertical_datum": "EGM96 geoid"},
            )
            assert again.status_code == 200 and again.json()["id"] == tile["id"]

            plans = {}
            for tactic in ("covert", "surveil"):
                body = {
                    "tile_id": tile["id"], "tactic": tactic, "profile": "px4-multicopter",
                    "start": local_lonlat(tile, 0.3, 0.4), "goal": local_lonlat(tile, 0.5, 0.6),
                    "mission": {"clearance_m": 60.0},
                }  # fmt: skip
                response = client.post("/v1/plans", json=body)
                assert response.status_code == 202
                plans[tactic] = wait(client, response.headers["location"])
                assert plans[tactic]["status"] == "done", plans[tactic]["error"]
            stages = {s["name"]: s["state"] for s in plans["surveil"]["progress"]["stages"]}
            assert stages["mesh"] == stages["features"] == stages["fields"] == "cached"
            covert, surveil = (plans[t]["result"]["report"] for t in ("covert", "surveil"))
            assert covert["mean_relative_height_m"] < surveil["mean_relative_height_m"]

            for fmt, media in (("waypoints", "text/plain"), ("plan", "application/json"),
                               ("geojson", "application/geo+json")):  # fmt: skip
                download = client.get(f"/v1/plans/{plans['covert']['id']}/mission",
                                      params={"format": fmt})  # fmt: skip
                assert download.status_code == 200
                assert download.headers["content-type"].startswith(media)
                assert len(download.content) > 100

            upload = client.post(
                "/v1/vehicles/uav1/mission", json={"plan_id": plans["covert"]["id"]}
            )
            assert upload.status_code == 200, upload.text
            assert upload.json()["verified"] is True
            assert len(sim.mission) == plans["covert"]["result"]["mission"]["items"]
            health = client.get("/v1/health").json()
            assert (
                health["plans"] == {"done": 2} and health["cache"]["entries"] == 5
            )  # mesh, features, fields, sight, visibility


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_restart_mid_plan_requeues_and_finishes(
    tmp_path: Path, servers: list[Server], demo_bytes: bytes
) -> None:
    db = tmp_path / "rv.sqlite3"
    first = Server(db).start()
    servers.append(first)
    with first.client() as client:
        tile = upload_demo(client, demo_bytes)
        body = {"tile_id": tile["id"], "start": local_lonlat(tile, 0.2, 0.5),
                "goal": local_lonlat(tile, 0.8, 0.5), "profile": "ardupilot-rover"}  # fmt: skip
        location = client.post("/v1/plans", json=body).headers["location"]
    plan_id = location.rsplit("/", 1)[1]
    row = wait_running(db, plan_id)
    orphan_pids.append(row["worker_pid"])
    first.kill()  # kill -9 of the service in the middle of the plan
    assert db_plan(db, plan_id)["status"] == "running"

    second = Server(db).start()
    servers.append(second)
    with second.client() as client:
        plan = wait(client, location)
        assert plan["status"] == "done", plan["error"]
        assert plan["attempts"] == 1  # the restart is not charged to the plan
        assert client.post("/v1/plans", json=body).status_code == 200  # still one plan
    # The orphaned worker of the dead service lost its lease and stopped by itself.
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and _alive(row["worker_pid"]):
        time.sleep(0.1)
    assert not _alive(row["worker_pid"])


def _alive(pid: int) -> bool:
    from service.work.worker import process_alive

    return process_alive(pid)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_killed_worker_is_retried_then_failed_with_reason(
    tmp_path: Path, servers: list[Server], demo_bytes: bytes
) -> None:
    db = tmp_path / "rv.sqlite3"
    server = Server(db, env={"RIDGEVALLEY_MAX_ATTEMPTS": "2"}).start()
    servers.append(server)
    with server.client() as client:
        tile = upload_demo(client, demo_bytes)

        def post(fx: float) -> str:
            body = {"tile_id": tile["id"], "start": local_lonlat(tile, fx, 0.5),
                    "goal": local_lonlat(tile, 0.8, 0.5), "method": "global"}  # fmt: skip
            return client.post("/v1/plans", json=body).headers["location"]

        # One kill: the plan is retried on a fresh worker and succeeds.
        location = post(0.2)
        plan_id = location.rsplit("/", 1)[1]
        os.kill(wait_running(db, plan_id)["worker_pid"], signal.SIGKILL)
        plan = wait(client, location)
        assert plan["status"] == "done", plan["error"]
        assert plan["attempts"] == 2

        # Killed on every attempt: failed after max_attempts, with the reason.
        location = post(0.25)
        plan_id = location.rsplit("/", 1)[1]
        killed = set()
        for _ in range(2):
            row = wait_running(db, plan_id)
            while row["worker_pid"] in killed:  # the previous attempt's row, not yet updated
                time.sleep(0.02)
                row = wait_running(db, plan_id)
            killed.add(row["worker_pid"])
            os.kill(row["worker_pid"], signal.SIGKILL)
        plan = wait(client, location)
        assert plan["status"] == "failed"
        assert plan["error"]["code"] == "worker_lost"
        assert "2 time(s)" in plan["error"]["detail"]
        assert plan["attempts"] == 2
        # Posting it again starts over, and the pool still works.
        again = client.post("/v1/plans", json=client.get(location).json()["request"])
        assert again.status_code == 202
        assert wait(client, location)["status"] == "done"


def test_serve_and_replan_help_list_every_setting_and_the_readme_example_works(
    tmp_path: Path,
) -> None:
    from service.config import EXAMPLE_TOML, Settings

    for command in ("serve", "replan"):
        result = subprocess.run(
            [sys.executable, "-m", "service.cli", command, "--help"],
            capture_output=True, text=True, timeout=60, check=False,
        )  # fmt: skip
        assert result.returncode == 0, result.stderr
        for name in Settings.model_fields:
            assert f"RIDGEVALLEY_{name.upper()}" in result.stdout, (command, name)
            assert f"  {name} = " in result.stdout, (command, name)
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    assert EXAMPLE_TOML in readme  # the README shows the example the test reads
    config = tmp_path / "ops.toml"
    config.write_text(EXAMPLE_TOML)
    settings = Settings.from_toml(config)
    assert settings.auth_mode == "token" and settings.vehicles["uav1"].profile == "ardupilot-copter"


def test_the_server_runs_on_the_c_parser_and_libuv() -> None:
    # uvicorn picks httptools and uvloop when installed (pyproject lists them: per status
    # poll they cut the API's time by a quarter); the pure-Python h11 would run silently
    import uvicorn
    from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

    config = uvicorn.Config(lambda scope, receive, send: None, loop="auto", http="auto")
    config.load()
    assert config.http_protocol_class is HttpToolsProtocol
    if sys.platform != "win32":
        import uvloop

        factory = config.get_loop_factory()
        assert factory is not None
        loop = factory()
        try:
            assert isinstance(loop, uvloop.Loop)
        finally:
            loop.close()
