"""``/v1/plans/{id}/mission``: every download format, read back with the mavlink readers."""

from __future__ import annotations

import io
import math

import pytest
from starlette.testclient import TestClient

from mavlink.plan_file import read_plan
from mavlink.qgc_wpl import read_qgc_wpl
from service.storage.codec import mission_from_dict
from tests.service.conftest import local_lonlat, upload, wait_for

pytestmark = pytest.mark.timeout(240)


def same(a, b) -> bool:
    return all(
        (isinstance(x, float) and math.isnan(x) and math.isnan(y)) or x == y
        for p, q in zip(a, b, strict=True)
        for x, y in zip(p.__dict__.values(), q.__dict__.values(), strict=True)
    )


@pytest.mark.parametrize("profile", ["ardupilot-copter", "px4-multicopter", "ardupilot-rover"])
def test_every_format_reads_back_as_the_stored_mission(
    shared_client: TestClient, demo_bytes: bytes, settings, profile: str
) -> None:
    client = shared_client
    tile = upload(client, demo_bytes, name="jacksboro.npz", vertical_datum="NAVD88")
    body = {
        "tile_id": tile["id"], "start": local_lonlat(tile, 0.3, 0.3),
        "goal": local_lonlat(tile, 0.6, 0.7), "profile": profile, "method": "global",
    }  # fmt: skip
    plan = wait_for(client, client.post("/v1/plans", json=body).headers["location"])
    assert plan["status"] == "done", plan["error"]
    summary = plan["result"]["mission"]
    assert summary["profile"] == profile

    waypoints = client.get(f"/v1/plans/{plan['id']}/mission", params={"format": "waypoints"})
    assert waypoints.status_code == 200
    assert waypoints.text.startswith("QGC WPL 110")
    assert waypoints.headers["content-disposition"].endswith(f'plan-{plan["id"]}.waypoints"')
    items = read_qgc_wpl(io.StringIO(waypoints.text))
    assert len(items) == summary["items"]

    plan_file = client.get(f"/v1/plans/{plan['id']}/mission", params={"format": "plan"})
    assert plan_file.headers["content-type"] == "application/json"
    contents = read_plan(io.StringIO(plan_file.text))
    assert same(contents.upload_items, items)

    geojson = client.get(f"/v1/plans/{plan['id']}/mission", params={"format": "geojson"})
    assert geojson.headers["content-type"] == "application/geo+json"
    route = [f for f in geojson.json()["features"] if f["properties"]["role"] == "route"]
    assert route and route[0]["properties"]["vehicle"] == profile

    bad = client.get(f"/v1/plans/{plan['id']}/mission", params={"format": "kml"})
    assert bad.status_code == 422 and bad.json()["errors"][0]["field"] == "query.format"


def test_a_mission_error_leaves_the_path(shared_client: TestClient, demo_bytes: bytes) -> None:
    client = shared_client
    # No vertical datum given: taken as mean sea level, as the CLI does, and said so.
    tile = upload(client, demo_bytes, name="jacksboro.npz")
    assert tile["vertical_datum"] == "unknown"
    body = {
        "tile_id": tile["id"], "start": local_lonlat(tile, 0.3, 0.3),
        "goal": local_lonlat(tile, 0.6, 0.7), "profile": "ardupilot-rover", "method": "global",
    }  # fmt: skip
    plan = wait_for(client, client.post("/v1/plans", json=body).headers["location"])
    assert plan["status"] == "done"
    assert plan["result"]["mission"]["vertical_datum"].startswith("mean sea level (assumed")
    # Ellipsoidal heights without a geoid offset: the path is planned, but no AMSL
    # mission can be made of it.
    tile = upload(client, demo_bytes, name="jacksboro.npz", vertical_datum="WGS84 ellipsoid")
    body["tile_id"] = tile["id"]
    plan = wait_for(client, client.post("/v1/plans", json=body).headers["location"])
    assert plan["status"] == "done"
    assert plan["result"]["mission"] is None
    assert plan["result"]["mission_error"]["code"] == "unsupported_datum"
    response = client.get(f"/v1/plans/{plan['id']}/mission")
    assert response.status_code == 422
    assert response.json()["code"] == "unsupported_datum"


def test_stored_mission_round_trips(shared_client: TestClient, demo_bytes: bytes) -> None:
    from mavlink import MissionOptions, build_mission

    mission = build_mission(
        [-84.3, -84.29, -84.28], [36.5, 36.51, 36.5], [400.0, 420.0, 410.0],
        profile="px4-multicopter", options=MissionOptions(vertical_datum="EGM96 geoid"),
    )  # fmt: skip
    from service.storage.codec import mission_to_dict

    again = mission_from_dict(mission_to_dict(mission))
    assert same(again.items, mission.items)
    assert again.profile == mission.profile and again.frame == mission.frame
