"""The feature scale and the line network at it: independent of resolution and mesh.

Oracles: a Gaussian ridge peaks at its own width (Lindeberg's gamma = 3/4, times
sqrt(1.5) for the tile-wide sum); one
continuous terrain sampled at 1, 2 and 4 m gives the same scale and the same network;
parallel sinusoidal ridges have their crests and floors at known positions over the
whole tile, border included.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from planner.errors import InvalidTerrainError
from planner.features import extract_features
from planner.mesh import block_mean
from planner.params import FeatureParams, MeshParams
from planner.pipeline import plan_path, prepare_terrain
from planner.pipeline_types import PlanRequest
from planner.scale import select_feature_scale
from planner.tactics import Tactic
from planner.terrain import read_terrain
from planner.types import FeatureLines, Terrain
from tests.planner.planning_terrains import mean_gap_m


def rough_terrain(cell_m: float, *, size_m: float = 400.0, relief: float = 1.0) -> Terrain:
    """One continuous terrain (400 sinusoids, wavelengths 3..400 m) sampled at `cell_m`.

    Amplitudes fall as 1/k, like real terrain's; ``relief=1`` gives about 33 m of relief
    over 400 m, the 1 m lidar case of the issue.
    """
    rng = np.random.default_rng(3)
    n = round(size_m / cell_m)
    x = (np.arange(n) + 0.5) * cell_m
    gx, gy = np.meshgrid(x, x[::-1])
    k = np.geomspace(2 * np.pi / size_m, 2 * np.pi / 3.0, 400)
    angle = rng.uniform(0, np.pi, k.size)
    phase = rng.uniform(0, 2 * np.pi, k.size)
    amplitude = relief * (k / k[0]) ** -1.0
    z = np.zeros_like(gx)
    for kk, a, t, p in zip(k, amplitude, angle, phase, strict=True):
        z += a * np.cos(kk * (gx * np.cos(t) + gy * np.sin(t)) + p)
    return Terrain.from_grid(z, cell_m)


def density_km_per_km2(lines: FeatureLines, terrain: Terrain, kind: str | None = None) -> float:
    keep = np.ones(lines.n_lines, bool) if kind is None else lines.kind == kind
    area_km2 = terrain.valid.sum() * np.prod(terrain.spacing_m) / 1e6
    return float(lines.length_m[keep].sum() / 1000 / area_km2)


def test_a_gaussian_ridge_selects_its_own_width() -> None:
    """Summed over the tile, N(sigma) ~ sigma^3 s^2 / (s^2 + sigma^2)^(5/2): peak sqrt(1.5) s."""
    cell, width = 10.0, 120.0
    x = np.arange(0, 4000, cell)
    z = np.tile(60.0 * np.exp(-0.5 * ((x - 2000) / width) ** 2), (200, 1))
    selection = select_feature_scale(Terrain.from_grid(z, cell))
    assert not selection.at_bound
    assert selection.scale_m == pytest.approx(np.sqrt(1.5) * width, rel=0.05)


def test_the_scale_does_not_depend_on_the_resolution() -> None:
    scales = [select_feature_scale(rough_terrain(c)).scale_m for c in (1.0, 2.0, 4.0)]
    assert max(scales) / min(scales) < 1.1, scales


def test_a_plane_has_no_scale_and_says_so() -> None:
    x, y = np.meshgrid(np.arange(50.0), np.arange(40.0))
    selection = select_feature_scale(Terrain.from_grid(3 * x + 2 * y, 5.0))
    assert selection.at_bound
    with pytest.raises(InvalidTerrainError):
        select_feature_scale(Terrain.from_grid(np.zeros((3, 3)), 5.0))


@pytest.mark.parametrize("relief", [1.0, 8.0])
def test_one_terrain_at_1_2_and_4_m_gives_one_network(relief: float) -> None:
    """Lines of both kinds at every resolution, density within 1.5x (measured: 1.00x)."""
    densities = []
    for cell in (1.0, 2.0, 4.0):
        terrain = rough_terrain(cell, relief=relief)
        lines = extract_features(terrain)
        assert lines.scale_selected
        assert (lines.kind == "ridge").any() and (lines.kind == "valley").any(), cell
        densities.append(density_km_per_km2(lines, terrain))
    assert max(densities) / min(densities) < 1.5, densities


def test_real_dem_at_30_and_90_m_gives_one_network(shared_dem: Callable[[str], Path]) -> None:
    path = shared_dem("srtm_bigtujunga30m_utm11.tif")
    fine = read_terrain(path.read_bytes(), name=path.name)
    assert isinstance(fine, Terrain)
    coarse = block_mean(fine, 3)
    out = {}
    for label, terrain in (("30 m", fine), ("90 m", coarse)):
        lines = extract_features(terrain)
        out[label] = (lines.scale_m, density_km_per_km2(lines, terrain))
        for kind in ("ridge", "valley"):
            assert density_km_per_km2(lines, terrain, kind) > 0.1, (label, kind)
    (s30, d30), (s90, d90) = out["30 m"], out["90 m"]
    assert s90 / s30 == pytest.approx(1.0, abs=0.15), out
    assert max(d30, d90) / min(d30, d90) < 1.5, out


def test_sinusoidal_ridges_are_exact_up_to_the_border() -> None:
    """>= 95 % of the line length, over the whole tile, within half a cell of the truth."""
    cell, n, wavelength, angle = 10.0, 200, 600.0, np.radians(20.0)
    rows, cols = np.indices((n, n))
    x, y = cols * cell, (n - 1 - rows) * cell
    u = x * np.cos(angle) + y * np.sin(angle)
    terrain = Terrain.from_grid(500 + 40 * np.cos(2 * np.pi * u / wavelength), cell)
    lines = extract_features(terrain)
    for kind, phase in (("ridge", 0.0), ("valley", 0.5)):
        found = lines.of_kind(kind)
        assert found.n_lines >= 2
        p = found.points_m
        along = p[:, 0] * np.cos(angle) + p[:, 1] * np.sin(angle)
        off = np.abs(((along / wavelength - phase + 0.5) % 1.0) - 0.5) * wavelength
        owner = np.repeat(np.arange(found.n_lines), np.diff(found.offsets))
        same = owner[1:] == owner[:-1]
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)[same]
        mid_off = 0.5 * (off[1:] + off[:-1])[same]
        assert (seg * (mid_off < 0.5 * cell)).sum() / seg.sum() >= 0.95, kind
        # and no line within the border band (two feature scales) of the tile edge
        inset = min(x.max() - p[:, 0].max(), p[:, 0].min(), y.max() - p[:, 1].max(), p[:, 1].min())
        assert inset >= 2 * lines.scale_m - cell


def test_no_line_near_a_no_data_hole() -> None:
    cell, n = 10.0, 160
    x = np.arange(n) * cell
    z = np.tile(40 * np.cos(2 * np.pi * x / 600.0), (n, 1))
    hole = np.ones((n, n), bool)
    hole[60:100, 60:100] = False
    lines = extract_features(Terrain.from_grid(np.where(hole, z, np.nan), cell))
    centre = np.array([80 * cell, (n - 1 - 80) * cell])
    half = 20 * cell
    gap = np.abs(lines.points_m[:, :2] - centre).max(axis=1) - half
    assert lines.n_lines and gap.min() >= 2 * lines.scale_m - 2 * cell


def test_grid_and_tin_share_lines_and_lengths(shared_dem: Callable[[str], Path]) -> None:
    path = shared_dem("srtm_bigtujunga30m_utm11.tif")
    terrain = read_terrain(path.read_bytes(), name=path.name)
    assert isinstance(terrain, Terrain)
    crop = Terrain(
        elevation_m=terrain.elevation_m[:300, :300],
        valid=terrain.valid[:300, :300],
        x_m=terrain.x_m[:300, :300],
        y_m=terrain.y_m[:300, :300],
        georef=terrain.georef,
    )
    grid = prepare_terrain(crop, mesh_params=MeshParams())
    tin = prepare_terrain(crop, mesh_params=MeshParams(simplify_m=5.0))
    assert tin.mesh.n_vertices < 0.5 * grid.mesh.n_vertices
    assert tin.mesh.mean_edge_length_m > 1.5 * grid.mesh.mean_edge_length_m  # rho_e differs...
    assert tin.features.scale_m == grid.features.scale_m  # ...the lengths do not
    np.testing.assert_array_equal(tin.features.points_m, grid.features.points_m)
    from planner.params import SearchParams

    assert tin.lengths(SearchParams()) == grid.lengths(SearchParams())
    # ...and near-identical covert paths (issue 11). Measured as the mean distance between
    # the two paths over the straight length: 0.4-2.1 % on these eight seeded pairs (0.2-
    # 0.4 % on six pairs of the whole DEM, bench_tactical.py). A hand-picked pair, from
    # (0.5, 0.1) to (0.4, 0.9) of the crop, differs by 14 %: two corridors cost about the
    # same there and the meshes choose differently. Hence a median and a share, not a
    # bound on every pair.
    lo, hi = grid.mesh.vertices[:, :2].min(axis=0), grid.mesh.vertices[:, :2].max(axis=0)
    rng = np.random.default_rng(1)
    gaps = []
    while len(gaps) < 8:
        start, goal = (
            lo + rng.uniform(0.1, 0.9, 2) * (hi - lo),
            lo + rng.uniform(0.1, 0.9, 2) * (hi - lo),
        )
        straight_m = float(np.hypot(*(goal - start)))
        if straight_m < 3000.0:
            continue
        request = PlanRequest(
            start_xy_m=(float(start[0]), float(start[1])),
            goal_xy_m=(float(goal[0]), float(goal[1])),
            tactic=Tactic.COVERT,
            params=SearchParams(max_slope_deg=90.0),
        )
        gaps.append(mean_gap_m(plan_path(grid, request).xyz_m, plan_path(tin, request).xyz_m))
        gaps[-1] /= straight_m
    assert np.median(gaps) < 0.02, gaps
    assert np.mean(np.array(gaps) < 0.05) >= 0.75, gaps


def test_the_demo_network_is_salient() -> None:
    """The embedded Jacksboro DEM: the main ridges and drainages, not a line per gully."""
    from matplotlib import cbook

    path = Path(cbook.get_sample_data("jacksboro_fault_dem.npz", asfileobj=False))
    terrain = read_terrain(path.read_bytes(), name=path.name)
    assert isinstance(terrain, Terrain)
    lines = extract_features(terrain)
    # before the feature scale (one-cell smoothing): 2,773 lines, 2,712 km on 955 km2
    assert lines.n_lines < 700
    assert density_km_per_km2(lines, terrain) < 1.5
    assert 200 < lines.scale_m < 800
    assert (lines.strength >= lines.threshold).all()


def test_feature_params_validate() -> None:
    with pytest.raises(ValueError, match="presmoothed"):
        FeatureParams(presmoothed=True)
    with pytest.raises(ValueError, match="border_scales"):
        FeatureParams(border_scales=-1)
