from __future__ import annotations

import math
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import replace

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from mavlink.errors import LinkError, MissionTimeoutError, VehicleRejectedError, VerificationError
from mavlink.messages import diff_items
from mavlink.mission import Command, Frame, MissionItem, MissionOptions, build_mission
from mavlink.transfer import (
    MissionClient,
    TransferProgress,
    TransferSettings,
    UdpLink,
    open_link,
)
from tests.mavlink.sim_autopilot import SimAutopilot, SimConfig

# Loopback answers in well under a millisecond: tune the configurable timeouts down (the
# defaults keep the spec's 1.5 s / 0.25 s / 5 retries) and allow more retries for 20 % loss.
FAST_S = 0.005
FAST = TransferSettings(timeout_s=FAST_S, item_timeout_s=FAST_S, retries=30,
                        heartbeat_timeout_s=5.0, gcs_heartbeat_interval_s=0.05)  # fmt: skip


def fast_sim(**kwargs: object) -> SimConfig:
    base: dict[str, object] = {"timeout_s": FAST_S, "retries": 30, "heartbeat_interval_s": 0.05}
    base.update(kwargs)
    return SimConfig(**base)  # type: ignore[arg-type]


def waypoints(n: int) -> list[MissionItem]:
    return [
        MissionItem(command=Command.NAV_WAYPOINT, frame=Frame.GLOBAL_RELATIVE_ALT,
                    lat_deg=47.0 + 1e-5 * i, lon_deg=8.0 + 2e-5 * i, alt_m=30.0 + 0.37 * i,
                    param2=2.0, param4=math.nan)
        for i in range(n)
    ]  # fmt: skip


@contextmanager
def client_for(sim: SimAutopilot, settings: TransferSettings = FAST) -> Iterator[MissionClient]:
    with sim, MissionClient(open_link(f"udpout:127.0.0.1:{sim.port}"), settings=settings) as c:
        yield c


def test_spec_defaults() -> None:
    d = TransferSettings()
    assert (d.timeout_s, d.item_timeout_s, d.retries) == (1.5, 0.25, 5)


def test_upload_download_clear_round_trip() -> None:
    items = waypoints(20)
    progress: list[tuple[str, int, int]] = []
    sim = SimAutopilot.udp_server(fast_sim(system_id=42, component_id=7))

    def seen(p: TransferProgress) -> None:
        progress.append((p.stage, p.done, p.total))

    with sim, MissionClient(open_link(f"udpout:127.0.0.1:{sim.port}"), settings=FAST,
                            progress=seen) as client:  # fmt: skip
        info = client.connect()
        assert (info.system_id, info.component_id, info.mavlink1) == (42, 7, False)
        report = client.upload_verified(items)
        assert diff_items(items, sim.mission, skip_seq0_position=False) == []
        assert not report.skipped_home_position
        client.clear()
        assert sim.mission == []
        assert client.download() == []
    assert ("upload", 20, 20) in progress
    assert ("download", 20, 20) in progress


@pytest.mark.parametrize("mode", ["udpin", "tcp", "mavlink1", "legacy"])
def test_links_and_protocol_variants(mode: str) -> None:
    items = waypoints(15)
    if mode == "udpin":  # the vehicle sends first, to our listening port
        link = UdpLink("127.0.0.1", 0, listen=True)
        sim = SimAutopilot.udp_client(fast_sim(), link.local_port)
    elif mode == "tcp":
        sim = SimAutopilot.tcp_server(fast_sim())
    else:
        sim = SimAutopilot.udp_server(fast_sim(mavlink1=mode == "mavlink1",
                                               legacy_requests=mode == "legacy"))  # fmt: skip
    with sim:
        if mode != "udpin":
            link = open_link(f"{'tcp' if mode == 'tcp' else 'udpout'}:127.0.0.1:{sim.port}")
        with MissionClient(link, settings=FAST) as client:
            info = client.connect()
            assert info.mavlink1 == (mode == "mavlink1")
            client.upload_verified(items)
    assert diff_items(items, sim.mission, skip_seq0_position=False) == []


def test_over_capacity_is_rejected_with_no_space() -> None:
    sim = SimAutopilot.udp_server(fast_sim(capacity=10))
    with client_for(sim) as client, pytest.raises(VehicleRejectedError, match="NO_SPACE") as info:
        client.upload(waypoints(11))
    assert info.value.result == "MAV_MISSION_NO_SPACE"
    assert info.value.value == mav.MAV_MISSION_NO_SPACE


@pytest.mark.parametrize("result", [mav.MAV_MISSION_DENIED, mav.MAV_MISSION_UNSUPPORTED_FRAME])
def test_every_result_becomes_a_typed_error(result: int) -> None:
    sim = SimAutopilot.udp_server(fast_sim(reject_count_with=result))
    with client_for(sim) as client, pytest.raises(VehicleRejectedError) as info:
        client.upload(waypoints(3))
    assert info.value.result == mav.enums["MAV_MISSION_RESULT"][result].name


def test_vehicle_ignores_other_ids_so_we_time_out() -> None:
    sim = SimAutopilot.udp_server(fast_sim(system_id=3))
    settings = TransferSettings(timeout_s=0.02, item_timeout_s=0.02, retries=2,
                                heartbeat_timeout_s=5.0, gcs_heartbeat_interval_s=0.05)  # fmt: skip
    with client_for(sim, settings) as client:
        client.connect()
        client.vehicle = type(client.vehicle)(4, 1, 12, 2, False)  # talk to the wrong system
        with pytest.raises(MissionTimeoutError, match="MISSION_COUNT"):
            client.upload(waypoints(2))
    assert sim.ignored_foreign >= 3
    assert sim.mission == []


def test_ardupilot_storage_round_trip_of_a_built_mission() -> None:
    t = np.linspace(0, 1, 300)
    mission = build_mission(8.5 + 0.01 * t, 47.39 + 0.003 * np.sin(5 * t), 480 + 40 * t,
                            profile="ardupilot-copter",
                            options=MissionOptions(vertical_datum="EGM96 geoid", hold_s=2.4,
                                                   finish="land"))  # fmt: skip
    sim = SimAutopilot.udp_server(fast_sim(autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                           ardupilot_storage=True))  # fmt: skip
    with client_for(sim) as client:
        report = client.upload_verified(list(mission.items))  # home position skipped (detected)
        assert report.skipped_home_position
        assert report.received[0].lat_deg == sim.config.home[0]


def test_ardupilot_storage_catches_a_non_integer_hold() -> None:
    item = MissionItem(command=Command.NAV_WAYPOINT, frame=Frame.GLOBAL_RELATIVE_ALT,
                       lat_deg=47.1, lon_deg=8.1, alt_m=20.0, param1=2.5)  # fmt: skip
    home = MissionItem(command=Command.NAV_WAYPOINT, frame=Frame.GLOBAL, lat_deg=47.1,
                       lon_deg=8.1, alt_m=400.0)  # fmt: skip
    sim = SimAutopilot.udp_server(fast_sim(autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                           ardupilot_storage=True))  # fmt: skip
    with client_for(sim) as client, pytest.raises(VerificationError, match=r"param1 2\.5 != 2\.0"):
        client.upload_verified([home, item])


def _lossy_run(seed: int, items: list[MissionItem]) -> bool:
    sim = SimAutopilot.udp_server(fast_sim(loss_in=0.2, loss_out=0.2, seed=seed))
    with client_for(sim) as client:
        try:
            client.upload_verified(items)
        except (MissionTimeoutError, VerificationError, VehicleRejectedError):
            return False
    return diff_items(items, sim.mission, skip_seq0_position=False) == []


@pytest.mark.slow
@pytest.mark.no_cover  # a time bound: coverage's tracing would slow the protocol code it times
def test_200_items_survive_20_percent_loss_in_99_of_100_runs() -> None:
    items = waypoints(200)
    start = time.monotonic()
    with ThreadPoolExecutor(max_workers=8) as pool:  # the runs mostly wait on timeouts
        results = list(pool.map(lambda s: _lossy_run(s, items), range(100)))
    assert sum(results) >= 99
    assert time.monotonic() - start < 60


def test_duplication_and_reordering_both_ways() -> None:
    items = waypoints(120)
    sim = SimAutopilot.udp_server(fast_sim(duplicate=0.3, reorder=0.3, loss_in=0.05,
                                           loss_out=0.05, seed=11))  # fmt: skip
    with client_for(sim) as client:
        client.upload_verified(items)
    assert diff_items(items, sim.mission, skip_seq0_position=False) == []


@pytest.mark.no_cover  # a time bound (coverage tracing slows the code it times)
def test_total_loss_fails_with_a_typed_timeout_in_bounded_time() -> None:
    settings = TransferSettings(timeout_s=0.05, item_timeout_s=0.05, retries=3,
                                heartbeat_timeout_s=0.3, gcs_heartbeat_interval_s=0.05)  # fmt: skip
    for lose_heartbeats, stage in ((True, "HEARTBEAT"), (False, "MISSION_COUNT")):
        sim = SimAutopilot.udp_server(fast_sim(loss_in=1.0, loss_out=1.0,
                                               lose_heartbeats=lose_heartbeats))  # fmt: skip
        with client_for(sim, settings) as client:
            start = time.monotonic()
            with pytest.raises(MissionTimeoutError, match=stage) as info:
                client.upload(waypoints(200))
            elapsed = time.monotonic() - start
        assert info.value.code == "timeout"
        assert elapsed < 1.0  # heartbeat 0.3 s, or 4 attempts x 0.05 s after connecting


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class SilentLink:
    """Connects (one heartbeat), then drops everything; recv advances the fake clock."""

    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock
        self.sent: list[bytes] = []
        src = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        hb = mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, 0, 3
        )
        self.pending = [bytes(hb.pack(src))]

    def send_bytes(self, data: bytes) -> None:
        self.sent.append(data)

    def recv_bytes(self, timeout_s: float) -> bytes:
        if self.pending:
            return self.pending.pop()
        self.clock.now += timeout_s
        return b""

    def close(self) -> None:
        pass


def test_spec_timeouts_with_an_injected_clock() -> None:
    clock = FakeClock()
    link = SilentLink(clock)
    with MissionClient(link, clock=clock) as client:  # spec defaults: 1.5 s x (1 + 5 retries)
        client.connect()
        start = clock.now
        with pytest.raises(MissionTimeoutError, match="after 6 attempts") as info:
            client.upload(waypoints(3))
    assert clock.now - start == pytest.approx(6 * 1.5)
    assert info.value.attempts == 6
    parser = mav.MAVLink(None)
    counts = [m for d in link.sent for m in parser.parse_buffer(d) or []
              if m.get_type() == "MISSION_COUNT"]  # fmt: skip
    assert len(counts) == 6
    assert all(m.count == 3 and m.target_system == 1 for m in counts)


def test_bad_addresses_are_link_errors() -> None:
    for address in ("serial:/dev/ttyS0", "udpout:127.0.0.1", "tcp:127.0.0.1:99999"):
        with pytest.raises(LinkError):
            open_link(address)


def test_ardupilot_answers_to_duplicates_are_not_verdicts() -> None:
    # ArduPilot answers a duplicate item with MAV_MISSION_INVALID_SEQUENCE and keeps
    # receiving; a duplicating link must not end the upload.
    items = waypoints(60)
    for seed in range(4, 16):
        config = fast_sim(ardupilot_acks=True, duplicate=0.3, seed=seed,
                          autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA)  # fmt: skip
        sim = SimAutopilot.udp_server(config)
        with client_for(sim) as client:
            report = client.upload_verified(items)
        assert report.skipped_home_position  # ArduPilot: seq 0 is the vehicle's home
        assert diff_items(items, sim.mission, skip_seq0_position=False) == [], seed
        assert report.upload.transfers == 1, seed


def test_an_error_answer_to_a_resent_last_item_is_settled_by_the_read_back() -> None:
    # The final ACK is lost; the client's resend of the last item reaches a vehicle that
    # is no longer receiving, and ArduPilot answers it with MAV_MISSION_ERROR.
    items = waypoints(30)
    sim = SimAutopilot.udp_server(fast_sim(ardupilot_acks=True))
    original = sim._ack
    lost = [False]

    def lose_first_accept(msg: object, result: int) -> None:
        if result == mav.MAV_MISSION_ACCEPTED and not lost[0]:
            lost[0] = True
            return
        original(msg, result)

    sim._ack = lose_first_accept  # type: ignore[method-assign]
    with client_for(sim) as client:
        report = client.upload_verified(items)
    assert lost[0] and not report.upload.acknowledged
    assert report.download_transfers == 0  # the upload's own read-back served
    assert diff_items(items, list(report.received), skip_seq0_position=False) == []


def test_a_cancelled_upload_is_begun_again() -> None:
    # A vehicle that gives up quickly (1 retry) and says MAV_MISSION_OPERATION_CANCELLED,
    # as ArduPilot does; 8 % of what it hears is lost.
    items = waypoints(80)
    restarted = 0
    for seed in range(10):
        config = fast_sim(ardupilot_acks=True, retries=1, loss_in=0.08, seed=seed)
        sim = SimAutopilot.udp_server(config)
        with client_for(sim, replace(FAST, restarts=20)) as client:
            report = client.upload_verified(items)
        assert diff_items(items, sim.mission, skip_seq0_position=False) == [], seed
        restarted += report.upload.transfers > 1
    assert restarted >= 3  # the scenario does exercise restarts
