"""Ridge/valley line oracles: parabolic crests and troughs, a Gaussian ridge, noise, real DEMs."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from planner.curvature import mesh_topology, principal_curvatures
from planner.features import (
    extract_features,
    features_geojson,
    invert_mesh,
    ridge_lines,
    salience_threshold,
)
from planner.geo import LocalFrame
from planner.mesh import build_mesh
from planner.params import FeatureParams, MeshParams
from planner.terrain import read_terrain
from planner.types import FeatureLines, FloatArray, Mesh, Terrain
from tests.planner.test_curvature import grid_mesh, jittered_mesh

Surface = Callable[[FloatArray, FloatArray], FloatArray]
ALL = FeatureParams(min_height_m=0.0)  # keep every line


def on_mesh(mesh, params: FeatureParams | None = None, **kwargs):
    """The line finder on a mesh as given, at the scale of one edge (no border band).

    These oracles test the detection itself (Ohtake's conditions, joining, salience) on
    surfaces that are their own analysis surface; the feature-scale and border
    behaviour are tested on terrains below.
    """
    params = dataclasses.replace(
        params or FeatureParams(),
        feature_scale_m=mesh.mean_edge_length_m,
        border_scales=0.0,
        min_length_scales=5.0,
        presmoothed=True,
    )
    return extract_features(mesh, params, **kwargs)


H = 0.05  # cell size of the parabola meshes, metres
CENTRE = 1.5


def parabola_meshes(sign: float, theta_deg: float) -> dict[str, tuple[Mesh, Surface]]:
    """z = sign * u^2 across u = 0 (u: distance to a line at theta_deg from north)."""
    theta = np.radians(theta_deg)

    def across(x: FloatArray, y: FloatArray) -> FloatArray:
        return (x - CENTRE) * np.cos(theta) + (y - CENTRE) * np.sin(theta)

    def f(x: FloatArray, y: FloatArray) -> FloatArray:
        return sign * across(x, y) ** 2

    xs = H * np.arange(61)
    x, y = np.meshgrid(xs, xs[::-1])
    tin = build_mesh(Terrain.from_grid(f(x, y), H), MeshParams(smooth_m=0, simplify_m=0.002))
    return {
        "grid": (grid_mesh(f, 61, H), across),
        "jittered": (jittered_mesh(f, 61, H, seed=3), across),
        "tin": (tin, across),
    }


def away_from_boundary(mesh: Mesh, points: FloatArray, cells: float) -> np.ndarray:
    """Points at least `cells` cells from the mesh's bounding box."""
    lo = mesh.vertices[:, :2].min(axis=0) + cells * H
    hi = mesh.vertices[:, :2].max(axis=0) - cells * H
    return np.asarray(((points[:, :2] > lo) & (points[:, :2] < hi)).all(axis=1))


# -- the parabola oracles of the issue --------------------------------------------------


@pytest.mark.parametrize("theta_deg", [0.0, 23.7, 61.0])
@pytest.mark.parametrize("mesh_kind", ["grid", "jittered", "tin"])
@pytest.mark.parametrize(("sign", "kind"), [(-1.0, "ridge"), (1.0, "valley")])
def test_one_line_exactly_on_the_parabola_axis(
    sign: float, kind: str, mesh_kind: str, theta_deg: float
) -> None:
    mesh, across = parabola_meshes(sign, theta_deg)[mesh_kind]
    # Unfiltered, every extra fragment is a scrap under two cells at the boundary...
    scraps = np.sort(on_mesh(mesh, ALL).length_m)[:-1]
    assert (scraps < 2 * H).all()
    # ...which any salience threshold removes: 2 mm crests over one 5 cm cell, 5 edges.
    features = on_mesh(mesh, FeatureParams(min_height_m=0.002))
    lines = features.of_kind(kind)
    other = features.of_kind("valley" if kind == "ridge" else "ridge")
    assert lines.n_lines == 1
    assert other.n_lines == 0
    points = lines.points_m
    inside = away_from_boundary(mesh, points, 2)
    assert np.abs(across(points[inside, 0], points[inside, 1])).max() < 0.1 * H
    # The line spans the tile (boundary vertices are not flagged: one cell short each end).
    chord = 3.0 / max(abs(np.cos(np.radians(theta_deg))), abs(np.sin(np.radians(theta_deg))))
    assert lines.length_m[0] > 0.9 * (chord - 2 * H)
    # Strength is the integral of k_max = 2 along the crest.
    assert lines.strength[0] == pytest.approx(2.0 * lines.length_m[0], rel=0.01)


def test_gaussian_ridge_crest_and_feet() -> None:
    """Spec section 3: H = 25 m, sigma = 80 m, 20 m cells; crest 0.01 cell, feet 0.3 cell."""
    height, sigma, cell = 25.0, 80.0, 20.0
    xs = cell * np.arange(61)  # crest at x = 600 m
    x, _ = np.meshgrid(xs, xs[::-1])
    z = height * np.exp(-((x - 600.0) ** 2) / (2 * sigma**2))
    mesh = build_mesh(Terrain.from_grid(z, cell), MeshParams(smooth_m=0))
    features = on_mesh(mesh, ALL)
    ridges, valleys = features.of_kind("ridge"), features.of_kind("valley")
    assert ridges.n_lines == 1
    assert np.abs(ridges.points_m[:, 0] - 600.0).max() < 0.01 * cell
    feet = 600.0 + np.array([-1, 1]) * np.sqrt(3) * sigma
    assert valleys.n_lines == 2
    for line in valleys.polylines:
        offset = np.abs(line[:, 0, None] - feet).min(axis=1)
        assert np.median(offset) < 0.3 * cell


def test_valleys_are_ridges_of_the_inverted_terrain() -> None:
    rng = np.random.default_rng(7)
    xs = 10.0 * np.arange(80)
    x, y = np.meshgrid(xs, xs[::-1])
    z = np.zeros_like(x)
    for cx, cy, amp, width in rng.uniform([0, 0, -30, 40], [790, 790, 30, 150], (12, 4)):
        z += amp * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * width**2))
    mesh = build_mesh(Terrain.from_grid(z, 10.0), MeshParams())
    params = FeatureParams(min_height_m=0.2)
    valleys = on_mesh(mesh, params).of_kind("valley")
    ridges_of_inverse = on_mesh(invert_mesh(mesh), params).of_kind("ridge")
    assert valleys.n_lines >= 3
    assert valleys.n_lines == ridges_of_inverse.n_lines
    assert np.allclose(valleys.points_m, ridges_of_inverse.points_m * [1, 1, -1], atol=1e-6)
    assert np.allclose(valleys.strength, ridges_of_inverse.strength, rtol=1e-6)
    assert np.array_equal(valleys.valley_vertices, ridges_of_inverse.ridge_vertices)


def test_flat_plain_has_no_features() -> None:
    mesh = grid_mesh(lambda x, y: 0 * x + 120.0, 40, 30.0)
    features = on_mesh(mesh, ALL)
    assert features.n_lines == 0
    assert len(features.ridge_vertices) == len(features.valley_vertices) == 0


def _noisy_plain(noise_m: float, ridge_m: float) -> Mesh:
    rng = np.random.default_rng(11)
    xs = 30.0 * np.arange(150)
    x, _ = np.meshgrid(xs, xs[::-1])
    z = 100.0 + noise_m * rng.standard_normal(x.shape)
    z += ridge_m * np.exp(-((x - 2250.0) ** 2) / (2 * 60.0**2))
    return build_mesh(Terrain.from_grid(z, 30.0), MeshParams())  # default: 1-cell smoothing


def test_noise_below_the_smoothing_scale_yields_no_salient_lines() -> None:
    mesh = _noisy_plain(noise_m=1.0, ridge_m=0.0)
    topology = mesh_topology(mesh)
    raw = ridge_lines(mesh.vertices, principal_curvatures(mesh), topology)
    assert raw.n_lines > 100  # noise does make (weak) lines...
    assert on_mesh(mesh).n_lines == 0  # ...none salient at the default 5 m
    assert raw.strength.max() < 0.5 * salience_threshold(
        FeatureParams(min_length_scales=5), mesh.mean_edge_length_m
    )


def test_a_real_feature_in_the_same_noise_survives() -> None:
    mesh = _noisy_plain(noise_m=1.0, ridge_m=10.0)  # a 10 m ridge, 60 m wide
    ridges = on_mesh(mesh).of_kind("ridge")
    assert ridges.n_lines >= 1
    main = int(np.argmax(ridges.length_m))
    extent = np.ptp(ridges.polylines[main][:, 1])
    assert extent > 0.9 * 149 * 30.0  # one line along (nearly) the whole tile
    assert np.abs(ridges.polylines[main][:, 0] - 2250.0).max() < 30.0
    # The threshold speaks metres, integrated along the line: this 4.5 km-long 10 m
    # ridge (crest curvature 2e-3 /m after smoothing, strength 9) counts like a 40 m one
    # over ~1 km; asking for 100 m features (threshold 15) drops it.
    assert on_mesh(mesh, FeatureParams(min_height_m=100.0)).of_kind("ridge").n_lines == 0


def test_line_sources_are_the_nearest_vertices() -> None:
    mesh, _ = parabola_meshes(-1.0, 23.7)["jittered"]
    features = on_mesh(mesh, ALL)
    sources = features.ridge_vertices
    assert sources.dtype == np.int64
    assert np.array_equal(sources, np.unique(sources))
    rho_e = mesh.mean_edge_length_m
    # Every source is within one edge of the line and every line point within one edge
    # of a source.
    to_line, _ = cKDTree(features.points_m).query(mesh.vertices[sources])
    to_source, _ = cKDTree(mesh.vertices[sources]).query(features.points_m)
    assert to_line.max() < rho_e
    assert to_source.max() < rho_e


def test_fragments_joined_across_branch_points() -> None:
    """A Y-shaped ridge: the straight-through branches join, the spur stays separate."""
    xs = 10.0 * np.arange(80)
    x, y = np.meshgrid(xs, xs[::-1])
    main = 30.0 * np.exp(-((x - 400.0) ** 2) / (2 * 40.0**2))
    spur = 20.0 * np.exp(-((y - 400.0) ** 2) / (2 * 40.0**2)) * (x > 400.0)
    z = np.maximum(main, spur)
    mesh = build_mesh(Terrain.from_grid(z, 10.0), MeshParams(smooth_m=10.0))
    ridges = on_mesh(mesh, FeatureParams(min_height_m=2.0)).of_kind("ridge")
    longest = ridges.polylines[int(np.argmax(ridges.length_m))]
    # The main crest runs the whole tile as one line, through the junction.
    assert np.ptp(longest[:, 1]) > 0.9 * 790.0
    assert np.abs(longest[:, 0] - 400.0).max() < 20.0


def test_progress_is_reported_in_order() -> None:
    seen: list[tuple[str, float]] = []
    on_mesh(
        grid_mesh(lambda x, y: -((x - 5) ** 2) + 0 * y, 21, 0.5),
        ALL,
        progress=lambda stage, f: seen.append((stage, f)),
    )
    fractions = [f for _, f in seen]
    assert fractions == sorted(fractions)
    assert seen[-1] == ("done", 1.0)


def test_feature_lines_arrays_are_consistent() -> None:
    mesh, _ = parabola_meshes(-1.0, 0.0)["grid"]
    features = on_mesh(mesh, ALL)
    assert features.offsets[0] == 0
    assert features.offsets[-1] == len(features.points_m)
    assert (np.diff(features.offsets) >= 2).all()
    assert features.kind.tolist() == ["ridge"]
    assert not features.points_m.flags.writeable


def test_salience_params_are_validated() -> None:
    from planner.errors import InvalidInputError

    for bad in (
        {"min_height_m": -1},
        {"rings": 0},
        {"join_angle_deg": 120},
        {"feature_scale_m": 0},
    ):
        with pytest.raises(InvalidInputError):
            FeatureParams(**bad)  # type: ignore[arg-type]
    assert FeatureParams().fingerprint() != FeatureParams(min_height_m=2).fingerprint()


# -- GeoJSON ----------------------------------------------------------------------------


def test_geojson_is_rfc7946_lon_lat_with_properties() -> None:
    mesh, _ = parabola_meshes(1.0, 23.7)["grid"]
    features = on_mesh(mesh, ALL)
    frame = LocalFrame(lon0_deg=10.5, lat0_deg=0.5)
    doc = features_geojson(features, frame.to_lonlat)
    json.dumps(doc)  # JSON-ready
    assert doc["type"] == "FeatureCollection"
    (feature,) = doc["features"]
    assert feature["geometry"]["type"] == "LineString"
    assert feature["properties"]["kind"] == "valley"
    assert feature["properties"]["length_m"] == pytest.approx(features.length_m[0], abs=1e-3)
    assert feature["properties"]["strength"] == pytest.approx(features.strength[0], abs=1e-6)
    lon, lat = np.array(feature["geometry"]["coordinates"]).T
    assert np.allclose(lon, 10.5, atol=1e-3)  # [lon, lat] order: lon near 10.5
    assert np.allclose(lat, 0.5, atol=1e-3)
    x_m, y_m = frame.from_lonlat(lon, lat)
    assert np.allclose(np.column_stack([x_m, y_m]), features.points_m[:, :2], atol=0.02)


def test_geojson_is_strict_json_where_a_projection_fails() -> None:
    mesh, _ = parabola_meshes(1.0, 23.7)["grid"]
    features = on_mesh(mesh, ALL)
    frame = LocalFrame(lon0_deg=10.5, lat0_deg=0.5)

    def failing(x_m: FloatArray, y_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        lon, lat = frame.to_lonlat(x_m, y_m)
        lon = np.array(lon, dtype=np.float64)
        lon[1] = np.inf  # what pyproj returns for a point it cannot transform
        return lon, lat

    doc = features_geojson(features, failing)
    json.dumps(doc, allow_nan=False)  # raises on a NaN or an infinity
    coords = doc["features"][0]["geometry"]["coordinates"]
    assert coords[1][0] is None and coords[1][1] is not None
    assert all(v is not None for p in coords[2:] for v in p)
    assert (
        coords[:1]
        == features_geojson(features, frame.to_lonlat)["features"][0]["geometry"]["coordinates"][:1]
    )


# -- real DEMs --------------------------------------------------------------------------


def _relief_share(
    terrain: Terrain, mesh: Mesh, features: FeatureLines, radius_m: float
) -> dict[str, float]:
    """Length share of ridges above / valleys below the mean raw height around them.

    The mean is a box mean of the source raster over +-radius_m; the height is the raw
    height of the line point's nearest mesh vertex. Weighted by segment length.
    """
    from scipy.ndimage import uniform_filter

    assert mesh.vertex_cell is not None
    dy_m, dx_m = terrain.spacing_m
    size = (2 * round(radius_m / dy_m) + 1, 2 * round(radius_m / dx_m) + 1)
    mean = uniform_filter(terrain.elevation_m, size=size, mode="nearest").ravel()
    tree = cKDTree(mesh.vertices[:, :2])
    shares = {}
    for kind, sign in (("ridge", 1.0), ("valley", -1.0)):
        lines = features.of_kind(kind)
        owner = np.repeat(np.arange(lines.n_lines), np.diff(lines.offsets))
        same = owner[1:] == owner[:-1]
        mid = 0.5 * (lines.points_m[1:] + lines.points_m[:-1])[same]
        seg = np.linalg.norm(np.diff(lines.points_m, axis=0), axis=1)[same]
        _, nearest = tree.query(mid[:, :2])
        above = sign * (mesh.raw_z_m[nearest] - mean[mesh.vertex_cell[nearest]]) > 0
        shares[kind] = float((seg * above).sum() / seg.sum())
    return shares


REAL_DEMS = [
    ("srtm_bigtujunga30m_utm11.tif", None),
    ("boulder_srtmgl3_3arcsec.asc", "EPSG:4326"),
    pytest.param("N00E010.hgt", None, marks=pytest.mark.slow),
]


@pytest.mark.slow
@pytest.mark.parametrize(("name", "crs"), REAL_DEMS)
def test_real_ridges_lie_high_and_valleys_low(
    shared_dem: Callable[[str], Path], name: str, crs: str | None
) -> None:
    path = shared_dem(name)
    terrain = read_terrain(path.read_bytes(), name=name, crs=crs)
    mesh = build_mesh(terrain, MeshParams())
    features = extract_features(terrain)  # at the terrain's own feature scale
    assert features.n_lines > 20
    assert isinstance(terrain, Terrain)
    shares = _relief_share(terrain, mesh, features, 3 * features.scale_m)
    assert shares["ridge"] > 0.9, shares
    assert shares["valley"] > 0.9, shares
