"""Planned paths as RFC 7946 GeoJSON (plain dicts; the caller writes them)."""

from __future__ import annotations

from typing import Any

import numpy as np

from planner.features import features_geojson
from planner.pipeline import TerrainModel
from planner.pipeline_types import PlannedPath, PlanRequest


def plan_geojson(
    path: PlannedPath, model: TerrainModel, request: PlanRequest, *, decimals: int = 7
) -> dict[str, Any]:
    """Return the path, its start and goal, and the tile's ridge/valley lines as GeoJSON.

    The path is the one Feature with ``properties.role == "path"``: a LineString of
    ``[lon_deg, lat_deg, elevation_m]`` (terrain elevation under the path, metres above
    ``properties.vertical_datum``) carrying the tactic, method, fallback reason and the
    report with its baselines. This is the document ``ridgevalley mission`` reads.

    Raises
    ------
    ValueError
        If the terrain has no georeference (GeoJSON needs longitudes and latitudes).
    """
    georef = model.mesh.georef
    if georef is None or len(path.lon_deg) == 0:
        raise ValueError("GeoJSON needs a georeferenced terrain")
    coords = np.column_stack(
        [
            np.round(path.lon_deg, decimals),
            np.round(path.lat_deg, decimals),
            np.round(path.xyz_m[:, 2], 2),
        ]
    ).tolist()
    lines = features_geojson(model.features, georef.frame.to_lonlat, decimals=decimals)
    for feature in lines["features"]:
        feature["properties"]["role"] = "feature_line"
    summary = path.summary()
    features: list[dict[str, Any]] = [
        {
            "type": "Feature",
            "geometry": {"type": "LineString", "coordinates": coords},
            "properties": {
                "role": "path",
                "tactic": request.tactic.value,
                "vertical_datum": path.vertical_datum,
                **{k: summary[k] for k in ("method", "fallback_reason", "report", "baselines")},
            },
        },
        _point("start", coords[0]),
        _point("goal", coords[-1]),
        *lines["features"],
    ]
    return {"type": "FeatureCollection", "features": features}


def _point(role: str, coordinate: list[float]) -> dict[str, Any]:
    return {
        "type": "Feature",
        "geometry": {"type": "Point", "coordinates": coordinate},
        "properties": {"role": role},
    }
