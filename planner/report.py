"""Measured tactical quality of a path (``spec/algorithm.md`` section 7).

Every figure is computed the same way for the planned path and for its baselines (the
straight line and the shortest path between the same endpoints), so the comparison
shows what the tactic bought.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

from planner.locate import SurfaceLocator
from planner.mesh import _smooth_tin
from planner.pipeline_types import PathReport
from planner.types import FloatArray, Mesh

SLOPE_WINDOW_RHO_E = 1.0
"""A path's grade is measured over every stretch of this many ``rho_e``: shorter
stretches measure the triangulation, not the terrain."""

RELIEF_RADIUS_RHO_E = 10.0
"""The "surrounding terrain" of the relative height: a Gaussian of this many ``rho_e``."""


def local_relief_m(mesh: Mesh, radius_m: float) -> FloatArray:
    """Return each vertex's source height minus the mean height around it, (V,) metres.

    The mean is a Gaussian of standard deviation `radius_m` over the terrain. For meshes
    made from a raster (full grids and their simplified TINs) it is a normalised
    convolution of the vertices' heights on the raster's cells: one Gaussian filter,
    however many vertices (on a TIN the mean is over its vertices, which are denser
    where the terrain is rough). Other TINs use heat diffusion over the mesh. Negative
    values are low ground (valley floors, hollows), positive ones crests and knolls.
    """
    if mesh.vertex_cell is not None and mesh.grid_shape is not None:
        h, w = mesh.grid_shape
        z = np.zeros(h * w)
        weight = np.zeros(h * w)
        z[mesh.vertex_cell] = mesh.raw_z_m
        weight[mesh.vertex_cell] = 1.0
        sigma = radius_m / _cell_size_m(mesh)
        num = gaussian_filter(z.reshape(h, w), sigma, mode="nearest")
        den = gaussian_filter(weight.reshape(h, w), sigma, mode="nearest")
        mean = (num / np.maximum(den, 1e-12)).ravel()[mesh.vertex_cell]
        return np.asarray(mesh.raw_z_m - mean, dtype=np.float64)
    raw = Mesh(vertices=np.column_stack([mesh.vertices[:, :2], mesh.raw_z_m]), faces=mesh.faces)
    smoothed = _smooth_tin(raw, radius_m)
    return np.asarray(mesh.raw_z_m - smoothed.vertices[:, 2], dtype=np.float64)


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

    obstacle = sample(np.where(np.isfinite(obstacle_m), obstacle_m, 1e12))
    preferred = sample(np.where(np.isfinite(preferred_m), preferred_m, 1e12))
    relief = sample(relief_m)
    w = np.where(on, weight, 0.0)
    wsum = float(w.sum()) or 1.0

    def mean(values: FloatArray) -> float:
        return float(np.nansum(values * w) / wsum)

    grades = path_slopes_deg(xyz_m, slope_window_m)
    return PathReport(
        length_m=total,
        elevation_gain_m=float(dz[dz > 0].sum()),
        elevation_loss_m=float(-dz[dz < 0].sum()),
        max_slope_deg=float(face_slope_deg[faces[on]].max()) if on.any() else 0.0,
        max_grade_deg=float(grades.max()) if grades.size else 0.0,
        min_obstacle_distance_m=float(np.nanmin(obstacle)) if on.any() else float("nan"),
        mean_obstacle_distance_m=mean(np.minimum(obstacle, 1e12)),
        mean_preferred_distance_m=mean(np.minimum(preferred, 1e12)),
        mean_relative_height_m=mean(relief),
        share_near_preferred=float(np.sum(w * (preferred <= near_m)) / wsum),
        share_near_obstacle=float(np.sum(w * (obstacle <= near_m)) / wsum),
        near_m=near_m,
    )
