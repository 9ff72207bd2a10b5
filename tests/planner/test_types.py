"""The frozen data types: validation, read-only arrays, derived mesh topology."""

from __future__ import annotations

import numpy as np
import pytest

from planner.errors import InvalidInputError
from planner.types import Mesh, Terrain

SQUARE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]])
TWO_TRIANGLES = np.array([[0, 1, 2], [0, 2, 3]])


def test_mesh_arrays_are_private_read_only_copies():
    vertices = SQUARE.copy()
    mesh = Mesh(vertices=vertices, faces=TWO_TRIANGLES)
    vertices[0, 0] = 99.0
    assert mesh.vertices[0, 0] == 0.0
    with pytest.raises(ValueError, match="read-only"):
        mesh.vertices[0, 0] = 1.0
    assert mesh.faces.dtype == np.int64


def test_mesh_validates_shapes_and_indices():
    with pytest.raises(InvalidInputError, match=r"vertices must have shape \(n, 3\)"):
        Mesh(vertices=SQUARE[:, :2], faces=TWO_TRIANGLES)
    with pytest.raises(InvalidInputError, match="do not exist"):
        Mesh(vertices=SQUARE, faces=[[0, 1, 4]])
    with pytest.raises(InvalidInputError, match="finite"):
        Mesh(vertices=np.where(SQUARE == 1, np.nan, SQUARE), faces=TWO_TRIANGLES)


def test_edges_boundary_and_adjacency_of_a_square():
    mesh = Mesh(vertices=SQUARE, faces=TWO_TRIANGLES)
    assert mesh.edges.tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [2, 3]]
    assert mesh.boundary_edges.tolist() == [[0, 1], [0, 3], [1, 2], [2, 3]]
    assert mesh.boundary_vertices.all()
    assert mesh.mean_edge_length_m == pytest.approx((4 + np.sqrt(2)) / 5)
    ring0 = mesh.adjacency.indices[mesh.adjacency.indptr[0] : mesh.adjacency.indptr[1]]
    assert ring0.tolist() == [1, 2, 3]
    np.testing.assert_allclose(mesh.vertex_normals, np.tile([0, 0, 1.0], (4, 1)))
    np.testing.assert_allclose(mesh.face_areas_m2, [0.5, 0.5])


def test_interior_vertex_is_not_boundary():
    # a 3 x 3 grid of vertices: only the centre (index 4) is interior
    terrain = Terrain.from_grid(np.zeros((3, 3)), 1.0)
    from planner.mesh import build_mesh

    mesh = build_mesh(terrain)
    assert mesh.boundary_vertices.tolist() == [True] * 4 + [False] + [True] * 4


def test_terrain_from_grid_frame_and_nan_as_nodata():
    z = np.arange(12.0).reshape(3, 4)
    z[1, 2] = np.nan
    terrain = Terrain.from_grid(z, (20.0, 10.0))
    assert terrain.shape == (3, 4)
    assert terrain.spacing_m == (20.0, 10.0)
    assert terrain.x_m[0].tolist() == [0.0, 10.0, 20.0, 30.0]
    assert terrain.y_m[:, 0].tolist() == [40.0, 20.0, 0.0]  # row 0 is north
    assert not terrain.valid[1, 2]
    assert np.isfinite(terrain.elevation_m).all()
    assert terrain.nodata_fraction == pytest.approx(1 / 12)


def test_terrain_refuses_non_finite_heights():
    with pytest.raises(InvalidInputError, match="finite"):
        Terrain(
            elevation_m=np.full((2, 2), np.inf),
            valid=np.ones((2, 2), bool),
            x_m=np.zeros((2, 2)),
            y_m=np.zeros((2, 2)),
        )
