"""``ridgevalley mission | upload | download``: mission files from a planned path, and transfer.

Argument parsing and files only; the work is in :mod:`mavlink`. Each handler takes the
parsed Namespace and returns an exit code; failures raise exceptions with a stable ``.code``
(:class:`mavlink.MissionError` and :class:`CliError`), which the main CLI prints as
``error [code]: message``.

The planned-path GeoJSON contract: a FeatureCollection whose path is the Feature with a
LineString geometry and ``properties.role == "path"``; coordinates are ``[lon_deg, lat_deg,
elevation_m]`` (terrain elevation at the point) and ``properties.vertical_datum`` names the
datum of the elevations (e.g. ``"EGM96 geoid"``).
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import sys
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from mavlink import (
    Fence,
    Frame,
    Mission,
    MissionItem,
    MissionOptions,
    build_missions,
    mission_datum,
)
from mavlink.fence import read_fence_wpl, write_fence_wpl
from mavlink.geojson import write_geojson
from mavlink.geometry import to_local_m
from mavlink.mission import PROFILES
from mavlink.plan_file import read_plan, write_plan
from mavlink.qgc_wpl import read_qgc_wpl, write_qgc_wpl
from mavlink.transfer import (
    MissionClient,
    MissionType,
    TransferProgress,
    TransferSettings,
    open_link,
)
from planner.errors import PlannerError
from planner.motion import GroundMotion
from planner.rally import MAX_RALLY_POINTS
from service.route_missions import FenceOptions


class CliError(Exception):
    """A command-line input problem (missing file, bad GeoJSON); ``code`` is stable."""

    code: ClassVar[str] = "invalid_input"


_FRAMES = {
    "relative": Frame.GLOBAL_RELATIVE_ALT,
    "amsl": Frame.GLOBAL,
    "terrain": Frame.GLOBAL_TERRAIN_ALT,
}


def path_feature(document: Any) -> dict[str, Any]:
    """Return the one LineString Feature with ``properties.role == "path"`` of a document.

    Raises
    ------
    CliError
        If the document is no FeatureCollection, or holds no such feature or several.
    """
    if not isinstance(document, dict) or document.get("type") != "FeatureCollection":
        raise CliError("the path file must be a GeoJSON FeatureCollection")
    paths = [
        f
        for f in document.get("features", [])
        if isinstance(f, dict)
        and (f.get("properties") or {}).get("role") == "path"
        and (f.get("geometry") or {}).get("type") == "LineString"
    ]
    if len(paths) != 1:
        raise CliError(f'expected one LineString feature with role "path", found {len(paths)}')
    return dict(paths[0])


def path_from_geojson(document: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """Extract ``(lon_deg, lat_deg, elevation_m, vertical_datum)`` from a planned-path document.

    Raises
    ------
    CliError
        If there is no single path LineString with 3-D coordinates and a vertical datum.
    """
    path = path_feature(document)
    datum = path["properties"].get("vertical_datum")
    if not isinstance(datum, str) or not datum:
        raise CliError("the path feature has no properties.vertical_datum")
    coords = path["geometry"].get("coordinates")
    try:
        xyz = np.asarray(coords, dtype=np.float64)
    except (TypeError, ValueError):
        raise CliError("path coordinates must be numbers") from None
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise CliError("path coordinates must be [lon_deg, lat_deg, elevation_m] triples")
    return xyz[:, 0], xyz[:, 1], xyz[:, 2], datum


def write_mission_files(
    out_dir: Path,
    mission: Mission,
    *,
    stem: str = "mission",
    fence: Fence | None = None,
    rally: Sequence[MissionItem] = (),
) -> list[Path]:
    """Write ``<stem>.waypoints``, ``<stem>.plan`` and ``<stem>.geojson`` into `out_dir`.

    `fence` goes into the .plan's ``geoFence`` section (:func:`write_fence_files` writes
    its own file). Each file is rendered in memory first, so a failure (e.g. a .plan that
    needs an AMSL home altitude) leaves no partial set behind. Returns the paths written.
    """
    rendered: dict[str, str] = {}
    for suffix, writer in (
        (".waypoints", None),
        (".plan", partial(write_plan, fence=fence, rally=rally)),
        (".geojson", write_geojson),
    ):
        buffer = io.StringIO()
        if writer is None:
            write_qgc_wpl(buffer, mission.items)
        else:
            writer(buffer, mission)
        rendered[suffix] = buffer.getvalue()
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for suffix, text in rendered.items():
        target = out_dir / f"{stem}{suffix}"
        target.write_text(text, encoding="utf-8")
        written.append(target)
    return written


# --- geofence ----------------------------------------------------------------------


FENCE_FILE = "fence.waypoints"
RALLY_FILE = "rally.waypoints"


def add_fence_options(parser: argparse.ArgumentParser) -> None:
    """``--fence-corridor-m`` and ``--no-fence``: the geofence written with the mission."""
    parser.add_argument(
        "--fence-corridor-m", type=float, metavar="M",
        help="also fence the vehicle into the route's corridor: an inclusion polygon (the "
        "convex hull of the route grown by M metres) added to the no-go exclusions",
    )  # fmt: skip
    parser.add_argument(
        "--rally", type=int, default=0, metavar="N",
        help=f"also write N rally points (up to {MAX_RALLY_POINTS}): the least-seen places "
        "along the route, one per equal stretch (ArduPilot's RTL flies to the nearest)",
    )  # fmt: skip
    parser.add_argument(
        "--no-fence", action="store_true",
        help=f"write no geofence (by default every --no-go polygon becomes an exclusion "
        f"fence in mission.plan's geoFence and {FENCE_FILE})",
    )  # fmt: skip


def fence_options(args: argparse.Namespace, no_go_path: Path | None) -> FenceOptions | None:
    """Return the fence that :func:`add_fence_options`' arguments ask for, None for none."""
    if getattr(args, "no_fence", False):
        return None
    rings = read_no_go_rings(no_go_path) if no_go_path is not None else ()
    corridor = getattr(args, "fence_corridor_m", None)
    if not rings and corridor is None:
        return None
    return FenceOptions(no_go_lonlat=rings, corridor_m=corridor)


def read_no_go_rings(path: Path) -> tuple[np.ndarray, ...]:
    """Outer rings of the (Multi)Polygons of a GeoJSON file, ``(V, 2)`` lon/lat degrees.

    The same rings the planner avoids (``plan --no-go``), kept in degrees so the fence
    vertices are the file's own on the degE7 grid.
    """
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise CliError(f"cannot read {path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise CliError(f"{path} is not JSON: {exc.msg}") from None
    features = document.get("features", [document]) if isinstance(document, dict) else []
    rings: list[np.ndarray] = []
    for feature in features:
        geometry = feature.get("geometry", feature) if isinstance(feature, dict) else {}
        kind = geometry.get("type") if isinstance(geometry, dict) else None
        coordinates: Any = geometry.get("coordinates") if isinstance(geometry, dict) else None
        try:
            if kind == "Polygon":
                outer = [coordinates[0]]
            elif kind == "MultiPolygon":
                outer = [polygon[0] for polygon in coordinates]
            else:
                continue
            rings += [np.asarray(ring, dtype=np.float64)[:, :2] for ring in outer]
        except (TypeError, IndexError, ValueError):
            raise CliError(f"{path}: a {kind} without [lon, lat] rings") from None
    if not rings:
        raise CliError(f"{path} holds no Polygon or MultiPolygon")
    return tuple(rings)


def write_rally_file(out_dir: Path, rally: Sequence[MissionItem]) -> list[Path]:
    """Write ``rally.waypoints`` (QGC WPL 110 NAV_RALLY_POINT items); return its path."""
    buffer = io.StringIO()
    write_qgc_wpl(buffer, list(rally))
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / RALLY_FILE
    target.write_text(buffer.getvalue(), encoding="utf-8")
    return [target]


def write_fence_files(out_dir: Path, fence: Fence) -> list[Path]:
    """Write ``fence.waypoints`` (QGC WPL 110 fence items, for MAVProxy's ``fence load``).

    The .plan carries the same fence in ``geoFence`` (:func:`write_mission_files`).
    Returns the paths written.
    """
    buffer = io.StringIO()
    write_fence_wpl(buffer, fence)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / FENCE_FILE
    target.write_text(buffer.getvalue(), encoding="utf-8")
    return [target]


def read_mission_file(path: Path) -> list[MissionItem]:
    """Read a ``.waypoints`` (QGC WPL 110) or ``.plan`` file into upload-order items."""
    try:
        with path.open(encoding="utf-8") as fp:
            if path.suffix == ".plan":
                return list(read_plan(fp).upload_items)
            return read_qgc_wpl(fp)
    except OSError as exc:
        raise CliError(f"cannot read {path}: {exc.strerror}") from None


def _say(text: str, *, err: bool = False) -> None:
    # The CLI edge writes to the terminal; the library never does (house rule 3.1.1).
    (sys.stderr if err else sys.stdout).write(text)


def _progress(p: TransferProgress) -> None:
    extra = [f"{p.resent} resent"] if p.resent else []
    if p.transfer > 1:
        extra.append(f"transfer {p.transfer}")
    detail = f" ({', '.join(extra)})" if extra else ""
    end = "\n" if p.done >= p.total else ""
    _say(f"\r{p.stage}: {p.done}/{p.total}{detail}\x1b[K{end}", err=True)


def path_speeds(
    document: Any, lon: np.ndarray, lat: np.ndarray, elevation: np.ndarray
) -> np.ndarray | None:
    """(P - 1,) ground speeds from the path's ``properties.motion``, or None without one.

    ``plan`` records the ground vehicle model it timed the route with; the mission built
    again from the file then changes speed where ``plan --vehicle``'s did. Keys the
    model does not know (a later version's) are left out.
    """
    given = path_feature(document)["properties"].get("motion")
    if not isinstance(given, dict):
        return None
    known = {f.name for f in dataclasses.fields(GroundMotion)}
    try:
        motion = GroundMotion(**{k: float(v) for k, v in given.items() if k in known})
    except (TypeError, ValueError, PlannerError) as exc:
        raise CliError(f"the path's properties.motion is not a speed model: {exc}") from None
    xy = to_local_m(lon, lat, float(lon[0]), float(lat[0]))
    return np.maximum(motion.ground_speeds_m_s(np.column_stack([xy, elevation])), 0.01)


def cmd_mission(args: argparse.Namespace) -> int:
    """Build mission files from a planned-path GeoJSON."""
    try:
        document = json.loads(Path(args.path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise CliError(f"cannot read {args.path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise CliError(f"{args.path} is not JSON: {exc.msg}") from None
    lon, lat, elevation, datum = path_from_geojson(document)
    # the same rule as `plan --vehicle`, so `mission` accepts what `plan` wrote
    options = mission_options(args, mission_datum(datum, args.vertical_datum))
    # --terrain-sampler none: legs are checked against the path's own elevations only.
    missions = build_missions(
        lon, lat, elevation, profile=args.vehicle, options=options,
        segment_speed_m_s=path_speeds(document, lon, lat, elevation),
    )  # fmt: skip
    written: list[Path] = []
    for k, mission in enumerate(missions, start=1):
        stem = "mission" if len(missions) == 1 else f"mission_{k:02d}"
        written += write_mission_files(Path(args.output), mission, stem=stem)
        part = f" part {k} of {len(missions)}" if len(missions) > 1 else ""
        _say(
            f"{mission.profile.name}{part}: {len(mission.items)} items"
            f" ({mission.waypoint_count} waypoints,"
            f" max cross-track {mission.max_cross_track_m:.1f} m,"
            f" {mission.clearance_waypoints_added} added for clearance)\n",
            err=True,
        )
        for note in mission.notes:
            _say(f"  {note}\n", err=True)
    for path in written:
        _say(f"{path}\n")
    return 0


def _settings(args: argparse.Namespace) -> TransferSettings:
    defaults = TransferSettings()
    return TransferSettings(
        timeout_s=args.timeout_s or defaults.timeout_s,
        item_timeout_s=args.item_timeout_s or defaults.item_timeout_s,
        retries=defaults.retries if args.retries is None else args.retries,
        restarts=defaults.restarts if args.restarts is None else args.restarts,
        lookahead=not args.no_lookahead,
        heartbeat_timeout_s=args.heartbeat_timeout_s or defaults.heartbeat_timeout_s,
    )


_KINDS = {"mission": MissionType.MISSION, "fence": MissionType.FENCE, "rally": MissionType.RALLY}


def parse_what(text: str) -> list[str]:
    """Parse ``--what mission,fence,rally`` into the lists to transfer, in the given order."""
    kinds = [k.strip() for k in text.split(",") if k.strip()]
    unknown = [k for k in kinds if k not in _KINDS]
    if unknown or not kinds:
        raise CliError(f"--what takes a comma-separated subset of {', '.join(_KINDS)}: {text!r}")
    return list(dict.fromkeys(kinds))


def read_transfer_items(path: Path, kind: str) -> list[MissionItem]:
    """Items of one list for ``upload``: the mission, the fence or the rally points.

    A .plan holds all three (``mission``, ``geoFence``, ``rallyPoints``). Beside a
    .waypoints mission the fence is ``fence.waypoints`` and the rally points are
    ``rally.waypoints`` (a path naming one of those files directly is read as it is).

    Raises
    ------
    CliError
        The file is missing or holds no items of that kind.
    """
    if kind == "mission":
        items = read_mission_file(path)
    elif path.suffix == ".plan":
        try:
            with path.open(encoding="utf-8") as fp:
                plan = read_plan(fp)
        except OSError as exc:
            raise CliError(f"cannot read {path}: {exc.strerror}") from None
        items = list(plan.fence.items if kind == "fence" else plan.rally)
    else:
        name = FENCE_FILE if kind == "fence" else RALLY_FILE
        source = path if path.name == name else path.with_name(name)
        try:
            with source.open(encoding="utf-8") as fp:
                items = read_fence_wpl(fp) if kind == "fence" else read_qgc_wpl(fp)
        except OSError as exc:
            raise CliError(f"cannot read the {kind} file {source}: {exc.strerror}") from None
        path = source
    if not items:
        raise CliError(f"{path} holds no {kind} items")
    return items


def cmd_upload(args: argparse.Namespace) -> int:
    """Upload the mission, fence and/or rally points, read each back and print the check."""
    kinds = parse_what(args.what)
    path = Path(args.mission_file)
    lists = {kind: read_transfer_items(path, kind) for kind in kinds}  # all read before we connect
    with MissionClient(open_link(args.connect), settings=_settings(args), progress=_progress) as c:
        vehicle = c.connect()
        for kind, items in lists.items():
            report = c.upload_verified(items, mission_type=_KINDS[kind])
            home = (
                " (seq 0 position: the vehicle's own home)" if report.skipped_home_position else ""
            )
            _say(
                f"verified: {len(report.received)} {kind} items on system {vehicle.system_id}"
                f" component {vehicle.component_id} match the upload{home}"
                f" ({report.summary()})\n"
            )
    return 0


def cmd_download(args: argparse.Namespace) -> int:
    """Download the vehicle's mission (and/or fence, rally points) to .waypoints files."""
    kinds = parse_what(args.what)
    output = Path(args.output)
    targets = {
        "mission": output,
        "fence": output.with_name(FENCE_FILE),
        "rally": output.with_name(RALLY_FILE),
    }
    with MissionClient(open_link(args.connect), settings=_settings(args), progress=_progress) as c:
        downloaded = {kind: c.download(mission_type=_KINDS[kind]) for kind in kinds}
    for kind, items in downloaded.items():
        buffer = io.StringIO()
        write_qgc_wpl(buffer, items)
        targets[kind].write_text(buffer.getvalue(), encoding="utf-8")
        _say(f"downloaded {len(items)} {kind} items to {targets[kind]}\n")
    return 0


def _transfer_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--connect", required=True, metavar="ADDR",
        help="udpout:HOST:PORT (send first), udpin:HOST:PORT (listen) or tcp:HOST:PORT",
    )  # fmt: skip
    parser.add_argument(
        "--timeout-s", type=float,
        help="reply timeout (default 1.5 s); a step is given up after timeout x (retries + 1) "
        "of silence, longer when the link is measured to lose more",
    )  # fmt: skip
    parser.add_argument("--item-timeout-s", type=float, help="item timeout (default 0.25 s)")
    parser.add_argument(
        "--retries", type=int,
        help="retries per step, counted per item (default 5); retry timers follow the "
        "measured round trip",
    )  # fmt: skip
    parser.add_argument(
        "--restarts", type=int,
        help="times a transfer the vehicle abandons is begun again (default 5)",
    )  # fmt: skip
    parser.add_argument(
        "--no-lookahead", action="store_true",
        help="send an item only when the vehicle asks for it (default: a late request also "
        "gets the next items offered, which MAVSDK, ArduPilot and PX4 accept when in line)",
    )  # fmt: skip
    parser.add_argument("--heartbeat-timeout-s", type=float, help="wait for HEARTBEAT (5 s)")


def add_mission_options(parser: argparse.ArgumentParser) -> None:
    """How a path becomes a mission (``mavlink.MissionOptions``), for ``plan`` and ``mission``.

    The API's ``mission`` object has the same options with the same defaults.
    """
    defaults = MissionOptions(vertical_datum="unknown")
    parser.add_argument("--clearance-m", type=float,
                        help="aircraft height above terrain (default: the profile's)")  # fmt: skip
    for kind in ("climb", "descent"):
        parser.add_argument(
            f"--max-{kind}-deg", type=float, default=None,
            help=f"steepest {kind} an aircraft flies between waypoints, degrees (default: the "
            "profile's, from its autopilot's default rates at cruise speed)",
        )  # fmt: skip
    parser.add_argument(
        "--turn-radius-m", type=float, default=None,
        help="a fixed wing's turn radius, metres (default: the profile's, from its cruise "
        "speed and bank limit; 0: no turn check); sharper corners are rounded to it",
    )  # fmt: skip
    parser.add_argument(
        "--tolerance-m", type=float, default=defaults.tolerance_m,
        help=f"max cross-track deviation from the path (default {defaults.tolerance_m:g} m)",
    )  # fmt: skip
    parser.add_argument(
        "--max-tolerance-m", type=float, default=defaults.max_tolerance_m,
        help="how far the tolerance may be raised to fit the vehicle (default "
        f"{defaults.max_tolerance_m:g} m); beyond it the route is split into consecutive "
        "missions mission_01, mission_02, ...",
    )  # fmt: skip
    parser.add_argument("--frame", choices=list(_FRAMES),
                        help="altitude frame (default: the profile's)")  # fmt: skip
    parser.add_argument("--speed-m-s", type=float, help="mission speed (0: none)")
    parser.add_argument(
        "--finish", choices=["none", "rtl", "land"],
        help="what the vehicle does at the goal (default: the profile's)",
    )  # fmt: skip
    parser.add_argument("--hold-s", type=float, default=defaults.hold_s,
                        help="hold time at each waypoint, seconds")  # fmt: skip
    parser.add_argument(
        "--geoid-offset-m", type=float, help="geoid height above the ellipsoid (ellipsoidal input)"
    )
    parser.add_argument("--capacity", type=int, help="override the vehicle's item capacity")


def mission_options(args: argparse.Namespace, vertical_datum: str) -> MissionOptions:
    """Return the :class:`MissionOptions` of :func:`add_mission_options`' arguments."""
    return MissionOptions(
        vertical_datum=vertical_datum,
        clearance_m=args.clearance_m,
        frame=_FRAMES[args.frame] if args.frame else None,
        tolerance_m=args.tolerance_m,
        max_tolerance_m=args.max_tolerance_m,
        max_climb_deg=args.max_climb_deg,
        max_descent_deg=args.max_descent_deg,
        turn_radius_m=args.turn_radius_m,
        speed_m_s=args.speed_m_s,
        finish=args.finish,
        hold_s=args.hold_s,
        geoid_offset_m=args.geoid_offset_m,
        capacity_items=args.capacity,
    )


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``mission``, ``upload`` and ``download`` subcommands to `subparsers`."""
    profiles = "\n".join(f"  {name:18s} {p.description}" for name, p in PROFILES.items())
    mission = subparsers.add_parser(
        "mission",
        help="write .waypoints/.plan/.geojson from a planned path",
        description="Build a vehicle mission from a planned-path GeoJSON.",
        epilog=f"vehicle profiles:\n{profiles}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    mission.add_argument("path", help="planned path GeoJSON (LineString with role 'path')")
    mission.add_argument("--vehicle", required=True, choices=list(PROFILES), metavar="PROFILE",
                         help="vehicle profile: " + ", ".join(PROFILES))  # fmt: skip
    mission.add_argument("-o", "--output", required=True, metavar="OUT_DIR")
    add_mission_options(mission)
    mission.add_argument(
        "--vertical-datum",
        help="what the path's heights are measured from, overriding the file (default: the "
        "file's; 'unknown' is taken as mean sea level, as plan --vehicle does)",
    )
    mission.add_argument(
        "--terrain-sampler", choices=["none"], default="none",
        help="terrain source for leg checks (none: the path's own elevations)",
    )  # fmt: skip
    mission.set_defaults(handler=cmd_mission)

    upload = subparsers.add_parser(
        "upload", help="upload a mission (and its fence, rally points) and verify each"
    )
    upload.add_argument("mission_file", help=".waypoints or .plan")
    upload.add_argument(
        "--what", default="mission", metavar="LISTS",
        help="comma-separated lists to upload, each read back and compared: mission, fence, "
        f"rally (default mission). A .plan holds all three; beside a .waypoints file they are "
        f"{FENCE_FILE} and {RALLY_FILE}",
    )  # fmt: skip
    _transfer_options(upload)
    upload.set_defaults(handler=cmd_upload)

    download = subparsers.add_parser(
        "download", help="download the vehicle's mission (and its fence, rally points)"
    )
    download.add_argument(
        "-o", "--output", required=True,
        help=f".waypoints file for the mission; the fence and rally points go beside it as "
        f"{FENCE_FILE} and {RALLY_FILE}",
    )  # fmt: skip
    download.add_argument(
        "--what", default="mission", metavar="LISTS",
        help="comma-separated lists to download: mission, fence, rally (default mission)",
    )  # fmt: skip
    _transfer_options(download)
    download.set_defaults(handler=cmd_download)
