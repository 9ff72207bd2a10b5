"""Geodesic distance over a terrain mesh by vectorised fast marching.

The distance from the goal and from the obstacle lines (spec sections 4 and 9) is the
first-order fast-marching solution of the eikonal equation ``|grad u| = 1`` on the
triangle mesh (Kimmel & Sethian 1998, "Computing geodesic paths on manifolds", PNAS 95),
with the triangle update written as a virtual point source unfolded into each face
(the two known corner distances fix the source; Novotni & Klein 2002 use the same
construction, which is what the paper cites). On a plane that update is exact for a
point source, so a heap-ordered march reproduces planar distances to round-off; line
sources use the plane-wave update instead, which is exact next to a straight line.

Why this method (measured on this machine, 1201 x 1201 SRTM tile, 1.44 M vertices; see
``tests/benchmarks/bench_geodesic.py``):

- the heat method (potpourri3d) costs ~60-90 s to factor and is 15-41 % short in the far
  field of a full tile (spec section 9);
- potpourri3d's fast marching builds in 11 s and answers in 3.1 s, 2.1 GB;
- Dijkstra on the edge graph is 17 % off, on a 16-neighbour stencil ~1 % (raster only).

Fast marching is sequential (a heap), which pure numpy cannot afford per vertex. The
*group marching* variant (Kim 2001, "An O(N) level set method for eikonal equations",
SIAM J. Sci. Comput. 22) accepts at once every band vertex within ``delta`` of the band
minimum; those cannot depend on each other when ``delta`` is below the smallest causal
increment, so each group is one vectorised update. ``delta`` is a fraction of the
typical triangle altitude (``group_width``); at the default 0.5 the mean difference to
the exact polyhedral geodesic on SRTM terrain is ~0.2 % (a heap-ordered march: ~0.1 %),
and a full-tile query runs ~5,000 groups instead of 1.44 M heap pops.

Bounded queries (``max_distance_m``, ``until_reached``) stop the march early: the descent
planner needs the goal distance only where it is below the start's, and the repulsion
only within ``rho_o`` of the obstacle lines.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from functools import cached_property
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from planner.errors import InvalidInputError, PlanningTimeout
from planner.locate import query_workers
from planner.types import BoolArray, FloatArray, IndexArray, Mesh

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

__all__ = ["GeodesicSolver", "geodesic_distance_m"]

_CHECK_EVERY = 64  # groups between should_stop() calls (~10 ms of work)


def _never() -> bool:
    return False


class GeodesicSolver:
    """Geodesic distances on one mesh by group-marching fast marching.

    Construction lays out, for every face and every ordered pair of its corners, the
    geometry of the triangle update in the face's own plane (the "factor once" step:
    six entries per face, 28 bytes each, ~0.5 GB and a few seconds for 1.44 M
    vertices); each query is then one vectorised march.
    Build one per mesh and query it for the goal, the start and the obstacle lines.

    Parameters
    ----------
    mesh : Mesh
        Any triangle mesh in metres: a raster grid mesh, or a non-uniform TIN with
        holes and boundaries. Non-manifold and degenerate faces are tolerated
        (degenerate ones only pass distances along their edges).
    group_width : float, default 0.5
        Width of an accepted group as a multiple of the 5th percentile of the triangle
        altitudes. Smaller is closer to a heap-ordered fast march and slower; 0.5 keeps
        the mean difference to an exact polyhedral geodesic around 0.2 %, 1.0 gives
        ~0.6 % in about 60 % of the time.

    Notes
    -----
    Distances are first-order accurate: the error of a vertex source is largest a few
    edges from the source (up to ~2 % there) and shrinks relative to the distance
    further out; values are never below zero and exactly the given initial values
    at sources. Faces whose 3-D angles are obtuse may let the update borrow a path
    that is not realisable on the surface, so a value can fall slightly below the exact
    polyhedral geodesic (a few metres in 10 km on SRTM terrain).
    """

    def __init__(self, mesh: Mesh, *, group_width: float = 0.5) -> None:
        if not (math.isfinite(group_width) and group_width > 0):
            raise InvalidInputError(f"group_width must be > 0, got {group_width}")
        self._mesh = mesh
        faces = mesh.faces
        n = mesh.n_vertices
        wide = n >= 2**31 - 1
        index_type: np.dtype[np.signedinteger[Any]] = np.dtype(np.int64 if wide else np.int32)
        p = mesh.vertices[faces]  # (F, 3, 3)
        # edge_m[:, j]: length of the edge from corner j to corner j + 1, metres.
        edge_m = np.linalg.norm(p[:, [1, 2, 0]] - p, axis=2).ravel()
        del p
        # Six entries per face, one per (accepted corner g, target t, partner q): when g
        # is accepted, t is updated from g and q. Case c = 2 k + b: g = corner k, and
        # t = k + 1, q = k + 2 (b = 0) or t = k + 2, q = k + 1 (b = 1). Sorting entries
        # by g (a radix sort, in raster order on grids) makes each vertex's entries one
        # contiguous run, and the geometry is gathered in that order (cache friendly).
        g_col = np.array([0, 0, 1, 1, 2, 2])
        t_col = np.array([1, 2, 2, 0, 0, 1])
        q_col = np.array([2, 1, 0, 2, 1, 0])
        # edge between columns (a, b) -> edge_m column: (0,1)->0, (1,2)->1, (2,0)->2
        edge_of = np.array([[-1, 0, 2], [0, -1, 1], [2, 1, -1]])
        g = faces[:, g_col].astype(index_type).ravel()
        order = np.argsort(g, kind="stable").astype(index_type)
        g = g[order]
        face = order // 6
        case = order % 6
        del order
        flat = faces.ravel()
        base = 3 * face.astype(np.int64)
        self._target = flat[base + t_col[case]].astype(index_type)
        self._partner = flat[base + q_col[case]].astype(index_type)
        l_gq = edge_m[base + edge_of[g_col, q_col][case]]
        l_gt = edge_m[base + edge_of[g_col, t_col][case]]
        l_qt = edge_m[base + edge_of[q_col, t_col][case]]
        del base, face, case
        # float32 geometry halves the memory; lengths carry 1e-7 relative error, far
        # below the method's, while distances themselves are summed in float64.
        self._geometry = _update_geometry(l_gq, l_gt, l_qt)
        del l_gq, l_gt, l_qt
        counts = np.bincount(g, minlength=n)
        self._indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        altitude = self._geometry[:, 2]
        positive = altitude[altitude > 0]
        scale = float(np.quantile(positive, 0.05)) if positive.size else mesh.mean_edge_length_m
        self._delta_m = group_width * scale

    @property
    def mesh(self) -> Mesh:
        """The mesh the solver was built for."""
        return self._mesh

    @property
    def group_delta_m(self) -> float:
        """Width of one accepted group of the march, metres."""
        return self._delta_m

    # -- queries -----------------------------------------------------------------------

    def distance_m(
        self,
        sources: Any,
        *,
        initial_m: Any = None,
        max_distance_m: float | None = None,
        until_reached: Any = None,
        beyond_m: float = 0.0,
        front: Literal["point", "plane"] = "point",
        blocked: Any = None,
        should_stop: Callable[[], bool] = _never,
    ) -> FloatArray:
        """Return the geodesic distance from the nearest source to every vertex.

        Parameters
        ----------
        sources : array_like of shape (S,), int
            Source vertex indices, S >= 1; repeats are allowed (the smallest initial
            value wins).
        initial_m : array_like of shape (S,), float, optional
            Distance already travelled at each source, metres, >= 0 (default 0). This
            is how point and line sources between vertices enter (see
            :meth:`distance_to_points_m` and :meth:`distance_to_polylines_m`).
        max_distance_m : float, optional
            Stop once every remaining vertex is farther than this; those get ``np.inf``.
        until_reached : array_like of shape (K,), int, optional
            Stop once all of these vertices have their final distance, plus
            `beyond_m`: e.g. the start vertex for a goal field, since a descent from the
            start never climbs above the start's goal distance.
        beyond_m : float, default 0.0
            How far past the farthest `until_reached` vertex to keep marching, metres
            (a margin for gradient fits around the path).
        front : {"point", "plane"}, default "point"
            Shape of the wave the face update assumes: "point" (virtual point source;
            exact on a plane for isolated sources) or "plane" (Kimmel-Sethian plane
            wave; exact on a plane next to straight line sources, used by
            :meth:`distance_to_polylines_m`).
        blocked : array_like of shape (V,), bool, optional
            Vertices the wave may not enter (they stay ``np.inf``, and no face update
            passes through them): the distance is measured on the surface with those
            vertices cut out, around walls rather than across them. A source is never
            blocked.
        should_stop : callable () -> bool, optional
            Polled every few milliseconds; when it returns True the query raises.

        Returns
        -------
        ndarray of shape (V,), float64
            Metres along the surface; ``np.inf`` where not reached (another connected
            component, or beyond a bound). Exactly `initial_m` at the sources unless a
            source is reached sooner from another one.

        Raises
        ------
        InvalidInputError
            If `sources` is empty or out of range, or `initial_m` is negative, not
            finite, or of another length.
        PlanningTimeout
            If `should_stop` returned True.
        """
        n = self._mesh.n_vertices
        src = _vertex_indices(sources, n, "sources")
        if src.size == 0:
            raise InvalidInputError("a distance query needs at least one source vertex")
        if initial_m is None:
            init = np.zeros(src.size)
        else:
            init = np.array(initial_m, dtype=np.float64).reshape(-1)
            if init.shape != src.shape:
                raise InvalidInputError(
                    f"initial_m must have one value per source ({src.size}), got {init.shape}"
                )
            if not (np.isfinite(init).all() and (init >= 0).all()):
                raise InvalidInputError("initial_m must be finite and >= 0 metres")
        limit = np.inf if max_distance_m is None else float(max_distance_m)
        if not limit >= 0:
            raise InvalidInputError(f"max_distance_m must be >= 0, got {max_distance_m}")
        targets = (
            None if until_reached is None else _vertex_indices(until_reached, n, "until_reached")
        )
        if not (math.isfinite(beyond_m) and beyond_m >= 0):
            raise InvalidInputError(f"beyond_m must be >= 0 metres, got {beyond_m}")
        if front not in ("point", "plane"):
            raise InvalidInputError(f"front must be 'point' or 'plane', got {front!r}")
        cut = None
        if blocked is not None:
            cut = np.asarray(blocked, dtype=bool).reshape(-1)
            if cut.shape != (n,):
                raise InvalidInputError(
                    f"blocked must hold one flag per vertex ({n}), got {cut.shape}"
                )
            cut = cut.copy()
            cut[src] = False
            if targets is not None:  # a walled-in target would never stop the march
                targets = targets[~cut[targets]]
                targets = targets if targets.size else None
        return self._march(src, init, limit, targets, beyond_m, should_stop, front == "plane", cut)

    def distance_to_points_m(self, faces: Any, barycentric: Any, **query: Any) -> FloatArray:
        """Return the geodesic distance from surface points given inside faces.

        Parameters
        ----------
        faces : array_like of shape (S,), int
            Face index of each source point.
        barycentric : array_like of shape (S, 3), float
            Barycentric coordinates of each point in its face (rows sum to 1, >= 0).
        **query
            Keyword arguments of :meth:`distance_m` (bounds, `should_stop`).

        Returns
        -------
        ndarray of shape (V,), float64
            Metres; inside each source face the distance to its corners is the exact
            straight segment in the face plane.
        """
        mesh = self._mesh
        f = _vertex_indices(faces, len(mesh.faces), "faces")
        bary = np.array(barycentric, dtype=np.float64).reshape(-1, 3)
        if len(bary) != len(f):
            raise InvalidInputError("need one barycentric row per source face")
        if not (np.isfinite(bary).all() and (bary >= -1e-9).all()):
            raise InvalidInputError("barycentric coordinates must be finite and >= 0")
        bary = bary / bary.sum(axis=1, keepdims=True)
        corners = mesh.faces[f]  # (S, 3)
        point = np.einsum("sk,skd->sd", bary, mesh.vertices[corners])
        offset_m = np.linalg.norm(mesh.vertices[corners] - point[:, None, :], axis=2)
        return self.distance_m(corners.ravel(), initial_m=offset_m.ravel(), **query)

    def distance_to_polylines_m(
        self, polylines: Sequence[Any], *, seeds_per_sample: int = 4, **query: Any
    ) -> FloatArray:
        """Return the geodesic distance from polylines lying on the surface.

        The obstacle field of the planner: ridge or valley lines as the feature stage
        produces them (points on mesh edges). Each segment is sampled every quarter of
        ``rho_e``; the vertices nearest each sample start at their exact 3-D distance to
        the segment, so the field is right to a small fraction of an edge in the band
        where the repulsion acts, not only at vertices.

        Parameters
        ----------
        polylines : sequence of array_like of shape (P_i, 3), float
            Points on the surface in the mesh frame (x, y, z), metres, P_i >= 1. Long
            segments are treated as straight 3-D chords: keep consecutive points within
            about one face of each other.
        seeds_per_sample : int, default 4
            Nearest vertices (in plan) seeded around each sample; 4 covers the cell of
            a raster mesh and the face of a TIN.
        **query
            Keyword arguments of :meth:`distance_m` (bounds, `should_stop`).

        Returns
        -------
        ndarray of shape (V,), float64
            Metres from the nearest point of any polyline.

        Raises
        ------
        InvalidInputError
            If there is no point, or a point is not finite.
        """
        starts, ends, follows = _polyline_segments(polylines)
        step_m = 0.25 * self._mesh.mean_edge_length_m
        n_sub = np.maximum(np.ceil(np.linalg.norm(ends - starts, axis=1) / step_m), 1).astype(int)
        # samples j = 0 .. n_sub along each segment; where the next segment goes on from
        # its end, that end is the next one's first sample, taken once and measured to
        # both (lines from a raster have a point every cell: most segments get n_sub = 1,
        # and sampling shared ends twice doubled the nearest-vertex queries)
        ends_here = np.append(~follows[1:], True)
        count = n_sub + ends_here
        seg = np.repeat(np.arange(len(starts)), count)
        within = np.arange(len(seg)) - np.repeat(np.cumsum(count) - count, count)
        frac = within / np.repeat(n_sub, count)
        samples = starts[seg] + frac[:, None] * (ends[seg] - starts[seg])
        k = max(1, min(int(seeds_per_sample), self._mesh.n_vertices))
        _, nearest = self._plan_tree.query(samples[:, :2], k=k, workers=query_workers(len(samples)))
        nearest = np.asarray(nearest, dtype=np.int64).reshape(len(samples), k)
        vertex = nearest.ravel()
        pair_seg = np.repeat(seg, k)
        points = self._mesh.vertices[vertex]
        offset_m = _point_segment_distance(points, starts[pair_seg], ends[pair_seg])
        shared = np.repeat((within == 0) & follows[seg], k)
        before = pair_seg[shared] - 1
        offset_m[shared] = np.minimum(
            offset_m[shared], _point_segment_distance(points[shared], starts[before], ends[before])
        )
        query.setdefault("front", "plane")
        return self.distance_m(vertex, initial_m=offset_m, **query)

    @cached_property
    def _plan_tree(self) -> cKDTree:
        from scipy.spatial import cKDTree

        return cKDTree(self._mesh.vertices[:, :2])

    # -- the march ---------------------------------------------------------------------

    def _march(
        self,
        src: IndexArray,
        init: FloatArray,
        limit: float,
        targets: IndexArray | None,
        beyond_m: float,
        should_stop: Callable[[], bool],
        planar: bool,
        blocked: BoolArray | None = None,
    ) -> FloatArray:
        n = self._mesh.n_vertices
        tentative = np.full(n, np.inf)
        final = np.full(n, np.inf)  # only accepted vertices: the values updates read
        np.minimum.at(tentative, src, init)
        state = np.zeros(n, dtype=np.int8)  # 0 far, 1 band, 2 accepted
        if blocked is not None:
            state[blocked] = 2  # "accepted" at infinity: never updated, never read as finite
        band = np.unique(src)
        state[band] = 1
        slot = np.empty(n, dtype=np.int32 if n < 2**31 else np.int64)  # dedup scratch
        indptr, target_of, partner_of = self._indptr, self._target, self._partner
        geometry, delta = self._geometry, self._delta_m
        groups = 0
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            while band.size:
                groups += 1
                if groups % _CHECK_EVERY == 0 and should_stop():
                    raise PlanningTimeout("geodesic distance: stopped while marching")
                band_m = tentative[band]
                lowest = float(band_m.min())
                if lowest > limit:
                    break
                if targets is not None and (state[targets] == 2).all():
                    limit = min(limit, float(final[targets].max()) + beyond_m)
                    targets = None
                    if lowest > limit:
                        break
                chosen = band_m < lowest + delta
                group = band[chosen]
                band = band[~chosen]
                final[group] = tentative[group]
                state[group] = 2
                # Entries of the accepted vertices: contiguous runs in the sorted arrays.
                begin = indptr[group]
                count = indptr[group + 1] - begin
                ends = np.cumsum(count)
                entry = np.repeat(begin - ends + count, count) + np.arange(int(ends[-1]))
                target = target_of[entry]
                seen = state[target]
                open_ = np.flatnonzero(seen != 2)
                entry, target = entry[open_], target[open_]
                from_m = np.repeat(final[group], count)[open_]
                via_m = final[partner_of[entry]]  # inf unless the partner is accepted
                update_m = _face_update(geometry[entry], from_m, via_m, planar)
                np.minimum.at(tentative, target, update_m)
                fresh = target[seen[open_] == 0]
                if fresh.size:
                    # each new vertex once, without a sort: whichever of its repeats was
                    # written last keeps its slot (the band is a set; order changes nothing)
                    slot[fresh] = np.arange(fresh.size, dtype=slot.dtype)
                    fresh = fresh[slot[fresh] == np.arange(fresh.size, dtype=slot.dtype)]
                    state[fresh] = 1
                    band = np.concatenate([band, fresh])
        return final


def geodesic_distance_m(mesh: Mesh, sources: Any, **query: Any) -> FloatArray:
    """Return geodesic distances from `sources` once; keep a :class:`GeodesicSolver` to reuse.

    Parameters
    ----------
    mesh : Mesh
    sources : array_like of shape (S,), int
        Source vertex indices.
    **query
        Keyword arguments of :meth:`GeodesicSolver.distance_m`.

    Returns
    -------
    ndarray of shape (V,), float64
        Metres along the surface; ``np.inf`` where not reached.
    """
    return GeodesicSolver(mesh).distance_m(sources, **query)


# -- helpers -----------------------------------------------------------------------------


def _update_geometry(l_gq: FloatArray, l_gt: FloatArray, l_qt: FloatArray) -> NDArray[np.float32]:
    """Return (n, 5) float32 [l_gq, x_t, y_t, l_gt, l_qt]: target t in the frame g = 0, q on +x."""
    out = np.empty((len(l_gq), 5), dtype=np.float32)
    out[:, 0] = l_gq
    out[:, 3] = l_gt
    out[:, 4] = l_qt
    safe = np.where(l_gq > 0, l_gq, 1.0)
    x_t = np.where(l_gq > 0, (l_gt * l_gt - l_qt * l_qt + l_gq * l_gq) / (2.0 * safe), 0.0)
    out[:, 1] = x_t
    out[:, 2] = np.sqrt(np.maximum(l_gt * l_gt - x_t * x_t, 0.0))
    return out


def _face_update(
    geometry: NDArray[np.float32], from_m: FloatArray, via_m: FloatArray, planar: bool
) -> FloatArray:
    """Return the first-order eikonal update of each target from its face, metres.

    In the frame with the accepted corner g at the origin and the partner q at
    ``(l, 0)``, the target t lies at ``(x_t, y_t)``, ``y_t >= 0``; A is known at g and B
    at q (``B = inf`` until q is accepted: the NaNs that follow fail every comparison).

    - Point fronts (``planar=False``): A and B fix a virtual source s on the far side
      with ``|s| = A``, ``|s - q| = B``; the update is ``|t - s|``, exact on a plane for
      a point source.
    - Plane fronts (``planar=True``, Kimmel & Sethian 1998): the unit front normal n with
      ``n . q = B - A``; the update is ``A + n . t``, exact on a plane for a straight
      line source, and defined even when A and B are both small next to ``l`` (near a
      line source, where no virtual point source exists).

    Either is used only when the characteristic through t crosses the edge g-q inside
    the edge; otherwise the wave arrives along an edge: ``min(A + |gt|, B + |qt|)``.
    """
    l_gq, x_t, y_t, l_gt, l_qt = geometry.T
    along = np.minimum(from_m + l_gt, via_m + l_qt)
    if planar:
        n_x = (via_m - from_m) / l_gq
        n_y = np.sqrt(1.0 - n_x * n_x)  # NaN if |B - A| > l
        through = from_m + n_x * x_t + n_y * y_t
        foot = x_t * n_y - y_t * n_x  # foot abscissa of the characteristic, times n_y
        inside = (foot >= 0) & (foot <= l_gq * n_y) & (through < along)
    else:
        x_s = (from_m * from_m - via_m * via_m + l_gq * l_gq) / (2.0 * l_gq)
        depth = np.sqrt(from_m * from_m - x_s * x_s)  # NaN if no triangle A, B, l
        rise = y_t + depth
        crossing = x_s * rise + (x_t - x_s) * depth  # edge crossing abscissa, times rise
        through = np.hypot(x_t - x_s, rise)
        inside = (crossing >= 0) & (crossing <= l_gq * rise) & (through < along)
    return np.asarray(np.where(inside, through, along), dtype=np.float64)


def _vertex_indices(values: Any, n: int, name: str) -> IndexArray:
    array = np.asarray(values)
    empty_float = array.dtype.kind == "f" and array.size == 0  # np.asarray([]) is float
    if array.dtype.kind not in "iu" and not empty_float:
        raise InvalidInputError(f"{name} must be integer indices, got dtype {array.dtype}")
    index = array.astype(np.int64).reshape(-1)
    if index.size and not (index.min() >= 0 and index.max() < n):
        raise InvalidInputError(f"{name} must lie in [0, {n}), got {index.min()}..{index.max()}")
    return index


def _polyline_segments(polylines: Sequence[Any]) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Return the segments' starts and ends (S, 3), and (S,) whether each goes on from the last.

    A single point is one segment of length zero. All lines in one pass: a full tile
    has thousands of them.
    """
    arrays = [np.asarray(line, dtype=np.float64).reshape(-1, 3) for line in polylines]
    sizes = np.array([len(a) for a in arrays], dtype=np.int64)
    if not sizes.sum():
        raise InvalidInputError("need at least one polyline point")
    if (sizes == 0).any():
        raise InvalidInputError("a polyline needs at least one point")
    points = np.concatenate(arrays)
    if not np.isfinite(points).all():
        raise InvalidInputError("polyline points must be finite")
    # a single point is taken twice: one segment from it to itself
    twice = sizes == 1
    points = np.repeat(points, np.where(np.repeat(twice, sizes), 2, 1), axis=0)
    sizes = np.where(twice, 2, sizes)
    last = np.cumsum(sizes) - 1
    not_last = np.ones(len(points), dtype=bool)
    not_last[last] = False
    not_first = np.ones(len(points), dtype=bool)
    not_first[last[:-1] + 1] = False
    not_first[0] = False
    segments = sizes - 1
    follows = np.ones(int(segments.sum()), dtype=bool)
    follows[np.cumsum(segments) - segments] = False
    return points[not_last], points[not_first], follows


def _point_segment_distance(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Return |p - closest point of segment ab|, (n,) for (n, 3) arrays, metres."""
    ab = b - a
    length2 = np.einsum("ij,ij->i", ab, ab)
    t = np.einsum("ij,ij->i", p - a, ab) / np.where(length2 > 0, length2, 1.0)
    closest = a + np.clip(t, 0.0, 1.0)[:, None] * ab
    return np.asarray(np.linalg.norm(p - closest, axis=1), dtype=np.float64)
