"""The planner's stages, in order, and the data that passes between them.

``prepare_terrain`` does everything that does not depend on the endpoints (mesh, ridge
and valley lines, their distance fields) once per tile; ``plan_path`` answers one
start/goal/tactic request on it. The service caches the products of each stage
(:func:`build_mesh`, :func:`extract_features`, :func:`obstacle_fields`) between runs, so
a second plan on a tile starts at ``plan_path``.

Termination follows OMPL: every stage takes ``should_stop`` and raises
:class:`planner.errors.PlanningTimeout` naming the stage when it returns True.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from contextlib import suppress
from dataclasses import dataclass, field, replace
from functools import cached_property, partial
from typing import Literal

import numpy as np
from matplotlib.path import Path as PolygonPath

from planner.descent import descend
from planner.errors import (
    InvalidInputError,
    NoPathError,
    PlanningTimeout,
    PointInNoGoError,
    PointOffTerrainError,
)
from planner.exposure import (
    VisibilityField,
    exposure_cost,
    random_observers,
    sight_options,
    tile_visibility,
)
from planner.features import extract_features
from planner.geodesic import GeodesicSolver
from planner.locate import SurfaceLocator
from planner.mesh import build_mesh
from planner.motion import GroundMotion
from planner.navigation import (
    PASS_HALF_GAP_SCALES,
    WALL_KEEP_OFF,
    endpoint_openings,
    fill_unreached,
    goal_fade,
    longest_edge_m,
    open_passes,
)
from planner.objectives import (
    attractive_potential,
    cost_per_metre,
    repulsive_potential,
    total_potential,
)
from planner.params import FeatureParams, Lengths, MeshParams, SearchParams
from planner.pipeline_types import (
    DESCENTS,
    Descent,
    Method,
    Objective,
    ObstacleFields,
    PathReport,
    PlannedPath,
    PlanRequest,
)
from planner.report import (
    height_above_surroundings_m,
    local_relief_m,
    path_report,
    slope_window_m,
)
from planner.search import (
    GraphMatrix,
    SurfaceGraph,
    arc_allowed,
    blocked_vertices,
    densify,
    densify_all,
    entry_pace,
    face_slopes_deg,
    gentlest_slope_deg,
    least_cost_path,
    relax_path,
    segments_meet_polygon,
    surface_graph,
    tenth_at_least,
)
from planner.tactics import Tactic, tactic_spec
from planner.types import BoolArray, FeatureLines, FloatArray, IndexArray, Mesh, Terrain
from planner.visibility import (
    Observer,
    RouteExposure,
    SightGrid,
    SightOptions,
    exposure_of_route,
    observer_points,
    viewshed,
)

Progress = Callable[[str, float], None]
StopCheck = Callable[[], bool]


def never() -> bool:
    """Never ask to stop (the default ``should_stop``)."""
    return False


def _silent(stage: str, fraction: float) -> None:
    """Ignore progress reports."""


def check_stop(should_stop: StopCheck, stage: str) -> None:
    """Raise PlanningTimeout naming `stage` if `should_stop()` says so."""
    if should_stop():
        raise PlanningTimeout(f"planning stopped during {stage}")


_PER_TILE = (
    "locator", "face_slope_deg", "longest_edge_m", "graph", "graph_matrix", "sight_grid",
    "visibility", "slope_window_m",
)  # fmt: skip
"""The cached properties of :class:`TerrainModel` that plans build on first use (``warm``)."""


@dataclass(frozen=True, eq=False)
class TerrainModel:
    """Everything on one tile that does not depend on the endpoints.

    Attributes
    ----------
    mesh : Mesh
    features : FeatureLines
    fields : ObstacleFields
    sight : SightGrid or None
        The raw heights on the source raster for line of sight; None: rebuilt from the
        mesh on first use (exact for a full grid, interpolated for a TIN).
    visibility_index : VisibilityField or None
        The tile's visibility index at the vertices; None: computed on first use.
    prebuilt_solver : GeodesicSolver or None
        The geodesic solver of `mesh` when the caller already built one (computing the
        obstacle fields does); None: :attr:`solver` builds it on first use.
    prebuilt_locator : SurfaceLocator or None
        Likewise the point location on `mesh` behind :attr:`locator`.
    """

    mesh: Mesh
    features: FeatureLines
    fields: ObstacleFields
    sight: SightGrid | None = None
    visibility_index: VisibilityField | None = None
    prebuilt_solver: GeodesicSolver | None = field(default=None, repr=False)
    prebuilt_locator: SurfaceLocator | None = field(default=None, repr=False)
    # memo tables of the per-request products, filled by viewshed() and relief_m()
    _viewsheds: dict[tuple[Observer, SightOptions], BoolArray] = field(
        default_factory=dict, init=False, repr=False
    )
    _relief: dict[float, FloatArray] = field(default_factory=dict, init=False, repr=False)
    _pace: dict[GroundMotion, FloatArray] = field(default_factory=dict, init=False, repr=False)
    _lines_json: dict[int, str] = field(default_factory=dict, init=False, repr=False)
    """The tile's lines as plan GeoJSON Features, compact JSON by decimals
    (:func:`planner.export.plan_geojson_text`)."""

    @cached_property
    def visibility(self) -> FloatArray:
        """(V,) 0-1: the tile's visibility index at each vertex (computed on first use).

        :attr:`visibility_index` when given (a cache's copy), else
        :func:`planner.exposure.tile_visibility`.
        """
        if self.visibility_index is not None:
            return self.visibility_index.index
        return tile_visibility(self.sight_grid, self.mesh)

    @cached_property
    def sight_grid(self) -> SightGrid:
        """The grid that sight lines run over (:attr:`sight`, or one made from the mesh)."""
        return self.sight if self.sight is not None else SightGrid.from_mesh(self.mesh)

    def terrain_heights(self, xy_m: FloatArray, *, off_tile_m: float) -> FloatArray:
        """(N,) terrain height under local points `xy_m` (N, 2), metres, for clearance checks.

        The higher of the mesh's raw heights (linear on its triangles) and the raw source
        grid read bilinearly (:attr:`sight_grid`, what sight lines run over): between two
        DEM posts neither reading is the truth, and an aircraft must clear both. Points off
        the terrain or on no-data get `off_tile_m`.
        """
        xy = np.atleast_2d(np.asarray(xy_m, dtype=np.float64))
        on_mesh = self.locator.interpolate(self.mesh.raw_z_m, xy)
        grid = self.sight_grid
        rc = grid.index_of(xy)
        on_grid = np.where(grid.inside(rc), grid.height_at(rc), -np.inf)
        height = np.fmax(on_mesh, on_grid)  # fmax: a NaN (off the mesh) yields the other
        return np.where(np.isfinite(height), height, off_tile_m)

    def viewshed(self, observer: Observer, options: SightOptions) -> BoolArray:
        """(H, W) bool: the cells `observer` sees a target on, computed once per observer."""
        key = (observer, options)
        if key not in self._viewsheds:
            self._viewsheds[key] = viewshed(self.sight_grid, observer, options)
        return self._viewsheds[key]

    def remember_viewshed(self, observer: Observer, options: SightOptions, seen: BoolArray) -> None:
        """Keep a viewshed computed elsewhere (the service's cache) for later plans."""
        if np.shape(seen) != self.sight_grid.shape:
            raise InvalidInputError(
                f"viewshed of shape {np.shape(seen)} for a {self.sight_grid.shape} grid"
            )
        self._viewsheds[(observer, options)] = np.asarray(seen, bool)

    @cached_property
    def solver(self) -> GeodesicSolver:
        """The geodesic solver of the mesh (:attr:`prebuilt_solver`, or built on first use)."""
        given = self.prebuilt_solver
        return given if given is not None else GeodesicSolver(self.mesh)

    @cached_property
    def locator(self) -> SurfaceLocator:
        """Point location on the mesh (:attr:`prebuilt_locator`, or built on first use)."""
        given = self.prebuilt_locator
        return given if given is not None else SurfaceLocator(self.mesh)

    @cached_property
    def graph(self) -> SurfaceGraph:
        """The chord graph of the global planner, built on first use and kept."""
        return surface_graph(self.mesh, self.face_slope_deg)  # the slope limit's own slopes

    @cached_property
    def graph_matrix(self) -> GraphMatrix:
        """The chord graph's sparse structure, built on first use and kept."""
        return GraphMatrix.of(self.graph, self.mesh.n_vertices)

    def entry_pace(self, motion: GroundMotion) -> FloatArray:
        """(2A,) the chord graph's directed paces for `motion` (:func:`planner.search.entry_pace`).

        Kept for the last model asked: re-plans of one vehicle reuse it, and a tile holds
        one such array (2A float64) at most.
        """
        if motion not in self._pace:
            self._pace.clear()
            self._pace[motion] = entry_pace(self.mesh, self.graph, self.graph_matrix, motion)
        return self._pace[motion]

    @cached_property
    def longest_edge_m(self) -> FloatArray:
        """(V,) metres: the longest edge at each vertex (see :mod:`planner.navigation`)."""
        return longest_edge_m(self.mesh)

    @cached_property
    def face_slope_deg(self) -> FloatArray:
        """(F,) degrees: slope of each face of the source terrain (what slope limits bound)."""
        return face_slopes_deg(self.mesh)

    def relief_m(self, radius_m: float) -> FloatArray:
        """(V,) metres: raw height minus the mean around it at `radius_m` (TPI), kept per radius."""
        if radius_m not in self._relief:
            self._relief[radius_m] = local_relief_m(self.mesh, radius_m)
        return self._relief[radius_m]

    @cached_property
    def slope_window_m(self) -> float:
        """Metres over which a path's grade is measured (the source resolution)."""
        return slope_window_m(self.mesh)

    def lengths(self, params: SearchParams) -> Lengths:
        """Every length of a plan with `params` on this tile, metres."""
        return params.lengths(self.features.scale_m)

    def warm(self, method: Method = Method.AUTO) -> None:
        """Build now what the first plan of `method` on this tile would build on first use.

        The point location, the face slopes, the longest edges, the chord graph and its
        matrix, the sight grid and the visibility index; the geodesic solver too unless
        `method` is ``global`` (only the descent marches fields per plan). Afterwards a
        plan pays for its endpoints only. The service warms an idle worker this way once
        another has planned on the tile (0.7 s of a first plan on the 344 x 403 demo).
        """
        built = [*_PER_TILE, *(() if method == Method.GLOBAL else ("solver",))]
        for name in built:
            getattr(self, name)  # a cached property builds and keeps its product


def obstacle_fields(
    mesh: Mesh,
    features: FeatureLines,
    *,
    solver: GeodesicSolver | None = None,
    locator: SurfaceLocator | None = None,
    should_stop: StopCheck = never,
) -> ObstacleFields:
    """Return the geodesic distance fields of the ridge and of the valley lines.

    The distance is measured to the polylines themselves, not only to their nearest
    vertices, so it is accurate to a small fraction of an edge in the band where the
    repulsion acts (``docs/algorithm.md`` section 4). The lines were found on the
    terrain smoothed at the feature scale: they are first laid onto this mesh (plan
    position kept, height and sampling from the mesh), or a ridge line would float
    tens of metres below the crest it follows. The same distances to the lines with
    their passes opened (:mod:`planner.navigation`) are what the descent repels from.
    """
    solver = solver or GeodesicSolver(mesh)
    locator = locator or SurfaceLocator(mesh)
    check_stop(should_stop, "relief")
    above, below = height_above_surroundings_m(mesh, features.scale_m)
    full: list[FloatArray] = []
    opened: list[FloatArray | None] = []
    for kind, relief in (("ridge", above), ("valley", below)):
        check_stop(should_stop, f"{kind} distance field")
        # the relief along each line comes from the same point location as its heights
        lines, along = _drape_lines(mesh, locator, features.of_kind(kind).polylines, relief)
        if not lines:
            full.append(np.full(mesh.n_vertices, np.inf))
            opened.append(None)
            continue
        full.append(solver.distance_to_polylines_m(lines, should_stop=should_stop))
        pieces, passes = open_passes(
            lines, along, half_gap_m=PASS_HALF_GAP_SCALES * features.scale_m
        )
        if not passes:
            opened.append(None)
        elif not pieces:
            opened.append(np.full(mesh.n_vertices, np.inf))
        else:
            opened.append(solver.distance_to_polylines_m(pieces, should_stop=should_stop))
    return ObstacleFields(
        ridge_distance_m=full[0],
        valley_distance_m=full[1],
        height_above_m=above,
        depth_below_m=below,
        ridge_open_m=opened[0],
        valley_open_m=opened[1],
    )


def _drape_lines(
    mesh: Mesh, locator: SurfaceLocator | None, lines: tuple[FloatArray, ...], along: FloatArray
) -> tuple[list[FloatArray], list[FloatArray]]:
    """Lay polylines onto `mesh`: resampled every half edge, heights from the mesh.

    Returns the draped lines (P_i, 3) and `along` (V,) interpolated at their points
    (P_i,). All points of all lines are located in one query: thousands of lines on a
    full tile, where a call per line cost seconds of per-call overhead.
    """
    if not lines:
        return [], []
    locator = locator or SurfaceLocator(mesh)
    points, sizes = densify_all(lines, 0.5 * mesh.mean_edge_length_m)
    located = locator.locate(points[:, :2])
    points[:, 2] = locator.interpolate_at(mesh.vertices[:, 2], *located)  # NaN over a hole
    values = locator.interpolate_at(along, *located)
    keep = np.isfinite(points[:, 2])  # a point over a hole of the mesh is dropped
    kept = np.bincount(
        np.repeat(np.arange(len(sizes)), sizes), weights=keep, minlength=len(sizes)
    ).astype(np.int64)
    bounds = np.concatenate([[0], np.cumsum(kept)]).tolist()
    points, values = points[keep], values[keep]
    # a line wholly over a hole of the mesh goes
    ranges = [(a, b) for a, b in itertools.pairwise(bounds) if b > a]
    return [points[a:b] for a, b in ranges], [values[a:b] for a, b in ranges]


def prepare_terrain(
    terrain: Terrain | Mesh,
    *,
    mesh_params: MeshParams | None = None,
    feature_params: FeatureParams | None = None,
    progress: Progress = _silent,
    should_stop: StopCheck = never,
) -> TerrainModel:
    """Run the endpoint-independent stages: mesh, ridge/valley lines, distance fields.

    Without `mesh_params`, rasters over a million cells are planned on an error-bounded
    TIN (:meth:`MeshParams.for_cells`). The lines are found on the source terrain itself
    at its feature scale (:func:`planner.features.extract_features`), not on the
    planning mesh, so the full grid and its TIN share them.
    """
    if mesh_params is None:
        cells = terrain.elevation_m.size if isinstance(terrain, Terrain) else 0
        mesh_params = MeshParams.for_cells(cells)
    progress("mesh", 0.0)
    check_stop(should_stop, "mesh")
    mesh = build_mesh(terrain, mesh_params)
    progress("features", 0.0)
    check_stop(should_stop, "features")
    features = extract_features(
        terrain, feature_params or FeatureParams(), progress=lambda _s, f: progress("features", f)
    )
    progress("distance fields", 0.0)
    solver = GeodesicSolver(mesh)
    locator = SurfaceLocator(mesh)
    fields = obstacle_fields(
        mesh, features, solver=solver, locator=locator, should_stop=should_stop
    )
    sight = SightGrid.from_terrain(terrain) if isinstance(terrain, Terrain) else None
    model = TerrainModel(
        mesh=mesh,
        features=features,
        fields=fields,
        sight=sight,
        prebuilt_solver=solver,  # keep what is already built
        prebuilt_locator=locator,
    )
    progress("distance fields", 1.0)
    return model


@dataclass(frozen=True)
class _Endpoint:
    xy_m: tuple[float, float]
    face: int
    barycentric: FloatArray
    corners: IndexArray

    def corner_distances_m(self, mesh: Mesh) -> FloatArray:
        return np.asarray(
            np.hypot(*(mesh.vertices[self.corners, :2] - self.xy_m).T), dtype=np.float64
        )


def plan_path(
    model: TerrainModel,
    request: PlanRequest,
    *,
    progress: Progress = _silent,
    should_stop: StopCheck = never,
) -> PlannedPath:
    """Plan one path on a prepared tile (``docs/algorithm.md`` sections 5-7).

    ``method="potential"`` is the paper's steepest descent on ``U = U_att + U_rep``;
    ``"global"`` the least-cost path for a cost per metre that grows near the obstacle
    lines, straightened on the surface; ``"auto"`` runs the descents and the global
    planner, and keeps the descent's route when it reached the goal within the vehicle's
    limits at no more than ``AUTO_COST_SLACK`` above the least-cost path's tactical
    cost; it says why when it does not.

    Raises
    ------
    PointOffTerrainError
        An endpoint lies off the terrain, in a hole, or in a no-go area.
    NoPathError
        The goal cannot be reached within the vehicle's limits (or, for
        ``method="potential"``, the descent fails).
    PlanningTimeout
        `should_stop` returned True.
    """
    mesh, params, tactic = model.mesh, request.params, request.tactic
    rho_e = mesh.mean_edge_length_m  # the mesh's resolution: field accuracy, walk sampling
    lengths = model.lengths(params)
    start, goal = _endpoints(model, request)
    avoid_observers = (
        bool(request.observers) and tactic_spec(tactic).hides and request.exposure.weight > 0
    )
    if request.observers:
        observer_points(model.sight_grid, request.observers)  # off the tile: a typed error
        if avoid_observers and request.method is Method.POTENTIAL:
            raise InvalidInputError(
                "the potential descent cannot avoid observers; use method auto or global"
            )
    blocked = blocked_vertices(mesh, request.no_go_xy_m) if request.no_go_xy_m else None
    if blocked is not None:
        ends: tuple[tuple[Literal["start", "goal"], _Endpoint], ...] = (
            ("start", start),
            ("goal", goal),
        )
        for name, end in ends:
            inside = any(
                PolygonPath(p).contains_point(end.xy_m) for p in request.no_go_xy_m
            )  # a strip narrower than a cell may hold the point but no corner
            if inside or blocked[end.corners].any():
                raise PointInNoGoError(name, *end.xy_m)
    straight_m = float(np.hypot(goal.xy_m[0] - start.xy_m[0], goal.xy_m[1] - start.xy_m[1]))
    descends = not avoid_observers and request.method in (Method.AUTO, Method.POTENTIAL)
    # Only the descents need the goal distance (their attraction), and only where the
    # walk can go: past the start's distance by what the descent may climb in it, plus a
    # margin for the gradient fits (_descent_climb_m).
    if descends:
        check_stop(should_stop, "goal distance field")
        progress("goal distance field", 0.0)
    rho_goal = (
        model.solver.distance_to_points_m(
            [goal.face],
            [goal.barycentric],
            until_reached=start.corners,
            beyond_m=_descent_climb_m(model, request, lengths, start, straight_m)
            + 2.0 * lengths.transition_m
            + 20.0 * rho_e,
            should_stop=should_stop,
        )
        if descends
        else None
    )
    fallback: str | None = None
    descent: Descent | None = None
    descent_note: str | None = None
    xy: FloatArray | None = None
    allowed_arcs: list[BoolArray] = []

    def allowed() -> BoolArray:
        """Return the chords within the vehicle's limits (computed once per plan, if needed)."""
        if not allowed_arcs:
            allowed_arcs.append(
                arc_allowed(
                    mesh,
                    model.graph,
                    max_slope_deg=params.max_slope_deg,
                    polygons=request.no_go_xy_m,
                )
            )
        return allowed_arcs[0]

    # objective time: the least-cost search weighs each chord's time at its grade (the
    # global planner always runs then: PlanRequest refuses objective time for potential)
    timed = request.motion if request.objective is Objective.TIME else None
    pace = None if timed is None else model.entry_pace(timed)

    used = Method.POTENTIAL
    problems: list[str] = []  # why each descent tried failed, in order
    if avoid_observers:
        # U = U_att + U_rep has no term for sight lines; the global cost has
        fallback = "observers given: the global planner weighs their sight lines"
    elif descends:
        assert rho_goal is not None  # computed whenever a descent runs
        progress("potential descent", 0.0)
        for variant in DESCENTS:
            result = _descend(
                model, request, variant, rho_goal, start, goal, lengths, blocked, should_stop
            )
            problem = result[1] or _limit_violation(model, result[0], params, request.no_go_xy_m)
            if problem is None:
                xy, descent = result[0], variant
                break
            problems.append(problem)
        if xy is not None:
            descent_note = (
                f"the paper's potentials as they are failed: {problems[0]}" if problems else None
            )
        elif request.method is Method.POTENTIAL:
            raise NoPathError(f"the potential descent failed: {problems[-1]}")
        else:
            fallback, descent_note = problems[-1], f"the paper's plain descent: {problems[0]}"
    if xy is None or request.method is Method.AUTO:
        progress("global least-cost path", 0.0)
        check_stop(should_stop, "global least-cost path")
        cost = _tactical_cost(model, request, lengths)
        least = partial(
            _global_path, model, cost, allowed(), start, goal, params, blocked, request.no_go_xy_m,
            pace=pace,
        )  # fmt: skip
        if xy is None:
            used, xy = Method.GLOBAL, least()
        else:
            try:
                best = least(hint=False)
            except NoPathError:
                best = None  # the chords find no way where the descent's faces did: keep it
            # auto keeps the descent only where it buys about what the least-cost path
            # does: the paper's potential knows no valley to seek, no visibility
            ratio = (
                1.0
                if best is None
                else _route_cost(model, cost, xy, timed)
                / max(_route_cost(model, cost, best, timed), 1e-9)
            )
            if best is not None and ratio > 1.0 + AUTO_COST_SLACK:
                fallback = (
                    f"the {descent} descent reached the goal, but its route costs "
                    f"{100 * (ratio - 1):.0f} % more under the tactic's cost than the "
                    "least-cost path"
                )
                used, xy, descent = Method.GLOBAL, best, None
            else:
                kept = (
                    "the least-cost planner's chords find no way within the limits"
                    if best is None
                    else f"its route costs {100 * (ratio - 1):+.1f} % against the least-cost path"
                )
                descent_note = f"{descent_note}; {kept}" if descent_note else kept
    progress("report", 0.0)
    check_stop(should_stop, "report")
    baselines = {name: _drape(model, b) for name, b in _baselines(model, start, goal).items()}
    if params.max_slope_deg < 90 or request.no_go_xy_m:
        # the fair yardstick of a limited vehicle: the shortest path it could drive
        try:
            ones = np.ones(mesh.n_vertices)
            fair = _global_path(
                model, ones, allowed(), start, goal, params, blocked, request.no_go_xy_m,
                hint=False,  # a baseline's failure is dropped: no hint to compute
            )  # fmt: skip
            baselines["shortest_within_limits"] = _drape(model, fair)
        except NoPathError:
            pass
    if timed is not None:
        # the yardstick of objective time: the quickest drive, whatever the tactic
        try:
            quickest = _global_path(
                model, np.ones(mesh.n_vertices), allowed(), start, goal, params, blocked,
                request.no_go_xy_m, hint=False, pace=pace,
            )  # fmt: skip
            baselines["fastest_within_limits"] = _drape(model, quickest)
        except NoPathError:
            pass
    xyz = _drape(model, xy)
    progress("exposure", 0.0)
    check_stop(should_stop, "exposure")
    grade = random_observers(model.sight_grid, start.xy_m, goal.xy_m, request.exposure)
    options = sight_options(request.exposure)

    def exposures(route: FloatArray) -> dict[str, RouteExposure | None]:
        return {
            "exposure": exposure_of_route(model.sight_grid, grade, route[:, :2], options)
            if grade
            else None,
            "observer_exposure": exposure_of_route(
                model.sight_grid, request.observers, route[:, :2], options
            )
            if request.observers
            else None,
        }

    motion = request.motion
    report = _report(model, xyz, tactic, lengths, motion=motion, **exposures(xyz))
    georef = mesh.georef
    observers = (*request.observers, *grade)
    if georef is not None:
        lon, lat = georef.frame.to_lonlat(xyz[:, 0], xyz[:, 1])
        o_xy = np.array([o.xy_m for o in observers]).reshape(-1, 2)
        o_lonlat = np.column_stack(georef.frame.to_lonlat(o_xy[:, 0], o_xy[:, 1]))
    else:
        lon = lat = np.zeros(0)
        o_lonlat = np.zeros((0, 2))
    progress("done", 1.0)
    return PlannedPath(
        xyz_m=xyz,
        lon_deg=lon,
        lat_deg=lat,
        vertical_datum=georef.vertical_datum if georef else "unknown",
        method=used,
        fallback_reason=fallback,
        descent=descent,
        descent_note=descent_note,
        report=report,
        baselines={
            name: _report(model, b, tactic, lengths, motion=motion, **exposures(b))
            for name, b in baselines.items()
        },
        baseline_xyz_m=baselines,
        observers=request.observers,
        random_observers=grade,
        exposure_params=request.exposure,
        observers_lonlat=o_lonlat,
        motion=motion,
        objective=request.objective,
    )


def _descent_climb_m(
    model: TerrainModel, request: PlanRequest, lengths: Lengths, start: _Endpoint, straight_m: float
) -> float:
    """How far past the start's goal distance the paper's descent can go, metres.

    The walk descends ``U = U_att(rho_goal) + U_rep``, and ``U_rep >= 0``: wherever it
    goes, ``U_att(rho_goal) <= U(start)``, so ``rho_goal`` exceeds the start's by at most
    what ``U_att`` gains for ``U_rep(start)``: ``U_rep d / zeta`` on its cone, at most
    ``d sqrt(2 U_rep / zeta)`` on its parabola (the start's face corners give the largest
    ``U_rep``). A start clear of the lines has ``U_rep = 0``: the march stops at the
    start's distance, where it went on by the straight length before (twice the radius).
    Never more than that straight length.
    """
    params = request.params
    obstacle = model.fields.obstacle_m(request.tactic)[start.corners]
    u_rep = float(
        np.max(
            repulsive_potential(obstacle, lengths.keep_off_m, params.repulsion, clamp=params.clamp)
        )
    )
    if not (params.zeta > 0 and math.isfinite(u_rep)):
        return straight_m
    d_m = lengths.transition_m
    climb = max(u_rep * d_m / params.zeta, d_m * math.sqrt(2.0 * u_rep / params.zeta))
    return min(straight_m, climb)


def _endpoints(model: TerrainModel, request: PlanRequest) -> tuple[_Endpoint, _Endpoint]:
    mesh = model.mesh
    points = np.array([request.start_xy_m, request.goal_xy_m])
    faces, bary = model.locator.locate(points)
    out = []
    for which, xy, f, b in zip(("start", "goal"), points, faces, bary, strict=True):
        if f < 0:
            raise PointOffTerrainError(which, float(xy[0]), float(xy[1]))
        out.append(_Endpoint((float(xy[0]), float(xy[1])), int(f), b, mesh.faces[f].copy()))
    if np.hypot(*(points[1] - points[0])) < 1e-6:
        raise InvalidInputError("start and goal are the same point")
    return out[0], out[1]


def _descend(
    model: TerrainModel,
    request: PlanRequest,
    variant: Descent,
    rho_goal: FloatArray,
    start: _Endpoint,
    goal: _Endpoint,
    lengths: Lengths,
    blocked: BoolArray | None,
    should_stop: StopCheck,
) -> tuple[FloatArray, str | None]:
    """Run the paper's descent; returns the path and None, or the partial walk and why it failed.

    ``"paper"``: ``U = U_att(rho_goal) + U_rep(rho)`` as the paper has it, tried first
    (where it reaches, its path is the paper's). ``"navigation"``: ``U_att(rho_nav) +
    fade * U_rep(rho_open)`` (:mod:`planner.navigation`): the same two potentials, the
    repulsion acting from the lines with their passes opened, the attraction measured
    around the walls, the repulsion fading at the goal.
    """
    if variant == "paper":
        potential = total_potential(
            rho_goal, model.fields.obstacle_m(request.tactic), lengths, request.params
        )
        return _walk(
            model, potential, start, goal, lengths, request.params.max_steps_factor, should_stop
        )
    mesh, params = model.mesh, request.params
    obstacle = model.fields.open_obstacle_m(request.tactic)
    walls = _walls(model, obstacle, start, goal, params, lengths, blocked)
    nav = model.solver.distance_to_points_m(
        [goal.face],
        [goal.barycentric],
        blocked=walls,
        until_reached=start.corners,
        # the walk starts at the start's distance and descends: a margin for the fits and
        # for what the repulsion may push it up; past it the fill below extends the field
        beyond_m=2.0 * lengths.transition_m + 20.0 * mesh.mean_edge_length_m,
        should_stop=should_stop,
    )
    if not np.isfinite(nav[start.corners]).any():
        return np.asarray([start.xy_m], dtype=np.float64), (
            "no pass leads from the start to the goal: the avoided lines (with terrain "
            "steeper than the vehicle's limit and the no-go areas) wall it off"
        )
    nav = fill_unreached(mesh.vertices[:, :2], nav)
    potential = attractive_potential(nav, lengths.transition_m, params.zeta) + goal_fade(
        nav, lengths.keep_off_m
    ) * repulsive_potential(obstacle, lengths.keep_off_m, params.repulsion, clamp=params.clamp)
    return _walk(model, potential, start, goal, lengths, params.max_steps_factor, should_stop)


def _walls(
    model: TerrainModel,
    obstacle: FloatArray,
    start: _Endpoint,
    goal: _Endpoint,
    params: SearchParams,
    lengths: Lengths,
    blocked: BoolArray | None,
) -> BoolArray:
    """(V,) bool: the vertices the descent's goal distance goes around.

    The band within ``WALL_KEEP_OFF * rho_o`` of the (opened) avoided lines, at least
    half an edge wide so no face update leaks across; each endpoint's way out of it
    (:func:`planner.navigation.endpoint_openings`); the corners of faces steeper than
    the vehicle's limit; the no-go vertices. The endpoints' own corners stay open.
    """
    mesh = model.mesh
    xy = mesh.vertices[:, :2]
    core = 0.5 * model.longest_edge_m
    # never wider than the cut at a pass allows, or a large keep-off would seal them all
    reach = min(
        WALL_KEEP_OFF * lengths.keep_off_m,
        0.8 * PASS_HALF_GAP_SCALES * model.features.scale_m,
    )
    walls = obstacle <= np.maximum(reach, core)
    if walls.any():
        ends = [(end.xy_m, float(obstacle[end.corners].min())) for end in (start, goal)]
        walls &= ~endpoint_openings(xy, obstacle, ends, 2.0 * lengths.keep_off_m, core)
    if params.max_slope_deg < 90:
        steep = (model.face_slope_deg > params.max_slope_deg).astype(np.float64)
        walls |= np.asarray(mesh.vertex_faces @ steep).ravel() > 0
    if blocked is not None:
        walls |= blocked
    walls[start.corners] = False
    walls[goal.corners] = False
    return walls


def _walk(
    model: TerrainModel,
    potential: FloatArray,
    start: _Endpoint,
    goal: _Endpoint,
    lengths: Lengths,
    steps_factor: float,
    should_stop: StopCheck,
) -> tuple[FloatArray, str | None]:
    """Descend `potential` from start to goal in steps of ``lengths.step_m``.

    The walk gives up after ``5 rho_o`` without progress towards the goal (the paper's
    20 ``rho_e`` at ``rho_o = 4 rho_e``).
    """
    mesh = model.mesh
    step_m = lengths.step_m
    straight_m = float(np.hypot(*np.subtract(goal.xy_m, start.xy_m)))
    finite = np.isfinite(potential)
    ceiling = float(potential[finite].max()) if finite.any() else 1.0
    # unreached vertices are far: make them the highest ground of the potential
    potential = np.where(finite, potential, 2.0 * abs(ceiling) + 1.0)
    goal_vertex = int(goal.corners[np.argmin(goal.corner_distances_m(mesh))])
    row = mesh.vertex_faces.getrow(goal_vertex)
    goal_faces = np.asarray(row.indices, dtype=np.int64)
    max_steps = int(steps_factor * straight_m / step_m) + 2000
    result = descend(
        model.locator,
        potential,
        start.xy_m,
        goal.xy_m,
        goal_faces,
        step_m=step_m,
        max_steps=max_steps,
        patience=int(5.0 * lengths.keep_off_m / step_m),
        should_stop=should_stop,
    )
    if result.status == "reached":
        return result.xy_m, None
    return result.xy_m, f"{result.reason} (near {_where(mesh, result.xy_m[-1])})"


def _where(mesh: Mesh, xy: FloatArray) -> str:
    """Describe a point for humans: lon/lat when the terrain has them, else local metres."""
    if mesh.georef is None:
        return f"x {xy[0]:.0f} m, y {xy[1]:.0f} m"
    lon, lat = mesh.georef.frame.to_lonlat([xy[0]], [xy[1]])
    return f"lon {lon[0]:.5f}, lat {lat[0]:.5f}"


def _limit_violation(
    model: TerrainModel,
    xy: FloatArray,
    params: SearchParams,
    no_go: tuple[FloatArray, ...],
) -> str | None:
    """Return why a path breaks a vehicle limit, or None when it keeps them all.

    `xy` is the (N, 2) plan path; it enters a no-go polygon when a point lies in one or
    a segment meets one (exact, so a strip narrower than a cell counts too).
    """
    faces, _ = model.locator.locate(xy)
    faces = faces[faces >= 0]
    steepest = float(model.face_slope_deg[faces].max()) if faces.size else 0.0
    if steepest > params.max_slope_deg:
        return (
            f"the descent crosses {steepest:.1f} degree ground, steeper than the vehicle's "
            f"limit of {params.max_slope_deg:g}"
        )
    for polygon in no_go:
        if segments_meet_polygon(xy[:-1], xy[1:], polygon).any() or (
            PolygonPath(polygon).contains_points(xy).any()
        ):
            return "the descent enters a no-go area"
    return None


def _no_path_hint(
    error: NoPathError,
    model: TerrainModel,
    start: _Endpoint,
    goal: _Endpoint,
    params: SearchParams,
    no_go: tuple[FloatArray, ...],
) -> NoPathError:
    """Return `error` saying what slope limit would connect start and goal, if any would.

    The answer is exact for this graph: the steepest chord of the gentlest route
    (:func:`planner.search.gentlest_slope_deg`), rounded up to 0.1 degree, so planning
    again with that limit finds a route.
    """
    if params.max_slope_deg >= 90:
        return error
    try:
        usable = arc_allowed(model.mesh, model.graph, max_slope_deg=90.0, polygons=no_go)
        needed = gentlest_slope_deg(
            model.graph, model.mesh.n_vertices, usable, start.corners, goal.corners
        )
    except MemoryError:  # the hint is a courtesy: never let it replace the answer
        return error
    if needed is None:
        return NoPathError(
            f"{error}; no slope limit would help: no-go areas or holes in the terrain "
            "separate the start from the goal",
            connecting_slope_deg=None,
        )
    limit = tenth_at_least(needed)
    return NoPathError(
        f"{error}: the gentlest route climbs {needed:.2f} degree ground, so a slope limit "
        f"of {limit:g} degrees (now {params.max_slope_deg:g}) would connect them",
        connecting_slope_deg=limit,
    )


def _global_path(
    model: TerrainModel,
    cost: FloatArray,
    allowed: BoolArray,
    start: _Endpoint,
    goal: _Endpoint,
    params: SearchParams,
    blocked: BoolArray | None,
    no_go: tuple[FloatArray, ...],
    *,
    hint: bool = True,
    pace: FloatArray | None = None,
) -> FloatArray:
    """Least-cost path for `cost` per metre (V,) on the `allowed` chords, straightened.

    `hint`: a failure says what slope limit would connect the endpoints (see
    :func:`_no_path_hint`). `pace` (2A,): the cost is per unit of time instead
    (:func:`planner.search.entry_pace`).
    """
    mesh = model.mesh
    rho_e = mesh.mean_edge_length_m
    try:
        vertices = least_cost_path(
            mesh,
            model.graph,
            model.graph_matrix,
            allowed,
            cost,
            (start.corners, start.corner_distances_m(mesh)),
            (goal.corners, goal.corner_distances_m(mesh)),
            entry_pace=pace,
        )
    except NoPathError as exc:
        if not hint:
            raise
        raise _no_path_hint(exc, model, start, goal, params, no_go) from None
    raw = np.vstack([start.xy_m, mesh.vertices[vertices, :2], goal.xy_m])
    dense = densify(raw, 0.5 * rho_e)
    ok_at = None if blocked is None else ~blocked
    relaxed = relax_path(dense, model.locator, ok_at, max_shift_m=0.5 * rho_e)
    if _limit_violation(model, relaxed, params, no_go) is not None:
        # Straightening would leave admissible ground: keep the graph's own chords, each
        # on admissible ground by construction, driven straight vertex to vertex.
        return raw
    return relaxed


AUTO_COST_SLACK = 0.05
"""How much more (a share) the descent's route may cost than the least-cost path's for
``auto`` to keep it."""


def _route_cost(
    model: TerrainModel, cost: FloatArray, xy: FloatArray, motion: GroundMotion | None = None
) -> float:
    """Return the integral of `cost` per metre (V,) along the plan path `xy` (N, 2).

    With `motion` (objective time) each metre counts its pace ``v_top / v(grade)``, as
    the least-cost search weighs its chords.
    """
    mesh = model.mesh
    dense = densify(np.asarray(xy, dtype=np.float64), 0.5 * mesh.mean_edge_length_m)
    per_metre = model.locator.interpolate(cost, dense)
    z = model.locator.interpolate(mesh.raw_z_m if motion else mesh.vertices[:, 2], dense)
    plan = np.hypot(*np.diff(dense, axis=0).T)
    rise = np.nan_to_num(np.diff(z))  # off the mesh: flat
    step = np.hypot(plan, rise)
    if motion is not None:
        step = step * motion.pace(plan, rise)
    mid = 0.5 * (per_metre[1:] + per_metre[:-1])
    return float(np.sum(np.nan_to_num(mid, nan=1.0) * step))


def _tactical_cost(model: TerrainModel, request: PlanRequest, lengths: Lengths) -> FloatArray:
    params = request.params
    terms = _crossing_terms(model, request.tactic, params.pass_weight, lengths.keep_off_m)
    cost = cost_per_metre(
        model.fields.obstacle_m(request.tactic),
        lengths.keep_off_m,
        params.feature_weight,
        preferred_m=model.fields.preferred_m(request.tactic),
        preference=params.preference,
        crossing_factor=terms[0],
        height_cost=terms[1],
    )
    hides = tactic_spec(request.tactic).hides
    if hides and request.exposure.visibility_weight > 0:
        cost = cost + request.exposure.visibility_weight * model.visibility
    if request.observers and hides and request.exposure.weight > 0:
        options = sight_options(request.exposure)
        share = np.zeros(model.sight_grid.shape)
        for observer in request.observers:
            share += model.viewshed(observer, options)
        share /= len(request.observers)
        cost = cost + exposure_cost(model.sight_grid, share, model.mesh, request.exposure)
    return cost


def _crossing_terms(
    model: TerrainModel, tactic: Tactic, pass_weight: float, keep_off_m: float
) -> tuple[FloatArray | None, FloatArray | None]:
    """Return the obstacle penalty's factor (V,) and an added height cost (V,) per metre.

    ``h`` is how high a ridge stands above its surroundings for covert, how deep a
    valley lies for surveil (:class:`ObstacleFields`), and ``h_ref`` its median over
    the vertices within the keep-off of the avoided lines (a typical crossing). The
    penalty of crossing a line is scaled by ``(h / h_ref) ** pass_weight`` (``h / h_ref``
    clipped to [0.1, 3], the factor to at most 4): a saddle half as high as the ridge
    around it costs half as much to cross at ``pass_weight = 1``, an eighth at 3, so a
    covert route crosses a ridge at its pass, and a surveil route leaves a ridge where
    the valley beside it is shallowest. The added cost ``0.25 * min(h / h_ref, 2)`` per
    metre holds where no line was kept too (the border band, ridges too weak to count),
    so crossing just past a line's end is not free.
    """
    if pass_weight <= 0:
        return None, None
    fields = model.fields
    h = fields.relief_m(tactic)
    near = fields.obstacle_m(tactic) <= keep_off_m
    sample = h[near & (h > 0)]
    if not sample.size:
        sample = h[h > 0]
    if not sample.size:
        return None, None
    ratio = h / (float(np.median(sample)) or 1.0)
    factor = np.minimum(np.clip(ratio, 0.1, 3.0) ** pass_weight, 4.0)
    extra = 0.25 * np.minimum(ratio, 2.0)
    return np.asarray(factor, dtype=np.float64), np.asarray(extra, dtype=np.float64)


def _baselines(model: TerrainModel, start: _Endpoint, goal: _Endpoint) -> dict[str, FloatArray]:
    """Return the straight line and the shortest path over the surface, (P, 2) plan points.

    The shortest path is the least-length path on the planner's own chord graph, every
    chord open, straightened as the planned route is: the yardstick is measured the way
    the route is. Against the steepest descent of the geodesic goal distance it is 0.2-0.3 %
    longer (median; at most 1.8 %) on the demo and N00E010 TIN, in a third of the time
    (which per plan was one fast march of the goal distance and a walk).
    """
    rho_e = model.mesh.mean_edge_length_m
    line = densify(np.array([start.xy_m, goal.xy_m]), 0.5 * rho_e)
    faces, _ = model.locator.locate(line)
    out = {"straight": line[faces >= 0]}
    every = np.ones(len(model.graph.length_m), dtype=bool)
    unlimited = SearchParams(max_slope_deg=90.0)
    with suppress(NoPathError):  # another component of the terrain: no surface path at all
        out["shortest"] = _global_path(
            model, np.ones(model.mesh.n_vertices), every, start, goal, unlimited, None, (),
            hint=False,
        )  # fmt: skip
    return out


def _drape(model: TerrainModel, xy: FloatArray) -> FloatArray:
    """(P, 3): plan points with the source terrain height under them."""
    z = model.locator.interpolate(model.mesh.raw_z_m, xy)
    # graph vertices lie exactly on mesh vertices: their heights are the vertices' own
    keep = np.isfinite(z)
    return np.column_stack([xy[keep], z[keep]])


def _report(
    model: TerrainModel,
    xyz: FloatArray,
    tactic: Tactic,
    lengths: Lengths,
    *,
    exposure: RouteExposure | None = None,
    observer_exposure: RouteExposure | None = None,
    motion: GroundMotion | None = None,
) -> PathReport:
    report = path_report(
        xyz,
        model.locator,
        obstacle_m=model.fields.obstacle_m(tactic),
        preferred_m=model.fields.preferred_m(tactic),
        relief_m=model.relief_m(lengths.relief_radius_m),
        face_slope_deg=model.face_slope_deg,
        near_m=lengths.keep_off_m,
        slope_window_m=model.slope_window_m,
        relief_radius_m=lengths.relief_radius_m,
    )
    return replace(
        report,
        exposure=exposure,
        observer_exposure=observer_exposure,
        travel_time_s=None if motion is None else motion.time_s(xyz),
        energy_wh=None if motion is None else motion.energy_j(xyz) / 3600.0,
    )
