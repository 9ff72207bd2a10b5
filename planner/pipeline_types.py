"""The data that passes between the planning stages: requests, fields, results."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from planner.errors import InvalidInputError
from planner.params import SearchParams
from planner.types import FloatArray, frozen_copy


class Tactic(StrEnum):
    """Which terrain lines a route should follow."""

    COVERT = "covert"  # keep to the valleys: ridges repel
    SURVEIL = "surveil"  # keep to the ridges: valleys repel


class Method(StrEnum):
    """How the path is found."""

    AUTO = "auto"  # the paper's descent, falling back to the global planner if trapped
    POTENTIAL = "potential"  # the paper's steepest descent on the potential field
    GLOBAL = "global"  # least-cost path for the tactic's cost, cannot be trapped


@dataclass(frozen=True, eq=False)
class ObstacleFields:
    """Geodesic distance from every vertex to the ridge and to the valley lines.

    Attributes
    ----------
    ridge_distance_m, valley_distance_m : ndarray of shape (V,), float64
        Distance over the surface in metres; ``np.inf`` where no line is reachable
        (or there are no lines of that kind).
    height_above_m, depth_below_m : ndarray of shape (V,), float64
        How high the terrain (smoothed at the feature scale) stands above the lowest
        ground within 3 feature scales, and how deep it lies below the highest, metres
        (:func:`planner.report.height_above_surroundings_m`). On a ridge, its height
        there: what a route crossing it would show (it weights crossings, so routes
        use passes); in a valley, its depth.
    """

    ridge_distance_m: FloatArray
    valley_distance_m: FloatArray
    height_above_m: FloatArray
    depth_below_m: FloatArray

    def __post_init__(self) -> None:
        ridge = frozen_copy(self.ridge_distance_m, np.float64, (None,), "ridge_distance_m")
        n = (len(ridge),)
        valley = frozen_copy(self.valley_distance_m, np.float64, n, "valley_distance_m")
        object.__setattr__(self, "ridge_distance_m", ridge)
        object.__setattr__(self, "valley_distance_m", valley)
        for name in ("height_above_m", "depth_below_m"):
            object.__setattr__(self, name, frozen_copy(getattr(self, name), np.float64, n, name))

    def obstacle_m(self, tactic: Tactic) -> FloatArray:
        """Distance to the lines that repel under `tactic` (ridges for covert)."""
        return self.ridge_distance_m if tactic is Tactic.COVERT else self.valley_distance_m

    def preferred_m(self, tactic: Tactic) -> FloatArray:
        """Distance to the lines `tactic` seeks (valleys for covert)."""
        return self.valley_distance_m if tactic is Tactic.COVERT else self.ridge_distance_m


@dataclass(frozen=True, kw_only=True)
class PlanRequest:
    """One planning question on a prepared tile.

    Attributes
    ----------
    start_xy_m, goal_xy_m : (float, float)
        Local ENU (x, y) metres of the endpoints (see :meth:`planner.geo.LocalFrame.from_lonlat`).
    tactic : Tactic
    method : Method
    params : SearchParams
    no_go_xy_m : tuple of ndarray of shape (N, 2), float64
        Polygons (local ENU metres, closed or not) the path must not enter.
    """

    start_xy_m: tuple[float, float]
    goal_xy_m: tuple[float, float]
    tactic: Tactic = Tactic.COVERT
    method: Method = Method.AUTO
    params: SearchParams = field(default_factory=SearchParams)
    no_go_xy_m: tuple[FloatArray, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "tactic", Tactic(self.tactic))
        object.__setattr__(self, "method", Method(self.method))
        for name in ("start_xy_m", "goal_xy_m"):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != 2 or not all(np.isfinite(value)):
                raise InvalidInputError(f"{name} must be two finite numbers, got {value}")
            object.__setattr__(self, name, value)
        polygons = tuple(
            frozen_copy(p, np.float64, (None, 2), "no_go_xy_m") for p in self.no_go_xy_m
        )
        for polygon in polygons:
            if len(polygon) < 3 or not np.isfinite(polygon).all():
                raise InvalidInputError("a no-go polygon needs at least 3 finite corners")
        object.__setattr__(self, "no_go_xy_m", polygons)


@dataclass(frozen=True)
class PathReport:
    """Tactical figures of one path (all lengths in metres, along the surface).

    Two kinds of figure, and only the first grades a tactic (the second holds by
    construction, since the planner's cost is built from the same fields):

    - independent of the objective (:data:`INDEPENDENT_FIGURES`): length, climbs,
      slopes and the relative height (TPI) on the raw heights at a fixed radius;
    - sampled from the objective's own fields (:data:`OBJECTIVE_FIGURES`): the distances
      to the avoided and sought lines and the shares near them. They say what the
      planner did, not whether it hid the vehicle. None where the tile has no line of
      that kind.

    Attributes
    ----------
    length_m : float
    elevation_gain_m, elevation_loss_m : float
        Sums of the climbs and descents of the source terrain under the path.
    max_slope_deg : float
        Steepest terrain under the path: the largest slope of the source-terrain faces
        it crosses, degrees (what a slope limit bounds).
    max_grade_deg : float
        Steepest climb or descent along the path over any stretch of the slope window,
        degrees (at most ``max_slope_deg``: a path may cross a slope obliquely).
    mean_relative_height_m : float
        Topographic position index: the raw source height under the path minus the
        Gaussian-weighted mean raw height around it at ``relief_radius_m`` (negative:
        low ground), length-weighted mean.
    relief_radius_m : float
        The radius of that mean, metres (the same for a path and its baselines).
    min_obstacle_distance_m, mean_obstacle_distance_m : float or None
        Geodesic distance to the lines the tactic avoids (ridges for covert).
    mean_preferred_distance_m : float or None
        Geodesic distance to the lines the tactic seeks (valleys for covert).
    share_near_preferred, share_near_obstacle : float or None
        Fraction of the path length within ``near_m`` of the sought / avoided lines.
    near_m : float
        The distance those shares use (the keep-off ``rho_o``).
    """

    length_m: float
    elevation_gain_m: float
    elevation_loss_m: float
    max_slope_deg: float
    max_grade_deg: float
    mean_relative_height_m: float
    relief_radius_m: float
    min_obstacle_distance_m: float | None
    mean_obstacle_distance_m: float | None
    mean_preferred_distance_m: float | None
    share_near_preferred: float | None
    share_near_obstacle: float | None
    near_m: float

    def as_dict(self) -> dict[str, float | None]:
        """Return the figures as a JSON-ready dict, rounded to useful precision."""
        return {
            k: None if v is None or not np.isfinite(v) else round(float(v), 4)
            for k, v in self.__dict__.items()
        }


INDEPENDENT_FIGURES = (
    "length_m",
    "elevation_gain_m",
    "elevation_loss_m",
    "max_slope_deg",
    "max_grade_deg",
    "mean_relative_height_m",
)
"""Figures of :class:`PathReport` computed without the fields the planner optimised."""

OBJECTIVE_FIGURES = (
    "min_obstacle_distance_m",
    "mean_obstacle_distance_m",
    "mean_preferred_distance_m",
    "share_near_preferred",
    "share_near_obstacle",
)
"""Figures of :class:`PathReport` sampled from the planner's own line-distance fields."""


@dataclass(frozen=True, eq=False)
class PlannedPath:
    """A planned path and what it bought.

    Attributes
    ----------
    xyz_m : ndarray of shape (P, 3), float64
        Local ENU metres; ``z`` is the source terrain elevation under each point
        (metres above ``vertical_datum``). Starts at the start, ends at the goal.
    lon_deg, lat_deg : ndarray of shape (P,), float64
        WGS84; empty when the terrain has no georeference.
    vertical_datum : str
    method : Method
        POTENTIAL or GLOBAL: the method that produced this path.
    fallback_reason : str or None
        Why ``auto`` fell back to the global planner (None when it did not).
    report : PathReport
    baselines : dict of str to PathReport
        The same figures for ``"straight"`` (the straight line draped on the terrain),
        ``"shortest"`` (the plain shortest geodesic path over the surface) and, when the
        vehicle has limits, ``"shortest_within_limits"`` (the shortest path it may drive:
        the fair yardstick of what the tactic bought).
    baseline_xyz_m : dict of str to ndarray of shape (P_b, 3), float64
        The baselines' own paths, local ENU metres with the source terrain elevation
        (as ``xyz_m``), under the same keys as ``baselines`` (for profiles and pictures).
    """

    xyz_m: FloatArray
    lon_deg: FloatArray
    lat_deg: FloatArray
    vertical_datum: str
    method: Method
    fallback_reason: str | None
    report: PathReport
    baselines: dict[str, PathReport]
    baseline_xyz_m: dict[str, FloatArray] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """Return the method, fallback reason and reports as JSON-ready data."""
        return {
            "method": self.method.value,
            "fallback_reason": self.fallback_reason,
            "points": len(self.xyz_m),
            "vertical_datum": self.vertical_datum,
            "report": self.report.as_dict(),
            "baselines": {name: r.as_dict() for name, r in self.baselines.items()},
            "figures": {
                "independent_of_objective": list(INDEPENDENT_FIGURES),
                "sampled_from_objective": list(OBJECTIVE_FIGURES),
            },
        }
