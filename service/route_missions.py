"""The one path -> mission builder of ``plan --vehicle``, the API's worker and re-planning.

Every entry point that has the terrain builds its missions here, so the same path gives
the same missions (item for item) wherever the request came in.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

import mavlink
from mavlink import Command, Mission, MissionItem, MissionOptions, VehicleProfile, missions_summary
from mavlink.errors import FenceRouteConflictError, MissionError
from mavlink.fence import Fence, build_fence, corridor_fence, route_conflicts
from mavlink.mission import quantise_deg
from mavlink.plan_file import rally_item
from planner.exposure import sight_options
from planner.pipeline import TerrainModel
from planner.pipeline_types import PlannedPath, PlanRequest
from planner.rally import RallyPoint, rally_points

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
        # a rover's mission follows the ground speed its model gives each stretch
        segment_speed_m_s=None
        if path.motion is None
        else np.maximum(path.motion.ground_speeds_m_s(path.xyz_m), 0.01),
    )


@dataclass(frozen=True)
class FenceOptions:
    """What the fence of a planned route holds.

    From the CLI's ``--no-go`` and ``--fence-corridor-m``, or the API's ``no_go`` and
    ``fence``.

    Attributes
    ----------
    no_go_lonlat : tuple of ndarray of shape (V, 2), float64
        The no-go rings as ``[lon_deg, lat_deg]`` rows.
    corridor_m : float or None
        Half-width of the inclusion around the route, metres; None: no inclusion.
    """

    no_go_lonlat: tuple[np.ndarray, ...] = ()
    corridor_m: float | None = None


def flown_tracks(missions: Sequence[Mission]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Return each part's flown positions ``(lon_deg, lat_deg)``, (N,) each, in order.

    An ArduPilot home item (seq 0) is where the vehicle starts, not a leg of the part:
    a part after the first starts where the last one ended, so joining the parts
    through their home items would invent legs no vehicle flies.
    """
    tracks = []
    for mission in missions:
        items = mission.items[1:] if mission.profile.home_item else mission.items
        points = [(it.lon_deg, it.lat_deg) for it in items if it.is_positional]
        if not mission.profile.home_item and mission is missions[0]:
            points.insert(0, (mission.home_lon_deg, mission.home_lat_deg))
        track = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        tracks.append((track[:, 0], track[:, 1]))
    return tracks


def route_fence(
    options: FenceOptions,
    missions: Sequence[Mission],
    path_lon_deg: np.ndarray,
    path_lat_deg: np.ndarray,
) -> tuple[Fence, list[str]]:
    """Build the fence of a planned route for the missions' vehicle, and warnings.

    The inclusion corridor is grown around the dense path (``path_*_deg``, (P,) degrees);
    each part's flown legs must then stay clear of every exclusion and inside the
    corridor, or the autopilot would abort the route it was given. The return to home
    after the last waypoint (RTL flies straight) is only checked for a warning: it is
    not part of the planned route.

    Raises
    ------
    mavlink.InvalidFenceError, mavlink.FenceCapacityError
        A degenerate no-go ring; a fence the vehicle cannot store.
    mavlink.FenceRouteConflictError
        A mission leg would breach the fence.
    """
    profile = missions[0].profile
    inclusion = None
    if options.corridor_m is not None:
        inclusion = corridor_fence(path_lon_deg, path_lat_deg, options.corridor_m, profile=profile)
    tracks = flown_tracks(missions)
    lon = np.concatenate([t[0] for t in tracks])
    lat = np.concatenate([t[1] for t in tracks])
    fence = build_fence(
        options.no_go_lonlat, profile=profile, inclusion=inclusion,
        route_lon_deg=lon, route_lat_deg=lat,
    )  # fmt: skip
    conflicts = []
    for k, (part_lon, part_lat) in enumerate(tracks, start=1):
        where = f"part {k}: " if len(tracks) > 1 else ""
        conflicts += [where + line for line in route_conflicts(fence, part_lon, part_lat)]
    if conflicts:
        raise FenceRouteConflictError(
            "the mission's legs would breach its own fence, so the vehicle would abort the "
            f"route: {'; '.join(conflicts)} (lower the tolerance so the legs follow the path "
            "more closely, or plan without the fence)"
        )
    warnings: list[str] = []
    finishes_rtl = any(it.command == Command.NAV_RETURN_TO_LAUNCH for it in missions[-1].items)
    if finishes_rtl:
        home = (missions[0].home_lon_deg, missions[0].home_lat_deg)
        back = route_conflicts(
            fence, np.array([tracks[-1][0][-1], home[0]]), np.array([tracks[-1][1][-1], home[1]])
        )
        warnings += [
            f"the straight return to home (RTL) {line.split(' ', 2)[2]}; ArduPilot routes "
            "around fences only with object avoidance (OA_TYPE 2)"
            for line in back
        ]
    return fence, warnings


def fence_report(fence: Fence, options: FenceOptions) -> dict[str, Any]:
    """Return the ``fence`` entry of the report (the CLI adds the files it wrote)."""
    return {
        **fence.summary(),
        "corridor_m": options.corridor_m,
        "storage_bytes": fence.storage_bytes,
    }


def rally_items(
    points: Sequence[RallyPoint], missions: Sequence[Mission], clearance_m: float | None
) -> list[MissionItem]:
    """Return the rally points as NAV_RALLY_POINT items for the missions' vehicle.

    Altitudes are above home (what ArduPilot and QGC keep): an aircraft's is the ground
    there plus its clearance (the profile's when None), a ground vehicle's the ground.
    """
    first = missions[0]
    profile = first.profile
    above = (
        (profile.default_clearance_m if clearance_m is None else clearance_m)
        if (profile.is_aircraft)
        else 0.0
    )
    return [
        rally_item(
            quantise_deg(p.lat_deg, limit_deg=90.0),
            quantise_deg(p.lon_deg, limit_deg=180.0),
            float(np.float32(round(p.ground_m + above - first.home_ground_m, 2))),
        )
        for p in points
    ]


def rally_report(
    points: Sequence[RallyPoint], items: Sequence[MissionItem]
) -> list[dict[str, Any]]:
    """Return the report's ``rally`` entry: each point with its exposure and place."""
    return [
        {
            "lon": round(it.lon_deg, 7),
            "lat": round(it.lat_deg, 7),
            "alt_above_home_m": round(it.alt_m, 2),
            "along_m": p.along_m,
            "visibility_index": p.visibility,
            "given_observers_share": p.observers_share,
        }
        for p, it in zip(points, items, strict=True)
    ]


@dataclass(frozen=True)
class VehicleProducts:
    """What a planned path becomes for its vehicle: missions, fence, rally points.

    Attributes
    ----------
    missions : tuple of Mission
        One, or consecutive parts; empty when `error` is set.
    error : MissionError or None
        Why there is no mission (`fence_failed`: the fence could not be built or the
        legs would breach it; no mission goes out without its fence).
    fence, fence_warnings
        The geofence and its warnings (e.g. an RTL leg crossing an exclusion).
    rally_points, rally
        The rally points on the route and their NAV_RALLY_POINT items.
    """

    missions: tuple[Mission, ...] = ()
    error: MissionError | None = None
    fence_failed: bool = False
    fence_options: FenceOptions | None = None
    fence: Fence | None = None
    fence_warnings: tuple[str, ...] = ()
    rally_points: tuple[RallyPoint, ...] = ()
    rally: tuple[MissionItem, ...] = ()

    def report(self) -> dict[str, Any]:
        """Return the report's vehicle entries.

        ``mission`` or ``mission_error``, ``fence`` or ``fence_error``, ``rally``; the CLI
        adds the names of the files it wrote.
        """
        out: dict[str, Any] = {}
        if self.error is not None:
            error = {"code": self.error.code, "detail": str(self.error)}
            if self.fence_failed:
                out["fence_error"] = error
            out["mission_error"] = error
            return out
        if self.fence is not None and self.fence_options is not None:
            out["fence"] = {
                **fence_report(self.fence, self.fence_options),
                "warnings": list(self.fence_warnings),
            }
        if self.rally:
            out["rally"] = rally_report(self.rally_points, self.rally)
        out["mission"] = missions_summary(self.missions)
        return out


def vehicle_products(
    path: PlannedPath,
    model: TerrainModel,
    request: PlanRequest,
    profile: VehicleProfile | str,
    options: MissionOptions,
    *,
    fence: FenceOptions | None = None,
    rally: int = 0,
) -> VehicleProducts:
    """Build the path's missions, their fence and `rally` rally points.

    The CLI and the API's worker both call this, so their products cannot drift apart. A
    mission or fence error is returned in the result, not raised.
    """
    try:
        missions = route_missions(path, model, profile, options)
    except MissionError as exc:
        return VehicleProducts(error=exc)
    built: Fence | None = None
    warnings: list[str] = []
    if fence is not None:
        try:
            built, warnings = route_fence(fence, missions, path.lon_deg, path.lat_deg)
        except MissionError as exc:
            return VehicleProducts(error=exc, fence_failed=True)
    points: list[RallyPoint] = []
    if rally:
        points = rally_points(
            path, model, rally, observers=request.observers,
            options=sight_options(request.exposure),
        )  # fmt: skip
    return VehicleProducts(
        missions=missions,
        fence_options=fence,
        fence=built,
        fence_warnings=tuple(warnings),
        rally_points=tuple(points),
        rally=tuple(rally_items(points, missions, options.clearance_m)) if points else (),
    )
