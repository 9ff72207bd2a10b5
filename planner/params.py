"""Frozen parameter sets of the planner stages, each default with its unit.

Each set has a :meth:`fingerprint` that goes into cache keys: two runs with equal
parameters produce identical results, so equal fingerprints may share cached arrays.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass

from planner.errors import InvalidInputError


def _fingerprint(params: object) -> str:
    items = sorted(asdict(params).items())  # type: ignore[call-overload]
    return hashlib.sha256(f"{type(params).__name__}{items!r}".encode()).hexdigest()[:16]


AUTO_SIMPLIFY_CELLS = 1_000_000
"""Rasters with more cells than this are planned on an error-bounded TIN by default."""

AUTO_SIMPLIFY_M = 5.0
"""The default TIN's vertical error bound, metres: within the DEMs' own accuracy (SRTM's
relative vertical error is several metres), and it makes a 1201 x 1201 tile plannable
in 15 s cold and 1 s warm (tests/benchmarks/bench_plan.py) instead of 74 s and 5 s."""


@dataclass(frozen=True, kw_only=True)
class MeshParams:
    """How a terrain becomes the analysis mesh.

    Attributes
    ----------
    smooth_m : float or None
        Gaussian smoothing length (standard deviation) in metres, applied to heights
        before meshing. It is the feature scale of everything downstream: terrain
        features narrower than about this are smoothed away. None: one grid cell (or,
        for a TIN, one mean edge length); 0: no smoothing.
    simplify_m : float or None
        For rasters: build an error-bounded TIN instead of the full grid, keeping every
        grid height within this vertical error in metres (greedy insertion, Garland &
        Heckbert 1995, via pydelatin). None: full grid, two triangles per cell.
    """

    smooth_m: float | None = None
    simplify_m: float | None = None

    def __post_init__(self) -> None:
        if self.smooth_m is not None and not self.smooth_m >= 0:
            raise InvalidInputError(f"smooth_m must be >= 0 metres, got {self.smooth_m}")
        if self.simplify_m is not None and not self.simplify_m > 0:
            raise InvalidInputError(f"simplify_m must be > 0 metres, got {self.simplify_m}")

    def fingerprint(self) -> str:
        """Return a short stable hash of the values (part of cache keys)."""
        return _fingerprint(self)

    @classmethod
    def for_cells(cls, cells: int, *, smooth_m: float | None = None) -> MeshParams:
        """Return the default parameters for a raster of `cells` cells (a TIN when large)."""
        simplify = AUTO_SIMPLIFY_M if cells > AUTO_SIMPLIFY_CELLS else None
        return cls(smooth_m=smooth_m, simplify_m=simplify)


@dataclass(frozen=True, kw_only=True)
class FeatureParams:
    """How ridge and valley lines are found and which of them count.

    A line counts (is *salient*) when its strength, the integral of its curvature along
    it, reaches ``k_ref * L_min`` (``spec/algorithm.md`` section 3) with
    ``k_ref = min_height_m / feature_scale_m**2``, the crest curvature of a Gaussian
    ridge of that height and width, and ``L_min = min_length_edges`` mean edge lengths.
    So the user states the smallest terrain feature that matters in metres, and the
    same value means the same on every tile and mesh resolution.

    Attributes
    ----------
    min_height_m : float
        Height in metres of the smallest ridge (or depth of the smallest valley) that
        should count, at the feature scale: a crest ``min_height_m`` above flanks one
        ``feature_scale_m`` away, followed for ``L_min``. Larger keeps fewer lines.
    feature_scale_m : float or None
        Width (Gaussian standard deviation) in metres of that smallest feature: pass the
        smoothing length of :class:`MeshParams` (``smooth_m``) when it was set. None:
        the mesh's mean edge length ``rho_e``, which matches MeshParams' default
        smoothing of one cell.
    min_length_edges : float
        ``L_min`` as a multiple of the mean edge length ``rho_e`` (spec: about 5).
    rings : int
        Neighbourhood of the curvature fit in edges (1: one-ring, 2: two-ring).
    join_distance_edges : float
        Fragments whose ends are closer than this many mean edge lengths are joined...
    join_angle_deg : float
        ... when their end directions and the gap between them agree within this angle.
    """

    min_height_m: float = 5.0
    feature_scale_m: float | None = None
    min_length_edges: float = 5.0
    rings: int = 1
    join_distance_edges: float = 1.0
    join_angle_deg: float = 45.0

    def __post_init__(self) -> None:
        if not self.min_height_m >= 0:
            raise InvalidInputError(f"min_height_m must be >= 0 metres, got {self.min_height_m}")
        if self.feature_scale_m is not None and not self.feature_scale_m > 0:
            raise InvalidInputError(
                f"feature_scale_m must be > 0 metres, got {self.feature_scale_m}"
            )
        if not self.min_length_edges >= 0:
            raise InvalidInputError(f"min_length_edges must be >= 0, got {self.min_length_edges}")
        if self.rings not in (1, 2, 3):
            raise InvalidInputError(f"rings must be 1, 2 or 3, got {self.rings}")
        if not self.join_distance_edges >= 0:
            raise InvalidInputError(
                f"join_distance_edges must be >= 0, got {self.join_distance_edges}"
            )
        if not 0 <= self.join_angle_deg <= 90:
            raise InvalidInputError(f"join_angle_deg must be in [0, 90], got {self.join_angle_deg}")

    def fingerprint(self) -> str:
        """Return a short stable hash of the values (part of cache keys)."""
        return _fingerprint(self)


@dataclass(frozen=True, kw_only=True)
class SearchParams:
    """Potentials, descent and vehicle limits of a plan (``spec/algorithm.md`` 5-7).

    Lengths of the paper's method are multiples of the mesh's mean edge length
    ``rho_e``, so the same values mean the same on every mesh (paper defaults).

    Attributes
    ----------
    zeta : float
        Weight of the attractive potential (paper: 0.65 on real terrain, 0.8 on the
        gap example).
    eta : float or None
        Weight of the repulsive potential; None: ``1 - zeta`` (the paper's rule).
    transition_rho_e : float
        ``d``: where the attractive well turns from parabolic to conic, in ``rho_e``.
    influence_rho_e : float
        ``rho_o``: how far the obstacle lines repel, in ``rho_e``. The path then keeps
        about ``0.6-1.0 rho_o`` from them (:meth:`keep_off_m` gives metres).
    step_rho_e : float
        ``omega``: the descent's step length, in ``rho_e``.
    clamp : float
        Smallest ``r = rho / rho_o`` the repulsion uses (solver distances at a line are 0).
    max_slope_deg : float
        Steepest ground the vehicle may drive along its path, degrees. The default
        suits a wheeled UGV (most stop climbing well before 30 degrees); use 90 for
        aircraft, which have no slope limit.
    feature_weight : float
        The global planner's penalty at an obstacle line: the cost per metre there is
        ``1 + feature_weight`` times the cost far from it, falling to 1 at ``rho_o``.
    preference : float
        The global planner's pull towards the lines the tactic seeks: at ``rho_o`` or
        more from them a metre costs ``1 + preference`` times more (0: only repulsion,
        as in the paper).
    max_steps_factor : float
        The descent gives up after this many times the steps a straight walk would
        need (a trap that neither oscillates nor stalls still ends).
    """

    zeta: float = 0.65
    eta: float | None = None
    transition_rho_e: float = 10.0
    influence_rho_e: float = 4.0
    step_rho_e: float = 0.1
    clamp: float = 1e-3
    max_slope_deg: float = 25.0
    feature_weight: float = 4.0
    preference: float = 0.5
    max_steps_factor: float = 8.0

    def __post_init__(self) -> None:
        if not 0 <= self.zeta <= 1:
            raise InvalidInputError(f"zeta must be in [0, 1], got {self.zeta}")
        if self.eta is not None and not 0 <= self.eta <= 1:
            raise InvalidInputError(f"eta must be in [0, 1], got {self.eta}")
        for name in ("transition_rho_e", "influence_rho_e", "step_rho_e", "max_steps_factor"):
            if not getattr(self, name) > 0:
                raise InvalidInputError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.clamp < 1:
            raise InvalidInputError(f"clamp must be in (0, 1), got {self.clamp}")
        if not 0 < self.max_slope_deg <= 90:
            raise InvalidInputError(f"max_slope_deg must be in (0, 90], got {self.max_slope_deg}")
        if not self.feature_weight >= 0:
            raise InvalidInputError(f"feature_weight must be >= 0, got {self.feature_weight}")
        if not self.preference >= 0:
            raise InvalidInputError(f"preference must be >= 0, got {self.preference}")

    @property
    def repulsion(self) -> float:
        """``eta``, defaulting to ``1 - zeta``."""
        return 1.0 - self.zeta if self.eta is None else self.eta

    def keep_off_m(self, rho_e_m: float) -> float:
        """Return ``rho_o`` in metres on a mesh of mean edge length `rho_e_m`."""
        return self.influence_rho_e * rho_e_m

    def fingerprint(self) -> str:
        """Return a short stable hash of the values (part of cache keys)."""
        return _fingerprint(self)
