"""Curvature oracles: analytic height fields on grids, jittered triangulations and TINs."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from scipy.spatial import Delaunay

from planner.curvature import (
    fitted_normals,
    mesh_topology,
    neighbourhoods,
    principal_curvatures,
)
from planner.errors import InvalidInputError
from planner.features import invert_mesh
from planner.mesh import build_mesh, orient_up
from planner.params import MeshParams
from planner.types import FloatArray, Mesh, Terrain

Surface = Callable[[FloatArray, FloatArray], FloatArray]


# -- analytic oracle --------------------------------------------------------------------


def _derivatives(
    f: Surface, x: FloatArray, y: FloatArray, d: float = 1e-4
) -> tuple[FloatArray, ...]:
    f0 = f(x, y)
    fx = (f(x + d, y) - f(x - d, y)) / (2 * d)
    fy = (f(x, y + d) - f(x, y - d)) / (2 * d)
    fxx = (f(x + d, y) - 2 * f0 + f(x - d, y)) / d**2
    fyy = (f(x, y + d) - 2 * f0 + f(x, y - d)) / d**2
    fxy = (f(x + d, y + d) - f(x + d, y - d) - f(x - d, y + d) + f(x - d, y - d)) / (4 * d * d)
    return fx, fy, fxx, fxy, fyy


def exact_curvature(f: Surface, x: FloatArray, y: FloatArray) -> tuple[FloatArray, ...]:
    """k_max, k_min (crest positive) and unit 3-D directions of the graph z = f(x, y)."""
    fx, fy, fxx, fxy, fyy = _derivatives(f, x, y)
    e, g, ff = 1 + fx**2, 1 + fy**2, fx * fy
    w = np.sqrt(1 + fx**2 + fy**2)
    a, b, c = -fxx / w, -fxy / w, -fyy / w  # -II with the up normal
    det = e * g - ff**2
    mean = (a * g + c * e - 2 * b * ff) / (2 * det)
    gauss = (a * c - b**2) / det
    root = np.sqrt(np.maximum(mean**2 - gauss, 0))
    k_max, k_min = mean + root, mean - root

    def direction(k: FloatArray) -> FloatArray:
        v1 = np.stack([-(b - k * ff), a - k * e], -1)
        v2 = np.stack([c - k * g, -(b - k * ff)], -1)
        big = np.linalg.norm(v1, axis=-1) >= np.linalg.norm(v2, axis=-1)
        v = np.where(big[..., None], v1, v2)
        t = np.stack([v[..., 0], v[..., 1], fx * v[..., 0] + fy * v[..., 1]], -1)
        return t / np.linalg.norm(t, axis=-1, keepdims=True)

    return k_max, k_min, direction(k_max), direction(k_min)


def exact_derivatives(
    f: Surface, x: FloatArray, y: FloatArray, step: float = 1e-3
) -> tuple[FloatArray, FloatArray]:
    """e_max, e_min: derivative of k along its own (exact) direction, by arc length."""
    _, _, t_max, t_min = exact_curvature(f, x, y)
    out = []
    for which, t in ((0, t_max), (1, t_min)):
        ahead = exact_curvature(f, x + step * t[:, 0], y + step * t[:, 1])[which]
        behind = exact_curvature(f, x - step * t[:, 0], y - step * t[:, 1])[which]
        out.append((ahead - behind) / (2 * step))
    return out[0], out[1]


def angle_deg(a: FloatArray, b: FloatArray) -> FloatArray:
    """Angle between unoriented directions, degrees."""
    return np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", a, b)), 0, 1)))


def oriented(estimate: FloatArray, t_est: FloatArray, t_true: FloatArray) -> FloatArray:
    """Express an odd-in-T derivative along the exact direction's orientation."""
    return estimate * np.sign(np.einsum("ij,ij->i", t_est, t_true))


# -- meshes -----------------------------------------------------------------------------


def grid_mesh(f: Surface, n: int, h: float) -> Mesh:
    """Raster mesh of z = f(x, y) on n x n cells of h metres (x, y from 0)."""
    xs = h * np.arange(n)
    x, y = np.meshgrid(xs, xs[::-1])
    return build_mesh(Terrain.from_grid(f(x, y), h), MeshParams(smooth_m=0))


def jittered_mesh(f: Surface, n: int, h: float, seed: int = 0) -> Mesh:
    """Delaunay mesh of grid points jittered by up to 0.35 h: non-regular, no normals."""
    rng = np.random.default_rng(seed)
    xs = h * np.arange(n)
    x, y = np.meshgrid(xs, xs)
    xy = np.column_stack([x.ravel(), y.ravel()])
    inner = (xy > 0).all(axis=1) & (xy < xs[-1]).all(axis=1)
    xy[inner] += rng.uniform(-0.35 * h, 0.35 * h, (int(inner.sum()), 2))
    vertices = np.column_stack([xy, f(xy[:, 0], xy[:, 1])])
    faces = orient_up(vertices, Delaunay(xy).simplices.astype(np.int64))
    return Mesh(vertices=vertices, faces=faces)


def interior(mesh: Mesh, margin: float) -> np.ndarray:
    """Vertices at least `margin` metres inside the bounding box."""
    lo = mesh.vertices[:, :2].min(axis=0) + margin
    hi = mesh.vertices[:, :2].max(axis=0) - margin
    xy = mesh.vertices[:, :2]
    return np.asarray(((xy > lo) & (xy < hi)).all(axis=1))


MESHES = {
    "grid-fd": (grid_mesh, "auto"),
    "grid-fit": (grid_mesh, "fit"),
    "jittered": (jittered_mesh, "auto"),
}


# -- oracles from the issue -------------------------------------------------------------


@pytest.mark.parametrize("kind", MESHES)
def test_sphere_both_curvatures_are_one_over_r(kind: str) -> None:
    radius = 30.0
    make, method = MESHES[kind]

    def cap(x: FloatArray, y: FloatArray) -> FloatArray:
        return np.sqrt(radius**2 - (x - 15) ** 2 - (y - 15) ** 2)

    mesh = make(cap, 61, 0.5)
    c = principal_curvatures(mesh, method=method)
    inside = interior(mesh, 2.0)
    for k in (c.k_max_per_m[inside], c.k_min_per_m[inside]):  # a dome: crest-positive
        assert np.abs(k * radius - 1).max() < 0.02


@pytest.mark.parametrize("kind", MESHES)
def test_cylinder_curvatures_and_directions(kind: str) -> None:
    radius = 20.0
    make, method = MESHES[kind]

    def ridge(x: FloatArray, y: FloatArray) -> FloatArray:  # axis along y, crest at x = 15
        return np.sqrt(radius**2 - (x - 15) ** 2) + 0 * y

    mesh = make(ridge, 61, 0.5)
    c = principal_curvatures(mesh, method=method)
    inside = interior(mesh, 2.0)
    assert np.abs(c.k_max_per_m[inside] * radius - 1).max() < 0.02
    assert np.abs(c.k_min_per_m[inside] * radius).max() < 0.02
    along_axis = np.tile([0.0, 1.0, 0.0], (int(inside.sum()), 1))
    assert angle_deg(c.t_min[inside], along_axis).max() < 3.0
    assert angle_deg(c.t_max[inside], along_axis).min() > 87.0


@pytest.mark.parametrize("kind", MESHES)
def test_saddle_against_exact_curvature(kind: str) -> None:
    make, method = MESHES[kind]

    def saddle(x: FloatArray, y: FloatArray) -> FloatArray:
        return ((x - 10) ** 2 - (y - 10) ** 2) / 40.0

    mesh = make(saddle, 41, 0.5)
    c = principal_curvatures(mesh, method=method)
    inside = interior(mesh, 1.5)
    x, y = mesh.vertices[inside, 0], mesh.vertices[inside, 1]
    k_max, k_min, t_max, _ = exact_curvature(saddle, x, y)
    scale = np.abs(k_max).max()
    assert np.abs(c.k_max_per_m[inside] - k_max).max() < 0.02 * scale
    assert np.abs(c.k_min_per_m[inside] - k_min).max() < 0.02 * scale
    assert np.median(angle_deg(c.t_max[inside], t_max)) < 1.0
    centre = np.argmin(np.hypot(mesh.vertices[:, 0] - 10, mesh.vertices[:, 1] - 10))
    # The crest of z = -y^2/40 runs along x: k_max = 1/20 across it, along y.
    assert c.k_max_per_m[centre] == pytest.approx(1 / 20, rel=0.02)
    assert abs(c.t_max[centre, 1]) > np.cos(np.radians(3))


@pytest.mark.parametrize("kind", MESHES)
def test_cubic_derivative(kind: str) -> None:
    """z = x^3 / 300: k = -f''/(1 + f'^2)^(3/2) across, its derivative is the oracle."""
    make, method = MESHES[kind]

    def cubic(x: FloatArray, y: FloatArray) -> FloatArray:
        return (x - 10) ** 3 / 300.0 + 0 * y

    mesh = make(cubic, 41, 0.5)
    c = principal_curvatures(mesh, method=method)
    x = mesh.vertices[:, 0]
    # Away from x = 10 (umbilic: both curvatures 0, no direction).
    use = interior(mesh, 1.5) & (np.abs(x - 10) > 2.0)
    xs, ys = x[use], mesh.vertices[use, 1]
    _, _, t_max, t_min = exact_curvature(cubic, xs, ys)
    e_max, e_min = exact_derivatives(cubic, xs, ys)
    # The curved direction (across, along x) is T_max left of 10 and T_min right of it.
    left = xs < 10
    e_curved = np.where(left, e_max, e_min)
    got = np.where(
        left,
        oriented(c.e_max_per_m2[use], c.t_max[use], t_max),
        oriented(c.e_min_per_m2[use], c.t_min[use], t_min),
    )
    rel = np.abs(got - e_curved) / np.abs(e_curved).max()
    # measured medians: grid-fd 0.5 %, grid-fit 5.6 % (raster normals), jittered 1.3 %
    assert np.median(rel) < (0.08 if kind == "grid-fit" else 0.02)
    assert np.percentile(rel, 95) < 0.08  # measured: jittered 5 %


def test_general_surface_derivatives_on_every_mesh_kind() -> None:
    """Median errors on a smooth non-symmetric surface, all three fits (a regression net)."""

    def bumps(x: FloatArray, y: FloatArray) -> FloatArray:
        return 0.6 * np.sin(1.3 * x + 0.4) * np.cos(0.9 * y - 0.3) + 0.15 * x * y

    for make, method, e_tol in (
        (grid_mesh, "auto", 0.01),
        (grid_mesh, "fit", 0.05),
        (jittered_mesh, "auto", 0.05),
    ):
        mesh = make(bumps, 81, 0.05)
        c = principal_curvatures(mesh, method=method)
        inside = interior(mesh, 0.3)
        x, y = mesh.vertices[inside, 0], mesh.vertices[inside, 1]
        k_max, k_min, t_max, _ = exact_curvature(bumps, x, y)
        e_max, _ = exact_derivatives(bumps, x, y)
        distinct = (k_max - k_min) > 0.2 * np.abs(k_max).mean()
        k_err = np.abs(c.k_max_per_m[inside] - k_max) / np.abs(k_max).mean()
        e_err = np.abs(oriented(c.e_max_per_m2[inside], c.t_max[inside], t_max) - e_max)
        e_err = e_err[distinct] / np.abs(e_max).mean()
        assert np.median(k_err) < 0.005, (make.__name__, method)
        assert np.median(angle_deg(c.t_max[inside], t_max)[distinct]) < 0.5
        assert np.median(e_err) < e_tol, (make.__name__, method, np.median(e_err))


def test_sign_convention_crest_positive() -> None:
    mesh = grid_mesh(lambda x, y: -((x - 1) ** 2) + 0 * y, 21, 0.1)
    crest = principal_curvatures(mesh)
    trough = principal_curvatures(grid_mesh(lambda x, y: (x - 1) ** 2 + 0 * y, 21, 0.1))
    # Boundary vertices have one-sided rings and one-sided raster normals: not tested.
    inside = ~mesh_topology(mesh).boundary
    assert (crest.k_max_per_m[inside] > 0.1).all()  # 2 / (1 + f'^2)^1.5 >= 0.18
    assert np.abs(crest.k_min_per_m[inside]).max() < 0.05 * crest.k_max_per_m[inside].min()
    assert (trough.k_min_per_m[inside] < -0.1).all()
    assert np.abs(trough.k_max_per_m[inside]).max() < 0.05 * -trough.k_min_per_m[inside].max()


def test_directions_are_orthonormal_tangents() -> None:
    mesh = jittered_mesh(lambda x, y: np.sin(x) * np.cos(0.7 * y), 30, 0.3, seed=2)
    c = principal_curvatures(mesh)
    for t in (c.t_max, c.t_min):
        assert np.allclose(np.linalg.norm(t, axis=1), 1)
        assert np.abs(np.einsum("ij,ij->i", t, c.normals)).max() < 1e-9
    assert np.abs(np.einsum("ij,ij->i", c.t_max, c.t_min)).max() < 1e-9
    assert (c.k_max_per_m >= c.k_min_per_m).all()


def test_inverted_terrain_mirrors_curvature() -> None:
    mesh = jittered_mesh(lambda x, y: np.sin(x) * np.cos(0.7 * y) + 0.1 * x, 30, 0.3, seed=5)
    direct = principal_curvatures(invert_mesh(mesh))
    mirrored = principal_curvatures(mesh).inverted()
    assert np.allclose(direct.k_max_per_m, mirrored.k_max_per_m, atol=1e-9)
    assert np.allclose(direct.k_min_per_m, mirrored.k_min_per_m, atol=1e-9)
    assert np.allclose(
        direct.e_max_per_m2,
        oriented(mirrored.e_max_per_m2, mirrored.t_max, direct.t_max),
        atol=1e-8,
    )
    assert angle_deg(direct.t_max, mirrored.t_max).max() < 1e-4


def test_grid_fast_path_agrees_with_the_fit() -> None:
    def bumps(x: FloatArray, y: FloatArray) -> FloatArray:
        return 3.0 * np.sin(x / 7.0) * np.cos(y / 5.0)

    mesh = grid_mesh(bumps, 60, 1.0)
    fast = principal_curvatures(mesh, method="grid")
    fit = principal_curvatures(mesh, method="fit")
    scale = np.abs(fit.k_max_per_m).max()
    assert np.abs(fast.k_max_per_m - fit.k_max_per_m).max() < 0.02 * scale
    assert np.abs(fast.k_min_per_m - fit.k_min_per_m).max() < 0.02 * scale
    distinct = (fit.k_max_per_m - fit.k_min_per_m) > 0.2 * scale
    assert np.median(angle_deg(fast.t_max, fit.t_max)[distinct]) < 0.5
    e_scale = np.abs(fit.e_max_per_m2).max()
    e_fast = oriented(fast.e_max_per_m2, fast.t_max, fit.t_max)
    assert np.median(np.abs(e_fast - fit.e_max_per_m2)[distinct]) < 0.02 * e_scale


def test_boundaries_and_holes_stay_finite_and_accurate() -> None:
    radius = 30.0
    xs = 0.5 * np.arange(61)
    x, y = np.meshgrid(xs, xs[::-1])
    z = np.sqrt(radius**2 - (x - 15) ** 2 - (y - 15) ** 2)
    hole = np.hypot(x - 20, y - 12) < 2.5
    z[hole] = np.nan
    mesh = build_mesh(Terrain.from_grid(z, 0.5), MeshParams(smooth_m=0))
    c = principal_curvatures(mesh)
    for array in (c.k_max_per_m, c.k_min_per_m, c.e_max_per_m2, c.t_max):
        assert np.isfinite(array).all()
    topology = mesh_topology(mesh)
    near_edge = np.zeros(mesh.n_vertices, dtype=bool)
    near_edge[topology.boundary] = True
    ring = topology.ring
    for _ in range(2):  # grow the boundary band by two rings
        near_edge |= (ring @ near_edge.astype(np.int64)) > 0
    inside = ~near_edge
    assert inside.sum() > 0.7 * mesh.n_vertices
    assert np.abs(c.k_max_per_m[inside] * radius - 1).max() < 0.02
    assert np.abs(c.k_min_per_m[inside] * radius - 1).max() < 0.02


def test_fitted_normals_are_near_exact_on_jittered_mesh() -> None:
    def wave(x: FloatArray, y: FloatArray) -> FloatArray:
        return np.sin(x) * np.cos(0.7 * y)

    mesh = jittered_mesh(wave, 30, 0.3, seed=1)
    fx, fy, *_ = _derivatives(wave, mesh.vertices[:, 0], mesh.vertices[:, 1])
    exact = np.column_stack([-fx, -fy, np.ones_like(fx)])
    exact /= np.linalg.norm(exact, axis=1, keepdims=True)
    inside = interior(mesh, 0.9)
    fitted = angle_deg(fitted_normals(mesh)[inside], exact[inside])
    area = angle_deg(mesh.vertex_normals[inside], exact[inside])
    assert np.median(fitted) < 0.2  # measured 0.11 degrees
    assert np.median(fitted) < 0.1 * np.median(area)  # area-weighted: 1.6 degrees


# -- topology and validation ------------------------------------------------------------


def test_topology_of_a_grid() -> None:
    mesh = grid_mesh(lambda x, y: 0 * x, 5, 1.0)  # 5 x 5 vertices, 32 faces
    topology = mesh_topology(mesh)
    assert len(topology.edges) == mesh.n_vertices + len(mesh.faces) - 1  # Euler, a disk
    assert topology.boundary.sum() == 16
    assert (topology.edges[:, 0] < topology.edges[:, 1]).all()
    assert set(np.unique(topology.edge_faces)) == {1, 2}
    corners = mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 3, 2)
    assert (np.sort(corners, axis=2) == topology.edges[topology.face_edges]).all()
    two = neighbourhoods(topology, 2)
    ring = topology.ring
    for v in (0, 12, 7):
        one = set(ring[v].indices)
        expect = (one | {int(j) for i in one for j in ring[int(i)].indices}) - {v}
        assert set(two[v].indices) == expect


def test_bad_arguments_raise_typed_errors() -> None:
    tin = jittered_mesh(lambda x, y: 0 * x, 6, 1.0)
    with pytest.raises(InvalidInputError):
        principal_curvatures(tin, method="grid")
    with pytest.raises(InvalidInputError):
        principal_curvatures(tin, method="nope")  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError):
        neighbourhoods(mesh_topology(tin), 0)
