"""Our mission files through MAVSDK's own importers and pymavlink's ``mavwp`` loader.

MAVSDK's ``MissionRaw.import_qgroundcontrol_mission_from_string`` reads a QGroundControl
``.plan`` and ``import_mission_planner_mission_from_string`` a Mission Planner / QGC WPL
110 ``.waypoints`` file, as a MAVSDK-based ground station or companion computer would.
For every profile, including a rover whose mission changes speed and a split route, the
items MAVSDK reads are ours at MISSION_ITEM_INT precision.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavwp

from mavlink.geometry import from_local_m
from mavlink.messages import diff_items
from mavlink.mission import (
    PROFILES,
    Command,
    Frame,
    Mission,
    MissionItem,
    MissionOptions,
    build_mission,
    build_missions,
)
from mavlink.plan_file import write_plan
from mavlink.qgc_wpl import write_qgc_wpl
from tests.mavlink.mavsdk_peer import MavsdkVehicle, mavsdk

MissionRaw = pytest.importorskip("mavsdk.plugins.mission_raw").MissionRaw

MSL = MissionOptions(vertical_datum="EGM96 geoid")


@pytest.fixture(scope="module")
def importer() -> Iterator[Any]:
    """MAVSDK as a ground station, connected to MAVSDK as a vehicle (its importers need one)."""
    with MavsdkVehicle() as vehicle:
        config = mavsdk.Configuration.create_with_component_type(
            mavsdk.ComponentType.GROUND_STATION
        )
        gcs = mavsdk.Mavsdk(config)
        assert int(gcs.add_any_connection(f"udpout://127.0.0.1:{vehicle.port}")) == 0
        try:
            yield MissionRaw(gcs.first_autopilot(10.0))
        finally:
            gcs.destroy()


def _ours(item: Any) -> MissionItem:
    """A MAVSDK ``MissionItem`` (MISSION_ITEM_INT fields) as ours."""
    frame = int(item.frame)
    scale = 1e-7 if frame in (Frame.GLOBAL, Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL_TERRAIN_ALT,
                              Frame.GLOBAL_INT, Frame.GLOBAL_RELATIVE_ALT_INT,
                              Frame.GLOBAL_TERRAIN_ALT_INT) else 1.0  # fmt: skip
    return MissionItem(
        command=int(item.command), frame=frame, lat_deg=item.x * scale, lon_deg=item.y * scale,
        alt_m=float(item.z), param1=float(item.param1), param2=float(item.param2),
        param3=float(item.param3), param4=float(item.param4),
        autocontinue=bool(item.autocontinue),
    )  # fmt: skip


def _route(n: int = 400) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A 4 km winding route over a 120 m hill, with a rover's speeds (2 m/s, 0.8 on the climb)."""
    t = np.linspace(0.0, 1.0, n)
    xy = np.column_stack([4000.0 * t, 400.0 * np.sin(5.0 * t)])
    lon, lat = from_local_m(xy, -84.3, 36.6)  # west and north: negative longitudes
    ground = 300.0 + 120.0 * np.exp(-(((t - 0.5) / 0.15) ** 2))
    speeds = np.where(np.diff(ground) > 0.5, 0.8, 2.0)
    return lon, lat, ground, speeds


def _listed(mission: Mission) -> list[MissionItem]:
    """The items a .plan lists: all but ArduPilot's home item."""
    return list(mission.items[1:] if mission.profile.home_item else mission.items)


def _files(mission: Mission) -> tuple[str, str]:
    plan, wpl = io.StringIO(), io.StringIO()
    write_plan(plan, mission)
    write_qgc_wpl(wpl, mission.items)
    return plan.getvalue(), wpl.getvalue()


def _imported(importer: Any, mission: Mission) -> tuple[list[MissionItem], list[MissionItem]]:
    plan, wpl = _files(mission)
    from_plan = importer.import_qgroundcontrol_mission_from_string(plan)
    from_wpl = importer.import_mission_planner_mission_from_string(wpl)
    return [_ours(i) for i in from_plan.mission_items], [_ours(i) for i in from_wpl.mission_items]


@pytest.mark.parametrize("profile", list(PROFILES))
def test_mavsdk_reads_every_profiles_files_as_written(
    importer: Any, profile: str, tmp_path: Path
) -> None:
    lon, lat, ground, speeds = _route()
    mission = build_mission(lon, lat, ground, profile=profile, options=MSL,
                            segment_speed_m_s=speeds)  # fmt: skip
    items = list(mission.items)
    if PROFILES[profile].vehicle_class == "rover":  # the speed model is in the files
        assert mission.speed_changes >= 2
    from_plan, from_wpl = _imported(importer, mission)
    assert diff_items(items, from_wpl, skip_seq0_position=False) == []
    # a .plan holds ArduPilot's home as plannedHomePosition, not as an item (QGC puts it
    # back at seq 0 when it uploads); MAVSDK reads the items only
    assert diff_items(_listed(mission), from_plan, skip_seq0_position=False) == []
    # and pymavlink's loader, what MAVProxy's `wp load` runs, reads the .waypoints alike
    path = tmp_path / "mission.waypoints"
    path.write_text(_files(mission)[1])
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(path)) == len(items)
    for k, item in enumerate(items):
        wp = loader.wp(k)
        assert (wp.command, wp.param1, wp.param2) == (item.command, item.param1, item.param2)
        if item.is_positional:
            assert (wp.x, wp.y) == (pytest.approx(item.lat_deg, abs=1e-7),
                                    pytest.approx(item.lon_deg, abs=1e-7))  # fmt: skip
            assert wp.z == pytest.approx(item.alt_m, abs=1e-3)
    speeds_read = [i.param2 for i in from_plan if i.command == Command.DO_CHANGE_SPEED]
    assert speeds_read == [
        pytest.approx(i.param2) for i in items if i.command == Command.DO_CHANGE_SPEED
    ]
    assert all(math.isfinite(i.lat_deg) for i in from_plan)


@pytest.mark.parametrize("profile", ["ardupilot-rover", "px4-multicopter", "ardupilot-plane"])
def test_mavsdk_reads_each_part_of_a_split_route(importer: Any, profile: str) -> None:
    lon, lat, ground, speeds = _route(2001)
    options = MissionOptions(vertical_datum="EGM96 geoid", tolerance_m=0.5, capacity_items=40,
                             max_tolerance_m=0.5, turn_radius_m=0.0)  # fmt: skip
    parts = build_missions(lon, lat, ground, profile=profile, options=options,
                           segment_speed_m_s=speeds)  # fmt: skip
    assert len(parts) >= 2
    for part in parts:
        from_plan, from_wpl = _imported(importer, part)
        assert diff_items(list(part.items), from_wpl, skip_seq0_position=False) == []
        assert diff_items(_listed(part), from_plan, skip_seq0_position=False) == []
