"""planner.compare: arc-length resampling and path deviation, against analytic answers."""

from __future__ import annotations

import numpy as np
import pytest

from planner.compare import MAX_SAMPLES, path_deviation, resample_polyline
from planner.errors import InvalidInputError


def test_resampling_is_at_equal_arc_length_with_both_ends() -> None:
    line = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])  # 7 m long, one corner
    samples = resample_polyline(line, 1.0)
    assert len(samples) == 8
    np.testing.assert_allclose(samples[0], [0, 0])
    np.testing.assert_allclose(samples[-1], [3, 4])
    np.testing.assert_allclose(np.hypot(*np.diff(samples, axis=0).T), 1.0)


def test_parallel_paths_are_their_offset_apart() -> None:
    a = np.array([[0.0, 0.0], [500.0, 0.0]])
    d = path_deviation(a, a + np.array([0.0, 25.0]))
    assert d.max_m == pytest.approx(25.0)
    assert d.mean_m == pytest.approx(25.0)


def test_a_detour_shows_in_the_max_and_less_in_the_mean() -> None:
    straight = np.array([[0.0, 0.0], [1000.0, 0.0]])
    detour = np.array([[0.0, 0.0], [400.0, 0.0], [500.0, 300.0], [600.0, 0.0], [1000.0, 0.0]])
    d = path_deviation(straight, detour)
    assert d.max_m == pytest.approx(300.0, abs=d.spacing_m)  # the apex, to the line
    assert 0 < d.mean_m < 100
    assert path_deviation(detour, straight).max_m == pytest.approx(d.max_m)  # symmetric


def test_identical_paths_do_not_move_and_long_paths_cap_the_samples() -> None:
    a = np.array([[0.0, 0.0], [1e6, 0.0]])  # 1000 km: the spacing grows
    d = path_deviation(a, a.copy())
    assert d.max_m == 0.0
    assert d.spacing_m == pytest.approx(1e6 / (MAX_SAMPLES - 1))


def test_bad_input_is_refused() -> None:
    with pytest.raises(InvalidInputError):
        resample_polyline(np.zeros((3, 3)), 1.0)
    with pytest.raises(InvalidInputError):
        resample_polyline(np.zeros((3, 2)), 0.0)
