"""``/v1/plans`` through TestClient: the job lifecycle, dedup, validation, failures."""

from __future__ import annotations

import json
import math
import re
import sqlite3
import time
from datetime import UTC, datetime
from typing import Any

import pytest
from starlette.testclient import TestClient

from service.api.routes import plans as plan_routes
from service.main import create_app
from service.schemas import path_feature
from service.work.worker import RESIDENT_WATCH
from tests.service.conftest import LOCAL, local_lonlat, make_settings, upload, wait_for

pytestmark = pytest.mark.timeout(240)


@pytest.fixture(scope="module")
def demo_tile(shared_client: TestClient, demo_bytes: bytes) -> dict[str, Any]:
    return upload(shared_client, demo_bytes, name="jacksboro.npz", vertical_datum="NAVD88")


def plan_body(tile: dict[str, Any], **extra: Any) -> dict[str, Any]:
    body = {
        "tile_id": tile["id"],
        "start": local_lonlat(tile, 0.2, 0.5),
        "goal": local_lonlat(tile, 0.8, 0.5),
        "profile": "ardupilot-copter",
    }
    body.update(extra)
    return body


def test_covert_then_surveil_on_one_tile(shared_client: TestClient, demo_tile) -> None:
    client = shared_client
    response = client.post("/v1/plans", json=plan_body(demo_tile, tactic="covert"))
    assert response.status_code == 202, response.text
    location = response.headers["location"]
    assert location == f"/v1/plans/{response.json()['id']}"
    assert response.json()["status"] in ("queued", "running")
    covert = wait_for(client, location)
    assert covert["status"] == "done", covert["error"]
    assert covert["attempts"] == 1
    stages = {s["name"]: s for s in covert["progress"]["stages"]}
    assert all(s["state"] in ("done", "cached") for s in stages.values())
    assert stages["path"]["seconds"] > 0

    result = covert["result"]
    path = result["path"]
    assert path["geometry"]["type"] == "LineString"
    assert path["properties"]["role"] == "path"
    assert path["properties"]["vertical_datum"] == "NAVD88"
    coords = path["geometry"]["coordinates"]
    start, goal = plan_body(demo_tile)["start"], plan_body(demo_tile)["goal"]
    assert math.dist(coords[0][:2], start) < 1e-3 and math.dist(coords[-1][:2], goal) < 1e-3
    assert result["report"]["length_m"] >= result["baselines"]["shortest"]["length_m"] - 1e-6
    assert result["points"] == len(coords)
    mission = result["mission"]
    assert mission["profile"] == "ardupilot-copter" and mission["waypoint_count"] >= 2
    assert set(mission["downloads"]) == {"waypoints", "plan", "geojson"}

    surveil = wait_for(
        client,
        client.post("/v1/plans", json=plan_body(demo_tile, tactic="surveil")).headers["location"],
    )
    assert surveil["status"] == "done", surveil["error"]
    # The second plan on the tile reuses mesh, lines and distance fields.
    states = {s["name"]: s["state"] for s in surveil["progress"]["stages"]}
    assert states == {
        "mesh": "cached", "features": "cached", "fields": "cached", "sight": "cached",
        "visibility": "cached", "viewsheds": "done", "path": "done", "mission": "done",
    }  # fmt: skip
    # Different tactics, different ground: covert keeps lower than surveil.
    assert (
        covert["result"]["report"]["mean_relative_height_m"]
        < surveil["result"]["report"]["mean_relative_height_m"]
    )
    full = client.get(covert["links"]["path"])
    assert full.headers["content-type"] == "application/geo+json"
    roles = {f["properties"].get("role") for f in full.json()["features"]}
    assert {"path", "start", "goal"} <= roles
    # the plan's path is the document's path Feature (decoded alone, the lines unread)
    (whole,) = [f for f in full.json()["features"] if f["properties"]["role"] == "path"]
    assert covert["result"]["path"] == whole


def test_the_path_feature_is_found_in_any_layout() -> None:
    path = {"type": "Feature", "geometry": None, "properties": {"role": "path", "n": [1, 2]}}
    line = {"type": "Feature", "geometry": None, "properties": {"role": "feature_line"}}
    for features in ([path, line], [line, path]):  # the worker writes it first
        document = {"type": "FeatureCollection", "features": features}
        for text in (json.dumps(document, separators=(",", ":")), json.dumps(document, indent=1)):
            assert path_feature(text) == path
    assert path_feature(json.dumps({"type": "FeatureCollection", "features": [line]})) == {}


def test_same_request_twice_plans_once(shared_client: TestClient, demo_tile) -> None:
    client = shared_client
    body = plan_body(demo_tile, tactic="covert", method="global")
    first = client.post("/v1/plans", json=body)
    second = client.post("/v1/plans", json=body)
    assert first.status_code == 202
    assert second.status_code == 200
    assert second.json()["id"] == first.json()["id"]
    done = wait_for(client, first.headers["location"])
    assert done["status"] == "done" and done["attempts"] == 1
    third = client.post("/v1/plans", json=body)
    assert third.status_code == 200 and third.json()["status"] == "done"
    listed = client.get("/v1/plans", params={"status": "done"}).json()
    assert [p["id"] for p in listed["items"]].count(first.json()["id"]) == 1


def test_endpoints_in_the_tiles_crs_are_the_same_request(client: TestClient, crest_tif) -> None:
    tile = upload(client, crest_tif, name="crest.tif", vertical_datum="EGM96")
    features = {"min_height_m": 2.0}
    utm = {"start": [380_300.0, 3_799_900.0], "goal": [380_300.0, 3_799_700.0]}
    by_utm = client.post(
        "/v1/plans",
        json={"tile_id": tile["id"], "coordinates": "tile", "features": features, **utm},
    )
    assert by_utm.status_code == 202, by_utm.text
    plan = wait_for(client, by_utm.headers["location"])
    assert plan["status"] == "done", plan["error"]
    from pyproj import Transformer

    to_lonlat = Transformer.from_crs("EPSG:32611", "EPSG:4326", always_xy=True)
    start, goal = (list(to_lonlat.transform(*utm[k])) for k in ("start", "goal"))
    by_lonlat = client.post(
        "/v1/plans",
        json={"tile_id": tile["id"], "features": features, "start": start, "goal": goal},
    )
    assert by_lonlat.status_code == 200, by_lonlat.text
    assert by_lonlat.json()["id"] == plan["id"]


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"search": {"zeta": 2.0}}, "body.search.zeta"),
        ({"search": {"max_slope_deg": 0}}, "body.search.max_slope_deg"),
        ({"features": {"rings": 5}}, "body.features.rings"),
        ({"mesh": {"smooth_m": -1}}, "body.mesh.smooth_m"),
        ({"mission": {"frame": "sideways"}}, "body.mission.frame"),
        ({"tactic": "loud"}, "body.tactic"),
        ({"profile": "bicycle"}, "body.profile"),
        ({"start": [1.0]}, "body.start"),
        ({"colour": "red"}, "body.colour"),
        ({"no_go": [[[0, 0], [1, 1]]]}, "body.no_go.0"),
    ],
)
def test_out_of_range_parameters_name_the_field(
    shared_client: TestClient, demo_tile, change: dict[str, Any], field: str
) -> None:
    response = shared_client.post("/v1/plans", json=plan_body(demo_tile, **change))
    assert response.status_code == 422, response.text
    assert response.headers["content-type"] == "application/problem+json"
    problem = response.json()
    assert problem["code"] == "invalid_request"
    assert any(e["field"].startswith(field) for e in problem["errors"]), problem
    assert field.split(".")[1] in problem["detail"]


def test_non_finite_numbers_are_refused(shared_client: TestClient, demo_tile) -> None:
    raw = '{"tile_id": "TILE", "start": [NaN, 36.5], "goal": [-84.2, 36.6]}'.replace(
        "TILE", demo_tile["id"]
    )
    response = shared_client.post(
        "/v1/plans", content=raw, headers={"content-type": "application/json"}
    )
    assert response.status_code == 422
    assert response.json()["errors"][0]["field"].startswith("body.start")


def test_unknown_tile_and_points_off_the_tile(shared_client: TestClient, demo_tile) -> None:
    unknown = shared_client.post("/v1/plans", json=plan_body(demo_tile, tile_id="f" * 32))
    assert unknown.status_code == 422 and unknown.json()["code"] == "unknown_tile"
    off = shared_client.post("/v1/plans", json=plan_body(demo_tile, start=[36.6, -84.3]))
    assert off.status_code == 422
    assert off.json()["code"] == "point_off_terrain" and "start" in off.json()["detail"]
    assert shared_client.get("/v1/plans/nope").status_code == 404


def test_planner_failures_carry_the_planner_code(shared_client: TestClient, demo_tile) -> None:
    body = plan_body(demo_tile, method="global", search={"max_slope_deg": 1.0})
    plan = wait_for(shared_client, shared_client.post("/v1/plans", json=body).headers["location"])
    assert plan["status"] == "failed"
    assert plan["error"]["code"] == "no_path"
    assert "vehicle's limits" in plan["error"]["detail"]
    assert plan["result"] is None
    assert plan["attempts"] == 1  # a planner failure is an answer, not retried
    # the hint, structured: the limit at which the same request connects start and goal
    limit = plan["error"]["connecting_slope_deg"]
    assert isinstance(limit, float) and 1.0 < limit <= 90.0
    assert f"of {limit:g} degrees" in plan["error"]["detail"]
    body["search"]["max_slope_deg"] = limit
    again = wait_for(shared_client, shared_client.post("/v1/plans", json=body).headers["location"])
    assert again["status"] == "done", again["error"]
    assert again["result"]["report"]["max_slope_deg"] <= limit + 1e-6
    assert again["error"] is None
    mission = shared_client.get(f"/v1/plans/{plan['id']}/mission")
    assert mission.status_code == 409 and mission.json()["code"] == "plan_not_done"


def test_time_limit_stops_the_plan(tmp_path, client_for, demo_bytes) -> None:
    client = client_for(make_settings(tmp_path, plan_timeout_s=0.3))
    tile = upload(client, demo_bytes, name="jacksboro.npz")
    plan = wait_for(client, client.post("/v1/plans", json=plan_body(tile)).headers["location"])
    assert plan["status"] == "failed"
    assert plan["error"]["code"] == "timeout"
    assert "0.3 s" in plan["error"]["detail"]
    assert (
        any(s["state"] == "failed" for s in plan["progress"]["stages"])
        or "overran" in (plan["error"]["detail"])
    )


def test_memory_limit_stops_the_plan(tmp_path, client_for, demo_bytes) -> None:
    # An imported worker holds about 200 MiB; the demo plan peaks above 600 MiB resident.
    # The tile is uploaded first under the default limit (decoding shares the setting).
    with TestClient(create_app(make_settings(tmp_path)), base_url=LOCAL) as first:
        tile = upload(first, demo_bytes, name="jacksboro.npz")
    client = client_for(make_settings(tmp_path, plan_memory_mb=400))
    plan = wait_for(client, client.post("/v1/plans", json=plan_body(tile)).headers["location"])
    assert plan["status"] == "failed"
    assert plan["error"]["code"] == "memory_limit"
    detail = plan["error"]["detail"]
    assert "over its limit of 400 MiB" in detail
    if RESIDENT_WATCH:  # the watchdog measured it, and says where
        used = int(
            re.search(r"used (\d+) MiB of memory \(resident\) in its (\w+) stage", detail)[1]
        )
        assert used > 400, detail
    assert plan["attempts"] == 1  # not retried: it would only die again
    assert client.get("/v1/health").json()["status"] == "ok"


def test_a_plan_within_its_resident_limit_is_not_stopped(tmp_path, client_for, demo_bytes) -> None:
    # 1200 MiB resident passes the demo plan; as an address-space limit it would not
    # (a worker maps about 0.45 GB before planning, and thread pools reserve more).
    client = client_for(make_settings(tmp_path, plan_memory_mb=1200))
    tile = upload(client, demo_bytes, name="jacksboro.npz")
    plan = wait_for(client, client.post("/v1/plans", json=plan_body(tile)).headers["location"])
    assert plan["status"] == "done", plan.get("error")


def test_delete_refused_while_plans_run(client: TestClient, demo_bytes, settings) -> None:
    tile = upload(client, demo_bytes, name="jacksboro.npz", vertical_datum="NAVD88")
    location = client.post("/v1/plans", json=plan_body(tile)).headers["location"]
    refused = client.delete(f"/v1/tiles/{tile['id']}")
    assert refused.status_code == 409 and refused.json()["code"] == "tile_in_use"
    early = client.get(f"{location}/mission")
    assert early.status_code == 409
    assert wait_for(client, location)["status"] == "done"
    assert client.delete(f"/v1/tiles/{tile['id']}").status_code == 204
    # The finished plan keeps its result; the cache of the tile is gone.
    assert client.get(location).json()["status"] == "done"
    assert client.get(f"{location}/mission").status_code == 200
    with sqlite3.connect(settings.database_path) as db:
        assert db.execute("SELECT COUNT(*) FROM stage_cache").fetchone()[0] == 0


def test_observers_in_a_plan_request(shared_client: TestClient, demo_tile) -> None:
    client = shared_client
    watcher = local_lonlat(demo_tile, 0.5, 0.62)
    body = plan_body(
        demo_tile,
        observers=[{"lon": watcher[0], "lat": watcher[1], "eye_m": 3, "label": "post"}],
    )
    plan = wait_for(client, client.post("/v1/plans", json=body).headers["location"])
    assert plan["status"] == "done", plan["error"]
    result = plan["result"]
    stages = {s["name"]: s for s in plan["progress"]["stages"]}
    assert stages["viewsheds"]["state"] == "done"
    exposure = result["exposure"]
    assert exposure["given_observers"][0]["label"] == "post"
    assert exposure["given_observers"][0]["lon"] == pytest.approx(watcher[0], abs=1e-6)
    assert exposure["random_observers"]["count"] == 32
    mine = result["report"]["observers_seen_share"]
    assert mine <= result["baselines"]["straight"]["observers_seen_share"]
    assert "observers given" in result["fallback_reason"]
    # the viewshed is cached per tile and observer: the same observer on another
    # request finds it
    again = plan_body(
        demo_tile, observers=body["observers"], goal=local_lonlat(demo_tile, 0.75, 0.4)
    )
    second = wait_for(client, client.post("/v1/plans", json=again).headers["location"])
    assert second["status"] == "done", second["error"]
    # wrong pair for the coordinates mode, and an observer off the tile: 422 naming it
    wrong = client.post("/v1/plans", json=plan_body(demo_tile, observers=[{"x": 1, "y": 2}]))
    assert wrong.status_code == 422 and "observers[0]" in wrong.json()["detail"]
    off = client.post(
        "/v1/plans", json=plan_body(demo_tile, observers=[{"lon": -90.0, "lat": 36.6}])
    )
    assert off.status_code == 422 and off.json()["code"] == "point_off_terrain"
    assert "observers[0]" in off.json()["detail"]
    too_many = plan_body(demo_tile, observers=[{"lon": watcher[0], "lat": watcher[1]}] * 65)
    assert client.post("/v1/plans", json=too_many).status_code == 422


def test_objective_time_for_a_rover(shared_client: TestClient, demo_tile) -> None:
    client = shared_client
    body = plan_body(
        demo_tile, profile="ardupilot-rover", objective="time",
        motion={"mass_kg": 80, "rolling_resistance": 0.08},
    )  # fmt: skip
    plan = wait_for(client, client.post("/v1/plans", json=body).headers["location"])
    assert plan["status"] == "done", plan["error"]
    result = plan["result"]
    assert result["objective"] == "time"
    # the rover's cruise speed, the request's overrides
    assert result["motion"]["top_speed_m_s"] == 2.0 and result["motion"]["mass_kg"] == 80
    report = result["report"]
    assert report["travel_time_s"] > report["length_m"] / 2.0  # never above the top speed
    assert report["energy_wh"] > 0
    fastest = result["baselines"]["fastest_within_limits"]
    assert fastest["travel_time_s"] <= report["travel_time_s"] * 1.02
    # the demo's climbs slow the rover: its mission changes speed
    assert result["mission"]["speed_changes"] > 0
    potential = client.post("/v1/plans", json={**body, "method": "potential"})
    assert potential.status_code == 422 and "travel time" in potential.text
    # an aircraft has no ground speed model: objective time is refused before queueing
    copter = client.post("/v1/plans", json=plan_body(demo_tile, objective="time"))
    assert copter.status_code == 422, copter.text
    assert copter.json()["code"] == "invalid_input" and "ground vehicles" in copter.text
    report = wait_for(client, client.post("/v1/plans", json=plan_body(demo_tile)).headers[
        "location"])["result"]["report"]  # fmt: skip
    assert report["travel_time_s"] is None and report["energy_wh"] is None
    bad = client.post("/v1/plans", json=plan_body(demo_tile, motion={"efficiency": 0}))
    assert bad.status_code == 422 and "efficiency" in bad.text


def test_a_get_with_wait_answers_when_the_plan_ends(
    client: TestClient, crest_tif, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``wait_s``: one GET that answers at the plan's end, instead of a poll loop."""
    monkeypatch.setattr(plan_routes, "WAIT_RECHECK_S", 30.0)  # only the worker's end wakes it
    tile = upload(client, crest_tif, name="crest.tif")
    location = client.post("/v1/plans", json=plan_body(tile)).headers["location"]
    started = time.monotonic()
    short = client.get(location, params={"wait_s": 0.05})  # the cold plan takes longer
    assert short.status_code == 200 and short.json()["status"] in ("queued", "running")
    assert time.monotonic() - started >= 0.05
    plan = client.get(location, params={"wait_s": 60}).json()
    answered = datetime.now(UTC)
    assert plan["status"] == "done", plan["error"]
    finished = datetime.fromisoformat(plan["finished_at"])
    assert (answered - finished).total_seconds() < 0.5
    assert client.get(location, params={"wait_s": 60}).json() == plan  # done: at once
    assert client.get("/v1/plans/nope", params={"wait_s": 5}).status_code == 404
    refused = client.get(location, params={"wait_s": 61})
    assert refused.status_code == 422 and "wait_s" in refused.text
