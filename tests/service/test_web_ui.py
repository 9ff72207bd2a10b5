"""End to end in a real browser: plan a mission on a shared real DEM through the page.

Starts the real app with uvicorn on 127.0.0.1 (a subprocess, as in production: the job
runner's worker processes need a real ``__main__``), drives Debian's headless Chromium with
Playwright, uploads the Big Tujunga SRTM GeoTIFF through the page's file input, clicks a
start and a goal on the map, plans, checks that the path is drawn on the canvas and that
the mission files download, and saves a screenshot in the test's tmp dir.

Needs ``/usr/bin/chromium`` (apt package ``chromium``) and the ``playwright`` Python
package; skips with the reason otherwise.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import subprocess
import sys
import textwrap
import time
import urllib.parse
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = os.environ.get("RIDGEVALLEY_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
DEM = "srtm_bigtujunga30m_utm11.tif"
START_LONLAT, GOAL_LONLAT = (-118.2, 34.3), (-118.15, 34.32)
ROVER_START, ROVER_GOAL = (-118.125, 34.32), (-118.05, 34.30)
SCREENSHOT_COPY = os.environ.get("RIDGEVALLEY_SCREENSHOT")  # also save it here, if set
# CI keeps the screenshots of every browser test here (.ci/run sets it)
SCREENSHOT_DIR = os.environ.get("RIDGEVALLEY_SCREENSHOT_DIR")

pytestmark = pytest.mark.slow

SERVER = textwrap.dedent(
    """
    import json
    import sys
    from pathlib import Path

    import uvicorn
    from fastapi import Depends

    from service.api.deps import current_operator
    from service.api.routes import preview, ui
    from service.config import Settings
    from service.main import create_app


    def main() -> None:
        vehicles = json.loads(sys.argv[3]) if len(sys.argv) > 3 else {}
        extra = json.loads(sys.argv[4]) if len(sys.argv) > 4 else {}
        settings = Settings(
            database_path=Path(sys.argv[1]), workers=2, plan_timeout_s=240.0, poll_interval_s=0.1,
            vehicles=vehicles, **extra,
        )
        app = create_app(settings)
        paths = {getattr(route, "path", None) for route in app.routes}
        if "/v1/plans/{plan_id}/preview.png" not in paths:
            auth = [Depends(current_operator)]
            app.include_router(preview.router, prefix="/v1", dependencies=auth)
        if "/" not in paths:
            app.include_router(ui.router)
        uvicorn.run(app, host="127.0.0.1", port=int(sys.argv[2]), log_level="warning")


    if __name__ == "__main__":  # the worker processes import this module too
        main()
    """
)


def screenshot(page: Any, tmp_path: Path, name: str) -> Path:
    """Save the page as `name`.png in the test's tmp dir, and in CI's artefacts when set."""
    shot = tmp_path / f"{name}.png"
    page.screenshot(path=str(shot))
    if SCREENSHOT_DIR:
        Path(SCREENSHOT_DIR).mkdir(parents=True, exist_ok=True)
        shutil.copy(shot, Path(SCREENSHOT_DIR) / shot.name)
    return shot


def upload_through_page(page: Any, dem: Path) -> None:
    """Upload `dem` through the page's file input, on the EGM96 geoid (SRTM's heights)."""
    page.click("#upload-options summary")
    page.fill("#upload-datum", "EGM96 geoid")
    page.set_input_files("#tile-file", str(dem))
    page.wait_for_function("document.body.dataset.tileLoaded === '1'", timeout=60_000)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def live_server(tmp_path: Path) -> Iterator[str]:
    """Base URL of the real app served by uvicorn on 127.0.0.1 (stopped after the test)."""
    with serving(tmp_path) as base:
        yield base


@contextlib.contextmanager
def serving(
    tmp_path: Path, vehicles: dict[str, Any] | None = None, **settings: Any
) -> Iterator[str]:
    """Serve the real app on 127.0.0.1 with the operator's `vehicles` and other `settings`
    (JSON values); yield its base URL."""
    script = tmp_path / "serve.py"
    script.write_text(SERVER)
    port = _free_port()
    repo = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=str(repo))
    log = (tmp_path / "server.log").open("wb")
    process = subprocess.Popen(
        [
            sys.executable,
            str(script),
            str(tmp_path / "db.sqlite3"),
            str(port),
            json.dumps(vehicles or {}),
            json.dumps(settings),
        ],
        cwd=repo,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 30
        while True:
            if process.poll() is not None:
                raise AssertionError(f"server exited: {(tmp_path / 'server.log').read_text()}")
            with (
                contextlib.suppress(OSError),
                urllib.request.urlopen(base + "/v1/health", timeout=1) as r,
            ):
                if r.status == 200:
                    break
            if time.monotonic() > deadline:
                raise AssertionError("server did not start in 30 s")
            time.sleep(0.2)
        yield base
    finally:
        process.terminate()
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        log.close()


@pytest.fixture
def browser_page(tmp_path: Path) -> Iterator[Any]:
    """A Playwright page in headless Debian Chromium with an empty profile."""
    if not (Path(CHROMIUM).is_file() or shutil.which(CHROMIUM)):
        pytest.skip(f"Chromium not installed at {CHROMIUM} (apt-get install chromium)")
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="the playwright Python package is not installed"
    )
    with sync_api.sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            str(tmp_path / "chromium-profile"),
            executable_path=CHROMIUM,
            args=CHROMIUM_ARGS,
            headless=True,
            accept_downloads=True,
            viewport={"width": 1400, "height": 900},
        )
        try:
            yield context.new_page()
        finally:
            context.close()


def test_plan_a_mission_through_the_page(
    live_server: str, browser_page: Any, shared_dem: Callable[[str], Path], tmp_path: Path
) -> None:
    page = browser_page
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    asked: list[str] = []
    page.on("request", lambda request: asked.append(request.url))
    page.goto(live_server + "/")
    page.wait_for_function("document.querySelectorAll('#profile option').length > 0")

    upload_through_page(page, shared_dem(DEM))  # the real DEM, through the file input
    assert DEM in page.inner_text("#tile-select")
    page.wait_for_function("Number(document.body.dataset.features) > 0", timeout=240_000)

    # start and goal by clicking the map where those lon/lat are drawn
    box = page.locator("#map").bounding_box()
    for lon, lat in (START_LONLAT, GOAL_LONLAT):
        x, y = page.evaluate(f"window.ridgevalley.toScreen({lon}, {lat})")
        page.mouse.click(box["x"] + x, box["y"] + y)
    start = page.evaluate("window.ridgevalley.state.start")
    goal = page.evaluate("window.ridgevalley.state.goal")
    assert start == pytest.approx(START_LONLAT, abs=0.002)
    assert goal == pytest.approx(GOAL_LONLAT, abs=0.002)

    # one observer, placed by a click between start and goal, eye height set to 5 m
    page.click("#pick-observer")
    mid = [(a + b) / 2 for a, b in zip(START_LONLAT, GOAL_LONLAT, strict=True)]
    x, y = page.evaluate(f"window.ridgevalley.toScreen({mid[0]}, {mid[1]})")
    page.mouse.click(box["x"] + x, box["y"] + y)
    assert page.evaluate("window.ridgevalley.state.observers.length") == 1
    page.fill("#observer-list input[aria-label='observer 1 eye height, metres']", "5")
    page.dispatch_event(
        "#observer-list input[aria-label='observer 1 eye height, metres']", "change"
    )
    # the observer's viewshed is shaded on the map, at the eye height given
    page.wait_for_function("window.ridgevalley.state.viewshedsShown === 1", timeout=60_000)
    keys = page.evaluate("[...window.ridgevalley.state.viewsheds.keys()]")
    assert keys[-1].endswith(",5,")  # lon,lat,eye 5 m,range unlimited (empty)
    share = page.evaluate("[...window.ridgevalley.state.viewsheds.values()].at(-1).seen")
    assert 0.0 < share < 0.9
    page.uncheck("#show-viewsheds")
    assert page.evaluate("window.ridgevalley.state.viewshedsShown") == 0
    page.check("#show-viewsheds")
    page.wait_for_function("window.ridgevalley.state.viewshedsShown === 1")
    # the observer can be dragged (its viewshed follows), and dragged back
    ox, oy = box["x"] + x, box["y"] + y
    views = page.evaluate("window.ridgevalley.state.viewsheds.size")
    for (ax, ay), (bx, by) in (((ox, oy), (ox + 60, oy + 40)), ((ox + 60, oy + 40), (ox, oy))):
        page.mouse.move(ax, ay)
        page.mouse.down()
        page.mouse.move(bx, by, steps=8)
        page.mouse.up()
        moved = page.evaluate("window.ridgevalley.state.observers[0].lonlat")
        there = page.evaluate(f"window.ridgevalley.fromScreen({bx - box['x']}, {by - box['y']})")
        assert moved == pytest.approx(there, abs=1e-6)  # sub-pixel mouse rounding
        page.wait_for_function("window.ridgevalley.state.viewshedsShown === 1")
    # each place the observer stood got its own view, each asked for once
    assert page.evaluate("window.ridgevalley.state.viewsheds.size") >= views + 1
    views_asked = [url for url in asked if "/viewshed.png" in url]
    assert views_asked and len(views_asked) == len(set(views_asked)), views_asked
    assert page.evaluate("window.ridgevalley.state.observers.length") == 1
    assert page.evaluate("window.ridgevalley.state.start") == pytest.approx(START_LONLAT, abs=0.002)

    page.check("input[name=tactic][value=covert]")
    assert page.is_enabled("#objective")  # the default rover profile may plan by time
    page.select_option("#profile", "ardupilot-copter")
    assert page.is_disabled("#objective")  # aircraft have no ground speed model
    page.click("#plan-button")
    page.wait_for_function(
        "['done', 'failed'].includes(document.body.dataset.state)", timeout=240_000
    )
    assert page.evaluate("document.body.dataset.state") == "done", page.inner_text("#message")

    # the path is drawn: canvas pixels along it are the path colour (#ffd60a)
    share = page.evaluate(
        """() => {
            const canvas = document.getElementById('map');
            const ctx = canvas.getContext('2d');
            const dpr = window.devicePixelRatio || 1;
            const pts = window.ridgevalley.pathScreenPoints();
            let hits = 0, n = 0;
            for (let i = Math.floor(pts.length * 0.1); i < pts.length * 0.9; i++) {
                const [x, y] = pts[i];
                const d = ctx.getImageData(Math.round(x * dpr), Math.round(y * dpr), 1, 1).data;
                n += 1;
                if (d[0] > 215 && d[1] > 175 && d[1] < 250 && d[2] < 80) hits += 1;
            }
            return n ? hits / n : 0;
        }"""
    )
    assert share > 0.8
    assert "km" in page.inner_text("#report")
    # the plan went out with the observer, and the report says what it sees
    sent = page.evaluate("window.ridgevalley.state.plan.request.observers")
    assert len(sent) == 1 and sent[0]["eye_m"] == 5
    assert sent[0]["lon"] == pytest.approx(mid[0], abs=0.002)
    assert "seen by the given observers" in page.inner_text("#report")
    assert page.evaluate("Array.isArray(window.ridgevalley.state.exposedStretches)")

    # the mission files download
    for suffix in ("waypoints", "plan"):
        with page.expect_download() as info:
            page.click(f"#downloads button[data-download$='.{suffix}']")
        target = tmp_path / info.value.suggested_filename
        info.value.save_as(target)
        text = target.read_text()
        if suffix == "waypoints":
            assert text.startswith("QGC WPL 110")
        else:
            assert '"fileType": "Plan"' in text or '"fileType":"Plan"' in text

    # a rover by drive time, between points a 25 degree limit connects (the pair above
    # needs 43 degrees): the report gives the drive and its yardstick
    before = page.evaluate("[window.ridgevalley.state.start, window.ridgevalley.state.goal]")
    page.dblclick("#map")  # back to the whole tile (the view framed the last route)
    # the double click's own clicks placed nothing (the pick was still "observer")
    assert page.evaluate("window.ridgevalley.state.observers.length") == 1
    assert (
        page.evaluate("[window.ridgevalley.state.start, window.ridgevalley.state.goal]") == before
    )
    # ... and the plan it briefly dropped is back on offer, with its link
    assert page.is_visible("#result") and "&plan=" in page.url
    assert page.evaluate("window.ridgevalley.state.plan.status") == "done"
    for button, (lon, lat) in (("#pick-start", ROVER_START), ("#pick-goal", ROVER_GOAL)):
        page.click(button)
        x, y = page.evaluate(f"window.ridgevalley.toScreen({lon}, {lat})")
        page.mouse.click(box["x"] + x, box["y"] + y)
    assert page.evaluate("window.ridgevalley.state.start") == pytest.approx(ROVER_START, abs=0.002)
    assert page.evaluate("window.ridgevalley.state.goal") == pytest.approx(ROVER_GOAL, abs=0.002)
    # new points: the old plan's route, result, upload and link are gone
    assert page.is_hidden("#result") and "plan=" not in page.url
    assert page.evaluate("window.ridgevalley.state.plan") is None
    assert page.evaluate("window.ridgevalley.state.path") is None
    page.select_option("#profile", "ardupilot-rover")
    assert page.inner_text("#max-slope-default") == "(default: 25°)"
    page.select_option("#objective", "time")
    # the slope layer shows the ground steeper than the limit in force
    page.check("#show-steep")
    page.wait_for_function("window.ridgevalley.state.steep !== null")
    at_default = page.evaluate("window.ridgevalley.state.steepShare")  # 25 degrees
    page.fill("#max-slope", "10")
    gentle = page.evaluate("window.ridgevalley.state.steepShare")
    page.fill("#max-slope", "60")
    steep = page.evaluate("window.ridgevalley.state.steepShare")
    assert gentle > at_default > steep and 0.0 < at_default < 1.0, (gentle, at_default, steep)
    count_tinted = """() => {
            const ctx = document.getElementById('map').getContext('2d');
            const d = ctx.getImageData(0, 0, ctx.canvas.width, ctx.canvas.height).data;
            let n = 0;
            for (let i = 0; i < d.length; i += 4) {
                if (d[i] > 150 && d[i + 1] < 90 && d[i + 2] > 100) n++;
            }
            return n;
        }"""
    tinted = page.evaluate(count_tinted)
    assert tinted > 0  # the steep ground is drawn on the map
    page.uncheck("#show-steep")
    assert page.evaluate(count_tinted) < tinted / 10  # and only while asked for
    # too tight a slope limit: no_path, and the page offers the limit that connects them
    page.fill("#max-slope", "1")
    page.click("#plan-button")
    page.wait_for_function(
        "['done', 'failed'].includes(document.body.dataset.state)", timeout=240_000
    )
    assert page.evaluate("document.body.dataset.state") == "failed"
    assert "(no_path)" in page.inner_text("#message")
    limit = page.evaluate("window.ridgevalley.state.plan.error.connecting_slope_deg")
    assert 1.0 < limit <= 25.0
    assert page.is_visible("#hint-action")
    assert page.inner_text("#hint-action") == f"Plan again with a {limit:g}° limit"
    page.click("#hint-action")
    page.wait_for_function(
        "['done', 'failed'].includes(document.body.dataset.state)", timeout=240_000
    )
    assert page.evaluate("document.body.dataset.state") == "done", page.inner_text("#message")
    assert page.evaluate("window.ridgevalley.state.plan.request.search.max_slope_deg") == limit
    assert page.is_hidden("#hint-action")
    assert page.evaluate("window.ridgevalley.state.plan.request.objective") == "time"
    report = page.inner_text("#report")
    assert "drive (by time)" in report and "Wh" in report
    assert "fastest_within_limits" in report
    # saved as a standing mission: listed on the page, with the request just planned
    page.fill("#standing-name", "rover route")
    page.click("#standing-save")
    page.wait_for_function(
        "document.getElementById('standing-list').textContent.includes('rover route')"
    )
    with urllib.request.urlopen(f"{live_server}/v1/standing-missions", timeout=5) as r:
        (standing,) = json.loads(r.read())["items"]
    assert standing["request"]["search"]["max_slope_deg"] == limit
    assert standing["request"]["objective"] == "time"

    shot = screenshot(page, tmp_path, "web_ui")
    if SCREENSHOT_COPY:
        shutil.copy(shot, SCREENSHOT_COPY)
    # the URL keeps the tile and the plan: a reload (or the link, shared) returns to them
    plan_id = page.evaluate("window.ridgevalley.state.plan.id")
    tile_id = page.evaluate("window.ridgevalley.state.tile.id")
    assert page.url.endswith(f"/?tile={tile_id}&plan={plan_id}")
    points = page.evaluate("window.ridgevalley.state.path.length")
    page.reload()
    page.wait_for_function(
        "['done', 'failed'].includes(document.body.dataset.state)", timeout=120_000
    )
    assert page.evaluate("document.body.dataset.state") == "done", page.inner_text("#message")
    assert page.evaluate("window.ridgevalley.state.plan.id") == plan_id
    assert page.input_value("#tile-select") == tile_id
    assert page.evaluate("window.ridgevalley.state.path.length") == points
    assert page.evaluate("window.ridgevalley.state.start") == pytest.approx(ROVER_START, abs=0.002)
    assert page.evaluate("window.ridgevalley.state.observers.length") == 1
    assert page.input_value("#profile") == "ardupilot-rover"
    assert page.input_value("#objective") == "time"
    assert float(page.input_value("#max-slope")) == limit
    assert "drive (by time)" in page.inner_text("#report")
    # the tile keeps its uploaded file's name until renamed here, for every client
    assert page.input_value("#tile-name") == DEM
    page.click("#tile-rename summary")
    page.fill("#tile-name", "Big Tujunga 30 m")
    page.click("#tile-name-save")
    page.wait_for_function("document.getElementById('message').textContent.includes('Renamed')")
    assert "Big Tujunga 30 m (" in page.inner_text("#tile-select")
    with urllib.request.urlopen(f"{live_server}/v1/tiles/{tile_id}", timeout=5) as r:
        assert json.loads(r.read())["name"] == "Big Tujunga 30 m"
    # a link to a plan that is not there says so, on its tile
    page.goto(f"{live_server}/?tile={tile_id}&plan=no-such-plan")
    page.wait_for_function("document.body.dataset.tileLoaded === '1'", timeout=60_000)
    page.wait_for_function(
        "document.getElementById('message').textContent.includes('no-such-plan')"
    )
    assert "not available" in page.inner_text("#message")

    assert not errors, errors


def test_api_docs_render_with_no_network_but_this_server(
    live_server: str, browser_page: Any
) -> None:
    """Swagger UI draws every operation with all other origins cut off (air-gapped)."""
    page = browser_page
    foreign: list[str] = []

    def only_here(route: Any) -> None:
        if route.request.url.startswith(live_server):
            route.continue_()
        else:
            foreign.append(route.request.url)
            route.abort()

    page.route("**/*", only_here)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(live_server + "/docs")
    page.wait_for_selector(".opblock", timeout=60_000)
    operations = page.locator(".opblock").count()
    assert operations >= 20, operations
    assert "ridgevalley" in page.inner_text(".information-container")
    assert not foreign, foreign
    assert not errors, errors


def test_every_control_has_a_name_and_tab_reaches_the_main_flow_in_order(
    live_server: str, browser_page: Any
) -> None:
    """Accessibility: each control has an accessible name (label, aria-label or text), and
    the controls of the main flow are reachable with Tab in the page's order."""
    page = browser_page
    page.goto(live_server + "/")
    page.wait_for_function("document.querySelectorAll('#profile option').length > 0")
    unnamed = page.evaluate(
        """() => [...document.querySelectorAll('input, select, button, textarea')]
            .filter((el) => {
                const labelled = (el.labels && el.labels.length > 0)
                    || el.getAttribute('aria-label') || el.getAttribute('aria-labelledby')
                    || (el.tagName === 'BUTTON' && el.textContent.trim());
                return !labelled;
            })
            .map((el) => el.outerHTML.slice(0, 120))"""
    )
    assert unnamed == []
    # Tab walks through the main flow's controls in order
    wanted = ["tile-select", "tile-file", "pick-start", "pick-goal", "pick-nogo", "profile",
              "objective", "max-slope", "map"]  # fmt: skip
    seen: list[str] = []
    page.focus("body")
    for _ in range(100):
        page.keyboard.press("Tab")
        focused = page.evaluate("document.activeElement && document.activeElement.id")
        if focused in wanted and focused not in seen:
            seen.append(focused)
    assert seen == wanted, seen


def test_upload_a_planned_mission_to_a_vehicle_from_the_page(
    browser_page: Any, shared_dem: Callable[[str], Path], tmp_path: Path
) -> None:
    """Plan for a PX4 copter, upload it to MAVSDK's mission server (the vehicle side of a
    real MAVLink stack) configured as the operator's vehicle, and read the items back."""
    from tests.mavlink.mavsdk_peer import MavsdkVehicle

    page = browser_page
    with (
        MavsdkVehicle() as vehicle,
        serving(tmp_path, {"px4-1": {"connection": f"udpout:127.0.0.1:{vehicle.port}",
                                    "profile": "px4-multicopter", "description": "test copter"}})
        as live,
    ):  # fmt: skip
        page.goto(live + "/")
        page.wait_for_function("document.querySelectorAll('#profile option').length > 0")
        upload_through_page(page, shared_dem(DEM))
        box = page.locator("#map").bounding_box()
        for lon, lat in (START_LONLAT, GOAL_LONLAT):
            x, y = page.evaluate(f"window.ridgevalley.toScreen({lon}, {lat})")
            page.mouse.click(box["x"] + x, box["y"] + y)
        page.select_option("#profile", "px4-multicopter")
        page.click("#plan-button")
        page.wait_for_function(
            "['done', 'failed'].includes(document.body.dataset.state)", timeout=240_000
        )
        assert page.evaluate("document.body.dataset.state") == "done", page.inner_text("#message")
        assert page.is_visible("#vehicle-upload")
        assert page.inner_text("#vehicle-select") == "px4-1 (test copter)"
        page.click("#upload-button")
        page.wait_for_function("window.ridgevalley.state.upload !== null", timeout=120_000)
        report = page.evaluate("window.ridgevalley.state.upload")
        items = page.evaluate("window.ridgevalley.state.plan.result.mission.items")
        assert report["verified"] and report["items"] == items
        assert vehicle.results()[-1] == ("SUCCESS", items)  # what the vehicle itself took
        rows = page.locator("#upload-result tr").count()
        assert rows == items + 2  # the summary, the header, one row per item read back
        assert "✓ as sent" in page.inner_text("#upload-result")


def _auth(token: str | None) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"} if token else {}


def _post_tile(base: str, path: Path, token: str | None = None, **params: str) -> dict[str, Any]:
    query = urllib.parse.urlencode(params)
    request = urllib.request.Request(
        f"{base}/v1/tiles?{query}", data=path.read_bytes(), headers=_auth(token)
    )
    with urllib.request.urlopen(request, timeout=120) as r:
        return dict(json.loads(r.read()))


def _get(base: str, path: str, token: str | None = None) -> Any:
    request = urllib.request.Request(base + path, headers=_auth(token))
    with urllib.request.urlopen(request, timeout=30) as r:
        return json.loads(r.read())


def _keyboard_to(page: Any, lon: float, lat: float) -> None:
    """Move the map's keyboard cross to (lon, lat) with arrow keys (50 px with Shift, 10 px)."""
    page.focus("#map")  # the cross starts at the tile's centre, or where it was left
    for _ in range(3):  # 10 px steps: a second pass takes up what rounding left
        cross = page.evaluate("window.ridgevalley.state.kbd")
        x0, y0 = page.evaluate(f"window.ridgevalley.toScreen({cross[0]}, {cross[1]})")
        x1, y1 = page.evaluate(f"window.ridgevalley.toScreen({lon}, {lat})")
        for delta, (minus, plus) in ((x1 - x0, ("ArrowLeft", "ArrowRight")),
                                     (y1 - y0, ("ArrowUp", "ArrowDown"))):  # fmt: skip
            key = plus if delta > 0 else minus
            big, rest = divmod(round(abs(delta)), 50)
            for _ in range(big):
                page.keyboard.press(f"Shift+{key}")
            for _ in range(round(rest / 10)):
                page.keyboard.press(key)


def test_no_go_areas_advanced_options_keyboard_and_standing_revisions_on_the_page(
    browser_page: Any, shared_dem: Callable[[str], Path], tmp_path: Path
) -> None:
    """The rest of the operator's flow: advanced options from the OpenAPI document, points
    placed by keyboard, a no-go area drawn on the map, the flown altitude of an aircraft,
    then the plan saved as a standing mission, re-planned on new terrain by the re-plan
    job, and its old and new paths shown."""
    import numpy as np
    import rasterio
    from pyproj import Transformer

    page = browser_page
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    dem = shared_dem(DEM)
    with serving(tmp_path, terrain_inbox=str(inbox), replan_interval_s=1.0) as live:
        tile = _post_tile(live, dem, filename=DEM, vertical_datum="EGM96 geoid")
        page.goto(f"{live}/?tile={tile['id']}")
        page.wait_for_function("document.body.dataset.tileLoaded === '1'", timeout=60_000)
        page.wait_for_function("Number(document.body.dataset.features) > 0", timeout=240_000)

        # advanced options: folded, with the API's own choices, ranges and defaults
        assert not page.is_visible("#method")
        page.click("#advanced summary")
        doc = _get(live, "/openapi.json")["components"]["schemas"]
        methods = page.eval_on_selector_all("#method option", "os => os.map((o) => o.value)")
        assert methods == doc["PlanCreate"]["properties"]["method"]["enum"]
        assert page.input_value("#method") == "auto"
        salience = doc["FeatureParamsIn"]["properties"]["min_height_m"]
        assert page.get_attribute("#salience", "max") == f"{salience['maximum']:g}"
        assert page.inner_text("#salience-default") == f"(default: {salience['default']:g} m)"
        assert page.is_disabled("#clearance")  # the default rover has no clearance
        page.select_option("#profile", "ardupilot-copter")
        assert page.is_enabled("#clearance")
        assert page.inner_text("#clearance-default") == "(default: 40 m)"

        # start and goal by keyboard alone
        for button, (lon, lat) in (("#pick-start", START_LONLAT), ("#pick-goal", GOAL_LONLAT)):
            page.click(button)
            _keyboard_to(page, lon, lat)
            page.keyboard.press("Enter")
        scale = page.evaluate("window.ridgevalley.state.view.scale")  # px per degree
        tolerance = 8 / scale  # the cross moves in 10 px steps: within 5 px, and rounding
        start = page.evaluate("window.ridgevalley.state.start")
        goal = page.evaluate("window.ridgevalley.state.goal")
        assert start == pytest.approx(START_LONLAT, abs=tolerance)
        assert goal == pytest.approx(GOAL_LONLAT, abs=tolerance)

        # a no-go box across the straight line's middle: four corners, closed on the first
        mid = [(a + b) / 2 for a, b in zip(start, goal, strict=True)]
        half = (0.004, 0.004)
        corners = [
            (mid[0] - half[0], mid[1] - half[1]),
            (mid[0] + half[0], mid[1] - half[1]),
            (mid[0] + half[0], mid[1] + half[1]),
            (mid[0] - half[0], mid[1] + half[1]),
        ]
        box = page.locator("#map").bounding_box()
        page.click("#pick-nogo")

        def click_at(lon: float, lat: float, dx: float = 0.0) -> None:
            x, y = page.evaluate(f"window.ridgevalley.toScreen({lon}, {lat})")
            page.mouse.click(box["x"] + x + dx, box["y"] + y)

        # a sketch of two corners: a click beside one is refused, Escape drops the sketch
        click_at(*corners[0])
        click_at(*corners[1])
        click_at(*corners[0], dx=3)
        assert "on a corner already" in page.inner_text("#message")
        assert page.evaluate("window.ridgevalley.state.drawing.length") == 2
        assert page.is_disabled("#nogo-close")
        page.focus("#map")
        page.keyboard.press("Escape")
        assert page.evaluate("window.ridgevalley.state.drawing.length") == 0
        # a crossing ring (a bow tie) cannot be closed
        for corner in (corners[0], corners[2], corners[1], corners[3]):
            click_at(*corner)
        page.click("#nogo-close")
        assert "edges 1 and 3 cross" in page.inner_text("#message")
        assert page.evaluate("window.ridgevalley.state.noGo.length") == 0
        page.click("#nogo-cancel")
        # the box, closed on its first corner
        for lon, lat in [*corners, corners[0]]:
            click_at(lon, lat)
        rings = page.evaluate("window.ridgevalley.state.noGo")
        assert len(rings) == 1 and np.allclose(rings[0], corners, atol=2 / scale)
        assert page.evaluate("window.ridgevalley.state.drawing.length") == 0
        assert page.locator("#nogo-list li").count() == 1
        cx, cy = page.evaluate(f"window.ridgevalley.toScreen({mid[0]}, {mid[1]})")
        red = page.evaluate(
            f"""() => {{
                const ctx = document.getElementById('map').getContext('2d');
                const dpr = window.devicePixelRatio || 1;
                const x = Math.round({cx} * dpr), y = Math.round({cy} * dpr);
                const d = ctx.getImageData(x, y, 1, 1).data;
                return d[0] - (d[1] + d[2]) / 2;
            }}"""
        )
        assert red > 20  # the area is tinted red on the map

        # an observer: any eye height and range in the API's ranges is taken; it is removed
        posts: list[str] = []
        page.on("request", lambda r: posts.append(r.url) if r.method == "POST" else None)
        page.click("#pick-observer")
        click_at(mid[0], mid[1] + 0.01)
        eye = "#observer-list input[aria-label='observer 1 eye height, metres']"
        reach = "#observer-list input[aria-label='observer 1 range, km (empty: unlimited)']"
        page.fill(eye, "1.7")
        page.fill(reach, "2")
        assert page.evaluate(f'document.querySelector("{eye}").checkValidity()')
        assert page.evaluate(f'document.querySelector("{reach}").checkValidity()')
        page.fill(reach, "0")  # the API's range is more than 0
        page.click("#plan-button")
        assert "must be more than 0" in page.inner_text("#message")
        page.click("#observer-list button[aria-label='remove observer 1']")
        assert page.evaluate("window.ridgevalley.state.observers.length") == 0
        # a bad value is named before anything is sent, even in the folded options
        page.click("#advanced summary")  # fold them again, with a bad value inside
        page.evaluate("document.getElementById('salience').value = '-1'")
        page.click("#plan-button")
        assert "Smallest ridge or valley" in page.inner_text("#message")
        assert page.is_visible("#salience")  # unfolded to show it
        # and a sketch left open stops the plan until it is closed or cancelled
        page.click("#pick-nogo")
        click_at(mid[0] - 0.02, mid[1] - 0.02)
        page.fill("#salience", "10")
        page.click("#plan-button")
        assert "still being drawn" in page.inner_text("#message")
        page.click("#nogo-cancel")
        assert not [url for url in posts if url.endswith("/v1/plans")]  # nothing sent yet
        assert page.inner_text("#advanced summary").endswith("· 1 set")  # salience alone
        page.fill("#clearance", "60")
        page.fill("#max-climb", "12")
        page.click("#plan-button")
        page.wait_for_function(
            "['done', 'failed'].includes(document.body.dataset.state)", timeout=240_000
        )
        assert page.evaluate("document.body.dataset.state") == "done", page.inner_text("#message")
        request = page.evaluate("window.ridgevalley.state.plan.request")
        assert len(request["no_go"]) == 1
        assert np.allclose(request["no_go"][0], corners, atol=2 / scale)
        assert request["features"]["min_height_m"] == 10
        assert request["mission"]["clearance_m"] == 60
        assert request["mission"]["max_climb_deg"] == 12
        path = np.array(page.evaluate("window.ridgevalley.state.path"))[:, :2]
        ring = np.array(rings[0])
        lo, hi = ring.min(axis=0), ring.max(axis=0)
        t = np.linspace(0.0, 1.0, 50)[None, :, None]
        dense = (path[:-1, None, :] + t * (path[1:] - path[:-1])[:, None, :]).reshape(-1, 2)
        assert not ((dense > lo) & (dense < hi)).all(axis=1).any()  # no segment enters it
        assert "3 set" in page.inner_text("#advanced summary")  # salience, clearance, climb

        # the flown altitude beside the terrain: the clearance asked over the route's ground
        page.wait_for_function(
            "window.ridgevalley.state.altitude && window.ridgevalley.state.altitude.final",
            timeout=60_000,
        )
        altitude = page.evaluate("window.ridgevalley.state.altitude")
        assert altitude["flown_m"] is not None
        above = np.array(altitude["flown_m"]) - np.array(altitude["terrain_m"])
        mission = page.evaluate("window.ridgevalley.state.plan.result.mission")
        assert mission["steepest_climb_deg"] <= 12 + 0.05
        assert np.median(above) >= 60 - 1
        assert above.min() >= mission["min_height_above_terrain_m"] - 15
        # ... climbing no steeper than asked: the profile is the mission's legs (no jump to
        # the home item's altitude, no spike), over stretches of 50 m or more
        along, flown = np.array(altitude["along_m"]), np.array(altitude["flown_m"])
        far = np.searchsorted(along, along + 50.0).clip(max=len(along) - 1)
        run = along[far] - along
        ok = run >= 50.0
        steepest = np.degrees(np.arctan(np.abs(flown[far] - flown)[ok] / run[ok])).max()
        assert steepest <= 17.0, steepest  # 12 up, the copter's 16.7 down
        assert "lowest height" in page.inner_text("#altitude-legend")
        screenshot(page, tmp_path, "web_ui_no_go_copter")

        # a reload (or the link, shared) brings back the area and the options, unfolded
        page.reload()
        page.wait_for_function("document.body.dataset.state === 'done'", timeout=120_000)
        assert np.allclose(page.evaluate("window.ridgevalley.state.noGo")[0], rings[0])
        assert page.input_value("#clearance") == "60" and page.is_visible("#clearance")
        assert "3 set" in page.inner_text("#advanced summary")

        # saved as a standing mission: revision 1 is this plan's request
        page.fill("#standing-name", "route red")
        page.click("#standing-save")
        page.wait_for_function(
            "document.getElementById('message').textContent.includes('route red')"
        )
        missions = _get(live, "/v1/standing-missions")["items"]
        assert [m["name"] for m in missions] == ["route red"]
        mission_id = missions[0]["id"]
        saved = missions[0]["request"]
        assert saved["no_go"] == request["no_go"] and saved["mission"] == request["mission"]
        assert saved["features"] == request["features"] and saved["profile"] == "ardupilot-copter"

        def wait_revisions(count: int) -> list[dict[str, Any]]:
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline:
                items = _get(live, f"/v1/standing-missions/{mission_id}/revisions")["items"]
                assert all(r["status"] != "failed" for r in items), items
                if len(items) >= count and all(r["status"] == "done" for r in items):
                    return list(items)
                time.sleep(1)
            raise AssertionError(f"no {count} done revisions: {items}")

        first = wait_revisions(1)
        # new terrain arrives: a 500 m rise across the route's middle, in the re-plan inbox
        old = _get(live, f"/v1/standing-missions/{mission_id}/path")
        line = next(f for f in old["features"] if f["properties"].get("role") == "path")
        coords = np.array(line["geometry"]["coordinates"])[:, :2]
        centre = coords[len(coords) // 2]
        with rasterio.open(dem) as src:
            profile, z = src.profile, src.read(1)
            to_crs = Transformer.from_crs("EPSG:4326", src.crs, always_xy=True)
            cxy = to_crs.transform(*centre)
            rows, cols = np.mgrid[0 : z.shape[0], 0 : z.shape[1]]
            xs, ys = rasterio.transform.xy(src.transform, rows.ravel(), cols.ravel())
            near = np.hypot(np.array(xs) - cxy[0], np.array(ys) - cxy[1]) <= 600
            z = z.copy()
            z.ravel()[near] += 500
        staged = tmp_path / "survey.tif"
        with rasterio.open(staged, "w", **profile) as dst:
            dst.write(z, 1)
        (inbox / "survey.tif.json").write_text(json.dumps({"vertical_datum": "EGM96 geoid"}))
        os.replace(staged, inbox / "survey.tif")
        both = wait_revisions(2)
        assert both[0]["revision"] == first[0]["revision"] == 1
        assert both[1]["base_revision"] == 1 and both[1]["reason"] == "new_terrain"

        # the page lists it, shows its revisions, and draws the old and the new path
        page.click("#standing-refresh")
        page.wait_for_function(
            "document.getElementById('standing-list').textContent.includes('2 revisions')"
        )
        page.click("button[aria-label='revisions of route red']")
        page.click("button[aria-label='show revision 2 of route red']")
        # revision 2 was planned on the new tile: the page goes there to draw it
        page.wait_for_function("window.ridgevalley.state.revision !== null", timeout=120_000)
        assert page.evaluate("window.ridgevalley.state.tile.id") == both[1]["tile_id"]
        assert both[1]["tile_id"] != tile["id"]
        shown = page.evaluate(
            "(({mission, number, points, oldPoints}) => ({mission, number, points, oldPoints}))"
            "(window.ridgevalley.state.revision)"
        )
        assert shown["mission"] == mission_id and shown["number"] == 2
        assert shown["points"] > 1 and shown["oldPoints"] == len(coords)
        report = page.inner_text("#revision-report")
        assert "largest / mean distance" in report and "new_terrain" in report
        assert page.is_visible("#legend-old")
        screenshot(page, tmp_path, "web_ui_standing_revisions")
    assert not errors, errors


def test_a_shared_link_in_token_mode_is_followed_once_the_token_is_typed(
    browser_page: Any, shared_dem: Callable[[str], Path], tmp_path: Path
) -> None:
    """With operator tokens configured, a link to a plan opened in a fresh tab asks for the
    token, then goes to the tile and the plan; the token lives in the tab's session only.
    Links to the same route in the AMSL and the terrain frame then show the same flown
    altitude as the relative frame (a different conversion each), and none for terrain."""
    token = "a-long-operator-token-for-the-test"
    page = browser_page
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    with serving(tmp_path, tokens={"ops": token}) as live:
        tile = _post_tile(live, shared_dem(DEM), token, filename=DEM, vertical_datum="EGM96 geoid")

        def planned(frame: str | None) -> str:
            body = {"tile_id": tile["id"], "start": list(START_LONLAT), "goal": list(GOAL_LONLAT),
                    "profile": "ardupilot-copter", "mission": {"frame": frame}}  # fmt: skip
            request = urllib.request.Request(
                f"{live}/v1/plans", data=json.dumps(body).encode(),
                headers={"Content-Type": "application/json", **_auth(token)},
            )  # fmt: skip
            with urllib.request.urlopen(request, timeout=30) as r:
                plan_id = str(json.loads(r.read())["id"])
            deadline = time.monotonic() + 240
            while _get(live, f"/v1/plans/{plan_id}", token)["status"] != "done":
                assert time.monotonic() < deadline, "the plan did not finish"
                time.sleep(0.5)
            return plan_id

        plan_id = planned(None)  # the profile's frame: relative to home
        link = f"{live}/?tile={tile['id']}&plan={plan_id}"
        page.goto(link)
        page.wait_for_function(
            "document.getElementById('message').textContent.includes('token')", timeout=30_000
        )
        assert page.is_visible("#token")
        assert page.evaluate("window.ridgevalley.state.tile") is None
        page.fill("#token", token)
        page.dispatch_event("#token", "change")
        page.wait_for_function("document.body.dataset.state === 'done'", timeout=120_000)
        assert page.evaluate("window.ridgevalley.state.plan.id") == plan_id
        assert page.input_value("#tile-select") == tile["id"]
        assert page.url == link
        # kept for this tab's session only: sessionStorage, never localStorage
        assert page.evaluate("sessionStorage.getItem('ridgevalley-token')") == token
        assert page.evaluate("localStorage.getItem('ridgevalley-token')") is None
        page.reload()  # the same tab: the token is still there, the link followed at once
        page.wait_for_function("document.body.dataset.state === 'done'", timeout=120_000)
        assert page.evaluate("window.ridgevalley.state.plan.id") == plan_id
        screenshot(page, tmp_path, "web_ui_token_link")

        def flown(plan: str) -> Any:
            page.goto(f"{live}/?tile={tile['id']}&plan={plan}")
            page.wait_for_function("document.body.dataset.state === 'done'", timeout=120_000)
            page.wait_for_function(  # the flown line drawn, or known to be absent
                f"window.ridgevalley.state.plan.id === '{plan}' && "
                "window.ridgevalley.state.altitude && window.ridgevalley.state.altitude.final"
            )
            return page.evaluate("window.ridgevalley.state.altitude")

        import numpy as np

        relative = flown(plan_id)
        assert page.evaluate("window.ridgevalley.state.plan.result.mission.frame") == (
            "GLOBAL_RELATIVE_ALT"
        )
        amsl = flown(planned("amsl"))
        assert page.evaluate("window.ridgevalley.state.plan.result.mission.frame") == "GLOBAL"
        assert relative["flown_m"] is not None and amsl["flown_m"] is not None
        assert relative["terrain_m"] == amsl["terrain_m"]  # the same route
        # the same flight: altitudes above home and above the geoid, taken to the ground
        # datum, agree to the centimetres of the stored altitudes
        np.testing.assert_allclose(amsl["flown_m"], relative["flown_m"], atol=0.05)
        terrain = flown(planned("terrain"))
        assert terrain["flown_m"] is None  # the autopilot's own terrain data: not drawn
        assert page.inner_text("#altitude-legend") == "terrain height along the route"
    assert not errors, errors
