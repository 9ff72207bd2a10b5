"""Durable plan jobs: SQLite is the queue, worker processes do the planning.

API process (:class:`JobRunner`)
    A dispatcher task claims queued plans from the database (``BEGIN IMMEDIATE``, so two
    claimers never take the same plan) and submits each to a free *slot*. A slot is a
    ``concurrent.futures.ProcessPoolExecutor`` with one worker process: with one process
    per executor, a worker that dies (``kill -9``, the kernel's OOM killer) breaks only
    its own executor, so the runner knows exactly which plan it was running. That plan
    is queued again, or failed with ``worker_lost`` after ``max_attempts`` tries, and the
    slot gets a fresh executor. The event loop only awaits futures
    (``asyncio.wrap_future``); it never plans.

Worker process (:func:`run_plan`, module-level so it pickles)
    Opens its own :class:`~service.store.Store` on the same file (WAL), records its pid,
    builds ``should_stop`` from the plan's deadline, applies the per-plan memory limit
    (``RLIMIT_AS``), runs the cached stages and ``plan_path``, builds the mission, and
    writes the result or the planner's error code itself, under its lease. A plan that
    overruns its time is stopped cooperatively (``PlanningTimeout``) and, if it does not
    stop within ``hard_kill_grace_s``, its process is killed.

Durability: a plan's state lives only in SQLite. A restarted service queues again every
plan left ``running`` (:meth:`Store.recover_interrupted`); an orphaned worker of the old
process loses its lease and can no longer write. Identical requests share one plan row
(``Store.create_plan``), so the same request twice plans once.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import gc
import json
import logging
import multiprocessing
import os
import resource
import secrets
import signal
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from mavlink import MissionError
from planner import InvalidInputError, Mesh, PlannerError, PlanningTimeout, Terrain, read_terrain
from planner.export import plan_geojson, plan_report
from planner.exposure import sight_options
from planner.features import features_geojson
from planner.pipeline import TerrainModel, plan_path
from planner.pipeline_types import Tactic
from service import schemas
from service.cache import StageCache, StageKeys, load_viewsheds, prepare_model_cached
from service.codec import item_to_dict, mission_to_dict
from service.config import Settings
from service.route_missions import vehicle_products
from service.store import PlanRecord, PlanResult, Store, TileRecord

log = logging.getLogger(__name__)

T = TypeVar("T")

RETRYABLE_CODES = ("worker_lost", "internal", "cancelled")
"""Failure codes that say nothing about the request: posting it again plans again."""


# =========================================================================================
# Worker side
# =========================================================================================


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
class FeatureSpec(WorkerLimits):
    """A ridge/valley GeoJSON request for :func:`run_features`."""

    tile_id: str
    mesh: dict[str, Any]
    features: dict[str, Any]


class LeaseLost(Exception):
    """The attempt's lease was taken away (the plan was re-queued): stop quietly."""


_STORES: dict[str, Store] = {}
_MODELS: OrderedDict[str, TerrainModel] = OrderedDict()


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

    def __init__(self, store: Store, plan_id: str, lease: str, *, interval_s: float = 0.25) -> None:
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


def _load_terrain(store: Store, tile: TileRecord, max_cells: int) -> Callable[[], Terrain | Mesh]:
    def load() -> Terrain | Mesh:
        data = store.tile_data(tile.id)
        if data is None:
            raise TileGoneError(f"tile {tile.id} was deleted")
        options = tile.read_options
        return read_terrain(
            data,
            name=options.get("name"),
            crs=options.get("crs"),
            prj=options.get("prj"),
            vertical_datum=options.get("vertical_datum"),
            max_cells=max_cells,
        )

    return load


class TileGoneError(PlannerError):
    """The plan's tile no longer exists."""

    code = "tile_not_found"


def _model(
    store: Store,
    tile: TileRecord,
    create: schemas.PlanCreate,
    *,
    max_cells: int,
    keep: int,
    progress: Callable[[str, str, float], None],
    should_stop: Callable[[], bool],
) -> TerrainModel:
    """Return the tile's prepared model: from this worker's memory, else from the stage cache."""
    mesh_params = schemas.mesh_params(create, tile)
    feature_params = schemas.feature_params(create)
    key = StageKeys.of(tile.id, mesh_params, feature_params).fields
    model = _MODELS.get(key)
    if model is not None:
        _MODELS.move_to_end(key)
        for stage in ("mesh", "features", "fields", "sight", "visibility"):
            progress(stage, "cached", 1.0)
        return model
    model = prepare_model_cached(
        StageCache(store),
        tile_id=tile.id,
        load_terrain=_load_terrain(store, tile, max_cells),
        mesh_params=mesh_params,
        feature_params=feature_params,
        progress=progress,
        should_stop=should_stop,
    )
    if keep > 0:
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
    deadline = time.monotonic() + job.timeout_s
    store = _store(job.database_path, job.busy_timeout_s)
    if not store.set_worker(job.plan_id, job.lease, os.getpid()):
        return "lost"
    plan = store.get_plan(job.plan_id)
    assert plan is not None  # the lease check above found it
    tracker = ProgressTracker(store, job.plan_id, job.lease)

    def should_stop() -> bool:
        return tracker.lost or time.monotonic() > deadline

    def fail(code: str, detail: str) -> str:
        tracker.fail_running()
        ok = store.finish_failed(job.plan_id, job.lease, code, detail, tracker.doc)
        return "failed" if ok else "lost"

    try:
        with memory_limit(job.memory_limit_bytes):
            return _plan(store, plan, job, tracker, should_stop)
    except PlanningTimeout as exc:
        if tracker.lost:
            return "lost"
        return fail("timeout", f"{exc}: the plan's time limit is {job.timeout_s:g} s")
    except MemoryError:
        _MODELS.clear()
        gc.collect()
        limit_mb = job.memory_limit_bytes // 2**20
        return fail("memory_limit", f"the plan needed more than its memory limit of {limit_mb} MiB")
    except LeaseLost:
        return "lost"
    except (PlannerError, MissionError) as exc:
        return fail(exc.code, str(exc))
    except Exception:  # a bug: keep the worker alive and say what happened
        log.exception("plan %s failed", job.plan_id)
        # the log has the traceback; the client gets no internals (types, paths, values)
        return fail("internal", f"an internal error stopped plan {job.plan_id}; it is logged")


def _plan(
    store: Store,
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
    if request.observers and request.tactic is Tactic.COVERT and request.exposure.weight > 0:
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
    geojson = json.dumps(plan_geojson(path, model, request), allow_nan=False, separators=(",", ":"))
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
    try:
        return _features(spec)
    except PlanningTimeout as exc:
        raise TimeoutError(str(exc)) from None
    except MemoryError:
        _MODELS.clear()
        raise RemotePlannerError(
            "memory_limit", "the request needed more than its memory limit"
        ) from None
    except PlannerError as exc:
        raise RemotePlannerError(exc.code, str(exc)) from None


def _features(spec: FeatureSpec) -> str:
    store = _store(spec.database_path, spec.busy_timeout_s)
    tile = store.get_tile(spec.tile_id)
    if tile is None:
        raise TileGoneError(f"tile {spec.tile_id} was deleted")
    create = schemas.PlanCreate(
        tile_id=spec.tile_id,
        start=(0.0, 0.0),
        goal=(0.0, 0.0),
        mesh=schemas.MeshParamsIn(**spec.mesh),
        features=schemas.FeatureParamsIn(**spec.features),
    )
    deadline = time.monotonic() + spec.timeout_s
    with memory_limit(spec.memory_limit_bytes):
        mesh_params = schemas.mesh_params(create, tile)
        feature_params = schemas.feature_params(create)
        keys = StageKeys.of(tile.id, mesh_params, feature_params)
        cached = _MODELS.get(keys.fields)
        if cached is not None:
            mesh, features = cached.mesh, cached.features
        else:
            cache = StageCache(store)
            # decoded at most once, though both stages below may need it
            load = functools.cache(_load_terrain(store, tile, spec.max_dem_cells))
            from planner import build_mesh
            from planner.features import extract_features
            from planner.types import FeatureLines

            if time.monotonic() > deadline:
                raise PlanningTimeout("stopped before meshing")
            mesh, _ = cache.get_or_compute(
                "mesh", keys.mesh, tile.id, Mesh, lambda: build_mesh(load(), mesh_params)
            )
            features, _ = cache.get_or_compute(
                "features",
                keys.features,
                tile.id,
                FeatureLines,
                lambda: extract_features(load(), feature_params),
            )
        georef = mesh.georef
        if georef is None:
            raise TileGoneError("the tile has no georeference")
        document = features_geojson(features, georef.frame.to_lonlat)
    return json.dumps(document, allow_nan=False, separators=(",", ":"))


# =========================================================================================
# API-process side
# =========================================================================================


def _context() -> multiprocessing.context.BaseContext:
    # forkserver, not fork: the API process runs threads (uvicorn, anyio), and forking a
    # threaded process can copy held locks into the child. The preload makes the fork
    # server import the planner once, so a new worker starts in milliseconds.
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["service.jobs"])
    return ctx


class Slot:
    """One worker process, as a one-process ``ProcessPoolExecutor``."""

    def __init__(self, index: int) -> None:
        self.index = index
        self.executor = self._new()
        self.plan_id: str | None = None

    @staticmethod
    def _new() -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=1,
            mp_context=_context(),
            initializer=_worker_init,
            initargs=(os.getpid(),),
        )

    def pids(self) -> list[int]:
        """Process ids of the slot's worker (empty before its first task)."""
        # `_processes` is private but stable since 3.2; it is the only way to the pid.
        processes = getattr(self.executor, "_processes", None) or {}
        return [int(pid) for pid in processes]

    def kill(self) -> None:
        """Kill the worker process (its future then fails with BrokenProcessPool)."""
        for pid in self.pids():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)

    def reset(self) -> None:
        """Replace a broken executor by a fresh one."""
        self.executor.shutdown(wait=False, cancel_futures=True)
        self.executor = self._new()

    def shutdown(self) -> None:
        """Stop the worker now, whatever it is doing."""
        self.kill()
        self.executor.shutdown(wait=False, cancel_futures=True)


class JobRunner:
    """Runs queued plans from the database on a pool of worker processes.

    Use as an async context manager inside the app's lifespan::

        async with JobRunner(settings, store) as jobs:
            ...
    """

    def __init__(self, settings: Settings, store: Store) -> None:
        self.settings = settings
        self.store = store
        self._slots: list[Slot] = []
        self._free: asyncio.Queue[Slot] = asyncio.Queue()
        self._wake = asyncio.Event()
        self._tasks: set[asyncio.Task[None]] = set()
        self._dispatcher: asyncio.Task[None] | None = None
        self._running: dict[str, str] = {}  # plan id -> lease
        self._loop: asyncio.AbstractEventLoop | None = None

    async def __aenter__(self) -> JobRunner:
        self._loop = asyncio.get_running_loop()
        requeued = await asyncio.to_thread(self.store.recover_interrupted)
        if requeued:
            log.warning("re-queued %d plan(s) interrupted by the last shutdown", len(requeued))
        for index in range(self.settings.workers):
            slot = Slot(index)
            self._slots.append(slot)
            self._free.put_nowait(slot)
        self._dispatcher = asyncio.create_task(self._dispatch(), name="ridgevalley-dispatcher")
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        if self._dispatcher is not None:
            self._dispatcher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._dispatcher
        # Cancel the attempts first, so that killing their workers is not taken for a crash.
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        for slot in self._slots:
            slot.shutdown()
        # The plans we were running go back to the queue for the next start.
        await asyncio.to_thread(self.store.recover_interrupted)

    # -- public ------------------------------------------------------------------------

    def notify(self) -> None:
        """Wake the dispatcher: a plan was queued (callable from any thread)."""
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._wake.set)

    @property
    def workers(self) -> int:
        """Number of worker slots."""
        return len(self._slots)

    @property
    def busy(self) -> int:
        """Slots running something now."""
        return len(self._slots) - self._free.qsize()

    async def call(self, fn: Callable[[T], Any], spec: T, *, timeout_s: float) -> Any:
        """Run ``fn(spec)`` in a worker process (waiting for a free slot) and return its result.

        Raises
        ------
        TimeoutError
            If it takes longer than `timeout_s` (the worker is then killed).
        """
        slot = await self._free.get()
        killed = False
        try:
            future = _submit(slot, fn, spec)
            try:
                return await asyncio.wait_for(asyncio.wrap_future(future), timeout_s)
            except TimeoutError:
                slot.kill()
                killed = True
                raise
            except BrokenProcessPool as exc:
                raise WorkerLostError("the worker process died") from exc
        finally:
            if killed or _broken(slot):
                slot.reset()
            self._free.put_nowait(slot)

    # -- dispatching -------------------------------------------------------------------

    async def _dispatch(self) -> None:
        while True:
            slot = await self._free.get()
            lease = secrets.token_hex(16)
            try:
                plan = await asyncio.to_thread(self.store.claim_next, lease)
            except Exception:
                log.exception("claiming a plan failed")
                plan = None
            if plan is None:
                self._free.put_nowait(slot)
                self._wake.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._wake.wait(), self.settings.poll_interval_s)
                continue
            task = asyncio.create_task(self._run(slot, plan, lease))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    def _spec(self, plan: PlanRecord, lease: str) -> JobSpec:
        return JobSpec(plan_id=plan.id, lease=lease, **WorkerLimits.of(self.settings))

    def cancel(self, plan_id: str) -> bool:
        """Kill the worker computing `plan_id` (after the store cancelled it); True if one was.

        Its slot gets a fresh worker at once; the killed attempt's lease is already gone, so
        nothing it did is stored.
        """
        for slot in self._slots:
            if slot.plan_id == plan_id:
                slot.kill()
                return True
        return False

    async def _run(self, slot: Slot, plan: PlanRecord, lease: str) -> None:
        s = self.settings
        slot.plan_id = plan.id
        self._running[plan.id] = lease
        killed = False
        try:
            future: Future[str] = _submit(slot, run_plan, self._spec(plan, lease))
            try:
                status = await asyncio.wait_for(
                    asyncio.wrap_future(future), s.plan_timeout_s + s.hard_kill_grace_s
                )
                log.info("plan %s: %s", plan.id, status)
            except TimeoutError:
                # The worker ignored its deadline (stuck in one long call): fail, then kill.
                await asyncio.to_thread(
                    self.store.finish_failed,
                    plan.id,
                    lease,
                    "timeout",
                    f"the plan overran its time limit of {s.plan_timeout_s:g} s and was stopped",
                )
                slot.kill()
                killed = True
            except BrokenProcessPool:
                status_after = await asyncio.to_thread(
                    self.store.worker_lost,
                    plan.id,
                    lease,
                    max_attempts=s.max_attempts,
                    code="worker_lost",
                    detail=(
                        f"the worker process died {s.max_attempts} time(s) while planning "
                        "(killed, or out of memory); giving up"
                    ),
                )
                log.warning("plan %s: worker process died; plan is now %s", plan.id, status_after)
                self.notify()
            except Exception:
                log.exception("plan %s: unexpected failure in the runner", plan.id)
                await asyncio.to_thread(
                    self.store.finish_failed, plan.id, lease, "internal", "the job runner failed"
                )
        finally:
            self._running.pop(plan.id, None)
            slot.plan_id = None
            if killed or _broken(slot):
                slot.reset()
            self._free.put_nowait(slot)


class WorkerLostError(Exception):
    """A worker process died while computing a synchronous request."""

    code = "worker_lost"


def _broken(slot: Slot) -> bool:
    return bool(getattr(slot.executor, "_broken", False))


def _submit(slot: Slot, fn: Callable[[T], Any], spec: T) -> Future[Any]:
    """Submit to the slot, replacing its executor first if its worker has died meanwhile."""
    try:
        return slot.executor.submit(fn, spec)
    except (BrokenProcessPool, RuntimeError):
        slot.reset()
        return slot.executor.submit(fn, spec)
