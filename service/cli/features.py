"""``ridgevalley features TERRAIN -o features.geojson``: ridge and valley lines as GeoJSON.

Argument parsing and files only; the work is :func:`planner.features.extract_features`.
The handler returns an exit code; failures raise exceptions with a stable ``.code``
(:class:`planner.PlannerError`, :class:`service.cli.files.FileInputError`,
:class:`FeaturesCliError`).
Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, ClassVar

from planner.features import extract_features, features_geojson
from planner.params import FeatureParams
from service.cli.files import atomic_write, load_terrain
from service.cli.progress import TerminalProgress


class FeaturesCliError(Exception):
    """A terrain that cannot be placed on the Earth (no georeference): stable ``code``."""

    code: ClassVar[str] = "no_georeference"


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``features`` command to an ``argparse`` subparsers object; return its parser."""
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "features",
        help="write the terrain's ridge and valley lines as GeoJSON (RFC 7946, lon/lat)",
        description=(
            "Find the salient ridge and valley lines of a terrain and write them as a "
            "GeoJSON FeatureCollection of LineStrings tagged kind=ridge|valley, with "
            "their strength and length in metres."
        ),
    )
    parser.add_argument("terrain", help="DEM raster or terrain mesh ('demo': embedded DEM)")
    parser.add_argument("-o", "--output", required=True, help="output .geojson path")
    parser.add_argument("--crs", default=None, help="horizontal CRS if the file lacks one")
    parser.add_argument("--vertical-datum", default=None, help="what the heights refer to")
    parser.add_argument(
        "--smooth-m",
        type=float,
        default=None,
        help="feature scale: the Gaussian smoothing in metres at which the lines are found "
        "(default: chosen from the terrain, the width of its main ridges)",
    )
    parser.add_argument(
        "--strength",
        "--min-height-m",
        dest="min_height_m",
        type=float,
        default=FeatureParams().min_height_m,
        help=(
            "salience threshold: height in metres of the smallest ridge (depth of the "
            "smallest valley) that counts at the feature scale, followed for two feature "
            "scales; larger keeps fewer lines (default %(default)s m)"
        ),
    )
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    parser.set_defaults(handler=cmd_features)
    return parser


def cmd_features(args: argparse.Namespace) -> int:
    """Write the ridge and valley lines of ``args.terrain`` to ``args.output``."""
    progress = TerminalProgress(quiet=args.quiet)
    progress("reading terrain", 0.0)
    terrain = load_terrain(args.terrain, crs=args.crs, vertical_datum=args.vertical_datum)
    if terrain.georef is None:
        raise FeaturesCliError(f"{args.terrain} has no georeference: cannot write lon/lat")
    params = FeatureParams(min_height_m=args.min_height_m, feature_scale_m=args.smooth_m)
    lines = extract_features(terrain, params, progress=progress)
    document = features_geojson(lines, terrain.georef.frame.to_lonlat)
    document["properties"] = {
        "source": Path(str(args.terrain)).name,
        "feature_scale_m": round(lines.scale_m, 2),
        "feature_scale": "chosen from the terrain" if lines.scale_selected else "given",
        "min_height_m": args.min_height_m,
        "ridges": int((lines.kind == "ridge").sum()),
        "valleys": int((lines.kind == "valley").sum()),
    }
    progress("writing", 0.0)
    atomic_write(Path(args.output), json.dumps(document).encode("utf-8"))
    progress("writing", 1.0)
    progress.close()
    return 0
