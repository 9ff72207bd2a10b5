"""The ``ridgevalley`` command: argument parsing and files only; the work is in `planner`.

Every failure ends with one line ``error [code]: message`` on stderr and exit status 2
(1 for internal errors), never a traceback (``--debug`` shows one).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mavlink import get_profile
from planner import MeshParams, build_mesh, describe
from planner.params import SearchParams, vehicle_max_slope_deg
from planner.pipeline import prepare_terrain
from planner.pipeline_types import Method, Objective, PlanRequest
from planner.tactics import DEFAULT_TACTIC, Tactic, tactic_help
from planner.terrain import DEFAULT_MAX_CELLS
from service.cli import features as cli_features
from service.cli import mission as cli_mission
from service.cli import plan as cli_plan
from service.cli import replan as cli_replan
from service.cli import serve as cli_serve
from service.cli.files import DemoDEM, load_terrain, write_mesh
from service.cli.plan import (
    add_exposure_options,
    add_motion_options,
    exposure_params,
    motion_of,
    parse_observer,
    print_summary,
    read_observers,
    run_plan,
)
from service.cli.progress import TerminalProgress

# A value that argparse would mistake for an option: "-84.3,36.6", "-12", "-1e3", and
# malformed ones like "-84.3,abc" (no option name starts with a digit), which then get
# the option's own error message instead of argparse's "expected one argument".
_NEGATIVE_VALUE = re.compile(r"^-\.?\d")


def join_negative_values(argv: Sequence[str]) -> list[str]:
    """Glue a negative-number value to its option: ``--start -84.3,36.6`` -> ``--start=-84.3,36.6``.

    argparse takes any token starting with "-" for an option unless it is a plain
    negative number, so western longitudes and southern latitudes typed the natural way
    would fail. This rewrite keeps them working.
    """
    out: list[str] = []
    for token in argv:
        if out and _NEGATIVE_VALUE.match(token) and out[-1].startswith("--") and "=" not in out[-1]:
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


def _add_terrain_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "terrain",
        help="DEM (GeoTIFF, SRTM .hgt, ESRI .asc, .npz) or mesh (PLY/OBJ/OFF/STL); "
        "'demo' for the embedded Jacksboro DEM",
    )
    parser.add_argument("--crs", help="horizontal CRS if the file lacks one or is wrong (EPSG:...)")
    parser.add_argument("--vertical-datum", help="what the heights are measured from")
    parser.add_argument(
        "--max-cells",
        type=int,
        default=DEFAULT_MAX_CELLS,
        help="refuse rasters with more cells (default %(default)s)",
    )


def _add_mesh_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--smooth-m",
        type=float,
        default=None,
        help="Gaussian smoothing length in metres: the feature scale (default: one cell)",
    )
    parser.add_argument(
        "--simplify-m",
        type=float,
        default=None,
        help="build an error-bounded TIN keeping heights within this many metres",
    )


def _load(args: argparse.Namespace, progress: TerminalProgress) -> Any:
    progress("reading terrain", 0.0)
    terrain = load_terrain(
        args.terrain, crs=args.crs, vertical_datum=args.vertical_datum, max_cells=args.max_cells
    )
    progress("reading terrain", 1.0)
    return terrain


def cmd_info(args: argparse.Namespace) -> int:
    """Print a terrain's metadata as JSON."""
    terrain = _load(args, TerminalProgress(quiet=True))
    print(json.dumps(describe(terrain), indent=2))
    return 0


def cmd_mesh(args: argparse.Namespace) -> int:
    """Write the analysis mesh of a terrain as PLY in the local frame."""
    progress = TerminalProgress(quiet=args.quiet)
    terrain = _load(args, progress)
    progress("building mesh", 0.0)
    mesh = build_mesh(terrain, MeshParams(smooth_m=args.smooth_m, simplify_m=args.simplify_m))
    progress("building mesh", 1.0)
    progress("writing mesh", 0.0)
    sidecar = write_mesh(Path(args.output), mesh)
    progress.close()
    frame = json.loads(sidecar.read_text())
    print(f"wrote {args.output}: {mesh.n_vertices:,} vertices, {len(mesh.faces):,} triangles")
    print(f"frame: {frame['frame']}; details in {sidecar}")
    if mesh.georef is not None:
        print(
            f"origin: lon {mesh.georef.frame.lon0_deg:.7f}, lat {mesh.georef.frame.lat0_deg:.7f} "
            f"({mesh.georef.frame.proj4}); source CRS {mesh.georef.source_crs}; "
            f"heights: {mesh.georef.vertical_datum}"
        )
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """Plan on the embedded real DEM and say where the results are."""
    out = Path(args.output)
    progress = TerminalProgress(quiet=args.quiet)
    progress("reading embedded DEM", 0.0)
    terrain = load_terrain("demo")
    out.mkdir(parents=True, exist_ok=True)
    (out / "info.json").write_text(json.dumps(describe(terrain), indent=2) + "\n")
    frame = terrain.georef.frame if terrain.georef else None
    assert frame is not None
    (sx,), (sy,) = frame.from_lonlat([DemoDEM.start_lonlat[0]], [DemoDEM.start_lonlat[1]])
    (gx,), (gy,) = frame.from_lonlat([DemoDEM.goal_lonlat[0]], [DemoDEM.goal_lonlat[1]])
    aircraft = get_profile(args.vehicle).is_aircraft
    demo_slope = vehicle_max_slope_deg(args.max_slope_deg, aircraft=aircraft)
    observers = [
        parse_observer(text, terrain, "lonlat", i + 1) for i, text in enumerate(args.observer or [])
    ]
    if args.observers:
        observers += read_observers(Path(args.observers), terrain, len(observers) + 1)
    request = PlanRequest(
        start_xy_m=(float(sx), float(sy)),
        goal_xy_m=(float(gx), float(gy)),
        tactic=Tactic(args.tactic),
        method=Method(args.method),
        params=SearchParams(zeta=args.zeta, eta=args.eta, max_slope_deg=demo_slope),
        observers=tuple(observers),
        exposure=exposure_params(args),
        motion=motion_of(args),
        objective=Objective(args.objective),
    )
    model = prepare_terrain(terrain, progress=progress)
    print(f"demo terrain: {DemoDEM.name} (USGS DEM, Jacksboro fault, Tennessee) from matplotlib")
    print(
        f"  {args.tactic} path from lon,lat {DemoDEM.start_lonlat} to {DemoDEM.goal_lonlat}, "
        f"vehicle {args.vehicle}"
    )
    path, outputs = run_plan(
        model,
        request,
        out,
        vehicle=args.vehicle,
        progress=progress,
        title=f"{args.tactic} path on the Jacksboro fault DEM (USGS)",
    )
    print_summary(path, outputs, out)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Return the ``ridgevalley`` argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="ridgevalley",
        description="Tactical ridge/valley path planning on terrain, exported as MAVLink missions.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    info = sub.add_parser("info", help="print a terrain's metadata as JSON")
    _add_terrain_options(info)
    info.set_defaults(handler=cmd_info)

    mesh = sub.add_parser("mesh", help="write the terrain's mesh in the local frame (PLY)")
    _add_terrain_options(mesh)
    _add_mesh_options(mesh)
    mesh.add_argument("-o", "--output", required=True, help="output .ply path")
    mesh.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    mesh.set_defaults(handler=cmd_mesh)

    demo = sub.add_parser("demo", help="plan on the embedded real DEM (no download)")
    demo.add_argument("-o", "--output", default="out/demo", help="output folder (default out/demo)")
    demo.add_argument(
        "--tactic",
        choices=[t.value for t in Tactic],
        default=DEFAULT_TACTIC.value,
        help=tactic_help(),
    )
    demo.add_argument("--method", choices=[m.value for m in Method], default="auto")
    demo.add_argument("--zeta", type=float, default=0.65)
    demo.add_argument("--eta", type=float, default=None)
    demo.add_argument(
        "--max-slope-deg",
        type=float,
        default=None,
        help="default 25 for ground vehicles, 90 for aircraft",
    )
    demo.add_argument("--vehicle", default="ardupilot-copter", help="mission profile")
    add_exposure_options(demo)
    add_motion_options(demo)
    demo.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    demo.set_defaults(handler=cmd_demo)

    cli_plan.register(sub, _add_terrain_options)

    cli_serve.register(sub)  # serve
    cli_replan.register(sub)  # replan --once
    cli_features.register(sub)  # features
    cli_mission.register(sub)  # mission, upload, download
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status."""
    args_list = join_negative_values(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(args_list)
    try:
        return int(args.handler(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `ridgevalley info ... | head`: the reader left, not an error
        sys.stderr.close()
        return 0
    except Exception as exc:
        if args.debug:
            raise
        code = getattr(exc, "code", None)
        if isinstance(code, str):
            print(f"error [{code}]: {exc}", file=sys.stderr)
            return 2
        print(
            f"error [internal]: {type(exc).__name__}: {exc} (run with --debug for details)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
