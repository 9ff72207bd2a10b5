from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mavlink.geometry import (
    douglas_peucker,
    from_local_m,
    sample_leg_m,
    sample_legs_m,
    segment_distance_m,
    to_local_m,
)


def test_right_angle_keeps_the_corner_only() -> None:
    xy = np.array([[0, 0], [50, 0.3], [100, 0], [100, 50], [100.2, 100]], dtype=float)
    assert douglas_peucker(xy, 1.0).tolist() == [0, 2, 4]


def test_segment_distance_is_to_the_segment_not_the_line() -> None:
    d = segment_distance_m(np.array([[5.0, 3.0], [13.0, 0.0], [-4.0, 3.0]]),
                           np.array([0.0, 0.0]), np.array([10.0, 0.0]))  # fmt: skip
    np.testing.assert_allclose(d, [3.0, 3.0, 5.0])


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(2, 60), st.just(2)),
              elements=st.floats(-500, 500)), st.floats(0.1, 50))  # fmt: skip
def test_every_dropped_point_is_within_tolerance(xy: np.ndarray, tolerance: float) -> None:
    kept = douglas_peucker(xy, tolerance)
    assert kept[0] == 0
    assert kept[-1] == len(xy) - 1
    assert np.all(np.diff(kept) > 0)
    for a, b in itertools.pairwise(kept):
        if b - a > 1:
            assert segment_distance_m(xy[a + 1 : b], xy[a], xy[b]).max() <= tolerance


def test_local_frame_round_trip_and_scale() -> None:
    lon = np.array([8.0, 8.01, 7.99])
    lat = np.array([47.0, 47.0, 47.01])
    xy = to_local_m(lon, lat, 8.0, 47.0)
    # 0.01 deg of latitude is 1111.95 m on the mean sphere; of longitude, times cos(47 deg)
    np.testing.assert_allclose(xy[2, 1], 1111.95, rtol=1e-5)
    np.testing.assert_allclose(xy[1, 0], 1111.95 * np.cos(np.radians(47.0)), rtol=1e-5)
    back_lon, back_lat = from_local_m(xy, 8.0, 47.0)
    np.testing.assert_allclose(back_lon, lon, atol=1e-12)
    np.testing.assert_allclose(back_lat, lat, atol=1e-12)


def test_antimeridian_is_continuous() -> None:
    xy = to_local_m(np.array([179.999, -179.999]), np.array([0.0, 0.0]), 179.999, 0.0)
    assert 0 < xy[1, 0] < 300  # 0.002 deg east, not 360 deg west
    lon, _ = from_local_m(xy, 179.999, 0.0)
    np.testing.assert_allclose(lon, [179.999, -179.999], atol=1e-9)


def test_leg_samples_respect_spacing() -> None:
    points, fraction = sample_leg_m(np.array([0.0, 0.0]), np.array([95.0, 0.0]), 10.0)
    assert len(points) == 11
    assert np.max(np.diff(points[:, 0])) <= 10.0
    assert fraction[0] == 0.0
    assert fraction[-1] == 1.0


def test_many_legs_are_sampled_bit_for_bit_as_one_leg_each() -> None:
    """The batch sampler must give each leg exactly the one-leg samples (missions depend on it)."""
    rng = np.random.default_rng(4)
    for spacing_m in (0.3, 5.0, 10.0, 30.0):
        a = rng.normal(0.0, 1000.0, (60, 2))
        b = a + rng.normal(0.0, 1.0, (60, 1)) * rng.choice([0.0, 1.0, 40.0, 3000.0], (60, 1))
        steps = np.array([[30.0, 40.0], [0.0, 10 * spacing_m], [spacing_m, 0.0]])
        b[:3] = a[:3] + steps  # lengths exact multiples of the spacing
        points, fraction, counts = sample_legs_m(a, b, spacing_m)
        cuts = np.cumsum(counts)[:-1]
        for k, (p, f) in enumerate(
            zip(np.split(points, cuts), np.split(fraction, cuts), strict=True)
        ):
            p1, f1 = sample_leg_m(a[k], b[k], spacing_m)
            assert p.shape == p1.shape
            assert np.array_equal(p, p1) and np.array_equal(f, f1), (spacing_m, k)
