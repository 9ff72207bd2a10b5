from __future__ import annotations

import argparse
import io
import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from mavlink.errors import MissionError
from mavlink.mission import PROFILES
from mavlink.plan_file import read_plan
from mavlink.qgc_wpl import read_qgc_wpl
from service.cli_mission import CliError, register
from tests.mavlink.sim_autopilot import SimAutopilot, SimConfig


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ridgevalley")
    register(p.add_subparsers(dest="command", required=True))
    return p


def run(*argv: str) -> int:
    args = parser().parse_args(list(argv))
    return int(args.handler(args))


@pytest.fixture
def path_file(tmp_path: Path) -> Path:
    t = np.linspace(0, 1, 120)
    coords = np.column_stack([8.5 + 0.01 * t, 47.39 + 0.004 * np.sin(3 * t), 480 + 25 * t])
    doc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [8.5, 47.39, 480.0]},
         "properties": {"role": "start"}},
        {"type": "Feature", "geometry": {"type": "LineString", "coordinates": coords.tolist()},
         "properties": {"role": "path", "vertical_datum": "EGM96 geoid"}},
    ]}  # fmt: skip
    target = tmp_path / "path.geojson"
    target.write_text(json.dumps(doc), encoding="utf-8")
    return target


def test_help_lists_the_profiles(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        parser().parse_args(["mission", "--help"])
    out = capsys.readouterr().out
    for name in PROFILES:
        assert name in out


@pytest.mark.parametrize("vehicle", ["ardupilot-copter", "px4-rover"])
def test_mission_writes_the_three_files(path_file: Path, tmp_path: Path, vehicle: str) -> None:
    out = tmp_path / "out"
    assert run("mission", str(path_file), "--vehicle", vehicle, "--clearance-m", "35",
               "--terrain-sampler", "none", "-o", str(out)) == 0  # fmt: skip
    with (out / "mission.waypoints").open() as fp:
        wpl = read_qgc_wpl(fp)
    with (out / "mission.plan").open() as fp:
        plan = read_plan(fp)
    assert len(plan.upload_items) == len(wpl)
    assert [it.command for it in plan.upload_items] == [it.command for it in wpl]
    assert plan.firmware_type == PROFILES[vehicle].mav_autopilot
    geo = json.loads((out / "mission.geojson").read_text())
    assert geo["features"][0]["properties"]["vehicle"] == vehicle


def test_bad_inputs_raise_coded_errors(path_file: Path, tmp_path: Path) -> None:
    with pytest.raises(CliError) as info:
        run("mission", str(tmp_path / "missing.geojson"), "--vehicle", "px4-rover", "-o", "x")
    assert info.value.code == "invalid_input"
    doc = json.loads(path_file.read_text())
    del doc["features"][1]["properties"]["vertical_datum"]
    path_file.write_text(json.dumps(doc))
    with pytest.raises(CliError, match="vertical_datum"):
        run("mission", str(path_file), "--vehicle", "px4-rover", "-o", str(tmp_path))


def test_upload_then_download(
    path_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    run("mission", str(path_file), "--vehicle", "px4-multicopter", "-o", str(out))
    sim = SimAutopilot.udp_server(SimConfig(heartbeat_interval_s=0.05))
    with sim:
        connect = f"udpout:127.0.0.1:{sim.port}"
        assert run("upload", str(out / "mission.plan"), "--connect", connect) == 0
        assert "verified:" in capsys.readouterr().out
        target = tmp_path / "down.waypoints"
        assert run("download", "--connect", connect, "-o", str(target)) == 0
    assert target.read_text() == (out / "mission.waypoints").read_text()


def test_timeout_is_a_coded_error(tmp_path: Path) -> None:
    sim = SimAutopilot.udp_server(SimConfig(loss_in=1.0, loss_out=1.0))
    with sim, pytest.raises(MissionError) as info:
        run("download", "--connect", f"udpout:127.0.0.1:{sim.port}", "-o", str(tmp_path / "x"),
            "--heartbeat-timeout-s", "0.2")  # fmt: skip
    assert info.value.code == "timeout"
    assert "\n" not in str(info.value)


def test_upload_to_mavsdk_through_a_lossy_link_says_how_it_went(
    path_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from tests.mavlink.mavsdk_peer import MavsdkVehicle
    from tests.mavlink.relay import LinkFaults, LossyRelay, mavlink_frame

    out = tmp_path / "out"
    run("mission", str(path_file), "--vehicle", "ardupilot-copter", "-o", str(out))
    acks = [0]

    def lose_first_ack(data: bytes) -> bool:  # the vehicle's final MISSION_ACK
        if mavlink_frame(data)[0] != 47:
            return False
        acks[0] += 1
        return acks[0] == 1

    with (
        MavsdkVehicle() as vehicle,
        LossyRelay(vehicle.port, up=LinkFaults(0.1), down=LinkFaults(0.1), seed=3,
                   drop_down=lose_first_ack) as relay,
    ):  # fmt: skip
        code = run("upload", str(out / "mission.waypoints"), "--connect",
                   f"udpout:127.0.0.1:{relay.port}", "--restarts", "3")  # fmt: skip
    assert code == 0
    captured = capsys.readouterr()
    assert "verified:" in captured.out
    assert "final MISSION_ACK was lost: confirmed by reading the mission back" in captured.out
    assert "upload: " in captured.err and "resent" in captured.err
    assert [r for r, _ in vehicle.results() if r != "BUSY"] == ["SUCCESS"]


def test_a_route_too_long_for_the_vehicle_becomes_consecutive_missions(
    path_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "parts"
    tight = ("--tolerance-m", "0.05", "--max-tolerance-m", "0.05", "--capacity", "12")
    assert run("mission", str(path_file), "--vehicle", "px4-rover", "-o", str(out), *tight) == 0
    err = capsys.readouterr().err
    parts = sorted(out.glob("mission_*.waypoints"))
    assert len(parts) >= 2 and not (out / "mission.waypoints").exists()
    assert "part 1 of" in err
    files = [read_qgc_wpl(io.StringIO(p.read_text())) for p in parts]
    assert all(len(items) <= 12 for items in files)
    for before, after in itertools.pairwise(files):
        last = [it for it in before if it.is_positional][-1]
        first = next(it for it in after if it.is_positional)
        assert (last.lat_deg, last.lon_deg) == (first.lat_deg, first.lon_deg)
    from pymavlink import mavwp

    for part, items in zip(parts, files, strict=True):
        # QGC's .plan beside every .waypoints; pymavlink's own loader reads each part
        assert read_plan(io.StringIO(part.with_suffix(".plan").read_text())).upload_items
        assert mavwp.MAVWPLoader().load(str(part)) == len(items)
