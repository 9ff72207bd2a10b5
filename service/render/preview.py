"""Pictures of a plan: hillshaded terrain, ridge and valley lines, the path, its profile.

:func:`render_preview` draws one PNG with matplotlib's object API (``Figure`` and the Agg
canvas, never ``pyplot``: no global figure state, safe in threads and worker processes):

- a map in the tile's local ENU frame (axes in km from the tile centre, so the scale bar
  and every distance are true; the longitude/latitude of the corners are printed in the
  corners, since a transverse Mercator grid has no straight lon/lat graticule worth
  drawing at this scale). The frame is a transverse Mercator projection tangent at the
  tile centre (:mod:`planner.geo`), so grid north is true north to within
  ``dlon * sin(lat)`` (< 0.1 degree anywhere on a 30 km tile) and the north arrow points up;
- a side panel with the legend, the elevation colour ramp and the report's key figures;
- the elevation profile of the path under the map, with the straight line's and the
  shortest path's for comparison.

:func:`terrain_image` renders the same hillshade alone on a regular longitude/latitude
grid, for the operator web page (which draws GeoJSON in lon/lat over it).
"""

from __future__ import annotations

import io
import math
import textwrap
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colorbar import ColorbarBase
from matplotlib.colors import LightSource, LinearSegmentedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties
from matplotlib.lines import Line2D
from matplotlib.patches import FancyArrow
from matplotlib.patheffects import Normal, Stroke, withStroke
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar  # type: ignore[import-untyped]
from scipy.ndimage import gaussian_filter, map_coordinates

from mavlink import Command, Frame
from planner.errors import MissingCRSError
from planner.pipeline import TerrainModel
from planner.pipeline_types import PlannedPath, PlanRequest
from planner.tactics import tactic_spec
from planner.types import FloatArray, Mesh, Terrain, fill_nodata
from planner.visibility import Observer, RouteExposure, SightOptions

# Colours: ridges red and valleys blue as in the paper's figures; the path in its tactic's
# colour (planner.tactics) with a black casing, so it reads on the ramp and on white.
RIDGE_COLOUR = "#d7191c"
VALLEY_COLOUR = "#1f5fd6"
PATH_CASING = "#111111"
START_COLOUR = "#00c853"
GOAL_COLOUR = "#ffffff"
RALLY_COLOUR = "#ffb300"
STRAIGHT_COLOUR = "#222222"
SHORTEST_COLOUR = "#7b3294"
NODATA_COLOUR = "#d9d9d9"
EXPOSED_COLOUR = "#ff3d00"  # stretches an observer sees: on the path and the profile
FLIGHT_COLOUR = "#00838f"  # an aircraft's flown altitude (teal: apart from the baselines)
CLEARANCE_COLOUR = "#78909c"  # terrain + the asked clearance under it


@dataclass(frozen=True)
class FlightProfile:
    """An aircraft mission's altitude along the planned path, for the profile panel.

    Attributes
    ----------
    altitude_m : ndarray of shape (P,), float64
        Altitude flown over each path point (the mission's legs), in the path's datum.
    clearance_m : float
        The asked height above the terrain, metres.
    """

    altitude_m: FloatArray
    clearance_m: float


OBSERVER_COLOUR = "#ff3d00"
RANDOM_OBSERVER_COLOUR = "#555555"

# Hypsometric ramp for land (no sea blue: every tile here is land): low greens, tan, brown, snow.
ELEVATION_CMAP = LinearSegmentedColormap.from_list(
    "ridgevalley_land",
    ["#3f7d3a", "#8fb56a", "#e3d9a0", "#c79a63", "#9b6a43", "#f2eee8"],
)

MAP_MAX_PX = 900
"""Longest side of the rendered hillshade, pixels: big tiles are downsampled to this."""


@dataclass(frozen=True)
class ElevationGrid:
    """Terrain heights resampled on a regular north-up grid of the local frame.

    Attributes
    ----------
    z_m : ndarray of shape (h, w), float64
        Source elevation in metres, row 0 at the north edge; NaN where there is no data.
    x_m : ndarray of shape (w,), float64
        Local ENU x of each column centre, metres (increasing).
    y_m : ndarray of shape (h,), float64
        Local ENU y of each row centre, metres (decreasing: row 0 is north).
    cell_m : float
        Grid spacing, metres (the same along x and y).
    """

    z_m: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    cell_m: float

    @property
    def extent_km(self) -> tuple[float, float, float, float]:
        """(left, right, bottom, top) of the cell edges in km, for ``imshow``."""
        h = 0.5 * self.cell_m
        return (
            (self.x_m[0] - h) / 1000,
            (self.x_m[-1] + h) / 1000,
            (self.y_m[-1] - h) / 1000,
            (self.y_m[0] + h) / 1000,
        )


def elevation_grid(mesh: Mesh, *, max_px: int = MAP_MAX_PX) -> ElevationGrid:
    """Resample the mesh's source heights on a regular north-up local grid.

    The grid spacing is the source cell size, or coarser so that the longer side has at
    most `max_px` cells (the picture cannot show more, and shading fewer cells is fast).
    A grid mesh is sampled on its source raster (bilinear, fast); a TIN by point location.
    """
    lo, hi = mesh.vertices[:, :2].min(axis=0), mesh.vertices[:, :2].max(axis=0)
    raster = _SourceRaster.of(mesh)
    native_m = raster.cell_m if raster is not None else float(np.median(mesh.edge_lengths_m))
    cell_m = max(native_m, float(np.max(hi - lo)) / max_px)
    x = np.arange(lo[0], hi[0] + 0.5 * cell_m, cell_m)
    y = np.arange(hi[1], lo[1] - 0.5 * cell_m, -cell_m)
    gx, gy = (v.ravel() for v in np.meshgrid(x, y))
    if raster is not None:
        z = raster.sample(gx, gy, smooth_cells=0.4 * cell_m / native_m)
    else:
        from planner.locate import SurfaceLocator

        z = SurfaceLocator(mesh).interpolate(mesh.raw_z_m, np.column_stack([gx, gy]))
    return ElevationGrid(z_m=z.reshape(len(y), len(x)), x_m=x, y_m=y, cell_m=cell_m)


@dataclass(frozen=True)
class _SourceRaster:
    """The (H, W) source raster of a grid mesh or terrain and its affine link to (x, y).

    The source grid maps onto the local frame by an affine transform to well under a
    cell (a projected grid differs from the local transverse Mercator by a rotation of
    under a degree and a scale change of about 1e-4 across a tile; a lon/lat grid by a
    slow curvature), so one least-squares fit of (col, row) against (x, y) locates any
    point in the raster.
    """

    z_m: FloatArray  # (H, W), NaN-free (no-data filled with the nearest height)
    valid: Any  # (H, W) bool
    coef: FloatArray  # (3, 2): [x, y, 1] @ coef = [col, row]

    @classmethod
    def of(cls, source: Terrain | Mesh) -> _SourceRaster | None:
        if isinstance(source, Terrain):
            h, w = source.shape
            rows, cols = np.indices((h, w)).reshape(2, -1)
            x, y = source.x_m.ravel(), source.y_m.ravel()
            return cls._fit(source.elevation_m, source.valid, x, y, rows, cols)
        if source.vertex_cell is None or source.grid_shape is None:
            return None
        h, w = source.grid_shape
        z = np.full(h * w, np.nan)
        z[source.vertex_cell] = source.raw_z_m
        valid = np.isfinite(z).reshape(h, w)
        rows, cols = np.divmod(source.vertex_cell, w)
        filled = fill_nodata(np.nan_to_num(z.reshape(h, w)), valid)
        x, y = source.vertices[:, 0], source.vertices[:, 1]
        return cls._fit(filled, valid, x, y, rows, cols)

    @classmethod
    def _fit(
        cls, z: FloatArray, valid: Any, x: FloatArray, y: FloatArray, rows: Any, cols: Any
    ) -> _SourceRaster:
        step = max(1, len(x) // 200_000)  # an affine fit needs few points: keep it fast
        design = np.column_stack([x[::step], y[::step], np.ones_like(x[::step])])
        target = np.column_stack([cols[::step], rows[::step]]).astype(np.float64)
        coef, *_ = np.linalg.lstsq(design, target, rcond=None)
        return cls(z_m=z, valid=valid, coef=np.asarray(coef, dtype=np.float64))

    @property
    def cell_m(self) -> float:
        """Side of a source cell, metres (square root of its area)."""
        return float(np.sqrt(1.0 / abs(np.linalg.det(self.coef[:2]))))

    def sample(self, x_m: FloatArray, y_m: FloatArray, *, smooth_cells: float = 0.0) -> FloatArray:
        """Bilinear heights at local points (flat arrays), NaN off the data.

        `smooth_cells` > 0.6 low-passes the raster first (Gaussian sigma in cells), so that
        a downsampled picture does not alias.
        """
        pts = np.column_stack([x_m, y_m, np.ones_like(x_m)]) @ self.coef
        where = [pts[:, 1], pts[:, 0]]
        z = self.z_m
        if smooth_cells > 0.6:
            z = gaussian_filter(z, smooth_cells, mode="nearest")
        values = map_coordinates(z, where, order=1, mode="nearest")
        inside = map_coordinates(self.valid.astype(np.float64), where, order=1, cval=0.0) > 0.5
        return np.where(inside, values, np.nan)


def _ramp_range(z_m: FloatArray) -> tuple[float, float]:
    """Heights at the ends of the colour ramp: the 1st and 99.5th percentiles, metres."""
    ok = z_m[np.isfinite(z_m)]
    if not ok.size:
        return 0.0, 1.0
    lo, hi = float(np.percentile(ok, 1)), float(np.percentile(ok, 99.5))
    return lo, max(hi, lo + 1.0)


def shade(grid: ElevationGrid) -> Any:
    """RGBA hillshade (h, w, 4) float in [0, 1]: light from the north-west, colour by height.

    No-data cells are transparent.
    """
    z = grid.z_m
    ok = np.isfinite(z)
    if not ok.any():
        return np.zeros((*z.shape, 4))
    lo, hi = _ramp_range(z)
    filled = np.where(ok, z, np.nanmin(z))
    light = LightSource(azdeg=315, altdeg=40)
    # relief exaggeration grows on gentle tiles so they still read; steep ones stay at ~1.5
    relief = max(float(np.nanpercentile(z, 99) - np.nanpercentile(z, 1)), 1.0)
    extent = grid.cell_m * max(z.shape)
    vert_exag = float(np.clip(0.08 * extent / relief, 1.5, 6.0))
    rgba = light.shade(
        filled,
        cmap=ELEVATION_CMAP,
        norm=Normalize(lo, hi, clip=True),
        blend_mode="soft",
        vert_exag=vert_exag,
        dx=grid.cell_m,
        dy=grid.cell_m,
    )
    rgba[..., 3] = ok
    return rgba


def _profile(xyz_m: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(distance along the path in plan, km; elevation, m) of a (P, 3) path."""
    step = np.hypot(*np.diff(xyz_m[:, :2], axis=0).T)
    return np.r_[0.0, np.cumsum(step)] / 1000, xyz_m[:, 2]


def _nice_length_m(span_m: float) -> float:
    """Return a 1-2-5 length of about a fifth of `span_m`."""
    target = span_m / 5
    base = 10 ** math.floor(math.log10(target))
    return float(
        next(f * base for f in (5, 2, 1) if f * base <= target) if target >= base else base
    )


def _fmt_len(m: float) -> str:
    return f"{m / 1000:g} km" if m >= 1000 else f"{m:g} m"


def _halo(width: float = 3.0) -> list[Any]:
    return [withStroke(linewidth=width, foreground="white")]


def _cased(width: float) -> list[Any]:
    return [Stroke(linewidth=width + 2.4, foreground=PATH_CASING), Normal()]


def _fallback_note(reason: str) -> str:
    """Return a short title note on why ``auto`` did not use the descent."""
    if reason.startswith("observers given"):
        return " (observers given)"
    return " (the descent was trapped)"


def _shown_exposure(path: PlannedPath) -> RouteExposure | None:
    """Return the exposure the picture marks: the given observers', else the random ones'."""
    return path.report.observer_exposure or path.report.exposure


def _exposed_km(exposure: RouteExposure | None) -> list[tuple[float, float]]:
    """Return the exposed stretches as (from, to) km along the path."""
    if exposure is None:
        return []
    return [(a / 1000, b / 1000) for a, b in exposure.stretches_m]


def _figures_text(path: PlannedPath, request: PlanRequest) -> str:
    """Return the report's key figures as a small fixed-width table."""
    r = path.report
    spec = tactic_spec(request.tactic)
    avoided, sought = spec.avoids, spec.seeks

    def dist(v: float | None) -> str:
        return f"{v:,.0f} m" if v is not None and np.isfinite(v) else f"no {avoided}"

    near = r.share_near_preferred
    rows = [
        ("length", f"{r.length_m / 1000:.2f} km"),
        ("climb / descent", f"{r.elevation_gain_m:,.0f} / {r.elevation_loss_m:,.0f} m"),
        ("steepest", f"{r.max_slope_deg:.1f}°"),
        (f"TPI {r.relief_radius_m:,.0f} m", f"{r.mean_relative_height_m:+.0f} m"),
        *_exposure_rows(path),
        ("planner's fields:", ""),
        (f" to {avoided}: min", dist(r.min_obstacle_distance_m)),
        (f" to {avoided}: mean", dist(r.mean_obstacle_distance_m)),
        (f" near {sought}", f"{100 * near:.0f} % of length" if near is not None else "n/a"),
    ]
    lines = [f"{k:<17}{v}" for k, v in rows]
    lines.append("")
    lines.append(f"{'compared with':<17}{'length':>8} {'TPI':>7}")
    lines.append(
        f"{'  this path':<17}{r.length_m / 1000:>6.2f}km {r.mean_relative_height_m:>+6.0f}m"
    )
    labels = {"straight": "straight", "shortest": "shortest", "shortest_within_limits": "drivable"}
    for name, b in path.baselines.items():
        label = "  " + labels.get(name, name)
        lines.append(f"{label:<17}{b.length_m / 1000:>6.2f}km {b.mean_relative_height_m:>+6.0f}m")
    return "\n".join(lines)


def _exposure_rows(path: PlannedPath) -> list[tuple[str, str]]:
    """Rows of the figures table: what observers see of the path and the straight line."""
    straight = path.baselines.get("straight")
    rows = []
    for key, label in (
        ("exposure", f"seen ({len(path.random_observers)} random)"),
        ("observer_exposure", f"seen ({len(path.observers)} given)"),
    ):
        mine = getattr(path.report, key)
        if mine is None:
            continue
        theirs = getattr(straight, key) if straight is not None else None
        text = f"{100 * mine.seen_share:.0f} %"
        if theirs is not None:
            text += f" (straight {100 * theirs.seen_share:.0f} %)"
        rows.append((label, text))
    return rows


def render_preview(
    model: TerrainModel,
    path: PlannedPath,
    request: PlanRequest,
    *,
    title: str | None = None,
    dpi: int = 100,
    flight: FlightProfile | None = None,
    rally_xy_m: np.ndarray | None = None,
) -> bytes:
    """Draw the plan as a PNG: map, legend and key figures, and the elevation profile.

    See :func:`preview_figure` for the parameters; returns the PNG file's bytes.
    """
    fig = preview_figure(
        model, path, request, title=title, dpi=dpi, flight=flight, rally_xy_m=rally_xy_m
    )
    buffer = io.BytesIO()
    # zlib level 3: a quarter of the encoding time of the default for a few % more bytes
    fig.savefig(buffer, format="png", dpi=dpi, pil_kwargs={"compress_level": 3})
    return buffer.getvalue()


def preview_figure(
    model: TerrainModel,
    path: PlannedPath,
    request: PlanRequest,
    *,
    title: str | None = None,
    dpi: int = 100,
    flight: FlightProfile | None = None,
    rally_xy_m: np.ndarray | None = None,
) -> Figure:
    """Build the preview figure (``fig.axes[0]`` is the map, in km of the local frame).

    Parameters
    ----------
    model : TerrainModel
        The prepared tile the path was planned on (its mesh and ridge/valley lines).
    path : PlannedPath
        The plan; ``path.baseline_xyz_m`` gives the comparison profiles when present.
    request : PlanRequest
        The request (tactic, endpoints).
    title : str, optional
        First line of the title, e.g. the tile's name.
    dpi : int
        Pixels per inch; the figure is 12.8 inches wide (1280 px at the default).
    flight : FlightProfile, optional
        An aircraft mission's flown altitude and clearance along the path, drawn on the
        profile.
    rally_xy_m : ndarray of shape (R, 2), optional
        Rally points in the local frame, metres, marked on the map.

    Returns
    -------
    Figure
        On its own Agg canvas (no pyplot state).
    """
    path_colour = tactic_spec(request.tactic).path_colour
    mesh = model.mesh
    grid = elevation_grid(mesh)
    rgba = shade(grid)
    left, right, bottom, top = grid.extent_km
    aspect = (top - bottom) / max(right - left, 1e-9)

    map_w_in, side_w_in, profile_h_in = 9.0, 3.8, 2.7
    map_h_in = float(np.clip(map_w_in * aspect, 4.2, 9.0))
    fig = Figure(figsize=(map_w_in + side_w_in, map_h_in + profile_h_in + 1.1), dpi=dpi)
    FigureCanvasAgg(fig)
    fig.patch.set_facecolor("white")
    gs = fig.add_gridspec(
        2,
        2,
        width_ratios=[map_w_in, side_w_in],
        height_ratios=[map_h_in, profile_h_in],
        left=0.055,
        right=0.985,
        top=1 - 0.75 / (map_h_in + profile_h_in + 1.1),
        bottom=0.45 / (map_h_in + profile_h_in + 1.1),
        wspace=0.06,
        hspace=0.16,
    )
    ax = fig.add_subplot(gs[0, 0])
    side = fig.add_subplot(gs[0, 1])
    prof = fig.add_subplot(gs[1, :])

    # -- map -----------------------------------------------------------------------------
    ax.set_facecolor(NODATA_COLOUR)
    ax.imshow(rgba, extent=grid.extent_km, origin="upper", interpolation="bilinear", zorder=0)
    _draw_lines(ax, model, grid.cell_m)
    straight = path.baseline_xyz_m.get("straight")
    shortest = path.baseline_xyz_m.get("shortest")
    if straight is not None:
        ax.plot(
            straight[:, 0] / 1000,
            straight[:, 1] / 1000,
            color=STRAIGHT_COLOUR,
            lw=1.4,
            ls=(0, (5, 3)),
            zorder=3,
            path_effects=_halo(3.4),
        )
    if shortest is not None:
        ax.plot(
            shortest[:, 0] / 1000,
            shortest[:, 1] / 1000,
            color=SHORTEST_COLOUR,
            lw=1.6,
            ls=(0, (1.2, 1.6)),
            zorder=3,
            path_effects=_halo(3.6),
        )
    xy_km = path.xyz_m[:, :2] / 1000
    ax.plot(
        *xy_km.T,
        color=path_colour,
        lw=3.0,
        solid_capstyle="round",
        zorder=5,
        path_effects=_cased(3.0),
    )
    exposure = _shown_exposure(path)
    d_path_km = _profile(path.xyz_m)[0]
    for a_km, b_km in _exposed_km(exposure):
        keep = (d_path_km >= a_km) & (d_path_km <= b_km)
        if keep.sum() >= 2:
            # a red halo under the path: the path keeps its colour, the halo marks sight
            ax.plot(*xy_km[keep].T, color=EXPOSED_COLOUR, lw=9.0, solid_capstyle="butt", zorder=4.8)
    if path.random_observers:
        r_xy = np.array([o.xy_m for o in path.random_observers]) / 1000
        ax.plot(*r_xy.T, "^", ms=4.5, mfc=RANDOM_OBSERVER_COLOUR, mec="white", mew=0.6, zorder=4)
    if path.observers:
        o_xy = np.array([o.xy_m for o in path.observers]) / 1000
        ax.plot(*o_xy.T, "^", ms=11, mfc=OBSERVER_COLOUR, mec="black", mew=1.4, zorder=6)
        for (px, py), o in zip(o_xy, path.observers, strict=True):
            ax.annotate(
                o.label,
                (px, py),
                xytext=(8, -12),
                textcoords="offset points",
                fontsize=8.5,
                path_effects=_halo(3.0),
                zorder=7,
            )
    if rally_xy_m is not None and len(rally_xy_m):
        rally_km = np.asarray(rally_xy_m, dtype=np.float64) / 1000
        ax.plot(*rally_km.T, "D", ms=9, mfc=RALLY_COLOUR, mec="black", mew=1.2, zorder=6.5)
        for k, (px, py) in enumerate(rally_km, start=1):
            ax.annotate(f"R{k}", (px, py), xytext=(7, 5), textcoords="offset points",
                        fontsize=8.5, path_effects=_halo(3.0), zorder=7)  # fmt: skip
    sx, sy = np.asarray(request.start_xy_m) / 1000
    gx, gy = np.asarray(request.goal_xy_m) / 1000
    ax.plot(sx, sy, "o", ms=12, mfc=START_COLOUR, mec="black", mew=1.6, zorder=6)
    ax.plot(gx, gy, "s", ms=11, mfc=GOAL_COLOUR, mec="black", mew=1.8, zorder=6)
    ax.plot(gx, gy, "s", ms=4.5, mfc="black", mec="black", zorder=6)
    for (px, py), label in (((sx, sy), "Start"), ((gx, gy), "Goal")):
        ax.annotate(
            label,
            (px, py),
            xytext=(9, 8),
            textcoords="offset points",
            fontsize=10,
            fontweight="bold",
            path_effects=_halo(3.5),
            zorder=7,
        )
    ax.set_xlim(left, right)
    ax.set_ylim(bottom, top)
    ax.set_aspect("equal")
    ax.set_xlabel("km east of tile centre", fontsize=9)
    ax.set_ylabel("km north of tile centre", fontsize=9)
    ax.tick_params(labelsize=8)
    _scale_bar(ax, (right - left) * 1000)
    _north_arrow(ax)
    _corner_lonlat(ax, mesh)

    # -- title ---------------------------------------------------------------------------
    method = {"potential": "potential-field descent", "global": "global least-cost planner"}.get(
        path.method.value, path.method.value
    ) + (_fallback_note(path.fallback_reason) if path.fallback_reason else "")
    head = title or "Planned route"
    fig.suptitle(
        f"{head}\n{request.tactic.value}: {tactic_spec(request.tactic).summary}  ·  "
        f"{path.report.length_m / 1000:.2f} km  ·  "
        f"{method}",
        x=0.055,
        ha="left",
        fontsize=12,
        fontweight="bold",
        linespacing=1.5,
    )

    # -- side panel: legend, colour ramp, key figures -------------------------------------
    side.set_axis_off()
    handles = [
        Line2D(
            [],
            [],
            color=path_colour,
            lw=3.0,
            path_effects=_cased(3.0),
            label=f"path ({request.tactic.value})",
        ),
        Line2D([], [], color=RIDGE_COLOUR, lw=1.6, label="ridge line"),
        Line2D([], [], color=VALLEY_COLOUR, lw=1.6, label="valley line"),
        Line2D([], [], color=STRAIGHT_COLOUR, lw=1.4, ls=(0, (5, 3)), label="straight line"),
        Line2D([], [], color=SHORTEST_COLOUR, lw=1.6, ls=(0, (1.2, 1.6)), label="shortest path"),
        Line2D([], [], ls="", marker="o", ms=10, mfc=START_COLOUR, mec="black", label="start"),
        Line2D([], [], ls="", marker="s", ms=9, mfc=GOAL_COLOUR, mec="black", label="goal"),
    ]
    if rally_xy_m is not None and len(rally_xy_m):
        handles.append(
            Line2D(
                [],
                [],
                ls="",
                marker="D",
                ms=8,
                mfc=RALLY_COLOUR,
                mec="black",
                label="rally point (least seen)",
            )
        )
    if exposure is not None:
        who = "given observers" if path.report.observer_exposure is not None else "random observers"
        handles.append(
            Line2D(
                [],
                [],
                color=path_colour,
                lw=3.0,
                path_effects=[Stroke(linewidth=9.0, foreground=EXPOSED_COLOUR), Normal()],
                label=f"path seen by {who}",
            )
        )
    if path.observers:
        handles.append(
            Line2D(
                [], [], ls="", marker="^", ms=10, mfc=OBSERVER_COLOUR, mec="black", label="observer"
            )
        )
    if path.random_observers:
        handles.append(
            Line2D(
                [],
                [],
                ls="",
                marker="^",
                ms=5,
                mfc=RANDOM_OBSERVER_COLOUR,
                mec="white",
                label=f"random observer ({len(path.random_observers)}, for the grade)",
            )
        )
    side.legend(
        handles=handles,
        loc="upper left",
        bbox_to_anchor=(0.0, 1.0),
        fontsize=9,
        frameon=False,
        handlelength=2.6,
        borderaxespad=0.0,
        labelspacing=0.45,
    )
    top_pt = -132.0 - 17.0 * (len(handles) - 7)  # below the legend's rows
    side.annotate(
        "Key figures",
        (0, 1),
        xycoords="axes fraction",
        xytext=(0, top_pt),
        textcoords="offset points",
        va="top",
        fontsize=9.5,
        fontweight="bold",
    )
    side.annotate(
        _figures_text(path, request),
        (0, 1),
        xycoords="axes fraction",
        xytext=(0, top_pt - 16),
        textcoords="offset points",
        va="top",
        ha="left",
        family="monospace",
        fontsize=8,
        linespacing=1.32,
    )
    box = side.get_position()
    cax = fig.add_axes((box.x0 + 0.004, box.y0 + 0.045 * box.height, box.width * 0.78, 0.011))
    lo, hi = _ramp_range(grid.z_m)
    bar = ColorbarBase(cax, cmap=ELEVATION_CMAP, norm=Normalize(lo, hi), orientation="horizontal")
    bar.ax.tick_params(labelsize=7.5)
    bar.ax.set_title("elevation, m", fontsize=8.5, loc="left")
    datum = textwrap.shorten(path.vertical_datum, 60, placeholder="…")
    bar.set_label(f"vertical datum: {datum}", fontsize=7)

    # -- profile -------------------------------------------------------------------------
    d_km, z_m = _profile(path.xyz_m)
    prof.fill_between(d_km, z_m, float(np.min(z_m)) - 1e6, color=path_colour, alpha=0.18, lw=0)
    if straight is not None and len(straight) > 1:
        prof.plot(
            *_profile(straight),
            color=STRAIGHT_COLOUR,
            lw=1.2,
            ls=(0, (5, 3)),
            label="straight line",
        )
    if shortest is not None and len(shortest) > 1:
        prof.plot(
            *_profile(shortest),
            color=SHORTEST_COLOUR,
            lw=1.5,
            ls=(0, (1.2, 1.6)),
            label="shortest path",
        )
    prof.plot(d_km, z_m, color=path_colour, lw=2.4, path_effects=_cased(2.4), label="path")
    if flight is not None:
        prof.plot(d_km, z_m + flight.clearance_m, color=CLEARANCE_COLOUR, lw=1.0, ls=(0, (2, 2)),
                  label=f"terrain + {flight.clearance_m:g} m")  # fmt: skip
        prof.plot(d_km, flight.altitude_m, color=FLIGHT_COLOUR, lw=1.8, label="flown")
    for i, (a_km, b_km) in enumerate(_exposed_km(exposure)):
        prof.axvspan(
            a_km, b_km, color=EXPOSED_COLOUR, alpha=0.22, lw=0, label="seen" if i == 0 else None
        )
    everything = [z_m, *(b[:, 2] for b in path.baseline_xyz_m.values() if len(b))]
    if flight is not None:
        everything.append(flight.altitude_m)
    z_lo = min(float(np.min(v)) for v in everything)
    z_hi = max(float(np.max(v)) for v in everything)
    pad = 0.06 * max(z_hi - z_lo, 10.0)
    prof.set_ylim(z_lo - pad, z_hi + pad)
    longest = [_profile(b)[0][-1] for b in path.baseline_xyz_m.values() if len(b) > 1]
    prof.set_xlim(0, max([d_km[-1], *longest]))
    prof.set_xlabel("distance along the route (horizontal), km", fontsize=9)
    prof.set_ylabel("elevation, m", fontsize=9)
    prof.set_title("Elevation profile", loc="left", fontsize=10, fontweight="bold")
    prof.grid(True, color="#dddddd", lw=0.6)
    prof.tick_params(labelsize=8)
    prof.legend(loc="upper right", fontsize=8, ncols=3, framealpha=0.9)
    return fig


def _draw_lines(ax: Any, model: TerrainModel, cell_m: float) -> None:
    """Ridge and valley polylines: weak lines faint and thin, strong ones bold.

    Lines go into a few strength classes, each one NaN-separated ``Line2D``: Agg then
    draws a handful of long paths instead of tens of thousands of short ones (a 1201 x
    1201 SRTM tile has ~35,000 lines), which keeps big tiles fast.
    """
    features = model.features
    if features.n_lines == 0:
        return
    scale = float(np.percentile(features.strength, 90)) or 1.0
    weight = np.clip(features.strength / scale, 0.0, 1.0)
    visible = features.length_m >= 3 * cell_m  # shorter than ~3 pixels: cannot be seen
    bucket = np.minimum((weight * 4).astype(np.int64), 3)
    starts, ends = features.offsets[:-1], features.offsets[1:]
    for kind, colour in (("valley", VALLEY_COLOUR), ("ridge", RIDGE_COLOUR)):
        for b in range(4):
            idx = np.flatnonzero((features.kind == kind) & visible & (bucket == b))
            if not idx.size:
                continue
            xy = _nan_joined(features.points_m[:, :2] / 1000, starts[idx], ends[idx])
            level = (b + 0.5) / 4
            ax.plot(
                xy[:, 0],
                xy[:, 1],
                color=colour,
                lw=0.4 + 1.3 * level,
                alpha=0.3 + 0.65 * level,
                solid_capstyle="round",
                zorder=2,
            )


def _nan_joined(points: FloatArray, starts: Any, ends: Any) -> FloatArray:
    """Rows ``points[s:e]`` of every line, one NaN row after each: (sum(e - s + 1), 2)."""
    sizes = ends - starts
    total = int(np.sum(sizes + 1))
    out = np.full((total, points.shape[1]), np.nan)
    dest_start = np.cumsum(np.r_[0, sizes[:-1] + 1])
    # index of the source row for each destination row that is not a separator
    src = np.repeat(starts - dest_start, sizes) + np.arange(total)[_not_separator(sizes, total)]
    out[_not_separator(sizes, total)] = points[src]
    return out


def _not_separator(sizes: Any, total: int) -> Any:
    mask = np.ones(total, dtype=bool)
    mask[np.cumsum(sizes + 1) - 1] = False
    return mask


def _scale_bar(ax: Any, span_m: float) -> None:
    """Draw a scale bar of a round length in the lower left corner, on a white box."""
    length_m = _nice_length_m(span_m)
    y0, y1 = ax.get_ylim()
    bar = AnchoredSizeBar(
        ax.transData,
        length_m / 1000,
        _fmt_len(length_m),
        loc="lower left",
        pad=0.45,
        borderpad=0.7,
        sep=4,
        frameon=True,
        size_vertical=0.008 * (y1 - y0),
        fontproperties=FontProperties(size=8.5),
    )
    bar.patch.set(facecolor="white", alpha=0.85, edgecolor="#555555", linewidth=0.6)
    bar.set_zorder(9)
    ax.add_artist(bar)


def _north_arrow(ax: Any) -> None:
    """Draw a north arrow in the upper right corner (grid north = true north: module doc)."""
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    w, h = x1 - x0, y1 - y0
    size = 0.07 * min(w, h)
    cx, base = x1 - 0.05 * w, y1 - 0.06 * h - size * 1.6
    ax.add_patch(
        FancyArrow(
            cx,
            base,
            0,
            size,
            width=size * 0.22,
            head_width=size * 0.6,
            head_length=size * 0.55,
            length_includes_head=True,
            color="black",
            zorder=9,
            path_effects=_halo(3.0),
        )
    )
    ax.text(
        cx,
        base + size * 1.08,
        "N",
        ha="center",
        va="bottom",
        fontsize=12,
        fontweight="bold",
        zorder=9,
        path_effects=_halo(3.0),
    )


def _corner_lonlat(ax: Any, mesh: Mesh) -> None:
    """Longitude/latitude of the north-west and south-east corners of the map."""
    if mesh.georef is None:
        return
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    lon, lat = mesh.georef.frame.to_lonlat(np.array([x0, x1]) * 1000, np.array([y1, y0]) * 1000)
    box = {"facecolor": "white", "alpha": 0.8, "edgecolor": "none", "pad": 1.5}
    style = {"fontsize": 7.5, "color": "#222222", "bbox": box, "zorder": 9}
    ax.text(x0, y1, f"{_lat(lat[0])} {_lon(lon[0])}", ha="left", va="top", **style)
    ax.text(x1, y0, f"{_lat(lat[1])} {_lon(lon[1])}", ha="right", va="bottom", **style)


def _lat(value: float) -> str:
    return f"{abs(value):.4f}°{'N' if value >= 0 else 'S'}"


def _lon(value: float) -> str:
    return f"{abs(value):.4f}°{'E' if value >= 0 else 'W'}"


def flight_profile(
    path: PlannedPath, model: TerrainModel, missions: tuple[Any, ...], clearance_m: float | None
) -> FlightProfile | None:
    """Return the aircraft missions' altitude over every path point, for the picture.

    None for ground vehicles and the terrain frame (it follows the autopilot's own terrain
    data). Each path point takes the altitude of the nearest leg, where it projects.
    """
    first = missions[0]
    georef = model.mesh.georef
    if not first.profile.is_aircraft or first.frame is Frame.GLOBAL_TERRAIN_ALT or georef is None:
        return None
    lon, lat, alt = [], [], []
    for m in missions:
        offset = m.home_ground_m if m.frame is Frame.GLOBAL_RELATIVE_ALT else (
            m.home_ground_m - (m.home_alt_amsl_m if m.home_alt_amsl_m is not None else 0.0)
        )  # fmt: skip
        for item in m.items[1 if m.profile.home_item else 0 :]:
            if item.command == Command.NAV_WAYPOINT:
                lon.append(item.lon_deg)
                lat.append(item.lat_deg)
                alt.append(item.alt_m + offset)
    wx, wy = georef.frame.from_lonlat(np.array(lon), np.array(lat))
    legs_a = np.column_stack([wx, wy])[:-1]
    legs_ab = np.diff(np.column_stack([wx, wy]), axis=0)  # (L, 2)
    length2 = np.maximum(np.einsum("ij,ij->i", legs_ab, legs_ab), 1e-12)
    alt_a, alt_b = np.array(alt[:-1]), np.array(alt[1:])
    xy = path.xyz_m[:, :2]
    flown = np.empty(len(xy))
    for lo in range(0, len(xy), 2048):  # (chunk, L) at a time: memory stays bounded
        p = xy[lo : lo + 2048, None, :] - legs_a[None]
        t = np.clip(np.einsum("pij,ij->pi", p, legs_ab) / length2, 0.0, 1.0)
        gap = np.linalg.norm(p - t[..., None] * legs_ab[None], axis=-1)
        leg = np.argmin(gap, axis=1)
        tt = t[np.arange(len(leg)), leg]
        flown[lo : lo + 2048] = alt_a[leg] + tt * (alt_b[leg] - alt_a[leg])
    asked = first.profile.default_clearance_m if clearance_m is None else clearance_m
    return FlightProfile(altitude_m=flown, clearance_m=float(asked))


# =========================================================================================
# The tile alone, on a lon/lat grid, for the web page
# =========================================================================================


@dataclass(frozen=True)
class TerrainImage:
    """A hillshade PNG on a regular longitude/latitude grid and where it lies.

    Attributes
    ----------
    png : bytes
    bounds_lonlat : (float, float, float, float)
        (west, south, east, north) of the image's pixel edges, WGS84 degrees: pixel
        ``(i, j)`` of a ``(h, w)`` image spans longitude ``west + j * dlon`` and latitude
        ``north - i * dlat``.
    width_px, height_px : int
    elevation_range_m : (float, float)
        Range of the colour ramp, metres.
    slope_png : bytes
        The ground's slope on the same pixels, an 8-bit grey PNG: each pixel's steepest
        slope in whole degrees, rounded up (0-90; 255 where there is no terrain), so a
        page can show the ground steeper than any limit without asking again.
    """

    png: bytes
    bounds_lonlat: tuple[float, float, float, float]
    width_px: int
    height_px: int
    elevation_range_m: tuple[float, float]
    slope_png: bytes = b""


@dataclass(frozen=True)
class _LonLatPixels:
    """The pixel centres of a tile's pictures: a regular lon/lat grid, north up."""

    bounds: tuple[float, float, float, float]  # west, south, east, north: pixel edges
    coslat: float  # cos of the middle latitude
    w_px: int
    h_px: int
    lon: FloatArray  # (w_px,) pixel-centre longitudes, degrees
    lat: FloatArray  # (h_px,) pixel-centre latitudes, degrees, north first
    local_x: FloatArray  # (h_px * w_px,) local ENU of every pixel centre, row by row
    local_y: FloatArray

    @classmethod
    def of(cls, terrain: Terrain | Mesh, max_px: int) -> _LonLatPixels:
        if terrain.georef is None or terrain.georef.bounds_lonlat is None:
            raise MissingCRSError("the terrain has no georeference: nowhere to put it on a map")
        west, south, east, north = terrain.georef.bounds_lonlat
        coslat = math.cos(math.radians(0.5 * (south + north)))
        span_x, span_y = (east - west) * coslat, north - south
        scale = max_px / max(span_x, span_y)
        w_px, h_px = max(2, round(span_x * scale)), max(2, round(span_y * scale))
        lon = west + (np.arange(w_px) + 0.5) * (east - west) / w_px
        lat = north - (np.arange(h_px) + 0.5) * (north - south) / h_px
        glon, glat = np.meshgrid(lon, lat)
        gx, gy = terrain.georef.frame.from_lonlat(glon.ravel(), glat.ravel())
        return cls((west, south, east, north), coslat, w_px, h_px, lon, lat, gx, gy)


def viewshed_image(
    terrain: Terrain | Mesh,
    observer: Observer,
    options: SightOptions,
    *,
    max_px: int = 1024,
) -> bytes:
    """Return what `observer` sees, on the hillshade's pixels: an 8-bit grey PNG.

    255 where a target of ``options.target_m`` on the ground is in sight, 0 where it is
    hidden or there is no terrain. Computed by :func:`planner.visibility.viewshed` on the
    raw heights sight lines run over (the raster's cells, or a mesh's grid), each pixel
    reading the cell it falls in: the same viewshed a plan's exposure uses.

    Raises
    ------
    planner.errors.MissingCRSError
        If the terrain has no georeference.
    planner.errors.PointOffTerrainError
        If the observer stands off the terrain or on no-data.
    """
    from planner.errors import PointOffTerrainError
    from planner.visibility import SightGrid, viewshed

    pixels = _LonLatPixels.of(terrain, max_px)
    grid = (
        SightGrid.from_terrain(terrain)
        if isinstance(terrain, Terrain)
        else SightGrid.from_mesh(terrain)
    )
    if not grid.inside(grid.index_of(np.asarray([observer.xy_m])))[0]:
        raise PointOffTerrainError(
            "the observer", *observer.xy_m, where="off the terrain (or on no-data)"
        )
    seen = viewshed(grid, observer, options)
    rc = grid.index_of(np.column_stack([pixels.local_x, pixels.local_y]))
    h, w = grid.shape
    r = np.clip(np.rint(rc[:, 0]), 0, h - 1).astype(np.int64)
    c = np.clip(np.rint(rc[:, 1]), 0, w - 1).astype(np.int64)
    lit = grid.inside(rc) & seen[r, c]
    return _png(np.where(lit, 255, 0).astype(np.uint8).reshape(pixels.h_px, pixels.w_px))


def _png(pixels: np.ndarray) -> bytes:
    """Encode (H, W) uint8 grey or (H, W, 4) uint8 RGBA pixels as a PNG."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(pixels, mode="L" if pixels.ndim == 2 else "RGBA").save(
        buffer, format="PNG", optimize=False, compress_level=6
    )
    return buffer.getvalue()


def terrain_image(terrain: Terrain | Mesh, *, max_px: int = 1024) -> TerrainImage:
    """Render the tile's hillshade on a lon/lat grid (equirectangular, north up).

    On a lon/lat grid a page draws GeoJSON and turns clicks into longitude/latitude with
    one linear map; the page stretches the picture by ``cos(lat)`` so it keeps its shape.

    Raises
    ------
    planner.errors.MissingCRSError
        If the terrain has no georeference (a ValueError).
    """
    pixels = _LonLatPixels.of(terrain, max_px)
    west, south, east, north = pixels.bounds
    coslat, w_px, h_px, lon, lat = pixels.coslat, pixels.w_px, pixels.h_px, pixels.lon, pixels.lat
    gx, gy = pixels.local_x, pixels.local_y
    raster = _SourceRaster.of(terrain)
    if raster is not None:
        ratio = (north - south) * 111_320.0 / h_px / raster.cell_m
        z = raster.sample(gx, gy, smooth_cells=0.4 * ratio).reshape(h_px, w_px)
    else:
        from planner.locate import SurfaceLocator

        assert isinstance(terrain, Mesh)  # a Terrain always has its raster
        z = SurfaceLocator(terrain).interpolate(terrain.raw_z_m, np.column_stack([gx, gy]))
        z = z.reshape(h_px, w_px)
    metres_per_px = (north - south) * 111_320.0 / h_px
    grid = ElevationGrid(z_m=z, x_m=lon, y_m=lat, cell_m=metres_per_px)
    rgba = shade(grid)
    lo, hi = _ramp_range(z)
    # the same pixels in metres: 111,320 m a degree of latitude, cos(lat) of that across
    px_x_m = (east - west) / w_px * 111_320.0 * coslat
    return TerrainImage(
        png=_png(np.round(rgba * 255).astype(np.uint8)),
        bounds_lonlat=(west, south, east, north),
        width_px=w_px,
        height_px=h_px,
        elevation_range_m=(lo, hi),
        slope_png=_png(slope_degrees_u8(z, dx_m=px_x_m, dy_m=metres_per_px)),
    )


def slope_degrees_u8(z_m: np.ndarray, *, dx_m: float, dy_m: float) -> np.ndarray:
    """Return the slope of heights `z_m` (H, W) in whole degrees rounded up, (H, W) uint8.

    Central differences over pixels `dx_m` x `dy_m` metres apart (one-sided at the
    edges); 255 where a height or a neighbour is missing (NaN).
    """
    gy, gx = np.gradient(np.asarray(z_m, dtype=np.float64), dy_m, dx_m)
    slope = np.degrees(np.arctan(np.hypot(gx, gy)))
    out = np.where(np.isfinite(slope), np.ceil(np.clip(slope - 1e-9, 0.0, 90.0)), 255.0)
    return out.astype(np.uint8)
