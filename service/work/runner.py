"""Durable plan jobs: SQLite is the queue, worker processes do the planning.

:class:`JobRunner` runs in the API process. A dispatcher task claims queued plans from the
database (``BEGIN IMMEDIATE``, so two claimers never take the same plan) and submits each
to a free *slot*. A slot is a ``concurrent.futures.ProcessPoolExecutor`` with one worker
process: with one process per executor, a worker that dies (``kill -9``, the kernel's OOM
killer) breaks only its own executor, so the runner knows exactly which plan it was
running. That plan is queued again, or failed with ``worker_lost`` after ``max_attempts``
tries, and the slot gets a fresh executor. The event loop only awaits futures
(``asyncio.wrap_future``); it never plans. What a worker does is in
:mod:`service.work.worker`.

With ``dask_scheduler`` set, plan attempts and feature-line requests go to a Dask cluster
instead (:mod:`service.work.dask`): the dispatcher claims as many plans as the cluster
has worker threads, and stores what each attempt sends back. The local slots then serve
uploads, hillshades and, if ``dask_fallback_local`` is set, plans while the scheduler is
unreachable; without that fallback, plans wait in the queue until it returns.

Durability: a plan's state lives only in SQLite. A restarted service queues again every
plan left ``running`` (:meth:`Store.recover_interrupted`); an orphaned worker of the old
process loses its lease and can no longer write. Identical requests share one plan row
(``Store.create_plan``), so the same request twice plans once.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import multiprocessing
import os
import secrets
import signal
import weakref
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from service.config import Settings
from service.storage.store import PlanRecord, Store
from service.work.dask import DaskExecutor, DaskUnavailableError, DataLostError
from service.work.remote import RemoteOutcome
from service.work.tiles import TileGoneError
from service.work.worker import (
    RESIDENT_WATCH,
    FeatureSpec,
    JobSpec,
    WarmSpec,
    WorkerLimits,
    _worker_init,
    resident_bytes,
    run_features,
    run_plan,
    run_warm,
)

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")

RETRYABLE_CODES = ("worker_lost", "internal", "cancelled")
"""Failure codes that say nothing about the request: posting it again plans again."""


def _context() -> multiprocessing.context.BaseContext:
    # forkserver, not fork: the API process runs threads (uvicorn, anyio), and forking a
    # threaded process can copy held locks into the child. The preload makes the fork
    # server import the planner once, so a new worker starts in milliseconds.
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(
        ["service.work.worker", "service.work.decode", "service.work.preview"]
    )
    return ctx


class Slot:
    """One worker process, as a one-process ``ProcessPoolExecutor``."""

    def __init__(self, index: int) -> None:
        self.index = index
        self.executor = self._new()
        self.plan_id: str | None = None
        self.cancelled = False  # its plan was cancelled, maybe before its worker existed
        self.closed = False
        self.over_memory: int | None = None  # resident bytes it was killed at, if it was
        # tiles whose model its worker holds, least recently used first (as the worker's
        # own memory of ``worker_models`` models, which it mirrors by tile)
        self.tiles: OrderedDict[str, None] = OrderedDict()

    def holds(self, tile_id: str, keep: int) -> None:
        """Note that the worker now holds `tile_id`'s model (keeping `keep` at most)."""
        self.tiles[tile_id] = None
        self.tiles.move_to_end(tile_id)
        while len(self.tiles) > keep:
            self.tiles.popitem(last=False)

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
        return [int(pid) for pid in tuple(processes)]  # a copy: a submit thread may add one

    def kill(self) -> None:
        """Kill the worker process (its future then fails with BrokenProcessPool)."""
        for pid in self.pids():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)

    def reset(self) -> None:
        """Replace a broken executor by a fresh one (not once the slot is shut down)."""
        self.executor.shutdown(wait=False, cancel_futures=True)
        self.tiles.clear()  # a fresh worker holds nothing
        if not self.closed:
            self.executor = self._new()

    def shutdown(self) -> None:
        """Stop the worker now, whatever it is doing; the slot takes no more work."""
        self.closed = True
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
        self._closing = False
        # plan id -> the event its waiters (GET with wait_s) wait on, while any waits
        self._ends: weakref.WeakValueDictionary[str, asyncio.Event] = weakref.WeakValueDictionary()
        self._loop: asyncio.AbstractEventLoop | None = None
        # Decoding has its own worker, so an upload never waits behind a plan and a plan
        # never behind an upload; the event loop only waits for it.
        self._decoders: list[Slot] = []
        self._decode_free: asyncio.Queue[Slot] = asyncio.Queue()
        self._dask: DaskExecutor | None = None
        self._remote: dict[str, str] = {}  # plan id -> lease, of attempts on the Dask cluster
        # The runner's database calls run on threads of its own, so that closing can wait
        # for them: a task cancelled mid-call leaves its thread running, and closing the
        # store under a running statement crashes sqlite3.
        self._db_threads = ThreadPoolExecutor(4, thread_name_prefix="ridgevalley-runner-db")

    async def _db(self, fn: Callable[..., R], /, *args: Any, **kwargs: Any) -> R:
        """``fn(*args, **kwargs)`` on the runner's database threads."""
        return await asyncio.wrap_future(self._db_threads.submit(fn, *args, **kwargs))

    async def __aenter__(self) -> JobRunner:
        self._loop = asyncio.get_running_loop()
        requeued = await asyncio.to_thread(self.store.recover_interrupted)
        if requeued:
            log.warning("re-queued %d plan(s) interrupted by the last shutdown", len(requeued))
        for index in range(self.settings.workers):
            slot = Slot(index)
            self._slots.append(slot)
            self._free.put_nowait(slot)
        for index in range(self.settings.decode_workers):
            decoder = Slot(-1 - index)
            self._decoders.append(decoder)
            self._decode_free.put_nowait(decoder)
        dispatch = self._dispatch
        if self.settings.dask_scheduler is not None:
            self._dask = DaskExecutor(self.settings, self.store, on_change=self.notify, db=self._db)
            await self._dask.start()
            dispatch = self._dispatch_dask
        self._dispatcher = asyncio.create_task(dispatch(), name="ridgevalley-dispatcher")
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        self._closing = True  # no warm-ups from here on
        if self._dispatcher is not None:
            self._dispatcher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._dispatcher
        # Cancel the attempts first, so that killing their workers is not taken for a crash.
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        if self._dask is not None:
            await self._dask.close()
        # Calls of cancelled tasks may still run: let them end before the store can close.
        await asyncio.to_thread(self._db_threads.shutdown, wait=True)
        for slot in self._slots:
            slot.shutdown()
        for decoder in self._decoders:
            decoder.shutdown()
        # The plans we were running go back to the queue for the next start.
        await asyncio.to_thread(self.store.recover_interrupted)

    # -- public ------------------------------------------------------------------------

    def notify(self) -> None:
        """Wake the dispatcher: a plan was queued (callable from any thread)."""
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._wake.set)

    def end_of(self, plan_id: str) -> asyncio.Event:
        """Return an event set when an attempt of `plan_id` in this process ends (loop only).

        Take it before reading the plan's status, so an attempt that ends in between
        still sets it. Attempts that another process runs (a second service on the
        database) set nothing: a waiter reads the status again now and then.
        """
        event = self._ends.get(plan_id)
        if event is None:
            event = self._ends[plan_id] = asyncio.Event()
        return event

    def _ended(self, plan_id: str) -> None:
        """Wake whoever waits for `plan_id` (its status is final, or queued again)."""
        event = self._ends.pop(plan_id, None)
        if event is not None:
            event.set()

    @property
    def workers(self) -> int:
        """Number of worker slots."""
        return len(self._slots)

    @property
    def busy(self) -> int:
        """Slots running something now."""
        return len(self._slots) - self._free.qsize()

    def executor_info(self) -> dict[str, Any]:
        """Say where plans run: ``kind`` local or dask, with the cluster's state."""
        if self._dask is None:
            return {"kind": "local", "workers": self.workers, "running": self.busy}
        return self._dask.info()

    async def features(self, spec: FeatureSpec, *, timeout_s: float) -> str:
        """Return a tile's ridge/valley GeoJSON, computed on the Dask cluster or a local slot.

        Raises
        ------
        ServiceBusyError
            The Dask scheduler is unreachable (and plans do not fall back to local), or
            every local worker stayed busy.
        WorkerLostError
            The worker computing it died (Dask: each worker the scheduler tried).
        TimeoutError
            Over `timeout_s`.
        """
        dask = self._dask
        if dask is None or (not dask.connected and self.settings.dask_fallback_local):
            text: str = await self.call(run_features, spec, timeout_s=timeout_s)
            return text
        from distributed import KilledWorker

        tile = await self._db(self.store.get_tile, spec.tile_id)
        if tile is None:
            raise TileGoneError(f"tile {spec.tile_id} was deleted")
        try:
            return await asyncio.wait_for(dask.run_features(spec, tile), timeout_s)
        except TimeoutError:
            raise TimeoutError(f"the job took longer than its {timeout_s:g} s") from None
        except DaskUnavailableError as exc:
            raise ServiceBusyError(f"{exc}; try again later", retry_after_s=5) from None
        except (KilledWorker, DataLostError):
            raise WorkerLostError("the Dask workers computing it died") from None

    async def call(self, fn: Callable[[T], Any], spec: T, *, timeout_s: float) -> Any:
        """Run ``fn(spec)`` in a worker process (waiting for a free slot) and return its result.

        Raises
        ------
        ServiceBusyError
            Every worker stayed busy (planning) for `timeout_s`: the wait is bounded too.
        TimeoutError
            If it takes longer than `timeout_s` (the worker is then killed).
        """
        slot = await _take(self._free, timeout_s, "every worker")
        return await self._run_on(self._free, slot, fn, spec, timeout_s)

    async def decode(self, fn: Callable[[T], Any], spec: T, *, timeout_s: float) -> Any:
        """Run ``fn(spec)`` in a decode worker (``decode_workers`` of them) and return its result.

        Raises
        ------
        ServiceBusyError
            Every decode worker stayed busy for `timeout_s` (other uploads ahead).
        RunnerClosedError
            The runner is shutting down.
        TimeoutError
            If the job takes longer than `timeout_s` (the worker is then killed).
        WorkerLostError
            The decode worker died (its memory limit, the OOM killer).
        """
        if not self._decoders or self._decoders[0].closed:
            raise RunnerClosedError("the service is shutting down")
        slot = await _take(self._decode_free, timeout_s, "the decode workers")
        return await self._run_on(self._decode_free, slot, fn, spec, timeout_s)

    async def _run_on(
        self,
        free: asyncio.Queue[Slot],
        slot: Slot,
        fn: Callable[[T], Any],
        spec: T,
        timeout_s: float,
    ) -> Any:
        """Run ``fn(spec)`` on `slot` (taken from `free`), then give the slot back."""
        killed = False
        try:
            future = await asyncio.to_thread(_submit, slot, fn, spec)
            try:
                return await asyncio.wait_for(asyncio.wrap_future(future), timeout_s)
            except TimeoutError:
                slot.kill()
                killed = True
                raise TimeoutError(f"the job took longer than its {timeout_s:g} s") from None
            except BrokenProcessPool as exc:
                raise WorkerLostError("the worker process died") from exc
        finally:
            if killed or _broken(slot):
                slot.reset()
            free.put_nowait(slot)

    # -- dispatching -------------------------------------------------------------------

    async def _dispatch(self) -> None:
        while True:
            slot = await self._free.get()
            lease = secrets.token_hex(16)
            plan = await self._claim(lease)
            if plan is None:
                self._free.put_nowait(slot)
                self._wake.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._wake.wait(), self.settings.poll_interval_s)
                continue
            self._spawn(self._run(self._prefer(slot, plan.tile_id), plan, lease))

    def _take_free(self) -> list[Slot]:
        """Take every free slot now (no await: the caller puts back those it does not use)."""
        return [self._free.get_nowait() for _ in range(self._free.qsize())]

    def _watch(self, slot: Slot) -> asyncio.Task[None] | None:
        """Start watching the resident memory of `slot`'s worker (None: it cannot be read)."""
        if not RESIDENT_WATCH:
            return None
        return asyncio.create_task(_watch_memory(slot, self.settings.plan_memory_mb * 2**20))

    def _prefer(self, slot: Slot, tile_id: str) -> Slot:
        """Return a free slot whose worker holds `tile_id`'s model, else `slot` (taken, free).

        A plan on a tile some idle worker holds runs there from memory (0.35 s on the demo
        tile) rather than in a worker that would load it from the stage cache first (1.35
        s). The other free slots stay free.
        """
        if tile_id in slot.tiles:
            return slot
        others = self._take_free()
        chosen = next((other for other in others if tile_id in other.tiles), slot)
        for other in [slot, *others]:
            if other is not chosen:
                self._free.put_nowait(other)
        return chosen

    def _warm_idle(self, plan: PlanRecord) -> None:
        """Load `plan`'s model into each idle worker without its tile that has room for it.

        Run after a plan is done, so its stages are in the cache. The next plans on the
        tile then find a worker ready on whichever slot is free. A worker already holding
        ``worker_models`` tiles is left alone: a warm-up never evicts a model that the
        next plans on another tile may need. A plan that comes for another tile while
        every free slot warms waits for one load at most.
        """
        s = self.settings
        if self._closing or not s.warm_workers or s.worker_models <= 0:
            return
        idle = self._take_free()
        for slot in idle:
            if plan.tile_id in slot.tiles or slot.closed or len(slot.tiles) >= s.worker_models:
                self._free.put_nowait(slot)
            else:
                self._spawn(self._warm(slot, plan))

    async def _warm(self, slot: Slot, plan: PlanRecord) -> None:
        """Run :func:`run_warm` for `plan` on `slot` (taken from the free slots), then free it.

        Under the limits of a plan: the resident-memory watch, and the plan's time limit
        (the worker gives up at it; the runner kills it after the grace, as for a plan).
        """
        s = self.settings
        spec = WarmSpec(plan_id=plan.id, **WorkerLimits.of(s))
        killed = False
        watch: asyncio.Task[None] | None = None
        try:
            future = await asyncio.to_thread(_submit, slot, run_warm, spec)
            watch = self._watch(slot)
            held = await asyncio.wait_for(
                asyncio.wrap_future(future), s.plan_timeout_s + s.hard_kill_grace_s
            )
            if held:
                slot.holds(plan.tile_id, s.worker_models)
        except TimeoutError:
            slot.kill()
            killed = True
        except Exception as exc:  # a warm-up only saves the next plan time
            log.info("warming a worker for tile %s failed: %s", plan.tile_id, exc)
        finally:
            if watch is not None:
                watch.cancel()
            slot.over_memory = None
            if killed or _broken(slot):
                slot.reset()
            self._free.put_nowait(slot)

    async def _dispatch_dask(self) -> None:
        """Claim plans while the cluster has free threads (or a local slot, as fallback)."""
        dask = self._dask
        assert dask is not None
        while True:
            self._wake.clear()  # before claiming: a plan queued from now on wakes us
            if dask.connected and len(self._remote) < dask.capacity:
                lease = secrets.token_hex(16)
                plan = await self._claim(lease)
                if plan is not None:
                    self._spawn(self._run_remote(plan, lease))
                    continue
            elif not dask.connected and self.settings.dask_fallback_local and self._free.qsize():
                slot = self._free.get_nowait()
                lease = secrets.token_hex(16)
                plan = await self._claim(lease)
                if plan is not None:
                    self._spawn(self._run(slot, plan, lease))
                    continue
                self._free.put_nowait(slot)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), self.settings.poll_interval_s)

    async def _claim(self, lease: str) -> PlanRecord | None:
        try:
            return await self._db(self.store.claim_next, lease)
        except Exception:
            log.exception("claiming a plan failed")
            return None

    def _spawn(self, job: Any) -> None:
        task = asyncio.create_task(job)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _run_remote(self, plan: PlanRecord, lease: str) -> None:
        """Run one attempt on the Dask cluster and store its outcome under `lease`."""
        from distributed import KilledWorker

        s, dask = self.settings, self._dask
        assert dask is not None
        self._running[plan.id] = self._remote[plan.id] = lease
        try:
            tile = await self._db(self.store.get_tile, plan.tile_id)
            if tile is None:
                detail = f"tile {plan.tile_id} was deleted before the plan ran"
                await self._db(self.store.finish_failed, plan.id, lease, TileGoneError.code, detail)
                return
            outcome = await asyncio.wait_for(
                dask.run_plan(plan, tile, self._spec(plan, lease)),
                s.plan_timeout_s + s.hard_kill_grace_s,
            )
            status = await self._db(self._store_outcome, plan, lease, outcome)
            log.info("plan %s: %s on Dask worker %s", plan.id, status, outcome.worker)
        except TimeoutError:
            await self._db(self._overran, plan.id, lease)
        except DaskUnavailableError as exc:
            # The link failed, not the plan: back to the queue, uncharged.
            await self._db(self.store.requeue_running, plan.id, lease)
            log.warning("plan %s: re-queued, %s", plan.id, exc)
        except TileGoneError as exc:  # deleted while its bytes were being sent
            await self._db(self.store.finish_failed, plan.id, lease, TileGoneError.code, str(exc))
        except concurrent.futures.CancelledError:
            # We stopped it (a cancel, or a lease that moved on): nothing of it to keep.
            await self._db(self.store.requeue_running, plan.id, lease)
        except (KilledWorker, DataLostError):
            status_after = await self._worker_died(
                plan.id, lease, "Dask workers died", "killed, or over their memory limit"
            )
            log.warning("plan %s: Dask workers died; plan is now %s", plan.id, status_after)
        except Exception:
            log.exception("plan %s: unexpected failure in the runner", plan.id)
            await self._db(
                self.store.finish_failed, plan.id, lease, "internal", "the job runner failed"
            )
        finally:
            self._running.pop(plan.id, None)
            self._remote.pop(plan.id, None)
            self._ended(plan.id)
            self._wake.set()  # a thread of the cluster is free again
            await dask.forget(lease)

    def _overran(self, plan_id: str, lease: str) -> None:
        """Fail a plan whose attempt outlived its deadline and grace (in a thread)."""
        limit_s = self.settings.plan_timeout_s
        self.store.finish_failed(
            plan_id, lease, "timeout",
            f"the plan overran its time limit of {limit_s:g} s and was stopped",
        )  # fmt: skip

    def _over_memory(self, plan_id: str, lease: str, resident: int) -> None:
        """Fail a plan whose worker the watchdog killed, naming its stage (in a thread)."""
        plan = self.store.get_plan(plan_id)
        stage = (plan.progress or {}).get("stage") if plan is not None else None
        limit_mb = self.settings.plan_memory_mb
        self.store.finish_failed(
            plan_id, lease, "memory_limit",
            f"the plan used {resident / 2**20:.0f} MiB of memory (resident)"
            f"{f' in its {stage} stage' if stage else ''}, over its limit of {limit_mb} MiB "
            "(plan_memory_mb); try a coarser mesh (mesh.simplify_m) or a smaller tile",
        )  # fmt: skip

    async def _worker_died(self, plan_id: str, lease: str, who: str, how: str) -> str | None:
        """Charge the attempt a worker death; re-queue or fail the plan; return its status."""
        tries = self.settings.max_attempts
        return await self._db(
            self.store.worker_lost, plan_id, lease, max_attempts=tries, code="worker_lost",
            detail=f"{who} {tries} time(s) over while planning it ({how}); giving up",
        )  # fmt: skip

    def _store_outcome(self, plan: PlanRecord, lease: str, outcome: RemoteOutcome) -> str:
        """Write a remote attempt's result or failure under `lease` (in a thread)."""
        if outcome.status == "done" and outcome.result is not None:
            return (
                "done"
                if self.store.finish_done(plan.id, lease, outcome.result, outcome.progress)
                else "lost"
            )
        if outcome.status == "failed" and outcome.failure is not None:
            code, detail, hint = outcome.failure
            ok = self.store.finish_failed(plan.id, lease, code, detail, outcome.progress, hint)
            return "failed" if ok else "lost"
        # Stopped: by a cancel (the lease is gone, nothing to do) or a stop we sent for
        # a lease still current (give the plan back rather than leave it running).
        self.store.requeue_running(plan.id, lease)
        return "lost"

    def _spec(self, plan: PlanRecord, lease: str) -> JobSpec:
        return JobSpec(plan_id=plan.id, lease=lease, **WorkerLimits.of(self.settings))

    def cancel(self, plan_id: str) -> bool:
        """Kill the worker computing `plan_id` (after the store cancelled it); True if one was.

        Its slot gets a fresh worker at once; the killed attempt's lease is already gone, so
        nothing it did is stored. An attempt on the Dask cluster is asked to stop (callable
        from any thread).
        """
        if self._loop is not None:  # a queued plan ends here: its waiters answer at once
            self._loop.call_soon_threadsafe(self._ended, plan_id)
        lease = self._remote.get(plan_id)
        if lease is not None and self._dask is not None and self._loop is not None:
            asyncio.run_coroutine_threadsafe(self._dask.stop(lease), self._loop)
            return True
        for slot in self._slots:
            if slot.plan_id == plan_id:
                slot.cancelled = True
                slot.kill()
                return True
        return False

    async def _run(self, slot: Slot, plan: PlanRecord, lease: str) -> None:
        s = self.settings
        slot.plan_id = plan.id
        self._running[plan.id] = lease
        killed = warm = False
        watch: asyncio.Task[None] | None = None
        try:
            future: Future[str] = await asyncio.to_thread(
                _submit, slot, run_plan, self._spec(plan, lease)
            )
            if slot.cancelled:  # cancelled while its worker was starting: no pid to kill then
                slot.kill()
            watch = self._watch(slot)
            try:
                status = await asyncio.wait_for(
                    asyncio.wrap_future(future), s.plan_timeout_s + s.hard_kill_grace_s
                )
                log.info("plan %s: %s", plan.id, status)
                if status == "done":
                    slot.holds(plan.tile_id, s.worker_models)
                    warm = True
            except TimeoutError:
                # The worker ignored its deadline (stuck in one long call): fail, then kill.
                await self._db(self._overran, plan.id, lease)
                slot.kill()
                killed = True
            except BrokenProcessPool:
                if slot.over_memory is not None:
                    await self._db(self._over_memory, plan.id, lease, slot.over_memory)
                    return
                status_after = await self._worker_died(
                    plan.id, lease, "the worker process died", "killed, or out of memory"
                )
                log.warning("plan %s: worker process died; plan is now %s", plan.id, status_after)
                self.notify()
            except Exception:
                log.exception("plan %s: unexpected failure in the runner", plan.id)
                await self._db(
                    self.store.finish_failed, plan.id, lease, "internal", "the job runner failed"
                )
        finally:
            if watch is not None:
                watch.cancel()
            self._running.pop(plan.id, None)
            slot.plan_id = None
            slot.cancelled = False
            slot.over_memory = None
            if killed or _broken(slot):
                slot.reset()
            self._free.put_nowait(slot)
            self._ended(plan.id)
            if warm:
                self._warm_idle(plan)


class RunnerClosedError(Exception):
    """The runner is shutting down: the job was not run (try again after the restart)."""

    code = "shutting_down"


class ServiceBusyError(Exception):
    """Every worker that could take the request stayed busy for its bounded wait."""

    code = "busy"

    def __init__(self, detail: str, *, retry_after_s: int) -> None:
        super().__init__(detail)
        self.retry_after_s = retry_after_s


class WorkerLostError(Exception):
    """A worker process died while computing a synchronous request."""

    code = "worker_lost"


async def _take(free: asyncio.Queue[Slot], timeout_s: float, what: str) -> Slot:
    """Take a free slot, waiting at most `timeout_s`; else :class:`ServiceBusyError`."""
    try:
        return await asyncio.wait_for(free.get(), timeout_s)
    except TimeoutError:
        raise ServiceBusyError(
            f"{what} stayed busy for {timeout_s:g} s; try again later",
            retry_after_s=max(1, round(timeout_s / 4)),
        ) from None


MEMORY_POLL_S = 0.05
"""How often the watchdog reads a planning worker's resident memory."""


async def _watch_memory(slot: Slot, limit_bytes: int) -> None:
    """Kill the slot's worker once its resident memory passes `limit_bytes`.

    Resident memory is what the plan really uses, unlike an address-space limit, which
    counts what thread pools and allocators only reserve.
    """
    while True:
        for pid in slot.pids():
            resident = resident_bytes(pid)
            if resident is not None and resident > limit_bytes:
                slot.over_memory = resident
                slot.kill()
                return
        await asyncio.sleep(MEMORY_POLL_S)


def _broken(slot: Slot) -> bool:
    return bool(getattr(slot.executor, "_broken", False))


def _submit(slot: Slot, fn: Callable[[T], Any], spec: T) -> Future[Any]:
    """Submit to the slot, replacing its executor first if its worker has died meanwhile.

    Called in a thread, never on the event loop: the first submit to an executor starts
    its worker process (and the fork server, which imports the planner: over a second),
    and the spec is pickled on the way, megabytes for an upload.
    """
    if slot.closed:
        raise RunnerClosedError("the service is shutting down")
    try:
        return slot.executor.submit(fn, spec)
    except (BrokenProcessPool, RuntimeError):
        if slot.closed:
            raise RunnerClosedError("the service is shutting down") from None
        slot.reset()
        return slot.executor.submit(fn, spec)
