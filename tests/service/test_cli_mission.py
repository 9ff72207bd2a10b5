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
from service.cli.mission import CliError, register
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


# --- geofence: plan --no-go -> mission.plan geoFence + fence.waypoints -> upload --what ---


@pytest.fixture(scope="module")
def fenced_plan(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    """`ridgevalley plan` on the crest-and-valley GeoTIFF around a no-go square, with fence.

    Returns the output folder and the no-go ring as written to the GeoJSON ([lon, lat]).
    """
    from pyproj import Transformer

    from service.cli.main import main
    from tests.service.conftest import crest_and_valley_tif

    root = tmp_path_factory.mktemp("fence")
    (root / "dem.tif").write_bytes(crest_and_valley_tif())
    to_lonlat = Transformer.from_crs("EPSG:32611", "EPSG:4326", always_xy=True)
    square_m = [(260, 150), (340, 150), (340, 250), (260, 250), (260, 150)]  # tile metres
    ring = np.array([to_lonlat.transform(380_000 + x, 3_799_600 + y) for x, y in square_m])
    (root / "no_go.geojson").write_text(json.dumps({
        "type": "FeatureCollection",
        "features": [{"type": "Feature", "properties": {},
                      "geometry": {"type": "Polygon", "coordinates": [ring.tolist()]}}],
    }))  # fmt: skip
    out = root / "out"
    code = main([
        "plan", str(root / "dem.tif"), "--points-crs", "terrain", "--start", "380300,3799620",
        "--goal", "380300,3799980", "--no-go", str(root / "no_go.geojson"),
        "--vehicle", "ardupilot-copter", "--fence-corridor-m", "60", "--rally", "3",
        "-o", str(out), "-q",
    ])  # fmt: skip
    assert code == 0
    return out, ring


def test_plan_writes_the_no_go_area_as_the_missions_geofence(
    fenced_plan: tuple[Path, np.ndarray],
) -> None:
    from mavlink.fence import fence_from_items, read_fence_wpl
    from mavlink.messages import diff_items, encode_xy

    out, ring = fenced_plan
    with (out / "mission.plan").open() as fp:
        plan = read_plan(fp)
    exclusion, corridor = plan.fence.polygons
    assert not exclusion.inclusion and corridor.inclusion
    # the fence polygon is the no-go polygon on the degE7 grid (closing vertex dropped)
    sent = [
        (round(a * 1e7), round(b * 1e7))
        for a, b in zip(exclusion.lat_deg, exclusion.lon_deg, strict=True)
    ]
    drawn = [(round(lat * 1e7), round(lon * 1e7)) for lon, lat in ring[:-1]]
    assert sent in (drawn, [drawn[0], *drawn[:0:-1]])  # as drawn, or re-wound clockwise
    with (out / "fence.waypoints").open() as fp:
        items = read_fence_wpl(fp)
    assert diff_items(items, list(plan.fence.items), skip_seq0_position=False) == []
    assert [encode_xy(it) for it in items[:4]] == sent
    assert len(fence_from_items(items).polygons) == 2
    report = json.loads((out / "report.json").read_text())
    fence = report["fence"]
    assert (fence["exclusion_polygons"], fence["inclusion_polygons"]) == (1, 1)
    assert fence["corridor_m"] == 60 and fence["items"] == len(items) <= 70
    assert fence["files"] == ["fence.waypoints"]
    # the return to home crosses the no-go square: said, not hidden
    assert any("return to home" in w for w in fence["warnings"])


def test_rally_points_are_the_least_seen_places_of_their_stretches(
    fenced_plan: tuple[Path, np.ndarray], monkeypatch: pytest.MonkeyPatch
) -> None:
    from pymavlink import mavutil, mavwp
    from pymavlink.dialects.v20 import ardupilotmega

    from planner import read_terrain
    from planner.pipeline import prepare_terrain
    from tests.service.conftest import crest_and_valley_tif

    out, _ = fenced_plan
    report = json.loads((out / "report.json").read_text())
    rally = report["rally"]
    assert len(rally) == 3
    # an independent look: the tile's visibility index along the written path
    model = prepare_terrain(read_terrain(crest_and_valley_tif(), name="dem.tif"))
    document = json.loads((out / "path.geojson").read_text())
    line = next(f for f in document["features"] if f["properties"]["role"] == "path")
    lonlat = np.array(line["geometry"]["coordinates"])[:, :2]
    assert model.mesh.georef is not None
    x, y = model.mesh.georef.frame.from_lonlat(lonlat[:, 0], lonlat[:, 1])
    xy = np.column_stack([x, y])
    seen = model.locator.interpolate(model.visibility, xy)
    along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    edges = np.linspace(0.05 * along[-1], 0.95 * along[-1], 4)
    for point, lo, hi in zip(rally, edges[:-1], edges[1:], strict=True):
        assert lo - 1 <= point["along_m"] <= hi + 1  # one per stretch, in route order
        stretch = (along >= lo) & (along <= hi)
        assert point["visibility_index"] == pytest.approx(seen[stretch].min(), abs=2e-4)
        assert point["visibility_index"] <= np.median(seen[stretch])
    # the same points in the .plan's rallyPoints and in rally.waypoints, which MAVProxy's
    # `rally load` (pymavlink's MissionItemProtocol_Rally) reads
    with (out / "mission.plan").open() as fp:
        in_plan = read_plan(fp).rally
    assert [(it.lat_deg, it.lon_deg) for it in in_plan] == [(p["lat"], p["lon"]) for p in rally]
    home = json.loads((out / "mission.plan").read_text())["mission"]["plannedHomePosition"]
    for item, point in zip(in_plan, rally, strict=True):  # 40 m over the ground there
        k = int(np.argmin(np.hypot(*(lonlat - [point["lon"], point["lat"]]).T)))
        ground = line["geometry"]["coordinates"][k][2]
        assert item.alt_m == pytest.approx(ground + 40.0 - home[2], abs=0.05)
    monkeypatch.setenv("MAVLINK20", "1")
    monkeypatch.setattr(mavutil, "mavlink", ardupilotmega)
    loader = mavwp.MissionItemProtocol_Rally()
    loader.load(str(out / "rally.waypoints"))
    assert loader.count() == 3
    assert [w.command for w in loader.wpoints] == [5100] * 3
    assert [(round(w.x * 1e7), round(w.y * 1e7)) for w in loader.wpoints] == [
        (round(p["lat"] * 1e7), round(p["lon"] * 1e7)) for p in rally
    ]


def test_upload_and_download_the_mission_and_its_fence(
    fenced_plan: tuple[Path, np.ndarray], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from mavlink.fence import read_fence_wpl
    from mavlink.messages import diff_items

    out, _ = fenced_plan
    with (out / "fence.waypoints").open() as fp:
        fence_items = read_fence_wpl(fp)
    sim = SimAutopilot.udp_server(SimConfig(heartbeat_interval_s=0.05, autopilot=3,
                                            ardupilot_storage=True))  # fmt: skip
    with sim:
        connect = f"udpout:127.0.0.1:{sim.port}"
        assert run("upload", str(out / "mission.waypoints"), "--what", "mission,fence",
                   "--connect", connect) == 0  # fmt: skip
        lines = capsys.readouterr().out.splitlines()
        assert lines[0].startswith("verified: ") and " mission items " in lines[0]
        assert lines[1].startswith(f"verified: {len(fence_items)} fence items ")
        assert diff_items(fence_items, sim.lists[1], skip_seq0_position=False) == []
        # the .plan carries the same fence: uploading it again changes nothing
        assert run("upload", str(out / "mission.plan"), "--what", "fence", "--connect",
                   connect) == 0  # fmt: skip
        target = tmp_path / "down" / "mission.waypoints"
        target.parent.mkdir()
        assert run("download", "--what", "fence,mission", "--connect", connect,
                   "-o", str(target)) == 0  # fmt: skip
    with (target.parent / "fence.waypoints").open() as fp:
        assert diff_items(read_fence_wpl(fp), fence_items, skip_seq0_position=False) == []
    assert target.is_file()


def test_upload_what_refuses_lists_the_file_does_not_hold(path_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    run("mission", str(path_file), "--vehicle", "px4-multicopter", "-o", str(out))
    with pytest.raises(CliError, match="no fence items"):
        run("upload", str(out / "mission.plan"), "--what", "fence", "--connect", "udp:x")
    with pytest.raises(CliError, match=r"fence\.waypoints"):
        run("upload", str(out / "mission.waypoints"), "--what", "fence",
            "--connect", "udpout:1.2.3.4:5")  # fmt: skip
    with pytest.raises(CliError, match="subset of mission, fence, rally"):
        run("upload", str(out / "mission.plan"), "--what", "geofence", "--connect", "x")


def test_a_fence_the_missions_own_legs_would_breach_is_refused() -> None:
    # A route along an arc of 200 m radius; a thin no-go band 1 to 4 m inside the arc.
    # The dense path clears it, but the straight legs (5 m tolerance) cut the corner.
    from mavlink import MissionOptions, build_missions
    from mavlink.errors import FenceRouteConflictError
    from mavlink.geometry import from_local_m
    from service.route_missions import FenceOptions, route_fence

    t = np.linspace(0.0, np.pi / 2, 300)
    arc = 200.0 * np.column_stack([np.cos(t), np.sin(t)])
    lon, lat = from_local_m(arc, 8.5, 47.39)
    s = np.linspace(0.05, np.pi / 2 - 0.05, 20)
    band_m = np.vstack([199.0 * np.column_stack([np.cos(s), np.sin(s)]),
                        196.0 * np.column_stack([np.cos(s[::-1]), np.sin(s[::-1])])])  # fmt: skip
    band = np.column_stack(from_local_m(band_m, 8.5, 47.39))
    missions = build_missions(lon, lat, np.full(len(lon), 480.0), profile="px4-rover",
                              options=MissionOptions(vertical_datum="EGM96 geoid"))  # fmt: skip
    with pytest.raises(FenceRouteConflictError, match="enters the exclusion polygon 1") as info:
        route_fence(FenceOptions(no_go_lonlat=(band,)), missions, lon, lat)
    assert info.value.code == "fence_blocks_route"
    # the same band pushed 10 m further in: clear of every leg, so the fence is written
    inner = np.column_stack(from_local_m(band_m * 0.95, 8.5, 47.39))
    fence, _ = route_fence(FenceOptions(no_go_lonlat=(inner,)), missions, lon, lat)
    assert len(fence.polygons) == 1


def test_mission_rebuilds_a_rovers_speeds_from_the_path_file() -> None:
    import numpy as np

    from service.cli.mission import path_speeds

    lon = np.array([-84.30, -84.29, -84.28])
    lat = np.array([36.60, 36.60, 36.60])
    elevation = np.array([300.0, 390.0, 390.0])  # a steep climb, then flat
    motion = {"top_speed_m_s": 2.0, "decay": 3.5, "a_later_field": 1.0}
    path = {"type": "Feature", "properties": {"role": "path", "motion": motion},
            "geometry": {"type": "LineString", "coordinates": []}}  # fmt: skip
    document = {"type": "FeatureCollection", "features": [None, path]}
    speeds = path_speeds(document, lon, lat, elevation)
    assert speeds is not None and speeds.shape == (2,)
    assert speeds[0] < 1.5 and speeds[1] == pytest.approx(2.0)
    del path["properties"]["motion"]  # an aircraft's plan, or an older file: one speed
    assert path_speeds(document, lon, lat, elevation) is None
