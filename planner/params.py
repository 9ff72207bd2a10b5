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

    Every length here is in metres or in units of the feature scale ``sigma``, never in
    mesh edges, so a full grid, its simplified TIN and the same terrain at another
    resolution get the same lines.

    A line counts (is *salient*) when its strength, the integral of its curvature along
    it, reaches ``k_ref * L_min`` (``docs/algorithm.md`` section 3) with
    ``k_ref = min_height_m / sigma**2``, the crest curvature of a Gaussian ridge of that
    height and width, and ``L_min = min_length_scales * sigma``.

    Attributes
    ----------
    feature_scale_m : float or None
        ``sigma``: the Gaussian smoothing length (standard deviation) in metres at which
        the lines are found; terrain features narrower than about this are smoothed
        away. None: chosen from the terrain by automatic scale selection
        (:func:`planner.scale.select_feature_scale`), the width of its dominant ridges.
    min_height_m : float
        Height in metres of the smallest ridge (or depth of the smallest valley) that
        should count at the feature scale. Larger keeps fewer lines.
    min_length_scales : float
        ``L_min`` in units of ``sigma``: a line must be about this long at that
        curvature to count.
    border_scales : float
        Lines are dropped within this many ``sigma`` of the tile border or of a no-data
        hole, where the smoothing kernel sees the edge and the derivatives bend lines.
    rings : int
        Neighbourhood of the curvature fit in edges (1: one-ring, 2: two-ring) where a
        fit is used (TINs, raster borders).
    join_distance_edges : float
        Fragments whose ends are closer than this many edges of the analysis mesh are
        joined (a numerical repair of the mesh, not a terrain length) ...
    join_angle_deg : float
        ... when their end directions and the gap between them agree within this angle.
    presmoothed : bool
        The terrain given is already the analysis surface at ``feature_scale_m`` (e.g. a
        mesh built with that smoothing): find the lines on it as it is, at its own
        resolution. Needs ``feature_scale_m``.
    """

    feature_scale_m: float | None = None
    min_height_m: float = 5.0
    min_length_scales: float = 2.0
    border_scales: float = 2.0
    rings: int = 1
    join_distance_edges: float = 1.0
    join_angle_deg: float = 45.0
    presmoothed: bool = False

    def __post_init__(self) -> None:
        if self.presmoothed and self.feature_scale_m is None:
            raise InvalidInputError("presmoothed needs the feature_scale_m it was smoothed at")
        if not self.min_height_m >= 0:
            raise InvalidInputError(f"min_height_m must be >= 0 metres, got {self.min_height_m}")
        if self.feature_scale_m is not None and not self.feature_scale_m > 0:
            raise InvalidInputError(
                f"feature_scale_m must be > 0 metres, got {self.feature_scale_m}"
            )
        for name in ("min_length_scales", "border_scales", "join_distance_edges"):
            if not getattr(self, name) >= 0:
                raise InvalidInputError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.rings not in (1, 2, 3):
            raise InvalidInputError(f"rings must be 1, 2 or 3, got {self.rings}")
        if not 0 <= self.join_angle_deg <= 90:
            raise InvalidInputError(f"join_angle_deg must be in [0, 90], got {self.join_angle_deg}")

    def fingerprint(self) -> str:
        """Return a short stable hash of the values (part of cache keys)."""
        return _fingerprint(self)


KEEP_OFF_SCALES = 1.5
"""Default keep-off ``rho_o`` in feature scales: a Gaussian ridge of width ``sigma`` has
its crest line at 0 and the valley lines at its feet about ``2.4 sigma`` away, so
``1.5 sigma`` keeps a covert route off the upper flank without walling in the floor."""

TRANSITION_PER_KEEP_OFF = 2.5
"""``d / rho_o``: the paper's ratio (``d = 10 rho_e``, ``rho_o = 4 rho_e``)."""

STEP_PER_KEEP_OFF = 1.0 / 40.0
"""``omega / rho_o``: the paper's ratio (``omega = 0.1 rho_e``, ``rho_o = 4 rho_e``)."""

RELIEF_RADIUS_SCALES = 3.0
"""Radius of the reports' relative height (TPI) in feature scales."""


@dataclass(frozen=True)
class Lengths:
    """The planner's lengths on one tile, metres (from :meth:`SearchParams.lengths`).

    Attributes
    ----------
    scale_m : float
        The feature scale ``sigma`` the lines were found at.
    keep_off_m : float
        ``rho_o``: how far the avoided lines repel.
    transition_m : float
        ``d``: where the attractive well turns from parabolic to conic.
    step_m : float
        ``omega``: the descent's step.
    relief_radius_m : float
        Radius (Gaussian standard deviation) of the relative height, on raw heights.
    """

    scale_m: float
    keep_off_m: float
    transition_m: float
    step_m: float
    relief_radius_m: float

    def as_dict(self) -> dict[str, float]:
        """Return the lengths as a JSON-ready dict, rounded to centimetres."""
        return {k: round(float(v), 2) for k, v in self.__dict__.items()}


@dataclass(frozen=True, kw_only=True)
class SearchParams:
    """Potentials, descent and vehicle limits of a plan (``docs/algorithm.md`` 5-7).

    Every length is in metres. Left at None, each derives from the tile's feature scale
    ``sigma`` (:attr:`planner.types.FeatureLines.scale_m`), never from the mesh's edge
    length, so a full grid and its simplified TIN plan with the same lengths
    (:meth:`lengths`).

    Attributes
    ----------
    zeta : float
        Weight of the attractive potential (paper: 0.65 on real terrain, 0.8 on the
        gap example).
    eta : float or None
        Weight of the repulsive potential; None: ``1 - zeta`` (the paper's rule).
    keep_off_m : float or None
        ``rho_o``: how far the avoided lines repel, metres. The descent then keeps about
        ``0.6-1.0 rho_o`` from them. None: ``keep_off_scales * sigma``.
    keep_off_scales : float
        The default ``rho_o`` in feature scales.
    transition_m : float or None
        ``d``: where the attractive well turns from parabolic to conic, metres. None:
        2.5 ``rho_o`` (the paper's ratio).
    step_m : float or None
        ``omega``: the descent's step, metres. None: ``rho_o / 40`` (the paper's ratio).
    relief_radius_m : float or None
        Radius of the reports' relative height (TPI on the raw heights), metres. None:
        3 ``sigma``.
    clamp : float
        Smallest ``r = rho / rho_o`` the repulsion uses (solver distances at a line are 0).
    max_slope_deg : float
        Steepest ground the vehicle may drive along its path, degrees. The default
        suits a wheeled UGV (most stop climbing well before 30 degrees); use 90 for
        aircraft, which have no slope limit.
    feature_weight : float
        The global planner's penalty at an obstacle line: the cost per metre there is
        ``1 + feature_weight`` times the cost far from it, falling to 1 at ``rho_o``.
    pass_weight : float
        How much the height of an avoided line, relative to its surroundings, raises
        the penalty of crossing it: crossing where the ridge stands ``sigma``-scale
        relief ``H`` high costs ``1 + pass_weight * H / H_ref`` times the penalty, so a
        covert route crosses a ridge at its saddle (a surveil route leaves a ridge at
        its lowest gap). 0: every point of a line costs the same.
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
    keep_off_m: float | None = None
    keep_off_scales: float = KEEP_OFF_SCALES
    transition_m: float | None = None
    step_m: float | None = None
    relief_radius_m: float | None = None
    clamp: float = 1e-3
    max_slope_deg: float = 25.0
    feature_weight: float = 4.0
    pass_weight: float = 3.0
    preference: float = 0.5
    max_steps_factor: float = 8.0

    def __post_init__(self) -> None:
        if not 0 <= self.zeta <= 1:
            raise InvalidInputError(f"zeta must be in [0, 1], got {self.zeta}")
        if self.eta is not None and not 0 <= self.eta <= 1:
            raise InvalidInputError(f"eta must be in [0, 1], got {self.eta}")
        for name in ("keep_off_m", "transition_m", "step_m", "relief_radius_m"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise InvalidInputError(f"{name} must be > 0 metres, got {value}")
        for name in ("keep_off_scales", "max_steps_factor"):
            if not getattr(self, name) > 0:
                raise InvalidInputError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.clamp < 1:
            raise InvalidInputError(f"clamp must be in (0, 1), got {self.clamp}")
        if not 0 < self.max_slope_deg <= 90:
            raise InvalidInputError(f"max_slope_deg must be in (0, 90], got {self.max_slope_deg}")
        for name in ("feature_weight", "pass_weight", "preference"):
            if not getattr(self, name) >= 0:
                raise InvalidInputError(f"{name} must be >= 0, got {getattr(self, name)}")

    @property
    def repulsion(self) -> float:
        """``eta``, defaulting to ``1 - zeta``."""
        return 1.0 - self.zeta if self.eta is None else self.eta

    def lengths(self, scale_m: float) -> Lengths:
        """Return every length of a plan on a tile of feature scale `scale_m` (metres)."""
        keep_off = self.keep_off_m or self.keep_off_scales * scale_m
        return Lengths(
            scale_m=scale_m,
            keep_off_m=keep_off,
            transition_m=self.transition_m or TRANSITION_PER_KEEP_OFF * keep_off,
            step_m=self.step_m or STEP_PER_KEEP_OFF * keep_off,
            relief_radius_m=self.relief_radius_m or RELIEF_RADIUS_SCALES * scale_m,
        )

    def fingerprint(self) -> str:
        """Return a short stable hash of the values (part of cache keys)."""
        return _fingerprint(self)


@dataclass(frozen=True, kw_only=True)
class ExposureParams:
    """How exposure is measured and, with observers given, how much it costs.

    Every report grades a route by the exposure to a seeded set of random observers
    (:func:`planner.exposure.random_observers`): computed by line of sight on the raw
    heights, independently of the fields the planner optimised, so it is the figure
    that says whether a covert route hides. Observers given with a request are graded
    too, and the covert cost avoids their sight.

    Attributes
    ----------
    target_m : float
        Height of the vehicle above the ground, metres (what observers must see).
    curvature_coefficient : float
        GDAL's ``1 - k`` curvature and refraction coefficient (0: off; 0.85714 for
        visible light over long ranges).
    random_count : int
        Random observers of the grade (0: no exposure grade).
    random_seed : int
        Seed of their positions: the same endpoints get the same observers every run.
    random_eye_m : float
        Their eye height above the ground, metres (a person standing, a small mast).
    random_range_m : float
        How far they see a vehicle, metres (about the range at which an observer with
        the naked eye picks out a vehicle-sized target).
    random_spread : float
        They stand uniformly within ``random_spread x`` the straight distance of the
        straight line between the endpoints (on the tile's valid cells).
    weight : float
        Extra cost per metre of a covert route where every given observer sees it
        (in proportion to the share that does); 0: given observers are only graded.
        Larger than ``visibility_weight``: a known observer outweighs the odds of an
        unknown one.
    margin_cells : int
        The cost treats cells within this many cells of a seen cell as seen, so the
        straightened route keeps off the edge of a viewshed.
    visibility_weight : float
        Extra cost per metre of a covert route on ground that every observer standing
        nearby would see (in proportion to the tile's visibility index,
        :func:`planner.exposure.tile_visibility`; typical ground has an index near 0.1).
        It is what makes a covert route hide, not only keep low: on the ridge-and-valley
        demo the paper's terms alone send routes along open valley floors that the
        random observers of the grade see three times as much as the straight line
        (``tests/benchmarks/bench_exposure.py``). 0: ridges and valleys only, as in the
        paper.
    """

    target_m: float = 2.0
    curvature_coefficient: float = 0.0
    random_count: int = 32
    random_seed: int = 2006
    random_eye_m: float = 2.0
    random_range_m: float = 5_000.0
    random_spread: float = 0.5
    weight: float = 200.0
    margin_cells: int = 1
    visibility_weight: float = 120.0

    def __post_init__(self) -> None:
        for name in ("target_m", "random_eye_m"):
            if not 0 <= getattr(self, name) <= 10_000:
                raise InvalidInputError(f"{name} must be 0-10000 m, got {getattr(self, name)}")
        if not 0 <= self.curvature_coefficient <= 1:
            raise InvalidInputError(
                f"curvature_coefficient must be in [0, 1], got {self.curvature_coefficient}"
            )
        if not 0 <= self.random_count <= 1000:
            raise InvalidInputError(f"random_count must be 0-1000, got {self.random_count}")
        if not self.random_range_m > 0:
            raise InvalidInputError(f"random_range_m must be > 0, got {self.random_range_m}")
        if not 0 < self.random_spread <= 10:
            raise InvalidInputError(f"random_spread must be in (0, 10], got {self.random_spread}")
        if not 0 <= self.weight <= 10_000:
            raise InvalidInputError(f"weight must be 0-10000, got {self.weight}")
        if not 0 <= self.margin_cells <= 50:
            raise InvalidInputError(f"margin_cells must be 0-50, got {self.margin_cells}")

    def fingerprint(self) -> str:
        """Return a short stable hash of the values (part of cache keys)."""
        return _fingerprint(self)


AIRCRAFT_MAX_SLOPE_DEG = 90.0
"""An aircraft's slope limit: none (it flies over the ground, whatever its slope)."""


def vehicle_max_slope_deg(given: float | None, *, aircraft: bool) -> float:
    """Return a plan's ground slope limit, degrees: `given`, else the vehicle class's.

    Aircraft fly over any slope (:data:`AIRCRAFT_MAX_SLOPE_DEG`); ground vehicles get
    :class:`SearchParams`' default. The CLI, the API, standing missions and re-planning
    all decide it here.
    """
    if given is not None:
        return float(given)
    return AIRCRAFT_MAX_SLOPE_DEG if aircraft else SearchParams().max_slope_deg
