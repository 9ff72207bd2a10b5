"""Potential fields and path costs of a tactic (``spec/algorithm.md`` sections 5 and 7).

Both planners read the same two distance fields: ``rho_goal`` (geodesic distance to the
goal) and ``rho`` (geodesic distance to the obstacle lines: ridges for a covert path,
valleys for a surveillance path). Each potential is made dimensionless by its own
length, ``u = rho_goal / d`` and ``r = rho / rho_o`` (spec section 5: read literally in
``rho_e`` units, the paper's formula balances 0.29 ``rho_e`` from a line, below the mesh
resolution).
"""

from __future__ import annotations

import numpy as np

from planner.params import SearchParams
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
    rho_goal_m: FloatArray, rho_m: FloatArray, rho_e_m: float, params: SearchParams
) -> FloatArray:
    """Return ``U = U_att + U_rep`` per vertex, dimensionless, with the paper's lengths in ``rho_e``."""
    d_m = params.transition_rho_e * rho_e_m
    rho_o_m = params.influence_rho_e * rho_e_m
    return attractive_potential(rho_goal_m, d_m, params.zeta) + repulsive_potential(
        rho_m, rho_o_m, params.repulsion, clamp=params.clamp
    )


def cost_per_metre(rho_m: FloatArray, rho_o_m: float, weight: float) -> FloatArray:
    """Return the global planner's cost per metre of travel, >= 1, per vertex.

    ``1 + weight * (1 - r)^2`` for ``r = rho / rho_o < 1``, 1 beyond: the shape of
    ``U_rep`` near ``rho_o`` (both vanish there with zero slope) but bounded at the
    line, so crossing a line is expensive rather than impossible. The least-cost path
    then crosses an obstacle line only where going round costs more: through a gap,
    or where the line blocks the way.
    """
    r = np.minimum(rho_m / rho_o_m, 1.0)
    return 1.0 + weight * (1.0 - r) ** 2
