from __future__ import annotations

import math
from pathlib import Path

import pytest

from mavlink.mission import Command, Frame, MissionItem

DATA = Path(__file__).parent / "data"
NAN = math.nan


@pytest.fixture
def px4_items() -> list[MissionItem]:
    """The mission of data/px4_multicopter.*, written out by hand."""
    return [
        MissionItem(command=Command.NAV_TAKEOFF, frame=Frame.GLOBAL_RELATIVE_ALT,
                    lat_deg=47.3977419, lon_deg=8.5455938, alt_m=40.0, param4=NAN),
        MissionItem(command=Command.DO_CHANGE_SPEED, frame=Frame.MISSION,
                    param1=1.0, param2=5.0, param3=-1.0),
        MissionItem(command=Command.NAV_WAYPOINT, frame=Frame.GLOBAL_RELATIVE_ALT,
                    lat_deg=47.3985099, lon_deg=8.5451002, alt_m=40.5, param2=2.0, param4=NAN),
        MissionItem(command=Command.NAV_RETURN_TO_LAUNCH, frame=Frame.MISSION),
    ]  # fmt: skip


@pytest.fixture
def ardupilot_items() -> list[MissionItem]:
    """The mission of data/ardupilot_copter.waypoints."""
    return [
        MissionItem(command=Command.NAV_WAYPOINT, frame=Frame.GLOBAL,
                    lat_deg=47.3977419, lon_deg=8.5455938, alt_m=488.0),
        MissionItem(command=Command.NAV_TAKEOFF, frame=Frame.GLOBAL_RELATIVE_ALT,
                    lat_deg=47.3977419, lon_deg=8.5455938, alt_m=40.0),
        MissionItem(command=Command.DO_CHANGE_SPEED, frame=Frame.MISSION, param1=1.0, param2=5.0),
        MissionItem(command=Command.NAV_WAYPOINT, frame=Frame.GLOBAL_RELATIVE_ALT,
                    lat_deg=47.3985099, lon_deg=8.5451002, alt_m=40.5),
        MissionItem(command=Command.NAV_RETURN_TO_LAUNCH, frame=Frame.MISSION),
    ]  # fmt: skip


def same_items(a: list[MissionItem], b: list[MissionItem]) -> bool:
    """Field-by-field equality with NaN == NaN."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        for name in MissionItem.__dataclass_fields__:
            u, v = getattr(x, name), getattr(y, name)
            if isinstance(u, float) and math.isnan(u):
                if not (isinstance(v, float) and math.isnan(v)):
                    return False
            elif u != v:
                return False
    return True
