"""The data that passes between the planning stages: requests, fields, results."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from enum import StrEnum
from typing import Any, Literal, TypeAlias

import numpy as np

from planner.errors import InvalidInputError
from planner.motion import GroundMotion
from planner.params import ExposureParams, SearchParams
from planner.tactics import DEFAULT_TACTIC, LineKind, Tactic, tactic_spec
from planner.types import FloatArray, frozen_copy
from planner.visibility import Observer, RouteExposure


class Method(StrEnum):
    """How the path is found."""

    AUTO = "auto"  # the descent where it reaches at about the global path's cost, else global
    POTENTIAL = "potential"  # the paper's steepest descent on the potential field
    GLOBAL = "global"  # least-cost path for the tactic's cost, cannot be trapped


class Objective(StrEnum):
    """What the least-cost planner's tactical cost is weighed over."""

    LENGTH = "length"  # cost per metre driven (the paper's and the default)
    TIME = "time"  # cost per second driven, by the vehicle's speed model (ground vehicles)


Descent: TypeAlias = Literal["paper", "navigation"]
"""The descents a POTENTIAL path may come from, in the order they are tried."""

DESCENTS: tuple[Descent, ...] = ("paper", "navigation")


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
    ridge_open_m, valley_open_m : ndarray of shape (V,), float64, or None
        Distance to the same lines with their passes opened
        (:func:`planner.navigation.open_passes`), metres: what the descent's repulsion
        acts from. None: no pass was cut (or the caller did not compute them), the full
        distance stands.
    """

    ridge_distance_m: FloatArray
    valley_distance_m: FloatArray
    height_above_m: FloatArray
    depth_below_m: FloatArray
    ridge_open_m: FloatArray | None = None
    valley_open_m: FloatArray | None = None

    def __post_init__(self) -> None:
        ridge = frozen_copy(self.ridge_distance_m, np.float64, (None,), "ridge_distance_m")
        n = (len(ridge),)
        valley = frozen_copy(self.valley_distance_m, np.float64, n, "valley_distance_m")
        object.__setattr__(self, "ridge_distance_m", ridge)
        object.__setattr__(self, "valley_distance_m", valley)
        for name in ("height_above_m", "depth_below_m"):
            object.__setattr__(self, name, frozen_copy(getattr(self, name), np.float64, n, name))
        for name in ("ridge_open_m", "valley_open_m"):
            if getattr(self, name) is not None:
                object.__setattr__(
                    self, name, frozen_copy(getattr(self, name), np.float64, n, name)
                )

    def distance_m(self, lines: LineKind) -> FloatArray:
        """Distance (V,) to the ridge or to the valley lines, metres."""
        return self.ridge_distance_m if lines == "ridges" else self.valley_distance_m

    def obstacle_m(self, tactic: Tactic) -> FloatArray:
        """Distance to the lines that repel under `tactic` (its spec's ``avoids``)."""
        return self.distance_m(tactic_spec(tactic).avoids)

    def open_obstacle_m(self, tactic: Tactic) -> FloatArray:
        """Distance to the lines that repel under `tactic`, their passes opened (the descent's)."""
        ridges = tactic_spec(tactic).avoids == "ridges"
        opened = self.ridge_open_m if ridges else self.valley_open_m
        return opened if opened is not None else self.obstacle_m(tactic)

    def preferred_m(self, tactic: Tactic) -> FloatArray:
        """Distance to the lines `tactic` seeks (its spec's ``seeks``)."""
        return self.distance_m(tactic_spec(tactic).seeks)

    def relief_m(self, tactic: Tactic) -> FloatArray:
        """How much a crossing of the avoided lines shows (V,), metres.

        The height above the surroundings where ridges are avoided, the depth below
        them where valleys are.
        """
        avoids = tactic_spec(tactic).avoids
        return self.height_above_m if avoids == "ridges" else self.depth_below_m


MAX_OBSERVERS = 64
"""Observers a request may give (each costs a viewshed of the tile)."""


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
    observers : tuple of Observer
        People or sensors the route should stay out of sight of (local ENU metres). A
        covert route's cost adds their sight (:mod:`planner.exposure`); every report
        gives the exposure to each of them.
    exposure : ExposureParams
        Vehicle height, curvature, the random observers of the grade, the cost weight.
    motion : GroundMotion or None
        A ground vehicle's speed and energy model: every report then gives the
        estimated time and energy of its route. None (aircraft): no estimate.
    objective : Objective
        ``length``: the least-cost planner weighs the tactic's cost per metre; ``time``:
        per second at the speed `motion` gives each chord's grade (needs `motion`).
    """

    start_xy_m: tuple[float, float]
    goal_xy_m: tuple[float, float]
    tactic: Tactic = DEFAULT_TACTIC
    method: Method = Method.AUTO
    params: SearchParams = field(default_factory=SearchParams)
    no_go_xy_m: tuple[FloatArray, ...] = ()
    observers: tuple[Observer, ...] = ()
    exposure: ExposureParams = field(default_factory=ExposureParams)
    motion: GroundMotion | None = None
    objective: Objective = Objective.LENGTH

    def __post_init__(self) -> None:
        object.__setattr__(self, "tactic", Tactic(self.tactic))
        object.__setattr__(self, "method", Method(self.method))
        object.__setattr__(self, "objective", Objective(self.objective))
        if self.objective is Objective.TIME and self.motion is None:
            raise InvalidInputError("objective time needs a ground vehicle's speed model")
        if self.objective is Objective.TIME and self.method is Method.POTENTIAL:
            raise InvalidInputError(
                "the potential descent has no term for travel time; use method auto or global"
            )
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
        object.__setattr__(self, "observers", tuple(self.observers))
        if len(self.observers) > MAX_OBSERVERS:
            raise InvalidInputError(
                f"at most {MAX_OBSERVERS} observers per plan, got {len(self.observers)}"
            )


@dataclass(frozen=True)
class PathReport:
    """Tactical figures of one path (all lengths in metres, along the surface).

    Two kinds of figure, and only the first grades a tactic (the second holds by
    construction, since the planner's cost is built from the same fields):

    - independent of the objective (:data:`INDEPENDENT_FIGURES`): length, climbs,
      slopes, the relative height (TPI) on the raw heights at a fixed radius, and the
      exposure: what observers see of the route by line of sight on the raw heights;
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
    exposure : RouteExposure or None
        What the seeded random observers of the grade see of the route
        (:func:`planner.exposure.random_observers`); None when the grade is off.
    observer_exposure : RouteExposure or None
        What the observers given with the request see; None when none were given.
    travel_time_s, energy_wh : float or None
        The ground vehicle's estimated driving time (s) and the energy it draws (Wh)
        under the request's speed and energy model (:mod:`planner.motion`), on the raw
        heights; None without a model (aircraft).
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
    exposure: RouteExposure | None = None
    observer_exposure: RouteExposure | None = None
    travel_time_s: float | None = None
    energy_wh: float | None = None

    def as_dict(self) -> dict[str, float | None]:
        """Return the figures as a flat JSON-ready dict, rounded to useful precision.

        The exposures appear as ``exposure_*`` (random observers) and ``observers_*``
        (given observers) figures, None when not measured.
        """
        out: dict[str, float | None] = {
            k: None if v is None or not np.isfinite(v) else round(float(v), 4)
            for k, v in self.__dict__.items()
            if k not in ("exposure", "observer_exposure")
        }
        for prefix, exposure in (
            ("exposure", self.exposure),
            ("observers", self.observer_exposure),
        ):
            out[f"{prefix}_seen_share"] = (
                None if exposure is None else round(exposure.seen_share, 4)
            )
            out[f"{prefix}_mean_observer_share"] = (
                None if exposure is None else round(exposure.mean_observer_share, 4)
            )
            out[f"{prefix}_longest_m"] = (
                None if exposure is None else round(exposure.longest_exposed_m, 1)
            )
        return out


INDEPENDENT_FIGURES = (
    "length_m",
    "elevation_gain_m",
    "elevation_loss_m",
    "max_slope_deg",
    "max_grade_deg",
    "mean_relative_height_m",
    "exposure_seen_share",
    "exposure_mean_observer_share",
    "exposure_longest_m",
    "observers_seen_share",
    "observers_mean_observer_share",
    "observers_longest_m",
    "travel_time_s",
    "energy_wh",
)
"""Figures of :class:`PathReport` computed without the fields the planner optimised.

``travel_time_s`` and ``energy_wh`` come from the vehicle model alone; under objective
time the least-cost planner weighs that same time (times the tactic's cost), so then
the travel time says what the planner bought, like the length does under objective
length.

The ``observers_*`` figures grade against observers the covert cost avoided, so for a
covert plan with observers they measure that the planner did what it was asked. The
``exposure_*`` figures are line of sight to random observers the planner never saw: the
covert cost weighs a visibility index from a lattice of other observers over the whole
tile (:func:`planner.exposure.tile_visibility`), so the grade measures the same kind of
thing it aims at, on held-out observers, not a field it optimised."""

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
        Why the path came from the global planner (None when it did not): why the last
        descent tried failed, that its route cost too much (``auto``), or that observers
        were given.
    descent : {"paper", "navigation"} or None
        Which descent made a POTENTIAL path: ``"paper"``, the paper's potentials as they
        are; ``"navigation"``, the same potentials with the passes opened and the goal
        distance measured around the walls (:mod:`planner.navigation`). None for GLOBAL.
    descent_note : str or None
        Why the paper's plain descent did not make the path, when it did not; and, for a
        descent route ``auto`` kept, what it cost against the least-cost path.
    report : PathReport
    baselines : dict of str to PathReport
        The same figures for ``"straight"`` (the straight line draped on the terrain),
        ``"shortest"`` (the plain shortest path over the surface, on the planner's chord
        graph with every chord open, straightened as the route is) and, when the
        vehicle has limits, ``"shortest_within_limits"`` (the shortest path it may drive:
        the fair yardstick of what the tactic bought).
    baseline_xyz_m : dict of str to ndarray of shape (P_b, 3), float64
        The baselines' own paths, local ENU metres with the source terrain elevation
        (as ``xyz_m``), under the same keys as ``baselines`` (for profiles and pictures).
    observers : tuple of Observer
        The observers given with the request (graded, and avoided by a covert route).
    random_observers : tuple of Observer
        The seeded random observers of the exposure grade.
    exposure_params : ExposureParams
        How exposure was measured.
    observers_lonlat : ndarray of shape (M + R, 2), float64
        WGS84 (lon, lat) of the given then the random observers; empty without a
        georeference.
    motion : GroundMotion or None
        The ground vehicle's model the reports were timed with; its speeds along the
        path set a rover mission's speed changes.
    objective : Objective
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
    observers: tuple[Observer, ...] = ()
    random_observers: tuple[Observer, ...] = ()
    exposure_params: ExposureParams = field(default_factory=ExposureParams)
    observers_lonlat: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    descent: Descent | None = None
    descent_note: str | None = None
    motion: GroundMotion | None = None
    objective: Objective = Objective.LENGTH

    def exposure_summary(self) -> dict[str, Any]:
        """Return who was looking and what each saw of each route, JSON-ready."""
        params = self.exposure_params
        n_given = len(self.observers)
        lonlat = self.observers_lonlat

        def describe(observers: tuple[Observer, ...], offset: int) -> list[dict[str, Any]]:
            out = []
            for i, o in enumerate(observers):
                item: dict[str, Any] = {
                    "label": o.label,
                    "x_m": round(o.xy_m[0], 2),
                    "y_m": round(o.xy_m[1], 2),
                    "eye_m": o.eye_m,
                    "range_m": o.range_m,
                }
                if len(lonlat):
                    item["lon"] = round(float(lonlat[offset + i, 0]), 7)
                    item["lat"] = round(float(lonlat[offset + i, 1]), 7)
                out.append(item)
            return out

        def routes(key: str) -> dict[str, Any]:
            out: dict[str, Any] = {}
            for name, report in (("path", self.report), *self.baselines.items()):
                exposure = getattr(report, key)
                if exposure is not None:
                    out[name] = exposure.as_dict(per_observer=key == "observer_exposure")
                    if name == "path":
                        out[name]["stretches_m"] = [
                            [round(a, 1), round(b, 1)] for a, b in exposure.stretches_m
                        ]
            return out

        straight = self.baselines.get("straight")
        ratios: dict[str, float | None] = {}
        for key, label in (("exposure", "random"), ("observer_exposure", "given")):
            mine = getattr(self.report, key)
            theirs = getattr(straight, key) if straight is not None else None
            if mine is None or theirs is None:
                continue
            ratios[label] = (
                round(mine.seen_share / theirs.seen_share, 4) if theirs.seen_share > 0 else None
            )
        return {
            "target_m": params.target_m,
            "curvature_coefficient": params.curvature_coefficient,
            "random_observers": {
                "count": len(self.random_observers),
                "seed": params.random_seed,
                "eye_m": params.random_eye_m,
                "range_m": params.random_range_m,
                "placement": (
                    f"uniform on valid ground within {params.random_spread:g} x the straight "
                    "distance of the straight line between start and goal"
                ),
                "observers": describe(self.random_observers, n_given),
            },
            "given_observers": describe(self.observers, 0),
            "random": routes("exposure"),
            "given": routes("observer_exposure"),
            "path_vs_straight_seen_share": ratios,
        }

    def summary(self) -> dict[str, Any]:
        """Return the method, fallback reason and reports as JSON-ready data."""
        return {
            "method": self.method.value,
            "descent": self.descent,
            "descent_note": self.descent_note,
            "fallback_reason": self.fallback_reason,
            "objective": self.objective.value,
            "motion": None if self.motion is None else asdict(self.motion),
            "points": len(self.xyz_m),
            "vertical_datum": self.vertical_datum,
            "report": self.report.as_dict(),
            "baselines": {name: r.as_dict() for name, r in self.baselines.items()},
            "exposure": self.exposure_summary(),
            "figures": {
                "independent_of_objective": list(INDEPENDENT_FIGURES),
                "sampled_from_objective": list(OBJECTIVE_FIGURES),
            },
        }
