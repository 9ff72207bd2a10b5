"""Worker-process entry points: plan, feature-line and preview jobs, run in a pool process.

:func:`run_plan` (module-level so it pickles) opens its own
:class:`~service.storage.store.Store` on the same file (WAL), records its pid, builds
``should_stop`` from the plan's deadline, applies the per-plan memory limit
(``RLIMIT_AS``), runs the cached stages and ``plan_path``, builds the mission, and writes
the result or the planner's error code itself, under its lease. A plan that overruns its
time is stopped cooperatively (``PlanningTimeout``); the runner
(:mod:`service.work.runner`) kills it if it does not stop within ``hard_kill_grace_s``.

A worker keeps a few terrain models (``worker_models``) between jobs, so the next plan on
the same tile skips the mesh, the features and the fields.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import gc
import json
import logging
import os
import resource
import signal
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mavlink import MissionError
from planner import InvalidInputError, PlannerError, PlanningTimeout
from planner.export import plan_geojson_text, plan_report
from planner.exposure import sight_options
from planner.features import features_geojson
from planner.pipeline import TerrainModel, plan_path
from planner.pipeline_types import Method, PlanRequest
from planner.tactics import tactic_spec
from service import schemas
from service.config import Settings
from service.route_missions import vehicle_products
from service.storage.cache import (
    StageCache,
    StageKeys,
    load_viewsheds,
    prepare_lines_cached,
    prepare_model_cached,
    viewshed_key,
)
from service.storage.codec import item_to_dict, mission_to_dict
from service.storage.store import PlanRecord, PlanResult, PlanStore, Store, TileRecord
from service.work.tiles import TileGoneError, decode_tile

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class WorkerLimits:
    """Where a worker finds the store and the limits of one attempt (picklable).

    Every job a worker runs (plans, feature lines, previews) carries these; build them
    with :meth:`of` so that all jobs follow the same settings.
    """

    database_path: str
    busy_timeout_s: float
    timeout_s: float
    memory_limit_bytes: int
    max_dem_cells: int
    worker_models: int

    @staticmethod
    def of(settings: Settings) -> dict[str, Any]:
        """Return the limits of `settings` as keyword arguments for a job spec."""
        return {
            "database_path": str(settings.database_path),
            "busy_timeout_s": settings.busy_timeout_s,
            "timeout_s": settings.plan_timeout_s,
            "memory_limit_bytes": settings.plan_memory_mb * 2**20,
            "max_dem_cells": settings.max_dem_cells,
            "worker_models": settings.worker_models,
        }


@dataclass(frozen=True, kw_only=True)
class JobSpec(WorkerLimits):
    """Everything a worker needs for one attempt of one plan (picklable, no connections)."""

    plan_id: str
    lease: str


@dataclass(frozen=True, kw_only=True)
class WarmSpec(WorkerLimits):
    """Load the model plan `plan_id` ran on into an idle worker (:func:`run_warm`)."""

    plan_id: str


@dataclass(frozen=True, kw_only=True)
class FeatureSpec(WorkerLimits):
    """A ridge/valley GeoJSON request for :func:`run_features`."""

    tile_id: str
    mesh: dict[str, Any]
    features: dict[str, Any]


class LeaseLost(Exception):
    """The attempt's lease was taken away (the plan was re-queued): stop quietly."""


_STORES: dict[str, Store] = {}
_MODELS: OrderedDict[str, TerrainModel] = OrderedDict()
_MODELS_LOCK = threading.Lock()  # a Dask worker runs attempts in several threads at once


def _worker_init(api_pid: int) -> None:
    """Run once in each worker process."""
    # Ctrl-C in a terminal reaches the whole process group: let the API process decide.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_exit_with, args=(api_pid,), daemon=True).start()


def process_alive(pid: int) -> bool:
    """Return True if process `pid` exists and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as fp:
            return fp.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True  # no /proc: trust kill(0)


def _exit_with(api_pid: int) -> None:
    """End this worker soon after the API process is gone (e.g. killed with -9).

    A pool worker waits for its next task on a pipe it holds both ends of, so it would
    never notice its parent's death. Its plan stays ``running`` in the database, and the
    next service start queues it again.
    """
    while process_alive(api_pid):
        time.sleep(0.5)
    os._exit(3)


def _store(path: str, busy_timeout_s: float) -> Store:
    store = _STORES.get(path)
    if store is None:
        store = _STORES[path] = Store(Path(path), busy_timeout_s=busy_timeout_s)
    return store


ADDRESS_SPACE_FACTOR = 4
"""A watched plan's address space is capped at this many times its resident limit: a
backstop against an allocation too fast for the watchdog, well above what thread pools
and allocators reserve without touching."""


def resident_bytes(pid: int) -> int | None:
    """Return the resident memory of process `pid` in bytes (None: no ``/proc`` here)."""
    try:
        with open(f"/proc/{pid}/statm", "rb") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


RESIDENT_WATCH = resident_bytes(os.getpid()) is not None
"""True where the runner can watch a worker's resident memory (Linux ``/proc``)."""


@contextlib.contextmanager
def memory_limit(limit_bytes: int) -> Any:
    """Limit this process's address space to `limit_bytes` for the block (soft RLIMIT_AS)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    wanted = limit_bytes if hard == resource.RLIM_INFINITY else min(limit_bytes, hard)
    resource.setrlimit(resource.RLIMIT_AS, (wanted, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


class ProgressTracker:
    """Per-stage progress of one attempt, written to the plan row at most every 0.25 s.

    Stage changes are always written. A write that finds the lease gone sets ``lost``,
    which makes ``should_stop`` true, so the planner stops at its next check.
    """

    def __init__(
        self, store: PlanStore, plan_id: str, lease: str, *, interval_s: float = 0.25
    ) -> None:
        self.store, self.plan_id, self.lease = store, plan_id, lease
        self.interval_s = interval_s
        self.doc: dict[str, Any] = {"stage": None, "fraction": 0.0, "stages": {}}
        self.lost = False
        self._started: dict[str, float] = {}
        self._last_write = 0.0

    def __call__(
        self, stage: str, state: str, fraction: float = 0.0, detail: str | None = None
    ) -> None:
        """Report `stage` in `state` (running, done, cached, failed), `fraction` done."""
        now = time.monotonic()
        entry = self.doc["stages"].setdefault(stage, {"state": "pending"})
        changed = entry["state"] != state
        if state == "running" and changed:
            self._started[stage] = now
        entry.update(state=state, fraction=round(min(max(fraction, 0.0), 1.0), 3), detail=detail)
        if state in ("done", "cached", "failed"):
            entry["fraction"] = 1.0 if state != "failed" else entry["fraction"]
            entry["seconds"] = round(now - self._started.get(stage, now), 3)
        self.doc["stage"], self.doc["fraction"] = stage, entry["fraction"]
        if changed or now - self._last_write >= self.interval_s:
            self.flush()

    def flush(self) -> None:
        """Write the progress document now."""
        self._last_write = time.monotonic()
        if not self.store.update_progress(self.plan_id, self.lease, self.doc):
            self.lost = True

    def fail_running(self) -> None:
        """Mark whatever stage was running as failed (for the stored progress)."""
        for entry in self.doc["stages"].values():
            if entry["state"] == "running":
                entry["state"] = "failed"


def _address_space_limit(resident_limit_bytes: int) -> int:
    """Return the address-space limit of a job whose resident memory may reach the given one.

    Where the runner watches a worker's resident memory (and kills it past the limit),
    the address space gets only a far backstop: thread pools and allocators reserve much
    more than they touch. Elsewhere the address space is the only limit there is.
    """
    return resident_limit_bytes * (ADDRESS_SPACE_FACTOR if RESIDENT_WATCH else 1)


def _drop_models() -> None:
    """Forget every model this worker holds (after a ``MemoryError``), and collect now."""
    with _MODELS_LOCK:
        _MODELS.clear()
    gc.collect()


def _stage_keys(tile: TileRecord, create: schemas.PlanCreate) -> StageKeys:
    """Return the stage-cache keys of the model that `create` plans on, on `tile`."""
    return StageKeys.of(
        tile.id, schemas.mesh_params(create.mesh, tile), schemas.feature_params(create.features)
    )


def _model(
    store: PlanStore,
    tile: TileRecord,
    create: schemas.PlanCreate,
    *,
    max_cells: int,
    keep: int,
    progress: Callable[[str, str, float], None],
    should_stop: Callable[[], bool],
) -> TerrainModel:
    """Return the tile's prepared model: from this worker's memory, else from the stage cache."""
    mesh_params = schemas.mesh_params(create.mesh, tile)
    feature_params = schemas.feature_params(create.features)
    key = StageKeys.of(tile.id, mesh_params, feature_params).fields
    with _MODELS_LOCK:
        model = _MODELS.get(key)
        if model is not None:
            _MODELS.move_to_end(key)
    if model is not None:
        for stage in ("mesh", "features", "fields", "sight", "visibility"):
            progress(stage, "cached", 1.0)
        return model
    model = prepare_model_cached(
        StageCache(store),
        tile_id=tile.id,
        load_terrain=functools.partial(decode_tile, store, tile, max_cells=max_cells),
        mesh_params=mesh_params,
        feature_params=feature_params,
        progress=progress,
        should_stop=should_stop,
    )
    if keep > 0:
        with _MODELS_LOCK:
            _MODELS[key] = model
            while len(_MODELS) > keep:
                _MODELS.popitem(last=False)
    return model


def run_plan(job: JobSpec) -> str:
    """Run one attempt of one plan in a worker process; return the status it ended in.

    Every outcome is written to the database here, under the attempt's lease: ``done``
    with the result, or ``failed`` with the planner's error code (``timeout`` for the
    time limit, ``memory_limit`` for the memory limit, ``internal`` for bugs). Returns
    ``"lost"`` when the lease was taken away meanwhile.
    """
    job = dataclasses.replace(job, memory_limit_bytes=_address_space_limit(job.memory_limit_bytes))
    return attempt(_store(job.database_path, job.busy_timeout_s), job, limit_memory=True)


def _quiet(stage: str, state: str, fraction: float) -> None:
    """Report no progress (a warm-up belongs to no plan)."""


def run_warm(spec: WarmSpec) -> bool:
    """Load the tile model of plan ``spec.plan_id`` into this worker, ready to plan on.

    The runner sends this to an idle worker once another has planned on the tile, so the
    next plan there starts from memory rather than the stage cache, and finds the per-tile
    structures of :meth:`~planner.pipeline.TerrainModel.warm` built (on the demo tile a
    first plan in a fresh worker took 1.35 s, against 0.35 s from memory). It goes on
    only when every stage of the model has a cache entry (False otherwise); an entry
    found corrupt is then recomputed, as a plan would. Returns True when the model is in
    this worker's memory. Never raises: a warm-up that fails (memory, time, a deleted
    tile) costs the next plan its load, nothing else.
    """
    if spec.worker_models <= 0:
        return False
    deadline = time.monotonic() + spec.timeout_s
    try:
        store = _store(spec.database_path, spec.busy_timeout_s)
        plan = store.get_plan(spec.plan_id)
        tile = None if plan is None else store.get_tile(plan.tile_id)
        if plan is None or tile is None:
            return False
        create = schemas.PlanCreate.model_validate(plan.request["create"])
        if not store.cache_has(_stage_keys(tile, create).model()):
            return False
        with memory_limit(_address_space_limit(spec.memory_limit_bytes)):
            model = _model(
                store, tile, create, max_cells=spec.max_dem_cells, keep=spec.worker_models,
                progress=_quiet,
                should_stop=lambda: time.monotonic() > deadline,
            )  # fmt: skip
            model.warm(Method(create.method))
        return True
    except MemoryError:
        _drop_models()
        return False
    except Exception:  # a failed warm-up must never take the worker down
        log.warning("warming the model of plan %s failed", spec.plan_id, exc_info=True)
        return False


def attempt(store: PlanStore, job: JobSpec, *, limit_memory: bool) -> str:
    """Run one attempt of plan ``job.plan_id`` against `store`; return its final status.

    `store` is the database (:func:`run_plan`) or a Dask worker's stand-in
    (:mod:`service.work.remote`). `limit_memory` applies ``job.memory_limit_bytes`` as
    this process's address-space limit: right for a one-plan worker process, wrong in a
    Dask worker, whose other threads would share it (its nanny's memory limit applies).
    """
    deadline = time.monotonic() + job.timeout_s
    if not store.set_worker(job.plan_id, job.lease, os.getpid()):
        return "lost"
    plan = store.get_plan(job.plan_id)
    assert plan is not None  # the lease check above found it
    tracker = ProgressTracker(store, job.plan_id, job.lease)

    def should_stop() -> bool:
        return tracker.lost or time.monotonic() > deadline

    def fail(code: str, detail: str, hint: dict[str, Any] | None = None) -> str:
        tracker.fail_running()
        ok = store.finish_failed(job.plan_id, job.lease, code, detail, tracker.doc, hint)
        return "failed" if ok else "lost"

    limit = memory_limit(job.memory_limit_bytes) if limit_memory else contextlib.nullcontext()
    try:
        with limit:
            return _plan(store, plan, job, tracker, should_stop)
    except PlanningTimeout as exc:
        if tracker.lost:
            return "lost"
        return fail("timeout", f"{exc}: the plan's time limit is {job.timeout_s:g} s")
    except MemoryError:
        _drop_models()
        limit_mb = job.memory_limit_bytes // 2**20
        return fail("memory_limit", f"the plan needed more than its memory limit of {limit_mb} MiB")
    except LeaseLost:
        return "lost"
    except PlannerError as exc:
        return fail(exc.code, str(exc), exc.hint)
    except MissionError as exc:
        return fail(exc.code, str(exc))
    except Exception:  # a bug: keep the worker alive and say what happened
        log.exception("plan %s failed", job.plan_id)
        # the log has the traceback; the client gets no internals (types, paths, values)
        return fail("internal", f"an internal error stopped plan {job.plan_id}; it is logged")


def _plan(
    store: PlanStore,
    plan: PlanRecord,
    job: JobSpec,
    tracker: ProgressTracker,
    should_stop: Callable[[], bool],
) -> str:
    tile = store.get_tile(plan.tile_id)
    if tile is None:
        raise TileGoneError(f"tile {plan.tile_id} was deleted before the plan ran")
    create = schemas.PlanCreate.model_validate(plan.request["create"])
    request = schemas.plan_request(plan.request, create)
    model = _model(
        store,
        tile,
        create,
        max_cells=job.max_dem_cells,
        keep=job.worker_models,
        progress=lambda stage, state, fraction: tracker(stage, state, fraction),
        should_stop=should_stop,
    )
    if tracker.lost:
        raise LeaseLost
    if _avoids_observers(request):
        tracker("viewsheds", "running", 0.0)
        load_viewsheds(
            StageCache(store),
            model,
            tile.id,
            request.observers,
            sight_options(request.exposure),
            should_stop=should_stop,
        )
        tracker("viewsheds", "done")
    else:
        tracker("viewsheds", "done", 1.0, "no observers to avoid")
    tracker("path", "running", 0.0)
    path = plan_path(
        model,
        request,
        progress=lambda detail, fraction: tracker("path", "running", fraction, detail),
        should_stop=should_stop,
    )
    tracker("path", "done")
    tracker("mission", "running")
    georef = model.mesh.georef
    products = vehicle_products(
        path, model, request, create.profile,
        schemas.mission_options(create, path.vertical_datum),
        fence=None if georef is None
        else schemas.fence_options(create, plan.request["local"], georef.frame),
        rally=create.rally,
    )  # fmt: skip
    tracker("mission", "done" if products.missions else "failed")
    # The report the CLI writes as report.json (without its file names).
    summary = {**plan_report(path, model, request), **products.report()}
    geojson = plan_geojson_text(path, model, request)
    result = PlanResult(
        plan_id=plan.id,
        summary=summary,
        path_geojson=geojson,
        missions=tuple(mission_to_dict(m) for m in products.missions),
        mission_error=summary.get("mission_error"),
        fence=None if products.fence is None else [item_to_dict(i) for i in products.fence.items],
        rally=[item_to_dict(it) for it in products.rally] or None,
    )
    tracker.doc["stage"], tracker.doc["fraction"] = None, 1.0
    if not store.finish_done(plan.id, job.lease, result, tracker.doc):
        return "lost"
    return "done"


def _avoids_observers(request: PlanRequest) -> bool:
    """Say whether the plan weighs its observers' viewsheds (so it needs them)."""
    return (
        bool(request.observers)
        and tactic_spec(request.tactic).hides
        and (request.exposure.weight > 0)
    )


def plan_cache_keys(plan: PlanRecord, tile: TileRecord) -> list[str]:
    """Return the stage-cache keys an attempt of `plan` on `tile` may read.

    The Dask runner sends a remote attempt the rows of these keys it has.
    """
    create = schemas.PlanCreate.model_validate(plan.request["create"])
    request = schemas.plan_request(plan.request, create)
    wanted = _stage_keys(tile, create).model()
    if _avoids_observers(request):
        options = sight_options(request.exposure)
        wanted += [viewshed_key(tile.id, observer, options) for observer in request.observers]
    return wanted


def feature_cache_keys(spec: FeatureSpec, tile: TileRecord) -> list[str]:
    """Return the stage-cache keys :func:`features_text` may read for `spec`."""
    mesh_params = schemas.mesh_params(schemas.MeshParamsIn(**spec.mesh), tile)
    feature_params = schemas.feature_params(schemas.FeatureParamsIn(**spec.features))
    keys = StageKeys.of(tile.id, mesh_params, feature_params)
    return [keys.mesh, keys.features]


class RemotePlannerError(InvalidInputError):
    """A planner failure carried back from a worker process (code and message only).

    Planner exceptions with their own constructor arguments do not survive pickling back
    to the API process; this one does.
    """

    def __init__(self, code: str, detail: str) -> None:
        super().__init__(detail)
        self.code = code  # type: ignore[misc]

    def __reduce__(self) -> tuple[Any, ...]:
        return (RemotePlannerError, (self.code, str(self)))


def run_features(spec: FeatureSpec) -> str:
    """Return the tile's ridge/valley lines as GeoJSON text (worker process, cached stages).

    Raises
    ------
    TimeoutError
        Over the time limit.
    RemotePlannerError
        With the planner's code for any other planner failure.
    """
    store = _store(spec.database_path, spec.busy_timeout_s)
    return guarded_features(store, spec, limit_memory=True)


def guarded_features(store: PlanStore, spec: FeatureSpec, *, limit_memory: bool) -> str:
    """:func:`features_text` with its failures as :func:`run_features` raises them."""
    try:
        return features_text(store, spec, limit_memory=limit_memory)
    except PlanningTimeout as exc:
        raise TimeoutError(str(exc)) from None
    except MemoryError:
        with _MODELS_LOCK:
            _MODELS.clear()
        raise RemotePlannerError(
            "memory_limit", "the request needed more than its memory limit"
        ) from None
    except PlannerError as exc:
        raise RemotePlannerError(exc.code, str(exc)) from None


def features_text(store: PlanStore, spec: FeatureSpec, *, limit_memory: bool) -> str:
    """Return the tile's ridge/valley GeoJSON text, from `store`'s tile and stage cache.

    `limit_memory` as for :func:`attempt`.
    """
    tile = store.get_tile(spec.tile_id)
    if tile is None:
        raise TileGoneError(f"tile {spec.tile_id} was deleted")
    deadline = time.monotonic() + spec.timeout_s
    limit = memory_limit(spec.memory_limit_bytes) if limit_memory else contextlib.nullcontext()
    with limit:
        mesh_params = schemas.mesh_params(schemas.MeshParamsIn(**spec.mesh), tile)
        feature_params = schemas.feature_params(schemas.FeatureParamsIn(**spec.features))
        keys = StageKeys.of(tile.id, mesh_params, feature_params)
        with _MODELS_LOCK:
            cached = _MODELS.get(keys.fields)
        if cached is not None:
            mesh, features = cached.mesh, cached.features
        else:
            mesh, features = prepare_lines_cached(
                StageCache(store),
                tile_id=tile.id,
                load_terrain=functools.partial(
                    decode_tile, store, tile, max_cells=spec.max_dem_cells
                ),
                mesh_params=mesh_params,
                feature_params=feature_params,
                should_stop=lambda: time.monotonic() > deadline,
            )
        georef = mesh.georef
        if georef is None:
            raise TileGoneError("the tile has no georeference")
        document = features_geojson(features, georef.frame.to_lonlat)
    return json.dumps(document, allow_nan=False, separators=(",", ":"))
