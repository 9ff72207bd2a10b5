"""MissionItem <-> MISSION_ITEM_INT via the pymavlink dialect module (never mavutil).

Also the comparison used to verify an upload: two items are the same when the vehicle
would store them identically, i.e. at the wire's precision (degE7 integers for positions,
float32 for params and altitude, NaN equal to NaN) with either spelling of a frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2  # the dialect itself: no mavutil globals

from mavlink.mission import Command, Frame, MissionItem, base_frame

_GLOBAL_FRAMES = frozenset(int(f) for f in Frame if f.is_global)


def _is_global(frame: int) -> bool:
    # Frames other than the ones listed (local frames) never appear in missions for the
    # autopilots we target; treat them as non-global so x/y travel unscaled.
    return frame in _GLOBAL_FRAMES


def encode_xy(item: MissionItem) -> tuple[int, int]:
    """Return MISSION_ITEM_INT ``(x, y)``: degE7 for global frames, else param5/6 as integers."""
    if _is_global(item.frame):
        return round(item.lat_deg * 1e7), round(item.lon_deg * 1e7)
    return round(item.lat_deg), round(item.lon_deg)


def to_message(
    item: MissionItem,
    seq: int,
    *,
    target_system: int,
    target_component: int,
    mission_type: int = mavlink2.MAV_MISSION_TYPE_MISSION,
) -> Any:
    """Encode one item as a MISSION_ITEM_INT message (``MAVLink_mission_item_int_message``).

    `mission_type` is MAV_MISSION_TYPE: 0 mission, 1 geofence, 2 rally points.
    """
    x, y = encode_xy(item)
    return mavlink2.MAVLink_mission_item_int_message(
        target_system=target_system,
        target_component=target_component,
        seq=seq,
        frame=int(item.frame),
        command=int(item.command),
        current=0,
        autocontinue=int(item.autocontinue),
        param1=item.param1,
        param2=item.param2,
        param3=item.param3,
        param4=item.param4,
        x=x,
        y=y,
        z=item.alt_m,
        mission_type=mission_type,
    )


def to_messages(
    items: Sequence[MissionItem], *, target_system: int = 1, target_component: int = 1
) -> list[Any]:
    """Encode items as MISSION_ITEM_INT in list order (seq = index).

    Parameters
    ----------
    items : sequence of MissionItem
        In upload order; for ArduPilot item 0 is the home position.
    target_system, target_component : int
        The autopilot's ids (from its HEARTBEAT).

    Returns
    -------
    list of pymavlink.dialects.v20.common.MAVLink_mission_item_int_message
    """
    return [
        to_message(item, seq, target_system=target_system, target_component=target_component)
        for seq, item in enumerate(items)
    ]


def known_enum(enum: type[Frame] | type[Command], value: int) -> int:
    """Return `value` as a member of `enum` when it is one, else the plain int."""
    try:
        return enum(value)
    except ValueError:
        return value


def from_message(msg: Any) -> MissionItem:
    """Decode a MISSION_ITEM_INT (or legacy float MISSION_ITEM) into a MissionItem.

    Raises
    ------
    InvalidWaypointError
        If a positional item carries a non-finite or out-of-range position.
    """
    frame = int(msg.frame)
    integer = msg.get_type() == "MISSION_ITEM_INT"
    if _is_global(frame):
        scale = 1e7 if integer else 1.0
        lat, lon = msg.x / scale, msg.y / scale
    else:
        lat, lon = float(msg.x), float(msg.y)
    return MissionItem(
        command=known_enum(Command, int(msg.command)),
        frame=known_enum(Frame, frame),
        lat_deg=float(lat),
        lon_deg=float(lon),
        alt_m=float(msg.z),
        param1=float(msg.param1),
        param2=float(msg.param2),
        param3=float(msg.param3),
        param4=float(msg.param4),
        autocontinue=bool(msg.autocontinue),
    )


def _f32(value: float) -> float:
    return float(np.float32(value))


def wire_key(item: MissionItem) -> tuple[Any, ...]:
    """Return what the vehicle stores of `item`, for equality tests at wire precision.

    Frames are compared by their non-``_INT`` spelling. For items without a position
    (RTL, DO_CHANGE_SPEED) the frame is not compared: ArduPilot reports 0 there whatever
    was sent, and the frame means nothing for them.
    """
    x, y = encode_xy(item)
    frame = base_frame(item.frame) if item.is_positional else None
    params = tuple(
        "nan" if math.isnan(p) else _f32(p)
        for p in (item.param1, item.param2, item.param3, item.param4, item.alt_m)
    )
    return (int(item.command), frame, x, y, *params, bool(item.autocontinue))


_FIELDS = ("command", "frame", "x", "y", "param1", "param2", "param3", "param4", "z", "autocont")


def diff_items(
    sent: Sequence[MissionItem], received: Sequence[MissionItem], *, skip_seq0_position: bool
) -> list[str]:
    """List the differences between two missions at wire precision (empty = identical).

    Parameters
    ----------
    sent, received : sequence of MissionItem
    skip_seq0_position : bool
        Ignore the position of item 0: ArduPilot reports its own home there (its command must
        still match).

    Returns
    -------
    list of str
        One line per difference, e.g. ``"item 4: z 120.0 != 121.0"``.
    """
    out: list[str] = []
    if len(sent) != len(received):
        out.append(f"item count {len(sent)} != {len(received)}")
    for seq, (a, b) in enumerate(zip(sent, received, strict=False)):
        ka, kb = wire_key(a), wire_key(b)
        for name, va, vb in zip(_FIELDS, ka, kb, strict=True):
            if seq == 0 and skip_seq0_position and name in ("frame", "x", "y", "z"):
                continue
            if va != vb:
                out.append(f"item {seq}: {name} {va} != {vb}")
    return out
