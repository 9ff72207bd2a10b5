"""Passes cut into the avoided lines, and the helpers of the navigation descent."""

from __future__ import annotations

import numpy as np
import pytest

from planner.navigation import endpoint_openings, fill_unreached, goal_fade, open_passes


def _line(n: int = 201, step_m: float = 10.0) -> np.ndarray:
    x = np.arange(n) * step_m
    return np.column_stack([x, np.zeros(n), np.zeros(n)])


def test_a_dip_in_the_ridge_height_becomes_an_opening_of_the_asked_width() -> None:
    line = _line()  # 0 to 2,000 m
    x = line[:, 0]
    height = 60.0 - 30.0 * np.exp(-0.5 * ((x - 1200.0) / 100.0) ** 2)  # a 30 m dip at 1,200 m
    pieces, passes = open_passes([line], [height], half_gap_m=150.0)
    assert passes == 1 and len(pieces) == 2
    assert pieces[0][-1, 0] == pytest.approx(1040.0) and pieces[1][0, 0] == pytest.approx(1360.0)


def test_no_pass_where_the_dip_is_shallower_than_the_drop() -> None:
    line = _line()
    x = line[:, 0]
    wobble = 60.0 - 4.0 * np.cos(x / 80.0)  # dips of 8 m: noise on the crest, no pass
    pieces, passes = open_passes([line], [wobble], half_gap_m=150.0, drop_m=10.0)
    assert passes == 0 and len(pieces) == 1 and pieces[0] is line
    monotone = np.linspace(80.0, 20.0, len(line))  # a ridge falling to its end: no saddle
    assert open_passes([line], [monotone], half_gap_m=150.0)[1] == 0


def test_passes_of_many_lines_are_those_of_each_line_alone() -> None:
    # One peak search runs over all the lines end to end; its passes and pieces must be
    # those of searching each line by itself (scipy's find_peaks and the cut per line).
    from scipy.signal import find_peaks

    rng = np.random.default_rng(12)
    lines, heights = [], []
    for _ in range(300):
        n = int(rng.integers(1, 120))
        xy = np.cumsum(rng.uniform(5.0, 15.0, (n, 2)), axis=0)
        lines.append(np.column_stack([xy, np.zeros(n)]))
        unknown = rng.choice([0.0, np.nan], n, p=[0.95, 0.05])
        heights.append(np.cumsum(rng.normal(0.0, 6.0, n)) + unknown)
    half_gap_m, drop_m = 40.0, 10.0
    pieces, passes = open_passes(lines, heights, half_gap_m=half_gap_m, drop_m=drop_m)
    expected, expected_passes = [], 0
    for line, h in zip(lines, heights, strict=True):
        depth = -np.nan_to_num(h)
        dips = find_peaks(depth, prominence=drop_m)[0] if len(line) >= 3 else np.zeros(0, int)
        if not dips.size:
            expected.append(line)
            continue
        expected_passes += dips.size
        along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
        kept = np.flatnonzero(~(np.abs(along[:, None] - along[dips]) <= half_gap_m).any(axis=1))
        if kept.size:
            expected += [line[run] for run in np.split(kept, np.flatnonzero(np.diff(kept) > 1) + 1)]
    assert passes == expected_passes > 50
    assert len(pieces) == len(expected)
    for got, want in zip(pieces, expected, strict=True):
        np.testing.assert_array_equal(got, want)
    with pytest.raises(ValueError, match="relief profiles"):
        open_passes(lines, heights[:-1], half_gap_m=half_gap_m)
    with pytest.raises(ValueError, match="one relief value per point"):
        open_passes(lines[:2], [heights[0], heights[1][:-1]], half_gap_m=half_gap_m)


def test_fill_unreached_rises_from_the_nearest_reached_vertex() -> None:
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0]])
    distance = np.array([5.0, np.inf, np.inf, 2.0])
    out = fill_unreached(xy, distance)
    np.testing.assert_allclose(out, [5.0, 15.0, 12.0, 2.0])


def test_goal_fade_and_endpoint_openings() -> None:
    np.testing.assert_allclose(goal_fade(np.array([0.0, 50.0, 100.0, 400.0]), 100.0),
                               [0.0, 0.25, 1.0, 1.0])  # fmt: skip
    xy = np.column_stack([np.arange(0.0, 100.0, 10.0), np.zeros(10)])
    obstacle = np.abs(xy[:, 0] - 50.0)  # a line at x = 50
    core = np.full(len(xy), 5.0)
    opened = endpoint_openings(xy, obstacle, [((40.0, 0.0), 10.0)], radius_m=35.0, core_m=core)
    # within 35 m of the endpoint, those at least 9 m from the line (either side of it)
    np.testing.assert_array_equal(np.flatnonzero(opened), [1, 2, 3, 4, 6, 7])
    on_line = endpoint_openings(xy, obstacle, [((50.0, 0.0), 0.0)], radius_m=35.0, core_m=core)
    assert not on_line[5]  # an endpoint on the line never opens the line's core
