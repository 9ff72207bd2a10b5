"""The one path -> mission builder of ``plan --vehicle``, the API's worker and re-planning.

Every entry point that has the terrain builds its missions here, so the same path gives
the same missions (item for item) wherever the request came in.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

import mavlink
from mavlink import Mission, MissionOptions, VehicleProfile
from planner.pipeline import TerrainModel
from planner.pipeline_types import PlannedPath

HeightSampler = Callable[[np.ndarray, np.ndarray], np.ndarray]


def terrain_sampler(model: TerrainModel, path: PlannedPath) -> HeightSampler | None:
    """Return ``(lon_deg, lat_deg) -> terrain height (m)`` for the mission's leg checks.

    Heights are :meth:`TerrainModel.terrain_heights` (the higher of the mesh and the raw
    raster, metres above the tile's vertical datum); off the tile, where nothing is
    known, the path's highest ground is assumed, so a leg leaving the tile still clears
    every hill the route crosses. None for a terrain without a georeference.
    """
    georef = model.mesh.georef
    if georef is None:
        return None
    off_tile_m = float(np.max(path.xyz_m[:, 2]))

    def height(lon_deg: np.ndarray, lat_deg: np.ndarray) -> np.ndarray:
        x, y = georef.frame.from_lonlat(lon_deg, lat_deg)
        return model.terrain_heights(np.column_stack([x, y]), off_tile_m=off_tile_m)

    return height


def route_missions(
    path: PlannedPath,
    model: TerrainModel,
    profile: VehicleProfile | str,
    options: MissionOptions,
) -> tuple[Mission, ...]:
    """Return the path's missions for `profile`: one, or consecutive parts.

    Legs are checked against the tile's terrain (:func:`terrain_sampler`); a route that
    does not fit the vehicle's mission storage is split (:func:`mavlink.build_missions`).

    Raises
    ------
    mavlink.MissionError
        If no mission (or split) fits the vehicle, or the datum cannot be used.
    """
    return mavlink.build_missions(
        path.lon_deg,
        path.lat_deg,
        path.xyz_m[:, 2],
        profile=profile,
        options=options,
        terrain_height_m=terrain_sampler(model, path),
    )
