"""QGroundControl ``.plan`` JSON: write to / read from a caller-given text stream.

Layout as QGroundControl writes it (dev guide "Plan File Format"): top level ``fileType``
"Plan", ``version`` 1, ``groundStation``, ``geoFence`` and ``rallyPoints`` (empty, version
2) and ``mission`` with ``version`` 2, ``firmwareType`` (MAV_AUTOPILOT), ``vehicleType``
(MAV_TYPE), ``cruiseSpeed``, ``hoverSpeed``, ``plannedHomePosition`` ``[lat, lon, alt AMSL]``
and ``items``. Only ``SimpleItem`` entries are written and read (``autoContinue``,
``command``, ``doJumpId``, ``frame``, ``params`` = param1..7, ``type``); NaN params are
``null``. QGC's editor-only keys (``Altitude``, ``AltitudeMode``, ``AMSLAltAboveTerrain``)
are left out: QGC then takes the altitude mode from the frame. Keys are sorted and indented
by 4 as QGC's JSON writer does.

The home position lives in ``plannedHomePosition``, not in ``items``: for ArduPilot
(firmwareType 3) the home item at seq 0 is taken out on writing and put back on reading.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TextIO

from mavlink.errors import DatumError, InvalidWaypointError, MissionFileError
from mavlink.messages import known_enum
from mavlink.mission import Command, Frame, Mission, MissionItem

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12


@dataclass(frozen=True, kw_only=True)
class PlanContents:
    """What a .plan file holds (mission part only).

    Attributes
    ----------
    items : tuple of MissionItem
        The SimpleItems, without the home position.
    firmware_type : int
        MAV_AUTOPILOT number.
    vehicle_type : int
        MAV_TYPE number.
    home_lat_deg, home_lon_deg, home_alt_m : float
        ``plannedHomePosition``; altitude AMSL, metres.
    cruise_speed_m_s, hover_speed_m_s : float
    """

    items: tuple[MissionItem, ...]
    firmware_type: int
    vehicle_type: int
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float
    cruise_speed_m_s: float
    hover_speed_m_s: float

    @property
    def upload_items(self) -> tuple[MissionItem, ...]:
        """Items in upload order: ArduPilot gets the home item back at seq 0."""
        if self.firmware_type != MAV_AUTOPILOT_ARDUPILOTMEGA:
            return self.items
        home = MissionItem(
            command=Command.NAV_WAYPOINT,
            frame=Frame.GLOBAL,
            lat_deg=self.home_lat_deg,
            lon_deg=self.home_lon_deg,
            alt_m=self.home_alt_m,
        )
        return (home, *self.items)


def _json_number(value: float) -> float | int | None:
    if math.isnan(value):
        return None
    if value.is_integer() and abs(value) < 2**53:
        return int(value)
    return value


def write_plan(fp: TextIO, mission: Mission) -> None:
    """Write `mission` as a QGroundControl .plan to `fp`.

    Raises
    ------
    DatumError
        If the home altitude above mean sea level is unknown (ellipsoidal heights without a
        geoid offset): ``plannedHomePosition`` carries an AMSL altitude.
    """
    profile = mission.profile
    items = mission.items
    if profile.home_item:
        home_alt_m = items[0].alt_m
        items = items[1:]
    elif mission.home_alt_amsl_m is None:
        raise DatumError(
            "the .plan home position needs an AMSL altitude; give an MSL datum or geoid_offset_m"
        )
    else:
        home_alt_m = mission.home_alt_amsl_m
    write_plan_items(
        fp,
        items,
        firmware_type=profile.mav_autopilot,
        vehicle_type=profile.mav_type,
        home_lat_deg=mission.home_lat_deg,
        home_lon_deg=mission.home_lon_deg,
        home_alt_m=home_alt_m,
        cruise_speed_m_s=profile.cruise_speed_m_s,
        hover_speed_m_s=profile.hover_speed_m_s,
    )


def write_plan_items(
    fp: TextIO,
    items: Sequence[MissionItem],
    *,
    firmware_type: int,
    vehicle_type: int,
    home_lat_deg: float,
    home_lon_deg: float,
    home_alt_m: float,
    cruise_speed_m_s: float,
    hover_speed_m_s: float,
) -> None:
    """Write SimpleItems and the planned home position as a .plan document.

    Parameters
    ----------
    fp : TextIO
        Open text stream; never opened or closed here.
    items : sequence of MissionItem
        Mission items without the home item.
    firmware_type, vehicle_type : int
        MAV_AUTOPILOT and MAV_TYPE numbers.
    home_lat_deg, home_lon_deg, home_alt_m : float
        Planned home; altitude AMSL, metres.
    cruise_speed_m_s, hover_speed_m_s : float
        QGC's default speeds for the plan, m/s.
    """
    document: dict[str, Any] = {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": _json_number(cruise_speed_m_s),
            "firmwareType": firmware_type,
            "hoverSpeed": _json_number(hover_speed_m_s),
            "items": [
                {
                    "autoContinue": item.autocontinue,
                    "command": int(item.command),
                    "doJumpId": jump_id,
                    "frame": int(item.frame),
                    "params": [_json_number(v) for v in item.wire_params],
                    "type": "SimpleItem",
                }
                for jump_id, item in enumerate(items, start=1)
            ],
            "plannedHomePosition": [
                _json_number(home_lat_deg),
                _json_number(home_lon_deg),
                _json_number(home_alt_m),
            ],
            "vehicleType": vehicle_type,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }
    fp.write(json.dumps(document, indent=4, sort_keys=True, allow_nan=False) + "\n")


def _number(value: Any, where: str) -> float:
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MissionFileError(f"{where}: expected a number, got {value!r}")
    return float(value)


def read_plan(fp: TextIO) -> PlanContents:
    """Read the mission part of a QGroundControl .plan from `fp`.

    Raises
    ------
    MissionFileError
        Not JSON, not a Plan, an unsupported mission version, or a ComplexItem (survey,
        structure scan, ...), which ridgevalley does not expand.
    """
    try:
        document = json.load(fp)
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"not JSON: {exc}") from None
    if not isinstance(document, dict) or document.get("fileType") != "Plan":
        raise MissionFileError('not a QGroundControl plan (fileType != "Plan")')
    mission = document.get("mission")
    if not isinstance(mission, dict) or mission.get("version") != 2:
        raise MissionFileError("unsupported plan: mission version must be 2")
    items: list[MissionItem] = []
    for index, raw in enumerate(mission.get("items", [])):
        where = f"mission item {index}"
        if not isinstance(raw, dict) or raw.get("type") != "SimpleItem":
            kind = raw.get("type") if isinstance(raw, dict) else type(raw).__name__
            raise MissionFileError(f"{where}: only SimpleItem is supported, got {kind!r}")
        params = raw.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise MissionFileError(f"{where}: params must be a list of 7 numbers")
        p = [_number(v, where) for v in params]
        try:
            items.append(
                MissionItem(
                    command=known_enum(Command, int(raw["command"])),
                    frame=known_enum(Frame, int(raw["frame"])),
                    param1=p[0],
                    param2=p[1],
                    param3=p[2],
                    param4=p[3],
                    lat_deg=p[4],
                    lon_deg=p[5],
                    alt_m=p[6],
                    autocontinue=bool(raw.get("autoContinue", True)),
                )
            )
        except (KeyError, TypeError, ValueError, InvalidWaypointError) as exc:
            raise MissionFileError(f"{where}: {exc}") from None
    home = mission.get("plannedHomePosition")
    if not isinstance(home, list) or len(home) != 3:
        raise MissionFileError("plannedHomePosition must be [lat, lon, alt]")
    try:
        return PlanContents(
            items=tuple(items),
            firmware_type=int(mission["firmwareType"]),
            vehicle_type=int(mission["vehicleType"]),
            home_lat_deg=_number(home[0], "plannedHomePosition"),
            home_lon_deg=_number(home[1], "plannedHomePosition"),
            home_alt_m=_number(home[2], "plannedHomePosition"),
            cruise_speed_m_s=_number(mission.get("cruiseSpeed"), "cruiseSpeed"),
            hover_speed_m_s=_number(mission.get("hoverSpeed"), "hoverSpeed"),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise MissionFileError(f"mission: {exc}") from None
