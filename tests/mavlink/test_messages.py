from __future__ import annotations

import dataclasses
import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from mavlink.messages import diff_items, from_message, to_messages
from mavlink.mission import Frame, MissionItem


def test_encoding_uses_dege7_and_targets(px4_items: list[MissionItem]) -> None:
    msgs = to_messages(px4_items, target_system=7, target_component=9)
    assert [m.seq for m in msgs] == [0, 1, 2, 3]
    assert (msgs[2].x, msgs[2].y) == (473985099, 85451002)
    assert (msgs[2].target_system, msgs[2].target_component) == (7, 9)
    assert msgs[2].mission_type == mav.MAV_MISSION_TYPE_MISSION
    assert msgs[1].frame == 2
    assert (msgs[1].x, msgs[1].y) == (0, 0)


def test_wire_round_trip(px4_items: list[MissionItem]) -> None:
    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    decoded = []
    for msg in to_messages(px4_items):
        (back,) = link.parse_buffer(msg.pack(link))
        decoded.append(from_message(back))
    assert diff_items(px4_items, decoded, skip_seq0_position=False) == []


def test_diff_compares_at_float32_and_dege7(px4_items: list[MissionItem]) -> None:
    wp = px4_items[2]
    same = dataclasses.replace(wp, alt_m=float(np.float32(wp.alt_m)) + 1e-9,
                               frame=Frame.GLOBAL_RELATIVE_ALT_INT)  # fmt: skip
    assert diff_items([wp], [same], skip_seq0_position=False) == []
    off = dataclasses.replace(wp, alt_m=wp.alt_m + 1e-4)
    assert diff_items([wp], [off], skip_seq0_position=False) == [
        "item 0: z 40.5 != 40.500099182128906"
    ]
    moved = dataclasses.replace(wp, lat_deg=wp.lat_deg + 1e-7)
    assert [
        d.split(":")[1].split()[0] for d in diff_items([wp], [moved], skip_seq0_position=False)
    ] == ["x"]
    amsl = dataclasses.replace(wp, frame=Frame.GLOBAL)
    assert "frame" in diff_items([wp], [amsl], skip_seq0_position=False)[0]
    yaw0 = dataclasses.replace(wp, param4=0.0)  # NaN vs 0 is a difference
    assert diff_items([wp], [yaw0], skip_seq0_position=False)
    assert math.isnan(wp.param4)


def test_diff_can_skip_the_vehicle_home(ardupilot_items: list[MissionItem]) -> None:
    theirs = [
        dataclasses.replace(ardupilot_items[0], lat_deg=10.0, alt_m=1.0),
        *ardupilot_items[1:],
    ]
    assert diff_items(ardupilot_items, theirs, skip_seq0_position=True) == []
    assert diff_items(ardupilot_items, theirs, skip_seq0_position=False)
    assert diff_items(ardupilot_items, theirs[:-1], skip_seq0_position=True) == [
        "item count 5 != 4"
    ]
