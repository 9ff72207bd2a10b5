"""Plan and feature jobs on a Dask worker, which never sees the service's database.

The API host's SQLite file stays the one source of truth. The runner
(:mod:`service.work.dask`) sends a job what it needs: the plan and tile records, the
tile's bytes and the stage-cache rows it can reuse, both as Dask futures that each worker
receives once and keeps while the runner holds them. The job runs the same attempt as a
local worker (:func:`service.work.worker.attempt`) against :class:`RemoteStore`, a
stand-in that serves those records and keeps what the attempt writes: progress goes out
at once as a Dask event (the runner stores it), the result or failure and the new cache
rows come back as the task's :class:`RemoteOutcome`, and the runner alone writes them,
under the attempt's lease.

Cancelling: the runner sets the :class:`distributed.Event` named in the job; the
attempt checks it at every progress write (at most every 0.25 s), as a local worker
checks its lease, and stops at the planner's next check.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from service.storage.store import CacheRow, PlanRecord, PlanResult, TileRecord
from service.work.worker import FeatureSpec, JobSpec, attempt, guarded_features

PROGRESS_TOPIC = "ridgevalley-progress"
"""Dask event topic that attempts publish their progress documents on."""


@dataclass(frozen=True, kw_only=True)
class RemoteJob:
    """One attempt of one plan, as sent to a Dask worker (picklable, no connections)."""

    spec: JobSpec
    plan: PlanRecord
    tile: TileRecord
    stop_event: str
    """Name of the :class:`distributed.Event` the runner sets to stop the attempt."""


@dataclass(frozen=True, kw_only=True)
class RemoteFeatures:
    """A ridge/valley GeoJSON request, as sent to a Dask worker."""

    spec: FeatureSpec
    tile: TileRecord


@dataclass(frozen=True, kw_only=True)
class RemoteOutcome:
    """What a remote job sends back for the runner to store."""

    status: str
    """``"done"``, ``"failed"`` or ``"lost"`` (stopped: the runner cancelled it)."""
    result: PlanResult | None = None
    failure: tuple[str, str, dict[str, Any] | None] | None = None
    """``(code, detail, hint)`` (hint: e.g. no_path's ``connecting_slope_deg``) of a failed plan."""
    progress: dict[str, Any] = field(default_factory=dict)
    cache_put: tuple[CacheRow, ...] = ()
    """Stage products the job computed, to be stored in the database's cache."""
    cache_deleted: tuple[str, ...] = ()
    """Keys of sent cache rows the job found corrupt or stale."""
    text: str | None = None
    """A feature job's GeoJSON."""
    worker: str = ""
    """Address of the Dask worker that ran the job."""
    pid: int = 0


class RemoteStore:
    """The calls an attempt makes of its store, served on a Dask worker from what was sent.

    Implements :class:`service.storage.store.PlanStore` for one plan on one tile. Writes
    are kept (:attr:`put`, :attr:`deleted`, :attr:`result`, :attr:`failure`) for
    :class:`RemoteOutcome`; progress goes to `on_progress`, whose False return means
    "stop" (the attempt treats it as a lost lease).
    """

    def __init__(
        self,
        *,
        tile: TileRecord,
        data: bytes,
        rows: dict[str, CacheRow],
        plan: PlanRecord | None = None,
        on_progress: Callable[[dict[str, Any]], bool] | None = None,
    ) -> None:
        self.plan, self.tile, self.data = plan, tile, data
        self.rows = dict(rows)
        self.on_progress = on_progress
        self.put: dict[str, CacheRow] = {}
        self.deleted: set[str] = set()
        self.result: PlanResult | None = None
        self.failure: tuple[str, str, dict[str, Any] | None] | None = None
        self.progress: dict[str, Any] = {}
        self.pid = 0

    # -- records -------------------------------------------------------------------------

    def _mine(self, plan_id: str, lease: str) -> bool:
        return self.plan is not None and plan_id == self.plan.id and lease == self.plan.lease

    def set_worker(self, plan_id: str, lease: str, pid: int) -> bool:  # noqa: D102
        self.pid = pid
        return self._mine(plan_id, lease)

    def get_plan(self, plan_id: str) -> PlanRecord | None:  # noqa: D102
        return self.plan if self.plan is not None and plan_id == self.plan.id else None

    def get_tile(self, tile_id: str) -> TileRecord | None:  # noqa: D102
        return self.tile if tile_id == self.tile.id else None

    def tile_data(self, tile_id: str) -> bytes | None:  # noqa: D102
        return self.data if tile_id == self.tile.id else None

    # -- stage cache ---------------------------------------------------------------------

    def cache_get(self, key: str) -> CacheRow | None:  # noqa: D102
        return self.rows.get(key)

    def cache_put(self, row: CacheRow) -> None:  # noqa: D102
        self.rows[row.key] = self.put[row.key] = row
        self.deleted.discard(row.key)

    def cache_delete(self, key: str) -> None:  # noqa: D102
        self.rows.pop(key, None)
        self.put.pop(key, None)
        self.deleted.add(key)

    # -- outcome -------------------------------------------------------------------------

    def update_progress(self, plan_id: str, lease: str, progress: dict[str, Any]) -> bool:  # noqa: D102
        if not self._mine(plan_id, lease):
            return False
        self.progress = progress
        return self.on_progress is None or self.on_progress(progress)

    def finish_done(  # noqa: D102
        self, plan_id: str, lease: str, result: PlanResult, progress: dict[str, Any]
    ) -> bool:
        if not self._mine(plan_id, lease):
            return False
        self.result, self.progress = result, progress
        return True

    def finish_failed(  # noqa: D102
        self,
        plan_id: str,
        lease: str,
        code: str,
        detail: str,
        progress: dict[str, Any] | None = None,
        hint: dict[str, Any] | None = None,
    ) -> bool:
        if not self._mine(plan_id, lease):
            return False
        self.failure = (code, detail, hint)
        if progress is not None:
            self.progress = progress
        return True


def worker_environ(name: str) -> str | None:
    """Return the Dask worker's environment variable `name` (run by ``Client.run``)."""
    return os.environ.get(name)


def run_plan_remote(job: RemoteJob, data: bytes, rows: dict[str, CacheRow]) -> RemoteOutcome:
    """Run one attempt of ``job.plan`` on this Dask worker and return what it produced.

    `data` is the tile's bytes and `rows` the cached stages the runner had for it (the
    runner passes both as futures; Dask hands the task their values).
    """
    from distributed import Event, get_worker

    worker = get_worker()
    stop = Event(job.stop_event)  # type: ignore[no-untyped-call]
    lease = job.spec.lease

    def on_progress(doc: dict[str, Any]) -> bool:
        message = {"plan_id": job.plan.id, "lease": lease, "progress": doc}
        try:
            worker.log_event(PROGRESS_TOPIC, message)
            stopped = stop.is_set()  # type: ignore[no-untyped-call]
        except Exception:  # the link to the scheduler is going: not this plan's fault
            stopped = False
        return not stopped

    store = RemoteStore(tile=job.tile, data=data, rows=rows, plan=job.plan, on_progress=on_progress)
    status = attempt(store, job.spec, limit_memory=False)
    return RemoteOutcome(
        status=status,
        result=store.result,
        failure=store.failure,
        progress=store.progress,
        cache_put=tuple(store.put.values()),
        cache_deleted=tuple(sorted(store.deleted)),
        worker=worker.address,
        pid=os.getpid(),
    )


def run_features_remote(
    job: RemoteFeatures, data: bytes, rows: dict[str, CacheRow]
) -> RemoteOutcome:
    """Return a tile's ridge/valley GeoJSON computed on this Dask worker.

    Raises what :func:`service.work.worker.run_features` raises.
    """
    from distributed import get_worker

    store = RemoteStore(tile=job.tile, data=data, rows=rows)
    text = guarded_features(store, job.spec, limit_memory=False)
    return RemoteOutcome(
        status="done",
        text=text,
        cache_put=tuple(store.put.values()),
        cache_deleted=tuple(sorted(store.deleted)),
        worker=get_worker().address,
        pid=os.getpid(),
    )
