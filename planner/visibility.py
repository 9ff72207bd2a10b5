"""Line of sight over the raw DEM: who sees a route, where, and for how long.

A covert route exists to stay out of sight; distance from a ridge line is only a proxy
for that. This module answers the question itself, on the source heights (never the
smoothed ones the lines come from), so it grades a tactic independently of the fields
the planner optimised.

Geometry. Everything runs in the raster's index space ``(row, col)`` of a
:class:`SightGrid`: raw heights on the source cells, interpolated bilinearly (the
raster interpolation of GDAL and rasterio). A sight line is straight in index space;
on a geographic (lon/lat) raster that line is bent against the true straight line by
a few metres over 10 km (estimated from the 1.3 % change of a degree of longitude
across a 1-degree tile at 36 degrees), far less than a cell. Horizontal distances (range, Earth
curvature) come from the local ENU positions.

Earth curvature and refraction follow GDAL's viewshed: a terrain point at horizontal
distance ``d`` from the observer is lowered by ``coefficient * d**2 / (2 R)``, where
``coefficient = 1 - k`` for a refraction coefficient ``k`` (0.85714 for visible light,
``k = 1/7``). It is off (0) by default: at 5 km the drop is under 2 m.

Two algorithms:

- :func:`line_of_sight`: exact for the bilinear surface. Along a sight line the terrain
  is quadratic inside each cell (bilinear in two coordinates that are both linear in the
  line parameter), so the line is blocked iff, in some cell it crosses, the quadratic
  ``terrain - sight line`` rises above zero; three values per cell fix that quadratic
  and its maximum. Vectorised over observer-target pairs.
- :func:`viewshed`: one observer over the whole tile with the R2 ray fan of Franklin
  and Ray (1994): one ray from the observer to each border cell, the terrain sampled
  where each ray crosses a grid line of its major axis (there the bilinear surface is
  exactly linear between two cells), a running maximum of the elevation angle along
  the ray, and each cell read from the ray that passes closest to it. ``O(cells)``
  numpy work; it agrees with the exact line of sight on all but the cells grazing a
  horizon (measured in ``tests/planner/test_visibility.py``).

GRASS ``r.viewshed`` (Haverkort, Toma and Zhuang's sweep) is exact on cell centres but
a separate program; GDAL's ``GDALViewshedGenerate`` (Wang et al. 2000 reference planes)
works on one observer at a time through a file. Neither takes many observers to many
arbitrary points, which is what grading a route needs, and the ray fan is fast enough
in numpy (``tests/benchmarks/bench_exposure.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from planner.errors import InvalidInputError, PointOffTerrainError
from planner.mesh import block_average
from planner.types import BoolArray, FloatArray, Mesh, Terrain, fill_nodata, frozen_copy

__all__ = [
    "EARTH_RADIUS_M",
    "Observer",
    "RouteExposure",
    "SightGrid",
    "SightOptions",
    "Viewshed",
    "bilinear",
    "exposure_of_route",
    "line_of_sight",
    "observer_points",
    "seen_fraction",
    "viewshed",
    "visibility_index",
]

EARTH_RADIUS_M = 6_378_137.0
"""Radius of the sphere behind the curvature correction (WGS84 semi-major axis, as GDAL)."""

_POLY_DEGREE = 3  # a cubic maps the demo's lon/lat grid to the local frame within 0.07 mm
_MAX_GRID_CELLS = 16_000_000  # a TIN sampled for sight lines: at most 4000 x 4000 cells
_PAIR_CHUNK = 3_000_000  # breakpoints evaluated at once by line_of_sight (memory bound)
_INDEX_BATCH_CELLS = 2_000_000  # window cells the visibility index runs through at once
_RAYS_PER_CELL = 1.0  # fan rays per border cell (R2): a cell reads a ray within half a cell
_WINDOW_CELLS = 32  # sight lines are walked in windows this long, leaving at the first block


@dataclass(frozen=True)
class Observer:
    """Somebody who may see the vehicle.

    Attributes
    ----------
    xy_m : (float, float)
        Local ENU position, metres.
    eye_m : float
        Eye (or sensor) height above the ground, metres.
    range_m : float or None
        Farthest horizontal distance at which the observer can see the vehicle, metres;
        None: unlimited (the tile's edge).
    label : str
        Name for reports (``"observer 1"`` when not given).
    """

    xy_m: tuple[float, float]
    eye_m: float = 2.0
    range_m: float | None = None
    label: str = ""

    def __post_init__(self) -> None:
        xy = tuple(float(v) for v in self.xy_m)
        if len(xy) != 2 or not np.isfinite(xy).all():
            raise InvalidInputError(f"an observer needs two finite coordinates, got {self.xy_m}")
        object.__setattr__(self, "xy_m", xy)
        if not (np.isfinite(self.eye_m) and 0.0 <= self.eye_m <= 10_000.0):
            raise InvalidInputError(f"observer eye height must be 0-10000 m, got {self.eye_m}")
        if self.range_m is not None and not (np.isfinite(self.range_m) and self.range_m > 0):
            raise InvalidInputError(f"observer range must be positive, got {self.range_m}")


@dataclass(frozen=True)
class SightOptions:
    """How a sight line is drawn.

    Attributes
    ----------
    target_m : float
        Height above the ground of what is seen (the vehicle), metres.
    curvature_coefficient : float
        GDAL's curvature coefficient ``1 - k`` (0: flat Earth, the default; 0.85714:
        curvature with visible-light refraction; 1: curvature without refraction).
    """

    target_m: float = 2.0
    curvature_coefficient: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.target_m) and 0.0 <= self.target_m <= 10_000.0):
            raise InvalidInputError(f"target height must be 0-10000 m, got {self.target_m}")
        if not (0.0 <= self.curvature_coefficient <= 1.0):
            raise InvalidInputError(
                f"curvature coefficient must be 0-1, got {self.curvature_coefficient}"
            )


# -- the height grid ---------------------------------------------------------------------


def _monomials(u: FloatArray, v: FloatArray) -> FloatArray:
    """(N, K) monomials ``u**i v**j`` with ``i + j <= _POLY_DEGREE``."""
    cols = [u**i * v**j for i in range(_POLY_DEGREE + 1) for j in range(_POLY_DEGREE + 1 - i)]
    return np.column_stack(cols)


def _fit_map(src: FloatArray, dst: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Least-squares cubic map `src` (N, 2) -> `dst` (N, 2); returns (norm (4,), coef (K, 2))."""
    centre = src.mean(axis=0)
    spread = np.maximum(src.std(axis=0), 1e-12)
    norm = np.concatenate([centre, spread])
    design = _monomials(*((src - centre) / spread).T)
    coef = np.linalg.lstsq(design, dst, rcond=None)[0]
    return norm, np.asarray(coef, dtype=np.float64)


def _apply_map(norm: FloatArray, coef: FloatArray, points: FloatArray) -> FloatArray:
    u = (points[:, 0] - norm[0]) / norm[2]
    v = (points[:, 1] - norm[1]) / norm[3]
    return np.asarray(_monomials(u, v) @ coef, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class SightGrid:
    """Raw terrain heights on a raster, for sight lines.

    Attributes
    ----------
    z_m : ndarray of shape (H, W), float64
        Raw (unsmoothed) source heights, metres; no-data cells hold a neutral fill.
    valid : ndarray of shape (H, W), bool
        True where the source has data. Sight lines pass over no-data cells at the fill
        height; observers and targets on them are refused or unseen.
    to_index : ndarray of shape (4 + 2K,), float64
        Cubic map from local ENU ``(x, y)`` metres to fractional ``(col, row)``:
        normalisation (centre, spread) then the ``(K, 2)`` coefficients, flattened.
    to_local : ndarray of shape (4 + 2K,), float64
        The inverse map, ``(col, row)`` to ``(x, y)``.
    """

    z_m: FloatArray
    valid: BoolArray
    to_index: FloatArray
    to_local: FloatArray
    _cell_m: tuple[float, float] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        z = frozen_copy(self.z_m, np.float64, (None, None), "z_m")
        if min(z.shape) < 2:
            raise InvalidInputError(f"a sight grid needs at least 2 x 2 cells, got {z.shape}")
        object.__setattr__(self, "z_m", z)
        object.__setattr__(self, "valid", frozen_copy(self.valid, np.bool_, z.shape, "valid"))
        for name in ("to_index", "to_local"):
            object.__setattr__(
                self, name, frozen_copy(getattr(self, name), np.float64, (None,), name)
            )
            if getattr(self, name).size != 4 + 2 * _monomials(np.zeros(1), np.zeros(1)).shape[1]:
                raise InvalidInputError(f"{name} has the wrong number of coefficients")
        h, w = z.shape
        rc = np.array([[h / 2, w / 2], [h / 2, w / 2 + 1], [h / 2 + 1, w / 2]])
        xy = self.local_of(rc)
        cell = (float(np.hypot(*(xy[2] - xy[0]))), float(np.hypot(*(xy[1] - xy[0]))))
        if not (cell[0] > 0 and cell[1] > 0):
            raise InvalidInputError("a sight grid's cells must have a positive size")
        object.__setattr__(self, "_cell_m", cell)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) cells."""
        h, w = self.z_m.shape
        return int(h), int(w)

    @property
    def cell_m(self) -> tuple[float, float]:
        """(row step, column step) in metres at the tile centre."""
        return self._cell_m

    @classmethod
    def from_positions(
        cls, z_m: FloatArray, valid: BoolArray, x_m: FloatArray, y_m: FloatArray
    ) -> SightGrid:
        """Build from cell heights and cell-centre positions, all (H, W)."""
        h, w = np.shape(z_m)
        step = max(1, int(np.ceil(np.sqrt(h * w / 40_000))))  # ~200 x 200 fit points
        rs = np.unique(np.append(np.arange(0, h, step), h - 1))
        cs = np.unique(np.append(np.arange(0, w, step), w - 1))
        rr, cc = np.meshgrid(rs, cs, indexing="ij")
        r, c = rr.ravel(), cc.ravel()
        rc = np.column_stack([c, r]).astype(np.float64)
        xy = np.column_stack([np.asarray(x_m)[r, c], np.asarray(y_m)[r, c]])
        inv_norm, inv = _fit_map(xy, rc)
        fwd_norm, fwd = _fit_map(rc, xy)
        return cls(
            z_m=np.asarray(z_m, dtype=np.float64),
            valid=np.asarray(valid, dtype=bool),
            to_index=np.concatenate([inv_norm, inv.ravel()]),
            to_local=np.concatenate([fwd_norm, fwd.ravel()]),
        )

    @classmethod
    def from_terrain(cls, terrain: Terrain) -> SightGrid:
        """Build from the raster's own cells and heights."""
        return cls.from_positions(terrain.elevation_m, terrain.valid, terrain.x_m, terrain.y_m)

    @classmethod
    def from_mesh(cls, mesh: Mesh) -> SightGrid:
        """Build a grid of the mesh's raw heights.

        A full grid gives back its raster exactly. A simplified TIN of a raster gives
        the raster's cells with heights interpolated on the TIN (pass the raster itself,
        :meth:`from_terrain`, where it is at hand); a TIN from a file is sampled at its
        median edge length.
        """
        from planner.locate import SurfaceLocator

        if mesh.vertex_cell is not None and mesh.grid_shape is not None:
            h, w = mesh.grid_shape
            rows, cols = mesh.vertex_cell // w, mesh.vertex_cell % w
            design = np.column_stack([cols, rows, np.ones(len(rows))]).astype(np.float64)
            affine = np.linalg.lstsq(design, mesh.vertices[:, :2], rcond=None)[0]
            grid = np.indices((h, w), dtype=np.float64)
            gx = affine[0, 0] * grid[1] + affine[1, 0] * grid[0] + affine[2, 0]
            gy = affine[0, 1] * grid[1] + affine[1, 1] * grid[0] + affine[2, 1]
            z = np.zeros(h * w)
            valid = np.zeros(h * w, dtype=bool)
            if mesh.n_vertices > 0.5 * h * w:
                # a full grid (or one with holes): every valid cell is a vertex
                gx.ravel()[mesh.vertex_cell] = mesh.vertices[:, 0]
                gy.ravel()[mesh.vertex_cell] = mesh.vertices[:, 1]
                z[mesh.vertex_cell] = mesh.raw_z_m
                valid[mesh.vertex_cell] = True
            else:
                points = np.column_stack([gx.ravel(), gy.ravel()])
                z = SurfaceLocator(mesh).interpolate(mesh.raw_z_m, points)
                valid = np.isfinite(z)
                z[mesh.vertex_cell] = mesh.raw_z_m
                valid[mesh.vertex_cell] = True
            return cls.from_positions(
                fill_nodata(z.reshape(h, w), valid.reshape(h, w)), valid.reshape(h, w), gx, gy
            )
        lo, hi = mesh.vertices[:, :2].min(axis=0), mesh.vertices[:, :2].max(axis=0)
        step = max(mesh.median_plan_edge_m, float(np.sqrt(np.prod(hi - lo) / _MAX_GRID_CELLS)))
        xs = np.arange(lo[0], hi[0] + 0.5 * step, step)
        ys = np.arange(hi[1], lo[1] - 0.5 * step, -step)  # row 0 at the north edge
        gx, gy = np.meshgrid(xs, ys)
        z = SurfaceLocator(mesh).interpolate(
            mesh.raw_z_m, np.column_stack([gx.ravel(), gy.ravel()])
        )
        valid = np.isfinite(z).reshape(gx.shape)
        if not valid.any():
            raise InvalidInputError("the mesh covers no cell of its sight grid")
        return cls.from_positions(fill_nodata(z.reshape(gx.shape), valid), valid, gx, gy)

    def index_of(self, xy_m: FloatArray) -> FloatArray:
        """(N, 2) fractional ``(row, col)`` of local ENU points `xy_m` (N, 2)."""
        k = (self.to_index.size - 4) // 2
        cr = _apply_map(self.to_index[:4], self.to_index[4:].reshape(k, 2), np.atleast_2d(xy_m))
        return np.asarray(cr[:, ::-1], dtype=np.float64)

    def local_of(self, rc: FloatArray) -> FloatArray:
        """(N, 2) local ENU ``(x, y)`` metres of fractional ``(row, col)`` `rc` (N, 2)."""
        k = (self.to_local.size - 4) // 2
        rc = np.atleast_2d(np.asarray(rc, dtype=np.float64))
        return _apply_map(self.to_local[:4], self.to_local[4:].reshape(k, 2), rc[:, ::-1])

    def inside(self, rc: FloatArray) -> BoolArray:
        """(N,) True where fractional ``(row, col)`` lie on the grid and on valid data."""
        rc = np.atleast_2d(rc)
        h, w = self.shape
        ok = (rc[:, 0] >= -0.5) & (rc[:, 0] <= h - 0.5) & (rc[:, 1] >= -0.5) & (rc[:, 1] <= w - 0.5)
        r = np.clip(np.rint(rc[:, 0]), 0, h - 1).astype(np.int64)
        c = np.clip(np.rint(rc[:, 1]), 0, w - 1).astype(np.int64)
        return np.asarray(ok & self.valid[r, c], dtype=bool)

    def height_at(self, rc: FloatArray) -> FloatArray:
        """(N,) bilinear height at fractional ``(row, col)`` (clamped to the grid), metres."""
        rc = np.atleast_2d(rc)
        return bilinear(self.z_m, rc[:, 0], rc[:, 1])


def bilinear(z: FloatArray, r: FloatArray, c: FloatArray) -> FloatArray:
    """Return `z` (H, W) interpolated bilinearly at fractional rows `r`, columns `c`.

    `r` and `c` broadcast together (any shape, scalars too); the result has their shape,
    float64 whatever the dtype of `z`. Rows and columns are clamped to the grid.
    ``scipy.ndimage.map_coordinates`` at order 1 reads the four corners and blends them in
    one compiled pass: twice as fast as the dozen numpy passes over every point it
    replaced, on the long sight lines that dominate the cost, and equal to them to 1e-12
    relative.
    """
    z = np.asarray(z, dtype=np.float64)
    h, w = z.shape
    rows, cols = np.broadcast_arrays(np.asarray(r, np.float64), np.asarray(c, np.float64))
    shape = rows.shape
    coords = np.stack([np.clip(rows, 0.0, h - 1.0).ravel(), np.clip(cols, 0.0, w - 1.0).ravel()])
    out = ndimage.map_coordinates(z, coords, order=1, mode="nearest", prefilter=False)
    return np.asarray(out, dtype=np.float64).reshape(shape)


# -- exact line of sight -----------------------------------------------------------------


def observer_points(grid: SightGrid, observers: tuple[Observer, ...]) -> FloatArray:
    """(M, 2) fractional (row, col) of `observers`; refuses any off the tile or on no-data."""
    if not observers:
        return np.zeros((0, 2))
    rc = grid.index_of(np.array([o.xy_m for o in observers]))
    ok = grid.inside(rc)
    for i in np.flatnonzero(~ok):
        o = observers[int(i)]
        raise PointOffTerrainError(o.label or f"observer {i + 1}", *o.xy_m)
    return rc


def line_of_sight(
    grid: SightGrid,
    observers: tuple[Observer, ...],
    targets_xy_m: FloatArray,
    options: SightOptions | None = None,
) -> BoolArray:
    """Return which observer sees which target, exactly for the bilinear surface.

    Parameters
    ----------
    grid : SightGrid
    observers : tuple of Observer
        M observers; each sees from ``eye_m`` above the ground at its position, up to
        its ``range_m``.
    targets_xy_m : ndarray of shape (N, 2), float64
        Local ENU positions of what is seen, metres; it stands ``options.target_m``
        above the ground there.
    options : SightOptions, optional

    Returns
    -------
    ndarray of shape (M, N), bool
        True where the straight segment from eye to target clears the terrain. Targets
        off the grid or on no-data are never seen.

    Raises
    ------
    PointOffTerrainError
        An observer lies off the grid or on no-data.
    """
    options = options or SightOptions()
    targets = np.asarray(targets_xy_m, dtype=np.float64).reshape(-1, 2)
    obs_rc = observer_points(grid, observers)
    m, n = len(observers), len(targets)
    seen = np.zeros((m, n), dtype=bool)
    if m == 0 or n == 0:
        return seen
    tgt_rc = grid.index_of(targets)
    tgt_ok = grid.inside(tgt_rc)
    obs_xy = np.array([o.xy_m for o in observers])
    obs_z = grid.height_at(obs_rc) + np.array([o.eye_m for o in observers])
    tgt_z = grid.height_at(tgt_rc) + options.target_m
    ranges = np.array([np.inf if o.range_m is None else o.range_m for o in observers])
    dist = np.hypot(
        obs_xy[:, None, 0] - targets[None, :, 0], obs_xy[:, None, 1] - targets[None, :, 1]
    )
    todo = tgt_ok[None, :] & (dist <= ranges[:, None])
    oi, ti = np.nonzero(todo)
    if not oi.size:
        return seen
    span = np.abs(tgt_rc[ti] - obs_rc[oi]).sum(axis=1) + 3.0  # breakpoints per pair
    # pairs in (observer, target) order: neighbouring sight lines read neighbouring
    # cells, which keeps the gathers in cache; a chunk is padded to its longest span
    order = np.arange(len(oi))
    start = 0
    while start < len(order):
        longest = np.maximum.accumulate(span[start:])
        sizes = np.arange(1, len(order) - start + 1) * longest
        stop = start + max(1, int(np.searchsorted(sizes, _PAIR_CHUNK, side="right")))
        idx = order[start:stop]
        o, t = oi[idx], ti[idx]
        seen[o, t] = _clear(
            grid,
            obs_rc[o],
            obs_z[o],
            tgt_rc[t],
            tgt_z[t],
            dist[o, t],
            options.curvature_coefficient,
        )
        start = stop
    return seen


def _clear(
    grid: SightGrid,
    a: FloatArray,
    za: FloatArray,
    b: FloatArray,
    zb: FloatArray,
    dist_m: FloatArray,
    curvature: float,
) -> BoolArray:
    """(P,) True where the segment a -> b (index space, heights za, zb) clears the terrain.

    ``a, b`` are (P, 2) fractional (row, col); ``dist_m`` (P,) horizontal lengths. The
    segments are walked from the observer in windows of :data:`_WINDOW_CELLS` cells and
    a pair leaves the walk at its first blocked window: most long sight lines over
    rough ground are blocked within a few windows, so the cost follows what is seen.
    """
    delta = b - a
    windows = np.maximum(np.ceil(np.abs(delta).max(axis=1) / _WINDOW_CELLS), 1).astype(np.int64)
    drop = curvature * dist_m**2 / (2.0 * EARTH_RADIUS_M)  # curvature drop at the target
    clear = np.ones(len(a), dtype=bool)
    for k in range(int(windows.max(initial=0))):
        act = np.flatnonzero(clear & (k < windows))
        if not act.size:
            break
        n = windows[act].astype(np.float64)
        clear[act] = _window_clear(
            grid, a[act], delta[act], za[act], zb[act], drop[act], k / n, (k + 1) / n
        )
    return clear


def _window_clear(
    grid: SightGrid,
    a: FloatArray,
    delta: FloatArray,
    za: FloatArray,
    zb: FloatArray,
    drop: FloatArray,
    t0: FloatArray,
    t1: FloatArray,
) -> BoolArray:
    """(P,) True where the segments clear the terrain for parameters in [t0, t1] (P,)."""
    # parameters where the segment crosses integer rows or columns (cell boundaries)
    params = [t0[:, None], t1[:, None]]
    for axis in (0, 1):
        p0 = a[:, axis] + t0 * delta[:, axis]
        p1 = a[:, axis] + t1 * delta[:, axis]
        lo, hi = np.minimum(p0, p1), np.maximum(p0, p1)
        first = np.floor(lo) + 1.0
        count = np.maximum(np.ceil(hi) - first, 0.0).astype(np.int64)
        k = int(count.max(initial=0))
        if k == 0:
            continue
        lines = first[:, None] + np.arange(k)[None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (lines - a[:, axis : axis + 1]) / delta[:, axis : axis + 1]
        t = np.where(np.arange(k)[None, :] < count[:, None], t, t1[:, None])
        params.append(np.clip(t, t0[:, None], t1[:, None]))
    t = np.sort(np.concatenate(params, axis=1), axis=1)  # (P, K) ascending, padded with t1
    k = t.shape[1]
    # the gap (terrain minus sight line) at every breakpoint and every segment midpoint,
    # in one pass over the grid
    s = np.concatenate([t, 0.5 * (t[:, :-1] + t[:, 1:])], axis=1)
    r = a[:, :1] + s * delta[:, :1]
    c = a[:, 1:] + s * delta[:, 1:]
    ground = bilinear(grid.z_m, r, c) - drop[:, None] * s**2
    gaps = ground - (za[:, None] + s * (zb - drop - za)[:, None])
    ga, gb, gm = gaps[:, : k - 1], gaps[:, 1:k], gaps[:, k:]
    ta, tb = t[:, :-1], t[:, 1:]
    # inside a cell the gap is a quadratic in s; through (-1, ga), (0, gm), (1, gb):
    curv = 0.5 * (ga + gb) - gm
    slope = 0.5 * (gb - ga)
    with np.errstate(divide="ignore", invalid="ignore"):
        vertex = -slope / (2.0 * curv)
        top = np.where((curv < 0) & (np.abs(vertex) < 1.0), gm - slope**2 / (4.0 * curv), -np.inf)
    worst = np.maximum(np.maximum(ga, gb), np.maximum(gm, top))
    worst = np.where(tb > ta, worst, -np.inf)  # padding: empty segments
    # the endpoints themselves sit eye_m / target_m above the ground (gap < 0 there)
    return np.asarray(worst.max(axis=1) <= 1e-9, dtype=bool)


# -- viewshed of one observer ------------------------------------------------------------


def viewshed(grid: SightGrid, observer: Observer, options: SightOptions | None = None) -> BoolArray:
    """Return the cells from which `observer` sees a target standing on them.

    The R2 ray fan (see the module docstring), one observer over the whole grid.

    Returns
    -------
    ndarray of shape (H, W), bool
        True where a target ``options.target_m`` above the cell centre is in sight
        within the observer's range; False on no-data cells.

    Raises
    ------
    PointOffTerrainError
        The observer lies off the grid or on no-data.
    """
    options = options or SightOptions()
    ((ro, co),) = observer_points(grid, (observer,))
    h, w = grid.shape
    eye = float(grid.height_at(np.array([[ro, co]]))[0]) + observer.eye_m
    dy, dx = grid.cell_m
    out = np.zeros((h, w), dtype=bool)
    rows, cols = _window(ro, co, observer.range_m, grid.cell_m, grid.shape)
    out[rows, cols] = _viewshed_array(
        grid.z_m[rows, cols],
        ro - rows.start,
        co - cols.start,
        eye,
        (dy, dx),
        observer.range_m,
        options,
    )
    return out & grid.valid


def _window(
    ro: float, co: float, range_m: float | None, cell_m: tuple[float, float], shape: tuple[int, int]
) -> tuple[slice, slice]:
    """Return the rows and columns within `range_m` of (ro, co) (all of them without a range)."""
    h, w = shape
    if range_m is None:
        return slice(0, h), slice(0, w)
    # 2 % slack: the cell size is the tile centre's, a geographic grid's varies a little
    reach_r, reach_c = 1.02 * range_m / cell_m[0] + 1, 1.02 * range_m / cell_m[1] + 1
    r0, r1 = max(0, int(np.floor(ro - reach_r))), min(h, int(np.ceil(ro + reach_r)) + 1)
    c0, c1 = max(0, int(np.floor(co - reach_c))), min(w, int(np.ceil(co + reach_c)) + 1)
    if r1 - r0 < 2 or c1 - c0 < 2:  # a window of one row or column: take a neighbour too
        r0, r1 = max(0, min(r0, h - 2)), max(r1, min(h, r0 + 2))
        c0, c1 = max(0, min(c0, w - 2)), max(c1, min(w, c0 + 2))
    return slice(r0, r1), slice(c0, c1)


def _viewshed_array(
    z: FloatArray,
    ro: float,
    co: float,
    eye: float,
    cell_m: tuple[float, float],
    range_m: float | None,
    options: SightOptions,
) -> BoolArray:
    """(H, W) visibility over heights `z` from an eye at height `eye`, fractional (ro, co)."""
    seen = _viewsheds(z[None], ro, co, np.array([eye]), cell_m, range_m, options)
    return np.asarray(seen[0], dtype=bool)


def _viewsheds(
    z: FloatArray,
    ro: float,
    co: float,
    eye: FloatArray,
    cell_m: tuple[float, float],
    range_m: float | None,
    options: SightOptions,
) -> BoolArray:
    """Return the (K, H, W) visibility over K height windows `z` (K, H, W).

    The observer stands at the same fractional (ro, co) in each window, its eye at
    heights `eye` (K,) metres.

    The ray fan depends only on the geometry, so many observers share it (the
    visibility index runs thousands of same-sized windows through here at once).
    """
    k, h, w = z.shape
    dy, dx = cell_m
    out = np.zeros((k, h, w), dtype=bool)
    # four sectors, each turned so that its major axis is increasing columns
    zt = z.transpose(0, 2, 1)
    views = (
        (z, ro, co, dy, dx, "east"),
        (z[:, :, ::-1], ro, w - 1 - co, dy, dx, "west"),
        (zt, co, ro, dx, dy, "south"),
        (zt[:, :, ::-1], co, h - 1 - ro, dx, dy, "north"),
    )
    for zs, r0, c0, d_minor, d_major, turn in views:
        seen = _sector(zs, r0, c0, eye, d_minor, d_major, range_m, options)
        out |= _turn_back(seen, turn)
    ri, ci = int(np.clip(np.rint(ro), 0, h - 1)), int(np.clip(np.rint(co), 0, w - 1))
    out[:, ri, ci] = True
    return out


def _turn_back(a: BoolArray, turn: str) -> BoolArray:
    """Undo the turn (of the last two axes) that made a sector's major axis increasing columns."""
    if turn == "west":
        return a[:, :, ::-1]
    if turn == "south":
        return a.transpose(0, 2, 1)
    if turn == "north":
        return a[:, :, ::-1].transpose(0, 2, 1)
    return a


def _sector(
    z: FloatArray,
    ro: float,
    co: float,
    eye: FloatArray,
    d_row: float,
    d_col: float,
    range_m: float | None,
    options: SightOptions,
) -> BoolArray:
    """Visibility of the cells east of the observer within 45 degrees of the row axis.

    `z` is (K, H, W), `eye` (K,). Returns (K, H, W) bool, False outside the sector.
    """
    k, h, w = z.shape
    c_first = int(np.floor(co)) + 1
    seen = np.zeros((k, h, w), dtype=bool)
    if c_first > w - 1:
        return seen
    cols = np.arange(c_first, w, dtype=np.float64)  # (I,)
    dc = cols - co  # (I,) > 0
    n_rays = int(np.ceil(_RAYS_PER_CELL * dc[-1]))  # rays per sector half: the fan's density
    slopes = np.arange(-n_rays, n_rays + 1, dtype=np.float64) / n_rays  # (J,) rows per column
    # rays are only needed where they stay on the grid
    keep = (ro + slopes * dc[-1] >= -1.0) | (ro + slopes * 1.0 >= -1.0)
    keep &= (ro + slopes * dc[-1] <= h) | (ro + slopes * 1.0 <= h)
    slopes = slopes[keep]
    rows = ro + slopes[:, None] * dc[None, :]  # (J, I)
    on_grid = (rows >= 0.0) & (rows <= h - 1.0)
    rows_c = np.clip(rows, 0.0, h - 1.0)
    r0 = np.minimum(np.floor(rows_c).astype(np.int64), h - 2)
    frac = rows_c - r0
    ci = cols.astype(np.int64)[None, :]
    flat = z.reshape(k, h * w)
    at = (r0 * w + ci).ravel()  # (J I,) the cell above each ray sample, flat
    above = np.take(flat, at, axis=1).reshape(k, *rows.shape)
    below = np.take(flat, at + w, axis=1).reshape(k, *rows.shape)
    ground = above + (below - above) * frac  # (K, J, I) exact: a grid line
    run_m = dc[None, :] * np.hypot(d_col, slopes[:, None] * d_row)  # (J, I) horizontal metres
    if options.curvature_coefficient:
        ground = ground - options.curvature_coefficient * run_m**2 / (2.0 * EARTH_RADIUS_M)
    angle = (ground - eye[:, None, None]) / run_m
    if not on_grid.all():
        angle = np.where(on_grid, angle, -np.inf)
    horizon = np.empty_like(angle)  # the highest angle before each sample, exclusive
    horizon[:, :, 0] = -np.inf
    np.maximum.accumulate(angle[:, :, :-1], axis=2, out=horizon[:, :, 1:])
    # each cell reads the ray passing closest to it at its column
    cell_rows = np.arange(h, dtype=np.float64)[:, None]  # (H, 1)
    ratio = (cell_rows - ro) / dc[None, :]  # (H, I)
    in_sector = np.abs(ratio) <= 1.0
    ray = np.rint((ratio + 1.0) * n_rays).astype(np.int64)  # index into the full fan
    index = np.cumsum(keep) - 1  # full fan -> kept rays
    ray = np.where(in_sector, index[np.clip(ray, 0, len(keep) - 1)], 0)
    cell_run = np.hypot(dc[None, :] * d_col, (cell_rows - ro) * d_row)
    target = z[:, :, c_first:] + options.target_m
    if options.curvature_coefficient:
        target = target - options.curvature_coefficient * cell_run**2 / (2.0 * EARTH_RADIUS_M)
    cell_angle = (target - eye[:, None, None]) / cell_run
    pick = (ray * len(cols) + np.arange(len(cols))[None, :]).ravel()
    blocking = np.take(horizon.reshape(k, -1), pick, axis=1).reshape(cell_angle.shape)
    visible = cell_angle >= blocking
    if range_m is not None:
        in_sector &= cell_run <= range_m
    seen[:, :, c_first:] = visible & in_sector
    return seen


@dataclass(frozen=True, eq=False)
class Viewshed:
    """One observer's viewshed on a tile, as stored by a cache.

    Attributes
    ----------
    observer : Observer
    options : SightOptions
    seen : ndarray of shape (H, W), bool
        :func:`viewshed` of the observer with these options.
    """

    observer: Observer
    options: SightOptions
    seen: BoolArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "seen", frozen_copy(self.seen, np.bool_, (None, None), "seen"))


def seen_fraction(
    grid: SightGrid, observers: tuple[Observer, ...], options: SightOptions | None = None
) -> FloatArray:
    """(H, W) share of `observers` that see a target on each cell (0 without observers)."""
    total = np.zeros(grid.shape)
    for observer in observers:
        total += viewshed(grid, observer, options)
    return np.asarray(total / max(len(observers), 1), dtype=np.float64)


# -- exposure of a route -----------------------------------------------------------------


@dataclass(frozen=True)
class RouteExposure:
    """Who sees a route, where, and for how long.

    Attributes
    ----------
    seen_share : float
        Share of the route's plan length seen by at least one observer, 0-1.
    mean_observer_share : float
        Mean over observers of the share of the route each sees, 0-1 (equivalently, the
        length-weighted mean share of observers that see the vehicle).
    longest_exposed_m : float
        Longest continuous stretch seen by at least one observer, metres of plan length.
    exposed_m : float
        Total plan length seen by at least one observer, metres.
    per_observer_share : tuple of float
        The share each observer sees, in the order given.
    stretches_m : tuple of (float, float)
        The exposed stretches as (from, to) distances along the route, metres.
    samples : int
        Route samples the figures are computed on.
    """

    seen_share: float
    mean_observer_share: float
    longest_exposed_m: float
    exposed_m: float
    per_observer_share: tuple[float, ...]
    stretches_m: tuple[tuple[float, float], ...]
    samples: int

    def as_dict(self, *, per_observer: bool = True) -> dict[str, object]:
        """JSON-ready figures, rounded."""
        out: dict[str, object] = {
            "seen_share": round(self.seen_share, 4),
            "mean_observer_share": round(self.mean_observer_share, 4),
            "longest_exposed_m": round(self.longest_exposed_m, 1),
            "exposed_m": round(self.exposed_m, 1),
            "samples": self.samples,
        }
        if per_observer:
            out["per_observer_share"] = [round(s, 4) for s in self.per_observer_share]
        return out


def route_samples(xy_m: FloatArray, spacing_m: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Resample a polyline (P, 2) every `spacing_m` or less.

    Returns ``(points (S, 2), along_m (S,), weight_m (S,))``: the samples, their
    distance along the route, and the length each stands for (half of each segment
    beside it), which sums to the route's plan length.
    """
    xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    seg = np.hypot(*np.diff(xy, axis=0).T)
    pieces = np.maximum(np.ceil(seg / spacing_m).astype(np.int64), 1)
    starts = np.repeat(np.arange(len(seg)), pieces)
    frac = np.concatenate([np.arange(p) / p for p in pieces]) if len(seg) else np.zeros(0)
    points = xy[starts] + frac[:, None] * (xy[starts + 1] - xy[starts])
    points = np.vstack([points, xy[-1:]])
    along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])
    gaps = np.diff(along)
    weight = np.zeros(len(points))
    weight[:-1] += 0.5 * gaps
    weight[1:] += 0.5 * gaps
    return points, along, weight


def exposure_of_route(
    grid: SightGrid,
    observers: tuple[Observer, ...],
    route_xy_m: FloatArray,
    options: SightOptions | None = None,
    *,
    max_samples: int = 1500,
) -> RouteExposure:
    """Measure who sees a route (exact line of sight at samples along it).

    Parameters
    ----------
    grid : SightGrid
    observers : tuple of Observer
    route_xy_m : ndarray of shape (P, 2), float64
        The route in local ENU metres; the vehicle stands ``options.target_m`` above the
        ground along it.
    options : SightOptions, optional
    max_samples : int
        The route is sampled every source cell, or coarser so that it has at most this
        many samples (a route of more vertices is resampled by length).
    """
    xy = np.asarray(route_xy_m, dtype=np.float64).reshape(-1, 2)
    length = float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0
    spacing = max(min(grid.cell_m), length / max(max_samples - 1, 1), 1e-6)
    points, along, weight = route_samples(xy, spacing)
    if len(points) > max_samples:  # a route of many short segments: resample by length
        target = np.linspace(0.0, along[-1], max_samples)
        dense = np.column_stack(
            [np.interp(target, along, points[:, 0]), np.interp(target, along, points[:, 1])]
        )
        points, along, weight = route_samples(dense, np.inf)
    seen = line_of_sight(grid, observers, points, options)  # (M, S)
    total = float(weight.sum())
    if not observers or total <= 0:
        return RouteExposure(0.0, 0.0, 0.0, 0.0, tuple(0.0 for _ in observers), (), len(points))
    any_seen = np.asarray(seen.any(axis=0), dtype=bool)
    per_observer = (seen * weight[None, :]).sum(axis=1) / total
    stretches = _runs(any_seen, along)
    return RouteExposure(
        seen_share=float((weight * any_seen).sum() / total),
        mean_observer_share=float(per_observer.mean()),
        longest_exposed_m=max((b - a for a, b in stretches), default=0.0),
        exposed_m=float((weight * any_seen).sum()),
        per_observer_share=tuple(float(s) for s in per_observer),
        stretches_m=stretches,
        samples=len(points),
    )


def _runs(flags: BoolArray, along: FloatArray) -> tuple[tuple[float, float], ...]:
    """(from, to) along-route metres of each run of True samples (each sample's own share)."""
    if not flags.any():
        return ()
    edges = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    first, last = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    lo = along[first] - np.where(
        first > 0, 0.5 * (along[first] - along[np.maximum(first - 1, 0)]), 0.0
    )
    top = len(along) - 1
    hi = along[last] + np.where(
        last < top, 0.5 * (along[np.minimum(last + 1, top)] - along[last]), 0.0
    )
    return tuple((float(a), float(b)) for a, b in zip(lo, hi, strict=True))


def visibility_index(
    grid: SightGrid,
    *,
    range_m: float,
    eye_m: float,
    options: SightOptions | None = None,
    spacing_m: float | None = None,
    min_observers: int = 64,
    window_cells: int = 24,
) -> FloatArray:
    """Return how visible each cell is to somebody standing anywhere near it, (H, W) 0-1.

    A cumulative viewshed (the "visibility index" of GIS practice): observers stand on
    a regular lattice of valid cells, every `spacing_m` (default ``range_m / 4``: about
    50 observers within range of each cell, at least `min_observers` on the tile), each
    with `eye_m` and `range_m`; a cell's index is the share of the lattice observers
    within range of it that see a target on it. With equal eye and target heights sight
    is symmetric, so it is also the share of the ground around the cell it overlooks.

    The lattice's viewsheds run on heights block-averaged so that the range spans at
    most about `window_cells` cells (a fixed cost per observer whatever the DEM's
    resolution), and the index is interpolated back onto the grid: it is a field for a
    cost, not a grade (grades use :func:`line_of_sight` on the raw cells).
    """
    options = options or SightOptions()
    h, w = grid.shape
    dy, dx = grid.cell_m
    extent = float(np.hypot(h * dy, w * dx))
    reach = min(range_m, extent)
    factor = max(1, int(reach / (window_cells * max(dy, dx))))
    z, valid = _block_mean(grid.z_m, grid.valid, factor)
    cell = (dy * factor, dx * factor)
    area = float(grid.valid.sum()) * dy * dx
    spacing = min(spacing_m or range_m / 4.0, float(np.sqrt(area / max(min_observers, 1))))
    coarse = _index_on(z, valid, cell, range_m, eye_m, spacing, options)
    if factor == 1:
        index = coarse
    else:
        # block (i, j) covers fine cells i f .. i f + f - 1: its centre sits at i f + (f - 1) / 2
        rows = (np.arange(h, dtype=np.float64) - 0.5 * (factor - 1)) / factor
        cols = (np.arange(w, dtype=np.float64) - 0.5 * (factor - 1)) / factor
        rr, cc = np.meshgrid(rows, cols, indexing="ij")
        # interpolate between valid blocks only: no-data blocks are not hidden ground
        ok = valid.astype(np.float64)
        weight = bilinear(ok, rr, cc)
        index = np.where(weight > 0, bilinear(coarse * ok, rr, cc) / np.maximum(weight, 1e-12), 0.0)
    return np.asarray(np.where(grid.valid, index, 0.0), dtype=np.float64)


def _block_mean(z: FloatArray, valid: BoolArray, factor: int) -> tuple[FloatArray, BoolArray]:
    """Heights averaged over `factor` x `factor` blocks of valid cells (edge blocks padded)."""
    if factor == 1:
        return z, valid
    h, w = z.shape
    pad = ((0, -h % factor), (0, -w % factor))
    share = block_average(np.pad(valid, pad).astype(np.float64), factor)  # valid share
    total = block_average(np.pad(np.where(valid, z, 0.0), pad), factor)
    ok = share > 0
    mean = np.where(ok, total / np.maximum(share, 1e-12), 0.0)
    return fill_nodata(mean, ok), ok


def _index_on(
    z: FloatArray,
    valid: BoolArray,
    cell_m: tuple[float, float],
    range_m: float,
    eye_m: float,
    spacing_m: float,
    options: SightOptions,
) -> FloatArray:
    """Return the visibility index of heights `z` (H, W) on cells of `cell_m` metres."""
    h, w = z.shape
    dy, dx = cell_m
    step_r, step_c = max(1, round(spacing_m / dy)), max(1, round(spacing_m / dx))
    rr, cc = np.meshgrid(
        np.arange(step_r // 2, h, step_r), np.arange(step_c // 2, w, step_c), indexing="ij"
    )
    ok = valid[rr, cc]
    rr, cc = rr[ok], cc[ok]
    # every observer gets the same window, centred on it, over heights padded far below
    # the terrain (padding never blocks a sight line and is never counted)
    nr = min(int(np.ceil(range_m / dy)) + 1, h)
    nc = min(int(np.ceil(range_m / dx)) + 1, w)
    zp = np.pad(z, ((nr, nr), (nc, nc)), constant_values=float(z.min()) - 1e5)
    wr = (np.arange(2 * nr + 1) - nr)[:, None] * dy
    wc = (np.arange(2 * nc + 1) - nc)[None, :] * dx
    disc = wr**2 + wc**2 <= range_m**2
    windows = np.lib.stride_tricks.sliding_window_view(zp, (2 * nr + 1, 2 * nc + 1))
    seen = np.zeros(zp.shape, dtype=np.float64)
    reach = np.zeros(zp.shape, dtype=np.float64)
    batch = max(1, _INDEX_BATCH_CELLS // disc.size)
    for first in range(0, len(rr), batch):
        r, c = rr[first : first + batch], cc[first : first + batch]
        vis = _viewsheds(
            windows[r, c], float(nr), float(nc), z[r, c] + eye_m, cell_m, range_m, options
        )
        for k in range(len(r)):  # windows overlap: add them one by one
            rs = slice(r[k], r[k] + 2 * nr + 1)
            cs = slice(c[k], c[k] + 2 * nc + 1)
            seen[rs, cs] += vis[k]
            reach[rs, cs] += disc
    seen, reach = seen[nr:-nr, nc:-nc], reach[nr:-nr, nc:-nc]
    reach = np.where(valid, reach, 0.0)
    return np.asarray(np.where(reach > 0, seen / np.maximum(reach, 1.0), 0.0), dtype=np.float64)
