"""Geofences that travel with a mission: no-go polygons and a corridor around the route.

A :class:`Fence` holds exclusion and inclusion polygons and circles in WGS84 degrees. It
becomes MAVLink fence items (``mission_type`` FENCE) the way QGroundControl's
``GeoFenceManager::sendToVehicle`` writes them: one item per polygon vertex with the vertex
count in param1 (``MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION`` 5002 / ``_INCLUSION`` 5001),
one item per circle with its radius in param1 (``MAV_CMD_NAV_FENCE_CIRCLE_*`` 5003 / 5004),
frame ``MAV_FRAME_GLOBAL``, altitude 0 and autocontinue off. That is also what ArduPilot
reports back (``MissionItemProtocol_Fence::get_item_as_mission_item`` fills only param1, x, y
and the command) and what its ``convert_MISSION_ITEM_INT_to_AC_PolyFenceItem`` accepts
(frames 0/3/5/6/10/11, param1 a finite vertex count in 0..255), so a read-back compares equal.

:func:`build_fence` turns the no-go rings a route was planned around into exclusion polygons,
quantised to the degE7 grid of MISSION_ITEM_INT exactly as :func:`mavlink.mission.build_mission`
quantises waypoints, and checks them against what the vehicle profile's autopilot stores
(:attr:`VehicleProfile.fence_max_items`, ``fence_storage_bytes``, ``fence_max_vertices``).
:func:`corridor_fence` makes the optional inclusion: the convex hull of the route buffered
by a distance. :func:`route_conflicts` says whether the mission's own legs would breach the
fence, which would make the autopilot abort the route it was given.

Shape letters: ``V`` polygon vertices, ``P`` route points, ``S`` samples along legs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TextIO, TypeAlias

import numpy as np
from numpy.typing import NDArray

from mavlink.errors import (
    FenceCapacityError,
    InvalidFenceError,
    MissionFileError,
)
from mavlink.geometry import douglas_peucker, from_local_m, to_local_m
from mavlink.mission import (
    Command,
    Frame,
    MissionItem,
    VehicleProfile,
    get_profile,
    quantise_deg,
)
from mavlink.qgc_wpl import read_qgc_wpl, write_qgc_wpl

FloatArray: TypeAlias = NDArray[np.float64]

#: Frame of every fence item: what QGC writes and ArduPilot reports back.
FENCE_FRAME = Frame.GLOBAL

#: MAV_CMD_NAV_FENCE_RETURN_POINT (common.xml); read from files, never written by us.
NAV_FENCE_RETURN_POINT = 5000

FENCE_COMMANDS = frozenset(
    {
        NAV_FENCE_RETURN_POINT,
        Command.NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        Command.NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        Command.NAV_FENCE_CIRCLE_INCLUSION,
        Command.NAV_FENCE_CIRCLE_EXCLUSION,
    }
)

_POLYGON_COMMAND = {
    True: Command.NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    False: Command.NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
}
_CIRCLE_COMMAND = {
    True: Command.NAV_FENCE_CIRCLE_INCLUSION,
    False: Command.NAV_FENCE_CIRCLE_EXCLUSION,
}

# The corridor and the circles grown from polygons are made this much larger than asked,
# so that quantising their vertices to degE7 (at most ~0.8 cm each way) never pulls an
# inclusion boundary inside the buffer it promises.
_QUANTISATION_MARGIN_M = 0.05


def _readonly(values: FloatArray) -> FloatArray:
    out = np.array(values, dtype=np.float64)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False, kw_only=True)
class FencePolygon:
    """One fence polygon, an open ring (no repeated closing vertex).

    Attributes
    ----------
    lat_deg, lon_deg : ndarray of shape (V,), float64
        WGS84 vertices, degrees, V >= 3, in the order they are sent (clockwise seen from
        above when built here, as QGC's plan format asks).
    inclusion : bool
        True: the vehicle must stay inside; False: it must stay out (a no-go area).
    """

    lat_deg: FloatArray
    lon_deg: FloatArray
    inclusion: bool

    def __post_init__(self) -> None:
        lat, lon = _readonly(self.lat_deg), _readonly(self.lon_deg)
        if lat.ndim != 1 or lat.shape != lon.shape:
            raise InvalidFenceError(
                f"polygon lat/lon must be 1-D arrays of one length, got {lat.shape}, {lon.shape}"
            )
        if len(lat) < 3:
            raise InvalidFenceError(f"a fence polygon needs at least 3 vertices, got {len(lat)}")
        if not (np.all(np.isfinite(lat)) and np.all(np.isfinite(lon))):
            raise InvalidFenceError("fence polygon vertices must be finite")
        object.__setattr__(self, "lat_deg", lat)
        object.__setattr__(self, "lon_deg", lon)

    @property
    def vertex_count(self) -> int:
        """Number of vertices (= fence items of this polygon)."""
        return len(self.lat_deg)


@dataclass(frozen=True, kw_only=True)
class FenceCircle:
    """One fence circle.

    Attributes
    ----------
    lat_deg, lon_deg : float
        WGS84 centre, degrees.
    radius_m : float
        Radius, metres, > 0.
    inclusion : bool
        True: stay inside; False: stay out.
    """

    lat_deg: float
    lon_deg: float
    radius_m: float
    inclusion: bool

    def __post_init__(self) -> None:
        if not (math.isfinite(self.radius_m) and self.radius_m > 0):
            raise InvalidFenceError(f"a fence circle needs a positive radius, got {self.radius_m}")
        if not (math.isfinite(self.lat_deg) and math.isfinite(self.lon_deg)):
            raise InvalidFenceError("a fence circle centre must be finite")


@dataclass(frozen=True, eq=False, kw_only=True)
class Fence:
    """A vehicle geofence: polygons then circles, in upload order.

    Attributes
    ----------
    polygons : tuple of FencePolygon
    circles : tuple of FenceCircle
    notes : tuple of str
        What the builder changed to make the fence fit the vehicle (a polygon replaced by
        its convex hull, ...), for the report.
    """

    polygons: tuple[FencePolygon, ...] = ()
    circles: tuple[FenceCircle, ...] = ()
    notes: tuple[str, ...] = field(default=())

    @property
    def is_empty(self) -> bool:
        """True when there is nothing to send."""
        return not self.polygons and not self.circles

    @property
    def items(self) -> tuple[MissionItem, ...]:
        """The fence as MISSION_ITEM_INT items in upload order (see the module docstring)."""
        out: list[MissionItem] = []
        for polygon in self.polygons:
            command = _POLYGON_COMMAND[polygon.inclusion]
            count = float(polygon.vertex_count)
            for la, lo in zip(polygon.lat_deg, polygon.lon_deg, strict=True):
                out.append(
                    MissionItem(
                        command=command, frame=FENCE_FRAME, lat_deg=float(la),
                        lon_deg=float(lo), param1=count, autocontinue=False,
                    )
                )  # fmt: skip
        for c in self.circles:
            out.append(
                MissionItem(
                    command=_CIRCLE_COMMAND[c.inclusion], frame=FENCE_FRAME, lat_deg=c.lat_deg,
                    lon_deg=c.lon_deg, param1=c.radius_m, autocontinue=False,
                )
            )  # fmt: skip
        return tuple(out)

    @property
    def vertex_count(self) -> int:
        """Polygon vertices over all polygons."""
        return sum(p.vertex_count for p in self.polygons)

    @property
    def storage_bytes(self) -> int:
        """Bytes ArduPilot's fence storage needs for this fence.

        ``AC_PolyFence_loader::fence_storage_space_required``: a 4-byte header, per polygon
        1 type + 1 count + 8 per vertex, per circle 1 type + 12; plus the 1-byte
        end-of-storage marker that ``write_fence`` writes after them (not counted by the
        check, but it must fit too).
        """
        polygons = sum(2 + 8 * p.vertex_count for p in self.polygons)
        return 4 + polygons + 13 * len(self.circles) + 1

    def summary(self) -> dict[str, object]:
        """Return counts for a report: polygons by kind, vertices, circles, items, notes."""
        return {
            "exclusion_polygons": sum(not p.inclusion for p in self.polygons),
            "inclusion_polygons": sum(p.inclusion for p in self.polygons),
            "circles": len(self.circles),
            "vertices": self.vertex_count,
            "items": len(self.items),
            "notes": list(self.notes),
        }


# --- rings ----------------------------------------------------------------------------


def _signed_area_m2(xy_m: FloatArray) -> float:
    x, y = xy_m[:, 0], xy_m[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _segments_cross(xy_m: FloatArray) -> bool:
    """Tell whether two non-adjacent edges of the closed ring `xy_m` ((V, 2), m) cross."""
    a = xy_m
    b = np.roll(xy_m, -1, axis=0)
    count = len(a)

    def orient(p: FloatArray, q: FloatArray, r: FloatArray) -> FloatArray:
        return np.sign(
            (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1])
            - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])
        )

    i, j = np.triu_indices(count, k=2)
    keep = ~((i == 0) & (j == count - 1))  # the last edge meets the first at vertex 0
    i, j = i[keep], j[keep]
    if not i.size:
        return False
    p1, p2, q1, q2 = a[i], b[i], a[j], b[j]
    d1, d2 = orient(p1, p2, q1), orient(p1, p2, q2)
    d3, d4 = orient(q1, q2, p1), orient(q1, q2, p2)
    proper = (d1 * d2 < 0) & (d3 * d4 < 0)
    return bool(np.any(proper))


def fence_ring(ring_lonlat: FloatArray, *, what: str = "polygon") -> tuple[FloatArray, FloatArray]:
    """Validate and quantise one polygon ring for a fence.

    Parameters
    ----------
    ring_lonlat : ndarray of shape (V, 2) or (V, 3), float64
        ``[lon_deg, lat_deg(, alt)]`` rows as GeoJSON writes them, closed (last row equal to
        the first) or open; a third column is ignored.
    what : str
        How to name the ring in errors, e.g. ``"no-go polygon 2"``.

    Returns
    -------
    lat_deg, lon_deg : ndarray of shape (V,), float64
        Open ring on the degE7 grid (:func:`mavlink.mission.quantise_deg`), consecutive
        duplicates removed, oriented clockwise (QGC's plan format asks for clockwise
        polygons; the autopilots accept either), starting at the input's first vertex.

    Raises
    ------
    InvalidFenceError
        Non-finite or out-of-range coordinates, fewer than 3 distinct vertices, no area,
        or edges that cross each other (MAVLink: fence polygons must not self-intersect).
    """
    ring = np.asarray(ring_lonlat, dtype=np.float64)
    if ring.ndim != 2 or ring.shape[1] < 2:
        raise InvalidFenceError(f"{what}: expected [lon, lat] rows, got shape {ring.shape}")
    lon, lat = ring[:, 0], ring[:, 1]
    if not (np.all(np.isfinite(lon)) and np.all(np.isfinite(lat))):
        raise InvalidFenceError(f"{what}: coordinates must be finite")
    if np.any(np.abs(lat) > 90.0) or np.any(np.abs(lon) > 180.0):
        raise InvalidFenceError(f"{what}: coordinates are not lon/lat degrees")
    qlat = np.array([quantise_deg(v, limit_deg=90.0) for v in lat])
    qlon = np.array([quantise_deg(v, limit_deg=180.0) for v in lon])
    # drop repeats, including the GeoJSON closing vertex (a repeat of the first)
    step = (qlat != np.roll(qlat, 1)) | (qlon != np.roll(qlon, 1))
    step[0] = True
    qlat, qlon = qlat[step], qlon[step]
    if len(qlat) > 1 and qlat[-1] == qlat[0] and qlon[-1] == qlon[0]:
        qlat, qlon = qlat[:-1], qlon[:-1]
    distinct = len({(a, b) for a, b in zip(qlat, qlon, strict=True)})
    if distinct < 3:
        raise InvalidFenceError(
            f"{what} has {distinct} distinct vertices on the degE7 grid; a fence polygon needs 3"
        )
    xy = to_local_m(qlon, qlat, float(qlon[0]), float(qlat[0]))
    if _segments_cross(xy):
        raise InvalidFenceError(f"{what} crosses itself; fence polygons must be simple")
    area = _signed_area_m2(xy)
    if abs(area) < 1e-4:  # 1 cm^2: collinear vertices
        raise InvalidFenceError(f"{what} encloses no area")
    if area > 0:  # counter-clockwise: reverse, keeping the first vertex first
        order = np.r_[0, np.arange(len(qlat) - 1, 0, -1)]
        qlat, qlon = qlat[order], qlon[order]
    return qlat, qlon


# --- hulls and circles ------------------------------------------------------------------


def convex_hull_indices(xy_m: FloatArray) -> NDArray[np.int64]:
    """Return the convex hull of 2-D points, counter-clockwise (Andrew's monotone chain).

    Parameters
    ----------
    xy_m : ndarray of shape (P, 2), float64
        Points in a local metric frame, P >= 1.

    Returns
    -------
    ndarray of shape (H,), int64
        Hull vertices without collinear points; fewer than 3 when all points are collinear.
    """
    order = np.lexsort((xy_m[:, 1], xy_m[:, 0]))
    pts = xy_m[order]
    # drop exact duplicates so the chain never stalls on them
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.any(np.diff(pts, axis=0) != 0, axis=1)
    pts, order = pts[keep], order[keep]
    if len(pts) < 3:
        return order.astype(np.int64)

    def chain(indices: range) -> list[int]:
        out: list[int] = []
        for k in indices:
            while len(out) >= 2:
                o, a, b = pts[out[-2]], pts[out[-1]], pts[k]
                if (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]) > 0:
                    break
                out.pop()
            out.append(k)
        return out

    lower = chain(range(len(pts)))
    upper = chain(range(len(pts) - 1, -1, -1))
    hull = lower[:-1] + upper[:-1]
    return order[np.asarray(hull, dtype=np.int64)].astype(np.int64)


def _enclosing_circle(lat_deg: FloatArray, lon_deg: FloatArray, inclusion: bool) -> FenceCircle:
    """Return a circle around every vertex (centre: the bounding box's middle), quantised."""
    lat0, lon0 = float(lat_deg[0]), float(lon_deg[0])
    xy = to_local_m(lon_deg, lat_deg, lon0, lat0)
    centre = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
    c_lon, c_lat = from_local_m(centre[None, :], lon0, lat0)
    clat = quantise_deg(float(c_lat[0]), limit_deg=90.0)
    clon = quantise_deg(float(c_lon[0]), limit_deg=180.0)
    back = to_local_m(lon_deg, lat_deg, clon, clat)
    radius = float(np.max(np.hypot(back[:, 0], back[:, 1]))) + _QUANTISATION_MARGIN_M
    # whole decimetres, rounded up: exact in the .plan file and in float32 on the wire
    radius = math.ceil(radius * 10.0) / 10.0
    return FenceCircle(lat_deg=clat, lon_deg=clon, radius_m=radius, inclusion=inclusion)


def corridor_fence(
    lon_deg: FloatArray,
    lat_deg: FloatArray,
    buffer_m: float,
    *,
    profile: VehicleProfile | str,
    directions: int = 16,
) -> FencePolygon | FenceCircle:
    """Return an inclusion around a route: its convex hull grown by `buffer_m`.

    The hull of the route points is first simplified (Douglas-Peucker, tolerance
    ``slack = buffer_m / 20``: every dropped hull vertex lies within `slack` of the kept
    outline), then grown by a circumscribed `directions`-gon of radius
    ``(buffer_m + slack) / cos(pi / directions)`` around each kept vertex (a Minkowski sum,
    at most ``kept + directions`` vertices). Every point within `buffer_m` of the route
    therefore lies inside, and the polygon overshoots that buffer by at most
    ``slack + (buffer_m + slack) * (1 / cos(pi / directions) - 1)`` (7 % at 16 directions),
    with few vertices left for the vehicle's fence budget.

    Parameters
    ----------
    lon_deg, lat_deg : ndarray of shape (P,), float64
        Route positions, WGS84 degrees (the dense path or the mission's waypoints), P >= 1.
    buffer_m : float
        Distance the vehicle may stray from the route, metres, > 0.
    profile : VehicleProfile or str
        Polygon when its autopilot takes fence polygons, else a circle around the same
        shape.
    directions : int
        Corners of the polygon approximating each round end, >= 4.

    Returns
    -------
    FencePolygon or FenceCircle
        An inclusion (``inclusion=True``), degE7-quantised.

    Raises
    ------
    InvalidFenceError
        A non-positive buffer or a route with non-finite positions.
    """
    vehicle = get_profile(profile) if isinstance(profile, str) else profile
    lon = np.asarray(lon_deg, dtype=np.float64).ravel()
    lat = np.asarray(lat_deg, dtype=np.float64).ravel()
    if not (math.isfinite(buffer_m) and buffer_m > 0):
        raise InvalidFenceError(f"the corridor needs a positive width, got {buffer_m} m")
    if lon.shape != lat.shape or not lon.size:
        raise InvalidFenceError("the corridor needs a route of one or more lon/lat points")
    if not (np.all(np.isfinite(lon)) and np.all(np.isfinite(lat))):
        raise InvalidFenceError("the route has non-finite positions")
    if directions < 4:
        raise InvalidFenceError(f"directions must be >= 4, got {directions}")
    lon0, lat0 = float(lon[0]), float(lat[0])
    xy = to_local_m(lon, lat, lon0, lat0)
    core = xy[convex_hull_indices(xy)]
    slack = buffer_m / 20.0
    if len(core) > 3:
        closed = np.vstack([core, core[:1]])
        core = closed[douglas_peucker(closed, slack)[:-1]]
    radius = (buffer_m + slack + _QUANTISATION_MARGIN_M) / math.cos(math.pi / directions)
    angle = 2.0 * math.pi * np.arange(directions) / directions
    ring = np.column_stack([np.cos(angle), np.sin(angle)]) * radius
    grown = (core[:, None, :] + ring[None, :, :]).reshape(-1, 2)
    hull = grown[convex_hull_indices(grown)]
    h_lon, h_lat = from_local_m(hull, lon0, lat0)
    if not vehicle.fence_polygons:
        return _enclosing_circle(h_lat, h_lon, inclusion=True)
    lat_q, lon_q = fence_ring(np.column_stack([h_lon, h_lat]), what="route corridor")
    return FencePolygon(lat_deg=lat_q, lon_deg=lon_q, inclusion=True)


# --- the builder ----------------------------------------------------------------------


def check_capacity(fence: Fence, profile: VehicleProfile) -> None:
    """Refuse a fence the profile's autopilot would not store.

    Raises
    ------
    FenceCapacityError
        Too many items (``fence_max_items``), bytes (``fence_storage_bytes``) or vertices
        in one polygon (``fence_max_vertices``), or a shape the autopilot does not take.
    """
    if fence.polygons and not profile.fence_polygons:
        raise FenceCapacityError(len(fence.polygons), 0, "polygons", f"{profile.name} takes none")
    if fence.circles and not profile.fence_circles:
        raise FenceCapacityError(len(fence.circles), 0, "circles", f"{profile.name} takes none")
    for polygon in fence.polygons:
        if polygon.vertex_count > profile.fence_max_vertices:
            raise FenceCapacityError(
                polygon.vertex_count, profile.fence_max_vertices, "vertices in one polygon"
            )
    items = len(fence.items)
    if items > profile.fence_max_items:
        raise FenceCapacityError(
            items, profile.fence_max_items, "fence items", f"{profile.name} fence storage"
        )
    budget = profile.fence_storage_bytes
    if budget is not None and fence.storage_bytes > budget:
        raise FenceCapacityError(
            fence.storage_bytes, budget, "bytes of fence storage",
            f"{profile.name} (ArduPilot StorageManager fence area)",
        )  # fmt: skip


def _hull_polygon(polygon: FencePolygon) -> FencePolygon:
    xy = to_local_m(polygon.lon_deg, polygon.lat_deg, polygon.lon_deg[0], polygon.lat_deg[0])
    hull = convex_hull_indices(xy)
    lat, lon = fence_ring(
        np.column_stack([polygon.lon_deg[hull], polygon.lat_deg[hull]]), what="convex hull"
    )
    return FencePolygon(lat_deg=lat, lon_deg=lon, inclusion=polygon.inclusion)


def build_fence(
    exclusions_lonlat: Sequence[FloatArray],
    *,
    profile: VehicleProfile | str,
    inclusion: FencePolygon | FenceCircle | None = None,
    route_lon_deg: FloatArray | None = None,
    route_lat_deg: FloatArray | None = None,
) -> Fence:
    """Build the fence of a planned route: its no-go areas as exclusion polygons.

    Every ring becomes an exclusion polygon with the same vertices on the degE7 grid
    (:func:`fence_ring`). Where the vehicle cannot store a polygon as it is, an exclusion
    may only grow, never shrink: a polygon with more vertices than the autopilot takes,
    or a fence over its item or byte budget, has its exclusions replaced by their convex
    hulls (largest first, until it fits) -- unless a hull would cover the route given in
    `route_lon_deg` / `route_lat_deg`. :attr:`Fence.notes` says which were replaced.

    Parameters
    ----------
    exclusions_lonlat : sequence of ndarray of shape (V, 2), float64
        No-go rings as ``[lon_deg, lat_deg]`` rows (GeoJSON order), closed or not.
    profile : VehicleProfile or str
        The vehicle; its ``fence_*`` fields are the limits.
    inclusion : FencePolygon or FenceCircle, optional
        Where the vehicle must stay (:func:`corridor_fence`); sent after the exclusions.
    route_lon_deg, route_lat_deg : ndarray of shape (P,), float64, optional
        The flown route, so that a grown exclusion is never allowed to swallow it.

    Returns
    -------
    Fence

    Raises
    ------
    InvalidFenceError
        A degenerate or self-crossing ring.
    FenceCapacityError
        The fence does not fit the vehicle even with convex hulls; the message names the
        limit.
    """
    vehicle = get_profile(profile) if isinstance(profile, str) else profile
    polygons: list[FencePolygon] = []
    for k, ring in enumerate(exclusions_lonlat, start=1):
        lat, lon = fence_ring(ring, what=f"no-go polygon {k}")
        polygons.append(FencePolygon(lat_deg=lat, lon_deg=lon, inclusion=False))
    circles: list[FenceCircle] = []
    if isinstance(inclusion, FenceCircle):
        circles.append(inclusion)
    elif inclusion is not None:
        polygons.append(inclusion)
    notes: list[str] = []
    if not vehicle.fence_polygons and vehicle.fence_circles:
        # only circles: each exclusion grows into the circle around it
        circles = [_enclosing_circle(p.lat_deg, p.lon_deg, p.inclusion) for p in polygons] + circles
        if polygons:
            notes.append(
                f"{vehicle.name} takes no fence polygons: each one is sent as the circle around it"
            )
        polygons = []
    fence = Fence(polygons=tuple(polygons), circles=tuple(circles))
    try:
        check_capacity(fence, vehicle)
        return replace(fence, notes=tuple(notes))
    except FenceCapacityError as error:
        first_error = error
    # Too large: replace exclusions by their convex hulls, largest first, until it fits.
    by_size = sorted(
        (k for k, p in enumerate(polygons) if not p.inclusion),
        key=lambda k: -polygons[k].vertex_count,
    )
    for k in by_size:
        hull = _hull_polygon(polygons[k])
        if hull.vertex_count >= polygons[k].vertex_count:
            continue
        if route_lon_deg is not None and route_lat_deg is not None:
            trial = Fence(polygons=(hull,))
            if route_conflicts(trial, route_lon_deg, route_lat_deg):
                continue  # its hull would cover the route: keep the polygon as it is
        notes.append(
            f"no-go polygon {k + 1}: {polygons[k].vertex_count} vertices replaced by its convex "
            f"hull of {hull.vertex_count} to fit the vehicle's fence storage (the area only grows)"
        )
        polygons[k] = hull
        fence = Fence(polygons=tuple(polygons), circles=tuple(circles))
        try:
            check_capacity(fence, vehicle)
        except FenceCapacityError:
            continue
        return replace(fence, notes=tuple(notes))
    raise first_error


# --- checks against the route ---------------------------------------------------------


def _inside_polygon(xy_m: FloatArray, ring_m: FloatArray) -> NDArray[np.bool_]:
    """Even-odd rule: which of the points (S, 2) lie strictly inside the ring (V, 2)."""
    x, y = xy_m[:, 0:1], xy_m[:, 1:2]
    ax, ay = ring_m[:, 0], ring_m[:, 1]
    bx, by = np.roll(ax, -1), np.roll(ay, -1)
    straddles = (ay > y) != (by > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        cross_x = ax + (y - ay) * (bx - ax) / (by - ay)
    hits = straddles & (x < cross_x)
    return np.asarray(np.count_nonzero(hits, axis=1) % 2 == 1)


def route_conflicts(
    fence: Fence,
    lon_deg: FloatArray,
    lat_deg: FloatArray,
    *,
    spacing_m: float = 2.0,
    limit: int = 5,
) -> list[str]:
    """Say where a route, flown as straight legs, would breach `fence`.

    Parameters
    ----------
    fence : Fence
    lon_deg, lat_deg : ndarray of shape (P,), float64
        The route's points in flight order (e.g. the mission's waypoints), WGS84 degrees.
    spacing_m : float
        Largest distance between the samples checked along each leg, metres.
    limit : int
        Most lines returned.

    Returns
    -------
    list of str
        Empty when every sample is outside every exclusion and inside every inclusion;
        otherwise one line per breached shape, naming the first leg that breaches it.
    """
    lon = np.asarray(lon_deg, dtype=np.float64).ravel()
    lat = np.asarray(lat_deg, dtype=np.float64).ravel()
    if not lon.size or fence.is_empty:
        return []
    lon0, lat0 = float(lon[0]), float(lat[0])
    xy = to_local_m(lon, lat, lon0, lat0)
    samples, legs = [xy[:1]], [np.zeros(1, dtype=np.int64)]
    for k in range(len(xy) - 1):
        length = float(np.hypot(*(xy[k + 1] - xy[k])))
        count = max(1, math.ceil(length / spacing_m))
        t = np.arange(1, count + 1)[:, None] / count
        samples.append(xy[k] + t * (xy[k + 1] - xy[k]))
        legs.append(np.full(count, k + 1, dtype=np.int64))
    points, leg_of = np.vstack(samples), np.concatenate(legs)
    out: list[str] = []
    shapes: list[tuple[str, bool, NDArray[np.bool_]]] = []
    for n, polygon in enumerate(fence.polygons, start=1):
        ring = to_local_m(polygon.lon_deg, polygon.lat_deg, lon0, lat0)
        kind = "inclusion" if polygon.inclusion else "exclusion"
        shapes.append((f"{kind} polygon {n}", polygon.inclusion, _inside_polygon(points, ring)))
    for n, circle in enumerate(fence.circles, start=1):
        centre = to_local_m(np.array([circle.lon_deg]), np.array([circle.lat_deg]), lon0, lat0)
        inside = np.hypot(*(points - centre).T) < circle.radius_m
        kind = "inclusion" if circle.inclusion else "exclusion"
        shapes.append((f"{kind} circle {n}", circle.inclusion, inside))
    for name, inclusion, inside in shapes:
        bad = ~inside if inclusion else inside
        if np.any(bad):
            first = int(np.argmax(bad))
            verb = "leaves" if inclusion else "enters"
            where = "the start" if leg_of[first] == 0 else f"leg {leg_of[first]}"
            out.append(f"{where} {verb} the {name} ({int(np.count_nonzero(bad))} samples)")
    return out[:limit]


# --- items and files --------------------------------------------------------------------


def fence_from_items(items: Sequence[MissionItem]) -> Fence:
    """Group fence items back into polygons and circles (QGC's loader rules).

    A polygon is a run of vertex items of one command whose param1 (the vertex count)
    stays the same; a return point (5000) is skipped and noted.

    Raises
    ------
    InvalidFenceError
        A vertex count that changes mid-polygon, a polygon cut short, or an item that is
        not a fence command.
    """
    polygons: list[FencePolygon] = []
    circles: list[FenceCircle] = []
    notes: list[str] = []
    run: list[MissionItem] = []
    for seq, item in enumerate(items):
        command = int(item.command)
        if command in (
            Command.NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            Command.NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        ):
            if run and (int(run[0].command) != command or run[0].param1 != item.param1):
                raise InvalidFenceError(f"fence item {seq}: a new polygon starts mid-polygon")
            run.append(item)
            if len(run) == int(item.param1):
                polygons.append(
                    FencePolygon(
                        lat_deg=np.array([it.lat_deg for it in run]),
                        lon_deg=np.array([it.lon_deg for it in run]),
                        inclusion=command == Command.NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                    )
                )
                run = []
            continue
        if run:
            raise InvalidFenceError(f"fence item {seq}: the polygon before it is incomplete")
        if command in (Command.NAV_FENCE_CIRCLE_INCLUSION, Command.NAV_FENCE_CIRCLE_EXCLUSION):
            circles.append(
                FenceCircle(
                    lat_deg=item.lat_deg, lon_deg=item.lon_deg, radius_m=item.param1,
                    inclusion=command == Command.NAV_FENCE_CIRCLE_INCLUSION,
                )
            )  # fmt: skip
        elif command == NAV_FENCE_RETURN_POINT:
            notes.append(f"fence item {seq}: a breach return point, not kept")
        else:
            raise InvalidFenceError(f"fence item {seq}: command {command} is not a fence item")
    if run:
        raise InvalidFenceError("the last fence polygon is incomplete")
    return Fence(polygons=tuple(polygons), circles=tuple(circles), notes=tuple(notes))


def write_fence_wpl(fp: TextIO, fence: Fence) -> None:
    """Write the fence items as QGC WPL 110 (``fence.waypoints``) to the caller's stream.

    The file MAVProxy's ``fence load`` reads: pymavlink's ``MissionItemProtocol_Fence.load``
    takes a QGC WPL file when its first line is not a bare ``lat lon`` pair, and uploads
    its lines as fence items. (``mavwp.MAVFenceLoader`` reads the pre-2019 ``lat lon``
    point list of the FENCE_POINT protocol, which holds one inclusion polygon and cannot
    express exclusions, so it is not written.)
    """
    write_qgc_wpl(fp, fence.items)


def read_fence_wpl(fp: TextIO) -> list[MissionItem]:
    """Read a QGC WPL fence file; every item must be a fence command.

    Raises
    ------
    MissionFileError
        Not QGC WPL 110, or an item that is not a fence command (e.g. a mission file given
        as a fence).
    """
    items = read_qgc_wpl(fp)
    for seq, item in enumerate(items):
        if int(item.command) not in FENCE_COMMANDS:
            raise MissionFileError(
                f"item {seq}: command {int(item.command)} is not a fence item (5000-5004)"
            )
    return items


__all__ = [
    "FENCE_COMMANDS",
    "FENCE_FRAME",
    "Fence",
    "FenceCircle",
    "FencePolygon",
    "build_fence",
    "check_capacity",
    "convex_hull_indices",
    "corridor_fence",
    "fence_from_items",
    "fence_ring",
    "read_fence_wpl",
    "route_conflicts",
    "write_fence_wpl",
]
