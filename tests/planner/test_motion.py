"""The ground vehicle's speed and energy model (planner.motion) and objective time.

Oracles: Tobler's curve at known grades, the time of a straight drive at a known speed,
the work of rolling resistance and of lifting the vehicle; and on a hill between the
endpoints, objective time drives round it while objective length goes over.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.errors import InvalidInputError
from planner.motion import G0_M_S2, GroundMotion
from planner.params import ExposureParams, SearchParams
from planner.pipeline import plan_path
from planner.pipeline_types import INDEPENDENT_FIGURES, Method, Objective, PlanRequest
from planner.tactics import Tactic
from tests.planner.planning_terrains import HILL_GOAL, HILL_START, hill_model

ROVER = GroundMotion(top_speed_m_s=2.0)


def test_tobler_curve_at_known_grades() -> None:
    grades = np.array([0.0, -0.05, -0.1, 0.2, -0.25, 1.0])
    expected = 2.0 * np.array(
        [1.0, 1.0, 1.0, math.exp(-3.5 * 0.2), math.exp(-3.5 * 0.15), math.exp(-3.5 * 1.0)]
    )
    np.testing.assert_allclose(ROVER.speed_m_s(grades), expected, rtol=1e-12)
    # the cap: gentle descents run at the top speed, no faster
    assert ROVER.speed_m_s(np.linspace(-0.1, 0.0, 11)).max() == pytest.approx(2.0)


def test_time_of_straight_drives() -> None:
    flat = np.array([[0.0, 0.0, 5.0], [60.0, 80.0, 5.0]])  # 100 m at 2 m/s
    assert ROVER.time_s(flat) == pytest.approx(50.0)
    climb = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 20.0]])  # grade 0.2, surface 102 m
    v = 2.0 * math.exp(-3.5 * 0.2)
    assert ROVER.time_s(climb) == pytest.approx(math.hypot(100, 20) / v)
    # the same stretch cut into pieces takes the same time
    pieces = np.column_stack([np.linspace(0, 100, 11), np.zeros(11), np.linspace(0, 20, 11)])
    assert ROVER.time_s(pieces) == pytest.approx(ROVER.time_s(climb))
    assert ROVER.time_s(flat[:1]) == 0.0
    np.testing.assert_allclose(ROVER.speeds_m_s(pieces), v)


def test_ground_speed_drives_the_run_in_the_models_time() -> None:
    climb = np.array([[0.0, 0.0, 0.0], [30.0, 40.0, 10.0], [90.0, 40.0, 10.0]])
    ground = ROVER.ground_speeds_m_s(climb)
    run = np.hypot(*np.diff(climb[:, :2], axis=0).T)
    assert np.sum(run / ground) == pytest.approx(ROVER.time_s(climb))
    assert ground[1] == pytest.approx(2.0)  # flat: horizontal is the whole speed
    assert ground[0] < ROVER.speeds_m_s(climb)[0]  # a climb: less than along the slope


def test_energy_is_rolling_resistance_plus_lift() -> None:
    m, crr, eta = 50.0, 0.05, 0.7
    flat = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0]])
    assert ROVER.energy_j(flat) == pytest.approx(m * G0_M_S2 * crr * 100 / eta)
    up = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 10.0]])
    assert ROVER.energy_j(up) == pytest.approx(m * G0_M_S2 * (crr * 100 + 10) / eta)
    # a descent steeper than the rolling resistance brakes: nothing drawn, unless recovered
    down = np.array([[0.0, 0.0, 20.0], [100.0, 0.0, 0.0]])
    assert ROVER.energy_j(down) == 0.0
    regen = GroundMotion(top_speed_m_s=2.0, regeneration=0.5)
    assert regen.energy_j(down) == pytest.approx(-0.5 * m * G0_M_S2 * (20 - crr * 100))


@pytest.mark.parametrize(
    ("field", "value"),
    [("top_speed_m_s", 0.0), ("efficiency", 0.0), ("efficiency", 1.5), ("regeneration", 1.0),
     ("rolling_resistance", -0.1), ("mass_kg", float("nan")), ("fastest_grade", 0.1)],
)  # fmt: skip
def test_out_of_range_models_are_refused(field: str, value: float) -> None:
    with pytest.raises(InvalidInputError, match=field):
        GroundMotion(**{"top_speed_m_s": 2.0, field: value})


def test_objective_time_needs_a_model_and_a_planner_that_weighs_it() -> None:
    with pytest.raises(InvalidInputError, match="speed model"):
        PlanRequest(start_xy_m=(0, 0), goal_xy_m=(1, 1), objective=Objective.TIME)
    with pytest.raises(InvalidInputError, match="travel time"):
        PlanRequest(
            start_xy_m=(0, 0), goal_xy_m=(1, 1), objective="time", motion=ROVER,
            method=Method.POTENTIAL,
        )  # fmt: skip
    assert {"travel_time_s", "energy_wh"} <= set(INDEPENDENT_FIGURES)


def test_objective_time_drives_round_the_hill_that_length_goes_over() -> None:
    model = hill_model()
    # no tactical term (no line penalty, no pull, no visibility): the objective alone
    neutral = SearchParams(max_slope_deg=90.0, feature_weight=0, preference=0, pass_weight=0)
    plans = {
        objective: plan_path(
            model,
            PlanRequest(
                start_xy_m=HILL_START,
                goal_xy_m=HILL_GOAL,
                tactic=Tactic.COVERT,
                method=Method.GLOBAL,
                params=neutral,
                exposure=ExposureParams(visibility_weight=0),
                motion=ROVER,
                objective=objective,
            ),
        )
        for objective in Objective
    }
    by_length, by_time = plans[Objective.LENGTH], plans[Objective.TIME]
    for plan in plans.values():  # every report times its route and the baselines
        assert plan.report.travel_time_s is not None and plan.report.energy_wh is not None
        assert all(b.travel_time_s is not None for b in plan.baselines.values())
        # never slower than the hill's steepest grade (under 0.3) allows
        assert plan.report.travel_time_s <= plan.report.length_m / (2.0 * math.exp(-3.5 * 0.3))
    # length goes over the top; time goes round it (measured: 1011 m in 706 s over the
    # 60 m top, 1107 m in 592 s round its foot at 21 m) and draws less energy
    assert by_length.xyz_m[:, 2].max() > 55.0
    assert by_time.xyz_m[:, 2].max() < 30.0
    assert by_time.report.length_m > 1.05 * by_length.report.length_m
    assert by_time.report.travel_time_s < 0.9 * by_length.report.travel_time_s
    assert by_time.report.energy_wh < by_length.report.energy_wh
    # the yardstick of objective time, and only there
    fastest = by_time.baselines["fastest_within_limits"]
    assert "fastest_within_limits" not in by_length.baselines
    assert fastest.travel_time_s <= by_time.report.travel_time_s * 1.02
    assert fastest.travel_time_s < by_length.baselines["shortest"].travel_time_s


def test_without_a_model_there_is_no_estimate() -> None:
    model = hill_model()
    plan = plan_path(
        model, PlanRequest(start_xy_m=HILL_START, goal_xy_m=HILL_GOAL, method=Method.GLOBAL)
    )
    assert plan.report.travel_time_s is None and plan.report.energy_wh is None
    assert plan.report.as_dict()["travel_time_s"] is None


def _grid_graph(z: np.ndarray, spacing_m: float):
    from planner.mesh import build_mesh
    from planner.params import MeshParams
    from planner.search import GraphMatrix, surface_graph
    from planner.types import Terrain

    mesh = build_mesh(Terrain.from_grid(z, spacing_m), MeshParams(smooth_m=0))
    graph = surface_graph(mesh)
    return mesh, graph, GraphMatrix.of(graph, mesh.n_vertices)


def test_each_directed_entry_is_timed_at_its_own_grade() -> None:
    from planner.search import entry_pace

    # a plane rising 10 % eastwards: east is uphill, west downhill (at the top speed)
    x = np.arange(12) * 10.0
    mesh, graph, matrix = _grid_graph(np.tile(0.1 * x, (9, 1)), 10.0)
    pace = entry_pace(mesh, graph, matrix, ROVER)
    rows = np.repeat(np.arange(mesh.n_vertices), np.diff(matrix.indptr))
    cols = matrix.indices
    step = mesh.vertices[cols] - mesh.vertices[rows]
    rise = mesh.raw_z_m[cols] - mesh.raw_z_m[rows]
    expected = ROVER.pace(np.hypot(step[:, 0], step[:, 1]), rise)
    np.testing.assert_allclose(pace, expected, rtol=1e-6)
    east = step[:, 0] > 0
    assert pace[east].min() > 1.0 and np.allclose(pace[step[:, 0] < 0], 1.0)
    assert pace[east & (step[:, 1] == 0)] == pytest.approx(math.exp(3.5 * 0.1))


def test_a_chord_over_a_bump_between_level_ends_is_not_flat() -> None:
    from planner.search import entry_pace

    z = np.zeros((9, 9))
    z[:, 4] = 4.0  # a 4 m wall one cell wide: chords hopping over it have level ends
    mesh, graph, matrix = _grid_graph(z, 10.0)
    pace = entry_pace(mesh, graph, matrix, ROVER)
    rows = np.repeat(np.arange(mesh.n_vertices), np.diff(matrix.indptr))
    xr, xc = mesh.vertices[rows, 0], mesh.vertices[matrix.indices, 0]
    hop = ((xr == 30.0) & (xc == 50.0)) | ((xr == 50.0) & (xc == 30.0))  # knight moves over it
    assert hop.any()
    # level ends, but halves of 0.4 grade over 5 m of run: slower than flat both ways
    assert pace[hop].min() > 1.5
