"""A plan's vehicle model: the ground vehicle's speed and energy, for the CLI and the API alike.

The planner knows no autopilot profile and the mission builder no terrain: this module
joins them. A rover drives at its mission speed (the options') or its profile's cruise
speed on flat ground; the rest of the model (:class:`planner.motion.GroundMotion`) has
documented defaults, each overridable. Aircraft get no ground model.
"""

from __future__ import annotations

from mavlink import VehicleProfile, get_profile
from planner.errors import InvalidInputError
from planner.motion import GroundMotion
from planner.pipeline_types import Objective

DEFAULT_GROUND_SPEED_M_S = get_profile("ardupilot-rover").cruise_speed_m_s
"""Top speed of a ground vehicle planned without a profile: ArduRover's WP_SPEED default."""

MOTION_FIELDS = ("decay", "fastest_grade", "mass_kg", "rolling_resistance", "efficiency",
                 "regeneration")  # fmt: skip
"""The model's parameters besides the top speed, as :class:`GroundMotion` names them."""


def ground_motion(
    profile: VehicleProfile | None,
    *,
    top_speed_m_s: float | None = None,
    mission_speed_m_s: float | None = None,
    objective: Objective | str = Objective.LENGTH,
    **overrides: float | None,
) -> GroundMotion | None:
    """Return the speed and energy model of a plan, or None for an aircraft.

    Parameters
    ----------
    profile : VehicleProfile or None
        The vehicle; None plans for a ground vehicle (the CLI without ``--vehicle``).
    top_speed_m_s : float, optional
        Flat-ground speed, m/s; None: `mission_speed_m_s` when it is > 0, else the
        profile's cruise speed (:data:`DEFAULT_GROUND_SPEED_M_S` without a profile).
    objective : Objective
        ``time`` is refused for an aircraft (it has no ground speed model).
    **overrides
        Any of :data:`MOTION_FIELDS`; None keeps the default.

    Raises
    ------
    InvalidInputError
        Objective time for an aircraft, or a parameter out of range.
    """
    if profile is not None and profile.is_aircraft:
        if Objective(objective) is Objective.TIME:
            raise InvalidInputError(
                f"objective time is for ground vehicles; {profile.name} flies (use length)"
            )
        return None
    unknown = set(overrides) - set(MOTION_FIELDS)
    if unknown:
        raise InvalidInputError(f"unknown motion parameters: {', '.join(sorted(unknown))}")
    if top_speed_m_s is None:
        if mission_speed_m_s is not None and mission_speed_m_s > 0:
            top_speed_m_s = mission_speed_m_s
        else:
            top_speed_m_s = (
                DEFAULT_GROUND_SPEED_M_S if profile is None else profile.cruise_speed_m_s
            )
    given = {name: float(v) for name, v in overrides.items() if v is not None}
    return GroundMotion(top_speed_m_s=float(top_speed_m_s), **given)
