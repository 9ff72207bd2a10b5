"""Path reports: grades, relief and the figures of a known path."""

from __future__ import annotations

import numpy as np
import pytest

from planner.mesh import build_mesh
from planner.params import MeshParams
from planner.report import _cell_size_m, local_relief_m, path_slopes_deg
from planner.types import Terrain


def test_cell_size_of_grids_and_their_tins():
    rng = np.random.default_rng(0)
    z = rng.normal(size=(60, 80)).cumsum(axis=0)
    terrain = Terrain.from_grid(z, (20.0, 30.0))
    for simplify in (None, 0.5):
        mesh = build_mesh(terrain, MeshParams(smooth_m=0, simplify_m=simplify))
        assert _cell_size_m(mesh) == pytest.approx(np.sqrt(20.0 * 30.0), rel=1e-9)


def test_relief_is_negative_in_a_valley_and_the_same_on_the_tin():
    x = np.arange(120) * 20.0
    z = np.tile(50.0 * np.cos(2 * np.pi * x / 1200.0), (90, 1))  # crests at 0, 1200 m
    terrain = Terrain.from_grid(z, 20.0)
    grid = build_mesh(terrain, MeshParams(smooth_m=0))
    relief = local_relief_m(grid, 200.0)
    crest = np.abs(grid.vertices[:, 0] - 1200.0) < 1
    valley = np.abs(grid.vertices[:, 0] - 600.0) < 1
    assert relief[crest].mean() > 10 and relief[valley].mean() < -10
    tin = build_mesh(terrain, MeshParams(smooth_m=0, simplify_m=0.5))
    on_tin = local_relief_m(tin, 200.0)
    assert tin.vertex_cell is not None and grid.vertex_cell is not None
    same = np.searchsorted(grid.vertex_cell, tin.vertex_cell)
    interior = (tin.vertices[:, 0] > 400) & (tin.vertices[:, 0] < 2000)
    # the TIN's vertices sample the terrain unevenly (measured: 7 m mean of 100 m relief)
    assert np.abs(on_tin - relief[same])[interior].mean() < 10.0
    tin_crest = np.abs(tin.vertices[:, 0] - 1200.0) < 1
    tin_valley = np.abs(tin.vertices[:, 0] - 600.0) < 1
    assert on_tin[tin_crest].mean() > 10 and on_tin[tin_valley].mean() < -10


def test_grade_of_a_known_ramp_and_of_a_wall_inside_one_window():
    s = np.linspace(0, 100, 101)
    ramp = np.column_stack([s, np.zeros_like(s), 0.1 * s])
    assert path_slopes_deg(ramp, 10.0).max() == pytest.approx(np.degrees(np.arctan(0.1)))
    wall = np.column_stack([s, np.zeros_like(s), np.where(np.abs(s - 50) < 2, 20.0, 0.0)])
    # up 20 m and down again within one 10 m window: sliding windows still see it
    assert path_slopes_deg(wall, 10.0).max() > 45.0
