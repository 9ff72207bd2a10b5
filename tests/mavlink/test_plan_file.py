from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest

from mavlink.errors import DatumError, MissionFileError
from mavlink.mission import Command, MissionOptions, build_mission
from mavlink.plan_file import read_plan, write_plan, write_plan_items
from tests.mavlink.conftest import DATA, same_items


def test_writer_reproduces_golden_file(px4_items: list) -> None:
    out = io.StringIO()
    write_plan_items(out, px4_items, firmware_type=12, vehicle_type=2, home_lat_deg=47.3977419,
                     home_lon_deg=8.5455938, home_alt_m=488.0, cruise_speed_m_s=5.0,
                     hover_speed_m_s=5.0)  # fmt: skip
    assert out.getvalue() == (DATA / "px4_multicopter.plan").read_text(encoding="utf-8")


def test_reader_parses_golden_file(px4_items: list) -> None:
    with (DATA / "px4_multicopter.plan").open(encoding="utf-8") as fp:
        plan = read_plan(fp)
    assert same_items(list(plan.items), px4_items)
    assert math.isnan(plan.items[0].param4)  # null -> NaN
    assert (plan.firmware_type, plan.vehicle_type) == (12, 2)
    assert (plan.home_lat_deg, plan.home_lon_deg, plan.home_alt_m) == (47.3977419, 8.5455938, 488)
    assert plan.upload_items == plan.items  # PX4: no home item


def _path() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.linspace(0.0, 1.0, 200)
    return 8.5 + 0.01 * t, 47.39 + 0.004 * np.sin(4 * t), 480.0 + 30.0 * t


@pytest.mark.parametrize("profile", ["ardupilot-copter", "ardupilot-rover", "px4-fixedwing"])
def test_mission_round_trip_restores_upload_order(profile: str) -> None:
    mission = build_mission(*_path(), profile=profile,
                            options=MissionOptions(vertical_datum="EGM96 geoid"))  # fmt: skip
    out = io.StringIO()
    write_plan(out, mission)
    document = json.loads(out.getvalue())
    assert document["mission"]["firmwareType"] == mission.profile.mav_autopilot
    assert document["mission"]["vehicleType"] == mission.profile.mav_type
    plan = read_plan(io.StringIO(out.getvalue()))
    assert same_items(list(plan.upload_items), list(mission.items))
    if mission.profile.home_item:  # the home item lives in plannedHomePosition only
        assert len(document["mission"]["items"]) == len(mission.items) - 1
        assert plan.home_alt_m == mission.items[0].alt_m


def test_plan_needs_amsl_home() -> None:
    mission = build_mission(*_path(), profile="px4-multicopter",
                            options=MissionOptions(vertical_datum="WGS84 ellipsoid"))  # fmt: skip
    with pytest.raises(DatumError, match="AMSL"):
        write_plan(io.StringIO(), mission)


def test_reader_rejects_complex_items() -> None:
    document = json.loads((DATA / "px4_multicopter.plan").read_text(encoding="utf-8"))
    document["mission"]["items"].append({"type": "ComplexItem", "complexItemType": "survey"})
    with pytest.raises(MissionFileError, match="only SimpleItem"):
        read_plan(io.StringIO(json.dumps(document)))


@pytest.mark.parametrize(
    "text", ["{", '{"fileType": "Mission"}', '{"fileType": "Plan", "mission": {"version": 1}}']
)
def test_reader_rejects_non_plans(text: str) -> None:
    with pytest.raises(MissionFileError):
        read_plan(io.StringIO(text))


def test_commands_survive_as_enums() -> None:
    with (DATA / "px4_multicopter.plan").open(encoding="utf-8") as fp:
        plan = read_plan(fp)
    assert plan.items[-1].command is Command.NAV_RETURN_TO_LAUNCH
