"""What lets the paper's descent reach: passes in the avoided lines, a goal distance around them.

The paper descends ``U = U_att(rho_goal) + U_rep(rho)``. On real terrain that walk is
trapped in front of almost every line lying across the way (issue 11 measured 0 of 60
plans): ``U_rep`` is unbounded at a line, so a covert route can never cross a ridge,
and ``rho_goal`` pulls straight at the goal, into the wall. Three changes keep the
paper's potentials and its walk, and remove those traps (``docs/algorithm.md`` section 6):

1. **Passes are opened.** Along each avoided line, where its height above the
   surroundings (its depth, for a valley) dips by at least ``drop_m`` between higher
   stretches on both sides, the line is cut over ``half_gap_m`` either way: that is the
   saddle a covert route should cross at. The repulsion acts from the remaining pieces.
2. **The goal distance goes around walls.** ``rho_goal`` is measured over the surface with
   the walls cut out: the band close to the remaining line pieces (where the repulsion
   would stop the walk), terrain steeper than the vehicle may drive and no-go areas.
   That is the distance a vehicle would actually travel, and a distance function on a
   connected domain has no local minimum but the goal (a navigation function in the
   sense of Rimon & Koditschek; the wavefront planner of Barraquand & Latombe); the
   repulsion added to it can still make minima, in passages narrower than about
   ``1.2 rho_o``.
3. **The goal may lie near a line.** Within ``rho_o`` of the goal the repulsion fades as
   ``(rho_nav / rho_o)^2``, ``rho_nav`` the walled goal distance (Ge & Cui 2000), else a
   goal next to a ridge is unreachable.

Where no pass connects the start to the goal the attraction is infinite at the start:
the descent cannot work there and the caller falls back, saying so.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
from scipy.signal import find_peaks
from scipy.spatial import cKDTree

from planner.locate import query_workers
from planner.types import BoolArray, FloatArray, Mesh

PASS_DROP_M = 10.0
"""How far, metres, a line's height above its surroundings must dip to make a pass."""

PASS_HALF_GAP_SCALES = 1.5
"""Half the opening cut at a pass, in feature scales ``sigma`` (the default ``rho_o``):
wide enough for the walk to pass between the cut ends (it keeps about ``0.7 rho_o`` from
each)."""

WALL_KEEP_OFF = 0.6
"""The walls of the goal distance reach this fraction of ``rho_o`` from a line: where
two lines are closer than ``1.2 rho_o`` the repulsion of both stops the walk, so the
goal distance does not lead through there either."""


def open_passes(
    lines: Sequence[FloatArray],
    relief_m: Sequence[FloatArray],
    *,
    half_gap_m: float,
    drop_m: float = PASS_DROP_M,
) -> tuple[list[FloatArray], int]:
    """Cut each line at its passes; return the remaining pieces and the number of passes.

    Parameters
    ----------
    lines : sequence of ndarray of shape (P_i, 3), float64
        Polylines on the surface, metres (mesh frame), points about half an edge apart.
    relief_m : sequence of ndarray of shape (P_i,), float64
        How high each point stands above its surroundings (a ridge's height, a valley's
        depth), metres; NaN where unknown (treated as 0).
    half_gap_m : float
        Length cut along the line on either side of a pass, metres.
    drop_m : float
        Prominence of the dip in ``relief_m`` that makes a pass, metres.

    Returns
    -------
    pieces : list of ndarray of shape (Q_j, 3), float64
        The lines with the openings removed (a line without a pass is kept whole).
    passes : int
        Openings cut.
    """
    if len(relief_m) != len(lines):
        raise ValueError(f"{len(lines)} lines but {len(relief_m)} relief profiles")
    profiles = [np.asarray(h, dtype=np.float64).reshape(-1) for h in relief_m]
    sizes = np.array([len(h) for h in profiles], dtype=np.int64)
    if (sizes != np.array([len(line) for line in lines], dtype=np.int64)).any():
        raise ValueError("each line needs one relief value per point")
    # all profiles in one pass (thousands of lines on a full tile), elementwise as each alone
    joined = -np.nan_to_num(np.concatenate(profiles)) if len(profiles) else np.zeros(0)
    bounds = np.concatenate([[0], np.cumsum(sizes)]).tolist()
    depths = [joined[a:b] for a, b in itertools.pairwise(bounds)]
    # no dip can be more prominent than the line's whole span of relief: most lines
    # (thousands on a full tile) are passed over without the peak search
    long_enough = np.flatnonzero(sizes >= 3)
    span = np.zeros(len(sizes))
    if long_enough.size:
        firsts = np.asarray(bounds[:-1])[long_enough]
        # reduceat over the long lines' starts: each segment runs to the next long
        # line's start, so the shorter lines between are masked out of it first
        inside = np.repeat(sizes >= 3, sizes)
        high = np.where(inside, joined, -np.inf)
        low = np.where(inside, joined, np.inf)
        span[long_enough] = np.maximum.reduceat(high, firsts) - np.minimum.reduceat(low, firsts)
    searched = np.flatnonzero((sizes >= 3) & (span >= drop_m)).tolist()
    dips_of = _dips([depths[i] for i in searched], [lines[i] for i in searched], drop_m, half_gap_m)
    pieces: list[FloatArray] = []
    passes = 0
    cut_of = dict(zip(searched, dips_of, strict=True))
    for i, line in enumerate(lines):
        found = cut_of.get(i)
        if found is None or not found[0]:
            pieces.append(line)
            continue
        passes += found[0]
        kept = np.flatnonzero(~found[1])
        if kept.size:
            runs = np.split(kept, np.flatnonzero(np.diff(kept) > 1) + 1)
            pieces.extend(line[run] for run in runs)
    return pieces, passes


def _dips(
    depths: list[FloatArray], lines: list[FloatArray], drop_m: float, half_gap_m: float
) -> list[tuple[int, BoolArray]]:
    """Each line's passes: (how many, (P_i,) bool the points within `half_gap_m` of one).

    One peak search over all the lines laid end to end, each parted from the next by a
    sample higher than any: a peak's prominence is measured out to the first higher
    sample on each side or the signal's end, so the parting sample ends every search
    exactly where the line's own end would (the same peaks and prominences as searching
    each line alone), and is itself dropped. Distances along the lines likewise run on
    one axis with a gap wider than `half_gap_m` between lines.
    """
    if not depths:
        return []
    sizes = np.array([len(d) for d in depths])
    wall = max(float(np.max(d)) for d in depths) + 1.0 + abs(drop_m)
    joined = np.concatenate([np.append(d, wall) for d in depths])
    starts = np.concatenate([[0], np.cumsum(sizes + 1)[:-1]])
    # a window reaching past either end of the longest line changes no prominence (the
    # parting samples end every search first), and spares scipy a whole-signal scan
    # per peak: 0.02 s instead of 1.8 s for 130 k peaks
    peaks, _ = find_peaks(joined, prominence=drop_m, wlen=2 * int(sizes.max()) + 3)
    peaks = peaks[joined[peaks] < wall]
    owner = np.searchsorted(starts, peaks, side="right") - 1
    # every line's point-to-point steps in one pass, cut at the lines' joins
    every = np.linalg.norm(np.diff(np.concatenate(lines), axis=0), axis=1)
    ends = np.cumsum(sizes)
    within = np.concatenate([[0], ends - np.arange(1, len(sizes) + 1)]).tolist()
    joins = np.delete(every, ends[:-1] - 1)  # the steps from one line's end to the next's start
    steps = [joins[a:b] for a, b in itertools.pairwise(within)]
    local = np.concatenate([np.concatenate([[0.0], np.cumsum(step)]) for step in steps])
    line_of = np.repeat(np.arange(len(depths)), sizes)
    # the lines on one axis, each parted from the next by more than the gap, to find the
    # dips on either side of every point; distances are then taken along its own line
    lengths = np.array([float(step.sum()) for step in steps])
    offset = np.concatenate([[0.0], np.cumsum(lengths + 2.0 * half_gap_m + 1.0)[:-1]])
    on_axis = local + offset[line_of]
    dip = peaks - owner  # the joined index less the parting samples before it
    nearest = np.full(len(local), np.inf)
    if dip.size:
        at = np.searchsorted(on_axis[dip], on_axis)
        for side in (np.maximum(at - 1, 0), np.minimum(at, dip.size - 1)):
            same = owner[side] == line_of
            nearest = np.minimum(nearest, np.where(same, np.abs(local - local[dip[side]]), np.inf))
    cut = nearest <= half_gap_m
    counts = np.bincount(owner, minlength=len(depths))
    bounds = np.concatenate([[0], ends]).tolist()
    point_cuts = [cut[a:b] for a, b in itertools.pairwise(bounds)]
    return [(int(c), pc) for c, pc in zip(counts, point_cuts, strict=True)]


def longest_edge_m(mesh: Mesh) -> FloatArray:
    """(V,) metres: the longest mesh edge at each vertex (3-D).

    A band around a line at least half this wide at every vertex is a wall no face
    update crosses: an edge crossing the line has an end within half its length of it.
    """
    out = np.zeros(mesh.n_vertices)
    for end in (0, 1):  # the mesh's own edge table and lengths, each edge once
        np.maximum.at(out, mesh.edges[:, end], mesh.edge_lengths_m)
    return out


def fill_unreached(xy_m: FloatArray, distance_m: FloatArray) -> FloatArray:
    """Give each unreached vertex the distance of the nearest reached one plus the gap.

    Parameters
    ----------
    xy_m : ndarray of shape (V, 2), float64
        Plan positions, metres.
    distance_m : ndarray of shape (V,), float64
        Goal distance, ``inf`` inside walls (and beyond the march's bound).

    Returns
    -------
    ndarray of shape (V,), float64
        Finite wherever any vertex was reached. Inside a wall the attraction then rises
        from each side towards its middle, which lies on the line (where the repulsion
        is unbounded anyway), instead of jumping to a ceiling: a jump would make the
        fitted gradients of every face touching a wall enormous and close narrow gaps.
    """
    reached = np.isfinite(distance_m)
    if reached.all() or not reached.any():
        return distance_m
    wanted = xy_m[~reached]
    gap, nearest = cKDTree(xy_m[reached]).query(wanted, workers=query_workers(len(wanted)))
    out = distance_m.copy()
    out[~reached] = distance_m[reached][nearest] + gap
    return out


def goal_fade(rho_goal_m: FloatArray, keep_off_m: float) -> FloatArray:
    """(V,) in [0, 1]: the factor ``min(1, rho_goal / rho_o)^2`` of the repulsion near the goal."""
    return np.asarray(np.minimum(1.0, np.maximum(rho_goal_m, 0.0) / keep_off_m) ** 2)


def endpoint_openings(
    xy_m: FloatArray,
    obstacle_m: FloatArray,
    ends: Sequence[tuple[tuple[float, float], float]],
    radius_m: float,
    core_m: FloatArray,
) -> BoolArray:
    """(V,) bool: vertices a wall must leave open so each endpoint can leave its band.

    An endpoint closer to a line than the wall reaches would be walled in. Around it
    (within `radius_m` in plan) the vertices at least as far from the line as the
    endpoint stay open, on both sides of the line; the line's core (within `core_m` of
    it, (V,) metres: half the longest edge at each vertex) stays closed, so the goal
    distance never leads across the line. `ends` holds each endpoint's plan position
    (x, y) and its distance to the line, metres.
    """
    open_ = np.zeros(len(xy_m), dtype=bool)
    for (x, y), distance in ends:
        near = np.hypot(xy_m[:, 0] - x, xy_m[:, 1] - y) < radius_m
        open_ |= near & (obstacle_m >= 0.9 * distance)
    return open_ & (obstacle_m > 1.01 * core_m)  # an edge crossed mid-way: both ends ~core
