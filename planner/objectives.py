"""Potential fields and path costs of a tactic (``docs/algorithm.md`` sections 5 and 7).

Both planners read the same two distance fields: ``rho_goal`` (geodesic distance to the
goal) and ``rho`` (geodesic distance to the obstacle lines: ridges for a covert path,
valleys for a surveillance path). Each potential is made dimensionless by its own
length, ``u = rho_goal / d`` and ``r = rho / rho_o`` (spec section 5: read literally in
``rho_e`` units, the paper's formula balances 0.29 ``rho_e`` from a line, below the mesh
resolution).
"""

from __future__ import annotations

import numpy as np

from planner.params import Lengths, SearchParams
from planner.types import FloatArray


def attractive_potential(rho_goal_m: FloatArray, d_m: float, zeta: float) -> FloatArray:
    """Return ``U_att``: a parabolic well within `d_m` of the goal, conic beyond (C1).

    Parameters
    ----------
    rho_goal_m : ndarray of shape (V,), float64
        Geodesic distance to the goal, metres (``inf`` where unreached).
    d_m : float
        Transition distance ``d``, metres.
    zeta : float
        Weight.

    Returns
    -------
    ndarray of shape (V,), float64
        ``zeta * u^2 / 2`` for ``u = rho_goal / d <= 1``, ``zeta * (u - 1/2)`` beyond.
    """
    u = rho_goal_m / d_m
    return zeta * np.where(u <= 1.0, 0.5 * u * u, u - 0.5)


def repulsive_potential(
    rho_m: FloatArray, rho_o_m: float, eta: float, *, clamp: float = 1e-3
) -> FloatArray:
    """Return ``U_rep = eta/2 (1/r - 1)^2`` within `rho_o_m` of the obstacle lines, else 0.

    ``r = rho / rho_o`` is clamped to at least `clamp` (solver distances are 0 on a line).
    """
    r = np.maximum(rho_m / rho_o_m, clamp)
    return np.where(r <= 1.0, 0.5 * eta * (1.0 / r - 1.0) ** 2, 0.0)


def total_potential(
    rho_goal_m: FloatArray, rho_m: FloatArray, lengths: Lengths, params: SearchParams
) -> FloatArray:
    """Return ``U = U_att + U_rep`` per vertex, dimensionless.

    ``d`` and ``rho_o`` are `lengths` in metres (the tile's feature scale, not the mesh).
    """
    return attractive_potential(
        rho_goal_m, lengths.transition_m, params.zeta
    ) + repulsive_potential(rho_m, lengths.keep_off_m, params.repulsion, clamp=params.clamp)


def cost_per_metre(
    rho_m: FloatArray,
    rho_o_m: float,
    weight: float,
    *,
    preferred_m: FloatArray | None = None,
    preference: float = 0.0,
    crossing_factor: FloatArray | None = None,
    height_cost: FloatArray | None = None,
) -> FloatArray:
    """Return the global planner's cost per metre of travel, >= 1, per vertex.

    ``1 + weight * (1 - r)^2`` for ``r = rho / rho_o < 1``: the shape of ``U_rep`` near
    ``rho_o`` (both vanish there with zero slope) but bounded at the line, so crossing
    an obstacle line is expensive rather than impossible; the least-cost path crosses
    one only where going round costs more (through a gap, or where it blocks the way).
    Plus ``preference * min(rho_pref / rho_o, 1)``: being away from the lines the
    tactic seeks (valleys for covert, ridges for surveillance) costs up to
    ``preference`` more per metre, so the path keeps to them where it can, not only
    away from the others.

    Parameters
    ----------
    rho_m : ndarray of shape (V,), float64
        Geodesic distance to the obstacle lines, metres.
    rho_o_m : float
        Reach of both terms, metres.
    weight : float
        Extra cost per metre at an obstacle line.
    preferred_m : ndarray of shape (V,), float64, optional
        Geodesic distance to the sought lines, metres.
    preference : float
        Extra cost per metre at ``rho_o`` or more from the sought lines.
    crossing_factor : ndarray of shape (V,), float64, optional
        Multiplies the obstacle penalty per vertex (>= 1): where the avoided line stands
        higher, crossing it costs more, so routes cross at passes.
    height_cost : ndarray of shape (V,), float64, optional
        Added per metre (>= 0): the same relief where no line was kept (the border
        band, a ridge too weak to count), so a route cannot cross a ridge for free just
        past the end of its line.
    """
    r = np.minimum(rho_m / rho_o_m, 1.0)
    penalty = weight * (1.0 - r) ** 2
    if crossing_factor is not None:
        penalty = penalty * crossing_factor
    cost = 1.0 + penalty
    if height_cost is not None:
        cost = cost + height_cost
    if preferred_m is not None and preference > 0:
        cost = cost + preference * np.minimum(preferred_m / rho_o_m, 1.0)
    return np.asarray(cost, dtype=np.float64)
