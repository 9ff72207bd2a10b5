"""Measured tactical quality of a path (``docs/algorithm.md`` section 7).

Every figure is computed the same way for the planned path and for its baselines (the
straight line and the shortest path between the same endpoints), so the comparison
shows what the tactic bought.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import maximum_filter, minimum_filter

from planner.locate import SurfaceLocator
from planner.mesh import _smooth_tin, gaussian_mean
from planner.pipeline_types import PathReport
from planner.types import FloatArray, Mesh


def smoothed_raw_m(mesh: Mesh, radius_m: float) -> FloatArray:
    """Return the raw source heights smoothed by a Gaussian of `radius_m`, (V,) metres.

    For meshes made from a raster (full grids and their simplified TINs) it is a
    normalised convolution of the vertices' raw heights on the raster's cells
    (:func:`planner.mesh.gaussian_mean`, whose cost does not grow with the radius); on
    a TIN the mean is over its vertices, which are denser where the terrain is rough.
    Other TINs use heat diffusion over the mesh.
    """
    if radius_m <= 0:
        return np.asarray(mesh.raw_z_m, dtype=np.float64)
    if mesh.vertex_cell is not None and mesh.grid_shape is not None:
        h, w = mesh.grid_shape
        z = np.zeros(h * w)
        weight = np.zeros(h * w)
        z[mesh.vertex_cell] = mesh.raw_z_m
        weight[mesh.vertex_cell] = 1.0
        sigma = radius_m / _cell_size_m(mesh)
        mean = gaussian_mean(z.reshape(h, w), weight.reshape(h, w), (sigma, sigma))
        out = mean.ravel()[mesh.vertex_cell]
        return np.asarray(np.where(np.isfinite(out), out, mesh.raw_z_m), dtype=np.float64)
    return np.asarray(_smooth_tin(mesh, radius_m).vertices[:, 2], dtype=np.float64)


def height_above_surroundings_m(
    mesh: Mesh, scale_m: float, *, radius_scales: float = 3.0
) -> tuple[FloatArray, FloatArray]:
    """Return how high each vertex stands above, and lies below, its surroundings, metres.

    With ``z`` the raw heights smoothed at a third of the feature scale `scale_m` (enough
    to quiet noise, not so much as to fill a saddle in): ``above = z -
    min(z)`` and ``below = max(z) - z`` over the square of half-width ``radius_scales *
    scale_m`` around the vertex (both (V,) float64, >= 0). On a ridge it is the height of
    the ridge there above the valley floors beside it, so a saddle 40 m lower than the
    peaks of an 80 m ridge stands 40 m high, half of them; ``below`` is a valley's depth.
    The min and max run on bins of ``scale_m / 3`` (what the smoothed heights resolve)
    with running filters, ``O(V)`` whatever the radius.
    """
    z = smoothed_raw_m(mesh, scale_m / 3.0)
    xy = mesh.vertices[:, :2]
    step = scale_m / 3.0
    lo = xy.min(axis=0)
    ij = np.floor((xy - lo) / step).astype(np.int64)
    shape = tuple(int(v) for v in ij.max(axis=0) + 1)
    flat = ij[:, 0] * shape[1] + ij[:, 1]
    low = np.full(shape[0] * shape[1], np.inf)
    high = np.full(shape[0] * shape[1], -np.inf)
    np.minimum.at(low, flat, z)
    np.maximum.at(high, flat, z)
    size = 2 * int(np.ceil(radius_scales * scale_m / step)) + 1
    # empty bins hold +-inf, which min/max filters ignore as long as a window has data
    low_near = minimum_filter(low.reshape(shape), size=size, mode="nearest").ravel()[flat]
    high_near = maximum_filter(high.reshape(shape), size=size, mode="nearest").ravel()[flat]
    return (
        np.asarray(np.maximum(z - low_near, 0.0), dtype=np.float64),
        np.asarray(np.maximum(high_near - z, 0.0), dtype=np.float64),
    )


def slope_window_m(mesh: Mesh) -> float:
    """Return the length over which a path's grade is measured, metres.

    The source resolution: the raster cell for meshes made from a raster (a full grid
    and its TIN alike), the median edge length for other TINs. Shorter stretches
    measure interpolation, longer ones (a feature scale of hundreds of metres) would
    average away the walls a slope limit exists for.
    """
    if mesh.vertex_cell is not None and mesh.grid_shape is not None:
        return _cell_size_m(mesh)
    return mesh.median_plan_edge_m


def local_relief_m(mesh: Mesh, radius_m: float) -> FloatArray:
    """Return each vertex's raw source height minus the mean around it, (V,) metres.

    The topographic position index (Weiss 2001) with a Gaussian neighbourhood of
    standard deviation `radius_m` (:func:`smoothed_raw_m`). Negative values are low
    ground (valley floors, hollows), positive ones crests and knolls. It reads only the
    raw heights, so it grades a route independently of the line fields a planner used.
    """
    return np.asarray(mesh.raw_z_m - smoothed_raw_m(mesh, radius_m), dtype=np.float64)


def _cell_size_m(mesh: Mesh) -> float:
    """Mean raster cell size in metres: the affine fit of vertex positions to (col, row).

    Valid for full grids and for TINs of them alike (the frame is nearly affine over a
    tile), unlike face counts, which only a full grid ties to the cell size.
    """
    assert mesh.vertex_cell is not None
    assert mesh.grid_shape is not None
    w = mesh.grid_shape[1]
    rows, cols = mesh.vertex_cell // w, mesh.vertex_cell % w
    design = np.column_stack([cols, rows, np.ones(len(rows))]).astype(np.float64)
    (ax, ay), (bx, by), _ = np.linalg.lstsq(design, mesh.vertices[:, :2], rcond=None)[0]
    return float(np.sqrt(abs(ax * by - ay * bx)))


def path_slopes_deg(xyz_m: FloatArray, window_m: float) -> FloatArray:
    """Return the path's grade over every stretch of `window_m` plan length (sliding).

    Heights between path points are linear, as the vehicle drives straight between
    them. Windows start every eighth of `window_m`, so a short steep stretch (a wall
    crossed and left within one window) cannot hide between two window ends.

    Parameters
    ----------
    xyz_m : ndarray of shape (P, 3), float64
        The path with the terrain height at each point, metres.
    window_m : float
        Plan length of one stretch (about a mesh edge: shorter stretches measure the
        triangulation, not the terrain).

    Returns
    -------
    ndarray of shape (K,), float64
        Degrees from horizontal (empty for a path shorter than one window).
    """
    if len(xyz_m) < 2:
        return np.zeros(0)
    plan = np.r_[0.0, np.cumsum(np.hypot(*np.diff(xyz_m[:, :2], axis=0).T))]
    total = plan[-1]
    if total <= 0:
        return np.zeros(0)
    sub = 8
    n = max(int(np.ceil(total / window_m * sub)), sub)
    s = np.linspace(0.0, total, n + 1)
    z = np.interp(s, plan, xyz_m[:, 2])
    step = total / n
    k = min(sub, n)
    rise = np.abs(z[k:] - z[:-k])
    return np.asarray(np.degrees(np.arctan2(rise, k * step)), dtype=np.float64)


def path_report(
    xyz_m: FloatArray,
    locator: SurfaceLocator,
    *,
    obstacle_m: FloatArray,
    preferred_m: FloatArray,
    relief_m: FloatArray,
    face_slope_deg: FloatArray,
    near_m: float,
    slope_window_m: float,
    relief_radius_m: float,
) -> PathReport:
    """Measure one path.

    Parameters
    ----------
    xyz_m : ndarray of shape (P, 3), float64
        Path points with the source terrain height, local ENU metres.
    locator : SurfaceLocator
    obstacle_m, preferred_m : ndarray of shape (V,), float64
        Geodesic distance to the avoided and to the sought lines, metres.
    relief_m : ndarray of shape (V,), float64
        :func:`local_relief_m` of the mesh.
    face_slope_deg : ndarray of shape (F,), float64
        Slope of each face of the source terrain, degrees.
    near_m : float
        Distance under which a stretch counts as near a line.
    slope_window_m : float
        See :func:`path_slopes_deg`.
    relief_radius_m : float
        The radius `relief_m` was computed at (reported with it).
    """
    xy = xyz_m[:, :2]
    seg = np.linalg.norm(np.diff(xyz_m, axis=0), axis=1)
    dz = np.diff(xyz_m[:, 2])
    # weight each point by half its neighbouring segments: integrals along the path
    weight = np.r_[seg, 0.0] * 0.5 + np.r_[0.0, seg] * 0.5
    total = float(seg.sum())
    faces, bary = locator.locate(xy)
    on = faces >= 0
    corners = locator.mesh.faces[np.maximum(faces, 0)]

    def sample(field: FloatArray) -> FloatArray:
        values = np.einsum("ij,ij->i", np.nan_to_num(bary), field[corners])
        return np.where(on, values, np.nan)

    relief = sample(relief_m)
    w = np.where(on, weight, 0.0)
    wsum = float(w.sum()) or 1.0

    def mean(values: FloatArray) -> float:
        return float(np.nansum(values * w) / wsum)

    def distance_figures(field: FloatArray) -> tuple[float | None, float | None, float | None]:
        """(min, mean, share within near_m), or None each where no line is reachable."""
        if not np.isfinite(field).any() or not on.any():
            return None, None, None
        values = sample(field)  # inf where unreachable: then so are the figures
        return float(np.nanmin(values)), mean(values), float(np.sum(w * (values <= near_m)) / wsum)

    low_obstacle, mean_obstacle, near_obstacle = distance_figures(obstacle_m)
    _, mean_preferred, near_preferred = distance_figures(preferred_m)
    grades = path_slopes_deg(xyz_m, slope_window_m)
    return PathReport(
        length_m=total,
        elevation_gain_m=float(dz[dz > 0].sum()),
        elevation_loss_m=float(-dz[dz < 0].sum()),
        max_slope_deg=float(face_slope_deg[faces[on]].max()) if on.any() else 0.0,
        max_grade_deg=float(grades.max()) if grades.size else 0.0,
        mean_relative_height_m=mean(relief),
        relief_radius_m=relief_radius_m,
        min_obstacle_distance_m=low_obstacle,
        mean_obstacle_distance_m=mean_obstacle,
        mean_preferred_distance_m=mean_preferred,
        share_near_preferred=near_preferred,
        share_near_obstacle=near_obstacle,
        near_m=near_m,
    )
