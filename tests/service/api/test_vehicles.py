"""``/v1/vehicles``: configured vehicles only, upload to the simulated autopilot (UDP loopback)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mav
from starlette.testclient import TestClient

from mavlink.messages import diff_items
from service.main import create_app
from tests.mavlink.relay import LinkFaults, LossyRelay, mavlink_frame
from tests.mavlink.sim_autopilot import SimAutopilot, SimConfig
from tests.service.conftest import LOCAL, local_lonlat, make_settings, upload, wait_for

pytestmark = pytest.mark.timeout(240)


@pytest.fixture(scope="module")
def sim() -> Iterator[SimAutopilot]:
    config = SimConfig(
        autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA, ardupilot_storage=True, capacity=700,
        heartbeat_interval_s=0.2,
    )  # fmt: skip
    with SimAutopilot.udp_server(config) as autopilot:
        yield autopilot


@pytest.fixture(scope="module")
def mavsdk_relay() -> Iterator[LossyRelay]:
    """MAVSDK's MissionRawServer behind a link that loses 10 % and the first MISSION_ACK."""
    from tests.mavlink.mavsdk_peer import MavsdkVehicle

    acks = [0]

    def lose_first_ack(data: bytes) -> bool:
        if mavlink_frame(data)[0] != mav.MAVLINK_MSG_ID_MISSION_ACK:
            return False
        acks[0] += 1
        return acks[0] == 1

    faults = LinkFaults(loss=0.1)
    with (
        MavsdkVehicle() as vehicle,
        LossyRelay(vehicle.port, up=faults, down=faults, seed=8,
                   drop_down=lose_first_ack) as relay,
    ):  # fmt: skip
        yield relay


@pytest.fixture(scope="module")
def vehicle_client(
    tmp_path_factory: pytest.TempPathFactory, sim: SimAutopilot, mavsdk_relay: LossyRelay
) -> Iterator[TestClient]:
    settings = make_settings(
        tmp_path_factory.mktemp("vehicles"),
        vehicles={
            "alpha": {"connection": f"udpout:127.0.0.1:{sim.port}", "profile": "ardupilot-copter",
                      "description": "simulated ArduCopter"},
            "ghost": {"connection": "udpout:127.0.0.1:9", "profile": "px4-multicopter"},
            "bravo": {"connection": f"udpout:127.0.0.1:{mavsdk_relay.port}",
                      "profile": "px4-multicopter", "restarts": 3},
        },
    )  # fmt: skip
    with TestClient(create_app(settings), base_url=LOCAL) as client:
        yield client


def covert_plan(
    client: TestClient, demo_bytes: bytes, profile: str
) -> tuple[dict[str, Any], dict[str, Any]]:
    """A finished covert plan across the demo tile for `profile`, and its request body."""
    tile = upload(client, demo_bytes, name="jacksboro.npz", vertical_datum="NAVD88")
    body = {
        "tile_id": tile["id"], "start": local_lonlat(tile, 0.3, 0.4),
        "goal": local_lonlat(tile, 0.7, 0.6), "profile": profile, "tactic": "covert",
    }  # fmt: skip
    plan = wait_for(client, client.post("/v1/plans", json=body).headers["location"])
    assert plan["status"] == "done", plan["error"]
    return plan, body


def upload_to(client: TestClient, vehicle: str, plan: dict[str, Any]) -> dict[str, Any]:
    """POST the plan's mission to `vehicle`; the 200 response's report."""
    response = client.post(f"/v1/vehicles/{vehicle}/mission", json={"plan_id": plan["id"]})
    assert response.status_code == 200, response.text
    return dict(response.json())


def test_vehicles_list_names_and_profiles_only(vehicle_client: TestClient) -> None:
    listed = vehicle_client.get("/v1/vehicles").json()["items"]
    assert listed == [
        {"name": "alpha", "profile": "ardupilot-copter", "description": "simulated ArduCopter"},
        {"name": "bravo", "profile": "px4-multicopter", "description": ""},
        {"name": "ghost", "profile": "px4-multicopter", "description": ""},
    ]
    assert "udpout" not in vehicle_client.get("/v1/vehicles").text


def test_upload_to_the_simulated_autopilot(
    vehicle_client: TestClient, sim: SimAutopilot, demo_bytes: bytes
) -> None:
    client = vehicle_client
    plan, body = covert_plan(client, demo_bytes, "ardupilot-copter")
    report = upload_to(client, "alpha", plan)
    assert report["verified"] is True
    assert report["home_position_from_vehicle"] is True  # ArduPilot keeps its own home
    assert report["items"] == plan["result"]["mission"]["items"] == len(sim.mission)

    from service.storage.codec import mission_from_dict
    from service.storage.store import Store

    # What the vehicle holds is what the service stored (at wire precision).
    store = Store(client.app.state.settings.database_path)
    result = store.get_result(plan["id"])
    store.close()
    assert result is not None and len(result.missions) == 1
    items = mission_from_dict(result.missions[0]).items
    assert diff_items(items, sim.mission, skip_seq0_position=True) == []
    # ... and the response lists it item by item as the vehicle read it back
    back = report["read_back"]
    assert [b["seq"] for b in back] == list(range(len(sim.mission)))
    assert [b["as_sent"] for b in back] == [False] + [True] * (len(back) - 1)  # home: its own
    for b, held in zip(back[1:], sim.mission[1:], strict=True):
        assert b["command"] == mav.enums["MAV_CMD"][held.command].name.removeprefix("MAV_CMD_")
        assert (b["lat_deg"], b["lon_deg"], b["alt_m"]) == pytest.approx(
            (held.lat_deg, held.lon_deg, held.alt_m), abs=1e-6
        )

    # Another profile than the vehicle's is refused, not flown.
    px4 = dict(body, profile="px4-multicopter")
    other = wait_for(client, client.post("/v1/plans", json=px4).headers["location"])
    refused = client.post("/v1/vehicles/alpha/mission", json={"plan_id": other["id"]})
    assert refused.status_code == 409 and refused.json()["code"] == "profile_mismatch"


def test_only_configured_vehicles(vehicle_client: TestClient) -> None:
    unknown = vehicle_client.post(
        "/v1/vehicles/udpout:10.0.0.1:14550/mission", json={"plan_id": "x"}
    )
    assert unknown.status_code == 404
    extra = vehicle_client.post(
        "/v1/vehicles/alpha/mission", json={"plan_id": "x", "connection": "udpout:10.0.0.1:1"}
    )
    assert extra.status_code == 422 and extra.json()["errors"][0]["field"] == "body.connection"
    missing = vehicle_client.post("/v1/vehicles/alpha/mission", json={"plan_id": "nope"})
    assert missing.status_code == 404


def test_upload_to_mavsdk_over_a_bad_link_reports_the_lost_ack(
    vehicle_client: TestClient, demo_bytes: bytes
) -> None:
    plan, _ = covert_plan(vehicle_client, demo_bytes, "px4-multicopter")
    report = upload_to(vehicle_client, "bravo", plan)
    assert report["verified"] is True and report["acknowledged"] is False
    assert report["read_back_transfers"] == 0  # the read-back that settled it served
    assert "final MISSION_ACK was lost" in report["summary"]
    assert report["items"] == plan["result"]["mission"]["items"]


def test_the_geofence_goes_up_with_the_mission(
    vehicle_client: TestClient, sim: SimAutopilot, demo_bytes: bytes
) -> None:
    client = vehicle_client
    tile = upload(client, demo_bytes, name="jacksboro.npz", vertical_datum="NAVD88")
    square = [local_lonlat(tile, fx, fy) for fx, fy in [(0.45, 0.3), (0.55, 0.3), (0.55, 0.38),
                                                         (0.45, 0.38)]]  # fmt: skip
    body = {
        "tile_id": tile["id"], "start": local_lonlat(tile, 0.3, 0.4),
        "goal": local_lonlat(tile, 0.7, 0.6), "profile": "ardupilot-copter",
        "no_go": [square], "rally": 2,
    }  # fmt: skip
    plan = wait_for(client, client.post("/v1/plans", json=body).headers["location"])
    assert plan["status"] == "done", plan["error"]
    assert plan["result"]["fence"]["exclusion_polygons"] == 1
    rally = plan["result"]["rally"]
    assert len(rally) == 2 and rally[0]["along_m"] < rally[1]["along_m"]
    assert client.get(plan["links"]["rally"]).text.startswith("QGC WPL 110")
    assert plan["links"]["fence"] == f"/v1/plans/{plan['id']}/fence"
    fence_file = client.get(plan["links"]["fence"])
    assert fence_file.status_code == 200 and fence_file.text.startswith("QGC WPL 110")
    geofence = client.get(plan["links"]["mission"], params={"format": "plan"}).json()["geoFence"]
    (polygon,) = geofence["polygons"]
    assert polygon["inclusion"] is False and len(polygon["polygon"]) == 4
    got = sorted((round(lon, 7), round(lat, 7)) for lat, lon in polygon["polygon"])
    assert got == sorted((round(lon, 7), round(lat, 7)) for lon, lat in square)  # degE7

    response = client.post(
        "/v1/vehicles/alpha/mission", json={"plan_id": plan["id"], "fence": True, "rally": True}
    )
    assert response.status_code == 200, response.text
    report = response.json()
    assert report["fence_items"] == 4 == len(sim.lists[mav.MAV_MISSION_TYPE_FENCE])
    assert report["rally_items"] == 2 == len(sim.lists[mav.MAV_MISSION_TYPE_RALLY])
    held = sim.lists[mav.MAV_MISSION_TYPE_RALLY]
    assert [it.command for it in held] == [5100, 5100]
    assert [(round(it.lat_deg, 7), round(it.lon_deg, 7)) for it in held] == [
        (p["lat"], p["lon"]) for p in rally
    ]
    assert [it.command for it in sim.lists[mav.MAV_MISSION_TYPE_FENCE]] == [5002] * 4
    assert report["items"] == len(sim.mission)

    # a plan without no-go areas has no fence: the download and the upload say so
    bare = wait_for(
        client, client.post("/v1/plans", json={**body, "no_go": []}).headers["location"]
    )
    assert "fence" not in bare["links"] and bare["result"]["fence"] is None
    assert client.get(f"/v1/plans/{bare['id']}/fence").json()["code"] == "no_fence"
    refused = client.post("/v1/vehicles/alpha/mission", json={"plan_id": bare["id"], "fence": True})
    assert refused.status_code == 409 and refused.json()["code"] == "no_fence"
