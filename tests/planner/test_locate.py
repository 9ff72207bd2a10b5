"""Point location on a mesh against brute force over every face; exact linear interpolation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import Delaunay

import planner.locate as locate_module
from planner.locate import SurfaceLocator, face_neighbours
from planner.mesh import build_mesh, orient_up
from planner.params import MeshParams
from planner.types import BoolArray, FloatArray, IndexArray, Mesh, Terrain

RNG_SEED = 20240613


def tin_mesh(n_points: int = 120, seed: int = RNG_SEED) -> Mesh:
    """A Delaunay TIN of random points in a 1000 m x 600 m box, hilly heights."""
    rng = np.random.default_rng(seed)
    corners = np.array([[0.0, 0.0], [1000.0, 0.0], [1000.0, 600.0], [0.0, 600.0]])
    xy = np.vstack([corners, rng.uniform([0.0, 0.0], [1000.0, 600.0], (n_points, 2))])
    z = 30.0 * np.sin(xy[:, 0] / 170.0) * np.cos(xy[:, 1] / 130.0)
    vertices = np.column_stack([xy, z])
    faces = orient_up(vertices, np.asarray(Delaunay(xy).simplices, dtype=np.int64))
    return Mesh(vertices=vertices, faces=faces)


def holed_grid_mesh() -> Mesh:
    """A 12 x 15 grid of 10 m cells, hilly, with a 2 x 3 block of no-data cells inside."""
    rows, cols = np.indices((12, 15), dtype=np.float64)
    z = 5.0 * np.sin(cols / 3.0) + 0.3 * rows**2
    z[5:7, 6:9] = np.nan
    return build_mesh(Terrain.from_grid(z, 10.0), MeshParams(smooth_m=0))


@pytest.fixture(scope="module", params=["tin", "holed grid"])
def mesh(request: pytest.FixtureRequest) -> Mesh:
    return tin_mesh() if request.param == "tin" else holed_grid_mesh()


@pytest.fixture(autouse=True, params=["at once", "column by column"])
def candidate_testing(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Every test twice: with the few-point one-step test, and the many-point one."""
    if request.param == "column by column":
        monkeypatch.setattr(locate_module, "COLUMNWISE_POINTS", 0)
    return str(request.param)


def brute_force_barycentric(mesh: Mesh, xy: FloatArray) -> FloatArray:
    """(N, F, 3): barycentric coordinates of every point in every face, by a 3x3 solve."""
    corners = mesh.vertices[mesh.faces][:, :, :2]  # (F, 3, 2)
    # [x_a x_b x_c; y_a y_b y_c; 1 1 1] w = [x; y; 1]
    system = np.concatenate([corners.transpose(0, 2, 1), np.ones((len(corners), 1, 3))], axis=1)
    rhs = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)  # (N, 3)
    inverse = np.linalg.inv(system)  # (F, 3, 3)
    return np.asarray(np.einsum("fij,nj->nfi", inverse, rhs), dtype=np.float64)


def query_points(mesh: Mesh, n: int, seed: int = RNG_SEED) -> FloatArray:
    """Random points over the mesh's bounding box grown by 5 %, plus every vertex."""
    rng = np.random.default_rng(seed)
    lo, hi = mesh.vertices[:, :2].min(axis=0), mesh.vertices[:, :2].max(axis=0)
    pad = 0.05 * (hi - lo)
    return np.vstack([rng.uniform(lo - pad, hi + pad, (n, 2)), mesh.vertices[:, :2]])


def test_locate_agrees_with_a_search_over_all_faces(mesh: Mesh) -> None:
    xy = query_points(mesh, 400)
    faces, bary = SurfaceLocator(mesh).locate(xy)
    brute = brute_force_barycentric(mesh, xy)  # (N, F, 3)
    holders: BoolArray = np.all(brute >= -1e-9, axis=2)  # (N, F): faces holding each point
    on = holders.any(axis=1)
    # off the mesh (outside the hull or in the hole): -1 and NaN weights
    assert (faces[~on] == -1).all()
    assert np.isnan(bary[~on]).all()
    # on the mesh: a face that holds the point, with that face's barycentric coordinates
    assert (faces[on] >= 0).all()
    rows = np.flatnonzero(on)
    assert holders[rows, faces[rows]].all()
    np.testing.assert_allclose(bary[rows], brute[rows, faces[rows]], atol=1e-9)
    np.testing.assert_allclose(bary[rows].sum(axis=1), 1.0)
    # both kinds of "off" are exercised
    assert 0 < on.sum() < len(xy)


def test_locate_near_a_known_face_agrees_with_the_search(mesh: Mesh) -> None:
    """Points moved a little from where they were found, the old faces given as hints
    (some wrong, some -1): the same on/off answers, and every face found holds its point."""
    locator = SurfaceLocator(mesh)
    rng = np.random.default_rng(RNG_SEED)
    before = query_points(mesh, 400)
    hint, _ = locator.locate(before)
    hint[::7] = -1  # no hint
    hint[3::7] = rng.integers(0, len(mesh.faces), hint[3::7].shape)  # a wrong one
    after = before + rng.normal(0.0, 4.0, before.shape)  # a few metres: a face or so
    faces, bary = locator.locate(after, near=hint)
    plain, _ = locator.locate(after)
    np.testing.assert_array_equal(faces >= 0, plain >= 0)
    brute = brute_force_barycentric(mesh, after)
    rows = np.flatnonzero(faces >= 0)
    assert (brute[rows, faces[rows]] >= -1e-9).all()
    np.testing.assert_allclose(bary[rows], brute[rows, faces[rows]], atol=1e-9)
    assert np.isnan(bary[faces < 0]).all()
    same = faces == plain  # only points on a shared edge may get the other face
    assert same.mean() > 0.95
    with pytest.raises(ValueError, match="one face per point"):
        locator.locate(after, near=hint[:-1])


def test_points_in_the_hole_and_outside_are_off_the_mesh() -> None:
    mesh = holed_grid_mesh()
    locator = SurfaceLocator(mesh)
    # the no-data cells are rows 5-6, cols 6-8, at x = 60..80 m, y = 50..60 m; a quad
    # with two or more no-data corners has no face, so no face covers x in (50, 90) m
    # for y in (50, 60) m, nor x in (60, 80) m for y in (40, 70) m
    inside_hole = np.array([[70.0, 55.0], [55.0, 55.0], [85.0, 52.0], [65.0, 45.0], [75.0, 68.0]])
    outside = np.array([[-1.0, 50.0], [50.0, 111.0], [141.0, 0.0], [1e6, 1e6]])
    faces, bary = locator.locate(np.vstack([inside_hole, outside]))
    assert (faces == -1).all()
    assert np.isnan(bary).all()
    assert np.isnan(locator.interpolate(mesh.vertices[:, 2], inside_hole)).all()


def test_interpolation_of_a_linear_function_is_exact(mesh: Mesh) -> None:
    def linear(xy: FloatArray) -> FloatArray:
        return np.asarray(3.0 * xy[:, 0] - 0.7 * xy[:, 1] + 12.5, dtype=np.float64)

    xy = query_points(mesh, 300, seed=7)
    values = linear(mesh.vertices[:, :2])
    out = SurfaceLocator(mesh).interpolate(values, xy)
    faces, _ = SurfaceLocator(mesh).locate(xy)
    on = faces >= 0
    np.testing.assert_allclose(out[on], linear(xy[on]), rtol=1e-12, atol=1e-9)
    assert np.isnan(out[~on]).all()


def test_vertices_interpolate_to_their_own_values(mesh: Mesh) -> None:
    values = np.random.default_rng(3).normal(size=mesh.n_vertices)
    out = SurfaceLocator(mesh).interpolate(values, mesh.vertices[:, :2])
    np.testing.assert_allclose(out, values, atol=1e-9)


def brute_force_neighbours(faces: IndexArray) -> IndexArray:
    """(F, 3): the other face sharing edge j (corner j to j+1) of each face, -1 for none."""
    users: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for f, tri in enumerate(faces.tolist()):
        for j in range(3):
            a, b = tri[j], tri[(j + 1) % 3]
            users.setdefault((min(a, b), max(a, b)), []).append((f, j))
    out = np.full(faces.shape, -1, dtype=np.int64)
    for pair in users.values():
        assert len(pair) <= 2  # manifold test meshes
        if len(pair) == 2:
            (f, j), (g, k) = pair
            out[f, j], out[g, k] = g, f
    return out


def test_face_neighbours_agree_with_brute_force(mesh: Mesh) -> None:
    expected = brute_force_neighbours(mesh.faces)
    got = face_neighbours(mesh.faces, mesh.n_vertices)
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(SurfaceLocator(mesh).face_neighbours, expected)
    # consistently oriented: the neighbour runs the shared edge the other way
    f, j = np.nonzero(got >= 0)
    g = got[f, j]
    a, b = mesh.faces[f, j], mesh.faces[f, (j + 1) % 3]
    runs_back = np.zeros(len(f), dtype=bool)
    for k in range(3):
        runs_back |= (mesh.faces[g, k] == b) & (mesh.faces[g, (k + 1) % 3] == a)
    assert runs_back.all()
    # one -1 per boundary edge (outer border and the hole's rim)
    assert (got == -1).sum() == len(mesh.boundary_edges)


def test_single_points_and_lists_are_accepted() -> None:
    mesh = tin_mesh(30)
    locator = SurfaceLocator(mesh)
    faces, bary = locator.locate(np.array([500.0, 300.0]))
    assert faces.shape == (1,)
    assert bary.shape == (1, 3)
    assert faces[0] >= 0


def test_the_two_ways_of_testing_candidates_give_the_same_bits(
    mesh: Mesh, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Column by column (many points) and all at once (few) must agree bit for bit."""
    xy = query_points(mesh, 3000)
    rng = np.random.default_rng(5)
    locator = SurfaceLocator(mesh)
    hint = np.where(rng.random(len(xy)) < 0.7, locator.locate(xy)[0], -1)
    answers = []
    for threshold in (10**9, 0):
        monkeypatch.setattr(locate_module, "COLUMNWISE_POINTS", threshold)
        answers.append((*locator.locate(xy), *locator.locate(xy, near=hint)))
    for first, second in zip(*answers, strict=True):
        np.testing.assert_array_equal(first, second)
