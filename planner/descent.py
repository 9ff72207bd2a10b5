"""Steepest descent of a potential over a terrain surface (paper III-E, eq. 8-9).

``q(k) = q(k-1) + omega F / |F|``: the walk moves freely inside faces and across them,
not from vertex to vertex. The force is continuous across faces: every vertex gets the
gradient of a quadratic fitted by least squares to the potential over its one-ring (the
paper's local quadratic of eq. 9, centred on vertices rather than faces; a plane where a
boundary ring is too short for six coefficients), and inside a face the three corner
gradients are blended by barycentric weights. A per-face constant gradient would zigzag,
and a per-face fit jumps at every edge.

The walk runs in plan view (x, y) on the surface's metric: on a face with height
gradient ``h``, the first fundamental form is ``G = I + h h^T``; the steepest descent
direction of ``U`` on the surface is ``-G^-1 grad U`` and a step of surface length
``omega`` is a plan step ``d`` with ``d^T G d = omega^2``. Because a terrain is a height
field, crossing an edge needs no unfolding: the plan point simply enters the next face.
The first step runs along the start-to-goal direction (paper: projected onto the
start's one-ring; in plan view that is the direction itself).

The walk ends when it enters a goal face, and fails, saying why, when the potential
stops falling for ``patience`` steps or the force vanishes (a local minimum), when it
settles (less than ``3 omega`` of net travel over 100 steps: it goes back and forth
about a minimum), when the force pushes it off the mesh, or when its step budget is
spent. One iteration is a handful of float operations on per-face data cached on first
visit, so the loop over steps (not over vertices) costs microseconds per step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from planner.errors import PlanningTimeout
from planner.locate import SurfaceLocator
from planner.types import FloatArray, IndexArray

Status = Literal["reached", "trapped", "oscillating", "left_terrain", "too_long"]


@dataclass(frozen=True, eq=False)
class DescentResult:
    """Outcome of one descent.

    Attributes
    ----------
    xy_m : ndarray of shape (P, 2), float64
        Plan positions of the walk, local ENU metres, from the start (and, when
        ``status == "reached"``, ending exactly at the goal).
    faces : ndarray of shape (P,), int64
        Face holding each point.
    status : str
        ``reached``; ``trapped`` (no new low of the potential for ``patience`` steps,
        or a vanishing force: a local minimum); ``oscillating`` (less than ``3 omega``
        of net travel over the last 100 steps: the walk goes back and forth on the
        spot); ``left_terrain`` (the force points off the mesh); ``too_long`` (step
        budget spent).
    reason : str
        One line for humans; ``xy_m[-1]`` says where it happened.
    """

    xy_m: FloatArray
    faces: IndexArray
    status: Status
    reason: str


@dataclass(frozen=True, slots=True)
class _Face:
    """What the walk needs of one face, as plain floats (no array indexing in the loop).

    Corner ``j`` is at plan position ``(xj, yj)`` (local ENU metres), where the
    potential is ``uj`` and its fitted gradient ``(gxj, gyj)`` (per metre); ``(hx, hy)``
    is the height gradient of the face's plane (m/m), which sets the surface metric.
    """

    x0: float
    y0: float
    x1: float
    y1: float
    x2: float
    y2: float
    hx: float
    hy: float
    gx0: float
    gy0: float
    gx1: float
    gy1: float
    gx2: float
    gy2: float
    u0: float
    u1: float
    u2: float

    def barycentric(self, x: float, y: float) -> tuple[float, float, float]:
        """Return the weights of the three corners at plan point (x, y)."""
        x0, y0, x1, y1, x2, y2 = self.x0, self.y0, self.x1, self.y1, self.x2, self.y2
        det = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
        w0 = ((y1 - y2) * (x - x2) + (x2 - x1) * (y - y2)) / det
        w1 = ((y2 - y0) * (x - x2) + (x0 - x2) * (y - y2)) / det
        return w0, w1, 1.0 - w0 - w1

    def contains(self, x: float, y: float) -> bool:
        """Return True if plan point (x, y) lies in the face (its edges included)."""
        x0, y0, x1, y1, x2, y2 = self.x0, self.y0, self.x1, self.y1, self.x2, self.y2
        eps = -1e-9 * ((x1 - x0) ** 2 + (y1 - y0) ** 2)
        return (
            (x1 - x0) * (y - y0) - (y1 - y0) * (x - x0) >= eps
            and (x2 - x1) * (y - y1) - (y2 - y1) * (x - x1) >= eps
            and (x0 - x2) * (y - y2) - (y0 - y2) * (x - x2) >= eps
        )

    def potential_at(self, x: float, y: float) -> float:
        """Return the potential at (x, y), linear between the corners."""
        w0, w1, w2 = self.barycentric(x, y)
        return w0 * self.u0 + w1 * self.u1 + w2 * self.u2


class _FaceData:
    """Per-face data of the walk (:class:`_Face`), built on first visit and kept.

    The force is C0 across faces: each vertex gets the gradient of a quadratic fitted
    by least squares to the potential over its one-ring (the paper's local quadratic,
    centred on vertices), and inside a face the three corner gradients are blended by
    barycentric weights. A per-face fit (paper eq. 9 read literally) jumps at every
    edge, and the walk's heading with it: up to 30 degrees per cell on the gap terrain.
    """

    def __init__(self, locator: SurfaceLocator, potential: FloatArray, scale_m: float) -> None:
        mesh = locator.mesh
        self._xy = mesh.vertices[:, :2]
        self._z = mesh.vertices[:, 2]
        self._faces = mesh.faces
        self._ring_ptr = mesh.adjacency.indptr
        self._ring = mesh.adjacency.indices
        self._u = potential
        self._scale = scale_m
        self._cache: dict[int, _Face] = {}
        self._vertex_grad: dict[int, tuple[float, float]] = {}

    def get(self, f: int) -> _Face:
        """Return the data of face `f`."""
        data = self._cache.get(f)
        if data is None:
            data = self._build(f)
            self._cache[f] = data
        return data

    def _build(self, f: int) -> _Face:
        corners = [int(v) for v in self._faces[f]]
        p = self._xy[corners]
        z = self._z[corners]
        plane = np.linalg.solve(np.column_stack([p, np.ones(3)]), z)  # height gradient, m/m
        (gx0, gy0), (gx1, gy1), (gx2, gy2) = (self._gradient(v) for v in corners)
        u0, u1, u2 = (float(self._u[v]) for v in corners)
        (x0, y0), (x1, y1), (x2, y2) = p.tolist()
        return _Face(
            x0=x0, y0=y0, x1=x1, y1=y1, x2=x2, y2=y2,
            hx=float(plane[0]), hy=float(plane[1]),
            gx0=gx0, gy0=gy0, gx1=gx1, gy1=gy1, gx2=gx2, gy2=gy2,
            u0=u0, u1=u1, u2=u2,
        )  # fmt: skip

    def _gradient(self, v: int) -> tuple[float, float]:
        grad = self._vertex_grad.get(v)
        if grad is None:
            ids = np.r_[v, self._ring[self._ring_ptr[v] : self._ring_ptr[v + 1]]]
            s = self._scale
            x = (self._xy[ids, 0] - self._xy[v, 0]) / s
            y = (self._xy[ids, 1] - self._xy[v, 1]) / s
            u = self._u[ids]
            if len(ids) >= 7:  # a full quadratic needs six values; keep one to spare
                design = np.column_stack([0.5 * x * x, x * y, 0.5 * y * y, x, y, np.ones_like(x)])
                coef = np.linalg.lstsq(design, u, rcond=1e-10)[0][3:5]
            else:  # boundary vertex with a short ring: the best plane
                design = np.column_stack([x, y, np.ones_like(x)])
                coef = np.linalg.lstsq(design, u, rcond=1e-10)[0][:2]
            grad = (float(coef[0]) / s, float(coef[1]) / s)
            self._vertex_grad[v] = grad
        return grad


def descend(
    locator: SurfaceLocator,
    potential: FloatArray,
    start_xy_m: tuple[float, float],
    goal_xy_m: tuple[float, float],
    goal_faces: IndexArray,
    *,
    step_m: float,
    max_steps: int,
    patience: int,
    should_stop: Callable[[], bool],
    check_every: int = 4096,
) -> DescentResult:
    """Walk down `potential` from start until a face of `goal_faces` is entered.

    Parameters
    ----------
    locator : SurfaceLocator
        Of the mesh the potential lives on.
    potential : ndarray of shape (V,), float64
        Per-vertex potential, finite.
    start_xy_m, goal_xy_m : (float, float)
        Plan positions, local ENU metres (both on the mesh).
    goal_faces : ndarray of shape (G,), int64
        Faces whose entry ends the walk (the goal vertex's one-ring).
    step_m : float
        ``omega``: surface length of one step, metres.
    max_steps : int
        Step budget.
    patience : int
        Steps without a new minimum of the potential before the walk counts as trapped.
    should_stop : callable
        Checked every `check_every` steps; True raises PlanningTimeout.

    Returns
    -------
    DescentResult
    """
    faces_data = _FaceData(locator, potential, scale_m=step_m * 10.0)
    neighbours = locator.face_neighbours
    goal_set = {int(f) for f in goal_faces}
    start_face = int(locator.locate(np.array([start_xy_m]))[0][0])
    x, y = float(start_xy_m[0]), float(start_xy_m[1])
    f = start_face
    xs, ys, fs = [x], [y], [f]
    # first step: along the start-to-goal direction (paper: projected onto the start's ring)
    dx0, dy0 = goal_xy_m[0] - x, goal_xy_m[1] - y
    norm0 = math.hypot(dx0, dy0) or 1.0
    direction: tuple[float, float] | None = (dx0 / norm0, dy0 / norm0)
    best_u = faces_data.get(f).potential_at(x, y)
    best_k = 0
    window = 100  # steps over which the walk must get somewhere
    for k in range(1, max_steps + 1):
        if k % check_every == 0 and should_stop():
            raise PlanningTimeout("planning stopped during the potential descent")
        face = faces_data.get(f)
        hx, hy = face.hx, face.hy
        if direction is None:
            w0, w1, w2 = face.barycentric(x, y)
            gx = w0 * face.gx0 + w1 * face.gx1 + w2 * face.gx2
            gy = w0 * face.gy0 + w1 * face.gy1 + w2 * face.gy2
            # -G^-1 grad U with G = I + h h^T  (Sherman-Morrison)
            hg = hx * gx + hy * gy
            denom = 1.0 + hx * hx + hy * hy
            dx, dy = -(gx - hx * hg / denom), -(gy - hy * hg / denom)
        else:
            dx, dy = direction
            direction = None
        # scale to a surface step of step_m: d^T G d = |d|^2 + (h . d)^2
        length = math.sqrt(dx * dx + dy * dy + (hx * dx + hy * dy) ** 2)
        if length == 0.0:
            return _result(xs, ys, fs, "trapped", "the force vanishes")
        dx, dy = dx * step_m / length, dy * step_m / length
        # A walk that chatters along the edge of the repulsion still slides forward; one
        # whose position stops moving (net displacement over a window) has settled.
        settled = k % window == 0 and k >= window
        if settled and math.hypot(x - xs[-window], y - ys[-window]) < 3.0 * step_m:
            return _result(
                xs,
                ys,
                fs,
                "oscillating",
                "the descent oscillates: a local minimum of the potential",
            )
        nx, ny = x + dx, y + dy
        nf = _find_face(faces_data, neighbours, locator, f, nx, ny)
        if nf < 0:
            return _result(
                xs,
                ys,
                fs,
                "left_terrain",
                "the descent is pushed off the terrain",
            )
        x, y, f = nx, ny, nf
        xs.append(x)
        ys.append(y)
        fs.append(f)
        if f in goal_set:
            xs.append(float(goal_xy_m[0]))
            ys.append(float(goal_xy_m[1]))
            fs.append(int(locator.locate(np.array([goal_xy_m]))[0][0]))
            return _result(xs, ys, fs, "reached", "reached the goal")
        u_here = faces_data.get(f).potential_at(x, y)
        if u_here < best_u - 1e-12 * max(1.0, abs(best_u)):
            best_u, best_k = u_here, k
        elif k - best_k > patience:
            return _result(
                xs,
                ys,
                fs,
                "trapped",
                f"no descent for {patience} steps: a local minimum of the potential",
            )
    return _result(xs, ys, fs, "too_long", f"no arrival within {max_steps} steps")


def _find_face(
    faces_data: _FaceData,
    neighbours: IndexArray,
    locator: SurfaceLocator,
    f: int,
    x: float,
    y: float,
) -> int:
    """Face holding (x, y): this one, a neighbour, a neighbour's neighbour, else a search."""
    if faces_data.get(f).contains(x, y):
        return f
    ring = [int(g) for g in neighbours[f] if g >= 0]
    for g in ring:
        if faces_data.get(g).contains(x, y):
            return g
    for g in ring:
        for h in neighbours[g]:
            if h >= 0 and h != f and faces_data.get(int(h)).contains(x, y):
                return int(h)
    return int(locator.locate(np.array([[x, y]]))[0][0])


def _result(
    xs: list[float], ys: list[float], fs: list[int], status: Status, reason: str
) -> DescentResult:
    return DescentResult(
        xy_m=np.column_stack([xs, ys]).astype(np.float64),
        faces=np.asarray(fs, dtype=np.int64),
        status=status,
        reason=reason,
    )
