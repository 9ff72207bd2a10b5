"""Turns a fixed-wing aircraft can fly: corner deflections, fillets, the tightest radius.

An aircraft turning at radius ``R`` from one straight leg onto the next, deflected by
``delta``, starts its turn ``R tan(delta / 2)`` before the corner and ends it as far
after (the tangent points of the circle fitted into the corner). A polyline is flyable at
``R`` when on every leg the turns at both of its ends fit: ``R (tan(d_a / 2) +
tan(d_b / 2)) <= L`` for a leg of length ``L`` between corners deflected by ``d_a``,
``d_b``. :func:`largest_turn_radius_m` is the largest ``R`` for which that holds;
:func:`fillet_corners` replaces each sharp corner by the polygon circumscribed about its
arc (each of its ``n`` vertices deflected by ``delta / n``, on the arc's tangents), which
is flyable at exactly ``R`` and which the aircraft follows within ``R (sec(delta / 2n) -
1)`` of the arc.

All coordinates are local east/north metres.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from mavlink.errors import InvalidWaypointError

FloatArray = NDArray[np.float64]

STANDARD_GRAVITY_M_S2 = 9.80665

ON_LEG_M = 0.05
"""A vertex this close to the line through its neighbours is a point on a straight leg,
metres: well above the centimetre round-off of degE7 positions and ArduPilot's store."""


class TurnRadiusError(InvalidWaypointError):
    """The route has a corner the aircraft cannot turn within the legs around it."""

    code = "turn_too_sharp"


def turn_radius_m(speed_m_s: float, bank_deg: float) -> float:
    """Radius of a level coordinated turn, metres: ``v^2 / (g tan(bank))`` (no wind)."""
    return speed_m_s**2 / (STANDARD_GRAVITY_M_S2 * math.tan(math.radians(bank_deg)))


def deflections_rad(xy_m: FloatArray) -> FloatArray:
    """Signed heading change at each vertex, radians in (-pi, pi] (left positive).

    Parameters
    ----------
    xy_m : ndarray of shape (W, 2), float64
        The polyline's vertices.

    Returns
    -------
    ndarray of shape (W,), float64
        0 at both ends and at vertices joining a leg of no length.
    """
    xy = np.asarray(xy_m, dtype=np.float64)
    out = np.zeros(len(xy))
    if len(xy) < 3:
        return out
    d_in = xy[1:-1] - xy[:-2]
    d_out = xy[2:] - xy[1:-1]
    cross = d_in[:, 0] * d_out[:, 1] - d_in[:, 1] * d_out[:, 0]
    dot = np.einsum("ij,ij->i", d_in, d_out)
    out[1:-1] = np.arctan2(cross, dot)
    return out


def largest_turn_radius_m(xy_m: FloatArray) -> float:
    """Largest turn radius at which every corner of the polyline can be flown, metres.

    ``inf`` for a straight polyline. A corner of 180 degrees (a reversal) gives 0.
    Vertices within ``ON_LEG_M`` of the line through their neighbours (points added on
    a leg to keep the clearance, as rounded when written) are left out first, so a turn
    may span them.
    """
    xy = _without_points_on_legs(np.asarray(xy_m, dtype=np.float64))
    if len(xy) < 3:
        return math.inf
    half = np.tan(np.minimum(np.abs(deflections_rad(xy)), math.pi * (1 - 1e-12)) / 2)
    need = half[:-1] + half[1:]  # per leg, per metre of radius
    length = np.hypot(*(xy[1:] - xy[:-1]).T)
    with np.errstate(divide="ignore"):
        radius = np.where(need > 0, length / np.where(need > 0, need, 1.0), np.inf)
    return float(np.min(radius))


def _without_points_on_legs(xy: FloatArray) -> FloatArray:
    """Drop the vertices that lie on the leg between their neighbours (within ``ON_LEG_M``).

    In rounds, never two neighbours in one round: a dropped point's neighbours are tested
    again against their new neighbours, so a finely sampled arc keeps the vertices that
    make its curve instead of vanishing point by point.
    """
    while len(xy) >= 3:
        chord = xy[2:] - xy[:-2]
        rel = xy[1:-1] - xy[:-2]
        chord2 = np.einsum("ij,ij->i", chord, chord)
        offset = np.abs(chord[:, 0] * rel[:, 1] - chord[:, 1] * rel[:, 0]) / np.sqrt(
            np.maximum(chord2, 1e-24)
        )
        along = np.einsum("ij,ij->i", rel, chord)
        # strictly between the neighbours (a reversal's tip is not), and near their line
        idx = np.flatnonzero((offset < ON_LEG_M) & (along > 0) & (along < chord2))
        if not idx.size:
            break
        run = np.cumsum(np.concatenate([[1], np.diff(idx) > 1]))  # runs of neighbours
        first = np.concatenate([[0], np.flatnonzero(np.diff(run)) + 1])
        position = np.arange(len(idx)) - np.repeat(first, np.diff(np.append(first, len(idx))))
        drop = idx[position % 2 == 0] + 1  # every other one of each run, as vertex indices
        keep = np.ones(len(xy), dtype=bool)
        keep[drop] = False
        xy = xy[keep]
    return xy


def fillet_corners(
    xy_m: FloatArray, radius_m: float, tolerance_m: float, *, max_step_deg: float = 45.0
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Replace the polyline's corners by polygons flyable at `radius_m`.

    Parameters
    ----------
    xy_m : ndarray of shape (W, 2), float64
        The route's waypoints.
    radius_m : float
        The aircraft's turn radius, metres (> 0).
    tolerance_m : float
        Corners whose arc cuts inside them by at most this (``R (sec(delta / 2) - 1)``)
        are kept as they are: the aircraft's own turn stays this close. Also the most the
        fillet polygon may stand off its arc.
    max_step_deg : float
        Largest deflection at one fillet vertex, degrees.

    Returns
    -------
    xy : ndarray of shape (N, 2), float64
        The new vertices, in order.
    source : ndarray of shape (N,), float64
        Where each lies as a fractional vertex index of `xy_m` (``k - f`` on the leg
        into corner ``k``, ``k + f`` on the leg out of it), for interpolating along.
    kept : ndarray of shape (N,), bool
        True where the vertex is one of `xy_m`'s own (the ends and corners kept); a
        fillet vertex can have a whole-number `source` (the middle one of an odd count
        on a corner with equal legs) and is still not the corner.

    Raises
    ------
    TurnRadiusError
        A leg too short for the turns at its two ends (names where and by how much).
    """
    xy = np.asarray(xy_m, dtype=np.float64)
    if not radius_m > 0 or len(xy) < 3:
        return xy.copy(), np.arange(len(xy), dtype=np.float64), np.ones(len(xy), dtype=bool)
    delta = deflections_rad(xy)
    size = np.abs(delta)
    cut_m = radius_m * (1 / np.cos(np.minimum(size, math.pi * 0.999) / 2) - 1)
    smooth = (size > 1e-9) & (cut_m > tolerance_m)
    # vertices per filleted corner: each deflected by at most the step, and standing off
    # the arc by at most the tolerance
    step = min(
        math.radians(max_step_deg), 2 * math.acos(1 / (1 + max(tolerance_m, 1e-3) / radius_m))
    )
    count = np.where(smooth, np.ceil(size / step), 1).astype(np.int64)
    # the turn each vertex flies: a kept corner its whole deflection, a fillet vertex a step
    tangent = radius_m * np.tan(np.minimum(size, math.pi * (1 - 1e-12)) / (2 * count))
    whole = radius_m * np.tan(np.minimum(size, math.pi * (1 - 1e-12)) / 2)
    reach = np.where(smooth, whole, tangent)  # how far before and after the corner it turns
    length = np.hypot(*(xy[1:] - xy[:-1]).T)
    short = np.flatnonzero(reach[:-1] + reach[1:] > length * (1 + 1e-9))
    if short.size:
        k = int(short[0])
        raise TurnRadiusError(
            f"the leg from waypoint {k} to {k + 1} is {length[k]:.0f} m long, but turning "
            f"at {radius_m:.0f} m radius at its ends needs {reach[k] + reach[k + 1]:.0f} m "
            f"({short.size} such leg{'s' if short.size > 1 else ''}): lower the turn radius "
            "(bank more, fly slower) or simplify the route more (raise tolerance_m)"
        )
    points: list[FloatArray] = [xy[:1]]
    source: list[FloatArray] = [np.zeros(1)]
    kept: list[NDArray[np.bool_]] = [np.ones(1, dtype=bool)]
    for k in range(1, len(xy) - 1):
        if not smooth[k]:
            points.append(xy[k : k + 1])
            source.append(np.array([float(k)]))
            kept.append(np.ones(1, dtype=bool))
            continue
        n = int(count[k])
        u_in = (xy[k] - xy[k - 1]) / length[k - 1]
        side = 1.0 if delta[k] > 0 else -1.0
        normal = side * np.array([-u_in[1], u_in[0]])  # towards the turn's centre
        start = xy[k] - u_in * reach[k]  # tangent point on the leg in
        centre = start + normal * radius_m
        step_k = delta[k] / n
        # circumscribed polygon: vertices at the arc's mid-step angles, R / cos(step / 2) out
        heading0 = math.atan2(-normal[1], -normal[0])  # from the centre to the start
        angles = heading0 + step_k * (np.arange(n) + 0.5)
        r_out = radius_m / math.cos(step_k / 2)
        fillet = centre + r_out * np.column_stack([np.cos(angles), np.sin(angles)])
        points.append(fillet)
        # fractional positions: the first vertex on the leg in, the last on the leg out
        before = float(np.hypot(*(xy[k] - fillet[0]))) / length[k - 1]
        after = float(np.hypot(*(fillet[-1] - xy[k]))) / length[k]
        source.append(np.linspace(k - before, k + after, n))
        kept.append(np.zeros(n, dtype=bool))
    points.append(xy[-1:])
    source.append(np.array([float(len(xy) - 1)]))
    kept.append(np.ones(1, dtype=bool))
    return np.concatenate(points), np.concatenate(source), np.concatenate(kept)
