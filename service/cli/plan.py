"""``ridgevalley plan``: terrain + endpoints + tactic -> path, report and mission files."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from mavlink import (
    PROFILES,
    MissionOptions,
    get_profile,
    mission_datum,
)
from planner import Mesh, Terrain, TerrainWindow
from planner.export import plan_geojson, plan_report
from planner.geo import parse_crs
from planner.motion import GroundMotion
from planner.params import (
    ExposureParams,
    FeatureParams,
    MeshParams,
    SearchParams,
    vehicle_max_slope_deg,
)
from planner.pipeline import TerrainModel, plan_path, prepare_terrain
from planner.pipeline_types import MAX_OBSERVERS, Method, Objective, PlannedPath, PlanRequest
from planner.tactics import DEFAULT_TACTIC, Tactic, tactic_help
from planner.terrain import DEFAULT_WINDOW_CELLS, MIN_WINDOW_MARGIN_M
from planner.visibility import Observer, RouteExposure
from service.cli.files import atomic_write, load_terrain, read_bytes, write_preview
from service.cli.mission import (
    add_fence_options,
    add_mission_options,
    fence_options,
    mission_options,
    write_fence_files,
    write_mission_files,
    write_rally_file,
)
from service.cli.progress import TerminalProgress
from service.render.preview import flight_profile
from service.route_missions import FenceOptions, VehicleProducts, vehicle_products
from service.vehicles import DEFAULT_GROUND_SPEED_M_S, MOTION_FIELDS, ground_motion


class PlanInputError(Exception):
    """A bad command-line value (coordinates, no-go file)."""

    code: ClassVar[str] = "invalid_input"


def parse_point(text: str) -> tuple[float, float]:
    """Parse ``"X,Y"`` (lon,lat or easting,northing) into two finite floats."""
    parts = text.replace(" ", "").split(",")
    try:
        x, y = (float(p) for p in parts)
    except ValueError:
        raise PlanInputError(f"expected two numbers X,Y (e.g. -84.3,36.6), got {text!r}") from None
    if not (np.isfinite(x) and np.isfinite(y)):
        raise PlanInputError(f"coordinates must be finite, got {text!r}")
    return x, y


def to_local(
    terrain: Terrain | Mesh, point: tuple[float, float], points_crs: str
) -> tuple[float, float]:
    """Convert a point given in `points_crs` ("lonlat", "terrain" or any CRS) to local metres."""
    georef = terrain.georef
    if georef is None:
        return point
    if points_crs == "lonlat":
        lon, lat = point
        if not (-180 <= lon <= 180 and -90 <= lat <= 90):
            raise PlanInputError(
                f"({lon}, {lat}) is not a longitude,latitude; for the terrain's own CRS "
                "pass --points-crs terrain"
            )
        x, y = georef.frame.from_lonlat([lon], [lat])
    else:
        crs = parse_crs(georef.source_crs if points_crs == "terrain" else points_crs)
        x, y = georef.frame.from_crs(crs, [point[0]], [point[1]])
    return float(x[0]), float(y[0])


def _geojson_features(path: Path, terrain: Terrain | Mesh, what: str) -> list[Any]:
    """Return the features of a GeoJSON file (a bare geometry counts as one feature)."""
    try:
        document = json.loads(read_bytes(path))
    except json.JSONDecodeError as exc:
        raise PlanInputError(f"{path} is not JSON: {exc.msg} at line {exc.lineno}") from None
    if terrain.georef is None:
        raise PlanInputError(f"{what} need a georeferenced terrain")
    return list(document.get("features", [document])) if isinstance(document, dict) else []


def read_no_go(path: Path, terrain: Terrain | Mesh) -> tuple[np.ndarray, ...]:
    """Read GeoJSON (Multi)Polygons in lon/lat into local plan polygons (outer rings)."""
    features = _geojson_features(path, terrain, "no-go areas")
    assert terrain.georef is not None  # _geojson_features refuses terrain without one
    polygons = []
    for feature in features:
        geometry = feature.get("geometry", feature) if isinstance(feature, dict) else {}
        kind = geometry.get("type") if isinstance(geometry, dict) else None
        rings = []
        if kind == "Polygon":
            rings = [geometry["coordinates"][0]]
        elif kind == "MultiPolygon":
            rings = [poly[0] for poly in geometry["coordinates"]]
        for ring in rings:
            lonlat = np.asarray(ring, dtype=np.float64)[:, :2]
            x, y = terrain.georef.frame.from_lonlat(lonlat[:, 0], lonlat[:, 1])
            polygons.append(np.column_stack([x, y]))
    if not polygons:
        raise PlanInputError(f"{path} holds no Polygon or MultiPolygon")
    return tuple(polygons)


def parse_observer(text: str, terrain: Terrain | Mesh, points_crs: str, index: int) -> Observer:
    """Parse ``--observer X,Y[,EYE_M[,RANGE_M]]`` (position as --start) into an Observer."""
    values = observer_values(text)
    xy = to_local(terrain, (values[0], values[1]), points_crs)
    eye = values[2] if len(values) > 2 else ExposureParams().random_eye_m
    reach = values[3] if len(values) > 3 else None
    return _observer(xy, eye, reach, f"observer {index}", f"--observer {text}")


def observer_values(text: str) -> list[float]:
    """Return the 2 to 4 finite numbers of ``--observer X,Y[,EYE_M[,RANGE_M]]``."""
    parts = text.replace(" ", "").split(",")
    if not 2 <= len(parts) <= 4:
        raise PlanInputError(
            f"--observer expects X,Y[,EYE_M[,RANGE_M]] (e.g. -84.3,36.6,2,5000), got {text!r}"
        )
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise PlanInputError(f"--observer: {text!r} is not numbers") from None
    if not all(np.isfinite(values)):
        raise PlanInputError(f"--observer: values must be finite, got {text!r}")
    return values


def _observer(
    xy: tuple[float, float], eye: float, reach: float | None, label: str, where: str
) -> Observer:
    try:
        return Observer(xy, eye_m=eye, range_m=reach, label=label)
    except ValueError as exc:
        raise PlanInputError(f"{where}: {exc}") from None


def read_observers(path: Path, terrain: Terrain | Mesh, first: int) -> list[Observer]:
    """Read GeoJSON Points (lon/lat) with optional ``eye_m``, ``range_m``, ``name`` properties."""
    features = _geojson_features(path, terrain, "observers from a GeoJSON file")
    out: list[Observer] = []
    for feature in features:
        if not isinstance(feature, dict):
            continue
        geometry = feature.get("geometry", feature)
        props = feature.get("properties") or {}
        kind = geometry.get("type") if isinstance(geometry, dict) else None
        if kind == "Point":
            points = [geometry.get("coordinates")]
        elif kind == "MultiPoint":
            points = list(geometry.get("coordinates") or [])
        else:
            continue
        for point in points:
            try:
                lon, lat = float(point[0]), float(point[1])
                eye = float(props.get("eye_m", ExposureParams().random_eye_m))
                reach = props.get("range_m")
                reach = None if reach is None else float(reach)
            except (TypeError, ValueError, IndexError):
                raise PlanInputError(
                    f"{path}: a Point needs [lon, lat] and numeric eye_m/range_m"
                ) from None
            label = str(props.get("name") or props.get("label") or f"observer {first + len(out)}")
            xy = to_local(terrain, (lon, lat), "lonlat")
            out.append(_observer(xy, eye, reach, label, f"{path}: {label}"))
    if not out:
        raise PlanInputError(f"{path} holds no Point or MultiPoint")
    return out


@dataclass(frozen=True)
class PlanOutputs:
    """What ``plan`` wrote."""

    path_geojson: Path
    report_json: Path
    preview_png: Path
    mission_files: list[Path]


def run_plan(
    model: TerrainModel,
    request: PlanRequest,
    out_dir: Path,
    *,
    vehicle: str | None,
    progress: TerminalProgress,
    mission: MissionOptions | None = None,
    fence: FenceOptions | None = None,
    rally: int = 0,
    preview: Path | None = None,
    title: str | None = None,
) -> tuple[PlannedPath, PlanOutputs]:
    """Plan on a prepared tile; write path.geojson, report.json, preview.png, missions.

    `mission` holds the mission options (its ``vertical_datum`` is replaced by the
    path's, as :func:`mavlink.mission_datum` reads it); None: the defaults. `fence`
    (with a vehicle) adds the geofence to each .plan and writes fence.waypoints; `rally`
    rally points (the least-seen places along the route) go into each .plan's
    rallyPoints and rally.waypoints.
    """
    path = plan_path(model, request, progress=progress)
    document = plan_geojson(path, model, request)
    out_dir.mkdir(parents=True, exist_ok=True)
    path_file, report_file = out_dir / "path.geojson", out_dir / "report.json"
    atomic_write(path_file, json.dumps(document).encode())
    report = plan_report(path, model, request)

    def save_report() -> None:
        atomic_write(report_file, (json.dumps(report, indent=2) + "\n").encode())

    # The path and its report are written before the mission is built, so a mission
    # error never loses the plan; the report then names the error.
    save_report()
    options = replace(
        mission or MissionOptions(vertical_datum="unknown"),
        vertical_datum=mission_datum(path.vertical_datum),
    )
    products = VehicleProducts()
    if vehicle is not None:
        progress("mission", 0.0)
        for old in [
            *out_dir.glob("mission.*"), *out_dir.glob("mission_[0-9][0-9].*"),
            *out_dir.glob("fence.waypoints"), *out_dir.glob("rally.waypoints"),
        ]:  # fmt: skip
            old.unlink()  # an earlier run's missions must not sit beside this report
        products = vehicle_products(
            path, model, request, vehicle, options, fence=fence, rally=rally
        )
    missions = products.missions
    progress("picture", 0.0)
    flight = flight_profile(path, model, missions, options.clearance_m) if missions else None
    rally_at = products.rally_points
    picture = write_preview(
        preview or out_dir / "preview.png", model, path, request, title=title, flight=flight,
        rally_xy_m=path.xyz_m[[p.index for p in rally_at], :2] if rally_at else None,
    )  # fmt: skip
    if products.error is not None:  # the report names it; the path and picture stay
        report.update(products.report())
        save_report()
        progress.close()
        raise products.error
    mission_files: list[Path] = []
    for k, part in enumerate(missions, start=1):
        stem = "mission" if len(missions) == 1 else f"mission_{k:02d}"
        mission_files += write_mission_files(
            out_dir, part, stem=stem, fence=products.fence, rally=products.rally
        )
    if missions:
        report.update(products.report())
        report["mission"]["files"] = [p.name for p in mission_files]
        if products.fence is not None:
            report["fence"]["files"] = [p.name for p in write_fence_files(out_dir, products.fence)]
            mission_files += [out_dir / name for name in report["fence"]["files"]]
        if products.rally:
            mission_files += write_rally_file(out_dir, products.rally)
        save_report()
    progress.close()
    return path, PlanOutputs(path_file, report_file, picture, mission_files)


def cmd_plan(args: argparse.Namespace) -> int:
    """Plan a tactical path and write its files."""
    progress = TerminalProgress(quiet=args.quiet)
    progress("reading terrain", 0.0)
    terrain = load_terrain(
        args.terrain,
        crs=args.crs,
        vertical_datum=args.vertical_datum,
        max_cells=args.max_cells,
        window=plan_window(args),
    )
    start = to_local(terrain, parse_point(args.start), args.points_crs)
    goal = to_local(terrain, parse_point(args.goal), args.points_crs)
    no_go = read_no_go(Path(args.no_go), terrain) if args.no_go else ()
    observers = [
        parse_observer(text, terrain, args.points_crs, i + 1)
        for i, text in enumerate(args.observer or [])
    ]
    if args.observers:
        observers += read_observers(Path(args.observers), terrain, len(observers) + 1)
    if len(observers) > MAX_OBSERVERS:
        raise PlanInputError(f"at most {MAX_OBSERVERS} observers, got {len(observers)}")
    aircraft = args.vehicle is not None and get_profile(args.vehicle).is_aircraft
    max_slope_deg = vehicle_max_slope_deg(args.max_slope_deg, aircraft=aircraft)
    params = SearchParams(
        zeta=args.zeta,
        eta=args.eta,
        max_slope_deg=max_slope_deg,
        keep_off_m=args.keep_off_m,
        pass_weight=args.pass_weight,
    )
    request = PlanRequest(
        start_xy_m=start,
        goal_xy_m=goal,
        tactic=Tactic(args.tactic),
        method=Method(args.method),
        params=params,
        no_go_xy_m=no_go,
        observers=tuple(observers),
        exposure=exposure_params(args),
        motion=motion_of(args),
        objective=Objective(args.objective),
    )
    if args.simplify_m is None:  # not given: a TIN for large rasters
        cells = terrain.elevation_m.size if isinstance(terrain, Terrain) else 0
        mesh_params = MeshParams.for_cells(cells)
    else:  # 0 keeps the full grid
        mesh_params = MeshParams(simplify_m=args.simplify_m or None)
    feature_params = FeatureParams(min_height_m=args.strength_m, feature_scale_m=args.smooth_m)
    model = prepare_terrain(
        terrain, mesh_params=mesh_params, feature_params=feature_params, progress=progress
    )
    out = Path(args.output)
    path, outputs = run_plan(
        model,
        request,
        out,
        vehicle=args.vehicle,
        mission=mission_options(args, "unknown"),
        fence=fence_options(args, Path(args.no_go) if args.no_go else None),
        rally=args.rally,
        progress=progress,
        preview=Path(args.preview) if args.preview else None,
        title=f"{request.tactic.value} path on {Path(args.terrain).name}",
    )
    window = terrain.georef.window if terrain.georef is not None else None
    print_summary(path, outputs, out, window_note=window.summary if window else None)
    return 0


def plan_window(args: argparse.Namespace) -> TerrainWindow | None:
    """Return the part of a large raster to read: around start and goal, with observers.

    None with ``--whole-raster``. Rasters over 4 M cells, or over ``--max-cells`` when
    it is lower, are windowed; any raster is when ``--window-margin-m`` is given.
    Malformed points are refused here (``invalid_input``), before anything is read.
    """
    if args.whole_raster:
        return None
    if args.window_margin_m is not None and not args.window_margin_m >= 0:
        raise PlanInputError(f"--window-margin-m must be 0 or more, got {args.window_margin_m}")
    ends = (parse_point(args.start), parse_point(args.goal))
    observers = tuple(
        (values[0], values[1]) for values in map(observer_values, args.observer or [])
    )
    lonlat = _geojson_points(Path(args.observers)) if args.observers else []
    crs = {"lonlat": "EPSG:4326", "terrain": None}.get(args.points_crs, args.points_crs)
    above = 0 if args.window_margin_m is not None else min(DEFAULT_WINDOW_CELLS, args.max_cells)
    return TerrainWindow(
        points=ends,
        crs=crs,
        observers=observers,
        lonlat_observers=tuple(lonlat),
        margin_m=args.window_margin_m,
        above_cells=above,
    )


def _geojson_points(path: Path) -> list[tuple[float, float]]:
    """Return the (lon, lat) of every Point and MultiPoint in a GeoJSON file.

    Anything else is skipped: :func:`read_observers` says what is wrong with the file.
    """
    try:
        document = json.loads(read_bytes(path))
    except (json.JSONDecodeError, UnicodeDecodeError):
        return []
    features = document.get("features", [document]) if isinstance(document, dict) else []
    out: list[tuple[float, float]] = []
    for feature in features if isinstance(features, list) else []:
        geometry = feature.get("geometry", feature) if isinstance(feature, dict) else None
        if not isinstance(geometry, dict):
            continue
        coords: Any = geometry.get("coordinates")
        kind = geometry.get("type")
        points = [coords] if kind == "Point" else coords if kind == "MultiPoint" else []
        for point in points if isinstance(points, list) else []:
            if isinstance(point, list) and len(point) >= 2:
                try:
                    out.append((float(point[0]), float(point[1])))
                except (TypeError, ValueError):
                    continue
    return out


def exposure_params(args: argparse.Namespace) -> ExposureParams:
    """Return the exposure options of ``plan`` / ``demo`` as :class:`ExposureParams`."""
    return ExposureParams(
        target_m=args.vehicle_height_m,
        curvature_coefficient=args.curvature_coefficient,
        random_count=args.random_observers,
        random_seed=args.exposure_seed,
        visibility_weight=args.visibility_weight,
    )


def _duration(seconds: float) -> str:
    """``1 h 05 min``, ``12 min 30 s`` or ``45 s``."""
    whole = round(seconds)
    hours, rest = divmod(whole, 3600)
    minutes, secs = divmod(rest, 60)
    if hours:
        return f"{hours} h {minutes:02d} min"
    return f"{minutes} min {secs:02d} s" if minutes else f"{secs} s"


def _metres(value: float | None) -> str:
    return "none (no such line)" if value is None else f"{value:.0f} m"


def print_summary(
    path: PlannedPath, outputs: PlanOutputs, out: Path, *, window_note: str | None = None
) -> None:
    """Tell the user what was planned and where the files are.

    `window_note` says which part of a large raster was read (the reader's note).
    """
    r = path.report
    if window_note is not None:
        print(f"terrain: {window_note} (--whole-raster plans on all of it)")
    how = (
        "the paper's potential descent"
        + (
            " (passes opened, goal distance round the lines)"
            if path.descent == "navigation"
            else ""
        )
        if path.method.value == "potential"
        else "the global least-cost planner"
        + (
            f" (auto did not use the descent: {path.fallback_reason})"
            if path.fallback_reason
            else ""
        )
    )
    print(f"path: {r.length_m / 1000:.2f} km by {how}, {len(path.xyz_m):,} points")
    if path.descent_note:
        print(f"descent: {path.descent_note}")
    print(
        f"  climbs {r.elevation_gain_m:.0f} m, descends {r.elevation_loss_m:.0f} m, "
        f"steepest {r.max_slope_deg:.1f} deg"
    )
    if r.travel_time_s is not None and r.energy_wh is not None:
        print(
            f"  drives in {_duration(r.travel_time_s)} on {r.energy_wh:.0f} Wh "
            f"(objective {path.objective.value})"
            + "".join(
                f"; {name} {_duration(b.travel_time_s)}"
                for name, b in path.baselines.items()
                if b.travel_time_s is not None and name != "straight"
            )
        )
    print(f"  independent of the objective: relative height (TPI at {r.relief_radius_m:.0f} m)")
    print(f"    {'this path':22s} {r.mean_relative_height_m:+7.1f} m")
    for name, b in path.baselines.items():
        print(f"    {name:22s} {b.mean_relative_height_m:+7.1f} m, {b.length_m / 1000:.2f} km")
    _print_exposure(path)
    print(
        "  from the planner's own fields: distance to avoided lines min "
        f"{_metres(r.min_obstacle_distance_m)}, mean {_metres(r.mean_obstacle_distance_m)}"
    )
    files = [outputs.path_geojson, outputs.report_json, outputs.preview_png, *outputs.mission_files]
    print(f"results in {out.resolve()}/: " + ", ".join(p.name for p in files))


def _seen(e: RouteExposure | None) -> str:
    if e is None:
        return "n/a"
    longest = (
        f"{e.longest_exposed_m / 1000:.2f} km"
        if e.longest_exposed_m >= 1000
        else (f"{e.longest_exposed_m:.0f} m")
    )
    return f"{100 * e.seen_share:5.1f} % of its length, longest {longest}"


def _print_exposure(path: PlannedPath) -> None:
    """Print what observers see of the path and of each baseline."""
    params, r = path.exposure_params, path.report
    routes = [("this path", r), *path.baselines.items()]
    if r.exposure is not None:
        reach = f"{params.random_range_m / 1000:g} km"
        print(
            f"  exposure (line of sight to a {params.target_m:g} m vehicle): "
            f"{len(path.random_observers)} random observers (seed {params.random_seed}, "
            f"eye {params.random_eye_m:g} m, range {reach}) see"
        )
        for name, report in routes:
            print(f"    {name:22s} {_seen(report.exposure)}")
    if r.observer_exposure is not None:
        print(f"  the {len(path.observers)} given observers see")
        for name, report in routes:
            print(f"    {name:22s} {_seen(report.observer_exposure)}")
        shares = ", ".join(
            f"{o.label} {100 * s:.0f} %"
            for o, s in zip(path.observers, r.observer_exposure.per_observer_share, strict=True)
        )
        print(f"    this path, by observer: {shares}")


def add_exposure_options(parser: argparse.ArgumentParser) -> None:
    """Observers and how exposure is measured (``plan`` and ``demo``)."""
    defaults = ExposureParams()
    parser.add_argument(
        "--observer",
        action="append",
        metavar="X,Y[,EYE_M[,RANGE_M]]",
        help="somebody to stay out of sight of (repeatable), positioned like --start; eye "
        f"height above ground (default {defaults.random_eye_m:g} m) and range (default "
        "unlimited) in metres. A covert route avoids their sight lines",
    )
    parser.add_argument(
        "--observers",
        metavar="FILE",
        help="GeoJSON Points (lon/lat) of observers, with optional eye_m, range_m, name",
    )
    parser.add_argument(
        "--vehicle-height-m",
        type=float,
        default=defaults.target_m,
        help="height of the vehicle above ground that observers must see "
        f"(default {defaults.target_m:g})",
    )
    parser.add_argument(
        "--random-observers",
        type=int,
        default=defaults.random_count,
        help="seeded random observers the report grades every route against "
        f"(default {defaults.random_count}; 0: no exposure grade)",
    )
    parser.add_argument(
        "--exposure-seed",
        type=int,
        default=defaults.random_seed,
        help=f"seed of the random observers (default {defaults.random_seed})",
    )
    parser.add_argument(
        "--curvature-coefficient",
        type=float,
        default=defaults.curvature_coefficient,
        help="Earth curvature and refraction in sight lines, GDAL's 1 - k "
        "(default 0: off; 0.85714 for visible light over long ranges)",
    )
    parser.add_argument(
        "--visibility-weight",
        type=float,
        default=defaults.visibility_weight,
        help="covert: extra cost per metre on ground that everyone nearby overlooks "
        f"(the tile's visibility index; default {defaults.visibility_weight:g}; 0: valleys "
        "and ridges only, as in the paper)",
    )


def add_motion_options(parser: argparse.ArgumentParser) -> None:
    """Add the ground vehicle's speed and energy model and objective time (plan, demo)."""
    d = GroundMotion(top_speed_m_s=DEFAULT_GROUND_SPEED_M_S)
    group = parser.add_argument_group(
        "ground vehicle time and energy",
        "Speed by grade g: TOP x min(1, exp(-DECAY (|g + 0.05| - 0.05))) (Tobler's curve, "
        "capped at the top speed); energy: mass x g0 x (rolling resistance x run + rise) / "
        "efficiency. Every report gives the time and energy of the route and its baselines "
        "(not for aircraft); a rover's mission changes speed where the model does.",
    )
    group.add_argument(
        "--objective",
        choices=[o.value for o in Objective],
        default=Objective.LENGTH.value,
        help="length (default): the least-cost planner weighs the tactic's cost per metre; "
        "time: per second at the modelled speed (ground vehicles)",
    )
    group.add_argument(
        "--top-speed-m-s",
        type=float,
        default=None,
        help="speed on flat ground (default: --speed-m-s, else the rover profile's cruise "
        f"speed, {DEFAULT_GROUND_SPEED_M_S:g} m/s)",
    )
    flags = {  # GroundMotion's fields (service.vehicles.MOTION_FIELDS) by their flags
        "decay": ("--speed-decay", f"how fast grade slows the vehicle (default {d.decay:g}, "
                  "Tobler's)"),
        "fastest_grade": ("--fastest-grade", "signed grade of fastest travel, <= 0 (default "
                          f"{d.fastest_grade:g}, Tobler's)"),
        "mass_kg": ("--mass-kg", f"vehicle mass with payload (default {d.mass_kg:g})"),
        "rolling_resistance": ("--rolling-resistance", f"coefficient (default "
                               f"{d.rolling_resistance:g}; 0.02-0.05 tracks, 0.05-0.1 grass, "
                               "0.1-0.3 sand or mud)"),
        "efficiency": ("--drive-efficiency", f"battery to wheel (default {d.efficiency:g})"),
        "regeneration": ("--regeneration", "share of braking work recovered on descents "
                         f"(default {d.regeneration:g})"),
    }  # fmt: skip
    assert set(flags) == set(MOTION_FIELDS)
    for name in MOTION_FIELDS:
        flag, text = flags[name]
        group.add_argument(
            flag, dest=f"motion_{name}", metavar=name.upper(), type=float,
            default=getattr(d, name), help=text,
        )  # fmt: skip


def motion_of(args: argparse.Namespace) -> GroundMotion | None:
    """Return the ground vehicle model the options give (None for aircraft)."""
    return ground_motion(
        get_profile(args.vehicle) if args.vehicle else None,
        top_speed_m_s=args.top_speed_m_s,
        mission_speed_m_s=getattr(args, "speed_m_s", None),  # demo has no mission options
        objective=args.objective,
        **{name: getattr(args, f"motion_{name}") for name in MOTION_FIELDS},
    )


def add_plan_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``plan`` and ``demo``."""
    parser.add_argument(
        "--tactic",
        choices=[t.value for t in Tactic],
        default=DEFAULT_TACTIC.value,
        help=f"{tactic_help()} (default {DEFAULT_TACTIC.value})",
    )
    parser.add_argument(
        "--method",
        choices=[m.value for m in Method],
        default="auto",
        help="auto (default): the paper's descent where it reaches the goal at about the "
        "least-cost path's tactical cost, else the global planner",
    )
    parser.add_argument("--zeta", type=float, default=0.65, help="attraction weight (0..1)")
    parser.add_argument("--eta", type=float, default=None, help="repulsion weight (default 1-zeta)")
    parser.add_argument(
        "--keep-off-m",
        type=float,
        default=None,
        help="reach of the repulsion from the avoided lines, metres "
        f"(default {SearchParams().keep_off_scales:g} x the feature scale)",
    )
    parser.add_argument(
        "--pass-weight",
        type=float,
        default=SearchParams().pass_weight,
        help="how much more crossing a line costs where it stands high: routes cross "
        f"ridges at saddles (default {SearchParams().pass_weight:g}; 0: anywhere)",
    )
    parser.add_argument(
        "--max-slope-deg",
        type=float,
        default=None,
        help="steepest terrain the vehicle may drive on, degrees "
        "(default 25 for ground vehicles, 90 (none) for aircraft profiles)",
    )
    parser.add_argument(
        "--no-go", metavar="FILE",
        help="GeoJSON polygons (lon/lat) to avoid; with --vehicle they also become the "
        "mission's geofence (exclusions)",
    )  # fmt: skip
    add_exposure_options(parser)
    parser.add_argument(
        "--smooth-m",
        type=float,
        default=None,
        help="feature scale: the Gaussian smoothing in metres at which ridge and valley "
        "lines are found (default: chosen from the terrain, the width of its main ridges)",
    )
    parser.add_argument(
        "--simplify-m",
        type=float,
        default=None,
        help="plan on an error-bounded TIN with this vertical error, metres "
        "(default: 5 for rasters over a million cells; 0: the full grid)",
    )
    parser.add_argument(
        "--strength",
        "--min-feature-m",
        dest="strength_m",
        type=float,
        default=FeatureParams().min_height_m,
        help="salience: height in metres of the smallest ridge/valley that counts at the "
        f"feature scale (default {FeatureParams().min_height_m:g})",
    )
    parser.add_argument(
        "--vehicle",
        choices=sorted(PROFILES),
        default=None,
        help="also write mission files for this autopilot profile",
    )
    add_mission_options(parser)
    add_fence_options(parser)
    add_motion_options(parser)
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress output")


def register(subparsers: Any, add_terrain_options: Any) -> None:
    """Add the ``plan`` subcommand."""
    plan = subparsers.add_parser(
        "plan",
        help="plan a covert or surveillance path (path.geojson, report.json, missions)",
        description="Plan a tactical path over a terrain. Coordinates are LON,LAT unless "
        "--points-crs says otherwise; negative values work as typed (--start -84.3,36.6).",
    )
    add_terrain_options(plan)
    plan.add_argument("--start", required=True, help="start as LON,LAT")
    plan.add_argument("--goal", required=True, help="goal as LON,LAT")
    plan.add_argument(
        "--points-crs",
        default="lonlat",
        help="CRS of --start/--goal: lonlat (default), terrain, or EPSG:...",
    )
    plan.add_argument(
        "--window-margin-m",
        type=float,
        default=None,
        help=f"a raster over {DEFAULT_WINDOW_CELLS:,} cells (or over --max-cells) is read "
        "only around the mission: start and goal with this margin, metres (default: half "
        f"their distance, at least {MIN_WINDOW_MARGIN_M:,.0f}), and the observers; given, "
        "any raster is windowed",
    )
    plan.add_argument(
        "--whole-raster",
        action="store_true",
        help="read and plan on the whole raster however large (up to --max-cells)",
    )
    add_plan_options(plan)
    plan.add_argument("-o", "--output", required=True, help="output folder")
    plan.add_argument(
        "--preview", metavar="PNG", help="where to draw the map (default OUT/preview.png)"
    )
    plan.set_defaults(handler=cmd_plan)
