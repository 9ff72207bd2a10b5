"""Mission transfer against a real vehicle-side stack: MAVSDK's C++ MissionRawServer.

Between our client and the server sits :class:`LossyRelay`, a UDP pipe that drops,
duplicates and reorders datagrams (seeded), or drops chosen messages (the final ACK, the
requests for one item). The server's own behaviour is MAVSDK's (see ``mavsdk_peer``): it
re-requests every 0.5 s and gives up after 5 requests, so these tests show what the
client makes of a vehicle that really does give up.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

import pytest
from pymavlink.dialects.v20 import common as mav

from mavlink.errors import MissionError, MissionTimeoutError
from mavlink.mission import Command, Frame, MissionItem
from mavlink.transfer import (
    MissionClient,
    MissionType,
    TransferProgress,
    TransferSettings,
    open_link,
)
from tests.mavlink.mavsdk_peer import MavsdkVehicle, wire_equal
from tests.mavlink.relay import DropFn, LinkFaults, LossyRelay, mavlink_frame

ACK = mav.MAVLINK_MSG_ID_MISSION_ACK
REQUEST_INT = mav.MAVLINK_MSG_ID_MISSION_REQUEST_INT
ITEM_INT = mav.MAVLINK_MSG_ID_MISSION_ITEM_INT


def mission(n: int = 124) -> list[MissionItem]:
    """An n-item copter-like mission: takeoff, waypoints, RTL."""
    items = [MissionItem(command=Command.NAV_TAKEOFF, frame=Frame.GLOBAL_RELATIVE_ALT,
                         lat_deg=36.5, lon_deg=-84.1, alt_m=40.0, param4=math.nan)]  # fmt: skip
    items += [
        MissionItem(command=Command.NAV_WAYPOINT, frame=Frame.GLOBAL_RELATIVE_ALT,
                    lat_deg=36.5 + 1e-4 * i, lon_deg=-84.1 + 2e-4 * i, alt_m=40.0 + 0.25 * i,
                    param4=math.nan)
        for i in range(1, n - 1)
    ]  # fmt: skip
    return [*items, MissionItem(command=Command.NAV_RETURN_TO_LAUNCH, frame=Frame.MISSION)]


def seq_of(data: bytes) -> int:
    """The seq of a MISSION_REQUEST_INT (payload bytes 0-1) or MISSION_ITEM_INT (bytes 28-29)."""
    msgid, payload = mavlink_frame(data)
    payload = payload.ljust(38, b"\0")  # MAVLink 2 trims trailing zero bytes
    offset = 0 if msgid == REQUEST_INT else 28
    return int.from_bytes(payload[offset : offset + 2], "little")


def first_n(msgid: int, seq: int | None, n: int) -> DropFn:
    """Drop the first `n` datagrams carrying `msgid` (for item `seq`, if given)."""
    dropped = [0]

    def drop(data: bytes) -> bool:
        if mavlink_frame(data)[0] != msgid or (seq is not None and seq_of(data) != seq):
            return False
        dropped[0] += 1
        return dropped[0] <= n

    return drop


@contextmanager
def through_relay(
    *, loss: float = 0.0, seed: int = 0, drop_up: DropFn | None = None,
    drop_down: DropFn | None = None, settings: TransferSettings | None = None,
    progress: Callable[[TransferProgress], None] | None = None,
) -> Iterator[tuple[MissionClient, MavsdkVehicle]]:  # fmt: skip
    faults = LinkFaults(loss=loss)
    with (
        MavsdkVehicle() as vehicle,
        LossyRelay(vehicle.port, up=faults, down=faults, seed=seed,
                   drop_up=drop_up, drop_down=drop_down) as relay,
        MissionClient(open_link(f"udpout:127.0.0.1:{relay.port}"), settings=settings,
                      progress=progress) as client,
    ):  # fmt: skip
        client.connect()
        yield client, vehicle


def test_clean_link_round_trip_is_exact() -> None:
    items = mission()
    seen: list[TransferProgress] = []
    with through_relay(progress=seen.append) as (client, vehicle):
        report = client.upload_verified(items)
    assert wire_equal(items, list(report.received))
    assert report.upload.acknowledged and report.upload.transfers == 1
    assert report.download_transfers == 1
    assert vehicle.results() == [("SUCCESS", 124)]
    assert seen[-1].stage == "download" and (seen[-1].done, seen[-1].total) == (124, 124)
    assert report.elapsed_s < 3.0


def test_a_lost_final_ack_is_settled_by_the_read_back() -> None:
    items = mission(40)
    with through_relay(drop_down=first_n(ACK, None, 1)) as (client, vehicle):
        upload = client.upload(items)
    assert vehicle.results() == [("SUCCESS", 40)]  # the vehicle holds it; its ACK was lost
    assert not upload.acknowledged
    assert upload.read_back is not None and wire_equal(items, list(upload.read_back))
    assert upload.elapsed_s < 4.0  # one short wait for the ACK, then the read-back


def test_an_abandoned_upload_starts_again_from_mission_count() -> None:
    # Item 9 never reaches MAVSDK until it has given up on the transfer (5 requests).
    items = mission(30)
    results: list[list[tuple[str, int]]] = [[]]

    def item_9_until_the_vehicle_gives_up(data: bytes) -> bool:
        msgid = mavlink_frame(data)[0]
        gave_up = any(r == "TIMEOUT" for r, _ in results[0])
        return msgid == ITEM_INT and seq_of(data) == 9 and not gave_up

    settings = TransferSettings(timeout_s=0.5)  # wait 3 s of silence, not 9
    with through_relay(drop_up=item_9_until_the_vehicle_gives_up, settings=settings) as (
        client, vehicle,
    ):  # fmt: skip
        results[0] = vehicle.incoming  # the list the server's callback appends to
        report = client.upload_verified(items)
    assert report.upload.transfers == 2
    assert "2 upload transfers" in report.summary()
    # (BUSY: a resent MISSION_COUNT while a transfer runs, which MAVSDK ignores)
    assert [r for r, _ in vehicle.results() if r != "BUSY"] == ["TIMEOUT", "SUCCESS"]
    assert wire_equal(items, list(report.received))


def test_a_download_whose_items_stop_starts_again() -> None:
    # Item 7's answers are lost 5 times: MAVSDK serves an item at most 5 times, then quits.
    items = mission(20)
    with through_relay(drop_down=first_n(ITEM_INT, 7, 5)) as (client, _vehicle):
        client.upload(items)
        received = client.download()
    assert client.last_download_transfers == 2
    assert wire_equal(items, received)


@pytest.mark.no_cover  # a time bound (coverage tracing slows the code it times)
def test_no_answers_after_connecting_is_a_typed_timeout_in_bounded_time() -> None:
    settings = TransferSettings(timeout_s=0.2, retries=3)
    drop_mission: DropFn = lambda data: mavlink_frame(data)[0] != mav.MAVLINK_MSG_ID_HEARTBEAT  # noqa: E731
    with through_relay(drop_up=drop_mission, settings=settings) as (client, _vehicle):
        start = time.monotonic()
        with pytest.raises(MissionTimeoutError, match="MISSION_COUNT") as info:
            client.upload(mission(10))
        elapsed = time.monotonic() - start
    assert info.value.code == "timeout" and info.value.transfers == 1  # nobody to restart with
    assert 0.8 - 0.05 < elapsed < 1.5  # 0.2 s x (3 + 1)


def test_total_loss_fails_connect_in_bounded_time() -> None:
    settings = TransferSettings(heartbeat_timeout_s=1.0)
    faults = LinkFaults(loss=1.0)
    with (
        MavsdkVehicle() as vehicle,
        LossyRelay(vehicle.port, up=faults, down=faults) as relay,
        MissionClient(open_link(f"udpout:127.0.0.1:{relay.port}"), settings=settings) as client,
    ):
        start = time.monotonic()
        with pytest.raises(MissionTimeoutError, match="HEARTBEAT"):
            client.upload(mission(10))
        assert time.monotonic() - start < 1.5


def _seeded_run(loss: float, seed: int, duplicate: float = 0.0) -> tuple[bool, float, str]:
    items = mission()
    faults = LinkFaults(loss=loss, duplicate=duplicate, reorder=duplicate)
    start = time.monotonic()
    try:
        with (
            MavsdkVehicle() as vehicle,
            LossyRelay(vehicle.port, up=faults, down=faults, seed=seed) as relay,
            MissionClient(open_link(f"udpout:127.0.0.1:{relay.port}")) as client,
        ):
            client.connect()
            report = client.upload_verified(items)
            ok = wire_equal(items, list(report.received))
            return ok, report.elapsed_s, report.summary()
    except MissionError as exc:
        return False, time.monotonic() - start, f"{exc.code}: {exc}"


def _many(loss: float, seeds: range, duplicate: float = 0.0) -> list[tuple[bool, float, str]]:
    with ThreadPoolExecutor(max_workers=10) as pool:  # the runs mostly wait on timers
        return list(pool.map(lambda s: _seeded_run(loss, s, duplicate), seeds))


@pytest.mark.slow
def test_ten_percent_loss_each_way_always_verifies_in_under_ten_seconds() -> None:
    runs = _many(0.10, range(20))
    assert all(ok for ok, _, _ in runs), [why for ok, _, why in runs if not ok]
    # Waiting for the vehicle's own 0.5 s re-requests alone took 5-12 s here.
    assert max(elapsed for _, elapsed, _ in runs) < 10.0, sorted(t for _, t, _ in runs)


def test_without_lookahead_items_go_only_when_asked() -> None:
    items = mission(60)
    settings = TransferSettings(lookahead=False)
    with through_relay(loss=0.1, seed=2, settings=settings) as (client, vehicle):
        report = client.upload_verified(items)
    assert wire_equal(items, list(report.received))
    assert [r for r, _ in vehicle.results() if r != "BUSY"] == ["SUCCESS"]


@pytest.mark.slow
def test_twenty_percent_loss_each_way_with_duplication_verifies() -> None:
    runs = _many(0.20, range(100, 120), duplicate=0.05)
    assert sum(ok for ok, _, _ in runs) >= 19, [why for ok, _, why in runs if not ok]


def test_fence_and_rally_lists_travel_beside_the_mission() -> None:
    # MAVSDK keeps the three lists apart (MissionRawServer declares MISSION_FENCE and
    # MISSION_RALLY): each goes up on its own mission_type and reads back on it alone.
    square = [(36.50, -84.10), (36.50, -84.09), (36.51, -84.09), (36.51, -84.10)]
    fence = [
        MissionItem(command=Command.NAV_FENCE_POLYGON_VERTEX_EXCLUSION, frame=Frame.GLOBAL,
                    lat_deg=la, lon_deg=lo, param1=float(len(square)))
        for la, lo in square
    ]  # fmt: skip
    rally = [MissionItem(command=Command.NAV_RALLY_POINT, frame=Frame.GLOBAL_RELATIVE_ALT,
                         lat_deg=36.505, lon_deg=-84.12, alt_m=30.0)]  # fmt: skip
    items = mission(20)
    seen: list[str] = []
    with through_relay(loss=0.1, seed=5, progress=lambda p: seen.append(p.stage)) as (
        client, _vehicle,
    ):  # fmt: skip
        client.upload_verified(items)
        report = client.upload_verified(fence, mission_type=MissionType.FENCE)
        client.upload_verified(rally, mission_type=MissionType.RALLY)
        assert wire_equal(fence, list(report.received))
        assert wire_equal(items, client.download())  # the mission is still the mission
        assert wire_equal(rally, client.download(mission_type=MissionType.RALLY))
        client.clear(mission_type=MissionType.FENCE)
        assert client.download(mission_type=MissionType.FENCE) == []
        assert wire_equal(items, client.download())
    assert {"upload fence", "download rally", "clear fence"} <= set(seen)


def test_a_planned_fence_reaches_mavsdk_item_for_item() -> None:
    # The items `plan --no-go ... --fence-corridor-m` writes: an exclusion polygon (the
    # no-go area) and the route's inclusion corridor, as QGC sends them (frame 0, no
    # autocontinue); MAVSDK's server stores and serves them unchanged.
    from mavlink.fence import build_fence, corridor_fence

    no_go = [[-84.105, 36.502], [-84.100, 36.508], [-84.094, 36.503], [-84.099, 36.4995]]
    route_lon = [-84.12, -84.10, -84.08]
    route_lat = [36.495, 36.512, 36.495]
    corridor = corridor_fence(route_lon, route_lat, 120.0, profile="px4-multicopter")
    fence = build_fence([no_go], profile="px4-multicopter", inclusion=corridor)
    items = list(fence.items)
    with through_relay(loss=0.1, seed=9) as (client, _vehicle):
        report = client.upload_verified(items, mission_type=MissionType.FENCE)
        again = client.download(mission_type=MissionType.FENCE)
    assert wire_equal(items, list(report.received)) and wire_equal(items, again)
    assert [it.command for it in again] == [it.command for it in items]
