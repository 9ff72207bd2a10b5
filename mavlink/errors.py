"""Typed mission failures, each with a stable ``code`` shown to CLI and API clients.

Mirrors :mod:`planner.errors`: clients switch on ``code``, so a code never changes meaning
once released. Messages are one line, for humans.
"""

from __future__ import annotations

from typing import ClassVar


class MissionError(Exception):
    """Base of all mission failures; ``code`` is stable and shown to clients."""

    code: ClassVar[str] = "mission_error"


class InvalidWaypointError(MissionError, ValueError):
    """Input that cannot become a mission: NaN or out-of-range positions, bad options, ..."""

    code = "invalid_waypoint"


class DatumError(InvalidWaypointError):
    """The altitude datum cannot be converted to the frame the mission needs.

    Raised for an unknown datum name, or for absolute (AMSL) altitudes asked of heights on
    the WGS84 ellipsoid without a geoid offset.
    """

    code = "unsupported_datum"


class UnknownProfileError(InvalidWaypointError):
    """No vehicle profile has this name."""

    code = "unknown_vehicle_profile"


class MissionFileError(MissionError, ValueError):
    """A mission file (QGC WPL, .plan) that cannot be read: wrong header, bad columns, ..."""

    code = "invalid_mission_file"


class CapacityError(MissionError):
    """The mission needs more items than the vehicle can store."""

    code = "mission_too_large"

    def __init__(self, items: int, capacity: int, hint: str = "") -> None:
        detail = f"; {hint}" if hint else ""
        super().__init__(f"mission needs {items} items but the vehicle holds {capacity}{detail}")
        self.items = items
        self.capacity = capacity


class LinkError(MissionError):
    """The MAVLink connection cannot be opened or is broken (bad address, refused, closed)."""

    code = "link_error"


class MissionTimeoutError(MissionError):
    """The vehicle stopped answering: every retry of one protocol step timed out."""

    code = "timeout"

    def __init__(self, stage: str, waited_s: float, attempts: int, transfers: int = 1) -> None:
        restarted = f"; the transfer was started {transfers} times" if transfers > 1 else ""
        super().__init__(
            f"no answer from the vehicle to {stage} after {attempts} attempts ({waited_s:.1f} s)"
            + restarted
        )
        self.stage = stage
        self.waited_s = waited_s
        self.attempts = attempts
        self.transfers = transfers


class ProtocolError(MissionError):
    """The peer broke the mission protocol (answer of the wrong kind, impossible count, ...)."""

    code = "protocol_error"


class VehicleRejectedError(ProtocolError):
    """The vehicle (or GCS peer) ended the operation with a MISSION_ACK error.

    ``result`` is the MAV_MISSION_RESULT name, e.g. ``"MAV_MISSION_NO_SPACE"``, and ``value``
    its number.
    """

    code = "vehicle_rejected"

    def __init__(self, result: str, value: int, description: str, stage: str) -> None:
        reason = f" ({description})" if description else ""
        super().__init__(f"vehicle rejected the {stage} with {result}{reason}")
        self.result = result
        self.value = value
        self.stage = stage


class VerificationError(MissionError):
    """The mission read back from the vehicle differs from the one uploaded."""

    code = "verification_failed"

    def __init__(
        self, differences: list[str], lead: str = "read-back differs from the upload"
    ) -> None:
        shown = "; ".join(differences[:3])
        more = f" (+{len(differences) - 3} more)" if len(differences) > 3 else ""
        super().__init__(f"{lead}: {shown}{more}")
        self.differences = differences


class UnconfirmedUploadError(VerificationError):
    """The vehicle never acknowledged the upload, and what it holds is not what was sent."""

    code = "upload_unconfirmed"

    def __init__(self, differences: list[str], transfers: int) -> None:
        super().__init__(
            differences,
            f"the vehicle never acknowledged the upload ({transfers} transfers) and its "
            "mission differs",
        )
        self.transfers = transfers


class InvalidFenceError(InvalidWaypointError):
    """A fence shape that cannot be sent: fewer than 3 distinct vertices, a bad radius, ..."""

    code = "invalid_fence"


class FenceCapacityError(MissionError):
    """The fence needs more than the vehicle's autopilot stores (items, bytes or vertices)."""

    code = "fence_too_large"

    def __init__(self, needed: int, limit: int, unit: str, hint: str = "") -> None:
        detail = f"; {hint}" if hint else ""
        super().__init__(f"the fence needs {needed} {unit} but the vehicle holds {limit}{detail}")
        self.needed = needed
        self.limit = limit
        self.unit = unit


class FenceRouteConflictError(MissionError):
    """The mission's own legs would breach the fence: the vehicle would abort its route."""

    code = "fence_blocks_route"
