"""Benchmark: what objective time costs and buys on the demo DEM (issue 16, item 3).

Warm plans (tile prepared once) for a rover between the demo's endpoints and ten seeded
random pairs, objective length against objective time: plan seconds, route length,
modelled driving time and energy, and the speed changes of the ArduRover mission.

Run with ``make bench`` or ``pytest tests/benchmarks/bench_motion.py -m bench -s``.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from planner import PlanRequest, SearchParams, plan_path, prepare_terrain
from planner.errors import NoPathError
from planner.pipeline_types import Objective
from service.cli.files import DemoDEM, load_terrain
from service.route_missions import route_missions
from service.vehicles import ground_motion

pytestmark = [pytest.mark.bench, pytest.mark.timeout(1800)]


def test_objective_time_against_length_on_the_demo() -> None:
    from mavlink import MissionOptions, get_profile

    terrain = load_terrain("demo")
    model = prepare_terrain(terrain)
    assert terrain.georef is not None
    frame = terrain.georef.frame
    ends = [frame.from_lonlat([p[0]], [p[1]]) for p in (DemoDEM.start_lonlat, DemoDEM.goal_lonlat)]
    pairs = [((float(ends[0][0][0]), float(ends[0][1][0])),
              (float(ends[1][0][0]), float(ends[1][1][0])))]  # fmt: skip
    rng = np.random.default_rng(16)
    xy = model.mesh.vertices[:, :2]
    lo, hi = np.percentile(xy, 10, axis=0), np.percentile(xy, 90, axis=0)
    while len(pairs) < 11:
        a, b = rng.uniform(lo, hi), rng.uniform(lo, hi)
        if np.hypot(*(b - a)) > 0.4 * np.hypot(*(hi - lo)):
            pairs.append((tuple(a), tuple(b)))
    rover = get_profile("ardupilot-rover")
    motion = ground_motion(rover)
    options = MissionOptions(vertical_datum=terrain.georef.vertical_datum)
    rows: dict[Objective, list[tuple[float, float, float, float, int]]] = {o: [] for o in Objective}
    for start, goal in pairs:
        pair = {}
        for objective in Objective:
            request = PlanRequest(start_xy_m=start, goal_xy_m=goal, motion=motion,
                                  objective=objective, params=SearchParams())  # fmt: skip
            t0 = time.perf_counter()
            try:
                path = plan_path(model, request)
            except NoPathError:
                break  # walled in: the pair is left out for both objectives
            seconds = time.perf_counter() - t0
            changes = sum(m.speed_changes for m in route_missions(path, model, rover, options))
            r = path.report
            assert r.travel_time_s is not None and r.energy_wh is not None
            pair[objective] = (seconds, r.length_m, r.travel_time_s, r.energy_wh, changes)
            if objective is Objective.TIME:  # the yardstick: no route drives faster
                fastest = path.baselines["fastest_within_limits"].travel_time_s
                assert fastest is not None and fastest <= r.travel_time_s * 1.02
        if len(pair) == len(Objective):
            for objective, row in pair.items():
                rows[objective].append(row)
    n = min(len(v) for v in rows.values())
    print(f"\n{n} pairs on {model.mesh.n_vertices:,} vertices (demo pair first), ArduRover model")
    print(f"{'objective':10s} {'plan s':>7s} {'km':>6s} {'h':>6s} {'Wh':>6s} {'changes':>8s}")
    for objective, values in rows.items():
        a = np.array(values[:n])
        print(f"{objective.value:10s} {np.median(a[:, 0]):7.2f} {a[:, 1].mean() / 1000:6.2f} "
              f"{a[:, 2].mean() / 3600:6.2f} {a[:, 3].mean():6.0f} {a[:, 4].mean():8.1f}"
              "  (median plan seconds; means of the rest)")  # fmt: skip
    length, timed = np.array(rows[Objective.LENGTH][:n]), np.array(rows[Objective.TIME][:n])
    saved = 1 - timed[:, 2] / length[:, 2]
    print(
        f"objective time saves {100 * np.median(saved):.1f} % of the driving time (median; "
        f"range {100 * saved.min():.1f} to {100 * saved.max():.1f} %), "
        f"energy {100 * np.median(1 - timed[:, 3] / length[:, 3]):.1f} %"
    )
    # Not asserted: a route by time may drive slower than the one by length, where the
    # tactic's cost (line penalties, visibility) it trades against is lower on the way.
    print(f"slower by time on {int((saved < 0).sum())} of {n} pairs")
