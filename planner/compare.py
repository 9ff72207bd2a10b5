"""How far one path moved from another: arc-length resampling and nearest distances.

Two polylines are compared by sampling each at equal arc length (spacing ``s``) and
measuring, with a KD-tree, the distance from every sample of one to the nearest sample
of the other, both ways. The largest of those is the discrete Hausdorff distance, the
mean the average deviation. Sampling the other path instead of measuring to its
segments overestimates each distance by at most ``s / 2``, so ``s`` is kept fine (about
a metre, at most ``MAX_SAMPLES`` samples per path).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from planner.errors import InvalidInputError
from planner.types import FloatArray

MAX_SAMPLES = 20_000
"""Most samples taken along one path (the spacing grows on very long paths)."""


@dataclass(frozen=True)
class PathDeviation:
    """Distances between two paths, metres, in the horizontal plane of one local frame.

    Attributes
    ----------
    max_m : float
        Discrete Hausdorff distance: the farthest any point of either path lies from the
        other path.
    mean_m : float
        Mean nearest distance over the samples of both paths.
    spacing_m : float
        Sample spacing used (each distance is exact to within half of it).
    """

    max_m: float
    mean_m: float
    spacing_m: float


def resample_polyline(xy_m: FloatArray, spacing_m: float) -> FloatArray:
    """Return points at equal arc length along a polyline, both ends included.

    Parameters
    ----------
    xy_m : ndarray of shape (P, 2), float64
        Vertices, metres (local ENU x east, y north).
    spacing_m : float
        Wanted distance between samples along the line, metres (> 0).

    Returns
    -------
    ndarray of shape (N, 2), float64
        ``N = max(2, ceil(length / spacing_m) + 1)`` samples, metres.
    """
    xy = np.asarray(xy_m, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 1:
        raise InvalidInputError(f"a path must be (P, 2) with P >= 1, got {xy.shape}")
    if not spacing_m > 0:
        raise InvalidInputError(f"spacing_m must be > 0, got {spacing_m}")
    if len(xy) == 1:
        return np.repeat(xy, 2, axis=0)
    along_m = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    n = max(2, int(np.ceil(along_m[-1] / spacing_m)) + 1)
    at_m = np.linspace(0.0, along_m[-1], n)
    return np.column_stack([np.interp(at_m, along_m, xy[:, 0]), np.interp(at_m, along_m, xy[:, 1])])


def path_deviation(
    a_xy_m: FloatArray, b_xy_m: FloatArray, *, spacing_m: float = 1.0
) -> PathDeviation:
    """Return the max and mean distance between two paths.

    Parameters
    ----------
    a_xy_m, b_xy_m : ndarray of shape (P, 2), float64
        The two paths' vertices in the same local frame, metres.
    spacing_m : float
        Sample spacing along each path, metres; raised on long paths so that neither
        gets more than :data:`MAX_SAMPLES` samples.

    Examples
    --------
    >>> a = np.array([[0.0, 0.0], [100.0, 0.0]])
    >>> b = np.array([[0.0, 10.0], [100.0, 10.0]])
    >>> d = path_deviation(a, b)
    >>> round(d.max_m, 6), round(d.mean_m, 6)
    (10.0, 10.0)
    """
    a, b = np.asarray(a_xy_m, np.float64), np.asarray(b_xy_m, np.float64)
    longest_m = max(_length_m(a), _length_m(b))
    spacing_m = max(spacing_m, longest_m / (MAX_SAMPLES - 1))
    sa, sb = resample_polyline(a, spacing_m), resample_polyline(b, spacing_m)
    d_ab, _ = cKDTree(sb).query(sa)
    d_ba, _ = cKDTree(sa).query(sb)
    both = np.concatenate([d_ab, d_ba])
    return PathDeviation(max_m=float(both.max()), mean_m=float(both.mean()), spacing_m=spacing_m)


def _length_m(xy: FloatArray) -> float:
    if len(xy) < 2:
        return 0.0
    return float(np.hypot(*np.diff(xy, axis=0).T).sum())
