"""Terrain -> triangle mesh in local ENU metres.

A raster becomes two triangles per cell (the quad between four cell centres), split
along the diagonal that follows the terrain, or an error-bounded TIN when asked. No-data
cells leave holes. A TIN read from a file is smoothed on the mesh itself.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.ndimage import gaussian_filter, map_coordinates
from scipy.sparse import diags
from scipy.sparse.linalg import splu

from planner.errors import InvalidTerrainError
from planner.operators import cotan_laplacian, lumped_mass
from planner.params import MeshParams
from planner.types import BoolArray, FloatArray, IndexArray, Mesh, Terrain


def build_mesh(terrain: Terrain | Mesh, params: MeshParams | None = None) -> Mesh:
    """Return the analysis mesh of a raster terrain or a TIN.

    Parameters
    ----------
    terrain : Terrain or Mesh
        A raster tile, or a cleaned TIN (as :func:`planner.terrain.read_terrain` returns).
    params : MeshParams, optional
        Smoothing length and optional simplification; defaults to ``MeshParams()``.

    Returns
    -------
    Mesh
        ``vertices[:, 2]`` is the smoothed analysis surface, ``raw_z_m`` the source height.
        From a raster: ``vertex_cell`` maps each vertex to its cell, and ``normals`` come
        from central differences of the smoothed raster.

    Raises
    ------
    InvalidTerrainError
        If no triangle has three valid corners.
    """
    params = params or MeshParams()
    if isinstance(terrain, Mesh):
        return _smooth_tin(terrain, params.smooth_m)
    z = smooth_raster(terrain, params.smooth_m)
    if params.simplify_m is None:
        faces = grid_faces(z, terrain.valid)
    else:
        faces = tin_faces(z, terrain.valid, params.simplify_m)
    if len(faces) == 0:
        raise InvalidTerrainError("no triangle of the terrain has three cells with data")
    # Keep only referenced cells, numbered in raster order (all of them, without holes:
    # then vertex and cell numbers agree and the faces need no renumbering).
    used = np.zeros(z.size, dtype=bool)
    used[faces.ravel()] = True
    cells = np.flatnonzero(used)
    renumber = np.full(z.size, -1, dtype=np.int64)
    renumber[cells] = np.arange(len(cells))
    xyz = np.column_stack(
        [terrain.x_m.ravel()[cells], terrain.y_m.ravel()[cells], z.ravel()[cells]]
    )
    # Grid triangles share one orientation (the raster-to-frame map keeps or flips them
    # all), so one face decides for a full grid; a TIN's faces are checked one by one.
    if len(cells) < z.size:
        faces = renumber[faces]
    faces = (
        orient_up(xyz, faces) if params.simplify_m is not None else _orient_like_first(xyz, faces)
    )
    normals = raster_normals(terrain.x_m, terrain.y_m, z).reshape(-1, 3)[cells]
    edge_table = None
    if params.simplify_m is None:
        # grid faces join raster neighbours: their edges follow from the cells in O(F)
        if len(cells) == z.size:  # no holes: from the diagonal split alone
            edges, counts = full_grid_edges(diagonal_split(z, terrain.valid))
        else:
            edges, counts = grid_edges(cells[faces], terrain.shape)
        edge_table = (renumber[edges], counts)
    return Mesh(
        vertices=xyz,
        faces=faces,
        raw_z_m=terrain.elevation_m.ravel()[cells],
        normals=normals,
        vertex_cell=cells,
        grid_shape=terrain.shape,
        georef=terrain.georef,
        edge_table=edge_table,
    )


def grid_edges(faces: IndexArray, shape: tuple[int, int]) -> tuple[IndexArray, IndexArray]:
    """Return the unique edges of grid-cell triangles and how many faces use each.

    Parameters
    ----------
    faces : ndarray of shape (F, 3), int64
        Triangles of flat cell indices ``row * W + col`` whose corners are raster
        neighbours (as :func:`grid_faces` makes them).
    shape : (int, int)
        (H, W).

    Returns
    -------
    edges : ndarray of shape (E, 2), int64
        Cell pairs ``(lo, hi)``, sorted by ``lo`` then ``hi``: the order of
        :attr:`planner.types.Mesh.edges`.
    counts : ndarray of shape (E,), int64
        Faces per edge (1 on a boundary or hole, 2 inside).

    Notes
    -----
    Every edge joins a cell to its east, south-west, south or south-east neighbour
    (``hi - lo`` is 1, W - 1, W or W + 1, in that order), so counting the four kinds
    per cell and reading the counts out row by row gives the edges already sorted:
    no sort, O(F) instead of the O(F log F) of the generic path.
    """
    h, w = shape
    # half the memory on any real tile
    small: np.dtype[np.signedinteger[Any]] = np.dtype(np.int32 if 4 * h * w < 2**31 else np.int64)
    c0, c1, c2 = (faces[:, k].astype(small) for k in range(3))
    a = np.concatenate([c0, c1, c2])
    b = np.concatenate([c1, c2, c0])
    lo = np.minimum(a, b)
    d = np.abs(a - b)
    # kind 0..3 for d = 1, W - 1, W, W + 1
    key = 4 * lo + (d >= w - 1).astype(small) + (d >= w) + (d > w)
    table = np.bincount(key, minlength=4 * h * w)
    slot = np.flatnonzero(table)
    step = np.array([1, w - 1, w, w + 1], dtype=np.int64)
    first = slot // 4
    return np.column_stack([first, first + step[slot % 4]]), table[slot].astype(np.int64)


def smooth_raster(terrain: Terrain, smooth_m: float | None) -> FloatArray:
    """Return Gaussian-smoothed heights, ndarray of shape (H, W), float64, metres.

    The standard deviation is `smooth_m` metres along both ground axes (None: one cell).
    Smoothing moves heights only, never positions, so the surface cannot shrink
    sideways as Laplacian smoothing of 3-D positions does. No-data cells do not bleed
    into their neighbours: the kernel is renormalised over valid cells (normalised
    convolution, Knutsson & Westin 1993).
    """
    dy_m, dx_m = terrain.spacing_m
    sigma_m = np.sqrt(dx_m * dy_m) if smooth_m is None else smooth_m
    if sigma_m == 0:
        return terrain.elevation_m.copy()
    sigma_cells = (sigma_m / dy_m, sigma_m / dx_m)
    if terrain.valid.all():
        return gaussian_mean(terrain.elevation_m, None, sigma_cells)
    smoothed = gaussian_mean(terrain.elevation_m, terrain.valid.astype(np.float64), sigma_cells)
    return np.where(terrain.valid & np.isfinite(smoothed), smoothed, terrain.elevation_m)


def block_average(values: FloatArray, block: int) -> FloatArray:
    """Return the means of `block` x `block` tiles of an (H, W) array whose sides divide by it.

    A block mean is a box kernel of variance ``(block^2 - 1) / 12`` cells^2 along each
    axis, which the callers subtract from the width they still have to smooth.
    """
    h, w = values.shape
    tiles = values.reshape(h // block, block, w // block, block)
    return np.asarray(tiles.mean(axis=(1, 3)), dtype=np.float64)


def block_mean(terrain: Terrain, block: int) -> Terrain:
    """Return the raster averaged over `block` x `block` cells (trailing partial blocks dropped).

    A block is valid when at least half its cells are; positions are the blocks' mean
    positions, so curvilinear (lon/lat) grids stay exact. Rasters too small for two
    blocks each way are returned as they are.
    """
    h, w = terrain.shape
    hb, wb = h // block, w // block
    if block <= 1 or hb < 2 or wb < 2:
        return terrain

    def mean(a: FloatArray) -> FloatArray:
        return block_average(a[: hb * block, : wb * block], block)

    return Terrain(
        elevation_m=mean(terrain.elevation_m),
        valid=mean(terrain.valid.astype(np.float64)) >= 0.5,
        x_m=mean(terrain.x_m),
        y_m=mean(terrain.y_m),
        georef=terrain.georef,
    )


#: Above this many cells, a Gaussian is applied on a block-averaged grid (see gaussian_mean).
_PYRAMID_SIGMA_CELLS = 16.0


def gaussian_mean(
    values: FloatArray, weight: FloatArray | None, sigma_cells: tuple[float, float]
) -> FloatArray:
    """Return the Gaussian-weighted mean of a raster, ndarray of shape (H, W), float64.

    ``G * (w v) / G * w`` (normalised convolution; `weight` None: all ones), with
    ``mode="nearest"`` at the border; NaN where the weights vanish. A direct Gaussian
    costs ``O(H W sigma)``; wide ones (more than ``_PYRAMID_SIGMA_CELLS`` cells, e.g. a
    feature scale of kilometres on a 30 m tile) are applied to ``b x b`` block means,
    ``b = sigma / 4`` cells, with the residual width ``sqrt(sigma^2 - (b^2 - 1) / 12)``
    (a block mean is itself a kernel of that variance), and read back by bilinear
    interpolation: ``O(H W)`` whatever the width. Measured against the direct filter
    on a rough 1201 x 1201 raster: within 0.07 % of the height range inside, 1.3 % within
    a few sigma of the border (where the feature stage drops lines anyway).
    """
    sy, sx = sigma_cells
    block = int(min(sy, sx) // 4) if min(sy, sx) > _PYRAMID_SIGMA_CELLS else 1
    if block <= 1:
        if weight is None:
            return np.asarray(gaussian_filter(values, sigma_cells, mode="nearest"), np.float64)
        num = gaussian_filter(values * weight, sigma_cells, mode="nearest")
        den = gaussian_filter(weight, sigma_cells, mode="nearest")
        return np.asarray(np.where(den > 1e-9, num / np.maximum(den, 1e-300), np.nan))
    w = np.ones_like(values) if weight is None else weight
    h, ww = values.shape
    pad = ((0, -h % block), (0, -ww % block))  # edge padding: the "nearest" border rule
    vw = block_average(np.pad(values * w, pad, mode="edge"), block)
    wp = block_average(np.pad(w, pad, mode="edge"), block)
    residual = tuple(
        np.sqrt(max(s * s - (block * block - 1) / 12.0, 0.0)) / block for s in (sy, sx)
    )
    num = gaussian_filter(vw, residual, mode="nearest")
    den = gaussian_filter(wp, residual, mode="nearest")
    coarse = np.where(den > 1e-9, num / np.maximum(den, 1e-300), np.nan)
    rows = (np.arange(h) + 0.5) / block - 0.5
    cols = (np.arange(ww) + 0.5) / block - 0.5
    out = map_coordinates(
        np.nan_to_num(coarse), np.meshgrid(rows, cols, indexing="ij"), order=1, mode="nearest"
    )
    if weight is not None:
        valid = map_coordinates(
            np.isfinite(coarse).astype(np.float64),
            np.meshgrid(rows, cols, indexing="ij"),
            order=1,
            mode="nearest",
        )
        out = np.where(valid > 0.999, out, np.nan)
    return np.asarray(out, dtype=np.float64)


def diagonal_split(z: FloatArray, valid: BoolArray) -> BoolArray:
    """Return (H-1, W-1) bool: True where a quad is split NW-SE (see :func:`grid_faces`)."""
    ok = valid
    # Odd reflection extrapolates linearly, so planes have zero second difference everywhere.
    p = np.pad(z, 1, mode="reflect", reflect_type="odd")  # p[r + 1, c + 1] == z[r, c]
    bend_main = np.abs(p[:-3, :-3] - p[1:-2, 1:-2] - p[2:-1, 2:-1] + p[3:, 3:])  # NW-SE
    bend_anti = np.abs(p[:-3, 3:] - p[1:-2, 2:-1] - p[2:-1, 1:-2] + p[3:, :-3])  # NE-SW
    main = bend_main <= bend_anti
    if ok.all():
        return main
    all_ok = ok[:-1, :-1] & ok[:-1, 1:] & ok[1:, :-1] & ok[1:, 1:]
    # With a corner missing, split so that the three valid corners share a triangle.
    return np.where(all_ok, main, ok[:-1, :-1] & ok[1:, 1:])


def full_grid_edges(main: BoolArray) -> tuple[IndexArray, IndexArray]:
    """Edges of a grid without holes, from its diagonal split alone (as :func:`grid_edges`).

    Each cell has an edge east and south (but on the last column and row), one to the
    south-west when the quad to its south-west is split NE-SW, and one to the south-east
    when the quad to its south-east is split NW-SE. Axis edges inside the grid have two
    faces, those on its border one; diagonals always two.
    """
    hq, wq = main.shape
    h, w = hq + 1, wq + 1
    table = np.zeros((h, w, 4), dtype=np.int8)  # faces per edge slot: E, SW, S, SE
    table[:, :-1, 0] = 2
    table[[0, -1], :-1, 0] = 1
    table[:-1, 1:, 1] = 2 * ~main
    table[:-1, :, 2] = 2
    table[:-1, [0, -1], 2] = 1
    table[:-1, :-1, 3] = 2 * main
    flat = table.ravel()
    slot = np.flatnonzero(flat)
    step = np.array([1, w - 1, w, w + 1], dtype=np.int64)
    first = slot // 4
    return np.column_stack([first, first + step[slot % 4]]), flat[slot].astype(np.int64)


def grid_faces(z: FloatArray, valid: BoolArray) -> IndexArray:
    """Return two triangles per grid quad, ndarray of shape (F, 3), int64 flat cell indices.

    Each quad between cell centres (r, c), (r, c+1), (r+1, c), (r+1, c+1) is split along
    the diagonal on which the terrain is straightest: the smaller magnitude of the
    second difference of the four heights on that diagonal line, two inside the quad and
    one beyond each corner. Along a crest or valley floor the terrain is straight while
    across it is sharply bent, so crests and valley floors that run diagonally become
    chains of mesh edges instead of saw teeth. The four corners alone cannot tell: on a
    symmetric crest both diagonals join equal heights. A quad with one no-data corner
    keeps the one triangle of its three valid corners; the rest are holes.
    """
    h, w = z.shape
    idx = np.arange(h * w, dtype=np.int64).reshape(h, w)
    nw, ne, sw, se = (idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:])
    ok = valid.ravel()
    main = diagonal_split(z, valid)
    # NW-SE split: (nw, sw, se) + (nw, se, ne); NE-SW split: (nw, sw, ne) + (sw, se, ne).
    # Both keep the counter-clockwise order seen from +z for a north-up raster.
    nw, ne, sw, se, main = (a.ravel() for a in (nw, ne, sw, se, main))
    tri_a = np.column_stack([nw, sw, np.where(main, se, ne)])
    tri_b = np.column_stack([np.where(main, nw, sw), se, ne])
    faces = np.concatenate([tri_a, tri_b])
    if ok.all():
        return np.asarray(faces, dtype=np.int64)  # no copy: already int64
    return np.asarray(faces[ok[faces].all(axis=1)], dtype=np.int64)


MIN_TIN_CELLS_PER_VERTEX = 400
"""The coarsest TIN keeps one vertex per this many raster cells (see :func:`tin_faces`)."""


def tin_faces(z: FloatArray, valid: BoolArray, max_error_m: float) -> IndexArray:
    """Return an error-bounded TIN over the grid, ndarray of shape (F, 3), int64 cell indices.

    Greedy insertion (pydelatin, a port of Fogleman's hmm) adds grid points until every
    grid height lies within `max_error_m` of the TIN. No-data cells are set far below
    the terrain first, so the TIN is refined to single cells around every hole; the
    triangles that touch a no-data cell are then dropped, leaving the same holes as
    the full grid.
    """
    from pydelatin import Delatin

    h, w = z.shape
    span = float(np.ptp(z[valid])) if valid.any() else 0.0
    heights = np.where(valid, z, z[valid].min() - 10.0 * (span + max_error_m) if valid.any() else 0)
    heights = heights.astype(np.float64)
    tin = Delatin(heights, width=w, height=h, max_error=max_error_m)
    # A smooth tile meets a metres-sized bound with a handful of triangles kilometres
    # long, too coarse for the distance fields and the walk (measured: 4 vertices on a
    # 1201 x 1201 tile of 2 m relief). Then the greedy insertion runs on, past the bound,
    # to one vertex per MIN_TIN_CELLS_PER_VERTEX cells: the points it adds are those of
    # largest error, so the TIN is the best of that size.
    floor = max(min(h * w, 1000), h * w // MIN_TIN_CELLS_PER_VERTEX)
    if len(tin.vertices) < floor:
        tin = Delatin(heights, width=w, height=h, max_error=0.0, max_points=floor)
    cols = np.rint(tin.vertices[:, 0]).astype(np.int64)
    rows = (h - 1) - np.rint(tin.vertices[:, 1]).astype(np.int64)  # pydelatin's y runs up
    cell = rows * w + cols
    faces = cell[np.asarray(tin.triangles, dtype=np.int64)]
    return np.asarray(faces[valid.ravel()[faces].all(axis=1)], dtype=np.int64)


def _orient_like_first(vertices: FloatArray, faces: IndexArray) -> IndexArray:
    """Flip all faces if the first is clockwise seen from +z (consistently oriented grids)."""
    first = orient_up(vertices, faces[:1])
    return faces if (first == faces[:1]).all() else np.ascontiguousarray(faces[:, [0, 2, 1]])


def orient_up(vertices: FloatArray, faces: IndexArray) -> IndexArray:
    """Return `faces` (F, 3) with each row ordered counter-clockwise seen from +z."""
    x, y = vertices[:, 0], vertices[:, 1]
    a, b, c = faces.T
    signed = (x[b] - x[a]) * (y[c] - y[a]) - (y[b] - y[a]) * (x[c] - x[a])
    flip = signed < 0
    if not flip.any():
        return faces
    out = faces.copy()
    out[flip, 1], out[flip, 2] = faces[flip, 2], faces[flip, 1]
    return out


def raster_normals(x_m: FloatArray, y_m: FloatArray, z_m: FloatArray) -> FloatArray:
    """Return unit surface normals from central differences, ndarray of shape (H, W, 3).

    The tangents are the derivatives of the cell-centre positions along columns and
    rows (second-order central differences, one-sided at the edges), so the normals are
    right on curvilinear grids too. They point up (+z).
    """
    # Component by component: a 1201 x 1201 tile would otherwise stack five (H, W, 3)
    # temporaries, and fresh memory is what costs most here.
    xc, yc, zc = (np.gradient(a, axis=1) for a in (x_m, y_m, z_m))  # along columns
    xr, yr, zr = (np.gradient(a, axis=0) for a in (x_m, y_m, z_m))  # along rows
    n = np.empty((*x_m.shape, 3))
    n[..., 0] = yc * zr - zc * yr
    n[..., 1] = zc * xr - xc * zr
    n[..., 2] = xc * yr - yc * xr
    up = np.where(n[..., 2] < 0, -1.0, 1.0)
    n *= (up / np.sqrt(np.einsum("...k,...k->...", n, n)))[..., None]
    return n


def _smooth_tin(mesh: Mesh, smooth_m: float | None, *, steps: int = 4) -> Mesh:
    """Gaussian-smooth the heights of a TIN by implicit heat diffusion over its plan view.

    Diffusing for time ``t = sigma^2 / 2`` is a Gaussian of standard deviation sigma
    (``smooth_m``; None: one mean edge length). `steps` backward-Euler steps
    ``(M + t/steps L) z' = M z`` with the cotan Laplacian of the (x, y) triangulation,
    one factorisation for all of them, keep the mass-weighted mean height (no
    shrinkage), are stable on any non-uniform mesh, and damp a wave of number k by
    ``(1 + t k^2 / steps)^-steps``, close to the Gaussian's ``exp(-t k^2)``.
    """
    sigma_m = mesh.mean_edge_length_m if smooth_m is None else smooth_m
    if sigma_m == 0:
        return mesh
    xy = mesh.vertices[:, :2]
    laplacian = cotan_laplacian(xy, mesh.faces)
    mass = lumped_mass(xy, mesh.faces)
    dt = 0.5 * sigma_m**2 / steps
    solve = splu((diags(mass) + dt * laplacian).tocsc()).solve
    z = np.array(mesh.raw_z_m)
    for _ in range(steps):  # a few time steps, not a loop over vertices
        z = solve(mass * z)
    vertices = np.column_stack([xy, z])
    return Mesh(vertices=vertices, faces=mesh.faces, raw_z_m=mesh.raw_z_m, georef=mesh.georef)
