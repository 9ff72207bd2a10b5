"""Potentials and costs per metre against the formulas of docs/algorithm.md sections 5 and 7."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from planner.objectives import (
    attractive_potential,
    cost_per_metre,
    repulsive_potential,
    total_potential,
)
from planner.params import SearchParams
from planner.types import FloatArray

D_M = 200.0  # transition distance d
RHO_O_M = 80.0  # keep-off distance rho_o


def centred_difference(
    f: Callable[[FloatArray], FloatArray], x: FloatArray, h: float
) -> FloatArray:
    return np.asarray((f(x + h) - f(x - h)) / (2.0 * h), dtype=np.float64)


# -- U_att ---------------------------------------------------------------------------------


def test_attractive_potential_is_the_specs_well_and_cone() -> None:
    zeta = 0.8
    rho = np.array([0.0, 50.0, 200.0, 200.0 + 1e-9, 350.0, 1e4])
    u = rho / D_M
    expected = [zeta * 0.5 * ui**2 if ui <= 1.0 else zeta * (ui - 0.5) for ui in u]
    np.testing.assert_allclose(attractive_potential(rho, D_M, zeta), expected, rtol=1e-15)
    # two points checked by hand: half way into the well, and 1.5 d out on the cone
    assert attractive_potential(np.array([100.0]), D_M, zeta)[0] == pytest.approx(0.1)
    assert attractive_potential(np.array([300.0]), D_M, zeta)[0] == pytest.approx(0.8)


def test_attractive_potential_is_c1_at_d_and_its_gradient_matches_finite_differences() -> None:
    zeta = 0.65
    rho = np.concatenate([np.linspace(1.0, 190.0, 20), np.linspace(210.0, 900.0, 20)])
    # dU/drho = zeta * u / d in the well, zeta / d on the cone
    analytic = np.where(rho <= D_M, zeta * rho / D_M**2, zeta / D_M)
    numeric = centred_difference(lambda r: attractive_potential(r, D_M, zeta), rho, 1e-3)
    np.testing.assert_allclose(numeric, analytic, rtol=1e-6)
    # C1 at rho = d: value and slope continuous from both sides
    eps = 1e-6
    left, mid, right = attractive_potential(np.array([D_M - eps, D_M, D_M + eps]), D_M, zeta)
    assert left < mid < right
    assert (mid - left) / eps == pytest.approx(zeta / D_M, rel=1e-4)
    assert (right - mid) / eps == pytest.approx(zeta / D_M, rel=1e-4)


def test_unreached_vertices_have_infinite_attraction() -> None:
    out = attractive_potential(np.array([np.inf, 10.0]), D_M, 0.5)
    assert out[0] == np.inf
    assert np.isfinite(out[1])


# -- U_rep ---------------------------------------------------------------------------------


def test_repulsive_potential_is_the_specs_and_vanishes_beyond_rho_o() -> None:
    eta = 0.2
    rho = np.array([10.0, 40.0, 79.0, 80.0, 81.0, 500.0, np.inf])
    r = rho / RHO_O_M
    expected = np.where(r <= 1.0, 0.5 * eta * (1.0 / r - 1.0) ** 2, 0.0)
    np.testing.assert_allclose(repulsive_potential(rho, RHO_O_M, eta), expected, rtol=1e-15)
    # rho = rho_o / 2: eta / 2 * (2 - 1)^2
    assert repulsive_potential(np.array([40.0]), RHO_O_M, eta)[0] == pytest.approx(0.1)


def test_repulsive_gradient_matches_finite_differences_and_vanishes_at_rho_o() -> None:
    eta = 0.35
    rho = np.linspace(5.0, 78.0, 30)
    r = rho / RHO_O_M
    # dU/drho = -eta (1/r - 1) / (r^2 rho_o)
    analytic = -eta * (1.0 / r - 1.0) / (r**2 * RHO_O_M)
    numeric = centred_difference(lambda x: repulsive_potential(x, RHO_O_M, eta), rho, 1e-4)
    np.testing.assert_allclose(numeric, analytic, rtol=1e-5)
    assert (np.diff(repulsive_potential(rho, RHO_O_M, eta)) < 0).all()  # pushes away
    # at rho_o value and slope are 0 (C1 with the zero outside)
    h = 1e-4
    near = repulsive_potential(np.array([RHO_O_M - h]), RHO_O_M, eta)[0]
    assert near == pytest.approx(0.0, abs=1e-10)
    assert near / h == pytest.approx(0.0, abs=1e-5)


def test_repulsion_is_clamped_at_the_lines() -> None:
    eta, clamp = 0.2, 1e-3
    at_line = 0.5 * eta * (1.0 / clamp - 1.0) ** 2
    out = repulsive_potential(np.array([0.0, 1e-9, 0.5 * clamp * RHO_O_M]), RHO_O_M, eta)
    np.testing.assert_allclose(out, at_line)
    looser = repulsive_potential(np.array([0.0]), RHO_O_M, eta, clamp=0.1)
    assert looser[0] == pytest.approx(0.5 * eta * 9.0**2)


def test_total_potential_adds_the_terms_with_the_tiles_lengths() -> None:
    params = SearchParams(zeta=0.8, keep_off_m=RHO_O_M, transition_m=D_M, clamp=0.01)
    lengths = params.lengths(scale_m=40.0)
    rng = np.random.default_rng(1)
    rho_goal = rng.uniform(0.0, 1000.0, 50)
    rho = np.concatenate([[0.0], rng.uniform(0.0, 200.0, 49)])
    out = total_potential(rho_goal, rho, lengths, params)
    expected = attractive_potential(rho_goal, D_M, 0.8) + repulsive_potential(
        rho, RHO_O_M, params.repulsion, clamp=0.01
    )
    np.testing.assert_allclose(out, expected, rtol=1e-15)
    assert params.repulsion == pytest.approx(0.2)  # eta defaults to 1 - zeta
    # the clamp is the params' own: at a line, r = 0.01
    assert out[0] - attractive_potential(rho_goal[:1], D_M, 0.8)[0] == pytest.approx(
        0.5 * 0.2 * 99.0**2
    )


def test_spec_clearance_balance() -> None:
    """Spec section 5: along a line towards the goal, the force balances at r* with
    (1 - r*) / r*^3 = (zeta / eta) (rho_o / d), r* = 0.62 rho_o at zeta = 0.8 on the cone."""
    zeta, eta = 0.8, 0.2
    # On the cone, with the goal behind the obstacle: d/drho [U_att(c - rho) + U_rep(rho)] = 0
    rho = np.linspace(0.3 * RHO_O_M, 0.95 * RHO_O_M, 20001)
    force = -zeta / D_M + centred_difference(
        lambda x: repulsive_potential(x, RHO_O_M, eta), rho, 1e-5
    ) * (-1.0)
    r_star = rho[np.argmin(np.abs(force))] / RHO_O_M
    assert (1 - r_star) / r_star**3 == pytest.approx((zeta / eta) * (RHO_O_M / D_M), rel=1e-3)
    # d = 2.5 rho_o (the default ratio) gives the spec's 0.62
    r = np.linspace(0.3, 0.95, 20001)
    r_default = r[np.argmin(np.abs((1 - r) / r**3 - (zeta / eta) / 2.5))]
    assert r_default == pytest.approx(0.62, abs=0.01)


# -- cost per metre ------------------------------------------------------------------------


def test_cost_per_metre_is_the_bounded_repulsion_shape() -> None:
    weight = 4.0
    rho = np.array([0.0, 20.0, 40.0, 60.0, 80.0, 120.0, np.inf])
    r = np.minimum(rho / RHO_O_M, 1.0)
    out = cost_per_metre(rho, RHO_O_M, weight)
    np.testing.assert_allclose(out, 1.0 + weight * (1.0 - r) ** 2, rtol=1e-15)
    assert out[0] == pytest.approx(1.0 + weight)  # bounded at the line: crossing is possible
    assert (out[4:] == 1.0).all()  # nothing beyond rho_o
    assert out.dtype == np.float64
    assert out.shape == rho.shape


def test_cost_per_metre_is_at_least_one_and_falls_off_smoothly() -> None:
    rho = np.linspace(0.0, 2.0 * RHO_O_M, 401)
    out = cost_per_metre(rho, RHO_O_M, 3.0)
    assert (out >= 1.0).all()
    assert (np.diff(out) <= 0).all()
    # zero slope at rho_o, as U_rep
    slope = centred_difference(lambda x: cost_per_metre(x, RHO_O_M, 3.0), np.array([80.0]), 1e-4)
    assert slope[0] == pytest.approx(0.0, abs=1e-4)


def test_cost_terms_crossing_factor_height_and_preference() -> None:
    rho = np.array([0.0, 40.0, 200.0, 40.0])
    preferred = np.array([0.0, 40.0, 80.0, 1e5])
    factor = np.array([2.0, 3.0, 4.0, 1.0])
    height = np.array([0.25, 0.0, 0.5, 0.1])
    out = cost_per_metre(
        rho,
        RHO_O_M,
        4.0,
        preferred_m=preferred,
        preference=0.5,
        crossing_factor=factor,
        height_cost=height,
    )
    r = np.minimum(rho / RHO_O_M, 1.0)
    expected = 1.0 + 4.0 * (1 - r) ** 2 * factor + height + 0.5 * np.minimum(preferred / 80.0, 1.0)
    np.testing.assert_allclose(out, expected, rtol=1e-15)
    # the crossing factor scales only the penalty: beyond rho_o it changes nothing
    assert out[2] == pytest.approx(1.0 + 0.5 + 0.5)
    # zero preference ignores the preferred distances
    plain = cost_per_metre(rho, RHO_O_M, 4.0, preferred_m=preferred, preference=0.0)
    np.testing.assert_allclose(plain, cost_per_metre(rho, RHO_O_M, 4.0))
