"""Planned paths as RFC 7946 GeoJSON and their report (plain dicts; the caller writes them).

Both documents are strict JSON data: a figure that does not exist (the distance to
lines a tile does not have) is None, never NaN or infinity, so the CLI's files and the
API's answers are the same document.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from planner.features import features_geojson
from planner.pipeline import TerrainModel
from planner.pipeline_types import PlannedPath, PlanRequest
from planner.types import FeatureLines


def finite_json(value: Any) -> Any:
    """Return `value` (nested dicts and lists) with non-finite floats replaced by None."""
    if isinstance(value, dict):
        return {key: finite_json(v) for key, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_json(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def feature_line_summary(features: FeatureLines) -> dict[str, dict[str, float]]:
    """Return the count and total length (km) of the tile's ridge and valley lines."""
    out = {}
    for kind in ("ridge", "valley"):
        keep = features.kind == kind
        out[kind + "s"] = {
            "lines": int(keep.sum()),
            "length_km": round(float(features.length_m[keep].sum()) / 1000, 2),
        }
    return out


def plan_report(path: PlannedPath, model: TerrainModel, request: PlanRequest) -> dict[str, Any]:
    """Return the plan's report: what the tactic bought, and the terrain scale it used.

    The document ``report.json`` holds (the CLI adds the mission it wrote) and the API
    serves at ``/v1/plans/{id}/report``: the tactic and requested method,
    :meth:`PlannedPath.summary` (method, fallback, the path's figures against the
    baselines, exposure), the lengths (m) derived from the feature scale, the scale
    and how it was chosen, the mesh's mean edge length (m) and the line counts; and,
    when only a window of a larger raster was read, ``terrain_window`` (its size, offset
    and margin, as :func:`planner.describe` gives it).
    """
    report: dict[str, Any] = finite_json(
        {
            "tactic": request.tactic.value,
            "requested_method": request.method.value,
            **path.summary(),
            "lengths_m": model.lengths(request.params).as_dict(),
            "feature_scale": {
                "scale_m": round(model.features.scale_m, 2),
                "how": "chosen from the terrain" if model.features.scale_selected else "given",
            },
            "mean_edge_length_m": round(model.mesh.mean_edge_length_m, 3),
            "feature_lines": feature_line_summary(model.features),
        }
    )
    part = model.mesh.georef.window if model.mesh.georef is not None else None
    if part is not None:
        report["terrain_window"] = part.as_json()
    return report


def plan_geojson_text(
    path: PlannedPath, model: TerrainModel, request: PlanRequest, *, decimals: int = 7
) -> str:
    """Return :func:`plan_geojson` as compact strict JSON, the lines serialised once per tile.

    The same bytes as ``json.dumps(plan_geojson(...), allow_nan=False,
    separators=(",", ":"))``: the ridge/valley lines, most of the document and the same
    for every plan on the tile (650 kB on the demo tile, 50 ms to build and serialise),
    are kept as text on `model` and joined after the path, start and goal.
    """
    head = json.dumps(
        plan_geojson(path, model, request, decimals=decimals, lines=False),
        allow_nan=False,
        separators=(",", ":"),
    )
    if decimals not in model._lines_json:
        text = json.dumps(_line_features(model, decimals), allow_nan=False, separators=(",", ":"))
        model._lines_json[decimals] = text[1:-1]  # the members, without the brackets
    members = model._lines_json[decimals]
    return f"{head[:-2]},{members}]}}" if members else head


def plan_geojson(
    path: PlannedPath,
    model: TerrainModel,
    request: PlanRequest,
    *,
    decimals: int = 7,
    lines: bool = True,
) -> dict[str, Any]:
    """Return the path, its start and goal, and the tile's ridge/valley lines as GeoJSON.

    The path is the one Feature with ``properties.role == "path"``: a LineString of
    ``[lon_deg, lat_deg, elevation_m]`` (terrain elevation under the path, metres above
    ``properties.vertical_datum``) carrying the tactic, method, fallback reason and the
    report with its baselines. This is the document ``ridgevalley mission`` reads.
    ``lines=False`` leaves the ridge/valley lines out (:func:`plan_geojson_text` adds
    them as text it keeps).

    Raises
    ------
    ValueError
        If the terrain has no georeference (GeoJSON needs longitudes and latitudes).
    """
    georef = model.mesh.georef
    if georef is None or len(path.lon_deg) == 0:
        raise ValueError("GeoJSON needs a georeferenced terrain")
    positions = np.column_stack(
        [
            np.round(path.lon_deg, decimals),
            np.round(path.lat_deg, decimals),
            np.round(path.xyz_m[:, 2], 2),
        ]
    )
    coords = positions.tolist()
    if not np.isfinite(positions).all():
        coords = finite_json(coords)
    # strict JSON already (its own check over whole arrays): walking its hundreds of
    # thousands of numbers here again took seconds on a full tile
    line_features = _line_features(model, decimals) if lines else []
    summary = path.summary()
    features: list[dict[str, Any]] = [
        {
            "type": "Feature",
            "geometry": {"type": "LineString", "coordinates": coords},
            "properties": finite_json({
                "role": "path",
                "tactic": request.tactic.value,
                "vertical_datum": path.vertical_datum,
                **{
                    k: summary[k]
                    for k in (
                        "method",
                        "descent",
                        "descent_note",
                        "fallback_reason",
                        "objective",
                        "motion",
                        "report",
                        "baselines",
                    )
                },
            }),
        },
        _point("start", list(coords[0])),  # own lists: editing a point leaves the path
        _point("goal", list(coords[-1])),
        *line_features,
    ]  # fmt: skip
    return {"type": "FeatureCollection", "features": features}


def _line_features(model: TerrainModel, decimals: int) -> list[dict[str, Any]]:
    """Return the tile's ridge/valley lines as the plan document's Features (role feature_line)."""
    georef = model.mesh.georef
    if georef is None:
        raise ValueError("GeoJSON needs a georeferenced terrain")
    found = features_geojson(model.features, georef.frame.to_lonlat, decimals=decimals)
    for feature in found["features"]:
        feature["properties"]["role"] = "feature_line"
    return list(found["features"])


def _point(role: str, coordinate: list[float]) -> dict[str, Any]:
    return {
        "type": "Feature",
        "geometry": {"type": "Point", "coordinates": coordinate},
        "properties": {"role": role},
    }
