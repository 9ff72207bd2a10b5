"""Decode terrain files (bytes in, :class:`Terrain` or :class:`Mesh` out) into the local frame.

Rasters: GeoTIFF in any CRS, SRTM ``.hgt`` (georeferenced by its file name), ESRI
ASCII grid ``.asc`` (CRS from its ``.prj`` text or from the caller), and the
matplotlib-style ``.npz`` DEM (``elevation`` plus lon/lat bounds). GDAL, through
rasterio's in-memory files, does the decoding. Triangle meshes: PLY, OBJ, OFF, STL
through trimesh, cleaned into a 2.5-D height field.

This module never opens files: callers pass the bytes and the file name (the name
picks the format and, for SRTM, holds the georeferencing). ``service`` reads files.
Every failure is a :class:`planner.errors.InvalidTerrainError` subclass with a stable
code; NaN never leaves this module (no-data is the ``Terrain.valid`` mask).
"""

from __future__ import annotations

import io
import logging
import re
import warnings
from dataclasses import dataclass, replace
from pathlib import PurePath
from typing import Any

import numpy as np
from pyproj import CRS

from planner.errors import (
    CorruptFileError,
    InvalidTerrainError,
    MissingCRSError,
    NoDataError,
    NonFiniteError,
    PointOffTerrainError,
    TerrainTooLargeError,
    UnknownFormatError,
)
from planner.geo import LocalFrame, check_coordinates_fit, crs_label, lonlat_of, parse_crs
from planner.mesh import orient_up
from planner.types import (
    BoolArray,
    FloatArray,
    GeoReference,
    IndexArray,
    Mesh,
    RasterWindow,
    Terrain,
    fill_nodata,
)

log = logging.getLogger(__name__)

DEFAULT_MAX_CELLS = 25_000_000
"""Default limit on raster cells (or mesh vertices): 5000 x 5000."""

DEFAULT_WINDOW_CELLS = 4_000_000
"""Rasters with more cells than this are read only around the mission (a 2000 x 2000 tile)."""

MIN_WINDOW_MARGIN_M = 3000.0
"""Least distance a window keeps around the mission's points, metres."""

SRTM_DATUM = "EGM96 geoid"  # SRTM heights are orthometric, referred to the EGM96 geoid

RASTER_SUFFIXES = {".tif": "GTiff", ".tiff": "GTiff", ".hgt": "SRTMHGT", ".asc": "AAIGrid"}
MESH_SUFFIXES = {".ply", ".obj", ".off", ".stl"}


@dataclass(frozen=True)
class TerrainWindow:
    """Read only the part of a large raster that a mission needs.

    A 1" SRTM tile (3601 x 3601, 13 M cells) covers about 110 x 110 km; a mission
    between two points a few kilometres apart needs a small part of it, and planning the
    whole tile would take minutes and gigabytes. The window is the smallest block of
    cells that holds the start and goal with `margin_m` around them on every side, and
    the observers (the terrain between them and the route decides what they see), plus
    one cell, clipped to the raster.

    Attributes
    ----------
    points : tuple of (x, y)
        Start and goal (any points the route must reach) in `crs`; the margin is kept
        around them.
    crs : str or None
        CRS of `points` and `observers`: ``"EPSG:4326"`` (lon, lat degrees; the
        default), any CRS :func:`planner.geo.parse_crs` reads, or None for the raster's
        own CRS.
    observers : tuple of (x, y)
        Observers in `crs`: inside the window, without a margin of their own.
    lonlat_observers : tuple of (lon, lat)
        More observers in WGS84 degrees (e.g. read from GeoJSON).
    margin_m : float or None
        Distance kept around `points`, metres; None: half the distance between them, at
        least :data:`MIN_WINDOW_MARGIN_M`, so a route may bow out.
    above_cells : int
        Only rasters with more cells than this are windowed; smaller ones are read whole.
    """

    points: tuple[tuple[float, float], ...] = ()
    crs: str | None = "EPSG:4326"
    observers: tuple[tuple[float, float], ...] = ()
    lonlat_observers: tuple[tuple[float, float], ...] = ()
    margin_m: float | None = None
    above_cells: int = DEFAULT_WINDOW_CELLS


def read_terrain(
    data: bytes,
    *,
    name: str | None = None,
    crs: str | None = None,
    prj: str | None = None,
    vertical_datum: str | None = None,
    max_cells: int = DEFAULT_MAX_CELLS,
    window: TerrainWindow | None = None,
) -> Terrain | Mesh:
    """Decode a DEM raster or a terrain mesh into the local ENU frame.

    Parameters
    ----------
    data : bytes
        The file's content.
    name : str, optional
        The file name. Its suffix picks the format (otherwise the content is sniffed);
        an SRTM tile needs its original name (``N00E010.hgt``), which holds its position.
    crs : str, optional
        Horizontal CRS stated by the caller (``"EPSG:27700"``, WKT, PROJ). It overrides
        what the file says, so a file whose own CRS is wrong can still be used.
    prj : str, optional
        Content of an ESRI ``.prj`` sidecar (for ``.asc`` grids).
    vertical_datum : str, optional
        What the heights are measured from, overriding what the source says.
    max_cells : int
        Largest accepted raster (cells, checked from the header before any pixel is
        read) or mesh (vertices). With `window`, the limit applies to the window.
    window : TerrainWindow, optional
        Read a raster larger than ``window.above_cells`` only around the mission's
        points; ``georef.window`` then says which cells were read. Meshes and ``.npz``
        grids are always read whole.

    Returns
    -------
    Terrain or Mesh
        A raster tile, or a cleaned TIN (not yet smoothed; see :func:`planner.build_mesh`).

    Raises
    ------
    UnknownFormatError, CorruptFileError, MissingCRSError, CRSMismatchError,
    NoDataError, NonFiniteError, TerrainTooLargeError
    """
    if not data:
        raise CorruptFileError(f"{name or 'terrain file'} is empty")
    suffix = PurePath(name).suffix.lower() if name else ""
    kind = suffix if suffix in RASTER_SUFFIXES or suffix in MESH_SUFFIXES else _sniff(data)
    if kind == ".npz":
        return _read_npz(data, crs=crs, vertical_datum=vertical_datum, max_cells=max_cells)
    if kind in MESH_SUFFIXES:
        return _read_mesh(data, kind, crs=crs, vertical_datum=vertical_datum, max_cells=max_cells)
    if kind in RASTER_SUFFIXES or kind == "raster":
        return _read_raster(
            data,
            name=PurePath(name).name if name else None,
            driver=RASTER_SUFFIXES.get(kind),
            crs=crs,
            prj=prj,
            vertical_datum=vertical_datum,
            max_cells=max_cells,
            window=window,
        )
    raise UnknownFormatError(
        f"{name or 'data'} is not a terrain format ridgevalley reads "
        "(GeoTIFF, SRTM .hgt, ESRI .asc, .npz DEM, PLY/OBJ/OFF/STL mesh)"
    )


def _sniff(data: bytes) -> str:
    """Guess the format from the first bytes; returns a suffix or ``"raster"``/``""``."""
    head = data[:512]
    if head[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        return ".tif"
    if head[:4] == b"PK\x03\x04":
        return ".npz"
    if head[:4] == b"ply\n" or head[:5] == b"ply\r\n":
        return ".ply"
    if head[:3] == b"OFF":
        return ".off"
    text = head.lstrip().lower()
    if text.startswith(b"ncols") or text.startswith(b"nrows"):
        return ".asc"
    if re.match(rb"(#[^\n]*\n|\s)*(v|o|mtllib|g)\s", head):
        return ".obj"
    if text.startswith(b"solid"):
        return ".stl"
    return ""


# -- rasters ---------------------------------------------------------------------------


def _read_raster(
    data: bytes,
    *,
    name: str | None,
    driver: str | None,
    crs: str | None,
    prj: str | None,
    vertical_datum: str | None,
    max_cells: int,
    window: TerrainWindow | None,
) -> Terrain:
    import rasterio
    from rasterio.errors import RasterioError
    from rasterio.io import MemoryFile

    if driver == "SRTMHGT":
        _check_hgt(data, name or "")
    label = name or "raster"
    with warnings.catch_warnings():
        # GDAL reports "not georeferenced" as a warning; the missing CRS is our error below.
        warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
        try:
            with (
                MemoryFile(data, filename=name) as memfile,
                memfile.open(driver=[driver] if driver else None) as ds,
            ):
                cells = ds.width * ds.height
                if cells > max_cells and window is None:
                    raise TerrainTooLargeError(cells, max_cells, advice=_CROP_ADVICE)
                if ds.count < 1:
                    raise CorruptFileError(f"{label} has no raster band")
                if ds.count > 1:  # a DEM has one band; many bands are imagery (or a ruse)
                    raise UnknownFormatError(
                        f"{label} has {ds.count} bands; a DEM has one (heights)"
                    )
                source_crs = _raster_crs(ds.crs, crs=crs, prj=prj, label=label)
                part = None
                if window is not None and cells > window.above_cells:
                    part = _window_cells(ds, source_crs, window)
                    cells = part.rows * part.cols
                    label = f"the part of {label} around the mission's points"
                if cells > max_cells:
                    raise TerrainTooLargeError(
                        cells,
                        max_cells,
                        advice=_CROP_ADVICE if part is None else _window_advice(part),
                    )
                if part is None:
                    band = ds.read(1, masked=True)
                    transform = ds.transform
                else:
                    box = rasterio.windows.Window(part.col_off, part.row_off, part.cols, part.rows)
                    band = ds.read(1, masked=True, window=box)
                    # The window's own geotransform, its origin moved to the first cell
                    # (by hand: rasterio's window_transform multiplies affines with `*`,
                    # which affine >= 3.1 deprecates).
                    a, b, c, d, e, f = ds.transform[:6]
                    transform = type(ds.transform)(
                        a,
                        b,
                        c + a * part.col_off + b * part.row_off,
                        d,
                        e,
                        f + d * part.col_off + e * part.row_off,
                    )
                nodata = ds.nodata
                fmt = ds.driver
        except RasterioError as exc:
            if driver is None:
                raise UnknownFormatError(f"{label} is not a raster GDAL can read") from exc
            raise CorruptFileError(f"{label} is corrupt or truncated ({_first_line(exc)})") from exc
    values = np.asarray(band.data, dtype=np.float64)
    valid = ~np.ma.getmaskarray(band)
    if nodata is not None and np.isnan(nodata):
        valid &= ~np.isnan(values)
    if np.isinf(values[valid]).any() or np.isnan(values[valid]).any():
        raise NonFiniteError(
            f"{label} holds NaN or infinite heights that it does not declare as no-data"
        )
    datum = vertical_datum or (SRTM_DATUM if fmt == "SRTMHGT" else _vertical_datum(source_crs))
    grid = np.indices(values.shape, dtype=np.float64)  # (2, H, W): row, col
    xs, ys = _apply(transform, grid[1] + 0.5, grid[0] + 0.5)  # cell centres in the source CRS
    h, w = values.shape
    edge_cols, edge_rows = _outline_of_cells(h, w)
    edge_x, edge_y = _apply(transform, edge_cols, edge_rows)
    terrain = _georeferenced_terrain(
        values, valid, xs, ys, source_crs, datum, fmt, label, edges=(edge_x, edge_y)
    )
    if part is None or terrain.georef is None:
        return terrain
    georef = replace(terrain.georef, window=part, notes=(*terrain.georef.notes, part.summary))
    return replace(terrain, georef=georef)


_CROP_ADVICE = (
    "crop it to the mission's area (gdal_translate -projwin WEST NORTH EAST SOUTH in.tif "
    "out.tif) or resample it (gdalwarp -tr), or raise the limit"
)


_MESH_ADVICE = "decimate the mesh to fewer vertices, or raise the limit"


def _window_advice(part: RasterWindow) -> str:
    return (
        f"that is the window of {part.rows:,} x {part.cols:,} cells around the mission's "
        f"points with a margin of {part.margin_m:,.0f} m; bring the points closer, give a "
        "smaller margin, resample the raster (gdalwarp -tr) or raise the limit"
    )


def _window_cells(ds: Any, source_crs: CRS, window: TerrainWindow) -> RasterWindow:
    """Return the cells of `ds` that the window asks for (see :class:`TerrainWindow`).

    The margin is laid off on the ellipsoid (16 geodesic offsets round each of start and
    goal); those offsets, the points and the observers go to the raster's CRS and then to
    pixels through the inverse geotransform, so a projected, rotated or south-up raster,
    or one across the antimeridian, gets the cells that hold them.
    """
    from pyproj import Geod, Transformer

    points_crs = source_crs if window.crs is None else parse_crs(window.crs)
    lon, lat = _lonlat_points(window.points, points_crs)
    seen_lon, seen_lat = _lonlat_points(window.observers, points_crs)
    extra = np.asarray(window.lonlat_observers, dtype=np.float64).reshape(-1, 2)
    seen_lon, seen_lat = np.append(seen_lon, extra[:, 0]), np.append(seen_lat, extra[:, 1])
    if len(lon) + len(seen_lon) == 0:
        raise PointOffTerrainError(
            "no mission point (start, goal or observer)",
            where="on the Earth, so the part of the raster to read is unknown",
        )
    geod = Geod(ellps="WGS84")
    margin = window.margin_m
    if margin is None:
        i, j = np.triu_indices(len(lon), k=1)
        spread = float(np.max(geod.inv(lon[i], lat[i], lon[j], lat[j])[2])) if len(i) else 0.0
        margin = max(MIN_WINDOW_MARGIN_M, 0.5 * spread)
    n = len(lon)
    far_lon, far_lat, _ = geod.fwd(
        np.repeat(lon, 16),
        np.repeat(np.clip(lat, -89.9, 89.9), 16),
        np.tile(np.arange(16) * 22.5, n),
        np.full(16 * n, margin),
    )
    all_lon = np.concatenate([lon, np.asarray(far_lon), seen_lon])
    all_lat = np.concatenate([lat, np.asarray(far_lat), seen_lat])
    dst = Transformer.from_crs("EPSG:4326", source_crs, always_xy=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # inf for points the CRS cannot hold
        x, y = (np.asarray(v, dtype=np.float64) for v in dst.transform(all_lon, all_lat))
    if source_crs.is_geographic:  # longitudes next to the raster's own (it may pass 180)
        centre = float(_apply(ds.transform, np.array(ds.width / 2), np.array(ds.height / 2))[0])
        x = centre + (x - centre + 180.0) % 360.0 - 180.0
    cols, rows = _apply(~ds.transform, x, y)
    ok = np.isfinite(cols) & np.isfinite(rows)
    if not ok.any():
        raise PointOffTerrainError(
            "the mission's points", where=f"outside the raster's CRS ({crs_label(source_crs)})"
        )
    cols, rows = cols[ok], rows[ok]
    # cells floor(min) .. floor(max), one more on each side: a point in a border cell
    # stays inside the mesh of the cell centres
    col0 = max(0, int(np.floor(cols.min())) - 1)
    row0 = max(0, int(np.floor(rows.min())) - 1)
    col1 = min(ds.width, int(np.floor(cols.max())) + 2)
    row1 = min(ds.height, int(np.floor(rows.max())) + 2)
    if col1 - col0 < 2 or row1 - row0 < 2:
        raise PointOffTerrainError(
            f"the mission's points and {margin:,.0f} m around them", where="outside the raster"
        )
    return RasterWindow(
        source_rows=ds.height,
        source_cols=ds.width,
        row_off=row0,
        col_off=col0,
        rows=row1 - row0,
        cols=col1 - col0,
        margin_m=float(margin),
    )


def _lonlat_points(
    points: tuple[tuple[float, float], ...], crs: CRS
) -> tuple[FloatArray, FloatArray]:
    """Return the finite (lon, lat) of `points` given in `crs`, degrees."""
    xy = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    lon, lat = lonlat_of(crs, xy[:, 0], xy[:, 1])
    ok = np.isfinite(lon) & np.isfinite(lat) & (np.abs(lat) <= 90)
    return lon[ok], lat[ok]


def _apply(transform: Any, cols: FloatArray, rows: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Pixel (col, row) -> CRS (x, y) through an affine geotransform, elementwise."""
    a, b, c, d, e, f = (float(v) for v in tuple(transform)[:6])
    return a * cols + b * rows + c, d * cols + e * rows + f


def _outline_of_cells(h: int, w: int) -> tuple[FloatArray, FloatArray]:
    """(col, row) pixel coordinates around the raster's outer cell edges, densified."""
    c = np.linspace(0.0, w, 65)
    r = np.linspace(0.0, h, 65)
    cols = np.concatenate([c, np.full_like(r, w), c[::-1], np.zeros_like(r)])
    rows = np.concatenate([np.zeros_like(c), r, np.full_like(c, h), r[::-1]])
    return cols, rows


def _check_hgt(data: bytes, name: str) -> None:
    """SRTM tiles are raw squares of 1201^2 (3") or 3601^2 (1") big-endian int16."""
    if len(data) not in (1201 * 1201 * 2, 3601 * 3601 * 2):
        raise CorruptFileError(
            f"{name} has {len(data):,} bytes; an SRTM tile has {1201 * 1201 * 2:,} (3 arc-second) "
            f"or {3601 * 3601 * 2:,} (1 arc-second): it is truncated or not SRTM"
        )
    if not re.fullmatch(r"[NS]\d{2}[EW]\d{3}\.hgt", name, flags=re.IGNORECASE):
        raise MissingCRSError(
            f"an SRTM .hgt file is placed by its name (like N00E010.hgt); {name!r} says nowhere"
        )


def _raster_crs(file_crs: Any, *, crs: str | None, prj: str | None, label: str) -> CRS:
    if crs is not None:
        return parse_crs(crs)
    if prj is not None:
        return parse_crs(prj)
    if file_crs is not None:
        return parse_crs(file_crs.to_wkt())
    raise MissingCRSError(
        f"{label} does not say its coordinate reference system; state it (e.g. --crs EPSG:4326)"
    )


def _vertical_datum(crs: CRS) -> str:
    for sub in crs.sub_crs_list:
        if sub.is_vertical:
            return sub.name
    return "unknown"


def _georeferenced_terrain(
    values: FloatArray,
    valid: Any,
    xs: FloatArray,
    ys: FloatArray,
    source_crs: CRS,
    datum: str,
    fmt: str,
    label: str,
    *,
    edges: tuple[FloatArray, FloatArray],
) -> Terrain:
    """Place a raster of cell centres given in `source_crs` into a local frame.

    `edges` are points on the outer cell edges in `source_crs`, for the bounds.
    """
    if int(valid.sum()) < 3:
        raise NoDataError(f"{label} holds no elevation data (every cell is no-data)")
    corners_x = np.array([xs[0, 0], xs[0, -1], xs[-1, 0], xs[-1, -1]])
    corners_y = np.array([ys[0, 0], ys[0, -1], ys[-1, 0], ys[-1, -1]])
    check_coordinates_fit(source_crs, corners_x, corners_y, label)
    frame = _frame_for(source_crs, corners_x, corners_y)
    x_m, y_m = frame.from_crs(source_crs, xs.ravel(), ys.ravel())
    georef = GeoReference(
        frame=frame,
        source_crs=crs_label(source_crs),
        vertical_datum=datum,
        source_format=fmt,
        bounds_lonlat=_bounds_lonlat(source_crs, *edges),
    )
    return Terrain(
        elevation_m=fill_nodata(values, valid),
        valid=valid,
        x_m=x_m.reshape(values.shape),
        y_m=y_m.reshape(values.shape),
        georef=georef,
    )


def _bounds_lonlat(crs: CRS, x: FloatArray, y: FloatArray) -> tuple[float, float, float, float]:
    lon, lat = lonlat_of(crs, x, y)
    return (float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max()))


def _frame_for(crs: CRS, x: FloatArray, y: FloatArray) -> LocalFrame:
    """Return the local frame tangent at the centre of the points' bounding box."""
    lon, lat = lonlat_of(crs, x, y)
    # Unwrap so a tile across the antimeridian gets its true centre.
    lon = np.degrees(np.unwrap(np.radians(lon)))
    lon0 = (float(lon.min() + lon.max()) / 2 + 180.0) % 360.0 - 180.0
    return LocalFrame(lon0_deg=lon0, lat0_deg=float(lat.min() + lat.max()) / 2)


def _first_line(exc: BaseException) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__


# -- the matplotlib-style npz DEM ------------------------------------------------------


_NPZ_SCALARS = ("xmin", "xmax", "ymin", "ymax", "dx", "dy")


def _npz_fields(data: bytes, max_cells: int) -> dict[str, np.ndarray]:
    """Read the DEM members of an ``.npz`` archive, checking each before inflating it.

    An archive is a zip: a few hundred bytes can inflate to gigabytes. Only a DEM's
    members are read (others are skipped unread); each one's ``.npy`` header (shape and
    dtype) is read first, its declared inflated size must match it, the elevation must
    be a 2-D numeric array within `max_cells` and the bounds numeric scalars (or
    one-element arrays), and only then is it inflated.
    """
    import zipfile

    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise CorruptFileError(f"the .npz archive is corrupt ({_first_line(exc)})") from exc
    fields: dict[str, np.ndarray] = {}
    with archive:
        for info in archive.infolist():
            key = info.filename.removesuffix(".npy")
            if key != "elevation" and key not in _NPZ_SCALARS:
                continue  # not a DEM field: never inflated (np.load ignored them too)
            try:
                with archive.open(info) as member:
                    version = np.lib.format.read_magic(member)
                    if version not in ((1, 0), (2, 0)):
                        raise CorruptFileError(f"the .npz {key} has .npy version {version}")
                    read_header = (
                        np.lib.format.read_array_header_1_0
                        if version == (1, 0)
                        else np.lib.format.read_array_header_2_0
                    )
                    shape, fortran, dtype = read_header(member)
                    cells = int(np.prod(shape, dtype=np.int64)) if shape else 1
                    if dtype.hasobject or dtype.kind not in "iuf":
                        raise CorruptFileError(f"the .npz {key} is not numeric ({dtype})")
                    if key == "elevation":
                        if len(shape) != 2:
                            raise CorruptFileError(
                                f"the .npz elevation must be 2-D, got shape {shape}"
                            )
                        if cells > max_cells:
                            raise TerrainTooLargeError(cells, max_cells, advice=_CROP_ADVICE)
                    elif cells != 1:  # a scalar, or a one-element array
                        raise CorruptFileError(f"the .npz {key} must be a scalar, got {shape}")
                    if info.file_size > cells * dtype.itemsize + 65_536:
                        raise CorruptFileError(
                            f"the .npz {key} inflates to {info.file_size:,} bytes, more than its "
                            f"header's {shape} {dtype} needs"
                        )
                    values = np.frombuffer(member.read(cells * dtype.itemsize), dtype=dtype)
            except InvalidTerrainError:
                raise
            except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
                raise CorruptFileError(
                    f"the .npz member {info.filename!r} is corrupt ({_first_line(exc)})"
                ) from exc
            if values.size != cells:
                raise CorruptFileError(f"the .npz {key} is truncated")
            if key == "elevation":
                fields[key] = values.reshape(shape, order="F" if fortran else "C")
            else:  # a one-element array is the same scalar
                fields[key] = values.reshape(())
    return fields


def _read_npz(
    data: bytes, *, crs: str | None, vertical_datum: str | None, max_cells: int
) -> Terrain:
    """Read an ``.npz`` holding ``elevation`` (H, W) and ``xmin, xmax, ymin, ymax``.

    This is the layout of matplotlib's sample ``jacksboro_fault_dem.npz`` (a USGS
    3 arc-second DEM in lon/lat). Its ``ymin`` holds the *northern* edge and ``ymax``
    the southern one; row 0 is the north edge (the Jacksboro fault and Pine Mountain
    come out in their mapped NW-SE and NE-SW directions only that way). So the bounds
    are read as an unordered pair, never trusted by name.
    """
    fields = _npz_fields(data, max_cells)
    missing = {"elevation", "xmin", "xmax", "ymin", "ymax"} - fields.keys()
    if missing:
        raise UnknownFormatError(f"the .npz archive lacks DEM fields {sorted(missing)}")
    elevation = np.asarray(fields["elevation"], dtype=np.float64)
    if elevation.ndim != 2:
        raise CorruptFileError(f"the .npz elevation must be 2-D, got shape {elevation.shape}")
    if elevation.size > max_cells:
        raise TerrainTooLargeError(elevation.size, max_cells, advice=_CROP_ADVICE)
    h, w = elevation.shape
    west, east = sorted((float(fields["xmin"]), float(fields["xmax"])))
    south, north = sorted((float(fields["ymin"]), float(fields["ymax"])))
    source_crs = parse_crs(crs or "EPSG:4326")
    if np.isinf(elevation).any():
        raise NonFiniteError("the .npz elevation holds infinite values")
    valid = np.isfinite(elevation)
    dx, dy = (east - west) / w, (north - south) / h
    for key, step in (("dx", dx), ("dy", dy)):
        if key in fields and not np.isclose(float(fields[key]), step, rtol=1e-3):
            raise CorruptFileError(
                f"the .npz bounds give a cell size of {step:.8g} but {key} says "
                f"{float(fields[key]):.8g}"
            )
    cols = west + (np.arange(w) + 0.5) * dx
    rows = north - (np.arange(h) + 0.5) * dy
    xs, ys = np.meshgrid(cols, rows)
    datum = vertical_datum or _vertical_datum(source_crs)
    edge_x = np.array([west, east, east, west])
    edge_y = np.array([north, north, south, south])
    return _georeferenced_terrain(
        elevation, valid, xs, ys, source_crs, datum, "npz", "npz DEM", edges=(edge_x, edge_y)
    )


# -- meshes ----------------------------------------------------------------------------


def _read_mesh(
    data: bytes,
    suffix: str,
    *,
    crs: str | None,
    vertical_datum: str | None,
    max_cells: int,
) -> Mesh:
    import trimesh

    label = f"{suffix[1:].upper()} mesh"
    header_crs = _ply_header_crs(data) if suffix == ".ply" else None
    declared = _ply_vertex_count(data) if suffix == ".ply" else None
    if declared is not None and declared > max_cells:
        raise TerrainTooLargeError(declared, max_cells, advice=_MESH_ADVICE, mesh=True)
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=suffix[1:], process=False, force="mesh")
        if not isinstance(loaded, trimesh.Trimesh):
            raise CorruptFileError(f"{label} holds no triangle mesh")
        vertices = np.asarray(loaded.vertices, dtype=np.float64)
        faces = np.asarray(loaded.faces, dtype=np.int64)
    except Exception as exc:  # trimesh raises anything from struct.error to IndexError
        raise CorruptFileError(f"{label} is corrupt or truncated ({_first_line(exc)})") from exc
    if declared is not None and len(vertices) != declared:  # first: it names the lie
        raise CorruptFileError(f"{label} declares {declared} vertices but holds {len(vertices)}")
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 3:
        raise CorruptFileError(f"{label} has no usable vertices")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise CorruptFileError(f"{label} has no triangles")
    if len(vertices) > max_cells:
        raise TerrainTooLargeError(len(vertices), max_cells, advice=_MESH_ADVICE, mesh=True)
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise CorruptFileError(f"{label} has faces that point at vertices that do not exist")
    if not np.isfinite(vertices).all():
        raise NonFiniteError(f"{label} has NaN or infinite vertex coordinates")
    if crs is None and header_crs is None:
        raise MissingCRSError(
            f"{label} does not say its coordinate reference system; "
            "state it (e.g. --crs EPSG:27700)"
        )
    source_crs = parse_crs(crs if crs is not None else header_crs)
    lo, hi = vertices[:, :2].min(axis=0), vertices[:, :2].max(axis=0)
    bbox_x = np.array([lo[0], hi[0], lo[0], hi[0]])
    bbox_y = np.array([lo[1], lo[1], hi[1], hi[1]])
    told = "stated" if crs is not None else "in its header"
    check_coordinates_fit(source_crs, bbox_x, bbox_y, f"{label} ({crs_label(source_crs)} {told})")
    frame = _own_frame(source_crs) or _frame_for(source_crs, bbox_x, bbox_y)
    x_m, y_m = frame.from_crs(source_crs, vertices[:, 0], vertices[:, 1])
    local = np.column_stack([x_m, y_m, vertices[:, 2]])
    local, faces, notes = clean_tin(local, faces)
    log.debug("%s cleaned: %s", label, "; ".join(notes))
    georef = GeoReference(
        frame=frame,
        source_crs=crs_label(source_crs),
        vertical_datum=vertical_datum or _vertical_datum(source_crs),
        source_format=suffix[1:],
        bounds_lonlat=_bounds_lonlat(source_crs, vertices[:, 0], vertices[:, 1]),
        notes=notes,
    )
    return Mesh(vertices=local, faces=faces, georef=georef)


_LOCAL_FRAME = re.compile(
    r"\+proj=tmerc \+lat_0=(?P<lat>\S+) \+lon_0=(?P<lon>\S+) \+k=1 \+x_0=0 \+y_0=0 \+ellps=WGS84"
)


def _own_frame(crs: CRS) -> LocalFrame | None:
    """Return the LocalFrame that `crs` is, if it is one (a mesh ridgevalley wrote)."""
    text = crs.srs if isinstance(crs.srs, str) else ""  # the text the CRS was made from
    match = _LOCAL_FRAME.match(text)
    if match is None:
        return None
    return LocalFrame(lon0_deg=float(match["lon"]), lat0_deg=float(match["lat"]))


def _ply_header(data: bytes) -> str:
    end = data.find(b"end_header", 0, 65536)
    return data[:end].decode("ascii", errors="replace") if end > 0 else ""


def _ply_header_crs(data: bytes) -> str | None:
    match = re.search(r"^comment\s+crs:?\s*(\S.*?)\s*$", _ply_header(data), flags=re.M | re.I)
    return match.group(1) if match else None


def _ply_vertex_count(data: bytes) -> int | None:
    match = re.search(r"^element\s+vertex\s+(\d+)", _ply_header(data), flags=re.M)
    return int(match.group(1)) if match else None


def clean_tin(
    vertices: FloatArray, faces: IndexArray, *, merge_m: float = 1e-3
) -> tuple[FloatArray, IndexArray, tuple[str, ...]]:
    """Clean a messy terrain mesh into a 2.5-D height field.

    Vertices closer than `merge_m` in plan view are merged (heights averaged); then
    faces that repeat a vertex or have zero area in plan view, duplicate faces and
    unreferenced vertices are dropped, and every face is turned counter-clockwise
    seen from +z.

    Parameters
    ----------
    vertices : ndarray of shape (V, 3), float64
        Local ENU metres.
    faces : ndarray of shape (F, 3), int64
    merge_m : float
        Plan-view distance under which vertices are one point, metres.

    Returns
    -------
    vertices : ndarray of shape (V', 3), float64
    faces : ndarray of shape (F', 3), int64
    notes : tuple of str
        What was changed, for humans (empty when nothing was).

    Raises
    ------
    InvalidTerrainError
        If nothing is left.
    """
    notes: list[str] = []
    keys = np.rint(vertices[:, :2] / merge_m).astype(np.int64)
    _, group, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    group = group.ravel()
    if len(counts) < len(vertices):
        z = np.bincount(group, weights=vertices[:, 2]) / counts
        xy = np.zeros((len(counts), 2))
        np.add.at(xy, group, vertices[:, :2])
        xy /= counts[:, None]
        notes.append(
            f"merged {len(vertices) - len(counts):,} vertices sharing a plan position "
            f"with another ({int((counts > 1).sum()):,} groups)"
        )
        vertices = np.column_stack([xy, z])
        faces = group[faces]
    repeated = (
        (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    )
    p = vertices[faces]
    area2 = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (
        p[:, 2, 0] - p[:, 0, 0]
    )
    degenerate = repeated | (np.abs(area2) <= 1e-9)
    if degenerate.any():
        notes.append(f"dropped {int(degenerate.sum()):,} triangles of zero area in plan view")
        faces = faces[~degenerate]
    if len(faces) == 0:
        raise InvalidTerrainError("the mesh has no triangle of non-zero area in plan view")
    _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    if len(first) < len(faces):
        notes.append(f"dropped {len(faces) - len(first):,} duplicate triangles")
        faces = faces[np.sort(first)]
    faces = orient_up(vertices, faces)
    folded = _folded_faces(vertices, faces)
    if folded.any():
        notes.append(
            f"dropped {int(folded.sum()):,} triangles overlapping a larger one in plan view "
            "(an edge with two triangles on the same side)"
        )
        faces = faces[~folded]
    used = np.zeros(len(vertices), dtype=bool)
    used[faces.ravel()] = True
    if not used.all():
        notes.append(f"dropped {int((~used).sum()):,} vertices that no triangle uses")
        renumber = np.cumsum(used) - 1
        vertices, faces = vertices[used], renumber[faces]
    return vertices, faces, tuple(notes)


def _folded_faces(vertices: FloatArray, faces: IndexArray) -> BoolArray:
    """Mask (F,) of faces to drop so that no edge has two faces on the same side.

    In a height field each edge has at most one counter-clockwise face on its left and
    one on its right. Where several claim the same side they overlap in plan view; the
    largest is kept.
    """
    a = faces.ravel()
    b = faces[:, [1, 2, 0]].ravel()
    face = np.repeat(np.arange(len(faces)), 3)
    lo, hi, left = np.minimum(a, b), np.maximum(a, b), a < b
    p = vertices[faces][:, :, :2]
    u, v = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    area = np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])[face]
    order = np.lexsort((-area, left, hi, lo))
    key = np.column_stack([lo, hi, left])[order]
    repeat = np.r_[False, (key[1:] == key[:-1]).all(axis=1)]
    drop = np.zeros(len(faces), dtype=bool)
    drop[face[order][repeat]] = True
    return drop


# -- description -----------------------------------------------------------------------


def describe(terrain: Terrain | Mesh) -> dict[str, Any]:
    """Summarise a terrain as plain JSON-ready data (the ``ridgevalley info`` output).

    Returns
    -------
    dict
        ``format``, ``crs``, ``vertical_datum``, ``size`` ({rows, cols} or {vertices,
        faces}), ``resolution_m``, ``bounds_lonlat`` ({west, south, east, north}, degrees),
        ``elevation_m`` ({min, max, mean} over valid data), ``nodata_fraction``,
        ``local_frame`` (PROJ string of the local ENU frame), ``notes``, and ``window``
        (the part of a larger raster that was read: ``source_size``, ``size``,
        ``row_off``, ``col_off``, ``margin_m``; None when the whole file was read).
    """
    georef = terrain.georef
    if isinstance(terrain, Terrain):
        z = terrain.elevation_m[terrain.valid]
        dy_m, dx_m = terrain.spacing_m
        size: dict[str, int] = {"rows": terrain.shape[0], "cols": terrain.shape[1]}
        resolution: dict[str, float] = {"x": round(dx_m, 3), "y": round(dy_m, 3)}
        nodata = terrain.nodata_fraction
    else:
        z = terrain.raw_z_m
        size = {"vertices": terrain.n_vertices, "faces": len(terrain.faces)}
        lengths = terrain.edge_lengths_m
        resolution = {
            "mean_edge": round(float(lengths.mean()), 3),
            "min_edge": round(float(lengths.min()), 3),
            "max_edge": round(float(lengths.max()), 3),
        }
        nodata = 0.0
    out: dict[str, Any] = {
        "format": georef.source_format if georef else "array",
        "crs": georef.source_crs if georef else None,
        "vertical_datum": georef.vertical_datum if georef else "unknown",
        "size": size,
        "resolution_m": resolution,
        "bounds_lonlat": None,
        "elevation_m": {
            "min": round(float(z.min()), 3),
            "max": round(float(z.max()), 3),
            "mean": round(float(z.mean()), 3),
        },
        "nodata_fraction": round(nodata, 6),
        "local_frame": georef.frame.proj4 if georef else None,
        "notes": list(georef.notes) if georef else [],
        "window": None,
    }
    if georef is not None and georef.window is not None:
        out["window"] = georef.window.as_json()
    if georef is not None and georef.bounds_lonlat is not None:
        west, south, east, north = georef.bounds_lonlat
        out["bounds_lonlat"] = {
            "west": round(west, 7),
            "south": round(south, 7),
            "east": round(east, 7),
            "north": round(north, 7),
        }
    return out


def with_datum(terrain: Terrain | Mesh, vertical_datum: str) -> Terrain | Mesh:
    """Return `terrain` with its vertical datum replaced (the caller knows better)."""
    if terrain.georef is None:
        raise InvalidTerrainError("a terrain without georeference has no vertical datum to set")
    return replace(terrain, georef=replace(terrain.georef, vertical_datum=vertical_datum))
