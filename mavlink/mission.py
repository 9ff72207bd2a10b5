"""Vehicle profiles, mission items and :func:`build_mission` (dense path -> vehicle mission).

Numbers of frames and commands are those of MAVLink ``common.xml`` (checked against the
generated ``pymavlink.dialects.v20.common``: MAV_FRAME_GLOBAL = 0, MISSION = 2,
GLOBAL_RELATIVE_ALT = 3, GLOBAL_INT = 5, GLOBAL_RELATIVE_ALT_INT = 6, GLOBAL_TERRAIN_ALT = 10,
GLOBAL_TERRAIN_ALT_INT = 11; MAV_CMD_NAV_WAYPOINT = 16, NAV_RETURN_TO_LAUNCH = 20, NAV_LAND = 21,
NAV_TAKEOFF = 22, DO_CHANGE_SPEED = 178).

Autopilot conventions encoded in the profiles, and where they come from:

- ArduPilot keeps the home position in mission slot 0 and overwrites it with the vehicle's
  own home; PX4 has no home item (mavlink.io, "Mission Protocol", ArduPilot implementation
  notes).
- ArduPilot (``libraries/AP_Mission/AP_Mission.cpp``, ``mavlink_int_to_mission_cmd``) stores a
  NAV_WAYPOINT's param1 (hold, s) as a 16-bit integer on Copter/Rover and drops param2-4; on
  Plane it keeps param2 (acceptance radius) and param3 as 8-bit integers and drops param1.
  Altitudes are stored in integer centimetres, and read back with the non-``_INT`` frame
  spellings (0, 3, 10). Profiles therefore emit integer params, altitudes that survive the
  centimetre store, and frames 0/3/10, so a read-back compares equal.
- PX4 (``src/modules/mavlink/mavlink_mission.cpp``) accepts GLOBAL / GLOBAL_INT (AMSL) and
  GLOBAL_RELATIVE_ALT / _INT; it has no terrain frame. It keeps float params, so the profiles
  send NaN yaw (param4: "keep the current yaw mode", common.xml) and the spec's -1 "no
  change" throttle in DO_CHANGE_SPEED.
- ArduPilot's terrain frame (10) gives altitude above the vehicle's own terrain database,
  so its items carry the clearance itself.
"""

from __future__ import annotations

import itertools
import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from enum import IntEnum
from typing import Any, Literal, TypeAlias

import numpy as np
from numpy.typing import NDArray

from mavlink.errors import CapacityError, DatumError, InvalidWaypointError, UnknownProfileError
from mavlink.geometry import (
    douglas_peucker,
    from_local_m,
    sample_legs_m,
    segment_distance_m,
    segment_distances_m,
    to_local_m,
)
from mavlink.turns import TurnRadiusError, fillet_corners, largest_turn_radius_m, turn_radius_m

FloatArray: TypeAlias = NDArray[np.float64]
IndexArray: TypeAlias = NDArray[np.int64]

TerrainHeightFn: TypeAlias = Callable[[FloatArray, FloatArray], FloatArray]
"""``terrain_height_m(lon_deg, lat_deg) -> height_m``: (S,) float64 arrays in and out,
heights in the same vertical datum as the path's ``alt_m``. A pure function of the
positions: the builders ask it again for legs they checked before and keep its answers."""


class _RememberedTerrain:
    """`terrain_height_m` with a memory of its answers (one build's worth).

    The tolerance search and the part splitting build the same route many times, and
    most legs come back unchanged: on a 1201 x 1201 tile about 80 % of the calls (tens of
    thousands, mostly of 2 or 3 samples, where the call costs more than the samples)
    repeat an earlier one exactly. A call answers a query it has seen from memory, keyed
    by the query's bytes; :meth:`legs` keeps each leg's samples and the terrain under
    them, so the climb limit's passes (which re-check every leg after each insertion)
    sample and ask only for the legs that are new. The function is pure (see
    :data:`TerrainHeightFn`), and every sample's height is the same whichever call it
    came in, so the answers are exactly those of asking again.
    """

    def __init__(self, terrain_height_m: TerrainHeightFn) -> None:
        self._ask = terrain_height_m
        self._known: dict[bytes, FloatArray] = {}
        # per (spacing, lon0, lat0): the leg's two ends' bytes -> its samples
        self._legs: dict[tuple[float, float, float], dict[bytes, _LegSamples]] = {}

    def __call__(self, lon_deg: FloatArray, lat_deg: FloatArray) -> FloatArray:
        lon = np.ascontiguousarray(lon_deg, dtype=np.float64)
        lat = np.ascontiguousarray(lat_deg, dtype=np.float64)
        key = lon.tobytes() + b"|" + lat.tobytes()
        if key not in self._known:
            answer = np.array(self._ask(lon, lat), dtype=np.float64)  # a copy
            answer.flags.writeable = False
            self._known[key] = answer
        return self._known[key]

    def legs(
        self, ends_m: Sequence[tuple[FloatArray, FloatArray]], spacing_m: float,
        lon0: float, lat0: float,
    ) -> list[_LegSamples]:  # fmt: skip
        """Return each leg's samples (:func:`sample_legs_m`) and the terrain under them.

        `ends_m` holds each leg's ends in the local metres of ``(lon0, lat0)``. Legs not
        seen before are sampled and asked for in one call.
        """
        known = self._legs.setdefault((spacing_m, lon0, lat0), {})
        keys = [_leg_key(a, b) for a, b in ends_m]
        new = {key: ends for key, ends in zip(keys, ends_m, strict=True) if key not in known}
        if new:
            ends = list(new.values())
            points_m, fraction, counts = sample_legs_m(
                np.array([a for a, _ in ends]), np.array([b for _, b in ends]), spacing_m
            )
            s_lon, s_lat = from_local_m(points_m, lon0, lat0)
            terrain_m = np.array(self._ask(s_lon, s_lat), dtype=np.float64)
            if terrain_m.shape != s_lon.shape or not np.all(np.isfinite(terrain_m)):
                raise InvalidWaypointError("terrain_height_m returned a bad array for the legs")
            terrain_m.flags.writeable = False
            cuts = np.cumsum(counts)[:-1]
            for key, points, along, under in zip(
                new,
                np.split(points_m, cuts),
                np.split(fraction, cuts),
                np.split(terrain_m, cuts),
                strict=True,
            ):
                known[key] = _LegSamples(points, along, under)
        return [known[key] for key in keys]

    def leg(
        self, a_m: FloatArray, b_m: FloatArray, spacing_m: float, lon0: float, lat0: float
    ) -> _LegSamples:
        """One leg of :meth:`legs`: from memory without building lists when it is known."""
        known = self._legs.get((spacing_m, lon0, lat0))
        found = None if known is None else known.get(_leg_key(a_m, b_m))
        if found is not None:
            return found
        (leg,) = self.legs([(a_m, b_m)], spacing_m, lon0, lat0)
        return leg


def _leg_key(a_m: FloatArray, b_m: FloatArray) -> bytes:
    """Return a leg's memory key: its two ends' bytes, (2,) float64 each."""
    return a_m.tobytes() + b_m.tobytes()


@dataclass(frozen=True)
class _LegSamples:
    """Samples along one leg: positions (S, 2) local metres, fractions (S,), terrain (S,) m."""

    points_m: FloatArray
    fraction: FloatArray
    terrain_m: FloatArray


def _remembered(terrain_height_m: TerrainHeightFn | None) -> _RememberedTerrain | None:
    """`terrain_height_m` with a memory (:class:`_RememberedTerrain`; kept if it has one)."""
    if terrain_height_m is None or isinstance(terrain_height_m, _RememberedTerrain):
        return terrain_height_m
    return _RememberedTerrain(terrain_height_m)


Finish: TypeAlias = Literal["none", "rtl", "land"]


class Frame(IntEnum):
    """MAV_FRAME values used by missions (MAVLink common.xml)."""

    GLOBAL = 0
    MISSION = 2
    GLOBAL_RELATIVE_ALT = 3
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6
    GLOBAL_TERRAIN_ALT = 10
    GLOBAL_TERRAIN_ALT_INT = 11

    @property
    def base(self) -> Frame:
        """The non-``_INT`` spelling of this frame (same meaning, as ArduPilot reports it)."""
        return _FRAME_BASE.get(self, self)

    @property
    def is_global(self) -> bool:
        """True if x/y are latitude/longitude."""
        return self is not Frame.MISSION


_FRAME_BASE = {
    Frame.GLOBAL_INT: Frame.GLOBAL,
    Frame.GLOBAL_RELATIVE_ALT_INT: Frame.GLOBAL_RELATIVE_ALT,
    Frame.GLOBAL_TERRAIN_ALT_INT: Frame.GLOBAL_TERRAIN_ALT,
}


class Command(IntEnum):
    """MAV_CMD values ridgevalley emits (MAVLink common.xml)."""

    NAV_WAYPOINT = 16
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_CHANGE_SPEED = 178
    # geofence and rally items (mission_type FENCE / RALLY)
    NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
    NAV_FENCE_POLYGON_VERTEX_EXCLUSION = 5002
    NAV_FENCE_CIRCLE_INCLUSION = 5003
    NAV_FENCE_CIRCLE_EXCLUSION = 5004
    NAV_RALLY_POINT = 5100


#: Commands whose x/y/z are a position (the others use frame MISSION and free params).
POSITIONAL_COMMANDS = frozenset({Command.NAV_WAYPOINT, Command.NAV_TAKEOFF, Command.NAV_LAND})


def base_frame(frame: int) -> int:
    """Map a frame number to its non-``_INT`` spelling; unknown numbers pass through."""
    try:
        return int(Frame(frame).base)
    except ValueError:
        return frame


@dataclass(frozen=True, kw_only=True)
class MissionItem:
    """One mission item, as MISSION_ITEM_INT carries it.

    Attributes
    ----------
    command : int
        MAV_CMD number (a :class:`Command` for the ones ridgevalley emits).
    frame : int
        MAV_FRAME number (a :class:`Frame`).
    lat_deg, lon_deg : float
        WGS84 latitude and longitude, degrees, for global frames (sent as degE7 integers).
        For frame MISSION they hold param5/param6 unscaled.
    alt_m : float
        Altitude in metres in the item's frame (AMSL, above home, or above terrain); param7.
    param1, param2, param3, param4 : float
        Command parameters (see the MAV_CMD definition); NaN means "default".
    autocontinue : bool
        Continue to the next item when this one completes.
    """

    command: int
    frame: int
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_m: float = 0.0
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    autocontinue: bool = True

    def __post_init__(self) -> None:
        if not 0 <= self.command <= 0xFFFF:
            raise InvalidWaypointError(f"command {self.command} is outside 0..65535")
        if not 0 <= self.frame <= 0xFF:
            raise InvalidWaypointError(f"frame {self.frame} is outside 0..255")
        if self.is_positional:
            if not (math.isfinite(self.lat_deg) and math.isfinite(self.lon_deg)):
                raise InvalidWaypointError(
                    f"position ({self.lat_deg}, {self.lon_deg}) is not finite"
                )
            if not math.isfinite(self.alt_m):
                raise InvalidWaypointError(f"altitude {self.alt_m} is not finite")
            if not (-90.0 <= self.lat_deg <= 90.0 and -180.0 <= self.lon_deg <= 180.0):
                raise InvalidWaypointError(
                    f"position ({self.lat_deg}, {self.lon_deg}) is outside the valid range"
                )

    @property
    def wire_params(self) -> tuple[float, float, float, float, float, float, float]:
        """The seven MAVLink parameters in wire and file order: param1-4, x (lat), y (lon), z."""
        return (
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.lat_deg,
            self.lon_deg,
            self.alt_m,
        )

    @property
    def is_positional(self) -> bool:
        """True if this item's x/y/z are a position (positional command in a global frame)."""
        return self.command in POSITIONAL_COMMANDS and self.frame != Frame.MISSION

    @property
    def hold_s(self) -> float:
        """Hold time at a NAV_WAYPOINT, seconds (param1)."""
        return self.param1

    @property
    def acceptance_radius_m(self) -> float:
        """Acceptance radius of a NAV_WAYPOINT, metres (param2; 0 = the vehicle's default)."""
        return self.param2

    @property
    def speed_m_s(self) -> float:
        """Target speed of a DO_CHANGE_SPEED, metres per second (param2)."""
        return self.param2


#: Names of the vehicle classes ("rover" drives, the others fly).
VehicleClass: TypeAlias = Literal["rover", "copter", "plane"]


@dataclass(frozen=True, kw_only=True)
class VehicleProfile:
    """What one autopilot + vehicle type accepts and how ridgevalley writes missions for it.

    Attributes
    ----------
    name : str
        Short CLI name, e.g. ``"ardupilot-copter"``.
    autopilot : {"ardupilot", "px4"}
    vehicle_class : {"rover", "copter", "plane"}
    mav_autopilot : int
        MAV_AUTOPILOT (3 = ArduPilot, 12 = PX4); the .plan ``firmwareType``.
    mav_type : int
        MAV_TYPE (10 = ground rover, 2 = quadrotor, 1 = fixed wing); the .plan ``vehicleType``.
    home_item : bool
        The mission starts with a home item at seq 0 (ArduPilot).
    frames : tuple of Frame
        Altitude frames accepted, in their non-``_INT`` spelling.
    default_frame : Frame
        Frame used when the options name none.
    finishes : tuple of str
        Allowed end-of-mission actions ("none", "rtl", "land").
    default_finish : str
    capacity_items : int
        Mission items the vehicle stores (ArduPilot ~700 on common boards, PX4 500 by default).
    acceptance_radius_m : float
        Waypoint acceptance radius written per item where the autopilot keeps it, metres.
    per_item_acceptance_radius : bool
        Whether NAV_WAYPOINT param2 is stored (PX4, ArduPlane) or dropped (ArduCopter/Rover,
        which use WPNAV_RADIUS / WP_RADIUS instead).
    hold_supported : bool
        Whether NAV_WAYPOINT param1 (hold) is kept.
    cruise_speed_m_s, hover_speed_m_s : float
        Default mission speed (DO_CHANGE_SPEED) and the .plan cruise/hover speeds, m/s.
    speed_type : int
        DO_CHANGE_SPEED param1: 0 airspeed, 1 ground speed.
    takeoff_pitch_deg : float
        NAV_TAKEOFF param1 (minimum pitch, fixed wing), degrees.
    default_clearance_m : float
        Height above the terrain flown by aircraft when the options give none, metres.
    ardupilot_storage : bool
        Quantise values as ArduPilot stores them (integer params, centimetre altitudes).
    max_climb_deg, max_descent_deg : float
        Steepest climb and descent flown between waypoints (aircraft), degrees: the
        autopilot's default climb and sink rates at the cruise speed (ArduCopter
        WPNAV_SPEED_UP 2.5 / WPNAV_SPEED_DN 1.5 m/s, PX4 MPC_Z_V_AUTO_UP 3 /
        MPC_Z_V_AUTO_DN 1.5 m/s, ArduPlane TECS_CLMB_MAX / TECS_SINK_MAX and PX4
        FW_T_CLMB_MAX / FW_T_SINK_MAX 5 m/s); 90 for ground vehicles.
    description : str
        One line for ``--help``.
    fence_max_items : int
        Geofence items (polygon vertices + circles) the autopilot accepts in one upload.
        ArduPilot: ``AC_PolyFence_loader::max_items()`` = min(255, fence storage bytes / 8)
        with the 16 KB (Pixhawk-class) ``StorageManager`` layouts: 70 for Copter, 84 for
        Plane and Rover. PX4: ``DM_KEY_FENCE_POINTS_MAX`` = 64 (``GEOFENCE_MAX_VERTICES``).
    fence_storage_bytes : int or None
        ArduPilot's fence storage area, bytes (560 Copter, 672 Plane/Rover); the upload is
        refused when ``AC_PolyFence_loader::fence_storage_space_required`` exceeds it.
        None where only the item count limits (PX4 dataman keeps one record per item).
    fence_max_vertices : int
        Vertices of one polygon: ArduPilot keeps the count (param1) in a uint8 (255).
    fence_polygons, fence_circles : bool
        Whether the autopilot takes polygon (``NAV_FENCE_POLYGON_VERTEX_*``) and circle
        (``NAV_FENCE_CIRCLE_*``) fence items; both do (ArduPilot 4.0+, PX4 1.9+).
    max_bank_deg : float
        Bank limit of a fixed wing's turns, degrees (ArduPlane ``ROLL_LIMIT_DEG`` 45,
        PX4 ``FW_R_LIM`` 50); 0 where the vehicle turns on the spot.
    """

    name: str
    autopilot: Literal["ardupilot", "px4"]
    vehicle_class: VehicleClass
    mav_autopilot: int
    mav_type: int
    home_item: bool
    frames: tuple[Frame, ...]
    default_frame: Frame
    finishes: tuple[Finish, ...]
    default_finish: Finish
    capacity_items: int
    acceptance_radius_m: float
    per_item_acceptance_radius: bool
    hold_supported: bool
    cruise_speed_m_s: float
    hover_speed_m_s: float
    speed_type: int
    takeoff_pitch_deg: float
    default_clearance_m: float
    ardupilot_storage: bool
    description: str
    max_climb_deg: float = 90.0
    max_descent_deg: float = 90.0
    fence_max_items: int = 64
    fence_storage_bytes: int | None = None
    fence_max_vertices: int = 255
    fence_polygons: bool = True
    fence_circles: bool = True
    max_bank_deg: float = 0.0

    @property
    def turn_radius_m(self) -> float:
        """Radius of a level turn at the cruise speed and bank limit, metres (0: none).

        ``v^2 / (g tan(bank))`` in still air: 22.9 m for ArduPlane's 15 m/s and 45 degrees,
        19.2 m for PX4's 15 m/s and 50. Wind widens the turn over the ground; give a
        larger radius (``MissionOptions.turn_radius_m``) to keep a margin for it.
        """
        if self.vehicle_class != "plane" or not self.max_bank_deg > 0:
            return 0.0
        return turn_radius_m(self.cruise_speed_m_s, self.max_bank_deg)

    @property
    def is_aircraft(self) -> bool:
        """True for copters and planes (they take off and fly at a clearance)."""
        return self.vehicle_class != "rover"

    @property
    def yaw_param_deg(self) -> float:
        """param4 of positional items: NaN (keep yaw mode) where stored, else 0."""
        return 0.0 if self.ardupilot_storage else math.nan

    @property
    def throttle_param(self) -> float:
        """DO_CHANGE_SPEED param3: -1 "no change" (spec) for PX4; 0 for ArduPilot's int8 store."""
        return 0.0 if self.ardupilot_storage else -1.0


_AP_FRAMES = (Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL, Frame.GLOBAL_TERRAIN_ALT)
_PX4_FRAMES = (Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL)

PROFILES: dict[str, VehicleProfile] = {
    p.name: p
    for p in (
        VehicleProfile(
            name="ardupilot-rover", autopilot="ardupilot", vehicle_class="rover",
            mav_autopilot=3, mav_type=10, home_item=True,
            frames=(Frame.GLOBAL, Frame.GLOBAL_RELATIVE_ALT), default_frame=Frame.GLOBAL,
            finishes=("none", "rtl"), default_finish="none", capacity_items=700,
            acceptance_radius_m=2.0, per_item_acceptance_radius=False, hold_supported=True,
            cruise_speed_m_s=2.0, hover_speed_m_s=2.0, speed_type=1, takeoff_pitch_deg=0.0,
            default_clearance_m=0.0, ardupilot_storage=True,
            fence_max_items=84, fence_storage_bytes=672,
            description="ArduPilot Rover: ground vehicle, home at seq 0, AMSL terrain heights",
        ),
        VehicleProfile(
            name="ardupilot-copter", autopilot="ardupilot", vehicle_class="copter",
            mav_autopilot=3, mav_type=2, home_item=True,
            frames=_AP_FRAMES, default_frame=Frame.GLOBAL_RELATIVE_ALT,
            finishes=("rtl", "land", "none"), default_finish="rtl", capacity_items=700,
            acceptance_radius_m=2.0, per_item_acceptance_radius=False, hold_supported=True,
            cruise_speed_m_s=5.0, hover_speed_m_s=5.0, speed_type=1, takeoff_pitch_deg=0.0,
            default_clearance_m=40.0, ardupilot_storage=True,
            max_climb_deg=26.6, max_descent_deg=16.7,  # 2.5 / 1.5 m/s at 5 m/s
            fence_max_items=70, fence_storage_bytes=560,
            description="ArduCopter: takeoff, clearance AGL (relative/AMSL/terrain frame), RTL",
        ),
        VehicleProfile(
            name="ardupilot-plane", autopilot="ardupilot", vehicle_class="plane",
            mav_autopilot=3, mav_type=1, home_item=True,
            frames=_AP_FRAMES, default_frame=Frame.GLOBAL_RELATIVE_ALT,
            # NAV_LAND on a plane needs a planned approach, which ridgevalley does not make.
            finishes=("rtl", "none"), default_finish="rtl", capacity_items=700,
            acceptance_radius_m=30.0, per_item_acceptance_radius=True, hold_supported=False,
            cruise_speed_m_s=15.0, hover_speed_m_s=15.0, speed_type=0, takeoff_pitch_deg=15.0,
            default_clearance_m=80.0, ardupilot_storage=True,
            max_climb_deg=18.4, max_descent_deg=18.4,  # 5 / 5 m/s at 15 m/s
            fence_max_items=84, fence_storage_bytes=672, max_bank_deg=45.0,
            description="ArduPlane: takeoff (15 deg pitch), clearance AGL, RTL",
        ),
        VehicleProfile(
            name="px4-rover", autopilot="px4", vehicle_class="rover",
            mav_autopilot=12, mav_type=10, home_item=False,
            frames=(Frame.GLOBAL, Frame.GLOBAL_RELATIVE_ALT), default_frame=Frame.GLOBAL,
            finishes=("none", "rtl"), default_finish="none", capacity_items=500,
            acceptance_radius_m=2.0, per_item_acceptance_radius=True, hold_supported=True,
            cruise_speed_m_s=2.0, hover_speed_m_s=2.0, speed_type=1, takeoff_pitch_deg=0.0,
            default_clearance_m=0.0, ardupilot_storage=False,
            description="PX4 rover: ground vehicle, no home item, AMSL terrain heights",
        ),
        VehicleProfile(
            name="px4-multicopter", autopilot="px4", vehicle_class="copter",
            mav_autopilot=12, mav_type=2, home_item=False,
            frames=_PX4_FRAMES, default_frame=Frame.GLOBAL_RELATIVE_ALT,
            finishes=("rtl", "land", "none"), default_finish="rtl", capacity_items=500,
            acceptance_radius_m=2.0, per_item_acceptance_radius=True, hold_supported=True,
            cruise_speed_m_s=5.0, hover_speed_m_s=5.0, speed_type=1, takeoff_pitch_deg=0.0,
            default_clearance_m=40.0, ardupilot_storage=False,
            max_climb_deg=31.0, max_descent_deg=16.7,  # 3 / 1.5 m/s at 5 m/s
            description="PX4 multicopter: takeoff, clearance AGL (relative/AMSL), RTL",
        ),
        VehicleProfile(
            name="px4-fixedwing", autopilot="px4", vehicle_class="plane",
            mav_autopilot=12, mav_type=1, home_item=False,
            frames=_PX4_FRAMES, default_frame=Frame.GLOBAL_RELATIVE_ALT,
            finishes=("rtl", "none"), default_finish="rtl", capacity_items=500,
            acceptance_radius_m=30.0, per_item_acceptance_radius=True, hold_supported=False,
            cruise_speed_m_s=15.0, hover_speed_m_s=15.0, speed_type=0, takeoff_pitch_deg=15.0,
            default_clearance_m=80.0, ardupilot_storage=False,
            max_climb_deg=18.4, max_descent_deg=18.4,  # 5 / 5 m/s at 15 m/s
            max_bank_deg=50.0,
            description="PX4 fixed-wing: takeoff (15 deg pitch), clearance AGL, RTL",
        ),
    )
}  # fmt: skip


def get_profile(name: str) -> VehicleProfile:
    """Return the profile called `name`.

    Raises
    ------
    UnknownProfileError
        If no profile has that name; the message lists the valid ones.
    """
    try:
        return PROFILES[name]
    except KeyError:
        raise UnknownProfileError(
            f"unknown vehicle profile {name!r}; choose one of {', '.join(PROFILES)}"
        ) from None


# --- vertical datums -----------------------------------------------------------------

_MSL_WORDS = ("geoid", "egm96", "egm2008", "egm08", "msl", "amsl", "sea level", "navd88")
_ELLIPSOID_WORDS = ("ellipsoid", "wgs84", "wgs 84", "hae")


ASSUMED_DATUM = "mean sea level (assumed: the terrain does not say; state --vertical-datum)"
"""What a path's heights of unknown datum are taken to be: nearly every DEM holds
orthometric (mean-sea-level) heights, and the mission's datum then says it assumed so."""


def mission_datum(vertical_datum: str, stated: str | None = None) -> str:
    """Return the datum to build a mission for: `stated`, else `vertical_datum`.

    ``"unknown"`` is taken as :data:`ASSUMED_DATUM`: one rule for the CLI, the API and
    re-planning.
    """
    if stated:
        return stated
    return ASSUMED_DATUM if vertical_datum.strip().lower() == "unknown" else vertical_datum


def datum_kind(vertical_datum: str) -> Literal["msl", "ellipsoid"]:
    """Classify a vertical datum name as mean-sea-level (geoid) or ellipsoidal.

    Parameters
    ----------
    vertical_datum : str
        E.g. ``"EGM96 geoid"``, ``"EGM2008"``, ``"MSL"``, ``"WGS84 ellipsoid"``.

    Raises
    ------
    DatumError
        If the name says neither.
    """
    lowered = vertical_datum.strip().lower()
    if any(word in lowered for word in _MSL_WORDS):
        return "msl"
    if any(word in lowered for word in _ELLIPSOID_WORDS):
        return "ellipsoid"
    raise DatumError(
        f"unknown vertical datum {vertical_datum!r}; name a geoid/MSL datum (e.g. 'EGM96 geoid')"
        " or the WGS84 ellipsoid"
    )


def amsl_offset_m(vertical_datum: str, geoid_offset_m: float | None) -> float | None:
    """Metres to subtract from heights in `vertical_datum` to get heights above mean sea level.

    Parameters
    ----------
    vertical_datum : str
        Datum of the input heights.
    geoid_offset_m : float or None
        Geoid undulation N (geoid height above the WGS84 ellipsoid) over the mission area,
        metres; only meaningful for ellipsoidal heights (``H_msl = h_ellipsoid - N``).

    Returns
    -------
    float or None
        0 for an MSL datum, N for ellipsoidal heights with a given N, None when AMSL heights
        cannot be formed.
    """
    kind = datum_kind(vertical_datum)
    if kind == "msl":
        if geoid_offset_m is not None:
            raise DatumError("geoid_offset_m applies only to ellipsoidal heights")
        return 0.0
    return geoid_offset_m


# --- options and result ---------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class MissionOptions:
    """How to turn a path into a mission. Defaults carry units in their names.

    Attributes
    ----------
    vertical_datum : str
        Datum of the path's ``alt_m`` and of the terrain callback, e.g. ``"EGM96 geoid"``.
    clearance_m : float or None
        Aircraft height above the terrain (AGL), metres; None = the profile's default.
    frame : Frame or None
        Altitude frame (either spelling); None = the profile's default.
    tolerance_m : float
        Largest cross-track distance of the dense path from the straight legs, metres.
    speed_m_s : float or None
        Mission speed written as DO_CHANGE_SPEED; None = the profile's cruise speed, 0 = none.
    finish : {"none", "rtl", "land"} or None
        End-of-mission action; None = the profile's default.
    hold_s : float
        Hold time at every waypoint, seconds (rounded to whole seconds for ArduPilot).
    capacity_items : int or None
        Override of the vehicle's item capacity.
    geoid_offset_m : float or None
        Geoid undulation N for ellipsoidal input heights (needed for AMSL frames and the
        ArduPilot home item), metres.
    leg_sample_spacing_m : float
        Spacing of the terrain samples used to check each leg, metres.
    max_tolerance_m : float
        How far `tolerance_m` may be raised, metres, when the mission would not fit the
        vehicle otherwise (searched, smallest that fits); at most `tolerance_m` disables.
    max_climb_deg, max_descent_deg : float or None
        Steepest climb and descent of an aircraft between waypoints, degrees; None = the
        profile's. Not enforced in the terrain frame (the autopilot follows the terrain).
    turn_radius_m : float or None
        A fixed wing's turn radius, metres; None = the profile's
        (:attr:`VehicleProfile.turn_radius_m`), 0 = no turn check. Corners are filleted
        so every turn is flyable at it (:func:`mavlink.turns.fillet_corners`).
    """

    vertical_datum: str
    clearance_m: float | None = None
    frame: Frame | None = None
    tolerance_m: float = 5.0
    speed_m_s: float | None = None
    finish: Finish | None = None
    hold_s: float = 0.0
    capacity_items: int | None = None
    geoid_offset_m: float | None = None
    leg_sample_spacing_m: float = 10.0
    max_tolerance_m: float = 25.0
    max_climb_deg: float | None = None
    max_descent_deg: float | None = None
    turn_radius_m: float | None = None


@dataclass(frozen=True, kw_only=True)
class Mission:
    """A vehicle-ready mission and what was decided to build it.

    Attributes
    ----------
    items : tuple of MissionItem
        In upload order (seq = index); the ArduPilot home item is items[0].
    profile : VehicleProfile
    home_lat_deg, home_lon_deg : float
        Planned home (launch) position: the first path point, degE7-quantised.
    home_alt_amsl_m : float or None
        Ground height at home above mean sea level, metres (None if the datum gives none).
    home_ground_m : float
        Ground height at home in `vertical_datum`, metres.
    vertical_datum : str
    frame : Frame
        Altitude frame of the positional items.
    waypoint_count : int
        NAV_WAYPOINT items (home excluded).
    max_cross_track_m : float
        Largest distance of a dense path point from the flown legs, metres.
    clearance_waypoints_added : int
        Waypoints inserted to keep every leg above terrain + clearance.
    legs_raised : int
        Short legs whose end altitudes were raised instead.
    min_agl_m, mean_agl_m : float or None
        Lowest and mean height of the flown legs above the terrain samples, metres
        (aircraft, relative and AMSL frames; None otherwise).
    steepest_climb_deg, steepest_descent_deg : float or None
        Of the flown legs, degrees (same cases).
    end_altitudes_m : tuple of float or None
        Altitude of the first and last waypoint in `vertical_datum`, metres (aircraft);
        consecutive parts of a split route meet at one altitude.
    turn_radius_m : float or None
        The turn radius the waypoints were placed for (fixed wings), metres.
    tightest_turn_radius_m : float or None
        The largest radius at which every turn of the flown waypoints fits
        (:func:`mavlink.turns.largest_turn_radius_m`; aircraft), metres; at least
        `turn_radius_m`. ``inf`` for a straight route.
    turns_filleted : int
        Corners replaced by a polygon flyable at `turn_radius_m`.
    speed_changes : int
        DO_CHANGE_SPEED items after the first, where a ground vehicle's modelled speed
        changes by more than :data:`SPEED_STEP` between legs.
    """

    items: tuple[MissionItem, ...]
    profile: VehicleProfile
    home_lat_deg: float
    home_lon_deg: float
    home_alt_amsl_m: float | None
    home_ground_m: float
    vertical_datum: str
    frame: Frame
    waypoint_count: int
    max_cross_track_m: float
    clearance_waypoints_added: int = 0
    legs_raised: int = 0
    notes: tuple[str, ...] = field(default=())
    min_agl_m: float | None = None
    mean_agl_m: float | None = None
    steepest_climb_deg: float | None = None
    steepest_descent_deg: float | None = None
    end_altitudes_m: tuple[float, float] | None = None
    turn_radius_m: float | None = None
    tightest_turn_radius_m: float | None = None
    turns_filleted: int = 0
    speed_changes: int = 0


SPEED_STEP = 0.25
"""A rover's mission changes speed where a leg's modelled speed differs from the one
commanded by more than this share (smaller changes are not worth an item each)."""


# --- quantisation ------------------------------------------------------------------------


def quantise_deg(value_deg: float, *, limit_deg: float) -> float:
    """Round to the degE7 grid of MISSION_ITEM_INT, never to exactly 0.

    A coordinate of exactly 0 reads as "unset / current position" to several autopilots, so
    a value that rounds to 0 is moved one step (1e-7 deg, about 1.1 cm) towards positive.

    Parameters
    ----------
    value_deg : float
        Latitude or longitude, degrees.
    limit_deg : float
        90 for latitude, 180 for longitude.

    Returns
    -------
    float
        ``n / 1e7`` for an integer ``n != 0`` with ``|n| <= limit_deg * 1e7``.
    """
    steps = round(value_deg * 1e7)
    limit = round(limit_deg * 1e7)
    steps = max(-limit, min(limit, steps))
    if steps == 0:
        steps = 1
    return steps / 1e7


def ardupilot_alt_m(alt_m: float, *, at_least: bool = False) -> float:
    """Nearest altitude that survives ArduPilot's integer-centimetre store unchanged.

    ``at_least``: the lowest such altitude not below `alt_m` instead of the nearest.

    AP_Mission keeps ``int(packet.z * 100.0f)`` (truncation, float32 maths) and reports
    ``alt_cm * 0.01f``. Some centimetre values do not come back as themselves (their float32
    times 100 truncates to the centimetre below), so the nearest centimetre whose reported
    value is a fixed point of the store is chosen (within 10 cm of `alt_m`; 5.3 cm
    seen at 2403.37 m).
    """
    f32 = np.float32

    def reported(cm: NDArray[np.int64]) -> NDArray[np.float32]:
        return cm.astype(f32) * f32(0.01)  # float32 maths, elementwise as the autopilot's

    centre = round(alt_m * 100.0)
    candidates = reported(np.arange(centre - 8, centre + 9, dtype=np.int64))
    # the store: float32 times 100, truncated toward zero to whole centimetres
    stored = reported((candidates * f32(100.0)).astype(np.int64))
    fixed = candidates[stored == candidates].astype(np.float64)
    if at_least:
        return float(fixed[fixed >= alt_m].min())
    return float(fixed[np.argmin(np.abs(fixed - alt_m))])  # the first of equals, as min()


def float32_at_least(value: float) -> float:
    """Return the smallest float32 value that is not below `value`."""
    f = np.float32(value)
    if float(f) < value:
        f = np.nextafter(f, np.float32(np.inf))
    return float(f)


# --- the builder --------------------------------------------------------------------------


@dataclass
class _Waypoint:
    xy_m: FloatArray  # (2,) local east/north metres
    ground_m: float  # terrain height under the waypoint, input datum
    target_m: float  # altitude flown, input datum (aircraft: at least ground + clearance)
    path_index: float  # position along the dense path (fractional for inserted points)
    inserted: bool = False  # added to keep the clearance or follow the climb profile
    on_path: bool = True  # xy_m is exactly the dense path point path_index


def _check_path(lon_deg: FloatArray, lat_deg: FloatArray, alt_m: FloatArray) -> None:
    if lon_deg.ndim != 1 or lon_deg.shape != lat_deg.shape or lat_deg.shape != alt_m.shape:
        raise InvalidWaypointError(
            "lon_deg, lat_deg and alt_m must be 1-D arrays of one length, got shapes "
            f"{lon_deg.shape}, {lat_deg.shape}, {alt_m.shape}"
        )
    if len(lon_deg) < 2:
        raise InvalidWaypointError(f"a path needs at least 2 points, got {len(lon_deg)}")
    for name, values in (("lon_deg", lon_deg), ("lat_deg", lat_deg), ("alt_m", alt_m)):
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise InvalidWaypointError(f"{name}[{bad[0]}] is not finite ({values[bad[0]]})")
    for name, values, limit in (("lat_deg", lat_deg, 90.0), ("lon_deg", lon_deg, 180.0)):
        bad = np.flatnonzero(np.abs(values) > limit)
        if bad.size:
            raise InvalidWaypointError(f"{name}[{bad[0]}] = {values[bad[0]]} is out of range")


def build_mission(
    lon_deg: FloatArray,
    lat_deg: FloatArray,
    alt_m: FloatArray,
    *,
    profile: VehicleProfile | str,
    options: MissionOptions,
    terrain_height_m: TerrainHeightFn | None = None,
    segment_speed_m_s: FloatArray | None = None,
) -> Mission:
    """Turn a dense planned path into a mission for one vehicle profile.

    The path is simplified by Douglas–Peucker in a local metric frame so that every path
    point stays within ``options.tolerance_m`` of the straight legs flown. Altitudes:

    - ground vehicles carry the terrain elevation of each waypoint (``alt_m``), as AMSL
      (frame GLOBAL) or relative to home;
    - aircraft fly ``clearance_m`` above the terrain: ``ground + clearance`` converted to the
      frame: relative to home subtracts the home ground height (both in the input datum,
      so it is datum-independent), AMSL subtracts the geoid offset of ellipsoidal heights
      (an MSL datum needs none), and ArduPilot's terrain frame carries the clearance itself.

    For aircraft in the relative and AMSL frames every straight leg is checked against the
    terrain along its whole length: samples every ``leg_sample_spacing_m`` come from
    `terrain_height_m`, or, without it, from the dense path's own heights. Where a leg
    dips below terrain + clearance, a waypoint is inserted at the worst sample (on the
    leg, so the horizontal track is unchanged; with the path's point there when no callback
    is given) and both halves are checked again; a leg shorter than two sample spacings is
    instead raised, both ends lifted by the deficit. Then aircraft fly the lowest profile
    above terrain + clearance (and those targets) that respects the climb and descent
    limits (:func:`lowest_profile_m`); waypoints are added until every leg keeps the
    clearance and stays within ``max(tolerance_m, clearance / 4)`` of that profile. The
    terrain frame is not checked: the vehicle follows its own terrain data between
    waypoints.

    Parameters
    ----------
    lon_deg, lat_deg : ndarray of shape (P,), float64
        WGS84 path positions, degrees, P >= 2; the first point is home (launch).
    alt_m : ndarray of shape (P,), float64
        Terrain elevation at each path point, metres in ``options.vertical_datum``.
    profile : VehicleProfile or str
        The vehicle, or its name in :data:`PROFILES`.
    options : MissionOptions
    terrain_height_m : callable, optional
        ``(lon_deg (S,), lat_deg (S,)) -> height_m (S,)`` in the same datum as `alt_m`.
    segment_speed_m_s : ndarray of shape (P - 1,), float64, optional
        A ground vehicle's modelled speed along each path segment, m/s (> 0). Where
        ``options.speed_m_s`` is None, a rover's mission then commands each leg's speed
        (its length over the time the segments under it take) with a DO_CHANGE_SPEED
        wherever it differs from the speed in force by more than :data:`SPEED_STEP`.
        Ignored for aircraft.

    Returns
    -------
    Mission

    Raises
    ------
    InvalidWaypointError
        NaN or out-of-range input, options the profile does not support.
    DatumError
        The frame (or the ArduPilot home item) needs AMSL heights the datum cannot give.
    CapacityError
        The mission needs more items than the vehicle stores, even with the tolerance
        raised to ``options.max_tolerance_m`` (:func:`build_missions` splits it then).

    A mission over the vehicle's capacity at ``options.tolerance_m`` is built again with
    the smallest tolerance up to ``options.max_tolerance_m`` that fits (a bisection on a
    log scale, to 5 %); :attr:`Mission.notes` says so.
    """
    vehicle, lon, lat, ground, home = _prepared(lon_deg, lat_deg, alt_m, profile)
    speeds = _segment_speeds(segment_speed_m_s, len(lon))
    terrain_height_m = _remembered(terrain_height_m)
    return _fitted(
        lon, lat, ground, vehicle, options, terrain_height_m, home, True, True, speeds=speeds
    )


def build_missions(
    lon_deg: FloatArray,
    lat_deg: FloatArray,
    alt_m: FloatArray,
    *,
    profile: VehicleProfile | str,
    options: MissionOptions,
    terrain_height_m: TerrainHeightFn | None = None,
    segment_speed_m_s: FloatArray | None = None,
) -> tuple[Mission, ...]:
    """Like :func:`build_mission`, but a route too long for one mission becomes several.

    When even the raised tolerance does not fit the vehicle, the dense path is cut at
    equal lengths into consecutive parts, each a mission starting where the last one
    ended: all keep the first path point as home (relative altitudes and ArduPilot's home
    item refer to where the vehicle launched), only the first takes off, only the last
    has the finish (RTL or land), and every part is checked as a whole mission is. Parts
    are added until each fits. Returns one mission when one suffices.

    Raises
    ------
    InvalidWaypointError, DatumError
        As :func:`build_mission`.
    CapacityError
        Only if the vehicle cannot hold even a two-point part.
    """
    vehicle, lon, lat, ground, home = _prepared(lon_deg, lat_deg, alt_m, profile)
    speeds = _segment_speeds(segment_speed_m_s, len(lon))
    terrain_height_m = _remembered(terrain_height_m)
    try:
        whole = _fitted(
            lon, lat, ground, vehicle, options, terrain_height_m, home, True, True, speeds=speeds
        )
        return (whole,)
    except CapacityError as error:
        needed = error.items
    capacity = vehicle.capacity_items if options.capacity_items is None else options.capacity_items
    xy_m = to_local_m(lon, lat, home[0], home[1])
    along_m = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy_m, axis=0).T))])
    most = len(lon) - 1  # every part two points
    parts = min(most, max(2, math.ceil(needed / max(1, capacity - 4))))
    while True:
        # cut points: the path index nearest each equal share of the length
        cuts = np.searchsorted(along_m, along_m[-1] * np.arange(1, parts) / parts)
        bounds = np.unique(np.concatenate([[0], np.clip(cuts, 1, len(lon) - 2), [len(lon) - 1]]))
        spans = list(itertools.pairwise(bounds))
        pins = [(-math.inf, -math.inf)] * len(spans)

        def part(
            k: int,
            spans: list[tuple[int, int]] = spans,
            pins: list[tuple[float, float]] = pins,
        ) -> Mission:  # this loop's spans and pins
            i, j = spans[k]
            return _fitted(
                lon[i : j + 1], lat[i : j + 1], ground[i : j + 1], vehicle, options,
                terrain_height_m, home, k == 0, k == len(spans) - 1, pins[k],
                speeds=None if speeds is None else speeds[i:j],
            )  # fmt: skip

        try:
            missions = [part(k) for k in range(len(spans))]
            # Each part flies its own lowest profile; where two meet, both take the higher
            # altitude (a plane cannot climb on the spot), until they agree.
            for _ in range(8):
                stale = set()
                for k in range(len(missions) - 1):
                    ends_a, ends_b = missions[k].end_altitudes_m, missions[k + 1].end_altitudes_m
                    if ends_a is None or ends_b is None or abs(ends_a[1] - ends_b[0]) < 0.005:
                        continue
                    meet = max(ends_a[1], ends_b[0])
                    pins[k] = (pins[k][0], meet)
                    pins[k + 1] = (meet, pins[k + 1][1])
                    stale |= {k, k + 1}
                if not stale:
                    break
                for k in sorted(stale):
                    missions[k] = part(k)
            _check_junction_turns(missions, home)
        except (CapacityError, TurnRadiusError) as error:
            # a turn error: a cut fell just past a corner, leaving a leg too short to turn
            # onto; other cuts may not
            if parts >= most:
                if isinstance(error, TurnRadiusError):
                    raise
                break
            parts = min(most, max(parts + 1, math.ceil(parts * 1.25)))
            continue
        total = len(missions)
        return tuple(
            replace(m, notes=(*m.notes, f"part {k} of {total}: the route does not fit one mission"))
            for k, m in enumerate(missions, start=1)
        )
    raise CapacityError(needed, capacity, "no split of the route fits the vehicle")


def _flown_xy(mission: Mission, home: tuple[float, float, float]) -> FloatArray:
    """(W, 2) the mission's NAV_WAYPOINTs (home item excluded) in metres around `home`."""
    items = mission.items[1:] if mission.profile.home_item else mission.items
    wps = [it for it in items if it.command == Command.NAV_WAYPOINT]
    lon = np.array([it.lon_deg for it in wps])
    lat = np.array([it.lat_deg for it in wps])
    return to_local_m(lon, lat, home[0], home[1])


def _check_junction_turns(missions: Sequence[Mission], home: tuple[float, float, float]) -> None:
    """Raise TurnRadiusError where a fixed wing cannot turn from one part onto the next.

    Each part's own turns are checked as it is built; where two parts meet, the plane
    arrives on the last leg of one and leaves on the first leg of the next, a corner no
    part sees. The two parts are checked as one route (:func:`largest_turn_radius_m`
    drops the points on a straight leg first, so a window of a few items could end
    mid-leg and misjudge the legs beside the hand-over).
    """
    for before, after in itertools.pairwise(missions):
        radius = before.turn_radius_m
        if radius is None or radius <= 0:
            return  # not a fixed wing, or no turn check asked
        both = np.vstack([_flown_xy(before, home), _flown_xy(after, home)[1:]])
        fits = largest_turn_radius_m(both)
        if fits < radius * (1 - 1e-3):  # degE7 positions: a centimetre of round-off
            raise TurnRadiusError(
                f"the turn from one mission part onto the next needs a radius of at most "
                f"{fits:.0f} m, but the aircraft turns at {radius:.0f} m"
            )


def finite_or_none(value: float, digits: int = 1) -> float | None:
    """Round `value` for a JSON report; None for inf or NaN (JSON has neither)."""
    return round(value, digits) if math.isfinite(value) else None


def missions_summary(missions: Sequence[Mission]) -> dict[str, Any]:
    """Return JSON-ready figures of a route's missions (one, or consecutive parts).

    ``vehicle`` (profile name), ``parts``, ``items`` (all parts), ``items_per_part``,
    ``vertical_datum``, ``notes`` and, for an aircraft, ``flight``: the lowest and
    mean height above the terrain (m) and the steepest climb and descent (degrees)
    over all parts (the mean weights each part by its waypoints), and ``turns``: the
    turn radius planned for (fixed wings; None otherwise), the largest radius every
    turn fits (None for a straight route) and the corners filleted, metres.

    Raises
    ------
    ValueError
        If `missions` is empty.
    """
    if not missions:
        raise ValueError("no missions to summarise")
    first = missions[0]
    summary: dict[str, Any] = {
        "vehicle": first.profile.name,
        "parts": len(missions),
        "items": sum(len(m.items) for m in missions),
        "items_per_part": [len(m.items) for m in missions],
        "vertical_datum": first.vertical_datum,
        "notes": [note for m in missions for note in m.notes],
        "speed_changes": sum(m.speed_changes for m in missions),
    }
    tightest = [m.tightest_turn_radius_m for m in missions if m.tightest_turn_radius_m is not None]
    if tightest:  # an aircraft: how tight its turns are
        radius = first.turn_radius_m
        summary["turns"] = {
            "turn_radius_m": None if radius is None else round(radius, 1),
            "tightest_turn_radius_m": finite_or_none(min(tightest)),
            "corners_filleted": sum(m.turns_filleted for m in missions),
        }
    agl = [m.min_agl_m for m in missions if m.min_agl_m is not None]
    if agl:  # an aircraft: the flown profile
        mean = [m.mean_agl_m or 0.0 for m in missions]
        weights = [m.waypoint_count for m in missions]
        summary["flight"] = {
            "min_height_above_terrain_m": round(min(agl), 2),
            "mean_height_above_terrain_m": round(float(np.average(mean, weights=weights)), 2),
            "steepest_climb_deg": round(max(m.steepest_climb_deg or 0.0 for m in missions), 2),
            "steepest_descent_deg": round(max(m.steepest_descent_deg or 0.0 for m in missions), 2),
        }
    return summary


def _prepared(
    lon_deg: FloatArray, lat_deg: FloatArray, alt_m: FloatArray, profile: VehicleProfile | str
) -> tuple[VehicleProfile, FloatArray, FloatArray, FloatArray, tuple[float, float, float]]:
    """Return the profile, the checked float64 path arrays and home ``(lon, lat, ground)``."""
    vehicle = get_profile(profile) if isinstance(profile, str) else profile
    lon = np.asarray(lon_deg, dtype=np.float64)
    lat = np.asarray(lat_deg, dtype=np.float64)
    ground = np.asarray(alt_m, dtype=np.float64)
    _check_path(lon, lat, ground)
    return vehicle, lon, lat, ground, (float(lon[0]), float(lat[0]), float(ground[0]))


def _segment_speeds(given: FloatArray | None, points: int) -> FloatArray | None:
    """Check (P - 1,) segment speeds for a path of `points` points; None passes."""
    if given is None:
        return None
    speeds = np.asarray(given, dtype=np.float64)
    if speeds.shape != (points - 1,) or not (np.all(np.isfinite(speeds)) and np.all(speeds > 0)):
        raise InvalidWaypointError(
            f"segment_speed_m_s must be {points - 1} finite speeds > 0, got shape {speeds.shape}"
        )
    return speeds


def _leg_speeds(xy_m: FloatArray, speeds: FloatArray, path_index: FloatArray) -> FloatArray:
    """(W - 1,) speed of each leg between waypoints at fractional `path_index` (W,), m/s.

    A leg's length over the time its path segments take at their `speeds` (P - 1,): the
    length-weighted harmonic mean, what the vehicle averages when it keeps each speed.
    """
    seg = np.hypot(*np.diff(xy_m, axis=0).T)
    along = np.concatenate([[0.0], np.cumsum(seg)])
    clock = np.concatenate([[0.0], np.cumsum(seg / speeds)])
    points = np.arange(len(along), dtype=np.float64)
    length = np.diff(np.interp(path_index, points, along))
    time = np.diff(np.interp(path_index, points, clock))
    mean = float(along[-1] / clock[-1]) if clock[-1] > 0 else float(speeds.mean())
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(time > 0, length / time, mean)


def _fitted(
    lon: FloatArray, lat: FloatArray, ground: FloatArray, vehicle: VehicleProfile,
    options: MissionOptions, terrain_height_m: TerrainHeightFn | None,
    home: tuple[float, float, float], first: bool, last: bool,
    pins: tuple[float, float] = (-math.inf, -math.inf), *, speeds: FloatArray | None = None,
) -> Mission:  # fmt: skip
    """Build one mission, raising the tolerance (bisection) until it fits the vehicle.

    Fitting means both: no more items than the vehicle holds, and (fixed wings) legs
    long enough for every turn (a coarser simplification has fewer, longer legs). The
    search assumes a larger tolerance never fits worse, which holds for the items of
    the simplification but not always for clearance waypoints or turns; whatever it
    returns was built and fits, within 5 % of the smallest tolerance where the
    assumption holds.
    """

    def build(tolerance_m: float) -> Mission:
        return _build_one(
            lon, lat, ground, vehicle, replace(options, tolerance_m=tolerance_m),
            terrain_height_m, home, first, last, pins, speeds=speeds,
        )  # fmt: skip

    try:
        return build(options.tolerance_m)
    except (CapacityError, TurnRadiusError) as error:
        if not options.max_tolerance_m > options.tolerance_m:
            raise
        first_error = error
    lo, hi = options.tolerance_m, options.max_tolerance_m
    try:
        best = build(hi)
    except CapacityError as error:
        raise CapacityError(
            error.items, error.capacity,
            f"even at {hi:g} m tolerance (max_tolerance_m); build_missions splits it into "
            "consecutive missions",
        ) from None  # fmt: skip
    except TurnRadiusError as error:
        raise TurnRadiusError(f"{error} (also at max_tolerance_m {hi:g} m)") from None
    while hi > 1.05 * lo:
        mid = math.sqrt(lo * hi)
        try:
            best, hi = build(mid), mid
        except (CapacityError, TurnRadiusError):
            lo = mid
    why = (
        f"to fit {first_error.capacity} items"
        if isinstance(first_error, CapacityError)
        else "so every turn fits the turn radius"
    )
    note = f"tolerance raised from {options.tolerance_m:g} m to {hi:.1f} m {why}"
    return replace(best, notes=(*best.notes, note))


def _build_one(
    lon: FloatArray, lat: FloatArray, ground: FloatArray, vehicle: VehicleProfile,
    options: MissionOptions, terrain_height_m: TerrainHeightFn | None,
    home: tuple[float, float, float], first: bool, last: bool,
    pins: tuple[float, float] = (-math.inf, -math.inf), *, speeds: FloatArray | None = None,
) -> Mission:  # fmt: skip
    """One mission for a checked path; `home` is (lon, lat, ground) of the launch point.

    `first`: the mission takes off (aircraft); `last`: it has the finish action; `pins`:
    floors for the altitude of its first and last waypoint (input datum, metres);
    `speeds`: (P - 1,) modelled segment speeds of a ground vehicle, m/s.
    """
    if not options.tolerance_m > 0:
        raise InvalidWaypointError(f"tolerance_m must be > 0, got {options.tolerance_m}")
    if not options.leg_sample_spacing_m > 0:
        raise InvalidWaypointError("leg_sample_spacing_m must be > 0")
    if not (math.isfinite(options.hold_s) and options.hold_s >= 0):
        raise InvalidWaypointError(f"hold_s must be >= 0, got {options.hold_s}")

    # `is None`, not `or`: Frame.GLOBAL is 0 and falsy.
    frame = Frame(vehicle.default_frame if options.frame is None else options.frame).base
    if frame not in vehicle.frames:
        allowed = ", ".join(f.name for f in vehicle.frames)
        raise InvalidWaypointError(
            f"{vehicle.name} does not take frame {frame.name}; use {allowed}"
        )
    finish = options.finish or vehicle.default_finish
    if finish not in vehicle.finishes:
        raise InvalidWaypointError(
            f"{vehicle.name} cannot finish with {finish!r}; use {', '.join(vehicle.finishes)}"
        )
    if not last:
        finish = "none"  # a part that another one continues
    clearance_m = 0.0
    if vehicle.is_aircraft:
        clearance_m = (
            vehicle.default_clearance_m if options.clearance_m is None else options.clearance_m
        )
        if not (math.isfinite(clearance_m) and clearance_m > 0):
            raise InvalidWaypointError(f"clearance_m must be > 0 for aircraft, got {clearance_m}")
    capacity = vehicle.capacity_items if options.capacity_items is None else options.capacity_items
    if capacity < 1:
        raise InvalidWaypointError(f"capacity_items must be >= 1, got {capacity}")
    offset_m = amsl_offset_m(options.vertical_datum, options.geoid_offset_m)
    needs_amsl = frame is Frame.GLOBAL or vehicle.home_item
    if needs_amsl and offset_m is None:
        why = "frame GLOBAL (AMSL)" if frame is Frame.GLOBAL else "the ArduPilot home item (AMSL)"
        raise DatumError(
            f"{why} needs heights above mean sea level, but {options.vertical_datum!r} is "
            "ellipsoidal: give geoid_offset_m (geoid height above the ellipsoid)"
        )

    lon0, lat0 = float(lon[0]), float(lat[0])
    xy_m = to_local_m(lon, lat, lon0, lat0)  # (P, 2)
    kept = douglas_peucker(xy_m, options.tolerance_m)

    radius_m = 0.0
    if vehicle.vehicle_class == "plane":
        radius_m = vehicle.turn_radius_m if options.turn_radius_m is None else options.turn_radius_m
        if not (math.isfinite(radius_m) and radius_m >= 0):
            raise InvalidWaypointError(f"turn_radius_m must be >= 0, got {radius_m}")
    # Corners a fixed wing cannot turn are replaced by polygons it can (off the path).
    corner_xy, source, on_path = fillet_corners(xy_m[kept], radius_m, options.tolerance_m)
    path_index = np.interp(source, np.arange(len(kept)), kept.astype(np.float64))
    # corners rounded: runs of fillet vertices (each corner's polygon is one run)
    filleted = int(np.count_nonzero(on_path[:-1] & ~on_path[1:]))
    ground_wp = np.interp(path_index, np.arange(len(ground)), ground)
    if terrain_height_m is not None and vehicle.is_aircraft:
        t_lon, t_lat = from_local_m(corner_xy, lon0, lat0)
        exact = path_index[on_path].astype(np.int64)
        t_lon[on_path], t_lat[on_path] = lon[exact], lat[exact]
        under = np.asarray(terrain_height_m(t_lon, t_lat), dtype=np.float64)
        if under.shape != path_index.shape or not np.all(np.isfinite(under)):
            raise InvalidWaypointError("terrain_height_m returned a bad array for the waypoints")
        ground_wp = np.where(on_path, np.maximum(ground_wp, under), under)
    waypoints = [
        _Waypoint(
            xy_m=xy_m[int(i)] if exact else corner_xy[j], ground_m=float(g),
            target_m=float(g) + clearance_m, path_index=float(i), on_path=bool(exact),
        )
        for j, (i, g, exact) in enumerate(zip(path_index, ground_wp, on_path, strict=True))
    ]  # fmt: skip
    added = raised = 0
    flight: _FlightProfile | None = None
    if vehicle.is_aircraft and frame is not Frame.GLOBAL_TERRAIN_ALT:
        waypoints, added, raised = _keep_legs_clear(
            waypoints, xy_m, ground, clearance_m, options, terrain_height_m, lon0, lat0, capacity,
            on_leg=radius_m > 0,
        )  # fmt: skip
        climb = vehicle.max_climb_deg if options.max_climb_deg is None else options.max_climb_deg
        descent = (
            vehicle.max_descent_deg if options.max_descent_deg is None else options.max_descent_deg
        )
        for name, value in (("max_climb_deg", climb), ("max_descent_deg", descent)):
            if not 0.0 < value <= 90.0:
                raise InvalidWaypointError(f"{name} must be in (0, 90], got {value}")
        waypoints, flight = _limit_climb(
            waypoints, xy_m, ground, clearance_m, options, terrain_height_m, lon0, lat0, capacity,
            climb, descent, max(options.tolerance_m, clearance_m / 4), pins, on_leg=radius_m > 0,
        )  # fmt: skip
        added = sum(1 for w in waypoints if w.inserted)

    home_ground_m = home[2]
    home_amsl = None if offset_m is None else home_ground_m - offset_m

    def frame_alt(target_m: float) -> float:
        if frame is Frame.GLOBAL_RELATIVE_ALT:
            value = target_m - home_ground_m
        elif frame is Frame.GLOBAL:
            assert offset_m is not None
            value = target_m - offset_m
        else:  # terrain frame: height above the vehicle's terrain data
            value = clearance_m
        # float32 is what MISSION_ITEM_INT.z carries: files then hold what the vehicle stores.
        return ardupilot_alt_m(value) if vehicle.ardupilot_storage else float(np.float32(value))

    home_lat = quantise_deg(home[1], limit_deg=90.0)
    home_lon = quantise_deg(home[0], limit_deg=180.0)
    hold_s = float(
        round(options.hold_s) if vehicle.ardupilot_storage else np.float32(options.hold_s)
    )
    accept_m = vehicle.acceptance_radius_m if vehicle.per_item_acceptance_radius else 0.0
    if radius_m > 0 and accept_m > 0:
        # Reaching a waypoint this far out, a fixed wing starts the next turn no earlier
        # than its radius needs: the fillets' vertices are about 2 R tan(step / 2) apart.
        accept_m = min(accept_m, radius_m)
        if vehicle.ardupilot_storage:  # an 8-bit integer there, and 0 means WP_RADIUS (90 m)
            accept_m = float(max(1, math.floor(accept_m)))
    if vehicle.ardupilot_storage:
        accept_m = float(min(255, round(accept_m)))
    yaw = vehicle.yaw_param_deg

    items: list[MissionItem] = []
    if vehicle.home_item:
        assert home_amsl is not None
        items.append(
            MissionItem(
                command=Command.NAV_WAYPOINT, frame=Frame.GLOBAL, lat_deg=home_lat,
                lon_deg=home_lon, alt_m=ardupilot_alt_m(home_amsl),
            )
        )  # fmt: skip
    if vehicle.is_aircraft and first:
        items.append(
            MissionItem(
                command=Command.NAV_TAKEOFF, frame=frame, lat_deg=home_lat, lon_deg=home_lon,
                alt_m=frame_alt(waypoints[0].target_m), param1=vehicle.takeoff_pitch_deg,
                param4=yaw,
            )
        )  # fmt: skip
    speed_m_s = vehicle.cruise_speed_m_s if options.speed_m_s is None else options.speed_m_s
    if not (math.isfinite(speed_m_s) and speed_m_s >= 0):
        raise InvalidWaypointError(f"speed_m_s must be >= 0, got {speed_m_s}")
    # a rover follows its speed model leg by leg unless the options fix one speed; to
    # 0.1 m/s, what a ground station shows and an operator would type
    legs = None
    if speeds is not None and options.speed_m_s is None and vehicle.vehicle_class == "rover":
        path_index = np.array([w.path_index for w in waypoints])
        legs = np.maximum(np.round(_leg_speeds(xy_m, speeds, path_index), 1), 0.1)

    def change_speed(value_m_s: float) -> MissionItem:
        return MissionItem(
            command=Command.DO_CHANGE_SPEED, frame=Frame.MISSION,
            param1=float(vehicle.speed_type), param2=float(np.float32(value_m_s)),
            param3=vehicle.throttle_param,
        )  # fmt: skip

    if legs is not None and len(legs):
        speed_m_s = float(legs[0])
    if speed_m_s > 0:
        items.append(change_speed(speed_m_s))
    wp_xy = np.array([w.xy_m for w in waypoints])  # (W, 2)
    wp_lon, wp_lat = from_local_m(wp_xy, lon0, lat0)
    # Kept path points are re-projected from the same local frame; use the exact input
    # coordinates for them so only inserted points carry projection round-off.
    for k, w in enumerate(waypoints):
        if w.on_path:
            wp_lon[k], wp_lat[k] = lon[int(w.path_index)], lat[int(w.path_index)]
    first_wp = len(items)
    changes = 0
    for k, w in enumerate(waypoints):
        items.append(
            MissionItem(
                command=Command.NAV_WAYPOINT, frame=frame,
                lat_deg=quantise_deg(float(wp_lat[k]), limit_deg=90.0),
                lon_deg=quantise_deg(float(wp_lon[k]), limit_deg=180.0),
                alt_m=frame_alt(w.target_m if vehicle.is_aircraft else w.ground_m),
                param1=hold_s if vehicle.hold_supported else 0.0, param2=accept_m, param4=yaw,
            )
        )  # fmt: skip
        # a DO item after waypoint k runs when k is reached: it sets the speed of leg k
        if legs is not None and 0 < k < len(legs) and abs(legs[k] / speed_m_s - 1) > SPEED_STEP:
            speed_m_s = float(legs[k])
            items.append(change_speed(speed_m_s))
            changes += 1
    if finish == "rtl":
        items.append(MissionItem(command=Command.NAV_RETURN_TO_LAUNCH, frame=Frame.MISSION))
    elif finish == "land":
        final = items[-1]
        # AP_Mission reports NAV_LAND param4 as +1/-1 (deepstall yaw direction), never 0.
        land_param4 = 1.0 if vehicle.ardupilot_storage else yaw
        items.append(
            MissionItem(
                command=Command.NAV_LAND, frame=frame, lat_deg=final.lat_deg, lon_deg=final.lon_deg,
                alt_m=frame_alt(waypoints[-1].ground_m) if frame is not Frame.GLOBAL_TERRAIN_ALT
                else 0.0, param4=land_param4,
            )
        )  # fmt: skip
    if flight is not None:
        items, flight = _settle_written_climbs(
            items, first_wp, len(waypoints), flight, climb, descent, lon0, lat0,
            ardupilot=vehicle.ardupilot_storage,
        )  # fmt: skip
    if len(items) > capacity:
        raise CapacityError(
            len(items), capacity, f"raise tolerance_m (now {options.tolerance_m:g} m)"
        )
    check_emittable(items)
    flown = np.array([w.xy_m for w in waypoints])
    tightest_m = largest_turn_radius_m(flown) if vehicle.is_aircraft else None
    if radius_m > 0 and tightest_m is not None and tightest_m < radius_m * (1 - 1e-6):
        # only clearance points taken off the path (no terrain callback) can do this
        raise TurnRadiusError(
            f"a turn of the mission needs a radius of at most {tightest_m:.0f} m, but the "
            f"aircraft turns at {radius_m:.0f} m: give the terrain heights, or simplify more"
        )
    written_ends: tuple[float, float] | None = None
    if vehicle.is_aircraft:  # the ends as written, in the input datum (junctions of parts)
        base = home_ground_m if frame is Frame.GLOBAL_RELATIVE_ALT else offset_m
        if frame is Frame.GLOBAL_TERRAIN_ALT or base is None:
            written_ends = (waypoints[0].target_m, waypoints[-1].target_m)
        else:
            ends = items[first_wp].alt_m, items[first_wp + len(waypoints) - 1].alt_m
            written_ends = (ends[0] + base, ends[1] + base)
    return Mission(
        items=tuple(items),
        profile=vehicle,
        home_lat_deg=home_lat,
        home_lon_deg=home_lon,
        home_alt_amsl_m=home_amsl,
        home_ground_m=home_ground_m,
        vertical_datum=options.vertical_datum,
        frame=frame,
        waypoint_count=len(waypoints),
        max_cross_track_m=max_cross_track_m(
            xy_m, flown, np.array([w.path_index for w in waypoints])
        ),
        clearance_waypoints_added=added,
        legs_raised=raised,
        min_agl_m=None if flight is None else flight.min_agl_m,
        mean_agl_m=None if flight is None else flight.mean_agl_m,
        steepest_climb_deg=None if flight is None else flight.steepest_climb_deg,
        steepest_descent_deg=None if flight is None else flight.steepest_descent_deg,
        end_altitudes_m=written_ends,
        turn_radius_m=radius_m if radius_m > 0 else None,
        tightest_turn_radius_m=tightest_m,
        turns_filleted=filleted,
        speed_changes=changes,
    )  # fmt: skip


def max_cross_track_m(
    path_m: FloatArray, legs_m: FloatArray, leg_index: FloatArray | None = None
) -> float:
    """Largest distance of any path point from the polyline of legs.

    Parameters
    ----------
    path_m : ndarray of shape (P, 2), float64
        Dense path, local metres.
    legs_m : ndarray of shape (W, 2), float64
        Waypoints, local metres, W >= 1.
    leg_index : ndarray of shape (W,), float64, optional
        Each waypoint's (fractional) position in `path_m`, non-decreasing: then only the
        points that could be the farthest are measured against every leg (below).

    Returns
    -------
    float
        Metres; each point is measured against its nearest leg.

    With `leg_index`, a point's distance to the leg it lies along (by position) bounds
    its distance to the nearest leg from above. Taking the points by that bound, largest
    first, each against every leg, the largest found is the answer as soon as the next
    bound is no larger: no later point can exceed it. A route of a full tile has about
    a thousand points and hundreds of legs, and only a few points need every leg.
    """
    if len(legs_m) == 1:
        return float(np.max(np.hypot(*(path_m - legs_m[0]).T)))
    if leg_index is None or np.any(np.diff(leg_index) < 0):
        best = np.full(len(path_m), np.inf)
        for a, b in itertools.pairwise(legs_m):
            best = np.minimum(best, segment_distance_m(path_m, a, b))
        return float(best.max())
    own = np.searchsorted(leg_index, np.arange(len(path_m)), side="right") - 1
    own = np.clip(own, 0, len(legs_m) - 2)
    bound = segment_distances_m(path_m, legs_m[own], legs_m[own + 1])
    order = np.argsort(-bound, kind="stable")
    found = 0.0
    for chunk in np.array_split(order, max(1, len(order) // 64)):
        if bound[chunk[0]] <= found:
            break
        every = segment_distances_m(path_m[chunk, None, :], legs_m[None, :-1], legs_m[None, 1:])
        found = max(found, float(every.min(axis=1).max()))
    return found


def _keep_legs_clear(
    waypoints: list[_Waypoint],
    path_m: FloatArray,
    path_ground_m: FloatArray,
    clearance_m: float,
    options: MissionOptions,
    terrain_height_m: TerrainHeightFn | None,
    lon0: float,
    lat0: float,
    capacity: int,
    on_leg: bool = False,
) -> tuple[list[_Waypoint], int, int]:
    """Insert waypoints (or raise short legs) until every leg keeps the clearance.

    `on_leg`: inserted points go on the leg, never off it (fixed wings), also where the
    dense path's own points stand for the terrain (no `terrain_height_m`).
    """
    spacing_m = options.leg_sample_spacing_m
    slack_m = 0.01  # centimetre store of ArduPilot; below this a deficit is rounding
    added = raised = 0
    remembered = _remembered(terrain_height_m)
    foreseen: dict[bytes, tuple[int, float]] = {}
    if remembered is not None:
        # every leg's terrain in one call, then the legs the insertions will make, a
        # level of them per call; the loop below then finds nearly all of them known
        foreseen = _foresee_insertions(
            waypoints, clearance_m, slack_m, spacing_m, remembered, lon0, lat0,
            budget=capacity - len(waypoints),
        )  # fmt: skip
    k = 0
    while k < len(waypoints) - 1:
        a, b = waypoints[k], waypoints[k + 1]
        found = (
            foreseen.get(_foresight_key(a.xy_m, a.target_m, b.xy_m, b.target_m))
            if foreseen
            else None
        )
        if found is not None and found[1] <= slack_m:
            k += 1
            continue
        if remembered is not None:
            leg = remembered.leg(a.xy_m, b.xy_m, spacing_m, lon0, lat0)
            samples_m, fraction, terrain_m = leg.points_m, leg.fraction, leg.terrain_m
        else:
            # Dense path points between the two waypoints, placed by projection on the leg.
            inner, fraction = _path_points_on_leg(a, b, path_m)
            if not inner.size:
                k += 1
                continue
            lo = int(inner[0])
            samples_m = path_m[inner]
            terrain_m = path_ground_m[inner]
        if found is None:
            deficit_m, worst = _leg_deficit(
                terrain_m, fraction, a.target_m, b.target_m, clearance_m
            )
            found = worst, float(deficit_m[worst])
        worst, worst_deficit_m = found
        if worst_deficit_m <= slack_m:
            k += 1
            continue
        length_m = float(np.hypot(*(b.xy_m - a.xy_m)))
        interior = 0.0 < fraction[worst] < 1.0
        if terrain_height_m is None and interior:
            index = lo + worst
            # on the leg for a fixed wing: a path point off it would be a corner to turn
            at = a.xy_m + float(fraction[worst]) * (b.xy_m - a.xy_m) if on_leg else path_m[index]
            point = _Waypoint(
                xy_m=at, ground_m=float(path_ground_m[index]),
                target_m=float(path_ground_m[index]) + clearance_m, path_index=index,
                inserted=True, on_path=not on_leg,
            )  # fmt: skip
        elif terrain_height_m is not None and interior and length_m > 2 * spacing_m:
            point = _Waypoint(
                xy_m=samples_m[worst], ground_m=float(terrain_m[worst]),
                target_m=float(terrain_m[worst]) + clearance_m,
                path_index=a.path_index + float(fraction[worst]) * (b.path_index - a.path_index),
                inserted=True, on_path=False,
            )  # fmt: skip
        else:
            # Too short to split: lift both ends; a higher end never hurts the neighbour legs.
            lift_m = worst_deficit_m + slack_m
            a.target_m += lift_m
            b.target_m += lift_m
            raised += 1
            k = max(0, k - 1)  # the previous leg ends higher now: re-check is cheap
            continue
        waypoints.insert(k + 1, point)
        added += 1
        if len(waypoints) > capacity:
            raise CapacityError(
                len(waypoints), capacity, "terrain clearance needs too many extra waypoints"
            )
        if remembered is not None:  # the two new legs in one call
            remembered.legs([(a.xy_m, point.xy_m), (point.xy_m, b.xy_m)], spacing_m, lon0, lat0)
    return waypoints, added, raised


def _leg_deficit(
    terrain_m: FloatArray, fraction: FloatArray, a_m: float, b_m: float, clearance_m: float
) -> tuple[FloatArray, int]:
    """How far each sample of a leg flown from `a_m` to `b_m` is below the clearance, and the worst.

    One computation for :func:`_keep_legs_clear` and :func:`_foresee_insertions`, so the
    foresight takes the loop's very decisions.
    """
    deficit_m = terrain_m + clearance_m - (a_m + fraction * (b_m - a_m))
    return deficit_m, int(np.argmax(deficit_m))


def _foresee_insertions(
    waypoints: list[_Waypoint], clearance_m: float, slack_m: float, spacing_m: float,
    remembered: _RememberedTerrain, lon0: float, lat0: float, *, budget: int,
) -> dict[bytes, tuple[int, float]]:  # fmt: skip
    """Ask the terrain, one call per level, for the legs :func:`_keep_legs_clear` will make.

    The loop there inserts a waypoint at a leg's worst sample and checks the two new
    legs next, one terrain call per insertion (hundreds per route, each costing far more
    than its few samples). Here the same decisions are taken for all the legs of a level
    at once, assuming no leg is raised instead, and the next level's legs are asked for
    in one call. Only the memory is filled: the loop still decides every leg itself, so
    its missions are those it would build alone. Where a raise changes a target, it meets
    a leg not foreseen and asks for it then. Stops after `budget` insertions (beyond,
    the mission cannot hold them anyway).

    Returns each leg it met, by :func:`_foresight_key`: ``(worst sample, its deficit in
    metres)`` (the sample -1 where the leg is clear). The loop takes these instead of
    computing them again; it would find the same, from the same samples, ends and
    targets.
    """
    found: dict[bytes, tuple[int, float]] = {}
    level = [(a.xy_m, a.target_m, b.xy_m, b.target_m) for a, b in itertools.pairwise(waypoints)]
    while level and budget >= 0:
        legs = remembered.legs([(a, b) for a, _, b, _ in level], spacing_m, lon0, lat0)
        # every leg's deficit in one pass: _leg_deficit's very arithmetic, per sample
        counts = np.array([len(leg.fraction) for leg in legs])
        first = np.cumsum(counts) - counts
        a_m = np.repeat(np.array([a_m for _, a_m, _, _ in level]), counts)
        b_m = np.repeat(np.array([b_m for _, _, _, b_m in level]), counts)
        fraction = np.concatenate([leg.fraction for leg in legs])
        terrain_m = np.concatenate([leg.terrain_m for leg in legs])
        deficit_m = terrain_m + clearance_m - (a_m + fraction * (b_m - a_m))
        # every leg has two samples or more (sample_legs_m), so `first` strictly rises
        # and each reduceat segment is that leg's samples
        peak_m = np.maximum.reduceat(deficit_m, first)
        below = []
        for k in np.flatnonzero(peak_m <= slack_m).tolist():
            a, a_m_k, b, b_m_k = level[k]
            found[_foresight_key(a, a_m_k, b, b_m_k)] = (-1, float(peak_m[k]))
        for k in np.flatnonzero(peak_m > slack_m).tolist():
            a, a_m_k, b, b_m_k = level[k]
            leg = legs[k]
            # the batch holds this leg's deficits already (_leg_deficit's arithmetic)
            deficit_k = deficit_m[first[k] : first[k] + counts[k]]
            worst = int(np.argmax(deficit_k))
            found[_foresight_key(a, a_m_k, b, b_m_k)] = (worst, float(deficit_k[worst]))
            interior = 0.0 < leg.fraction[worst] < 1.0
            long_enough = float(np.hypot(*(b - a))) > 2 * spacing_m
            if not (interior and long_enough):
                continue  # raised (not foreseen)
            point, point_m = leg.points_m[worst], float(leg.terrain_m[worst]) + clearance_m
            below += [(a, a_m_k, point, point_m), (point, point_m, b, b_m_k)]
            budget -= 1
        level = below
    return found


def _foresight_key(a_m: FloatArray, a_target_m: float, b_m: FloatArray, b_target_m: float) -> bytes:
    """Return the key of a leg with its ends' targets, as :func:`_foresee_insertions` met it."""
    return _leg_key(a_m, b_m) + struct.pack("<dd", a_target_m, b_target_m)


@dataclass(frozen=True)
class _FlightProfile:
    min_agl_m: float
    mean_agl_m: float
    steepest_climb_deg: float
    steepest_descent_deg: float


def lowest_profile_m(
    along_m: FloatArray, floor_m: FloatArray, climb_deg: float, descent_deg: float
) -> FloatArray:
    """Return the lowest altitude profile above `floor_m` whose slopes respect both limits.

    Parameters
    ----------
    along_m : ndarray of shape (S,), float64
        Distance along the track, metres, non-decreasing.
    floor_m : ndarray of shape (S,), float64
        Lowest allowed altitude at each sample (terrain + clearance), metres.
    climb_deg, descent_deg : float
        Steepest climb and descent, degrees in (0, 90].

    Returns
    -------
    ndarray of shape (S,), float64
        ``p >= floor`` with ``p[j] - p[i] <= tan(climb) (s[j] - s[i])`` and
        ``p[i] - p[j] <= tan(descent) (s[j] - s[i])`` for i < j; pointwise the lowest such
        profile: it climbs as late and descends as early as the limits allow.

    Both constraints are difference constraints, so the lowest solution is the max-plus
    closure: a reverse running maximum (climb early enough for every later floor) and a
    forward one (never descend faster than allowed), each one cumulative-max pass.
    """
    c = math.tan(math.radians(min(climb_deg, 89.999)))
    d = math.tan(math.radians(min(descent_deg, 89.999)))
    s = np.asarray(along_m, dtype=np.float64)
    f = np.asarray(floor_m, dtype=np.float64)
    climbed = c * s + np.maximum.accumulate((f - c * s)[::-1])[::-1]
    return np.asarray(-d * s + np.maximum.accumulate(climbed + d * s))


def _path_points_on_leg(
    a: _Waypoint, b: _Waypoint, path_m: FloatArray
) -> tuple[IndexArray, FloatArray]:
    """Return the dense path points strictly between two waypoints, placed on the leg.

    Returns ``(index (K,), fraction (K,))``: path indices, and each point's projection on
    the leg ``a -> b`` as a fraction in [0, 1] (0 for a leg of no length).
    """
    lo, hi = math.floor(a.path_index) + 1, math.ceil(b.path_index)
    inner = np.arange(lo, hi) if hi > lo else np.empty(0, dtype=np.int64)
    ab = b.xy_m - a.xy_m
    length2 = float(ab @ ab)
    if length2 <= 0:
        return inner, np.zeros(len(inner))
    return inner, np.clip((path_m[inner] - a.xy_m) @ ab / length2, 0.0, 1.0)


def _track_samples(
    waypoints: list[_Waypoint], path_m: FloatArray, path_ground_m: FloatArray,
    options: MissionOptions, terrain_height_m: TerrainHeightFn | None, lon0: float,
    lat0: float,
) -> tuple[list[tuple[FloatArray, FloatArray, FloatArray | None]], FloatArray]:  # fmt: skip
    """Sample every leg: ``[(points_m (S_k, 2), fraction (S_k,), index (S_k,) or None)]``, terrain.

    The terrain under all samples comes concatenated, in leg order.

    With `terrain_height_m`: every ``leg_sample_spacing_m`` along the leg, with one call for
    the whole track; `index` is None, since a sample's path index is its leg ends'
    interpolated at its fraction (the caller computes it for the few samples it needs).
    Without: the dense path points between the two waypoints, ordered by their position
    along the leg, with their own heights and indices, as :func:`_keep_legs_clear` checks
    them.
    """
    pairs = list(itertools.pairwise(waypoints))
    remembered = _remembered(terrain_height_m)
    if remembered is not None:
        leg_ends = [(a.xy_m, b.xy_m) for a, b in pairs]
        sampled = remembered.legs(leg_ends, options.leg_sample_spacing_m, lon0, lat0)
        return (
            [(leg.points_m, leg.fraction, None) for leg in sampled],
            np.concatenate([leg.terrain_m for leg in sampled]),
        )
    legs: list[tuple[FloatArray, FloatArray, FloatArray | None]] = []
    heights: list[FloatArray] = []
    positions = np.arange(len(path_ground_m), dtype=np.float64)
    for a, b in pairs:
        inner, along = _path_points_on_leg(a, b, path_m)
        fraction = np.concatenate([[0.0], along, [1.0]])
        order = np.argsort(fraction, kind="stable")
        index = np.concatenate([[a.path_index], inner, [b.path_index]])
        ends = np.interp([a.path_index, b.path_index], positions, path_ground_m)
        legs.append((
            np.vstack([a.xy_m, path_m[inner], b.xy_m])[order], fraction[order], index[order],
        ))  # fmt: skip
        heights.append(np.concatenate([[ends[0]], path_ground_m[inner], [ends[1]]])[order])
    return legs, np.concatenate(heights)


def _limit_climb(
    waypoints: list[_Waypoint], path_m: FloatArray, path_ground_m: FloatArray,
    clearance_m: float,
    options: MissionOptions, terrain_height_m: TerrainHeightFn | None, lon0: float,
    lat0: float, capacity: int, climb_deg: float, descent_deg: float,
    vertical_tolerance_m: float, pins: tuple[float, float], on_leg: bool = False,
) -> tuple[list[_Waypoint], _FlightProfile]:  # fmt: skip
    """Fly the lowest profile that keeps the clearance and respects the climb limits.

    The floor is terrain + clearance at samples along every leg (and each waypoint's
    target); :func:`lowest_profile_m` lifts it into a flyable profile and the waypoints
    take its altitudes. A chord of a slope-limited profile is itself within the limits,
    so where a leg's straight line dips below the floor, or rises more than
    `vertical_tolerance_m` above the profile, a waypoint is added on the profile at the
    worst sample, until every leg keeps the clearance and follows the profile. `pins`
    are floors for the first and last waypoint (-inf: none), so consecutive parts of a
    split route meet at one altitude. Each waypoint's target from :func:`_keep_legs_clear`
    (terrain + clearance, or a raised short leg) is a floor as well.
    """
    slack_m = 0.01
    while True:
        legs, terrain = _track_samples(
            waypoints, path_m, path_ground_m, options, terrain_height_m, lon0, lat0
        )
        step = np.diff([w.xy_m for w in waypoints], axis=0)
        lengths = np.hypot(step[:, 0], step[:, 1])
        starts = np.concatenate([[0.0], np.cumsum(lengths)])
        counts = [len(f) for _, f, _ in legs]
        fraction = np.concatenate([f for _, f, _ in legs])  # each sample's part of its leg
        # each sample's distance along the track: its leg's start plus its part of the leg
        along = np.repeat(starts[:-1], counts) + fraction * np.repeat(lengths, counts)
        floor = terrain + clearance_m
        ends = np.cumsum(counts)
        first = np.concatenate([[0], ends[:-1]])
        # each waypoint's own target (raised legs, clearance already kept) is a floor too
        floor[first] = np.maximum(floor[first], [w.target_m for w in waypoints[:-1]])
        floor[ends - 1] = np.maximum(floor[ends - 1], [w.target_m for w in waypoints[1:]])
        floor[0] = max(floor[0], pins[0])
        floor[-1] = max(floor[-1], pins[1])
        profile = lowest_profile_m(along, floor, climb_deg, descent_deg)
        for k, w in enumerate(waypoints[:-1]):
            w.target_m = float(profile[first[k]])
        waypoints[-1].target_m = float(profile[-1])
        # Every leg at once (each leg's decision reads only this pass's targets): the
        # chord flown at each sample, its worst dip below the floor, else its worst rise
        # above the profile.
        targets = np.array([w.target_m for w in waypoints])
        chord = np.repeat(targets[:-1], counts) + fraction * np.repeat(np.diff(targets), counts)
        deficit, excess = floor - chord, chord - profile
        dip = _first_max_in_runs(deficit, first, ends)
        interior = (fraction > 0.0) & (fraction < 1.0)
        dips = (deficit[dip] > slack_m) & interior[dip]
        # no dip below the floor: does the leg fly needlessly high (a chord over a convex
        # stretch, e.g. a late climb)? keep within tolerance_m of the profile
        high = _first_max_in_runs(excess, first, ends)
        worst_at = np.where(dips, dip, high)
        wanted = (dips | (excess[high] > vertical_tolerance_m)) & interior[worst_at]
        inserted = bool(wanted.any())
        for k in np.flatnonzero(wanted)[::-1]:  # from the end: indices ahead stay valid
            a, b = waypoints[k], waypoints[k + 1]
            points_m, leg_fraction, index = legs[k]
            at_sample = int(worst_at[k])
            worst = at_sample - int(first[k])
            at = (
                a.xy_m + float(leg_fraction[worst]) * (b.xy_m - a.xy_m)
                if on_leg
                else points_m[worst]
            )
            path_index = (
                a.path_index + float(leg_fraction[worst]) * (b.path_index - a.path_index)
                if index is None
                else float(index[worst])
            )
            waypoints.insert(k + 1, _Waypoint(
                xy_m=at, ground_m=float(terrain[at_sample]),
                target_m=float(profile[at_sample]), path_index=path_index,
                inserted=True, on_path=terrain_height_m is None and not on_leg,
            ))  # fmt: skip
        if len(waypoints) > capacity:
            raise CapacityError(
                len(waypoints), capacity, "the climb limits need too many extra waypoints"
            )
        if not inserted:
            break
    flown = np.concatenate([
        a.target_m + f * (b.target_m - a.target_m)
        for (a, b), (_, f, _) in zip(itertools.pairwise(waypoints), legs, strict=True)
    ])  # fmt: skip
    rise = np.diff([w.target_m for w in waypoints])
    angle = np.degrees(np.arctan2(rise, np.maximum(lengths, 1e-9)))
    return waypoints, _FlightProfile(
        min_agl_m=float(np.min(flown - terrain)),
        mean_agl_m=float(np.mean(flown - terrain)),
        steepest_climb_deg=float(max(0.0, angle.max())),
        steepest_descent_deg=float(max(0.0, -angle.min())),
    )


def _first_max_in_runs(values: FloatArray, first: IndexArray, ends: IndexArray) -> IndexArray:
    """(K,) index into `values` of the first largest value of each run ``first:ends``.

    ``np.argmax`` of each run, for all runs at once (runs are non-empty, contiguous and
    in order; the values are finite).
    """
    top = np.maximum.reduceat(values, first)
    counts = ends - first
    at_top = values == np.repeat(top, counts)
    positions = np.where(at_top, np.arange(len(values)), len(values))
    return np.asarray(np.minimum.reduceat(positions, first), dtype=np.int64)


def _settle_written_climbs(
    items: list[MissionItem], first: int, count: int, flight: _FlightProfile,
    climb_deg: float, descent_deg: float, lon0: float, lat0: float, *, ardupilot: bool,
) -> tuple[list[MissionItem], _FlightProfile]:  # fmt: skip
    """Keep the climb limits on the altitudes and positions as written, not as computed.

    Written altitudes are float32 (ArduPilot: whole centimetres that survive its store,
    up to ~5 cm from the value) and positions degE7, so a leg of a few metres flown at
    the limit can come out a few tenths of a degree steeper in the file the vehicle
    gets. A forward pass raises waypoints a descent reaches too steeply, a backward pass
    raises those a climb leaves too steeply (each raise only eases its other leg), each
    to the lowest writable altitude that keeps the limit; the flight's steepest figures
    are then those of the written legs. Raising never costs clearance. A raised end of a
    split route's part shows in ``Mission.end_altitudes_m``, so :func:`build_missions`
    pins the junction there in both parts.
    """
    wp = items[first : first + count]
    lat = np.array([it.lat_deg for it in wp])
    lon = np.array([it.lon_deg for it in wp])
    alt = [it.alt_m for it in wp]
    xy = to_local_m(lon, lat, lon0, lat0)
    run = np.hypot(*np.diff(xy, axis=0).T)
    up = (lambda v: ardupilot_alt_m(v, at_least=True)) if ardupilot else float32_at_least
    fall, rise = math.tan(math.radians(descent_deg)), math.tan(math.radians(climb_deg))
    for k in range(count - 1):  # descents k -> k+1
        need = alt[k] - fall * float(run[k])
        if alt[k + 1] < need:
            alt[k + 1] = up(need)
    for k in range(count - 2, -1, -1):  # climbs k -> k+1
        need = alt[k + 1] - rise * float(run[k])
        if alt[k] < need:
            alt[k] = up(need)
    settled = [replace(it, alt_m=a) if a != it.alt_m else it for it, a in zip(wp, alt, strict=True)]
    items = [*items[:first], *settled, *items[first + count :]]
    angle = np.degrees(np.arctan2(np.diff(alt), np.maximum(run, 1e-9)))
    flight = replace(
        flight,
        steepest_climb_deg=float(max(0.0, angle.max(initial=0.0))),
        steepest_descent_deg=float(max(0.0, -angle.min(initial=0.0))),
    )
    return items, flight


def check_emittable(items: Sequence[MissionItem]) -> None:
    """Refuse items that must never reach a vehicle.

    Positional items must have finite, in-range latitude/longitude whose degE7 value is not 0
    (autopilots read 0 as "unset"), and a finite altitude.

    Raises
    ------
    InvalidWaypointError
        Naming the first offending item's index.
    """
    for seq, item in enumerate(items):
        if not item.is_positional:
            continue
        if round(item.lat_deg * 1e7) == 0 or round(item.lon_deg * 1e7) == 0:
            raise InvalidWaypointError(
                f"item {seq}: latitude/longitude of exactly 0 would read as 'unset' on the vehicle"
            )


def with_capacity(profile: VehicleProfile, capacity_items: int) -> VehicleProfile:
    """Return `profile` with another item capacity (e.g. a board with more storage)."""
    if capacity_items < 1:
        raise InvalidWaypointError(f"capacity_items must be >= 1, got {capacity_items}")
    return replace(profile, capacity_items=capacity_items)
