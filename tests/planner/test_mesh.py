"""Raster and TIN -> analysis mesh: triangulation, holes, smoothing, simplification."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from matplotlib.tri import LinearTriInterpolator, Triangulation

from planner.errors import InvalidTerrainError
from planner.mesh import build_mesh, smooth_raster
from planner.params import MeshParams
from planner.types import Mesh, Terrain

RAW = MeshParams(smooth_m=0)


def gaussian_ridge(
    n: int = 81, spacing_m: float = 10.0, height_m: float = 25.0, sigma_m: float = 80.0
) -> Terrain:
    """A north-south Gaussian ridge through the middle of an n x n tile."""
    x_m = np.arange(n) * spacing_m
    centre = x_m[n // 2]
    row = height_m * np.exp(-0.5 * ((x_m - centre) / sigma_m) ** 2)
    return Terrain.from_grid(np.tile(row, (n, 1)), spacing_m)


def test_full_grid_counts_and_mean_edge_length():
    h, w, s = 5, 7, 10.0
    mesh = build_mesh(Terrain.from_grid(np.zeros((h, w)), s), RAW)
    assert mesh.n_vertices == h * w
    assert len(mesh.faces) == 2 * (h - 1) * (w - 1)
    n_axis = h * (w - 1) + (h - 1) * w
    n_diag = (h - 1) * (w - 1)
    expected = (n_axis * s + n_diag * s * np.sqrt(2)) / (n_axis + n_diag)
    assert mesh.mean_edge_length_m == pytest.approx(expected)
    assert (mesh.face_normals[:, 2] > 0.999).all()  # counter-clockwise seen from +z


def test_diagonal_follows_a_diagonal_crest():
    """A crest along x = y must become a chain of mesh edges, not a saw-tooth."""
    n, s = 12, 10.0
    rows, cols = np.indices((n, n))
    x, y = cols * s, (n - 1 - rows) * s
    mesh = build_mesh(Terrain.from_grid(-np.abs(x - y), s), RAW)
    edges = {tuple(e) for e in mesh.edges.tolist()}
    crest = [(n - 1 - k) * n + k for k in range(n)]  # cells with x == y, SW to NE
    # interior quads (the corner quads' stencils reach past two borders)
    assert all(tuple(sorted(pair)) in edges for pair in itertools.pairwise(crest[1:-1]))
    # and the same for a crest along the other diagonal
    mesh = build_mesh(Terrain.from_grid(-np.abs(x + y - (n - 1) * s), s), RAW)
    edges = {tuple(e) for e in mesh.edges.tolist()}
    crest = [k * n + k for k in range(n)]  # NW to SE
    # interior quads (the corner quads' stencils reach past two borders)
    assert all(tuple(sorted(pair)) in edges for pair in itertools.pairwise(crest[1:-1]))


def test_nodata_leaves_holes_not_spikes():
    z = np.full((6, 6), 100.0)
    z[2:4, 2:4] = np.nan  # a 2 x 2 hole
    mesh = build_mesh(Terrain.from_grid(z, 10.0), MeshParams())
    assert mesh.n_vertices == 36 - 4
    assert mesh.vertex_cell is not None
    assert not np.isin([14, 15, 20, 21], mesh.vertex_cell).any()
    np.testing.assert_allclose(mesh.vertices[:, 2], 100.0)  # smoothing did not pull the rim
    # the cells around the hole are on a boundary now
    rim = np.flatnonzero(np.isin(mesh.vertex_cell, [8, 9, 13, 16, 19, 22, 26, 27]))
    assert mesh.boundary_vertices[rim].all()
    # a quad with one missing corner keeps the triangle of its other three
    one_missing = np.full((3, 3), 1.0)
    one_missing[0, 0] = np.nan
    assert len(build_mesh(Terrain.from_grid(one_missing, 1.0), RAW).faces) == 8 - 2 + 1


def test_all_nodata_is_an_error():
    z = np.full((4, 4), np.nan)
    z[0, 0] = 1.0
    with pytest.raises(InvalidTerrainError, match="no triangle"):
        build_mesh(Terrain.from_grid(z, 1.0), RAW)


def test_gaussian_smoothing_has_the_analytic_amplitude_and_keeps_the_crest():
    """Gaussian (sigma_r) * Gaussian (sigma_s): peak scales by sigma_r / hypot(sigma_r, sigma_s)."""
    terrain = gaussian_ridge()
    smoothed = smooth_raster(terrain, 40.0)
    expected = 25.0 * 80.0 / np.hypot(80.0, 40.0)
    profile = smoothed[40]
    assert profile.max() == pytest.approx(expected, rel=5e-3)
    assert int(np.argmax(profile)) == 40  # no sideways shift
    # the mean height stays (nothing shrinks), away from the clamped borders
    assert profile[10:71].sum() == pytest.approx(terrain.elevation_m[40, 10:71].sum(), rel=2e-3)


def test_default_smoothing_is_one_cell():
    terrain = gaussian_ridge()
    np.testing.assert_allclose(smooth_raster(terrain, None), smooth_raster(terrain, 10.0))
    np.testing.assert_array_equal(smooth_raster(terrain, 0.0), terrain.elevation_m)


def test_raw_heights_are_kept_beside_the_smoothed_surface():
    terrain = gaussian_ridge()
    mesh = build_mesh(terrain, MeshParams(smooth_m=40.0))
    assert mesh.raw_z_m.max() == pytest.approx(25.0)
    assert mesh.vertices[:, 2].max() < 23.0


def test_raster_normals_are_exact_on_a_plane_and_close_on_a_bowl():
    n, s = 21, 5.0
    rows, cols = np.indices((n, n))
    x, y = cols * s, (n - 1 - rows) * s
    plane = build_mesh(Terrain.from_grid(0.3 * x - 0.2 * y, s), RAW)
    expected = np.array([-0.3, 0.2, 1.0]) / np.linalg.norm([-0.3, 0.2, 1.0])
    np.testing.assert_allclose(plane.vertex_normals, np.tile(expected, (n * n, 1)), atol=1e-12)
    c = (n - 1) * s / 2
    bowl = build_mesh(Terrain.from_grid(((x - c) ** 2 + (y - c) ** 2) / 200.0, s), RAW)
    vx, vy = bowl.vertices[:, 0] - c, bowl.vertices[:, 1] - c
    exact = np.column_stack([-vx / 100.0, -vy / 100.0, np.ones_like(vx)])
    exact /= np.linalg.norm(exact, axis=1, keepdims=True)
    interior = ~bowl.boundary_vertices
    # central differences are exact on quadratics
    np.testing.assert_allclose(bowl.vertex_normals[interior], exact[interior], atol=1e-12)


@pytest.mark.parametrize("max_error_m", [0.05, 0.5, 2.0])
def test_simplified_tin_keeps_its_vertical_error_bound(max_error_m):
    rng = np.random.default_rng(7)
    n, s = 97, 30.0
    rows, cols = np.indices((n, n))
    z = 200 * np.sin(cols / 15.0) * np.cos(rows / 23.0) + rng.normal(0, 0.2, (n, n))
    z[60:66, 10:30] = np.nan  # a hole
    terrain = Terrain.from_grid(z, s)
    params = MeshParams(smooth_m=30.0, simplify_m=max_error_m)
    full = build_mesh(terrain, MeshParams(smooth_m=30.0))
    tin = build_mesh(terrain, params)
    assert tin.n_vertices < full.n_vertices
    assert tin.vertex_cell is not None and set(tin.vertex_cell) <= set(full.vertex_cell)
    interpolate = LinearTriInterpolator(
        Triangulation(tin.vertices[:, 0], tin.vertices[:, 1], tin.faces), tin.vertices[:, 2]
    )
    inside = interpolate(full.vertices[:, 0], full.vertices[:, 1])
    covered = ~np.ma.getmaskarray(inside)
    error = np.abs(np.ma.getdata(inside)[covered] - full.vertices[covered, 2])
    assert error.max() <= max_error_m * (1 + 1e-6)
    assert covered.mean() > 0.98
    # no triangle spans the hole
    hole = np.isin(np.arange(n * n), np.flatnonzero(~terrain.valid.ravel()))
    assert not hole[tin.vertex_cell].any()
    assert np.isnan(np.ma.filled(interpolate(15 * s, (n - 1 - 62) * s), np.nan))


def test_tin_smoothing_preserves_mean_and_matches_the_gaussian():
    terrain = gaussian_ridge(n=61, spacing_m=10.0, sigma_m=60.0)
    grid = build_mesh(terrain, RAW)
    rng = np.random.default_rng(3)
    jitter = rng.uniform(-2.5, 2.5, (grid.n_vertices, 2))
    jitter[grid.boundary_vertices] = 0
    xy = grid.vertices[:, :2] + jitter
    z = 25.0 * np.exp(-0.5 * ((xy[:, 0] - 300.0) / 60.0) ** 2)
    tin = Mesh(vertices=np.column_stack([xy, z]), faces=grid.faces)
    smoothed = build_mesh(tin, MeshParams(smooth_m=30.0))
    from planner.operators import lumped_mass

    mass = lumped_mass(xy, tin.faces)
    assert (mass * smoothed.vertices[:, 2]).sum() == pytest.approx((mass * z).sum(), rel=1e-9)
    middle = np.abs(xy[:, 1] - 300.0) < 150.0
    crest = smoothed.vertices[middle & (np.abs(xy[:, 0] - 300.0) < 3.0), 2]
    assert crest.mean() == pytest.approx(25.0 * 60.0 / np.hypot(60.0, 30.0), rel=0.01)
    np.testing.assert_array_equal(smoothed.raw_z_m, z)


def test_structural_grid_edges_match_the_generic_ones():
    rng = np.random.default_rng(4)
    z = rng.normal(size=(23, 31))
    z[5:8, 9:12] = np.nan
    z[0, 0] = np.nan
    mesh = build_mesh(Terrain.from_grid(z, 10.0), RAW)
    generic = Mesh(vertices=mesh.vertices, faces=mesh.faces)  # no precomputed edges
    np.testing.assert_array_equal(mesh.edges, generic.edges)
    np.testing.assert_array_equal(mesh.boundary_edges, generic.boundary_edges)
    np.testing.assert_array_equal(mesh.boundary_vertices, generic.boundary_vertices)


def test_full_grid_edges_match_the_generic_ones():
    rng = np.random.default_rng(8)
    mesh = build_mesh(Terrain.from_grid(rng.normal(size=(17, 26)), 10.0), RAW)  # no holes
    generic = Mesh(vertices=mesh.vertices, faces=mesh.faces)
    np.testing.assert_array_equal(mesh.edges, generic.edges)
    np.testing.assert_array_equal(mesh.boundary_edges, generic.boundary_edges)
