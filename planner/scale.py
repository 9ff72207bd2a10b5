"""The terrain's feature scale: how wide the ridges and valleys that matter are, in metres.

Every length the planner uses derives from one number, the feature scale ``sigma``: the
Gaussian smoothing length at which ridge and valley lines are found (``docs/algorithm.md``
section 0). A fixed multiple of the raster cell (what the paper's ``rho_e`` amounts to)
makes the line network depend on the resolution: a 1 m lidar DEM then sees every
furrow and a 90 m SRTM tile only its largest ridges. Instead ``sigma`` is chosen from
the terrain itself by automatic scale selection (Lindeberg 1998, "Edge detection and
ridge detection with automatic scale selection", IJCV 30(2)): the scale at which the
gamma-normalised ridge strength of the terrain peaks.

Lindeberg's ridge strength ``(L_pp - L_qq)^2`` (the squared difference of the principal
second derivatives of the smoothed heights L) summed over the tile equals, by Parseval,
``sum_k |h(k)|^2 |k|^4 exp(-|k|^2 sigma^2)``, since ``(k_x^2 - k_y^2)^2 + 4 k_x^2 k_y^2 =
|k|^4``. So one FFT of the detrended, windowed heights gives the measure at every scale:

    N(sigma) = sigma^(4 gamma) sum_k |h(k)|^2 |k|^4 exp(-|k|^2 sigma^2),   gamma = 3/4

With ``gamma = 3/4`` (Lindeberg's choice for width estimation) the measure at the crest
of a Gaussian ridge of standard deviation ``s`` peaks at ``sigma = s``; summed across the
ridge, ``N ~ sigma^3 s^2 / (s^2 + sigma^2)^(5/2)`` peaks at ``sigma = sqrt(1.5) s``. So the
selected scale is the width of the ridges that dominate the relief. It depends on the
terrain, not on the cell size: decimating a DEM keeps the low wavenumbers that decide it
(measured: Big Tujunga at 30 m and 90 m cells selects 642 m and 644 m). The smallest
scale tried is two source cells, so a DEM too coarse for the terrain's ridges gets that
floor instead (the demo DEM at 249 m cells: 498 m, against 373 m at its own 83 m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.errors import InvalidTerrainError
from planner.locate import SurfaceLocator
from planner.types import FloatArray, Mesh, Terrain

__all__ = ["GAMMA", "ScaleSelection", "select_feature_scale"]

GAMMA = 0.75
"""Lindeberg's normalisation exponent for ridge width (a Gaussian ridge peaks at its width)."""

MIN_SCALE_CELLS = 2.0
"""The smallest scale considered, in source cells: finer than this a raster cannot say."""

MAX_SCALE_EXTENT = 1.0 / 8.0
"""The largest scale considered, as a fraction of the tile's shorter side: a wider
Gaussian flattens the tile, and its lines would all lie in the border band."""


@dataclass(frozen=True)
class ScaleSelection:
    """The outcome of automatic scale selection.

    Attributes
    ----------
    scale_m : float
        Selected feature scale (Gaussian standard deviation), metres.
    candidates_m : ndarray of shape (K,), float64
        Scales tried, metres (geometric steps).
    strength : ndarray of shape (K,), float64
        Normalised ridge strength at each, divided by its maximum (peak = 1).
    at_bound : bool
        True when the peak lies at the smallest or largest scale tried: the terrain has
        no dominant width in that range (e.g. a plane, or self-similar terrain).
    """

    scale_m: float
    candidates_m: FloatArray
    strength: FloatArray
    at_bound: bool


def select_feature_scale(terrain: Terrain | Mesh, *, steps: int = 48) -> ScaleSelection:
    """Select the feature scale of a terrain (module docstring), metres.

    Parameters
    ----------
    terrain : Terrain or Mesh
        A raster tile, or a TIN (resampled onto a regular grid at its median edge length
        for the spectrum; its raw heights are used).
    steps : int, default 48
        Number of candidate scales between the bounds.

    Returns
    -------
    ScaleSelection
        The scale at the peak, refined by a parabola through the peak and its two
        neighbours in log scale.

    Raises
    ------
    InvalidTerrainError
        If the terrain has too few valid cells for a spectrum.
    """
    z, valid, (dy_m, dx_m) = _regular_heights(terrain)
    h, w = z.shape
    if h < 4 or w < 4 or valid.sum() < 16:
        raise InvalidTerrainError("too few cells with data to find the terrain's feature scale")
    # Detrend by the best plane over the valid cells (a tilted tile would otherwise put
    # its wrap-around step into every wavenumber), then zero the holes.
    rows, cols = np.nonzero(valid)
    design = np.column_stack([np.ones(len(rows)), rows, cols]).astype(np.float64)
    coef = np.linalg.lstsq(design, z[valid], rcond=None)[0]
    rr, cc = np.mgrid[0:h, 0:w]
    detrended = np.where(valid, z - (coef[0] + coef[1] * rr + coef[2] * cc), 0.0)
    # A Hann window stops the tile's edges from acting as ridges of their own.
    window = np.outer(np.hanning(h), np.hanning(w))
    power = np.abs(np.fft.rfft2(detrended * window)) ** 2
    power[:, 1:] *= 2.0  # rfft2 stores half the plane: count the mirrored half too
    ky = 2.0 * np.pi * np.fft.fftfreq(h, dy_m)
    kx = 2.0 * np.pi * np.fft.rfftfreq(w, dx_m)
    k2 = (ky[:, None] ** 2 + kx[None, :] ** 2).ravel()
    weight = power.ravel() * k2**2
    keep = weight > 0
    k2, weight = k2[keep], weight[keep]
    cell_m = float(np.sqrt(dx_m * dy_m))
    lo = MIN_SCALE_CELLS * cell_m
    hi = max(MAX_SCALE_EXTENT * min(h * dy_m, w * dx_m), 1.5 * lo)
    sigma = np.geomspace(lo, hi, steps)
    if not len(weight):  # a plane: no curvature at any scale
        flat = np.zeros(steps)
        return ScaleSelection(float(hi), sigma, flat, at_bound=True)
    # (K, n) in chunks would save memory, but n is at most ~10^6 and K 48: one matmul-like
    # pass per scale keeps peak memory at one (n,) temporary.
    measure = np.array([s ** (4 * GAMMA) * float(weight @ np.exp(-k2 * s * s)) for s in sigma])
    peak = int(np.argmax(measure))
    at_bound = peak in (0, steps - 1)
    scale = float(sigma[peak])
    if not at_bound:
        # parabola through the peak and its neighbours in (log sigma, log N)
        x = np.log(sigma[peak - 1 : peak + 2])
        y = np.log(np.maximum(measure[peak - 1 : peak + 2], 1e-300))
        a, b, _ = np.polyfit(x, y, 2)
        if a < 0:
            scale = float(np.clip(np.exp(-b / (2 * a)), sigma[peak - 1], sigma[peak + 1]))
    top = float(measure.max()) or 1.0
    return ScaleSelection(scale, sigma, measure / top, at_bound)


def _regular_heights(terrain: Terrain | Mesh) -> tuple[FloatArray, np.ndarray, tuple[float, float]]:
    """Heights on a regular grid: the raster itself, or a TIN sampled at its median edge."""
    if isinstance(terrain, Terrain):
        return terrain.elevation_m, terrain.valid, terrain.spacing_m
    mesh = terrain
    step = mesh.median_plan_edge_m
    lo, hi = mesh.vertices[:, :2].min(axis=0), mesh.vertices[:, :2].max(axis=0)
    # at most ~512 x 512 samples: the scale is far coarser than that on any real TIN
    step = max(step, float((hi - lo).max()) / 512.0)
    xs = np.arange(lo[0], hi[0] + 0.5 * step, step)
    ys = np.arange(hi[1], lo[1] - 0.5 * step, -step)  # row 0 north
    gx, gy = np.meshgrid(xs, ys)
    z = SurfaceLocator(mesh).interpolate(mesh.raw_z_m, np.column_stack([gx.ravel(), gy.ravel()]))
    z = z.reshape(gx.shape)
    valid = np.isfinite(z)
    return np.where(valid, z, 0.0), valid, (step, step)
