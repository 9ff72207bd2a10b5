"""Rally points that hide: the least-overlooked places along a planned route.

A rally point is where the vehicle goes (and waits, or lands) when it must abandon the
route: on RTL with rally points set, ArduPilot flies to the nearest one instead of home.
For a covert mission it should be a place few can see. The places are taken on the
route itself (ground the vehicle reached within its limits), one per equal stretch of
the route, each where the fewest given observers see the vehicle (their viewsheds) and,
among those, where the tile's visibility index (the share of observers standing about
it who would see the vehicle, :func:`planner.exposure.tile_visibility`) is lowest.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from planner.errors import InvalidInputError
from planner.pipeline import TerrainModel
from planner.pipeline_types import PlannedPath
from planner.visibility import Observer, SightOptions

MAX_RALLY_POINTS = 20
"""More than autopilots keep (ArduPilot's RALLY_TOTAL is limited by storage; QGC offers ten)."""


@dataclass(frozen=True)
class RallyPoint:
    """One rally point on the route.

    Attributes
    ----------
    index : int
        Its point in the path's arrays (``PlannedPath.xyz_m`` row).
    lon_deg, lat_deg : float
        WGS84 position, degrees.
    ground_m : float
        Terrain height there, metres above the path's vertical datum.
    along_m : float
        Distance along the route from the start, metres.
    visibility : float
        The tile's visibility index there, 0-1 (share of nearby observers who see it).
    observers_share : float or None
        Share of the given observers who see the vehicle there, 0-1; None without any.
    """

    index: int
    lon_deg: float
    lat_deg: float
    ground_m: float
    along_m: float
    visibility: float
    observers_share: float | None = None


def rally_points(
    path: PlannedPath,
    model: TerrainModel,
    count: int,
    *,
    observers: tuple[Observer, ...] = (),
    options: SightOptions | None = None,
) -> list[RallyPoint]:
    """Return `count` rally points along `path`, each the least-seen point of its stretch.

    The route (its length in metres) is cut into `count` equal stretches, leaving out
    the first and last 5 % (the start and the goal are no refuge); in each, the path
    point seen by the fewest of the given `observers` (their viewsheds, for a target of
    `options`) is taken and, among those, the one of lowest visibility index (then the
    earlier one).

    Raises
    ------
    InvalidInputError
        If `count` is not in 1..:data:`MAX_RALLY_POINTS`, or the terrain has no
        georeference (rally points are sent in lon/lat).
    """
    if not 1 <= count <= MAX_RALLY_POINTS:
        raise InvalidInputError(f"rally points: 1 to {MAX_RALLY_POINTS}, got {count}")
    if model.mesh.georef is None:
        raise InvalidInputError("rally points need a georeferenced terrain (lon/lat)")
    xy = path.xyz_m[:, :2]
    along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    seen = model.locator.interpolate(model.visibility, xy)  # (P,), NaN off the mesh
    seen = np.where(np.isfinite(seen), seen, np.inf)
    share = np.zeros(len(xy))
    if observers:
        grid = model.sight_grid
        rc = np.rint(grid.index_of(xy)).astype(np.int64)
        rc = np.clip(rc, 0, np.array(grid.shape) - 1)
        sight = options or SightOptions()
        for observer in observers:
            share += model.viewshed(observer, sight)[rc[:, 0], rc[:, 1]]
        share /= len(observers)
    total = float(along[-1])
    edges = np.linspace(0.05 * total, 0.95 * total, count + 1)
    out: list[RallyPoint] = []
    for lo, hi in itertools.pairwise(edges):
        inside = np.flatnonzero((along >= lo) & (along <= hi))
        if inside.size == 0:  # a stretch shorter than the path's spacing: its nearest point
            inside = np.array([int(np.argmin(np.abs(along - 0.5 * (lo + hi))))])
        k = int(inside[np.lexsort((seen[inside], share[inside]))[0]])
        out.append(
            RallyPoint(
                index=k,
                lon_deg=float(path.lon_deg[k]),
                lat_deg=float(path.lat_deg[k]),
                ground_m=float(path.xyz_m[k, 2]),
                along_m=round(float(along[k]), 1),
                visibility=round(float(seen[k]), 4) if np.isfinite(seen[k]) else 1.0,
                observers_share=round(float(share[k]), 4) if observers else None,
            )
        )
    return out
