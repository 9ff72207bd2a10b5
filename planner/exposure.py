"""Exposure in planning and reports: random observers for the grade, given ones for the cost.

Two uses of :mod:`planner.visibility`:

- **The grade.** Every plan's report measures how much of the route (and of each
  baseline) a documented, seeded set of random observers sees
  (:func:`random_observers`). Line of sight on the raw heights knows nothing of the
  ridge and valley fields the planner optimised, so this is the figure that says
  whether a covert route hides.
- **The cost.** Observers given with a request add the share of them that sees each
  point to the covert route's cost per metre (:func:`exposure_cost`), so the route
  goes behind terrain; the report then also gives the exposure to each of them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter, maximum_filter

from planner.params import ExposureParams
from planner.types import FloatArray, Mesh, frozen_copy
from planner.visibility import Observer, SightGrid, SightOptions, bilinear, visibility_index

__all__ = [
    "VisibilityField",
    "exposure_cost",
    "random_observers",
    "sight_options",
    "tile_visibility",
]


def sight_options(params: ExposureParams) -> SightOptions:
    """Return the sight-line options of `params` (vehicle height, curvature)."""
    return SightOptions(
        target_m=params.target_m, curvature_coefficient=params.curvature_coefficient
    )


def random_observers(
    grid: SightGrid,
    start_xy_m: tuple[float, float],
    goal_xy_m: tuple[float, float],
    params: ExposureParams,
) -> tuple[Observer, ...]:
    """Return the seeded random observers that grade a route between two endpoints.

    ``params.random_count`` observers stand uniformly at random on the valid cells
    within ``params.random_spread x`` the straight distance of the straight segment
    from start to goal (a stadium around it, clipped to the tile), each with
    ``params.random_eye_m`` eye height and ``params.random_range_m`` range. The draw
    depends only on the endpoints and ``params.random_seed``, so every run of the same
    request, and every route compared in one report, meets the same observers. Fewer
    are returned only when the stadium holds almost no valid ground.
    """
    count = params.random_count
    if count == 0:
        return ()
    a, b = np.asarray(start_xy_m, dtype=np.float64), np.asarray(goal_xy_m, dtype=np.float64)
    span = float(np.hypot(*(b - a)))
    reach = max(params.random_spread * span, 2.0 * max(grid.cell_m))
    lo, hi = np.minimum(a, b) - reach, np.maximum(a, b) + reach
    rng = np.random.default_rng(params.random_seed)
    found: list[FloatArray] = []
    have = 0
    # Rejection sampling in the stadium's box; where the box reaches far past the tile
    # (a wide spread, endpoints near an edge), go on in the box clipped to the tile, so
    # the count holds whenever the stadium holds valid ground.
    h, w = grid.shape
    corners = grid.local_of(
        np.array([[0.0, 0.0], [0.0, w - 1.0], [h - 1.0, 0.0], [h - 1.0, w - 1.0]])
    )
    clipped = (np.maximum(lo, corners.min(axis=0)), np.minimum(hi, corners.max(axis=0)))
    for attempt in range(64 + 256):
        box_lo, box_hi = (lo, hi) if attempt < 64 else clipped
        xy = box_lo + rng.random((4 * count, 2)) * (box_hi - box_lo)
        t = np.clip(((xy - a) @ (b - a)) / max(span**2, 1e-12), 0.0, 1.0)
        near = np.hypot(*(xy - (a + t[:, None] * (b - a))).T) <= reach
        xy = xy[near]
        xy = xy[grid.inside(grid.index_of(xy))] if len(xy) else xy
        found.append(xy)
        have += len(xy)
        if have >= count:
            break
    points = np.vstack(found)[:count]
    return tuple(
        Observer(
            (float(x), float(y)),
            eye_m=params.random_eye_m,
            range_m=params.random_range_m,
            label=f"random {i + 1}",
        )
        for i, (x, y) in enumerate(points)
    )


def exposure_cost(
    grid: SightGrid, seen_share: FloatArray, mesh: Mesh, params: ExposureParams
) -> FloatArray:
    """Return the cost per metre that observers add at each mesh vertex, (V,) >= 0.

    Parameters
    ----------
    grid : SightGrid
    seen_share : ndarray of shape (H, W), float64
        Share of the given observers that see each cell (:func:`planner.visibility.seen_fraction`).
    mesh : Mesh
        The planning mesh.
    params : ExposureParams
        ``weight`` per metre at full exposure; cells within ``margin_cells`` of a seen
        cell count as seen (on a TIN, also within half its median edge, since a chord
        between two hidden vertices may cross a seen cell).

    Returns
    -------
    ndarray of shape (V,), float64
        ``weight * share`` (bilinear between cells), added to the tactic's cost.
    """
    margin = params.margin_cells
    if not mesh.is_full_grid:
        margin = max(margin, int(np.ceil(0.5 * mesh.median_plan_edge_m / min(grid.cell_m))))
    field = maximum_filter(seen_share, size=2 * margin + 1) if margin else seen_share
    rc = grid.index_of(mesh.vertices[:, :2])
    return np.asarray(params.weight * bilinear(field, rc[:, 0], rc[:, 1]), dtype=np.float64)


INDEX_EYE_M = 2.0
"""Eye height of the visibility index's observers, metres (the grade's default)."""
INDEX_RANGE_M = 5_000.0
"""Their range, metres (the grade's default)."""
INDEX_TARGET_M = 2.0
"""The target height the index is computed for, metres (the default vehicle)."""


@dataclass(frozen=True, eq=False)
class VisibilityField:
    """The tile's visibility index at each vertex of its mesh, as stored by a cache.

    Attributes
    ----------
    index : ndarray of shape (V,), float64
        0-1: the share of observers standing nearby who would see a vehicle there
        (:func:`tile_visibility`).
    """

    index: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "index", frozen_copy(self.index, np.float64, (None,), "index"))


def tile_visibility(grid: SightGrid, mesh: Mesh) -> FloatArray:
    """Return the tile's visibility index at each vertex of `mesh`, (V,) 0-1.

    :func:`planner.visibility.visibility_index` for observers of the grade's defaults
    (:data:`INDEX_EYE_M` eye, :data:`INDEX_RANGE_M` range) and the default vehicle
    (:data:`INDEX_TARGET_M`), smoothed over a cell (it is a cost field) and read at the
    vertices. It depends only on the tile, so it is computed once per tile and cached;
    the covert cost adds ``ExposureParams.visibility_weight`` times it, so a covert route
    keeps to ground few places overlook, not only to valleys. The report's grade draws
    its own random observers (:func:`random_observers`), never these.
    """
    index = visibility_index(
        grid,
        range_m=INDEX_RANGE_M,
        eye_m=INDEX_EYE_M,
        options=SightOptions(target_m=INDEX_TARGET_M),
    )
    # smoothed and read over valid cells only: no-data must not look hidden
    valid = grid.valid.astype(np.float64)
    weight = gaussian_filter(valid, 1.0)
    index = gaussian_filter(index * valid, 1.0) / np.maximum(weight, 1e-12)
    rc = grid.index_of(mesh.vertices[:, :2])
    numerator = bilinear(index * (weight > 1e-6), rc[:, 0], rc[:, 1])
    denominator = bilinear((weight > 1e-6).astype(np.float64), rc[:, 0], rc[:, 1])
    return np.asarray(
        np.where(denominator > 0, numerator / np.maximum(denominator, 1e-12), 0.0),
        dtype=np.float64,
    )
