"""Small geodesy for mission building: a local metric frame, simplification, leg sampling.

Everything is arrays in, arrays out (shape letter ``P`` = path points, ``W`` = waypoints,
``S`` = samples). The local frame is an equirectangular projection about a reference point:
x east and y north in metres on a sphere of radius :data:`EARTH_RADIUS_M`. Over a planned
path (tens of kilometres) its distance error stays below 0.5 % of the distances involved,
far below the cross-track tolerances (metres) it is used for.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

FloatArray: TypeAlias = NDArray[np.float64]
IndexArray: TypeAlias = NDArray[np.int64]

EARTH_RADIUS_M = 6_371_008.8  # IUGG mean Earth radius


def wrap_lon_deg(lon_deg: FloatArray) -> FloatArray:
    """Wrap longitudes into [-180, 180).

    Parameters
    ----------
    lon_deg : ndarray of shape (P,), float64
        Longitudes in degrees, any range.

    Returns
    -------
    ndarray of shape (P,), float64
    """
    return (np.asarray(lon_deg, dtype=np.float64) + 180.0) % 360.0 - 180.0


def to_local_m(
    lon_deg: FloatArray, lat_deg: FloatArray, lon0_deg: float, lat0_deg: float
) -> FloatArray:
    """Project WGS84 positions to local east/north metres about ``(lon0_deg, lat0_deg)``.

    Parameters
    ----------
    lon_deg, lat_deg : ndarray of shape (P,), float64
        Positions in degrees.
    lon0_deg, lat0_deg : float
        Reference point (the origin of the local frame), degrees.

    Returns
    -------
    ndarray of shape (P, 2), float64
        ``(x east, y north)`` in metres. Longitudes are unwrapped about ``lon0_deg``, so a
        path across the antimeridian stays continuous.
    """
    dlon_rad = np.radians(wrap_lon_deg(np.asarray(lon_deg) - lon0_deg))
    dlat_rad = np.radians(np.asarray(lat_deg) - lat0_deg)
    x_m = EARTH_RADIUS_M * np.cos(np.radians(lat0_deg)) * dlon_rad
    y_m = EARTH_RADIUS_M * dlat_rad
    return np.column_stack([x_m, y_m])


def from_local_m(
    xy_m: FloatArray, lon0_deg: float, lat0_deg: float
) -> tuple[FloatArray, FloatArray]:
    """Invert :func:`to_local_m`.

    Parameters
    ----------
    xy_m : ndarray of shape (P, 2), float64
        Local east/north metres.
    lon0_deg, lat0_deg : float
        Reference point used for the projection, degrees.

    Returns
    -------
    lon_deg, lat_deg : ndarray of shape (P,), float64
        Longitudes wrapped to [-180, 180) and latitudes, degrees.
    """
    lat_deg = lat0_deg + np.degrees(xy_m[:, 1] / EARTH_RADIUS_M)
    lon_deg = lon0_deg + np.degrees(xy_m[:, 0] / (EARTH_RADIUS_M * np.cos(np.radians(lat0_deg))))
    return wrap_lon_deg(lon_deg), lat_deg


def segment_distance_m(points_m: FloatArray, a_m: FloatArray, b_m: FloatArray) -> FloatArray:
    """Distance from each point to the segment ``a``-``b`` (not the infinite line).

    Parameters
    ----------
    points_m : ndarray of shape (P, 2), float64
        Points in local metres.
    a_m, b_m : ndarray of shape (2,), float64
        Segment ends in local metres.

    Returns
    -------
    ndarray of shape (P,), float64
        Euclidean distances in metres.
    """
    ab = b_m - a_m
    length2 = float(ab @ ab)
    rel = points_m - a_m
    if length2 == 0.0:
        return np.hypot(rel[:, 0], rel[:, 1])
    t = np.clip(rel @ ab / length2, 0.0, 1.0)
    closest = np.outer(t, ab)
    return np.hypot(rel[:, 0] - closest[:, 0], rel[:, 1] - closest[:, 1])


def segment_distances_m(points_m: FloatArray, a_m: FloatArray, b_m: FloatArray) -> FloatArray:
    """:func:`segment_distance_m` elementwise over broadcast arrays of points and ends (..., 2).

    Many points against many segments at once (a route's points against all its legs).
    Its dot products are elementwise where :func:`segment_distance_m`'s are a BLAS
    product, so the two may differ in the last bits; the simplification keeps the
    latter, whose choices the missions on record were made with.
    """
    ab = b_m - a_m
    rel = points_m - a_m
    length2 = ab[..., 0] * ab[..., 0] + ab[..., 1] * ab[..., 1]
    dot = rel[..., 0] * ab[..., 0] + rel[..., 1] * ab[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(length2 > 0, np.clip(dot / length2, 0.0, 1.0), 0.0)
    return np.asarray(np.hypot(rel[..., 0] - t * ab[..., 0], rel[..., 1] - t * ab[..., 1]))


def douglas_peucker(xy_m: FloatArray, tolerance_m: float) -> IndexArray:
    """Return the indices of the points kept by Douglas–Peucker simplification.

    Douglas & Peucker (1973), "Algorithms for the reduction of the number of points required
    to represent a digitized line or its caricature". Every dropped point lies within
    `tolerance_m` of the segment between the two kept points that bracket it, which is the
    cross-track bound a vehicle flying straight legs sees. The inner distance computation is
    vectorised; the split stack is a plain loop over kept points.

    Parameters
    ----------
    xy_m : ndarray of shape (P, 2), float64
        Path in local metres, P >= 1.
    tolerance_m : float
        Largest allowed distance of a dropped point from its leg, metres, >= 0.

    Returns
    -------
    ndarray of shape (W,), int64
        Increasing indices into `xy_m`; always contains 0 and P - 1.
    """
    count = len(xy_m)
    if count <= 2:
        return np.arange(count, dtype=np.int64)
    keep = np.zeros(count, dtype=bool)
    keep[0] = keep[-1] = True
    stack = [(0, count - 1)]
    while stack:
        first, last = stack.pop()
        if last - first < 2:
            continue
        distances_m = segment_distance_m(xy_m[first + 1 : last], xy_m[first], xy_m[last])
        worst = int(np.argmax(distances_m))
        if distances_m[worst] > tolerance_m:
            split = first + 1 + worst
            keep[split] = True
            stack.append((first, split))
            stack.append((split, last))
    return np.flatnonzero(keep).astype(np.int64)


def sample_legs_m(
    a_m: FloatArray, b_m: FloatArray, spacing_m: float
) -> tuple[FloatArray, FloatArray, IndexArray]:
    """:func:`sample_leg_m` for many legs at once, with the very same samples.

    Parameters
    ----------
    a_m, b_m : ndarray of shape (L, 2), float64
        Each leg's ends in local metres.
    spacing_m : float
        Largest distance between consecutive samples, metres, > 0.

    Returns
    -------
    points_m : ndarray of shape (S, 2), float64
        Every leg's samples, leg after leg.
    fraction : ndarray of shape (S,), float64
        Each sample's position along its leg, 0 at its `a_m` and 1 at its `b_m`.
    counts : ndarray of shape (L,), int64
        Samples per leg (>= 2), so ``np.split(points_m, np.cumsum(counts)[:-1])`` gives
        each leg's.

    Bit for bit what the one-leg function returns, leg by leg (``np.linspace`` steps by
    ``1 / (count - 1)`` and ends on exactly 1): the missions built from either are the
    same. One call instead of a few numpy calls per leg, which the clearance checks of
    a full tile's route make by the thousand.
    """
    a_m = np.asarray(a_m, dtype=np.float64).reshape(-1, 2)
    delta = np.asarray(b_m, dtype=np.float64).reshape(-1, 2) - a_m
    length_m = np.hypot(delta[:, 0], delta[:, 1])
    counts = np.maximum(2, np.ceil(length_m / spacing_m).astype(np.int64) + 1)
    leg = np.repeat(np.arange(len(counts)), counts)
    first = np.cumsum(counts) - counts
    fraction = (np.arange(int(counts.sum())) - first[leg]).astype(np.float64)
    fraction *= (1.0 / (counts - 1))[leg]
    fraction[first + counts - 1] = 1.0
    points_m = a_m[leg] + fraction[:, None] * delta[leg]
    return points_m, fraction, counts


def sample_leg_m(
    a_m: FloatArray, b_m: FloatArray, spacing_m: float
) -> tuple[FloatArray, FloatArray]:
    """Evenly spaced samples along a straight leg, both ends included.

    Parameters
    ----------
    a_m, b_m : ndarray of shape (2,), float64
        Leg ends in local metres.
    spacing_m : float
        Largest distance between consecutive samples, metres, > 0.

    Returns
    -------
    points_m : ndarray of shape (S, 2), float64
        Sample positions in local metres, S >= 2.
    fraction : ndarray of shape (S,), float64
        Position of each sample along the leg, 0 at `a_m` and 1 at `b_m`.
    """
    length_m = float(np.hypot(*(b_m - a_m)))
    count = max(2, int(np.ceil(length_m / spacing_m)) + 1)
    fraction = np.linspace(0.0, 1.0, count)
    return a_m + np.outer(fraction, b_m - a_m), fraction
