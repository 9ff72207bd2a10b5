"""Terrain readers: every format a user has, the real shared DEMs, every bad input's code."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import rasterio
from affine import Affine
from rasterio.io import MemoryFile

from planner.errors import (
    CorruptFileError,
    CRSMismatchError,
    MissingCRSError,
    NoDataError,
    NonFiniteError,
    TerrainTooLargeError,
    UnknownFormatError,
)
from planner.mesh import build_mesh
from planner.params import MeshParams
from planner.terrain import _apply, describe, read_terrain
from planner.types import Mesh, Terrain


def from_origin(west: float, north: float, dx: float, dy: float) -> Affine:
    """North-up geotransform (rasterio's own from_origin warns under affine >= 3.1)."""
    return Affine(dx, 0.0, west, 0.0, -dy, north)


def geotiff(
    z: np.ndarray,
    *,
    crs: str | None,
    transform: rasterio.Affine,
    nodata: float | None = None,
    **options: object,
) -> bytes:
    """Encode `z` as a one-band GeoTIFF in memory."""
    profile = {
        "driver": "GTiff",
        "height": z.shape[0],
        "width": z.shape[1],
        "count": 1,
        "dtype": z.dtype.name,
        "transform": transform,
        "nodata": nodata,
        **options,
    }
    if crs is not None:
        profile["crs"] = crs
    with MemoryFile() as memfile:
        with memfile.open(**profile) as ds:
            ds.write(z, 1)
        return bytes(memfile.read())


# -- the shared real DEMs (numbers from ../shared/data/dem/README.md) ---------------


def test_srtm_geotiff_in_utm(shared_dem):
    path: Path = shared_dem("srtm_bigtujunga30m_utm11.tif")
    terrain = read_terrain(path.read_bytes(), name=path.name)
    assert isinstance(terrain, Terrain)
    info = describe(terrain)
    assert info["crs"] == "EPSG:32611"
    assert info["size"] == {"rows": 643, "cols": 1197}
    # 30 m UTM cells; the local frame's scale differs from UTM's 0.9996 by 4e-4
    assert info["resolution_m"]["x"] == pytest.approx(30.0, rel=2e-3)
    assert info["elevation_m"]["min"] == 315 and info["elevation_m"]["max"] == 2295
    b = info["bounds_lonlat"]
    assert (b["west"], b["east"]) == pytest.approx((-118.346, -117.953), abs=1e-3)
    assert (b["south"], b["north"]) == pytest.approx((34.231, 34.409), abs=1e-3)
    assert info["nodata_fraction"] == 0.0


def test_srtm_hgt_is_placed_by_its_name(shared_dem):
    path: Path = shared_dem("N00E010.hgt")
    terrain = read_terrain(path.read_bytes(), name=path.name)
    info = describe(terrain)
    assert info["format"] == "SRTMHGT"
    assert info["vertical_datum"] == "EGM96 geoid"
    assert info["size"] == {"rows": 1201, "cols": 1201}
    b = info["bounds_lonlat"]
    assert b == pytest.approx(
        {"west": 9.999583, "south": -0.000417, "east": 11.000417, "north": 1.000417}, abs=1e-6
    )
    assert info["elevation_m"]["min"] == 1 and info["elevation_m"]["max"] == 1005
    # 1/1200 degree: 92.6 m N-S, and E-W at the equator
    dy_m, dx_m = terrain.spacing_m
    assert dy_m == pytest.approx(92.1, abs=0.3) and dx_m == pytest.approx(92.8, abs=0.3)
    # sample (i, j) sits at lat 1 - i/1200, lon 10 + j/1200 (README)
    assert terrain.georef is not None
    lon, lat = terrain.georef.frame.to_lonlat(
        terrain.x_m[[0, 600], [0, 1200]], terrain.y_m[[0, 600], [0, 1200]]
    )
    np.testing.assert_allclose(lon, [10.0, 11.0], atol=1e-9)
    np.testing.assert_allclose(lat, [1.0, 0.5], atol=1e-9)
    raw = np.frombuffer(path.read_bytes(), dtype=">i2").reshape(1201, 1201)
    np.testing.assert_array_equal(terrain.elevation_m, raw)


def test_esri_ascii_grid_needs_a_crs(shared_dem):
    path: Path = shared_dem("boulder_srtmgl3_3arcsec.asc")
    with pytest.raises(MissingCRSError, match="--crs"):
        read_terrain(path.read_bytes(), name=path.name)
    terrain = read_terrain(path.read_bytes(), name=path.name, crs="EPSG:4326")
    info = describe(terrain)
    assert info["size"] == {"rows": 758, "cols": 758}
    b = info["bounds_lonlat"]
    assert b == pytest.approx(
        {"west": -105.81625, "south": 39.834583, "east": -105.184583, "north": 40.46625}, abs=1e-6
    )
    assert info["resolution_m"]["x"] == pytest.approx(71.0, abs=0.3)
    assert info["resolution_m"]["y"] == pytest.approx(92.6, abs=0.3)
    assert info["elevation_m"]["min"] == 1547 and info["elevation_m"]["max"] == 4320
    # a .prj sidecar's text counts as the CRS too
    wkt = rasterio.crs.CRS.from_epsg(4326).to_wkt()
    assert describe(read_terrain(path.read_bytes(), name=path.name, prj=wkt))["crs"] == "EPSG:4326"


def test_messy_tin_with_a_wrong_header_crs(shared_dem):
    path: Path = shared_dem("mdal_terrain_tin.ply")
    with pytest.raises(CRSMismatchError, match="cannot be longitudes") as caught:
        read_terrain(path.read_bytes(), name=path.name)
    assert caught.value.code == "crs_mismatch"
    mesh = read_terrain(path.read_bytes(), name=path.name, crs="EPSG:27700")
    assert isinstance(mesh, Mesh) and mesh.georef is not None
    notes = " ".join(mesh.georef.notes)
    assert "3,239 groups" in notes and "zero area" in notes
    # clean: unique plan positions, non-degenerate CCW faces, every vertex used
    assert len(np.unique(np.round(mesh.vertices[:, :2], 3), axis=0)) == mesh.n_vertices
    p = mesh.vertices[mesh.faces]
    u, v = p[:, 1, :2] - p[:, 0, :2], p[:, 2, :2] - p[:, 0, :2]
    cross = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    assert (cross > 0).all()
    assert np.bincount(mesh.faces.ravel(), minlength=mesh.n_vertices).min() > 0
    # plan area kept (README: about 3.96 km^2)
    assert 0.5 * cross.sum() / 1e6 == pytest.approx(3.96, abs=0.01)
    # Bradwell Moor / Hope Valley, Peak District
    west, south, east, north = mesh.georef.bounds_lonlat
    assert -1.80 < west < east < -1.74 and 53.31 < south < north < 53.34
    assert mesh.raw_z_m.min() == pytest.approx(178.64, abs=0.01)
    build_mesh(mesh)  # smoothing runs on the cleaned TIN


def test_jacksboro_npz_y_bounds_are_stored_north_first():
    """matplotlib's sample DEM stores the north edge as 'ymin'; row 0 is north."""
    from matplotlib import cbook

    data = Path(cbook.get_sample_data("jacksboro_fault_dem.npz", asfileobj=False)).read_bytes()
    terrain = read_terrain(data, name="jacksboro_fault_dem.npz")
    assert isinstance(terrain, Terrain) and terrain.georef is not None
    info = describe(terrain)
    assert info["bounds_lonlat"] == pytest.approx(
        {"west": -84.41375, "south": 36.44625, "east": -84.0779167, "north": 36.7329167}, abs=1e-6
    )
    _, lat = terrain.georef.frame.to_lonlat(terrain.x_m[[0, -1], 0], terrain.y_m[[0, -1], 0])
    assert lat[0] == pytest.approx(36.7329167 - 0.0008333 / 2, abs=1e-6)  # row 0 north
    assert lat[1] == pytest.approx(36.44625 + 0.0008333 / 2, abs=1e-6)


def test_npz_with_inconsistent_cell_size_is_corrupt():
    buffer = io.BytesIO()
    np.savez(buffer, elevation=np.zeros((10, 10)), xmin=0.0, xmax=1.0, ymin=0.0, ymax=1.0, dx=0.5)
    with pytest.raises(CorruptFileError, match="cell size"):
        read_terrain(buffer.getvalue(), name="dem.npz")


# -- formats, CRSs and no-data on synthetic files -----------------------------------


def test_same_terrain_written_in_two_crss_gives_the_same_mesh():
    """One analytic surface z(lon, lat), sampled on a UTM grid and on a lon/lat grid.

    Both meshes must describe the same surface: each UTM-grid vertex, placed in the
    lon/lat mesh's frame, lies on that mesh to within its linear interpolation error.
    """
    from matplotlib.tri import LinearTriInterpolator, Triangulation
    from pyproj import Transformer

    def surface(lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
        return 500 + 80 * np.sin((lon + 118.15) * 60) * np.cos((lat - 34.32) * 45)

    to_lonlat = Transformer.from_crs("EPSG:32611", "EPSG:4326", always_xy=True)
    utm_t = from_origin(390_000, 3_801_000, 30, 30)
    rows, cols = np.indices((200, 220))
    e, n = _apply(utm_t, cols + 0.5, rows + 0.5)
    z_utm = surface(*to_lonlat.transform(e, n)).astype(np.float64)
    lon_u, lat_u = to_lonlat.transform(e, n)
    step = 0.0003  # degrees: about 28 x 33 m
    geo_t = from_origin(lon_u.min() - 10 * step, lat_u.max() + 10 * step, step, step)
    shape = (
        int((lat_u.max() - lat_u.min()) / step) + 20,
        int((lon_u.max() - lon_u.min()) / step) + 20,
    )
    rows, cols = np.indices(shape)
    lon, lat = _apply(geo_t, cols + 0.5, rows + 0.5)
    z_geo = surface(lon, lat).astype(np.float64)
    utm = read_terrain(geotiff(z_utm, crs="EPSG:32611", transform=utm_t), name="a.tif")
    geo = read_terrain(geotiff(z_geo, crs="EPSG:4326", transform=geo_t), name="b.tif")
    mesh_utm = build_mesh(utm, MeshParams(smooth_m=0))
    mesh_geo = build_mesh(geo, MeshParams(smooth_m=0))
    assert mesh_utm.georef is not None and mesh_geo.georef is not None
    lon_u, lat_u = mesh_utm.georef.frame.to_lonlat(mesh_utm.vertices[:, 0], mesh_utm.vertices[:, 1])
    x, y = mesh_geo.georef.frame.from_lonlat(lon_u, lat_u)
    on_geo = LinearTriInterpolator(
        Triangulation(mesh_geo.vertices[:, 0], mesh_geo.vertices[:, 1], mesh_geo.faces),
        mesh_geo.vertices[:, 2],
    )(x, y)
    inside = ~np.ma.getmaskarray(on_geo)
    assert inside.mean() > 0.99
    diff = np.abs(np.ma.getdata(on_geo)[inside] - mesh_utm.vertices[inside, 2])
    # measured: 5 mm at most, 1.3 mm median on 160 m of relief (linear interpolation
    # between the two grids); a frame off by a rotation or scale would be metres off
    assert diff.max() < 0.05
    assert np.median(diff) < 0.01


def test_nodata_cells_become_holes_in_the_mesh():
    z = np.full((20, 30), 250, dtype=np.int16)
    z[5:9, 10:15] = -9999
    data = geotiff(
        z, crs="EPSG:32611", transform=from_origin(400_000, 3_800_000, 30, 30), nodata=-9999
    )
    terrain = read_terrain(data, name="holes.tif")
    assert isinstance(terrain, Terrain)
    assert terrain.nodata_fraction == pytest.approx(20 / 600)
    assert (terrain.elevation_m[terrain.valid] == 250).all()
    mesh = build_mesh(terrain)
    assert mesh.n_vertices == 600 - 20
    np.testing.assert_allclose(mesh.vertices[:, 2], 250.0)  # no spikes, no zeros


def test_float_raster_with_nan_nodata():
    z = np.full((10, 10), 12.5, dtype=np.float32)
    z[3, 3] = np.nan
    data = geotiff(z, crs="EPSG:4326", transform=from_origin(10, 1, 0.001, 0.001), nodata=np.nan)
    terrain = read_terrain(data, name="nan.tif")
    assert isinstance(terrain, Terrain)
    assert not terrain.valid[3, 3] and terrain.valid.sum() == 99


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_undeclared_non_finite_heights_are_refused(bad):
    z = np.full((10, 10), 12.5, dtype=np.float32)
    z[3, 3] = bad
    data = geotiff(z, crs="EPSG:4326", transform=from_origin(10, 1, 0.001, 0.001))
    with pytest.raises(NonFiniteError) as caught:
        read_terrain(data, name="bad.tif")
    assert caught.value.code == "non_finite"


def test_all_nodata_is_refused():
    z = np.full((10, 10), -1, dtype=np.int16)
    data = geotiff(z, crs="EPSG:4326", transform=from_origin(10, 1, 0.001, 0.001), nodata=-1)
    with pytest.raises(NoDataError) as caught:
        read_terrain(data, name="empty.tif")
    assert caught.value.code == "all_nodata"


def test_size_limit_is_checked_from_the_header():
    """A sparse 60000 x 60000 GeoTIFF is a few kB; reading its pixels would take 7 GB."""
    with MemoryFile() as memfile:
        with memfile.open(
            driver="GTiff",
            height=60_000,
            width=60_000,
            count=1,
            dtype="int16",
            crs="EPSG:4326",
            transform=from_origin(10, 1, 1e-5, 1e-5),
            tiled=True,
            sparse_ok=True,
            compress="deflate",
        ):
            pass
        data = bytes(memfile.read())
    assert len(data) < 1_000_000
    with pytest.raises(TerrainTooLargeError, match="3,600,000,000 cells") as caught:
        read_terrain(data, name="huge.tif")
    assert caught.value.code == "terrain_too_large"
    small = geotiff(
        np.zeros((50, 50), np.int16), crs="EPSG:4326", transform=from_origin(10, 1, 1e-3, 1e-3)
    )
    with pytest.raises(TerrainTooLargeError):
        read_terrain(small, name="small.tif", max_cells=2000)


def test_truncated_and_corrupt_files(shared_dem):
    tif = shared_dem("srtm_bigtujunga30m_utm11.tif").read_bytes()
    with pytest.raises(CorruptFileError) as caught:
        read_terrain(tif[: len(tif) // 2], name="cut.tif")
    assert caught.value.code == "corrupt_file"
    hgt = shared_dem("N00E010.hgt").read_bytes()
    with pytest.raises(CorruptFileError, match="truncated"):
        read_terrain(hgt[:-100], name="N00E010.hgt")
    with pytest.raises(CorruptFileError):
        read_terrain(b"II*\x00" + b"\x17" * 500, name="noise.tif")
    with pytest.raises(CorruptFileError, match="empty"):
        read_terrain(b"", name="x.tif")
    ply = shared_dem("mdal_terrain_tin.ply").read_bytes()
    with pytest.raises(CorruptFileError):
        read_terrain(ply[: len(ply) // 3], name="cut.ply", crs="EPSG:27700")


def test_hgt_needs_its_tile_name(shared_dem):
    hgt = shared_dem("N00E010.hgt").read_bytes()
    with pytest.raises(MissingCRSError, match="N00E010"):
        read_terrain(hgt, name="tile.hgt")


def test_unknown_formats():
    with pytest.raises(UnknownFormatError) as caught:
        read_terrain(b"just some text\n", name="notes.txt")
    assert caught.value.code == "unknown_format"
    with pytest.raises(UnknownFormatError):
        read_terrain(b"\x00\x01\x02\x03" * 100)


def test_format_is_sniffed_without_a_name(shared_dem):
    data = shared_dem("srtm_bigtujunga30m_utm11.tif").read_bytes()
    assert describe(read_terrain(data))["format"] == "GTiff"


def small_ply(header_crs: str | None, xy_scale: float = 1.0) -> bytes:
    comment = f"comment crs: {header_crs}\n" if header_crs else ""
    vertices = np.array([[0, 0, 1], [1, 0, 2], [1, 1, 3], [0, 1, 4], [0, 0, 9]], float)
    vertices[:, :2] = vertices[:, :2] * xy_scale + [500_000.0, 4_000_000.0]
    faces = [[0, 1, 2], [0, 2, 3], [4, 1, 2], [0, 0, 1]]
    lines = [
        "ply",
        "format ascii 1.0",
        comment.strip(),
        f"element vertex {len(vertices)}",
        "property double x",
        "property double y",
        "property double z",
        f"element face {len(faces)}",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    body = [" ".join(map(str, v)) for v in vertices] + [f"3 {a} {b} {c}" for a, b, c in faces]
    return ("\n".join(line for line in lines if line) + "\n" + "\n".join(body) + "\n").encode()


def test_mesh_crs_from_header_or_caller():
    with pytest.raises(MissingCRSError):
        read_terrain(small_ply(None), name="m.ply")
    mesh = read_terrain(small_ply("EPSG:32633", xy_scale=100.0), name="m.ply")
    assert isinstance(mesh, Mesh)
    assert mesh.n_vertices == 4  # vertex 4 duplicates vertex 0's plan position
    assert (
        len(mesh.faces) == 2
    )  # (4, 1, 2) duplicates (0, 1, 2) after merging; (0, 0, 1) degenerate
    assert mesh.raw_z_m.max() == 5.0  # merged heights are averaged: (1 + 9) / 2
    stated = read_terrain(small_ply("EPSG:4326", xy_scale=100.0), name="m.ply", crs="EPSG:32633")
    np.testing.assert_allclose(stated.vertices, mesh.vertices)


@pytest.mark.parametrize("file_type", ["obj", "off", "stl", "ply"])
def test_every_mesh_format_reads_the_same_surface(file_type):
    """A small TIN in UTM metres, written by trimesh in each format, reads back equal."""
    import trimesh
    from pyproj import CRS
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(2)
    xy = rng.uniform(0, 500, (60, 2)) + np.array([500_000.0, 4_000_000.0])

    faces = Delaunay(xy).simplices
    z = 100 + 0.05 * (xy[:, 0] - 500_000) + 10 * np.sin(xy[:, 1] / 50)
    source = trimesh.Trimesh(vertices=np.column_stack([xy, z]), faces=faces, process=False)
    data = source.export(file_type=file_type)
    data = data.encode() if isinstance(data, str) else data
    mesh = read_terrain(data, name=f"tin.{file_type}", crs="EPSG:32633")
    assert isinstance(mesh, Mesh)
    assert mesh.n_vertices == 60
    assert len(mesh.faces) == len(faces)
    assert mesh.georef is not None
    # back to UTM: the same points (STL stores float32: 0.1 m at 4,000 km northing)
    utm = mesh.georef.frame.to_crs(CRS.from_epsg(32633), mesh.vertices[:, 0], mesh.vertices[:, 1])
    got = np.column_stack(utm)
    tolerance = 0.5 if file_type == "stl" else 1e-6
    order = np.lexsort((got[:, 1], got[:, 0]))
    want = xy[np.lexsort((xy[:, 1], xy[:, 0]))]
    np.testing.assert_allclose(got[order], want, atol=tolerance)


def _npz(**arrays: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return buffer.getvalue()


def _bounds() -> dict[str, np.ndarray]:
    return {k: np.array(v) for k, v in
            {"xmin": -84.4, "xmax": -84.0, "ymin": 36.7, "ymax": 36.4}.items()}  # fmt: skip


def test_npz_bombs_are_refused_before_they_inflate() -> None:
    import resource

    bomb = _npz(elevation=np.zeros((10_000, 10_000), np.uint8), **_bounds())
    assert len(bomb) < 1_000_000  # 100 MB of zeros (800 MB as heights) in under a megabyte
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(TerrainTooLargeError):
        read_terrain(bomb, name="bomb.npz", max_cells=4_000_000)
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert grown_mb < 50  # the header said 100 M cells; nothing was inflated

    # a header that declares 80 GB over no data at all: a typed error, not a crash
    import zipfile

    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": (100_000, 100_000)}
    )
    archive = io.BytesIO()
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("elevation.npy", header.getvalue())
    with pytest.raises(TerrainTooLargeError):
        read_terrain(archive.getvalue(), name="huge.npz", max_cells=4_000_000)
    with pytest.raises(CorruptFileError, match="truncated"):
        read_terrain(archive.getvalue(), name="huge.npz", max_cells=10**11)

    # only a DEM's members; no pickles, no strings
    # members that are not a DEM's are skipped unread, however large they claim to be
    extra = io.BytesIO()
    with zipfile.ZipFile(extra, "w") as zf:
        zf.writestr("payload.npy", header.getvalue())  # the 80 GB header again
        for key, value in {"elevation": np.zeros((3, 3)), **_bounds()}.items():
            member = io.BytesIO()
            np.save(member, value)
            zf.writestr(f"{key}.npy", member.getvalue())
    assert read_terrain(extra.getvalue(), name="extra.npz").elevation_m.shape == (3, 3)
    with pytest.raises(CorruptFileError, match="not numeric"):
        read_terrain(_npz(elevation=np.array([["a", "b"], ["c", "d"]]), **_bounds()),
                     name="text.npz")  # fmt: skip
    with pytest.raises(CorruptFileError, match="scalar"):
        read_terrain(_npz(elevation=np.zeros((3, 3)), **{**_bounds(), "xmin": np.zeros(3)}),
                     name="vector.npz")  # fmt: skip
    with pytest.raises(CorruptFileError):
        read_terrain(b"PK\x03\x04" + b"\x00" * 100, name="broken.npz")


def test_a_raster_with_many_bands_is_not_a_dem() -> None:
    with MemoryFile() as memfile:
        with memfile.open(
            driver="GTiff", width=8, height=8, count=200, dtype="uint8", crs="EPSG:32611",
            transform=Affine(10.0, 0.0, 380_000.0, 0.0, -10.0, 3_800_000.0),
        ) as ds:  # fmt: skip
            ds.write(np.ones((200, 8, 8), np.uint8))
        data = bytes(memfile.read())
    with pytest.raises(UnknownFormatError, match="200 bands"):
        read_terrain(data, name="imagery.tif")


def test_a_ply_header_that_lies_about_its_size_is_named() -> None:
    header = (
        b"ply\nformat ascii 1.0\nelement vertex 3000000\nproperty float x\nproperty float y\n"
        b"property float z\nelement face 900000000\nproperty list uchar int vertex_indices\n"
        b"end_header\n"
    )
    body = b"0 0 0\n10 0 1\n0 10 2\n3 0 1 2\n"
    with pytest.raises(CorruptFileError, match="declares 3000000 vertices but holds"):
        read_terrain(header + body, name="liar.ply", crs="EPSG:32611", max_cells=4_000_000)


# -- windows of large rasters (issue 14, item 4) -----------------------------------


def _ridges(rows: int, cols: int) -> np.ndarray:
    """Distinct int16 heights (no two rows or columns alike), metres."""
    r, c = np.mgrid[0:rows, 0:cols]
    return (200 + 3 * r + 7 * c % 500 + 40 * np.sin(r / 17.0) * np.cos(c / 23.0)).astype(np.int16)


def _cells_lonlat(terrain: Terrain) -> tuple[np.ndarray, np.ndarray]:
    assert terrain.georef is not None
    return terrain.georef.frame.to_lonlat(terrain.x_m, terrain.y_m)


@pytest.mark.parametrize(
    ("crs", "transform", "points", "points_crs"),
    [
        # 1" cells near the equator, points in lon/lat.
        (
            "EPSG:4326",
            from_origin(10.0, 0.2, 1 / 3600, 1 / 3600),
            ((10.05, 0.15), (10.07, 0.14)),
            "EPSG:4326",
        ),
        # 30 m UTM cells, points in lon/lat.
        (
            "EPSG:32611",
            from_origin(380_000, 3_800_000, 30.0, 30.0),
            ((-118.2165, 34.2631), (-118.1891, 34.2454)),
            "EPSG:4326",
        ),
        # 30 m UTM cells, points in the raster's own CRS.
        (
            "EPSG:32611",
            from_origin(380_000, 3_800_000, 30.0, 30.0),
            ((388_000, 3_792_000), (390_500, 3_790_000)),
            None,
        ),
    ],
)
def test_a_window_holds_exactly_the_raster_cells_around_the_points(
    crs, transform, points, points_crs
):
    from pyproj import Geod

    from planner.terrain import TerrainWindow

    z = _ridges(720, 720)
    data = geotiff(z, crs=crs, transform=transform)
    whole = read_terrain(data, name="big.tif")
    part = read_terrain(
        data,
        name="big.tif",
        window=TerrainWindow(points=points, crs=points_crs, margin_m=2000.0, above_cells=100_000),
    )
    assert isinstance(whole, Terrain) and isinstance(part, Terrain)
    assert whole.georef is not None and whole.georef.window is None
    assert part.georef is not None and part.georef.window is not None
    w = part.georef.window
    assert (w.source_rows, w.source_cols) == (720, 720)
    assert part.elevation_m.shape == (w.rows, w.cols)
    assert w.rows * w.cols < 720 * 720 / 4
    # The same cells: heights and the place of every cell centre.
    rows = slice(w.row_off, w.row_off + w.rows)
    cols = slice(w.col_off, w.col_off + w.cols)
    np.testing.assert_array_equal(part.elevation_m, whole.elevation_m[rows, cols])
    lon_p, lat_p = _cells_lonlat(part)
    lon_w, lat_w = _cells_lonlat(whole)
    np.testing.assert_allclose(lon_p, lon_w[rows, cols], atol=1e-9)
    np.testing.assert_allclose(lat_p, lat_w[rows, cols], atol=1e-9)
    # Every point keeps the margin to each side of the window (less a cell's rounding).
    geod = Geod(ellps="WGS84")
    west, east = lon_p.min(), lon_p.max()
    south, north = lat_p.min(), lat_p.max()
    if points_crs is None:
        from planner.geo import lonlat_of, parse_crs

        plon, plat = lonlat_of(parse_crs(crs), *np.asarray(points).T)
    else:
        plon, plat = np.asarray(points).T
    cell_m = 15.5  # half a cell: the window may round the margin by no more
    for lon, lat in zip(plon, plat, strict=True):
        assert geod.inv(lon, lat, west, lat)[2] >= 2000.0 - cell_m
        assert geod.inv(lon, lat, east, lat)[2] >= 2000.0 - cell_m
        assert geod.inv(lon, lat, lon, south)[2] >= 2000.0 - cell_m
        assert geod.inv(lon, lat, lon, north)[2] >= 2000.0 - cell_m
    # ... and not much more than that (the window is not the whole raster).
    assert (
        geod.inv(plon.min(), plat.mean(), west, plat.mean())[2] <= 2000.0 + 5 * cell_m
    )  # a UTM grid is turned against lon/lat
    assert "of the 720 x 720 raster" in part.georef.notes[-1]
    assert describe(part)["window"] == {
        "source_size": {"rows": 720, "cols": 720},
        "size": {"rows": w.rows, "cols": w.cols},
        "row_off": w.row_off,
        "col_off": w.col_off,
        "margin_m": 2000.0,
    }


def test_the_default_margin_grows_with_the_points_spread():
    from planner.terrain import MIN_WINDOW_MARGIN_M, TerrainWindow

    z = _ridges(1800, 1800)
    data = geotiff(z, crs="EPSG:4326", transform=from_origin(10.0, 0.5, 1 / 3600, 1 / 3600))
    near = TerrainWindow(points=((10.2, 0.3), (10.21, 0.3)), above_cells=100_000)
    far = TerrainWindow(points=((10.1, 0.3), (10.3, 0.3)), above_cells=100_000)
    a = read_terrain(data, name="big.tif", window=near)
    b = read_terrain(data, name="big.tif", window=far)
    assert a.georef is not None and a.georef.window is not None
    assert b.georef is not None and b.georef.window is not None
    assert a.georef.window.margin_m == MIN_WINDOW_MARGIN_M  # 1.1 km apart
    # 22.3 km apart: half of it around them.
    assert b.georef.window.margin_m == pytest.approx(0.5 * 22_264, rel=0.01)
    # An observer (here from GeoJSON) widens the window to hold it, the margin kept.
    wide = read_terrain(
        data,
        name="big.tif",
        window=TerrainWindow(
            points=near.points, lonlat_observers=((10.2, 0.45),), above_cells=100_000
        ),
    )
    assert wide.georef is not None and wide.georef.window is not None
    assert wide.georef.window.rows > a.georef.window.rows + 400
    assert wide.georef.window.margin_m == MIN_WINDOW_MARGIN_M


def test_small_rasters_are_read_whole_and_big_windows_are_still_refused():
    from planner.errors import PointOffTerrainError
    from planner.terrain import TerrainWindow

    z = _ridges(600, 600)
    data = geotiff(z, crs="EPSG:4326", transform=from_origin(10.0, 0.2, 1 / 3600, 1 / 3600))
    points = ((10.05, 0.15), (10.07, 0.14))
    # Under above_cells: the whole raster, no window.
    whole = read_terrain(data, name="t.tif", window=TerrainWindow(points=points))
    assert whole.georef is not None and whole.georef.window is None
    assert whole.elevation_m.shape == (600, 600)
    # Over max_cells without a window: refused with the ways around it.
    with pytest.raises(TerrainTooLargeError, match="gdal_translate -projwin") as caught:
        read_terrain(data, name="t.tif", max_cells=100_000)
    assert caught.value.cells == 360_000
    # The whole raster is over max_cells, but the window is not: it is read.
    window = TerrainWindow(points=points, margin_m=500.0, above_cells=100_000)
    part = read_terrain(data, name="t.tif", max_cells=100_000, window=window)
    assert part.georef is not None and part.georef.window is not None
    assert part.elevation_m.size <= 100_000
    # A window that is still too large says so, and what to change.
    with pytest.raises(TerrainTooLargeError, match=r"window of .* margin of 5,000 m") as caught:
        read_terrain(
            data,
            name="t.tif",
            max_cells=50_000,
            window=TerrainWindow(points=points, margin_m=5000.0, above_cells=100_000),
        )
    assert caught.value.code == "terrain_too_large"
    assert caught.value.cells < 360_000
    # Points far outside the raster: no window to read.
    with pytest.raises(PointOffTerrainError, match="outside the raster"):
        read_terrain(
            data,
            name="t.tif",
            window=TerrainWindow(points=((40.0, 10.0), (40.1, 10.0)), above_cells=100_000),
        )
    with pytest.raises(PointOffTerrainError, match="no mission point"):
        read_terrain(data, name="t.tif", window=TerrainWindow(points=(), above_cells=100_000))


def _nearest(terrain: Terrain, lon: float, lat: float) -> tuple[float, float, float]:
    """Return (lon, lat, height) of the cell centre nearest to (lon, lat)."""
    lons, lats = _cells_lonlat(terrain)
    k = int(np.argmin((lons - lon) ** 2 + (lats - lat) ** 2))
    return float(lons.flat[k]), float(lats.flat[k]), float(terrain.elevation_m.flat[k])


@pytest.mark.parametrize(
    ("name", "transform", "flip", "points"),
    [
        # rows from south to north
        (
            "south-up",
            Affine(1 / 3600, 0, 10.0, 0, 1 / 3600, 0.0),
            True,
            ((10.0503, 0.1502), (10.0701, 0.1404)),
        ),
        # a tile across the antimeridian (longitudes 179.9 to 180.1), points either side
        (
            "antimeridian",
            from_origin(179.9, 0.2, 1 / 3600, 1 / 3600),
            False,
            ((179.9803, 0.1002), (-179.9799, 0.1204)),
        ),
    ],
)
def test_windows_of_south_up_rasters_and_across_the_antimeridian(name, transform, flip, points):
    from planner.terrain import TerrainWindow

    z = _ridges(720, 720)
    data = geotiff(z[::-1].copy() if flip else z, crs="EPSG:4326", transform=transform)
    whole = read_terrain(data, name=f"{name}.tif")
    part = read_terrain(
        data,
        name=f"{name}.tif",
        window=TerrainWindow(points=points, margin_m=1000.0, above_cells=100_000),
    )
    assert isinstance(whole, Terrain) and isinstance(part, Terrain)
    assert part.georef is not None and part.georef.window is not None
    assert part.elevation_m.size < whole.elevation_m.size / 5
    for lon, lat in points:  # the same cell, with the same height, under each point
        here, there = _nearest(part, lon, lat), _nearest(whole, lon, lat)
        assert here == pytest.approx(there, abs=1e-9)
        assert abs((here[0] - lon + 180) % 360 - 180) < 1 / 7200 + 1e-9
        assert abs(here[1] - lat) < 1 / 7200 + 1e-9


def test_a_window_without_margin_still_holds_its_points():
    """Margin 0, two points on one row: the window keeps a cell round them, so both lie
    inside the mesh of its cell centres."""
    from planner.terrain import TerrainWindow

    z = _ridges(300, 300)
    data = geotiff(z, crs="EPSG:4326", transform=from_origin(10.0, 0.1, 1 / 3600, 1 / 3600))
    # the outer half of a cell, and the same row
    points = ((10.0 + 100.9 / 3600, 0.1 - 50.9 / 3600), (10.0 + 150.1 / 3600, 0.1 - 50.9 / 3600))
    part = read_terrain(
        data, name="t.tif", window=TerrainWindow(points=points, margin_m=0.0, above_cells=10_000)
    )
    assert isinstance(part, Terrain) and part.georef is not None
    w = part.georef.window
    assert w is not None and w.rows >= 3
    lons, lats = _cells_lonlat(part)
    for lon, lat in points:
        assert lons.min() < lon < lons.max() and lats.min() < lat < lats.max()


def test_a_window_with_no_data_says_it_is_the_window():
    from planner.errors import NoDataError
    from planner.terrain import TerrainWindow

    z = _ridges(300, 300)
    z[:, :150] = -32768  # the sea, west
    data = geotiff(
        z, crs="EPSG:4326", transform=from_origin(10.0, 0.1, 1 / 3600, 1 / 3600), nodata=-32768
    )
    window = TerrainWindow(
        points=((10.01, 0.05), (10.02, 0.05)), margin_m=300.0, above_cells=10_000
    )
    with pytest.raises(NoDataError, match=r"the part of t\.tif around the mission's points"):
        read_terrain(data, name="t.tif", window=window)
