"""MAVLink missions: vehicle-correct waypoint lists, mission files, and upload to autopilots.

Independent of the planner: :func:`build_mission` takes a path as lon/lat/alt arrays with a
named vertical datum and a vehicle profile. Only :mod:`mavlink.transfer` touches sockets and
clocks; everything else is pure.
"""

from mavlink.errors import (
    CapacityError,
    DatumError,
    FenceCapacityError,
    FenceRouteConflictError,
    InvalidFenceError,
    InvalidWaypointError,
    LinkError,
    MissionError,
    MissionFileError,
    MissionTimeoutError,
    ProtocolError,
    UnknownProfileError,
    VehicleRejectedError,
    VerificationError,
)
from mavlink.fence import (
    Fence,
    FenceCircle,
    FencePolygon,
    build_fence,
    corridor_fence,
    route_conflicts,
)
from mavlink.messages import diff_items, from_message, to_messages
from mavlink.mission import (
    ASSUMED_DATUM,
    PROFILES,
    Command,
    Frame,
    Mission,
    MissionItem,
    MissionOptions,
    VehicleProfile,
    build_mission,
    build_missions,
    get_profile,
    mission_datum,
    missions_summary,
)

__all__ = [
    "ASSUMED_DATUM",
    "PROFILES",
    "CapacityError",
    "Command",
    "DatumError",
    "Fence",
    "FenceCapacityError",
    "FenceCircle",
    "FencePolygon",
    "FenceRouteConflictError",
    "Frame",
    "InvalidFenceError",
    "InvalidWaypointError",
    "LinkError",
    "Mission",
    "MissionError",
    "MissionFileError",
    "MissionItem",
    "MissionOptions",
    "MissionTimeoutError",
    "ProtocolError",
    "UnknownProfileError",
    "VehicleProfile",
    "VehicleRejectedError",
    "VerificationError",
    "build_fence",
    "build_mission",
    "build_missions",
    "corridor_fence",
    "diff_items",
    "from_message",
    "get_profile",
    "mission_datum",
    "missions_summary",
    "route_conflicts",
    "to_messages",
]
