"""Wire models of the REST API (one per direction) and the only bridge to domain types.

``…Create`` models are what clients send, ``…Public`` what they get back. Their limits
mirror the planner's own validation, so an out-of-range parameter is a 422 that names
the field before any job is queued. The converters at the bottom (``*_to_domain``,
``*_public``) are the only code that knows both the wire and the planner/mavlink types.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from datetime import UTC, datetime
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, WithJsonSchema, field_validator

from mavlink import PROFILES, Frame, MissionOptions, mission_datum
from planner import LocalFrame
from planner.errors import InvalidInputError
from planner.geo import parse_crs
from planner.motion import GroundMotion
from planner.params import (
    ExposureParams,
    FeatureParams,
    MeshParams,
    SearchParams,
    vehicle_max_slope_deg,
)
from planner.pipeline_types import MAX_OBSERVERS, Method, Objective, PlanRequest
from planner.rally import MAX_RALLY_POINTS
from planner.tactics import DEFAULT_TACTIC, TACTICS, LineKind, Tactic, tactic_help
from planner.visibility import Observer
from service.route_missions import FenceOptions
from service.storage.store import PlanRecord, PlanResult, TileRecord
from service.vehicles import MOTION_FIELDS, ground_motion

_FEATURES = FeatureParams()  # defaults the wire models repeat by reference, not by hand
_SEARCH = SearchParams()
_EXPOSURE = ExposureParams()
_MISSION = MissionOptions(vertical_datum="unknown")


class _Wire(BaseModel):
    """Base of request models: unknown fields are errors, NaN and infinity are refused."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


# -- shared pieces -----------------------------------------------------------------------


def _known_profile(value: str) -> str:
    if value not in PROFILES:
        raise ValueError(f"unknown vehicle profile {value!r}; choose one of {', '.join(PROFILES)}")
    return value


ProfileName = Annotated[
    str,
    AfterValidator(_known_profile),
    WithJsonSchema({"type": "string", "enum": sorted(PROFILES)}),
]
Position = Annotated[
    tuple[float, float],
    Field(description="(lon, lat) degrees, or (x, y) in the tile's CRS or local metres"),
]
Polygon = Annotated[list[Position], Field(min_length=3, max_length=2000)]


class Problem(BaseModel):
    """RFC 9457 problem details (``application/problem+json``)."""

    type: str = Field(description="URI naming the problem kind: urn:ridgevalley:problem:<code>")
    title: str
    status: int
    detail: str
    code: str = Field(description="stable machine-readable code (the planner's error codes too)")
    instance: str | None = None
    errors: list[FieldError] | None = Field(
        default=None, description="for 422 validation errors: each offending field"
    )


class FieldError(BaseModel):
    """One invalid field of a request."""

    field: str = Field(description="dotted location, e.g. body.search.zeta or query.limit")
    message: str


# -- tiles -------------------------------------------------------------------------------


class Bounds(BaseModel):
    """(west, south, east, north) of the data footprint, WGS84 degrees."""

    west: float
    south: float
    east: float
    north: float


class ElevationRange(BaseModel):
    """Elevation statistics over valid data, metres above the vertical datum."""

    min: float
    max: float
    mean: float


class TileUpdate(_Wire):
    """What an operator may change about a stored tile."""

    name: str = Field(
        min_length=1,
        max_length=255,
        pattern=r"\S",
        description="display name (the tile is still read as it was uploaded)",
    )

    @field_validator("name")
    @classmethod
    def _printable(cls, value: str) -> str:
        # control characters (NUL included: the schema's pattern engine stops at it)
        # break lists, file names and pictures
        if any(ord(ch) < 32 or ord(ch) == 127 for ch in value):
            raise ValueError("the name must not hold control characters")
        return value


class TilePublic(BaseModel):
    """A stored terrain tile and its metadata."""

    id: str = Field(description="hash of the file bytes and of how they are read")
    name: str
    content_sha256: str
    size_bytes: int
    created_at: datetime
    format: str
    crs: str | None = Field(description="horizontal CRS of the source data")
    vertical_datum: str
    size: dict[str, int] = Field(description="{rows, cols} for rasters, {vertices, faces} for TINs")
    resolution_m: dict[str, float]
    bounds_lonlat: Bounds | None
    elevation_m: ElevationRange
    nodata_fraction: float
    local_frame: str | None = Field(description="PROJ string of the local ENU frame")
    notes: list[str]
    links: dict[str, str]


class TileList(BaseModel):
    """A page of tiles, newest first."""

    items: list[TilePublic]
    total: int


# -- plans -------------------------------------------------------------------------------


class MeshParamsIn(_Wire):
    """How the terrain becomes the analysis mesh (see ``planner.params.MeshParams``)."""

    smooth_m: float | None = Field(
        default=None,
        ge=0,
        le=10_000,
        description="Gaussian smoothing of the planning mesh, metres; null: one cell "
        "(the lines' feature scale is features.feature_scale_m)",
    )
    simplify_m: float | None = Field(
        default=None,
        ge=0,
        le=1_000,
        description="TIN vertical error bound, metres (0.1 or more); null: 5 for rasters "
        "over a million cells (as the CLI), else the full grid; 0: the full grid",
    )

    @field_validator("simplify_m")
    @classmethod
    def _sensible_simplify(cls, value: float | None) -> float | None:
        # a TIN finer than a decimetre is the full grid at many times its memory
        if value is not None and 0 < value < 0.1:
            raise ValueError("simplify_m must be 0 (the full grid) or at least 0.1 m")
        return value


class FeatureParamsIn(_Wire):
    """Which ridge and valley lines count (see ``planner.params.FeatureParams``)."""

    feature_scale_m: float | None = Field(
        default=None,
        ge=1,
        le=100_000,
        description="Gaussian smoothing in metres at which the lines are found; null: "
        "chosen from the terrain (automatic scale selection: the width of its main ridges)",
    )
    min_height_m: float = Field(
        default=_FEATURES.min_height_m,
        ge=0,
        le=10_000,
        description="salience: height of the smallest ridge/valley that counts, metres",
    )
    min_length_scales: float = Field(default=_FEATURES.min_length_scales, ge=0, le=1_000)
    border_scales: float = Field(default=_FEATURES.border_scales, ge=0, le=100)
    rings: int = Field(default=_FEATURES.rings, ge=1, le=3)
    join_distance_edges: float = Field(default=_FEATURES.join_distance_edges, ge=0, le=1_000)
    join_angle_deg: float = Field(default=_FEATURES.join_angle_deg, ge=0, le=90)


class SearchParamsIn(_Wire):
    """Potentials, descent and vehicle limits (see ``planner.params.SearchParams``)."""

    zeta: float = Field(default=_SEARCH.zeta, ge=0, le=1)
    eta: float | None = Field(default=None, ge=0, le=1)
    keep_off_m: float | None = Field(
        default=None,
        ge=1,
        le=1_000_000,
        description="reach of the repulsion from the avoided lines, metres; null: "
        "keep_off_scales x the tile's feature scale",
    )
    keep_off_scales: float = Field(default=_SEARCH.keep_off_scales, ge=0.05, le=100)
    transition_m: float | None = Field(
        default=None, ge=1, le=1_000_000, description="d, metres; null: 2.5 keep-off"
    )
    step_m: float | None = Field(
        default=None,
        ge=0.5,
        le=100_000,
        description="descent step, metres (0.5 or more); null: keep-off / 40",
    )
    relief_radius_m: float | None = Field(
        default=None,
        ge=10,
        le=1_000_000,
        description="radius of the report's relative height (TPI), metres; null: 3 feature scales",
    )
    clamp: float = Field(default=_SEARCH.clamp, ge=1e-6, lt=1)
    max_slope_deg: float | None = Field(
        default=None,
        gt=0,
        le=90,
        description="steepest ground along the path, degrees; null: 25 for ground vehicles, "
        "90 (no limit) for aircraft profiles",
    )
    feature_weight: float = Field(default=_SEARCH.feature_weight, ge=0, le=10_000)
    pass_weight: float = Field(
        default=_SEARCH.pass_weight,
        ge=0,
        le=1_000,
        description="how much more crossing an avoided line costs where it stands high "
        "(routes cross ridges at saddles); 0: the same everywhere",
    )
    preference: float = Field(default=_SEARCH.preference, ge=0, le=1_000)
    max_steps_factor: float = Field(default=_SEARCH.max_steps_factor, ge=1, le=100)


class MissionOptionsIn(_Wire):
    """How the path becomes a vehicle mission (see ``mavlink.MissionOptions``)."""

    clearance_m: float | None = Field(
        default=None, gt=0, le=10_000, description="aircraft height above terrain"
    )
    frame: Literal["relative", "amsl", "terrain"] | None = None
    tolerance_m: float = Field(default=_MISSION.tolerance_m, gt=0, le=10_000)
    max_tolerance_m: float = Field(
        default=_MISSION.max_tolerance_m,
        gt=0,
        le=10_000,
        description="how far the tolerance may be raised to fit the vehicle; beyond it the "
        "route is split into consecutive missions (`result.missions`)",
    )
    capacity_items: int | None = Field(
        default=None,
        ge=4,
        le=100_000,
        description="the vehicle's item capacity (default: the profile's)",
    )
    speed_m_s: float | None = Field(default=None, ge=0, le=300)
    finish: Literal["none", "rtl", "land"] | None = None
    hold_s: float = Field(default=_MISSION.hold_s, ge=0, le=86_400)
    geoid_offset_m: float | None = Field(default=None, ge=-200, le=200)
    max_climb_deg: float | None = Field(
        default=None, gt=0, le=90, description="aircraft: steepest climb (default: the profile's)"
    )
    max_descent_deg: float | None = Field(
        default=None, gt=0, le=90, description="aircraft: steepest descent (default: the profile's)"
    )
    turn_radius_m: float | None = Field(
        default=None,
        ge=0,
        le=10_000,
        description="fixed wing: turn radius, metres (default: the profile's, from cruise speed "
        "and bank limit; 0: no turn check); sharper corners are rounded to it",
    )


class FenceIn(_Wire):
    """The geofence sent with the mission (see ``service.route_missions.FenceOptions``)."""

    enabled: bool = Field(
        default=True,
        description="every no_go polygon becomes an exclusion fence of the mission (in its "
        ".plan's geoFence and the fence download); false: no fence",
    )
    corridor_m: float | None = Field(
        default=None,
        gt=0,
        le=100_000,
        description="also fence the vehicle into its route: an inclusion polygon, the "
        "route's convex hull grown by this many metres",
    )


class ObserverIn(_Wire):
    """Somebody the route should stay out of sight of.

    Give ``lon`` and ``lat`` (WGS84 degrees) when the request's ``coordinates`` is
    ``lonlat``, else ``x`` and ``y`` (the tile's CRS for ``tile``, local metres for
    ``local``), like the endpoints.
    """

    lon: float | None = Field(default=None, ge=-180, le=180)
    lat: float | None = Field(default=None, ge=-90, le=90)
    x: float | None = None
    y: float | None = None
    eye_m: float = Field(
        default=_EXPOSURE.random_eye_m, ge=0, le=10_000, description="eye height above ground"
    )
    range_m: float | None = Field(
        default=None, gt=0, le=1_000_000, description="how far they see; null: unlimited"
    )
    label: str | None = Field(default=None, max_length=100)

    def position(self, coordinates: str, where: str) -> tuple[float, float]:
        """Return the position in the request's `coordinates` mode.

        Raises
        ------
        InvalidInputError
            The pair the mode needs is missing (or the other one is given).
        """
        lonlat = (self.lon, self.lat)
        xy = (self.x, self.y)
        want, other = (lonlat, xy) if coordinates == "lonlat" else (xy, lonlat)
        names = "lon and lat" if coordinates == "lonlat" else "x and y"
        if want[0] is None or want[1] is None or other != (None, None):
            raise InvalidInputError(f"{where}: give {names} (coordinates is {coordinates!r})")
        return float(want[0]), float(want[1])


class ViewshedQuery(_Wire):
    """One observer whose view the page shades (``GET /v1/tiles/{id}/viewshed.png``)."""

    lon: float = Field(ge=-180, le=180, description="WGS84 longitude, degrees")
    lat: float = Field(ge=-90, le=90, description="WGS84 latitude, degrees")
    # the same limits as a plan's observers (ObserverIn)
    eye_m: float = Field(
        default=_EXPOSURE.random_eye_m, ge=0, le=10_000, description="eye height above ground"
    )
    range_m: float | None = Field(
        default=None, gt=0, le=1_000_000, description="how far they see; null: unlimited"
    )
    vehicle_height_m: float = Field(
        default=_EXPOSURE.target_m, ge=0, le=10_000, description="what the observer must see"
    )


class ExposureIn(_Wire):
    """How exposure is measured and weighed (see ``planner.params.ExposureParams``)."""

    vehicle_height_m: float = Field(
        default=_EXPOSURE.target_m, ge=0, le=10_000, description="what observers must see"
    )
    curvature_coefficient: float = Field(
        default=_EXPOSURE.curvature_coefficient,
        ge=0,
        le=1,
        description="Earth curvature and refraction, GDAL's 1 - k (0: off; 0.85714: visible light)",
    )
    random_observers: int = Field(
        default=_EXPOSURE.random_count,
        ge=0,
        le=256,
        description="seeded random observers that grade every route (0: no grade)",
    )
    random_seed: int = Field(default=_EXPOSURE.random_seed, ge=0, le=2**31 - 1)
    random_eye_m: float = Field(default=_EXPOSURE.random_eye_m, ge=0, le=10_000)
    random_range_m: float = Field(default=_EXPOSURE.random_range_m, gt=0, le=1_000_000)
    weight: float = Field(
        default=_EXPOSURE.weight,
        ge=0,
        le=10_000,
        description="covert: extra cost per metre where every given observer sees the route",
    )
    visibility_weight: float = Field(
        default=_EXPOSURE.visibility_weight,
        ge=0,
        le=10_000,
        description="covert: extra cost per metre on ground everyone nearby overlooks "
        "(the tile's visibility index); 0: valleys and ridges only, as in the paper",
    )
    margin_cells: int = Field(
        default=_EXPOSURE.margin_cells,
        ge=0,
        le=50,
        description="covert with observers: cells within this many cells of a seen cell "
        "cost as seen, so the route keeps off the edge of a viewshed",
    )


_MOTION = GroundMotion(top_speed_m_s=1.0)  # the documented defaults of the other fields


class MotionIn(_Wire):
    """A ground vehicle's speed and energy model (see ``planner.motion.GroundMotion``).

    Speed by grade ``g``: ``top_speed * min(1, exp(-decay (|g - fastest_grade| -
    |fastest_grade|)))`` (Tobler's curve, capped); energy: ``mass g0 (rolling_resistance
    run + rise) / efficiency`` per stretch, ``regeneration`` of the braking work back on
    steep descents. Every report then gives ``travel_time_s`` and ``energy_wh``. Ignored
    for aircraft profiles.
    """

    top_speed_m_s: float | None = Field(
        default=None,
        gt=0,
        le=100,
        description="speed on flat ground, m/s; null: mission.speed_m_s, else the profile's "
        "cruise speed",
    )
    decay: float = Field(default=_MOTION.decay, ge=0, lt=100, description="Tobler: 3.5")
    fastest_grade: float = Field(default=_MOTION.fastest_grade, gt=-1, le=0)
    mass_kg: float = Field(default=_MOTION.mass_kg, gt=0, le=1_000_000)
    rolling_resistance: float = Field(
        default=_MOTION.rolling_resistance,
        ge=0,
        lt=1,
        description="0.02-0.05 tracks, 0.05-0.1 grass, 0.1-0.3 sand or mud",
    )
    efficiency: float = Field(
        default=_MOTION.efficiency, gt=0, le=1, description="battery to wheel"
    )
    regeneration: float = Field(
        default=_MOTION.regeneration, ge=0, lt=1, description="share of braking work recovered"
    )


class PlanCreate(_Wire):
    """A planning request on an uploaded tile."""

    tile_id: str = Field(min_length=1, max_length=128)
    start: Position
    goal: Position
    coordinates: Literal["lonlat", "tile", "local"] = Field(
        default="lonlat",
        description="lonlat: WGS84 (lon, lat) degrees; tile: (x, y) in the tile's source CRS; "
        "local: the tile's local ENU metres",
    )
    tactic: Tactic = Field(default=DEFAULT_TACTIC, description=tactic_help())
    method: Literal["auto", "potential", "global"] = "auto"
    profile: ProfileName = Field(default="ardupilot-rover", description="vehicle profile")
    mesh: MeshParamsIn = Field(default_factory=MeshParamsIn)
    features: FeatureParamsIn = Field(default_factory=FeatureParamsIn)
    search: SearchParamsIn = Field(default_factory=SearchParamsIn)
    mission: MissionOptionsIn = Field(default_factory=MissionOptionsIn)
    no_go: list[Polygon] = Field(
        default_factory=list, max_length=100, description="polygons the path must not enter"
    )
    fence: FenceIn = Field(default_factory=FenceIn)
    rally: int = Field(
        default=0,
        ge=0,
        le=MAX_RALLY_POINTS,
        description="rally points to send with the mission: the least-seen places along the "
        "route, one per equal stretch (ArduPilot's RTL flies to the nearest)",
    )
    observers: list[ObserverIn] = Field(
        default_factory=list,
        max_length=MAX_OBSERVERS,
        description="people or sensors to stay out of sight of: a covert route avoids "
        "their sight lines, every report gives what each sees",
    )
    exposure: ExposureIn = Field(default_factory=ExposureIn)
    objective: Objective = Field(
        default=Objective.LENGTH,
        description="length: the least-cost planner weighs the tactic's cost per metre; "
        "time: per second at the ground vehicle's modelled speed (rover profiles)",
    )
    motion: MotionIn = Field(default_factory=MotionIn)


class StagePublic(BaseModel):
    """One stage of a plan."""

    name: str
    state: Literal["pending", "running", "done", "cached", "failed"]
    fraction: float = 0.0
    seconds: float | None = None
    detail: str | None = None


class ProgressPublic(BaseModel):
    """Where a plan is: the current stage and every stage's state."""

    stage: str | None
    fraction: float = Field(description="share of the current stage done, 0..1")
    stages: list[StagePublic]


class ErrorPublic(BaseModel):
    """Why a plan failed: a stable code (the planner's own) and a message."""

    code: str
    detail: str
    connecting_slope_deg: float | None = Field(
        default=None,
        description="no_path under a slope limit: the limit (degrees, rounded up to a "
        "tenth) at which the same request connects start and goal; null when none would",
    )


class MissionPublic(BaseModel):
    """The mission built for the plan's vehicle profile."""

    profile: str
    frame: str
    vertical_datum: str
    items: int
    waypoint_count: int
    max_cross_track_m: float
    clearance_waypoints_added: int
    home_lat_deg: float
    home_lon_deg: float
    home_alt_amsl_m: float | None
    min_height_above_terrain_m: float | None = Field(
        default=None, description="aircraft: lowest height of the flown legs over the terrain"
    )
    mean_height_above_terrain_m: float | None = None
    steepest_climb_deg: float | None = Field(
        default=None, description="aircraft: of the flown legs (within the profile's limit)"
    )
    steepest_descent_deg: float | None = None
    notes: list[str] = Field(default_factory=list, description="e.g. a raised tolerance")
    speed_changes: int = Field(
        default=0,
        description="rovers: DO_CHANGE_SPEED items after the first, where the modelled speed "
        "changes by more than 25 % between legs",
    )
    part: int = Field(default=1, description="which part of the route this mission flies")
    parts: int = Field(
        default=1,
        description="missions the route was split into (it did not fit the vehicle in one); "
        "each starts where the previous one ended",
    )
    downloads: dict[str, str] = Field(description="format -> URL (waypoints, plan, geojson)")


class ObserverPublic(BaseModel):
    """An observer of a plan's exposure figures."""

    label: str
    x_m: float = Field(description="local ENU metres (the tile's frame)")
    y_m: float
    lon: float | None = Field(default=None, description="WGS84 degrees (georeferenced tiles)")
    lat: float | None = None
    eye_m: float = Field(description="eye height above the ground, metres")
    range_m: float | None = Field(description="how far they see, metres; null: unlimited")


class RandomObserversPublic(BaseModel):
    """The seeded random observers every route is graded against."""

    count: int
    seed: int
    eye_m: float
    range_m: float
    placement: str = Field(description="where they stand, in words")
    observers: list[ObserverPublic]


class RouteExposurePublic(BaseModel):
    """What observers see of one route (line of sight on the raw heights)."""

    seen_share: float = Field(description="share of the route's length seen by at least one")
    mean_observer_share: float = Field(description="mean over observers of the share each sees")
    longest_exposed_m: float = Field(description="longest continuous stretch in sight, metres")
    exposed_m: float = Field(description="length in sight, metres")
    samples: int = Field(description="route samples the figures are computed on")
    per_observer_share: list[float] | None = Field(
        default=None, description="given observers: the share each sees, in request order"
    )
    stretches_m: list[tuple[float, float]] | None = Field(
        default=None, description="the path: exposed stretches as (from, to) metres along it"
    )


class ExposurePublic(BaseModel):
    """Who looked at a plan's routes and what each saw."""

    target_m: float = Field(description="the vehicle's height above the ground, metres")
    curvature_coefficient: float
    random_observers: RandomObserversPublic
    given_observers: list[ObserverPublic]
    random: dict[str, RouteExposurePublic] = Field(
        description="route (path, straight, shortest, ...) -> exposure to the random observers"
    )
    given: dict[str, RouteExposurePublic] = Field(
        description="route -> exposure to the given observers (empty without them)"
    )
    path_vs_straight_seen_share: dict[str, float | None] = Field(
        description="{random, given}: the path's seen share over the straight line's"
    )


class PlanResultPublic(BaseModel):
    """What a successful plan produced."""

    method: str = Field(description="potential or global: the method that made the path")
    descent: str | None = Field(
        default=None,
        description=(
            "paper or navigation: which descent made a potential path (navigation: the "
            "paper's potentials with the passes opened and the goal distance measured "
            "around the lines); null for global"
        ),
    )
    descent_note: str | None = Field(
        default=None,
        description="why the paper's plain descent did not make the path, and what the "
        "descent's route cost against the least-cost path",
    )
    fallback_reason: str | None
    objective: str = Field(default="length", description="length or time (see the request)")
    motion: dict[str, float] | None = Field(
        default=None,
        description="the ground vehicle model the reports' travel_time_s (s) and energy_wh "
        "(Wh) come from, top_speed_m_s resolved; null for aircraft",
    )
    points: int
    vertical_datum: str
    report: dict[str, float | None]
    baselines: dict[str, dict[str, float | None]]
    exposure: ExposurePublic | None = Field(
        default=None,
        description="who looked (the seeded random observers of the grade and the given "
        "ones, with lon/lat), and what each saw of the path and of each baseline",
    )
    path: dict[str, Any] = Field(
        description="GeoJSON Feature: LineString of [lon, lat, elevation_m], role 'path'"
    )
    mission: MissionPublic | None = Field(
        description="the route's (first) mission; see `missions` for a split route"
    )
    missions: list[MissionPublic] = Field(
        default_factory=list,
        description="every part of the route, in flying order (one when it fits the vehicle)",
    )
    mission_error: ErrorPublic | None
    fence: dict[str, Any] | None = Field(
        default=None,
        description="the geofence sent with the mission (counts, storage, warnings such as "
        "an RTL leg crossing an exclusion); download it at links.fence or in the .plan",
    )
    rally: list[dict[str, Any]] | None = Field(
        default=None,
        description="the rally points (lon, lat, alt_above_home_m, along_m, "
        "visibility_index); download them at links.rally or in the .plan",
    )


class PlanPublic(BaseModel):
    """A plan: its request, job state and (when done) its result."""

    id: str
    status: Literal["queued", "running", "done", "failed"]
    tile_id: str
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    attempts: int
    progress: ProgressPublic
    error: ErrorPublic | None
    request: PlanCreate
    result: PlanResultPublic | None
    links: dict[str, str]


class PlanList(BaseModel):
    """A page of plans, newest first (without their results)."""

    items: list[PlanPublic]
    total: int


# -- vehicles ----------------------------------------------------------------------------


class VehiclePublic(BaseModel):
    """A vehicle the operator configured (its address is never shown)."""

    name: str
    profile: str
    description: str


class VehicleList(BaseModel):
    """The configured vehicles."""

    items: list[VehiclePublic]


class UploadCreate(_Wire):
    """Upload the mission of a finished plan to a configured vehicle."""

    plan_id: str = Field(min_length=1, max_length=128)
    part: int = Field(
        default=1,
        ge=1,
        le=1000,
        description="which mission of a route split into parts (1-based; the plan's "
        "`missions` lists them); upload the next part when the vehicle has flown one",
    )
    fence: bool = Field(
        default=False,
        description="also upload the plan's geofence (mission_type FENCE) after the mission, "
        "read back and compared like it; 409 no_fence when the plan has none",
    )
    rally: bool = Field(
        default=False,
        description="also upload the plan's rally points (mission_type RALLY), read back and "
        "compared; 409 no_rally when the plan has none",
    )


class ReadBackItemPublic(BaseModel):
    """One mission item as the vehicle gave it back after the upload."""

    seq: int
    command: str = Field(description="MAV_CMD name (its number when ridgevalley has no name)")
    frame: str = Field(description="MAV_FRAME name (its number when ridgevalley has no name)")
    lat_deg: float
    lon_deg: float
    alt_m: float
    as_sent: bool = Field(
        description="identical to the item sent; false only for ArduPilot's home (seq 0), "
        "whose position the vehicle keeps its own"
    )


class UploadPublic(BaseModel):
    """A verified upload: the vehicle read the mission back identical."""

    vehicle: str
    plan_id: str
    part: int = 1
    profile: str
    items: int
    fence_items: int | None = Field(
        default=None, description="geofence items uploaded and read back identical"
    )
    rally_items: int | None = Field(
        default=None, description="rally points uploaded and read back identical"
    )
    verified: bool
    system_id: int
    component_id: int
    home_position_from_vehicle: bool
    acknowledged: bool = Field(
        description="false: the vehicle's final MISSION_ACK was lost and the read-back decided"
    )
    transfers: int = Field(description="upload transfers (more than 1: the vehicle abandoned one)")
    read_back_transfers: int = Field(description="read-back transfers (0: the upload's served)")
    resent: int = Field(description="messages the upload sent again (timeouts and nudges)")
    elapsed_s: float = Field(description="upload and read-back, seconds")
    summary: str = Field(description="the same in one line for an operator")
    read_back: list[ReadBackItemPublic] = Field(
        default_factory=list, description="the mission's items as the vehicle read them back"
    )


# -- tactics -----------------------------------------------------------------------------


class TacticPublic(BaseModel):
    """A tactic the planner offers (declared once, in ``planner.tactics``)."""

    name: Tactic = Field(description="its name in a plan request")
    label: str = Field(description="its name for people")
    summary: str = Field(description="what a route of this tactic does")
    avoids: LineKind = Field(description="the lines that repel the route")
    seeks: LineKind = Field(description="the lines the route is pulled to")
    hides: bool = Field(
        description="the route pays for being seen (observers' sight, the visibility index)"
    )
    path_colour: str = Field(
        pattern="^#[0-9a-f]{6}$", description="the route's colour in pictures, #rrggbb"
    )
    default: bool = Field(description="the tactic of a request that names none")


class TacticList(BaseModel):
    """Every tactic, in the order they are offered."""

    items: list[TacticPublic]


def tactics_public() -> TacticList:
    """Render :data:`planner.tactics.TACTICS`."""
    return TacticList(
        items=[
            TacticPublic(
                name=spec.tactic,
                label=spec.label,
                summary=spec.summary,
                avoids=spec.avoids,
                seeks=spec.seeks,
                hides=spec.hides,
                path_colour=spec.path_colour,
                default=spec.tactic is DEFAULT_TACTIC,
            )
            for spec in TACTICS.values()
        ]
    )


# -- health ------------------------------------------------------------------------------


class ExecutorPublic(BaseModel):
    """Where plans run: this machine's worker processes, or a Dask cluster."""

    kind: Literal["local", "dask"]
    workers: int = Field(description="local: worker processes; dask: workers the scheduler has")
    running: int = Field(description="plan attempts running there now")
    address: str | None = Field(default=None, description="dask: the scheduler's address")
    state: Literal["connecting", "connected", "unreachable"] | None = Field(
        default=None, description="dask: the connection; plans stay queued while unreachable"
    )
    detail: str | None = Field(default=None, description="dask: why it is unreachable")
    threads: int | None = Field(default=None, description="dask: worker threads (plans at once)")
    worker_memory_limit_bytes: int | None = Field(
        default=None, description="dask: the smallest worker memory limit, if any is set"
    )
    tiles_held: int | None = Field(default=None, description="dask: tiles kept on the workers")
    sent_bytes: int | None = Field(
        default=None, description="dask: tile and cache bytes sent to the cluster so far"
    )
    fallback_local: bool | None = Field(
        default=None, description="dask: plans run locally while the scheduler is unreachable"
    )
    advice: str | None = Field(
        default=None,
        description="dask: a worker setting that slows planning, and how to change it",
    )


class HealthPublic(BaseModel):
    """Liveness and what the service is running with."""

    status: Literal["ok"]
    version: str
    algorithm_version: str
    auth: Literal["token", "open"] = Field(description="open: development mode, loopback only")
    schema_version: int
    workers: int
    busy_workers: int
    executor: ExecutorPublic
    plans: dict[str, int]
    cache: dict[str, int]


# -- converters --------------------------------------------------------------------------


def _time(value: float | None) -> datetime | None:
    return None if value is None else datetime.fromtimestamp(value, tz=UTC)


def tile_public(tile: TileRecord) -> TilePublic:
    """Render a stored tile."""
    meta = tile.metadata
    return TilePublic(
        id=tile.id,
        name=tile.name,
        content_sha256=tile.content_sha256,
        size_bytes=tile.size_bytes,
        created_at=datetime.fromtimestamp(tile.created_at, tz=UTC),
        format=meta["format"],
        crs=meta["crs"],
        vertical_datum=meta["vertical_datum"],
        size=meta["size"],
        resolution_m=meta["resolution_m"],
        bounds_lonlat=meta["bounds_lonlat"],
        elevation_m=meta["elevation_m"],
        nodata_fraction=meta["nodata_fraction"],
        local_frame=meta["local_frame"],
        notes=meta["notes"],
        links={"self": f"/v1/tiles/{tile.id}", "features": f"/v1/tiles/{tile.id}/features"},
    )


_STAGES = ("mesh", "features", "fields", "sight", "visibility", "viewsheds", "path", "mission")


def progress_public(progress: dict[str, Any]) -> ProgressPublic:
    """Render the progress document a worker stores (``work.worker.ProgressTracker``)."""
    stages = progress.get("stages", {})
    return ProgressPublic(
        stage=progress.get("stage"),
        fraction=float(progress.get("fraction", 0.0)),
        stages=[
            StagePublic(name=name, **stages.get(name, {"state": "pending"})) for name in _STAGES
        ],
    )


def mission_public(
    plan_id: str, mission: dict[str, Any], *, part: int = 1, parts: int = 1
) -> MissionPublic:
    """Render a stored mission document (see ``codec.mission_to_dict``), part of `parts`."""
    base = f"/v1/plans/{plan_id}/mission"
    suffix = "" if parts == 1 else f"&part={part}"
    return MissionPublic(
        profile=mission["profile"],
        frame=Frame(mission["frame"]).name,
        vertical_datum=mission["vertical_datum"],
        items=len(mission["items"]),
        waypoint_count=mission["waypoint_count"],
        max_cross_track_m=round(mission["max_cross_track_m"], 3),
        clearance_waypoints_added=mission["clearance_waypoints_added"],
        home_lat_deg=mission["home_lat_deg"],
        home_lon_deg=mission["home_lon_deg"],
        home_alt_amsl_m=mission["home_alt_amsl_m"],
        min_height_above_terrain_m=_rounded(mission.get("min_agl_m")),
        mean_height_above_terrain_m=_rounded(mission.get("mean_agl_m")),
        steepest_climb_deg=_rounded(mission.get("steepest_climb_deg")),
        steepest_descent_deg=_rounded(mission.get("steepest_descent_deg")),
        notes=list(mission.get("notes", [])),
        speed_changes=int(mission.get("speed_changes", 0)),
        part=part,
        parts=parts,
        downloads={fmt: f"{base}?format={fmt}{suffix}" for fmt in ("waypoints", "plan", "geojson")},
    )


def _rounded(value: float | None) -> float | None:
    return None if value is None else round(float(value), 2)


_COLLECTION_START = '{"type":"FeatureCollection","features":['
_DECODER = json.JSONDecoder()


def path_feature(path_geojson: str) -> dict[str, Any]:
    """Return the ``role == "path"`` Feature of a plan's GeoJSON document.

    The worker writes the path as the first Feature, compactly: that one is decoded
    alone. The ridge/valley lines after it are most of the document (650 kB on the demo
    tile), and decoding them all on every GET of a plan took 25 ms of the API's time.
    Any other document is decoded whole.
    """
    if path_geojson.startswith(_COLLECTION_START):
        try:
            first, _ = _DECODER.raw_decode(path_geojson, len(_COLLECTION_START))
        except ValueError:
            first = None
        if isinstance(first, dict) and (first.get("properties") or {}).get("role") == "path":
            return first
    document = json.loads(path_geojson)
    for feature in document.get("features", []):
        if (feature.get("properties") or {}).get("role") == "path":
            return dict(feature)
    return {}


def plan_public(plan: PlanRecord, result: PlanResult | None) -> PlanPublic:
    """Render a plan with its result (when given)."""
    result_public = None
    if result is not None:
        summary = result.summary
        missions = [
            mission_public(plan.id, m, part=k, parts=len(result.missions))
            for k, m in enumerate(result.missions, start=1)
        ]
        result_public = PlanResultPublic(
            method=summary["method"],
            descent=summary.get("descent"),
            descent_note=summary.get("descent_note"),
            fallback_reason=summary["fallback_reason"],
            objective=summary.get("objective", "length"),
            motion=summary.get("motion"),
            points=summary["points"],
            vertical_datum=summary["vertical_datum"],
            report=summary["report"],
            baselines=summary["baselines"],
            exposure=(
                ExposurePublic.model_validate(summary["exposure"])
                if summary.get("exposure")
                else None
            ),
            path=path_feature(result.path_geojson),
            mission=missions[0] if missions else None,
            missions=missions,
            mission_error=None
            if result.mission_error is None
            else ErrorPublic(**result.mission_error),
            fence=summary.get("fence"),
            rally=summary.get("rally"),
        )
    error = None
    if plan.status == "failed":
        hint = plan.error_hint or {}
        error = ErrorPublic(
            code=plan.error_code or "internal",
            detail=plan.error_detail or "",
            connecting_slope_deg=hint.get("connecting_slope_deg"),
        )
    links = {"self": f"/v1/plans/{plan.id}", "tile": f"/v1/tiles/{plan.tile_id}"}
    if plan.status == "done":
        links |= {
            "path": f"/v1/plans/{plan.id}/path",
            "report": f"/v1/plans/{plan.id}/report",
            "mission": f"/v1/plans/{plan.id}/mission",
        }
        if result is not None and result.fence:
            links["fence"] = f"/v1/plans/{plan.id}/fence"
        if result is not None and result.rally:
            links["rally"] = f"/v1/plans/{plan.id}/rally"
    return PlanPublic(
        id=plan.id,
        status=plan.status,
        tile_id=plan.tile_id,
        created_at=datetime.fromtimestamp(plan.created_at, tz=UTC),
        started_at=_time(plan.started_at),
        finished_at=_time(plan.finished_at),
        attempts=plan.attempts,
        progress=progress_public(plan.progress),
        error=error,
        request=PlanCreate.model_validate(plan.request["create"]),
        result=result_public,
        links=links,
    )


# -- to the domain -----------------------------------------------------------------------


def mesh_params(mesh: MeshParamsIn, tile: TileRecord) -> MeshParams:
    """Return the request's :class:`MeshParams` on `tile` (a plan's or a feature request's).

    ``simplify_m`` null takes the planner's default for the tile's size
    (:meth:`MeshParams.for_cells`, as the CLI does); 0 asks for the full grid.
    """
    values = mesh.model_dump()
    if values["simplify_m"] is None:
        size = tile.metadata.get("size", {})
        cells = int(size.get("rows", 0)) * int(size.get("cols", 0))
        return MeshParams.for_cells(cells, smooth_m=values["smooth_m"])
    return MeshParams(smooth_m=values["smooth_m"], simplify_m=values["simplify_m"] or None)


def feature_params(features: FeatureParamsIn) -> FeatureParams:
    """Return the request's :class:`FeatureParams` (null feature scale: chosen from the terrain)."""
    return FeatureParams(**features.model_dump())


def _frame(tile: TileRecord) -> LocalFrame:
    frame = tile.metadata["frame"]
    return LocalFrame(lon0_deg=frame["lon0_deg"], lat0_deg=frame["lat0_deg"])


def to_local_xy(
    points: list[tuple[float, float]],
    coordinates: str,
    tile: TileRecord,
    where: str,
) -> np.ndarray:
    """Convert request positions to the tile's local ENU metres, shape (N, 2).

    Raises
    ------
    InvalidInputError
        If a position is not finite after conversion (e.g. outside the CRS's domain).
    """
    xy = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if coordinates == "local":
        out = xy
    elif coordinates == "lonlat":
        if (np.abs(xy[:, 0]) > 180).any() or (np.abs(xy[:, 1]) > 90).any():
            raise InvalidInputError(f"{where}: longitude/latitude out of range")
        x, y = _frame(tile).from_lonlat(xy[:, 0], xy[:, 1])
        out = np.column_stack([x, y])
    else:
        crs = tile.metadata.get("crs")
        if not crs:
            raise InvalidInputError(f"{where}: the tile has no source CRS; use lonlat or local")
        x, y = _frame(tile).from_crs(parse_crs(crs), xy[:, 0], xy[:, 1])
        out = np.column_stack([x, y])
    if not np.isfinite(out).all():
        raise InvalidInputError(f"{where}: position cannot be converted to the tile's frame")
    return out


def normalise_plan(create: PlanCreate, tile: TileRecord) -> tuple[str, dict[str, Any]]:
    """Return ``(request key, stored request)`` of a plan request on `tile`.

    The key hashes what determines the result: the tile, the endpoints and no-go areas
    in local metres (to the millimetre, so the same point given in lon/lat or in the
    tile's CRS is the same request), and every parameter. Equal keys plan once.
    """
    start = to_local_xy([create.start], create.coordinates, tile, "start")[0]
    goal = to_local_xy([create.goal], create.coordinates, tile, "goal")[0]
    no_go = [
        to_local_xy(list(p), create.coordinates, tile, f"no_go[{i}]").tolist()
        for i, p in enumerate(create.no_go)
    ]
    observers = []
    for i, o in enumerate(create.observers):
        where = f"observers[{i}]"
        xy = to_local_xy([o.position(create.coordinates, where)], create.coordinates, tile, where)
        observers.append([float(v) for v in xy[0]])
    # Stored exactly as converted, so the worker plans the very request the CLI would
    # (a millimetre of rounding moves the path's points and, through the mission's
    # simplification, can change which waypoints survive); only the key is rounded.
    local = {
        "start_xy_m": [float(v) for v in start],
        "goal_xy_m": [float(v) for v in goal],
        "no_go_xy_m": no_go,
        "observers_xy_m": observers,
    }
    keyed = {
        "tile_id": tile.id,
        **{name: _millimetres(value) for name, value in local.items()},
        "tactic": create.tactic,
        "method": create.method,
        "profile": create.profile,
        "mesh": create.mesh.model_dump(),
        "features": create.features.model_dump(),
        "search": dataclasses.asdict(search_params(create)),
        "mission": create.mission.model_dump(),
        "fence": create.fence.model_dump(),
        "rally": create.rally,
        "observers": [
            {"eye_m": o.eye_m, "range_m": o.range_m, "label": o.label} for o in create.observers
        ],
        "exposure": create.exposure.model_dump(),
        "objective": create.objective.value,
    }
    stored = {"create": create.model_dump(mode="json"), "local": local}
    # the planner's own request: what it would refuse is refused before queueing, and
    # the key holds the motion model as resolved (the profile's speed filled in; none
    # for aircraft), so equal models are one request
    motion = plan_request(stored, create).motion
    keyed["motion"] = None if motion is None else dataclasses.asdict(motion)
    text = json.dumps(keyed, sort_keys=True, separators=(",", ":"))
    key = hashlib.sha256(text.encode()).hexdigest()
    return key, stored


def _millimetres(value: Any) -> Any:
    """Round metres (nested lists of them) to the millimetre for the request key."""
    if isinstance(value, list):
        return [_millimetres(v) for v in value]
    return round(float(value), 3)


def search_params(create: PlanCreate) -> SearchParams:
    """Return the request's :class:`SearchParams`; the slope limit defaults by vehicle class."""
    values = create.search.model_dump()
    values["max_slope_deg"] = vehicle_max_slope_deg(
        values["max_slope_deg"], aircraft=PROFILES[create.profile].is_aircraft
    )
    return SearchParams(**values)


def plan_motion(create: PlanCreate) -> GroundMotion | None:
    """Return the request's ground vehicle model (None for aircraft profiles).

    Raises
    ------
    InvalidInputError
        Objective time with an aircraft profile.
    """
    motion = create.motion
    return ground_motion(
        PROFILES[create.profile],
        top_speed_m_s=motion.top_speed_m_s,
        mission_speed_m_s=create.mission.speed_m_s,
        objective=create.objective,
        **{name: getattr(motion, name) for name in MOTION_FIELDS},
    )


def plan_request(stored: dict[str, Any], create: PlanCreate | None = None) -> PlanRequest:
    """Rebuild the planner's :class:`PlanRequest` from a stored request.

    `create` is its wire model when the caller has already validated it (once is enough).
    """
    create = create or PlanCreate.model_validate(stored["create"])
    local = stored["local"]
    return PlanRequest(
        start_xy_m=tuple(local["start_xy_m"]),
        goal_xy_m=tuple(local["goal_xy_m"]),
        tactic=Tactic(create.tactic),
        method=Method(create.method),
        params=search_params(create),
        no_go_xy_m=tuple(np.asarray(p, dtype=np.float64) for p in local["no_go_xy_m"]),
        observers=tuple(
            Observer(
                (float(xy[0]), float(xy[1])),
                eye_m=o.eye_m,
                range_m=o.range_m,
                label=o.label or f"observer {i + 1}",
            )
            for i, (o, xy) in enumerate(
                zip(create.observers, local.get("observers_xy_m", []), strict=True)
            )
        ),
        exposure=exposure_params(create),
        motion=plan_motion(create),
        objective=create.objective,
    )


def fence_options(
    create: PlanCreate, local: dict[str, Any], frame: LocalFrame
) -> FenceOptions | None:
    """Return the fence a request asks for (None: no fence), rings in lon/lat.

    Rings given in lon/lat are used as given (so the CLI and the API fence the same
    polygon to the last digit); others come back from the tile's local frame through the
    stored request's `local` positions.
    """
    if not create.fence.enabled or (not create.no_go and create.fence.corridor_m is None):
        return None
    if create.coordinates == "lonlat":
        rings = tuple(np.asarray(ring, dtype=np.float64) for ring in create.no_go)
    else:
        rings = tuple(
            np.column_stack(frame.to_lonlat(*np.asarray(ring, dtype=np.float64).T))
            for ring in local["no_go_xy_m"]
        )
    return FenceOptions(no_go_lonlat=rings, corridor_m=create.fence.corridor_m)


def exposure_params(create: PlanCreate) -> ExposureParams:
    """Return the request's :class:`ExposureParams`."""
    e = create.exposure
    return ExposureParams(
        target_m=e.vehicle_height_m,
        curvature_coefficient=e.curvature_coefficient,
        random_count=e.random_observers,
        random_seed=e.random_seed,
        random_eye_m=e.random_eye_m,
        random_range_m=e.random_range_m,
        weight=e.weight,
        visibility_weight=e.visibility_weight,
        margin_cells=e.margin_cells,
    )


_FRAMES = {
    "relative": Frame.GLOBAL_RELATIVE_ALT,
    "amsl": Frame.GLOBAL,
    "terrain": Frame.GLOBAL_TERRAIN_ALT,
}


def mission_options(create: PlanCreate, vertical_datum: str) -> MissionOptions:
    """Return the request's :class:`MissionOptions` for heights in `vertical_datum`.

    An unknown datum is taken as mean sea level, as the CLI does
    (:func:`mavlink.mission_datum`), and the mission's datum says so.
    """
    options = create.mission
    return MissionOptions(
        vertical_datum=mission_datum(vertical_datum),
        clearance_m=options.clearance_m,
        frame=None if options.frame is None else _FRAMES[options.frame],
        tolerance_m=options.tolerance_m,
        max_tolerance_m=options.max_tolerance_m,
        capacity_items=options.capacity_items,
        speed_m_s=options.speed_m_s,
        finish=options.finish,
        hold_s=options.hold_s,
        geoid_offset_m=options.geoid_offset_m,
        max_climb_deg=options.max_climb_deg,
        max_descent_deg=options.max_descent_deg,
        turn_radius_m=options.turn_radius_m,
    )


def finite_or_none(value: float | None) -> float | None:
    """JSON has no NaN: map non-finite floats to None."""
    return None if value is None or not math.isfinite(value) else value


# -- standing missions (service/replan/) ------------------------------------------------

LonLat = Annotated[
    tuple[float, float],
    Field(description="(lon, lat) WGS84 degrees: standing missions outlive any one tile"),
]


class StandingCreate(_Wire):
    """A planning request saved as a standing mission, re-planned on newer terrain.

    Endpoints and no-go areas are WGS84 lon/lat, so the mission outlives any one tile.
    """

    name: str = Field(min_length=1, max_length=200)
    tile_id: str | None = Field(
        default=None,
        max_length=128,
        description="tile of the first revision; null: the newest tile holding both endpoints",
    )
    vehicle: str | None = Field(
        default=None, max_length=200, description="configured vehicle that uploads go to"
    )
    start: LonLat
    goal: LonLat
    tactic: Tactic = Field(default=DEFAULT_TACTIC, description=tactic_help())
    method: Literal["auto", "potential", "global"] = "auto"
    profile: ProfileName = Field(default="ardupilot-rover", description="vehicle profile")
    mesh: MeshParamsIn = Field(default_factory=MeshParamsIn)
    features: FeatureParamsIn = Field(default_factory=FeatureParamsIn)
    search: SearchParamsIn = Field(default_factory=SearchParamsIn)
    mission: MissionOptionsIn = Field(default_factory=MissionOptionsIn)
    no_go: list[Polygon] = Field(default_factory=list, max_length=100)
    observers: list[ObserverIn] = Field(
        default_factory=list,
        max_length=MAX_OBSERVERS,
        description="observers by lon and lat (standing missions outlive any one tile)",
    )
    exposure: ExposureIn = Field(default_factory=ExposureIn)
    objective: Objective = Field(
        default=Objective.LENGTH,
        description="length: the least-cost planner weighs the tactic's cost per metre; "
        "time: per second at the ground vehicle's modelled speed (rover profiles)",
    )
    motion: MotionIn = Field(default_factory=MotionIn)

    def template(self) -> dict[str, Any]:
        """Return the PlanCreate document of every revision, without its tile."""
        values = self.model_dump(mode="json", exclude={"name", "tile_id", "vehicle"})
        return {**values, "coordinates": "lonlat"}


class ChangeReportPublic(BaseModel):
    """How a revision differs from the one before it (its base)."""

    changed: bool = Field(description="the path moved or its length changed beyond tolerance_m")
    base_revision: int
    old_tile_id: str
    new_tile_id: str
    max_distance_m: float = Field(
        description="discrete Hausdorff distance between old and new path (horizontal)"
    )
    mean_distance_m: float = Field(description="mean nearest distance between the two paths")
    sample_spacing_m: float = Field(description="arc-length sampling of the comparison")
    length_m: dict[str, float] = Field(description="{old, new, change}")
    report_change: dict[str, float | None] = Field(
        description="new minus old of each figure of the path report"
    )
    method: dict[str, str | None] = Field(description="{old, new} planning method")
    tolerance_m: float


class RevisionPublic(BaseModel):
    """One plan of a standing mission on one tile."""

    mission_id: str
    revision: int
    status: Literal["pending", "done", "failed"]
    reason: str = Field(description="created, or new_terrain")
    tile_id: str
    plan_id: str
    base_revision: int | None
    created_at: datetime
    settled_at: datetime | None
    change: ChangeReportPublic | None = Field(description="null for a first revision")
    error: ErrorPublic | None
    path_bounds_lonlat: Bounds | None
    run_id: str | None
    links: dict[str, str]


class StandingPublic(BaseModel):
    """A standing mission and its latest revision."""

    id: str
    name: str
    vehicle: str | None
    created_at: datetime
    start: LonLat
    goal: LonLat
    request: dict[str, Any] = Field(description="the planning request of every revision")
    revisions: int
    latest_revision: int | None = Field(description="newest done revision: what downloads use")
    latest: RevisionPublic | None
    pending_revision: int | None
    links: dict[str, str]


class StandingList(BaseModel):
    """Standing missions, oldest first."""

    items: list[StandingPublic]
    total: int


class RevisionList(BaseModel):
    """A mission's revisions, oldest first."""

    items: list[RevisionPublic]


class StandingUpload(_Wire):
    """Upload a standing mission's mission file to a vehicle."""

    vehicle: str | None = Field(default=None, description="null: the mission's own vehicle")
    revision: int | None = Field(default=None, ge=1, description="null: the latest done")


class TerrainVersionPublic(BaseModel):
    """A tile as terrain of the area under its footprint; the newest wins."""

    tile_id: str
    bounds_lonlat: Bounds
    uploaded_at: datetime
    source: str = Field(description="api or inbox")
    source_path: str | None


class TerrainVersionList(BaseModel):
    """Terrain versions, newest first."""

    items: list[TerrainVersionPublic]


class QuarantinedPublic(BaseModel):
    """An inbox file that failed to load."""

    sha256: str
    name: str
    size_bytes: int
    code: str
    detail: str
    seen_at: datetime


class QuarantineList(BaseModel):
    """Quarantined inbox files, newest first."""

    items: list[QuarantinedPublic]


class ReplanRunPublic(BaseModel):
    """One run of the re-plan job and its report."""

    id: str
    status: str = Field(description="running, done, incomplete, failed or interrupted")
    started_at: datetime
    finished_at: datetime | None
    report: dict[str, Any]


class ReplanRunList(BaseModel):
    """Re-plan runs, newest first."""

    items: list[ReplanRunPublic]
