"""Standing missions re-planned on new terrain: real SQLite, real inbox files, real HTTP.

The terrain is the embedded real DEM (Jacksboro, USGS 3 arc-second) or a crop of it,
written back as an ``.npz`` of the same layout; "new terrain" is the same grid with a
steep ridge raised across the old path, which a ground vehicle cannot climb.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from starlette.testclient import TestClient

from service.config import Settings
from service.main import create_app
from service.replan.standing import REPLAN_LOCK, StandingStore
from service.storage.store import Store
from tests.service.conftest import LOCAL, make_settings, upload

REPO = Path(__file__).resolve().parents[2]
_M_PER_DEG = 111_320.0


# -- terrain -------------------------------------------------------------------------------


class Grid:
    """A lon/lat DEM like the demo's: elevation (H, W), north-west corner, cell size."""

    def __init__(self, elevation: np.ndarray, west: float, north: float, step: float) -> None:
        self.elevation = np.asarray(elevation, dtype=np.float64)
        self.west, self.north, self.step = west, north, step

    @classmethod
    def demo(cls, rows: slice = slice(None), cols: slice = slice(None)) -> Grid:
        from service.cli.files import DemoDEM

        with np.load(DemoDEM.path()) as d:
            step = float(d["dx"])
            west, north = float(d["xmin"]), float(d["ymin"])  # ymin holds the north edge
            elevation = d["elevation"]
        r0, c0 = rows.start or 0, cols.start or 0
        return cls(elevation[rows, cols], west + c0 * step, north - r0 * step, step)

    def npz(self, *, shift_lon_deg: float = 0.0) -> bytes:
        h, w = self.elevation.shape
        west = self.west + shift_lon_deg
        buffer = io.BytesIO()
        np.savez(
            buffer,
            elevation=self.elevation,
            xmin=west,
            xmax=west + w * self.step,
            ymin=self.north,
            ymax=self.north - h * self.step,
            dx=self.step,
            dy=self.step,
        )
        return buffer.getvalue()

    def at(self, fx: float, fy: float) -> list[float]:
        """(lon, lat) at fractions of the extent (fy from the south)."""
        h, w = self.elevation.shape
        return [self.west + fx * w * self.step, self.north - (1 - fy) * h * self.step]

    def cell_m(self) -> tuple[float, float]:
        lat = self.north - self.elevation.shape[0] * self.step / 2
        return self.step * _M_PER_DEG * np.cos(np.radians(lat)), self.step * _M_PER_DEG

    def cell_of(self, lonlat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) of the nearest cell centre of each (lon, lat)."""
        col = np.floor((lonlat[:, 0] - self.west) / self.step).astype(int)
        row = np.floor((self.north - lonlat[:, 1]) / self.step).astype(int)
        h, w = self.elevation.shape
        return np.clip(row, 0, h - 1), np.clip(col, 0, w - 1)

    def ridge_across(
        self, path_lonlat: np.ndarray, *, half_length_m: float, height_m: float
    ) -> tuple[Grid, np.ndarray]:
        """A copy with a steep ridge across the path's midpoint, and the ridge's cell mask."""
        dx_m, dy_m = self.cell_m()
        x = (path_lonlat[:, 0] - self.west) / self.step * dx_m  # metres east of the west edge
        y = (self.north - path_lonlat[:, 1]) / self.step * dy_m  # metres south of the north
        along = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
        mid = np.searchsorted(along, along[-1] / 2)
        lo, hi = max(mid - 5, 0), min(mid + 5, len(x) - 1)
        direction = np.array([x[hi] - x[lo], y[hi] - y[lo]])
        direction /= np.linalg.norm(direction)
        normal = np.array([-direction[1], direction[0]])
        h, w = self.elevation.shape
        cx, cy = np.meshgrid((np.arange(w) + 0.5) * dx_m, (np.arange(h) + 0.5) * dy_m)
        rel = np.stack([cx - x[mid], cy - y[mid]], axis=-1)
        across = rel @ normal  # along the ridge
        through = rel @ direction  # across the ridge
        mask = (np.abs(across) <= half_length_m) & (np.abs(through) <= 1.6 * max(dx_m, dy_m))
        raised = self.elevation + np.where(mask, height_m, 0.0)
        return Grid(raised, self.west, self.north, self.step), mask


def path_of(client: TestClient, mission_id: str, revision: int | None = None) -> np.ndarray:
    params = {} if revision is None else {"revision": revision}
    response = client.get(f"/v1/standing-missions/{mission_id}/path", params=params)
    assert response.status_code == 200, response.text
    for feature in response.json()["features"]:
        if feature["properties"].get("role") == "path":
            return np.asarray(feature["geometry"]["coordinates"])[:, :2]
    raise AssertionError("no path feature")


def densify(lonlat: np.ndarray, n: int = 4000) -> np.ndarray:
    along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(lonlat, axis=0).T))])
    at = np.linspace(0, along[-1], n)
    return np.column_stack([np.interp(at, along, lonlat[:, 0]), np.interp(at, along, lonlat[:, 1])])


# -- helpers -------------------------------------------------------------------------------


def wait_done(client: TestClient, mission_id: str, revision: int, timeout_s: float = 90) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        body = client.get(f"/v1/standing-missions/{mission_id}").json()
        if body["latest_revision"] == revision:
            return
        done = client.get(f"/v1/standing-missions/{mission_id}/revisions").json()["items"]
        assert all(r["status"] != "failed" for r in done), done
        time.sleep(0.1)
    raise AssertionError(f"revision {revision} of {mission_id} not done in {timeout_s} s")


def replan(settings: Settings, *extra: str) -> tuple[int, dict[str, Any]]:
    """Run ``ridgevalley replan --once --json`` as its own process; return (exit, report)."""
    result = subprocess.run(
        [sys.executable, "-m", "service.cli", *replan_args(settings), *extra],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    assert result.returncode in (0, 4), result.stderr + result.stdout
    return result.returncode, json.loads(result.stdout)


def replan_args(settings: Settings) -> list[str]:
    args = ["replan", "--once", "--json", "--db", str(settings.database_path), "--workers", "1"]
    if settings.terrain_inbox is not None:
        args += ["--inbox", str(settings.terrain_inbox)]
    if settings.replan_webhook_url is not None:
        args += ["--webhook", settings.replan_webhook_url]
    return args


def create_standing(client: TestClient, tile_id: str | None, start: Any, goal: Any) -> str:
    body: dict[str, Any] = {"name": "route blue", "start": start, "goal": goal}
    if tile_id is not None:
        body["tile_id"] = tile_id
    response = client.post("/v1/standing-missions", json=body)
    assert response.status_code == 201, response.text
    return str(response.json()["id"])


class Webhook:
    """A real HTTP server on 127.0.0.1 that records the JSON bodies POSTed to it."""

    def __init__(self) -> None:
        self.bodies: list[dict[str, Any]] = []
        received = self.bodies

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                length = int(self.headers["Content-Length"])
                received.append(json.loads(self.rfile.read(length)))
                self.send_response(204)
                self.end_headers()

            def log_message(self, format: str, *args: Any) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_port}/hook"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def webhook() -> Iterator[Webhook]:
    hook = Webhook()
    yield hook
    hook.close()


DATUM = "mean sea level (USGS DEM)"
CROP = Grid.demo(slice(120, 200), slice(150, 250))  # 80 x 100 cells, about 7.4 x 7.4 km


# -- tests ---------------------------------------------------------------------------------


def test_new_ridge_moves_the_mission_and_a_second_run_changes_nothing(
    tmp_path: Path, webhook: Webhook
) -> None:
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    settings = make_settings(tmp_path, terrain_inbox=inbox, replan_webhook_url=webhook.url)
    with TestClient(create_app(settings), base_url=LOCAL) as client:
        tile = upload(client, CROP.npz(), name="crop.npz", vertical_datum=DATUM)
        mission_id = create_standing(client, None, CROP.at(0.1, 0.5), CROP.at(0.9, 0.5))
        wait_done(client, mission_id, 1)
        first = client.get(f"/v1/standing-missions/{mission_id}").json()
        assert first["latest"]["tile_id"] == tile["id"] and first["latest"]["change"] is None
        old_path = path_of(client, mission_id)

        # A new survey of the same area: a 400 m wall across the old path's middle.
        new_grid, wall = CROP.ridge_across(old_path, half_length_m=1500.0, height_m=400.0)
        rows, cols = CROP.cell_of(densify(old_path))
        assert wall[rows, cols].any()  # the old path does cross it
        (inbox / "crop-2024-survey.npz.json").write_text(json.dumps({"vertical_datum": DATUM}))
        (inbox / "crop-2024-survey.npz.part").write_bytes(new_grid.npz())
        (inbox / "crop-2024-survey.npz.part").rename(inbox / "crop-2024-survey.npz")

        code, report = replan(settings)
        assert code == 0 and report["status"] == "done", report
        assert [f["name"] for f in report["inbox"]["ingested"]] == ["crop-2024-survey.npz"]
        assert (inbox / "ingested" / "crop-2024-survey.npz").is_file()
        new_tile = report["inbox"]["ingested"][0]["tile_id"]
        assert report["queued"] == [
            {
                "mission_id": mission_id,
                "revision": 2,
                "tile_id": new_tile,
                "plan_id": report["queued"][0]["plan_id"],
            }
        ]
        (settled,) = [s for s in report["settled"] if s["revision"] == 2]
        assert settled["status"] == "done"
        change = settled["change"]
        assert change["changed"] is True
        assert change["max_distance_m"] > 150, change
        assert 0 < change["mean_distance_m"] <= change["max_distance_m"]
        assert change["base_revision"] == 1 and change["new_tile_id"] == new_tile
        assert set(change["report_change"]) >= {"length_m", "mean_relative_height_m"}

        # The API shows revision 2 as the latest, with the same report; revision 1 stays.
        shown = client.get(f"/v1/standing-missions/{mission_id}").json()
        assert shown["latest_revision"] == 2 and shown["revisions"] == 2
        assert shown["latest"]["change"]["max_distance_m"] == change["max_distance_m"]
        old = client.get(f"/v1/standing-missions/{mission_id}/revisions/1").json()
        assert old["status"] == "done" and old["tile_id"] == tile["id"]
        np.testing.assert_allclose(path_of(client, mission_id, 1), old_path)
        # every link a revision advertises answers (the page follows links.path)
        for number in (1, 2):
            shown_revision = client.get(f"/v1/standing-missions/{mission_id}/revisions/{number}")
            for name, link in shown_revision.json()["links"].items():
                assert client.get(link).status_code == 200, (number, name, link)
        by_link = client.get(f"/v1/standing-missions/{mission_id}/revisions/1/path").json()
        assert by_link == client.get(f"/v1/standing-missions/{mission_id}/path?revision=1").json()

        # The new path goes around the wall.
        new_path = path_of(client, mission_id)
        rows, cols = CROP.cell_of(densify(new_path))
        assert not wall[rows, cols].any()

        # Downloads use the latest revision unless told otherwise.
        latest = client.get(f"/v1/standing-missions/{mission_id}/mission")
        assert latest.status_code == 200, latest.text
        assert latest.headers["x-revision"] == "2"
        assert latest.text.startswith("QGC WPL 110")
        older = client.get(f"/v1/standing-missions/{mission_id}/mission?revision=1&format=plan")
        assert older.headers["x-revision"] == "1" and json.loads(older.text)["fileType"] == "Plan"

        # The operator's webhook heard about revision 2 (and revision 1, settled earlier).
        revisions = {
            (r["mission_id"], r["revision"]) for b in webhook.bodies for r in b["revisions"]
        }
        assert (mission_id, 2) in revisions
        sent = [r for b in webhook.bodies for r in b["revisions"] if r["revision"] == 2]
        assert sent[0]["change"]["changed"] is True

        # Twice: nothing new, nothing re-planned, nothing sent again.
        (inbox / "again.npz").write_bytes(new_grid.npz())  # the same bytes under a new name
        hooks_before = len(webhook.bodies)
        code, again = replan(settings)
        assert code == 0 and again["status"] == "done"
        assert again["queued"] == [] and again["settled"] == []
        assert again["inbox"] == {"ingested": [], "quarantined": [], "known": 1}
        assert client.get(f"/v1/standing-missions/{mission_id}").json()["revisions"] == 2
        assert len(webhook.bodies) == hooks_before

        runs = client.get("/v1/replan/runs").json()["items"]
        assert [r["status"] for r in runs] == ["done", "done"]
        assert runs[1]["report"]["queued"][0]["revision"] == 2
        versions = client.get("/v1/replan/terrain").json()["items"]
        assert [v["tile_id"] for v in versions] == [new_tile, tile["id"]]  # newest first


def test_tile_elsewhere_triggers_nothing_and_a_corrupt_file_is_quarantined(
    tmp_path: Path,
) -> None:
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    settings = make_settings(tmp_path, terrain_inbox=inbox)
    with TestClient(create_app(settings), base_url=LOCAL) as client:
        tile = upload(client, CROP.npz(), name="crop.npz")
        mission_id = create_standing(client, tile["id"], CROP.at(0.1, 0.5), CROP.at(0.9, 0.5))
        wait_done(client, mission_id, 1)

        (inbox / "a-broken.tif").write_bytes(b"II*\x00 this is not a GeoTIFF " * 50)
        (inbox / "b-elsewhere.npz").write_bytes(CROP.npz(shift_lon_deg=1.0))  # 90 km east
        (inbox / "c-empty.hgt").write_bytes(b"")
        (inbox / "notes.txt").write_text("sidecars and notes are not terrain")
        code, report = replan(settings)
        assert code == 0 and report["status"] == "done", report

        quarantined = {f["name"]: f for f in report["inbox"]["quarantined"]}
        assert set(quarantined) == {"a-broken.tif", "c-empty.hgt"}
        assert quarantined["a-broken.tif"]["code"] in ("corrupt_file", "unknown_format")
        assert (inbox / "quarantine" / "a-broken.tif").is_file()
        error = (inbox / "quarantine" / "a-broken.tif.error.txt").read_text()
        assert error.startswith(quarantined["a-broken.tif"]["code"])
        # The bad files did not stop the good one, which lies elsewhere: no re-plan.
        assert [f["name"] for f in report["inbox"]["ingested"]] == ["b-elsewhere.npz"]
        assert report["queued"] == [] and report["skipped"] == []
        assert (inbox / "notes.txt").is_file()
        listed = client.get("/v1/replan/quarantine").json()["items"]
        assert {f["name"] for f in listed} == {"a-broken.tif", "c-empty.hgt"}
        assert client.get(f"/v1/standing-missions/{mission_id}").json()["revisions"] == 1

        # A new tile that crosses the corridor without holding both endpoints is skipped.
        east_half = Grid(CROP.elevation[:, 50:], CROP.west + 50 * CROP.step, CROP.north, CROP.step)
        upload(client, east_half.npz(), name="east-half.npz")
        code, report = replan(settings)
        assert report["queued"] == []
        assert [s["mission_id"] for s in report["skipped"]] == [mission_id]


def _standing_mission_and_new_ridge(tmp_path: Path) -> Settings:
    """A standing mission planned on the demo, then a DEM with a ridge across its path in
    the inbox (for the re-plan job to find); return the settings."""
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    settings = make_settings(tmp_path, terrain_inbox=inbox)
    demo = Grid.demo()
    from service.cli.files import DemoDEM

    with TestClient(create_app(settings), base_url=LOCAL) as client:
        upload(client, demo.npz(), name="jacksboro.npz")
        mission_id = create_standing(
            client, None, list(DemoDEM.start_lonlat), list(DemoDEM.goal_lonlat)
        )
        wait_done(client, mission_id, 1, timeout_s=120)
        old_path = path_of(client, mission_id)
    new_grid, _ = demo.ridge_across(old_path, half_length_m=3000.0, height_m=400.0)
    (inbox / "jacksboro-v2.npz").write_bytes(new_grid.npz())
    return settings


def test_killed_mid_run_the_next_run_finishes_without_repeating(tmp_path: Path) -> None:
    settings = _standing_mission_and_new_ridge(tmp_path)
    # The service is down now: the cron job's own pool does the planning.

    runner = subprocess.Popen(
        [sys.executable, "-m", "service.cli", *replan_args(settings)],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    plan_id = None
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and plan_id is None:
            time.sleep(0.05)
            with sqlite3.connect(settings.database_path) as conn:
                row = conn.execute(
                    "SELECT p.id FROM plans p JOIN standing_revisions r ON r.plan_id = p.id"
                    " WHERE r.revision = 2 AND p.status = 'running'"
                    " AND p.worker_pid IS NOT NULL"
                ).fetchone()
            plan_id = None if row is None else row[0]
        assert plan_id is not None, "the re-plan never started planning"
        os.kill(runner.pid, signal.SIGKILL)  # mid-plan
    finally:
        runner.wait(timeout=30)

    code, report = replan(settings)
    assert code == 0 and report["status"] == "done", report
    assert report["recovered_plans"] == [plan_id]
    assert report["queued"] == []  # revision 2 was queued by the killed run, not again
    assert [(s["revision"], s["status"]) for s in report["settled"]] == [(2, "done")], report
    assert report["settled"][0]["change"]["changed"] is True
    with sqlite3.connect(settings.database_path) as conn:
        revisions = conn.execute(
            "SELECT revision, status FROM standing_revisions ORDER BY revision"
        ).fetchall()
        attempts = conn.execute("SELECT attempts FROM plans WHERE id = ?", (plan_id,)).fetchone()
        runs = conn.execute("SELECT status FROM replan_runs ORDER BY started_at").fetchall()
    assert revisions == [(1, "done"), (2, "done")]
    assert attempts == (1,)  # the killed attempt was not charged
    assert runs == [("running",), ("done",)]  # the killed run's record says it never ended


def test_one_runner_at_a_time_through_the_lock(tmp_path: Path) -> None:
    settings = make_settings(tmp_path)
    with Store.open(settings.database_path) as store:
        store.migrate()
        standing = StandingStore(store)
        assert standing.acquire_lock(REPLAN_LOCK, "someone", lease_s=60)
        code, report = replan(settings)
        assert code == 0 and report["status"] == "locked"
        assert report["lock"]["pid"] == os.getpid()
        assert not standing.acquire_lock(REPLAN_LOCK, "another", lease_s=60)
        standing.release_lock(REPLAN_LOCK, "someone")

        # A holder that died (kill -9) does not block the next runner until its lease ends.
        dead = subprocess.Popen([sys.executable, "-c", "pass"])
        dead.wait()
        with store.write() as conn:
            conn.execute(
                "INSERT INTO job_locks VALUES (?, 'ghost', ?, ?, ?, ?)",
                (REPLAN_LOCK, dead.pid, os.uname().nodename, time.time(), time.time() + 3600),
            )
        code, report = replan(settings)
        assert code == 0 and report["status"] == "done"
        assert standing.lock_holder(REPLAN_LOCK) is None  # released at the end


def test_standing_mission_needs_terrain_under_both_endpoints(tmp_path: Path) -> None:
    settings = make_settings(tmp_path)
    with TestClient(create_app(settings), base_url=LOCAL) as client:
        upload(client, CROP.npz(), name="crop.npz")
        far = client.post(
            "/v1/standing-missions",
            json={"name": "x", "start": CROP.at(0.5, 0.5), "goal": [10.0, 10.0]},
        )
        assert far.status_code == 422 and far.json()["code"] == "no_terrain"
        missing = client.get("/v1/standing-missions/nope")
        assert missing.status_code == 404
        vehicle = client.post(
            "/v1/standing-missions",
            json={
                "name": "x",
                "start": CROP.at(0.2, 0.5),
                "goal": CROP.at(0.8, 0.5),
                "vehicle": "v",
            },
        )
        assert vehicle.status_code == 422 and vehicle.json()["code"] == "unknown_vehicle"


def test_serve_runs_the_job_on_its_interval_through_its_own_pool(tmp_path: Path) -> None:
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    settings = make_settings(tmp_path, terrain_inbox=inbox, replan_interval_s=0.2)
    with TestClient(create_app(settings), base_url=LOCAL) as client:
        upload(client, CROP.npz(), name="crop.npz", vertical_datum=DATUM)
        mission_id = create_standing(client, None, CROP.at(0.1, 0.5), CROP.at(0.9, 0.5))
        wait_done(client, mission_id, 1)
        new_grid, _ = CROP.ridge_across(
            path_of(client, mission_id), half_length_m=1500.0, height_m=400.0
        )
        (inbox / "survey.npz").write_bytes(new_grid.npz())
        wait_done(client, mission_id, 2)
        shown = client.get(f"/v1/standing-missions/{mission_id}").json()
        assert shown["latest"]["change"]["changed"] is True
        assert shown["latest"]["reason"] == "new_terrain"
        time.sleep(0.5)  # more runs: nothing more happens
        assert client.get(f"/v1/standing-missions/{mission_id}").json()["revisions"] == 2
        runs = client.get("/v1/replan/runs").json()["items"]
        assert any(r["report"].get("queued") for r in runs)


def test_a_standing_mission_keeps_its_observers(tmp_path: Path) -> None:
    settings = make_settings(tmp_path)
    with TestClient(create_app(settings), base_url=LOCAL) as client:
        upload(client, CROP.npz(), name="crop.npz", vertical_datum=DATUM)
        watcher = CROP.at(0.5, 0.8)
        body = {
            "name": "route amber",
            "start": CROP.at(0.1, 0.5),
            "goal": CROP.at(0.9, 0.5),
            "observers": [{"lon": watcher[0], "lat": watcher[1], "label": "tower"}],
        }
        response = client.post("/v1/standing-missions", json=body)
        assert response.status_code == 201, response.text
        mission_id = response.json()["id"]
        wait_done(client, mission_id, 1)
        latest = client.get(f"/v1/standing-missions/{mission_id}").json()["latest"]
        plan = client.get(f"/v1/plans/{latest['plan_id']}").json()
        assert plan["request"]["observers"][0]["label"] == "tower"
        exposure = plan["result"]["exposure"]
        assert exposure["given_observers"][0]["lon"] == pytest.approx(watcher[0], abs=1e-6)
        assert plan["result"]["report"]["observers_seen_share"] is not None


def test_a_run_that_times_out_is_incomplete_and_frees_the_lock(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    settings = _standing_mission_and_new_ridge(tmp_path)
    monkeypatch.setenv("RIDGEVALLEY_REPLAN_TIMEOUT_S", "0.2")  # far less than one plan
    code, report = replan(settings)
    assert code == 4 and report["status"] == "incomplete", report
    with Store.open(settings.database_path) as store:
        standing = StandingStore(store)
        assert standing.lock_holder(REPLAN_LOCK) is None  # released, not left to its lease
        runs = [tuple(r) for r in store.read().execute("SELECT status FROM replan_runs")]
    assert runs == [("incomplete",)]
    with Store.open(settings.database_path) as store:  # the next run can take the lock
        assert StandingStore(store).acquire_lock(REPLAN_LOCK, "next", lease_s=60)


def _inbox_with_files(tmp_path: Path, names: list[str]) -> tuple[StandingStore, Path]:
    store = Store(tmp_path / "db.sqlite3")
    store.migrate()
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    for i, name in enumerate(names):
        (inbox / name).write_bytes(CROP.npz(shift_lon_deg=0.001 * i))
    return StandingStore(store), inbox


def test_a_busy_or_stopping_service_defers_inbox_files_instead_of_quarantining(
    tmp_path: Path,
) -> None:
    """Only the file's own failure quarantines it: busy, stopping or cancelled leave it."""
    from service.replan.loop import scan_inbox
    from service.work.runner import RunnerClosedError, ServiceBusyError

    standing, inbox = _inbox_with_files(tmp_path, ["a.npz", "b.npz", "c.npz"])
    refusals = iter(
        [ServiceBusyError("busy", retry_after_s=1), RunnerClosedError("stopping"),
         TimeoutError("the job took longer than its 60 s")]
    )  # fmt: skip

    def describe(data: bytes, options: dict[str, str | None]) -> dict[str, Any]:
        raise next(refusals)

    report = scan_inbox(standing, inbox, max_cells=10**7, describe=describe)
    assert report["deferred"] == ["a.npz", "b.npz"]
    assert (inbox / "a.npz").is_file() and (inbox / "b.npz").is_file()
    # a file that takes too long to decode is the file's problem: quarantined, named so
    assert [(q["name"], q["code"]) for q in report["quarantined"]] == [("c.npz", "timeout")]
    assert "60 s" in report["quarantined"][0]["detail"]
    assert standing.inbox_file(hashlib.sha256((inbox / "a.npz").read_bytes()).hexdigest()) is None

    # the next run, with a decoder that works, ingests what was deferred
    again = scan_inbox(standing, inbox, max_cells=10**7)
    assert sorted(f["name"] for f in again["ingested"]) == ["a.npz", "b.npz"]


def test_a_stopped_scan_ends_before_the_next_file(tmp_path: Path) -> None:
    from service.replan.loop import scan_inbox

    standing, inbox = _inbox_with_files(tmp_path, ["a.npz", "b.npz"])
    stop = threading.Event()
    stop.set()
    report = scan_inbox(standing, inbox, max_cells=10**7, stop=stop)
    assert report["deferred"] == ["a.npz", "b.npz"] and not report["quarantined"]
    assert (inbox / "a.npz").is_file()
