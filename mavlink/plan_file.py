"""QGroundControl ``.plan`` JSON: write to / read from a caller-given text stream.

Layout as QGroundControl writes it (dev guide "Plan File Format"): top level ``fileType``
"Plan", ``version`` 1, ``groundStation``, ``geoFence`` and ``rallyPoints`` (version 2) and
``mission`` with ``version`` 2, ``firmwareType`` (MAV_AUTOPILOT), ``vehicleType``
(MAV_TYPE), ``cruiseSpeed``, ``hoverSpeed``, ``plannedHomePosition`` ``[lat, lon, alt AMSL]``
and ``items``. Only ``SimpleItem`` entries are written and read (``autoContinue``,
``command``, ``doJumpId``, ``frame``, ``params`` = param1..7, ``type``); NaN params are
``null``. QGC's editor-only keys (``Altitude``, ``AltitudeMode``, ``AMSLAltAboveTerrain``)
are left out: QGC then takes the altitude mode from the frame. Keys are sorted and indented
by 4 as QGC's JSON writer does.

The home position lives in ``plannedHomePosition``, not in ``items``: for ArduPilot
(firmwareType 3) the home item at seq 0 is taken out on writing and put back on reading.

``geoFence`` holds ``polygons`` (``{"inclusion": bool, "polygon": [[lat, lon], ...],
"version": 1}``, an open ring, clockwise) and ``circles`` (``{"circle": {"center": [lat,
lon], "radius": m}, "inclusion": bool, "version": 1}``), as the dev guide documents them and
QGC's ``QGCFencePolygon`` / ``QGCFenceCircle`` write them. ``rallyPoints.points`` are
``[lat, lon, alt]`` with the altitude above home (QGC sends them as NAV_RALLY_POINT in frame
GLOBAL_RELATIVE_ALT).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

import numpy as np

from mavlink.errors import DatumError, InvalidWaypointError, MissionFileError
from mavlink.fence import Fence, FenceCircle, FencePolygon
from mavlink.messages import known_enum
from mavlink.mission import Command, Frame, Mission, MissionItem, base_frame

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
    fence : Fence
        The ``geoFence`` section (empty when the file has none).
    rally : tuple of MissionItem
        The ``rallyPoints`` as NAV_RALLY_POINT items (frame GLOBAL_RELATIVE_ALT).
    """

    items: tuple[MissionItem, ...]
    firmware_type: int
    vehicle_type: int
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float
    cruise_speed_m_s: float
    hover_speed_m_s: float
    fence: Fence = field(default_factory=Fence)
    rally: tuple[MissionItem, ...] = ()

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


def rally_item(lat_deg: float, lon_deg: float, alt_m: float) -> MissionItem:
    """Return a rally point as QGC sends it: NAV_RALLY_POINT, altitude above home (metres)."""
    return MissionItem(
        command=Command.NAV_RALLY_POINT, frame=Frame.GLOBAL_RELATIVE_ALT, lat_deg=lat_deg,
        lon_deg=lon_deg, alt_m=alt_m, autocontinue=False,
    )  # fmt: skip


def geofence_json(fence: Fence | None) -> dict[str, Any]:
    """Return the ``geoFence`` section of `fence` (empty lists for None)."""
    fence = fence or Fence()
    return {
        "circles": [
            {
                "circle": {
                    "center": [_json_number(c.lat_deg), _json_number(c.lon_deg)],
                    "radius": _json_number(c.radius_m),
                },
                "inclusion": c.inclusion,
                "version": 1,
            }
            for c in fence.circles
        ],
        "polygons": [
            {
                "inclusion": p.inclusion,
                "polygon": [
                    [_json_number(float(la)), _json_number(float(lo))]
                    for la, lo in zip(p.lat_deg, p.lon_deg, strict=True)
                ],
                "version": 1,
            }
            for p in fence.polygons
        ],
        "version": 2,
    }


def rally_json(rally: Sequence[MissionItem]) -> dict[str, Any]:
    """Return the ``rallyPoints`` section: ``[lat, lon, alt above home]`` per point."""
    for seq, item in enumerate(rally):
        if int(item.command) != Command.NAV_RALLY_POINT:
            raise InvalidWaypointError(f"rally item {seq}: command {item.command} is not 5100")
        if base_frame(item.frame) != Frame.GLOBAL_RELATIVE_ALT:
            raise InvalidWaypointError(
                f"rally item {seq}: a .plan keeps rally altitudes above home (frame 3)"
            )
    return {
        "points": [
            [_json_number(it.lat_deg), _json_number(it.lon_deg), _json_number(it.alt_m)]
            for it in rally
        ],
        "version": 2,
    }


def write_plan(
    fp: TextIO,
    mission: Mission,
    *,
    fence: Fence | None = None,
    rally: Sequence[MissionItem] = (),
) -> None:
    """Write `mission` (and its `fence` and `rally` points) as a QGroundControl .plan to `fp`.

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
        fence=fence,
        rally=rally,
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
    fence: Fence | None = None,
    rally: Sequence[MissionItem] = (),
) -> None:
    """Write SimpleItems, the planned home position, geofence and rally points as a .plan.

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
    fence : Fence, optional
        Written into ``geoFence``; None: an empty section.
    rally : sequence of MissionItem
        NAV_RALLY_POINT items in frame GLOBAL_RELATIVE_ALT, written into ``rallyPoints``.
    """
    document: dict[str, Any] = {
        "fileType": "Plan",
        "geoFence": geofence_json(fence),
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
        "rallyPoints": rally_json(rally),
        "version": 1,
    }
    fp.write(json.dumps(document, indent=4, sort_keys=True, allow_nan=False) + "\n")


def _number(value: Any, where: str) -> float:
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MissionFileError(f"{where}: expected a number, got {value!r}")
    return float(value)


def _latlon(value: Any, where: str) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) < 2:
        raise MissionFileError(f"{where}: expected [lat, lon]")
    lat, lon = _number(value[0], where), _number(value[1], where)
    if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
        raise MissionFileError(f"{where}: [{lat}, {lon}] is not a latitude, longitude")
    return lat, lon


def read_geofence(section: Any) -> Fence:
    """Parse a ``geoFence`` section (version 2) into a :class:`Fence`.

    Raises
    ------
    MissionFileError
        Another version, or polygons/circles that are not as documented.
    """
    if section is None:
        return Fence()
    if not isinstance(section, dict) or section.get("version") != 2:
        raise MissionFileError("unsupported plan: geoFence version must be 2")
    polygons: list[FencePolygon] = []
    for k, raw in enumerate(section.get("polygons") or []):
        where = f"geoFence polygon {k}"
        if not isinstance(raw, dict) or not isinstance(raw.get("polygon"), list):
            raise MissionFileError(f"{where}: expected an object with a polygon list")
        points = [_latlon(v, where) for v in raw["polygon"]]
        try:
            polygons.append(
                FencePolygon(
                    lat_deg=np.array([p[0] for p in points]),
                    lon_deg=np.array([p[1] for p in points]),
                    inclusion=bool(raw.get("inclusion", True)),
                )
            )
        except InvalidWaypointError as exc:
            raise MissionFileError(f"{where}: {exc}") from None
    circles: list[FenceCircle] = []
    for k, raw in enumerate(section.get("circles") or []):
        where = f"geoFence circle {k}"
        circle = raw.get("circle") if isinstance(raw, dict) else None
        if not isinstance(circle, dict):
            raise MissionFileError(f"{where}: expected an object with a circle")
        lat, lon = _latlon(circle.get("center"), where)
        try:
            circles.append(
                FenceCircle(
                    lat_deg=lat, lon_deg=lon, radius_m=_number(circle.get("radius"), where),
                    inclusion=bool(raw.get("inclusion", True)),
                )
            )  # fmt: skip
        except InvalidWaypointError as exc:
            raise MissionFileError(f"{where}: {exc}") from None
    return Fence(polygons=tuple(polygons), circles=tuple(circles))


def read_rally(section: Any) -> tuple[MissionItem, ...]:
    """Parse a ``rallyPoints`` section (version 2) into NAV_RALLY_POINT items."""
    if section is None:
        return ()
    if not isinstance(section, dict) or section.get("version") != 2:
        raise MissionFileError("unsupported plan: rallyPoints version must be 2")
    out = []
    for k, raw in enumerate(section.get("points") or []):
        where = f"rally point {k}"
        if not isinstance(raw, list) or len(raw) != 3:
            raise MissionFileError(f"{where}: expected [lat, lon, alt]")
        lat, lon = _latlon(raw, where)
        out.append(rally_item(lat, lon, _number(raw[2], where)))
    return tuple(out)


def read_plan(fp: TextIO) -> PlanContents:
    """Read a QGroundControl .plan from `fp`: the mission, its geofence and rally points.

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
            fence=read_geofence(document.get("geoFence")),
            rally=read_rally(document.get("rallyPoints")),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise MissionFileError(f"mission: {exc}") from None
