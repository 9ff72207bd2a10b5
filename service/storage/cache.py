"""Stage caching around the endpoint-independent planner stages (mesh, features, fields).

A plan's expensive work, meshing, curvature and ridge/valley extraction and the two
geodesic distance fields, depends only on the tile and a few parameters, never on the
endpoints. Each product is stored in SQLite under

    cache_key(stage, tile id, parameter fingerprints, planner.ALGORITHM_VERSION)

(sha256 hex; the tile id already hashes the file bytes and how they are read), so a
second plan on a tile with new endpoints starts at the path search. An entry is served
only if its checksum matches its payload, it decodes through the dataclass constructors
(shape and index checks) and it fits the stages before it (same vertex count, indices in
range); anything else is logged, deleted and recomputed, never served.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

import numpy as np

from planner import ALGORITHM_VERSION, Mesh, Terrain, build_mesh
from planner.exposure import VisibilityField, tile_visibility
from planner.features import extract_features
from planner.geodesic import GeodesicSolver
from planner.locate import SurfaceLocator
from planner.params import FeatureParams, MeshParams
from planner.pipeline import TerrainModel, check_stop, never, obstacle_fields
from planner.pipeline_types import ObstacleFields
from planner.types import FeatureLines
from planner.visibility import Observer, SightGrid, SightOptions, Viewshed
from service.storage.codec import CODEC_VERSION, CodecError, decode, encode
from service.storage.store import CacheRow, CacheStore

log = logging.getLogger(__name__)

T = TypeVar("T")
Stage = Literal["mesh", "features", "fields", "sight", "visibility", "viewshed"]
Outcome = Literal["hit", "miss", "recomputed"]
"""``miss``: no entry; ``recomputed``: an entry existed but was corrupt or stale."""

StageProgress = Callable[[str, str, float], None]
"""``progress(stage, state, fraction)`` with state ``"running"``, ``"cached"`` or ``"done"``."""


def cache_key(
    stage: str,
    terrain_hash: str,
    params_fingerprint: str,
    algorithm_version: str = ALGORITHM_VERSION,
) -> str:
    """Return the sha256 hex key of one stage product.

    Parameters
    ----------
    stage : str
        ``"mesh"``, ``"features"`` or ``"fields"``.
    terrain_hash : str
        The tile id: a hash of the file bytes and of the options they are read with.
    params_fingerprint : str
        Fingerprints of every parameter set the product depends on, joined.
    algorithm_version : str
        :data:`planner.ALGORITHM_VERSION`; bumping it makes every old entry miss.
    """
    text = json.dumps([stage, terrain_hash, params_fingerprint, algorithm_version, CODEC_VERSION])
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class StageKeys:
    """The cache keys of the tile stages for one tile and parameter choice.

    ``sight`` (the raw heights for line of sight) depends on the tile alone;
    ``visibility`` (the visibility index at the mesh's vertices) on the tile and mesh.
    """

    mesh: str
    features: str
    fields: str
    sight: str
    visibility: str

    def model(self) -> list[str]:
        """Return the keys of every stage a :class:`TerrainModel` is built from."""
        return [self.mesh, self.features, self.fields, self.sight, self.visibility]

    @classmethod
    def of(cls, tile_id: str, mesh_params: MeshParams, feature_params: FeatureParams) -> StageKeys:
        """Keys for `tile_id`: each stage depends on its own parameters and those before it."""
        mesh_fp = mesh_params.fingerprint()
        feature_fp = f"{mesh_fp}+{feature_params.fingerprint()}"
        return cls(
            mesh=cache_key("mesh", tile_id, mesh_fp),
            features=cache_key("features", tile_id, feature_fp),
            fields=cache_key("fields", tile_id, feature_fp),
            sight=cache_key("sight", tile_id, ""),
            visibility=cache_key("visibility", tile_id, mesh_fp),
        )


def viewshed_key(tile_id: str, observer: Observer, options: SightOptions) -> str:
    """Return the cache key of one observer's viewshed on a tile."""
    fingerprint = json.dumps(
        [
            observer.xy_m,
            observer.eye_m,
            observer.range_m,
            options.target_m,
            options.curvature_coefficient,
        ]
    )
    return cache_key("viewshed", tile_id, fingerprint)


@dataclass
class StageCache:
    """Typed get/put of stage products in a store, with integrity checks."""

    store: CacheStore
    events: list[tuple[str, str]] = field(default_factory=list)
    """``(stage, "hit" | "miss" | "corrupt" | "stale")`` in order, for reports and tests."""

    def get(
        self,
        stage: Stage,
        key: str,
        expected: type[T],
        validate: Callable[[Any], None] | None = None,
    ) -> tuple[T | None, bool]:
        """Return ``(product or None, whether a bad entry was found and dropped)``."""
        row = self.store.cache_get(key)
        if row is None:
            self.events.append((stage, "miss"))
            return None, False
        problem, kind = None, "corrupt"
        if row.algorithm_version != ALGORITHM_VERSION or row.codec_version != CODEC_VERSION:
            problem, kind = f"written by algorithm {row.algorithm_version!r}", "stale"
        elif hashlib.sha256(row.payload).hexdigest() != row.checksum:
            problem = "checksum mismatch"
        else:
            try:
                value = decode(row.payload, expected)
                if validate is not None:
                    validate(value)
            except (CodecError, ValueError) as exc:
                problem = str(exc)
            else:
                self.events.append((stage, "hit"))
                return value, False
        log.warning("dropping %s cache entry %s (%s): %s", stage, key[:12], kind, problem)
        self.events.append((stage, kind))
        self.store.cache_delete(key)
        return None, True

    def put(self, stage: Stage, key: str, tile_id: str, value: object) -> None:
        """Store a stage product under `key`."""
        payload = encode(value)
        self.store.cache_put(
            CacheRow(
                key=key,
                stage=stage,
                tile_id=tile_id,
                algorithm_version=ALGORITHM_VERSION,
                codec_version=CODEC_VERSION,
                checksum=hashlib.sha256(payload).hexdigest(),
                size_bytes=len(payload),
                payload=payload,
            )
        )

    def get_or_compute(
        self,
        stage: Stage,
        key: str,
        tile_id: str,
        expected: type[T],
        compute: Callable[[], T],
        validate: Callable[[T], None] | None = None,
    ) -> tuple[T, Outcome]:
        """Return the cached product, or compute, store and return it."""
        value, dropped = self.get(stage, key, expected, validate)
        if value is not None:
            return value, "hit"
        value = compute()
        self.put(stage, key, tile_id, value)
        return value, "recomputed" if dropped else "miss"


# -- consistency checks between stages ---------------------------------------------------


def _check_mesh(mesh: Mesh) -> None:
    if mesh.vertex_cell is not None and mesh.grid_shape is not None:
        h, w = mesh.grid_shape
        if mesh.vertex_cell.min(initial=0) < 0 or mesh.vertex_cell.max(initial=0) >= h * w:
            raise ValueError("vertex_cell outside grid_shape")


def _features_fit(mesh: Mesh) -> Callable[[FeatureLines], None]:
    lo, hi = mesh.vertices[:, :2].min(axis=0), mesh.vertices[:, :2].max(axis=0)

    def check(features: FeatureLines) -> None:
        if not np.isfinite(features.points_m).all():
            raise ValueError("feature points are not finite")
        # the lines are found on the terrain, not on this mesh: they must lie over it
        xy = features.points_m[:, :2]
        if len(xy) and ((xy < lo - 1.0).any() or (xy > hi + 1.0).any()):
            raise ValueError("feature lines lie outside the mesh")

    return check


def _fields_fit(mesh: Mesh) -> Callable[[ObstacleFields], None]:
    def check(fields: ObstacleFields) -> None:
        names = ("ridge_distance_m", "valley_distance_m", "height_above_m", "depth_below_m")
        opened = tuple(
            n for n in ("ridge_open_m", "valley_open_m") if getattr(fields, n) is not None
        )
        for name in names + opened:
            values = getattr(fields, name)
            if len(values) != mesh.n_vertices:
                raise ValueError(f"{name} has {len(values)} values for {mesh.n_vertices} vertices")
            if np.isnan(values).any() or (values < 0).any():
                raise ValueError(f"{name} holds NaN or negative distances")

    return check


def _no_progress(stage: str, state: str, fraction: float) -> None:
    """Ignore progress reports."""


class _TileStages:
    """The cached stages of one tile: decoded at most once, each stage reported."""

    def __init__(
        self,
        cache: StageCache,
        tile_id: str,
        load_terrain: Callable[[], Terrain | Mesh],
        progress: StageProgress | None,
    ) -> None:
        self.cache, self.tile_id, self._load = cache, tile_id, load_terrain
        self.report = progress or _no_progress
        self._decoded: list[Terrain | Mesh] = []

    def terrain(self) -> Terrain | Mesh:
        """Decode the tile once, and only if a stage needs it."""
        if not self._decoded:
            self._decoded.append(self._load())
        return self._decoded[0]

    def stage(
        self,
        name: Stage,
        key: str,
        expected: type[T],
        compute: Callable[[], T],
        validate: Callable[[T], None] | None,
    ) -> T:
        """One stage: from the cache, or computed and stored; reported either way."""
        self.report(name, "running", 0.0)
        value, outcome = self.cache.get_or_compute(
            name, key, self.tile_id, expected, compute, validate
        )
        self.report(name, "cached" if outcome == "hit" else "done", 1.0)
        return value

    def lines(
        self,
        keys: StageKeys,
        mesh_params: MeshParams,
        feature_params: FeatureParams,
        should_stop: Callable[[], bool],
    ) -> tuple[Mesh, FeatureLines]:
        """Return the mesh and the ridge/valley lines (the first two stages of a model)."""

        def compute_mesh() -> Mesh:
            check_stop(should_stop, "mesh")
            return build_mesh(self.terrain(), mesh_params)

        mesh = self.stage("mesh", keys.mesh, Mesh, compute_mesh, _check_mesh)

        def compute_features() -> FeatureLines:
            check_stop(should_stop, "features")
            return extract_features(
                self.terrain(),
                feature_params,
                progress=lambda _s, f: self.report("features", "running", f),
            )

        features = self.stage(
            "features", keys.features, FeatureLines, compute_features, _features_fit(mesh)
        )
        return mesh, features


def prepare_lines_cached(
    cache: StageCache,
    *,
    tile_id: str,
    load_terrain: Callable[[], Terrain | Mesh],
    mesh_params: MeshParams,
    feature_params: FeatureParams,
    progress: StageProgress | None = None,
    should_stop: Callable[[], bool] = never,
) -> tuple[Mesh, FeatureLines]:
    """Return the tile's mesh and ridge/valley lines from the cache, computing what is missing.

    The first two stages of :func:`prepare_model_cached`, for a request that needs only
    the lines (``GET /v1/tiles/{id}/features``); the same keys, so each fills the other's
    cache.
    """
    keys = StageKeys.of(tile_id, mesh_params, feature_params)
    stages = _TileStages(cache, tile_id, load_terrain, progress)
    return stages.lines(keys, mesh_params, feature_params, should_stop)


def prepare_model_cached(
    cache: StageCache,
    *,
    tile_id: str,
    load_terrain: Callable[[], Terrain | Mesh],
    mesh_params: MeshParams,
    feature_params: FeatureParams,
    progress: StageProgress | None = None,
    should_stop: Callable[[], bool] = never,
) -> TerrainModel:
    """Build the tile's :class:`TerrainModel` from the cache, computing only what is missing.

    The terrain file is decoded only when the mesh itself is not cached. Each stage is
    reported through `progress` as ``running`` then ``cached`` or ``done``.
    """
    keys = StageKeys.of(tile_id, mesh_params, feature_params)
    stages = _TileStages(cache, tile_id, load_terrain, progress)
    mesh, features = stages.lines(keys, mesh_params, feature_params, should_stop)
    built: dict[str, Any] = {}  # what computing the fields built, kept for the plan

    def compute_fields() -> ObstacleFields:
        check_stop(should_stop, "distance fields")
        built["solver"], built["locator"] = GeodesicSolver(mesh), SurfaceLocator(mesh)
        return obstacle_fields(mesh, features, **built, should_stop=should_stop)

    fields = stages.stage("fields", keys.fields, ObstacleFields, compute_fields, _fields_fit(mesh))

    def compute_sight() -> SightGrid:
        check_stop(should_stop, "sight grid")
        source = stages.terrain()
        if isinstance(source, Terrain):
            return SightGrid.from_terrain(source)
        return SightGrid.from_mesh(mesh)

    sight = stages.stage("sight", keys.sight, SightGrid, compute_sight, _sight_fits(mesh))

    def compute_visibility() -> VisibilityField:
        check_stop(should_stop, "visibility index")
        return VisibilityField(tile_visibility(sight, mesh))

    visibility = stages.stage(
        "visibility", keys.visibility, VisibilityField, compute_visibility, _visibility_fits(mesh)
    )
    return TerrainModel(
        mesh=mesh,
        features=features,
        fields=fields,
        sight=sight,
        visibility_index=visibility,
        # the solver and point location the fields were computed with, not built twice
        prebuilt_solver=built.get("solver"),
        prebuilt_locator=built.get("locator"),
    )


def load_viewsheds(
    cache: StageCache,
    model: TerrainModel,
    tile_id: str,
    observers: tuple[Observer, ...],
    options: SightOptions,
    *,
    should_stop: Callable[[], bool] = never,
) -> None:
    """Give `model` the viewsheds of `observers`, from the cache or computed and stored."""
    shape = model.sight_grid.shape

    def fits(value: Viewshed) -> None:
        if value.seen.shape != shape:
            raise ValueError(f"viewshed of shape {value.seen.shape} for a {shape} grid")

    for observer in observers:
        check_stop(should_stop, "viewsheds")

        def compute(observer: Observer = observer) -> Viewshed:
            return Viewshed(observer, options, model.viewshed(observer, options))

        key = viewshed_key(tile_id, observer, options)
        value, _ = cache.get_or_compute("viewshed", key, tile_id, Viewshed, compute, fits)
        model.remember_viewshed(observer, options, value.seen)


def _sight_fits(mesh: Mesh) -> Callable[[SightGrid], None]:
    lo, hi = mesh.vertices[:, :2].min(axis=0), mesh.vertices[:, :2].max(axis=0)

    def check(sight: SightGrid) -> None:
        h, w = sight.shape
        corners = sight.local_of(
            np.array([[0.0, 0.0], [0.0, w - 1.0], [h - 1.0, 0.0], [h - 1.0, w - 1.0]])
        )
        slack = 2.0 * max(sight.cell_m)
        if (corners.min(axis=0) > lo + slack).any() or (corners.max(axis=0) < hi - slack).any():
            raise ValueError("the sight grid does not cover the mesh")

    return check


def _visibility_fits(mesh: Mesh) -> Callable[[VisibilityField], None]:
    def check(value: VisibilityField) -> None:
        index = value.index
        if len(index) != mesh.n_vertices:
            raise ValueError(f"{len(index)} visibility values for {mesh.n_vertices} vertices")
        if not np.isfinite(index).all() or (index < 0).any() or (index > 1).any():
            raise ValueError("visibility index outside 0-1")

    return check
