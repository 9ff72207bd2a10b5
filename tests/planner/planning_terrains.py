"""Synthetic terrains with known ridge lines for the planner's tests (spec section 8)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from planner.mesh import build_mesh
from planner.params import MeshParams
from planner.pipeline import TerrainModel, obstacle_fields
from planner.search import densify
from planner.types import FeatureLines, FloatArray, Terrain

# Gap terrain (spec section 8, paper Fig. 9-10): 41 x 61 vertices, 20 m cells (4,800
# triangles); a 25 m Gaussian ridge (sigma 40 m) along y = 400 m with a gap at
# x = 800..960 m. The straight line from START to GOAL crosses the solid ridge at
# x = 600 m, 180 m (over four ridge widths) from the crest's end at 780 m.
GAP_START = (100.0, 60.0)
GAP_GOAL = (1100.0, 740.0)
GAP = (800.0, 960.0)
RIDGE_Y = 400.0
# The crest lines end where the tapering ridge still stands half its height (its flank
# falls off as a 30 m Gaussian from the gap's edges): the lines lie on the surface, and
# are draped onto it like any feature line.
CREST_END = 35.0


def _lines(
    *segments: tuple[tuple[float, float], tuple[float, float]], z: float = 25.0
) -> FeatureLines:
    """FeatureLines of straight ridge polylines sampled every 10 m."""
    polylines = []
    for (x0, y0), (x1, y1) in segments:
        n = int(np.hypot(x1 - x0, y1 - y0) // 10) + 1
        t = np.linspace(0.0, 1.0, n)
        polylines.append(np.column_stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0), np.full(n, z)]))
    offsets = np.r_[0, np.cumsum([len(p) for p in polylines])]
    return FeatureLines(
        points_m=np.vstack(polylines),
        offsets=offsets,
        kind=np.array(["ridge"] * len(polylines)),
        strength=np.ones(len(polylines)),
        length_m=np.array([np.linalg.norm(p[-1] - p[0]) for p in polylines]),
        ridge_vertices=np.zeros(1, dtype=np.int64),
        valley_vertices=np.zeros(0, dtype=np.int64),
        scale_m=40.0,  # the ridges' own Gaussian width
    )


def _model(z: np.ndarray, spacing_m: float, lines: FeatureLines) -> TerrainModel:
    mesh = build_mesh(Terrain.from_grid(z, spacing_m), MeshParams(smooth_m=0))
    return TerrainModel(mesh=mesh, features=lines, fields=obstacle_fields(mesh, lines))


def gap_model() -> TerrainModel:
    """The gap terrain with its crest lines as the ridge obstacles."""
    ny, nx, s = 41, 61, 20.0
    rows, cols = np.indices((ny, nx))
    x, y = cols * s, (ny - 1 - rows) * s
    outside = np.where(x < GAP[0], GAP[0] - x, np.where(x > GAP[1], x - GAP[1], 0.0))
    solid = np.where(outside > 0, 1.0 - np.exp(-0.5 * (outside / 30.0) ** 2), 0.0)
    z = 25.0 * np.exp(-0.5 * ((y - RIDGE_Y) / 40.0) ** 2) * solid
    lines = _lines(
        ((0.0, RIDGE_Y), (GAP[0] - CREST_END, RIDGE_Y)),
        ((GAP[1] + CREST_END, RIDGE_Y), (1200.0, RIDGE_Y)),
    )
    return _model(z, s, lines)


# U-shaped ridge: bottom along y = 500 m from x = 300 to 900 m, arms down to y = 200 m.
# The descent from inside the U towards a goal beyond its bottom is trapped.
U_START = (600.0, 300.0)
U_GOAL = (600.0, 760.0)


def u_model() -> TerrainModel:
    """A U of 20 m ridges opening away from the goal."""
    ny, nx, s = 46, 61, 20.0
    rows, cols = np.indices((ny, nx))
    x, y = cols * s, (ny - 1 - rows) * s
    segments = (
        ((300.0, 200.0), (300.0, 500.0)),
        ((300.0, 500.0), (900.0, 500.0)),
        ((900.0, 500.0), (900.0, 200.0)),
    )
    dist = np.full(x.shape, np.inf)
    for (x0, y0), (x1, y1) in segments:
        dx, dy = x1 - x0, y1 - y0
        t = np.clip(((x - x0) * dx + (y - y0) * dy) / (dx * dx + dy * dy), 0, 1)
        dist = np.minimum(dist, np.hypot(x - x0 - t * dx, y - y0 - t * dy))
    z = 20.0 * np.exp(-0.5 * (dist / 35.0) ** 2)
    return _model(z, s, _lines(*segments, z=20.0))


def wall_model() -> TerrainModel:
    """The gap layout with a one-cell, 25 m wall instead of the Gaussian ridge.

    Any chord across the wall climbs 25 m within one 20 m cell (over 50 degrees), so a
    slope limit below that leaves the gap as the only way across: no switchback helps.
    """
    ny, nx, s = 41, 61, 20.0
    rows, cols = np.indices((ny, nx))
    x, y = cols * s, (ny - 1 - rows) * s
    z = np.where((np.abs(y - RIDGE_Y) < 1.0) & ((x < GAP[0]) | (x > GAP[1])), 25.0, 0.0)
    lines = _lines(
        ((0.0, RIDGE_Y), (GAP[0] - CREST_END, RIDGE_Y)),
        ((GAP[1] + CREST_END, RIDGE_Y), (1200.0, RIDGE_Y)),
    )
    return _model(z, s, lines)


SADDLE_X = 600.0
"""Where the saddle of :func:`saddle_model`'s ridge lies (its line runs along y = RIDGE_Y)."""


def saddle_model(*, drop_m: float = 40.0) -> TerrainModel:
    """A 60 m ridge across the whole tile (y = RIDGE_Y), with a saddle `drop_m` lower at x = 600.

    Its one crest line runs from border to border: no way round it, only the pass.
    """
    ny, nx, s = 41, 61, 20.0
    rows, cols = np.indices((ny, nx))
    x, y = cols * s, (ny - 1 - rows) * s
    crest = 60.0 - drop_m * np.exp(-0.5 * ((x - SADDLE_X) / 120.0) ** 2)
    z = crest * np.exp(-0.5 * ((y - RIDGE_Y) / 60.0) ** 2)
    points = np.column_stack([np.arange(0.0, 1201.0, 10.0), np.full(121, RIDGE_Y)])
    zl = np.interp(points[:, 0], x[0], crest[0])
    line = np.column_stack([points, zl])
    lines = FeatureLines(
        points_m=line,
        offsets=np.array([0, len(line)]),
        kind=np.array(["ridge"]),
        strength=np.ones(1),
        length_m=np.array([1200.0]),
        ridge_vertices=np.zeros(1, dtype=np.int64),
        valley_vertices=np.zeros(0, dtype=np.int64),
        scale_m=60.0,
    )
    return _model(z, s, lines)


HILL_START = (100.0, 400.0)
HILL_GOAL = (1100.0, 400.0)


def hill_model() -> TerrainModel:
    """A 60 m Gaussian hill (sigma 150 m) midway between HILL_START and HILL_GOAL.

    41 x 61 vertices, 20 m cells, flat elsewhere; one ridge line along the northern
    edge, far from both routes. Over the top is the shortest way (grades up to 0.24);
    round the hill's foot is longer but nearly flat.
    """
    ny, nx, s = 41, 61, 20.0
    rows, cols = np.indices((ny, nx))
    x, y = cols * s, (ny - 1 - rows) * s
    z = 60.0 * np.exp(-0.5 * (((x - 600.0) / 150.0) ** 2 + ((y - 400.0) / 150.0) ** 2))
    return _model(z, s, _lines(((0.0, 790.0), (1200.0, 790.0)), z=0.0))


def mean_gap_m(a: FloatArray, b: FloatArray, step_m: float = 5.0) -> float:
    """Mean distance between two plan-view polylines (P, 2+) metres, each way, averaged.

    Both are densified every `step_m` and each point's nearest point of the other
    counts, so the figure is the polyline distance to within ``step_m / 2``.
    """
    a, b = densify(a[:, :2], step_m), densify(b[:, :2], step_m)
    return 0.5 * float(cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())
