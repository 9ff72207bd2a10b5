"""Steepest descent on the surface metric against quadratic potentials with known minima."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from planner.descent import DescentResult, descend
from planner.errors import PlanningTimeout
from planner.locate import SurfaceLocator
from planner.mesh import build_mesh
from planner.params import MeshParams
from planner.types import FloatArray, IndexArray, Mesh, Terrain

CELL_M = 10.0
N = 41  # vertices a side: a 400 m x 400 m tile
CENTRE = (200.0, 200.0)  # a vertex: row 20, col 20
OMEGA_M = 1.0

Height = Callable[[FloatArray, FloatArray], FloatArray]
SURFACES: dict[str, Height] = {
    "flat": lambda x, y: np.zeros_like(x),
    "tilted": lambda x, y: 0.4 * x + 0.25 * y,  # 25 degrees
    "hills": lambda x, y: 30.0 * np.sin(x / 90.0) * np.cos(y / 110.0),
}


def surface_mesh(height: Height) -> Mesh:
    rows, cols = np.indices((N, N), dtype=np.float64)
    x, y = cols * CELL_M, (N - 1 - rows) * CELL_M
    return build_mesh(Terrain.from_grid(height(x, y), CELL_M), MeshParams(smooth_m=0))


@pytest.fixture(scope="module", params=list(SURFACES))
def locator(request: pytest.FixtureRequest) -> SurfaceLocator:
    return SurfaceLocator(surface_mesh(SURFACES[request.param]))


@pytest.fixture(scope="module")
def tilted() -> SurfaceLocator:
    return SurfaceLocator(surface_mesh(SURFACES["tilted"]))


def bowl(mesh: Mesh, centre: tuple[float, float]) -> FloatArray:
    """U = |p - c|^2 in plan, per vertex (square metres / 1e4)."""
    d = mesh.vertices[:, :2] - centre
    return np.asarray(np.einsum("ij,ij->i", d, d) / 1e4, dtype=np.float64)


def ring_faces(mesh: Mesh, xy: tuple[float, float]) -> IndexArray:
    """The faces around the vertex at `xy` (the pipeline's goal faces)."""
    v = int(np.argmin(np.hypot(*(mesh.vertices[:, :2] - xy).T)))
    assert np.hypot(*(mesh.vertices[v, :2] - xy)) < 1e-9
    return np.flatnonzero((mesh.faces == v).any(axis=1)).astype(np.int64)


def walk(
    locator: SurfaceLocator,
    potential: FloatArray,
    start: tuple[float, float],
    goal: tuple[float, float],
    **kw: object,
) -> DescentResult:
    options: dict[str, object] = {
        "step_m": OMEGA_M,
        "max_steps": 5000,
        "patience": 200,
        "should_stop": lambda: False,
    }
    options.update(kw)
    return descend(
        locator,
        potential,
        start,
        goal,
        ring_faces(locator.mesh, goal),
        **options,  # type: ignore[arg-type]
    )


def face_gradient(mesh: Mesh, face: int) -> FloatArray:
    """(2,) height gradient of one face, m/m, from its plane through the three corners."""
    corners = mesh.faces[face]
    system = np.column_stack([mesh.vertices[corners, :2], np.ones(3)])
    return np.asarray(np.linalg.solve(system, mesh.vertices[corners, 2])[:2], dtype=np.float64)


def assert_points_in_their_faces(mesh: Mesh, result: DescentResult) -> None:
    corners = mesh.vertices[mesh.faces[result.faces], :2]  # (P, 3, 2)
    rel = result.xy_m[:, None, :] - corners
    edge = np.roll(corners, -1, axis=1) - corners
    cross = edge[..., 0] * rel[..., 1] - edge[..., 1] * rel[..., 0]  # >= 0 inside (CCW)
    assert (cross >= -1e-6).all()


# -- reaching the goal ---------------------------------------------------------------------


def test_a_bowl_is_walked_down_to_its_centre(locator: SurfaceLocator) -> None:
    mesh = locator.mesh
    start = (63.0, 71.0)
    result = walk(locator, bowl(mesh, CENTRE), start, CENTRE)
    assert result.status == "reached"
    assert result.xy_m[0].tolist() == list(start)
    assert result.xy_m[-1].tolist() == list(CENTRE)  # ends exactly at the goal
    assert int(locator.locate(np.array([CENTRE]))[0][0]) == result.faces[-1]
    assert set(result.faces[-2:-1]) <= set(ring_faces(mesh, CENTRE))  # entered the ring
    assert not set(result.faces[:-2]) & set(ring_faces(mesh, CENTRE))  # ... only then
    assert_points_in_their_faces(mesh, result)
    # every step goes downhill; on the flat plane the walk is the straight line
    u = np.hypot(*(result.xy_m - CENTRE).T)
    assert (np.diff(u) < 0).all()
    if np.ptp(mesh.vertices[:, 2]) == 0:
        rel = result.xy_m - start
        line = np.subtract(CENTRE, start)
        assert np.abs(rel[:, 0] * line[1] - rel[:, 1] * line[0]).max() < 1e-6 * np.hypot(*line)


def test_every_step_has_surface_length_omega(locator: SurfaceLocator) -> None:
    mesh = locator.mesh
    result = walk(locator, bowl(mesh, CENTRE), (63.0, 71.0), CENTRE, step_m=0.7)
    steps = np.diff(result.xy_m[:-1], axis=0)  # the last point is the goal, not a step
    for k, d in enumerate(steps):
        h = face_gradient(mesh, int(result.faces[k]))  # the face the step starts in
        # the first fundamental form G = I + h h^T: d^T G d = |d|^2 + (h . d)^2
        assert np.sqrt(d @ d + (h @ d) ** 2) == pytest.approx(0.7, rel=1e-9)


def test_on_a_plane_the_steps_are_omega_in_3d(tilted: SurfaceLocator) -> None:
    mesh = tilted.mesh
    result = walk(tilted, bowl(mesh, CENTRE), (63.0, 71.0), CENTRE)
    xy = result.xy_m[:-1]
    xyz = np.column_stack([xy, tilted.interpolate(mesh.vertices[:, 2], xy)])
    np.testing.assert_allclose(np.linalg.norm(np.diff(xyz, axis=0), axis=1), OMEGA_M, rtol=1e-9)


def test_the_walk_follows_the_surface_gradient(locator: SurfaceLocator) -> None:
    """-G^-1 grad U: a quadratic potential is fitted exactly, so the heading is exact."""
    mesh = locator.mesh
    # from the north-west: across the tilt, where the metric turns the heading most
    result = walk(locator, bowl(mesh, CENTRE), (63.0, 330.0), CENTRE)
    xy = result.xy_m[:-1]
    grad = 2.0 * (xy[1:-1] - CENTRE) / 1e4  # grad U at the points steps 2, 3, ... start from
    want = np.empty_like(grad)
    for k, g in enumerate(grad):
        h = face_gradient(mesh, int(result.faces[k + 1]))
        want[k] = -np.linalg.solve(np.eye(2) + np.outer(h, h), g)
    want /= np.linalg.norm(want, axis=1, keepdims=True)
    got = np.diff(xy[1:], axis=0)
    got /= np.linalg.norm(got, axis=1, keepdims=True)
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_on_a_slope_the_heading_is_not_the_plan_gradient(tilted: SurfaceLocator) -> None:
    result = walk(tilted, bowl(tilted.mesh, CENTRE), (63.0, 330.0), CENTRE)
    xy = result.xy_m[:-1]
    plan = -(xy[1:-1] - CENTRE) / np.linalg.norm(xy[1:-1] - CENTRE, axis=1, keepdims=True)
    got = np.diff(xy[1:], axis=0) / OMEGA_M
    got /= np.linalg.norm(got, axis=1, keepdims=True)
    # the metric turns it by up to 6 degrees on a 25 degree slope (the test above would
    # not tell the two apart if it did not)
    assert np.degrees(np.arccos(np.clip((plan * got).sum(axis=1), -1, 1))).max() > 3.0


def test_the_first_step_heads_for_the_goal() -> None:
    locator = SurfaceLocator(surface_mesh(SURFACES["hills"]))
    start, goal = (120.0, 90.0), (300.0, 330.0)
    # the potential pulls elsewhere: only the first step may point at the goal
    result = walk(locator, bowl(locator.mesh, (50.0, 350.0)), start, goal, max_steps=3)
    first = result.xy_m[1] - start
    towards = np.subtract(goal, start)
    assert first[0] * towards[1] - first[1] * towards[0] == pytest.approx(0.0, abs=1e-9)
    assert first @ towards > 0
    second = result.xy_m[2] - result.xy_m[1]
    assert abs(second[0] * towards[1] - second[1] * towards[0]) > 0.1 * np.hypot(*towards)


# -- failures --------------------------------------------------------------------------------


def test_a_local_minimum_traps_the_walk() -> None:
    locator = SurfaceLocator(surface_mesh(SURFACES["tilted"]))
    minimum, goal = (300.0, 300.0), (100.0, 100.0)
    potential = bowl(locator.mesh, minimum)  # lowest at `minimum`, not at the goal
    result = walk(locator, potential, (200.0, 150.0), goal, patience=30)
    assert result.status == "trapped"
    assert "30 steps" in result.reason
    # ... exactly `patience` + 1 steps after its lowest point (the potential inside a face
    # is the linear interpolation of the vertex values)
    u = locator.interpolate(potential, result.xy_m)
    assert len(u) - 1 - int(np.argmin(u)) == 31
    # it got stuck at the minimum, not somewhere on the way
    assert np.hypot(*(result.xy_m[-1] - minimum)) <= OMEGA_M + 1e-9
    assert not set(result.faces) & set(ring_faces(locator.mesh, goal))
    # with endless patience, the walk's going back and forth on the spot ends it instead
    result = walk(locator, potential, (200.0, 150.0), goal, patience=10**6)
    assert result.status == "oscillating"
    assert np.hypot(*(result.xy_m[-1] - minimum)) <= OMEGA_M + 1e-9


def test_a_flat_potential_has_no_force() -> None:
    locator = SurfaceLocator(surface_mesh(SURFACES["flat"]))
    result = walk(locator, np.zeros(locator.mesh.n_vertices), (100.0, 100.0), CENTRE)
    assert result.status == "trapped"
    assert result.reason == "the force vanishes"
    assert len(result.xy_m) == 2  # the first step (towards the goal), then nothing


def test_a_potential_falling_off_the_tile_leaves_the_terrain() -> None:
    locator = SurfaceLocator(surface_mesh(SURFACES["hills"]))
    potential = -locator.mesh.vertices[:, 0]  # lower and lower to the east
    result = walk(locator, potential, (300.0, 200.0), (50.0, 200.0))
    assert result.status == "left_terrain"
    assert result.xy_m[-1, 0] > 400.0 - 2.0 * OMEGA_M  # at the east edge (x = 400 m)
    assert (result.faces >= 0).all()
    assert_points_in_their_faces(locator.mesh, result)


def test_the_step_budget_and_the_stop_check() -> None:
    locator = SurfaceLocator(surface_mesh(SURFACES["flat"]))
    potential = bowl(locator.mesh, CENTRE)
    result = walk(locator, potential, (63.0, 71.0), CENTRE, max_steps=10)
    assert result.status == "too_long"
    assert len(result.xy_m) == 11
    assert len(result.faces) == 11
    calls: list[int] = []

    def stop() -> bool:
        calls.append(1)
        return False

    walk(locator, potential, (63.0, 71.0), CENTRE, max_steps=20, should_stop=stop, check_every=5)
    assert len(calls) == 4  # checked every 5 steps, not every step
    with pytest.raises(PlanningTimeout):
        walk(locator, potential, (63.0, 71.0), CENTRE, should_stop=lambda: True, check_every=5)
