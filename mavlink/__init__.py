"""MAVLink missions: vehicle-correct waypoint lists, mission files, and upload to autopilots.

Independent of the planner: :func:`build_mission` takes a path as lon/lat/alt arrays with a
named vertical datum and a vehicle profile. Only :mod:`mavlink.transfer` touches sockets and
clocks; everything else is pure.
"""

from mavlink.errors import (
    CapacityError,
    DatumError,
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
    "Frame",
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
    "build_mission",
    "build_missions",
    "diff_items",
    "from_message",
    "get_profile",
    "mission_datum",
    "missions_summary",
    "to_messages",
]
