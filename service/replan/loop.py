"""The re-plan job: new terrain in, new revisions of the affected standing missions out.

One run (:func:`run_once`, behind ``ridgevalley replan --once`` and ``serve``'s interval
loop :func:`replan_loop`):

1. takes the ``replan`` lock (a lease row in SQLite; one runner at a time across the
   service and any cron/systemd runs), and renews it while it works;
2. re-queues plans of pending revisions whose worker died with an earlier runner;
3. ingests new files from the inbox folder; a file that fails to load is quarantined
   (recorded with its error code, moved to ``quarantine/`` beside an ``.error.txt``)
   and the others go on;
4. registers every tile not yet known as a terrain version (API uploads included);
5. for each standing mission, lets geography decide (``service.replan.standing.decide``)
   whether newer terrain supersedes its current tile, and queues the new revision;
6. waits for the plans, on the service's pool (``serve``) or on a pool of its own
   (``--once``) that claims only plans of pending revisions, and settles each revision
   with its change report;
7. posts the settled revisions to the operator's webhook, if one is configured.

Every step can be repeated: running twice changes nothing the second time, and a run
killed anywhere is completed by the next one (see ``service.replan.standing``).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import hashlib
import json
import logging
import secrets
import threading
import time
import urllib.error
import urllib.request
from collections.abc import AsyncIterator
from dataclasses import asdict
from pathlib import Path
from typing import Any, ClassVar

from planner import PlannerError
from service.config import Settings
from service.replan.standing import (
    REPLAN_LOCK,
    InboxFile,
    Revision,
    StandingStore,
    decide,
    queue_revision,
    settle,
)
from service.storage.store import PlanRecord, Store
from service.work.decode import UploadSpec, describe_upload
from service.work.runner import JobRunner, RunnerClosedError, ServiceBusyError
from service.work.tiles import Describe, ingest_tile
from service.work.worker import WorkerLimits

log = logging.getLogger(__name__)

IGNORED_SUFFIXES = (".part", ".tmp", ".partial", ".prj", ".txt", ".md", ".json", ".xml")
"""Inbox files that are never read as terrain: unfinished writes and sidecars."""

INGESTED_DIR, QUARANTINE_DIR = "ingested", "quarantine"


class LockLost(Exception):
    """Another runner took the re-plan lock (our lease ran out): stop at once."""

    code = "lock_lost"


class WebhookError(Exception):
    """The webhook did not accept the notification."""

    code = "webhook_failed"


# -- the pool of `replan --once` -----------------------------------------------------------


class ReplanQueueStore(Store):
    """A store whose job queue is only the plans of pending standing revisions.

    ``replan --once`` runs its own :class:`~service.work.runner.JobRunner` on this store, so
    that it never claims (or, when it stops, re-queues) plans of the running service:
    its recovery re-queues only the plans it claimed itself and orphans of dead workers.
    """

    def __init__(self, path: Path, *, busy_timeout_s: float = 30.0) -> None:
        super().__init__(path, busy_timeout_s=busy_timeout_s)
        self._claimed: dict[str, str] = {}  # plan id -> lease

    # a constant of this class, never user input
    QUEUE_FILTER: ClassVar[str] = (
        " AND id IN (SELECT plan_id FROM standing_revisions WHERE status = 'pending')"
    )

    def claim_next(self, lease: str) -> PlanRecord | None:
        """Claim the oldest queued plan of a pending standing revision."""
        plan = super().claim_next(lease)
        if plan is not None:
            self._claimed[plan.id] = lease
        return plan

    def recover_interrupted(self) -> list[str]:
        """Re-queue what this pool claimed and left running, and orphans of dead workers."""
        standing = StandingStore(self)
        ids = [p for p, lease in self._claimed.items() if standing.requeue(p, lease)]
        self._claimed.clear()
        return ids + standing.recover_orphans()


# -- the inbox -----------------------------------------------------------------------------


def _ignored(path: Path) -> bool:
    name = path.name.lower()
    return name.startswith(".") or name.endswith(IGNORED_SUFFIXES)


def _move(path: Path, folder: str) -> Path | None:
    """Move an inbox file into `folder` beside it (best effort: the database is the record)."""
    target_dir = path.parent / folder
    try:
        target_dir.mkdir(exist_ok=True)
        target = target_dir / path.name
        if target.exists():
            target = target_dir / f"{path.stem}-{secrets.token_hex(3)}{path.suffix}"
        path.replace(target)
        return target
    except OSError as exc:
        log.warning("cannot move %s to %s/: %s", path, folder, exc)
        return None


def _prj(path: Path) -> str | None:
    if path.suffix.lower() != ".asc":
        return None
    for sidecar in (path.with_suffix(".prj"), path.with_suffix(".PRJ")):
        if sidecar.is_file():
            return sidecar.read_text("utf-8", errors="replace")
    return None


def _sidecar_options(path: Path) -> dict[str, str | None]:
    """Read ``NAME.json`` beside an inbox file: ``{"crs": ..., "vertical_datum": ...}``.

    A DEM format that does not say its CRS or vertical datum (an ``.npz``, an ``.asc``
    without ``.prj``) gets them from there; missing keys are None.

    Raises
    ------
    ValueError
        If the sidecar exists but is not a JSON object of strings.
    """
    sidecar = path.with_name(path.name + ".json")
    if not sidecar.is_file():
        return {"crs": None, "vertical_datum": None}
    values = json.loads(sidecar.read_text("utf-8"))
    if not isinstance(values, dict) or not all(
        isinstance(values.get(k), str | None) for k in ("crs", "vertical_datum")
    ):
        raise ValueError(f'{sidecar.name}: want {{"crs": str, "vertical_datum": str}}')
    return {"crs": values.get("crs"), "vertical_datum": values.get("vertical_datum")}


def _error_code(exc: Exception) -> str:
    code = getattr(exc, "code", None)
    if isinstance(code, str):
        return code
    return "timeout" if isinstance(exc, TimeoutError) else "internal"


def _error_detail(exc: Exception) -> str:
    detail = getattr(exc, "detail", None)  # an HTTP error keeps its message there
    return str(detail if isinstance(detail, str) else exc) or type(exc).__name__


_NOT_THE_FILE = (
    ServiceBusyError,
    RunnerClosedError,
    asyncio.CancelledError,
    concurrent.futures.CancelledError,
)
"""Failures that say nothing about the file (the service was busy or stopping): a file
that meets one stays in the inbox for the next run instead of being quarantined."""


def scan_inbox(
    standing: StandingStore,
    inbox: Path,
    *,
    max_cells: int,
    describe: Describe | None = None,
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """Ingest the inbox's new terrain files; quarantine those that fail to load.

    A file is known by its bytes (sha256): one seen before is only moved out of the
    way again. Each file is handled on its own, so no failure stops the others.
    `describe` decodes a file (see :func:`service.work.tiles.ingest_tile`). A file the
    service could not decode because it was busy or stopping stays for the next run
    (listed in ``deferred``); once `stop` is set, the scan ends before the next file.
    """
    out: dict[str, Any] = {"ingested": [], "quarantined": [], "known": 0}
    if not inbox.is_dir():
        out["error"] = f"inbox {inbox} is not a folder"
        return out
    for path in sorted(p for p in inbox.iterdir() if p.is_file() and not _ignored(p)):
        if stop is not None and stop.is_set():
            out.setdefault("deferred", []).append(path.name)
            continue
        try:
            data = path.read_bytes()
        except OSError as exc:  # vanished or unreadable: try again next run
            log.warning("cannot read inbox file %s: %s", path, exc)
            continue
        sha = hashlib.sha256(data).hexdigest()
        seen = standing.inbox_file(sha)
        if seen is not None:
            out["known"] += 1
            _move(path, INGESTED_DIR if seen.status == "ingested" else QUARANTINE_DIR)
            continue
        try:
            if not data:
                raise PlannerError("the file is empty")
            options = _sidecar_options(path)
            tile, _ = ingest_tile(
                standing.store,
                data,
                name=path.name,
                crs=options["crs"],
                prj=_prj(path),
                vertical_datum=options["vertical_datum"],
                max_cells=max_cells,
                operator="inbox",
                describe=describe,
            )
        except _NOT_THE_FILE:
            out.setdefault("deferred", []).append(path.name)
            continue
        except Exception as exc:  # any failure to load quarantines this file only
            entry = InboxFile(
                sha256=sha,
                name=path.name,
                size_bytes=len(data),
                status="quarantined",
                tile_id=None,
                error_code="corrupt_file" if not data else _error_code(exc),
                error_detail=_error_detail(exc),
                seen_at=time.time(),
            )
            standing.record_inbox(entry)
            moved = _move(path, QUARANTINE_DIR)
            if moved is not None:
                with contextlib.suppress(OSError):
                    moved.with_name(moved.name + ".error.txt").write_text(
                        f"{entry.error_code}: {entry.error_detail}\n", encoding="utf-8"
                    )
            log.warning("quarantined %s: [%s] %s", path.name, entry.error_code, entry.error_detail)
            out["quarantined"].append(
                {"name": path.name, "code": entry.error_code, "detail": entry.error_detail}
            )
            continue
        # Register before recording: a crash in between re-ingests the same tile (a no-op).
        standing.register_terrain(tile, source="inbox", source_path=path.name)
        standing.record_inbox(
            InboxFile(sha, path.name, len(data), "ingested", tile.id, None, None, time.time())
        )
        _move(path, INGESTED_DIR)
        out["ingested"].append({"name": path.name, "tile_id": tile.id})
    return out


# -- the webhook ---------------------------------------------------------------------------


def revision_doc(revision: Revision) -> dict[str, Any]:
    """Return a revision as plain JSON (webhook payload and job output)."""
    doc = asdict(revision)
    doc["links"] = {
        "self": f"/v1/standing-missions/{revision.mission_id}/revisions/{revision.revision}",
        "plan": f"/v1/plans/{revision.plan_id}",
    }
    return doc


def post_webhook(url: str, payload: dict[str, Any], *, timeout_s: float) -> int:
    """POST `payload` as JSON to the operator's `url`; return the HTTP status.

    Raises
    ------
    WebhookError
        On a connection failure or a status outside 2xx.
    """
    body = json.dumps(payload, separators=(",", ":")).encode()
    request = urllib.request.Request(
        url,
        data=body,
        method="POST",
        headers={"Content-Type": "application/json", "User-Agent": "ridgevalley-replan"},
    )
    try:
        with urllib.request.urlopen(request, timeout=timeout_s) as response:
            status = int(response.status)
    except urllib.error.HTTPError as exc:
        raise WebhookError(f"webhook answered {exc.code}") from None
    except (urllib.error.URLError, OSError) as exc:
        raise WebhookError(f"webhook unreachable: {exc}") from None
    if not 200 <= status < 300:
        raise WebhookError(f"webhook answered {status}")
    return status


def _notify(
    standing: StandingStore, settings: Settings, run_id: str, quarantined: list[dict[str, Any]]
) -> dict[str, Any]:
    url = settings.replan_webhook_url
    if url is None:
        return {"configured": False}
    revisions = standing.unnotified()
    if not revisions and not quarantined:
        return {"configured": True, "sent": False}
    payload = {
        "event": "ridgevalley.replan",
        "run_id": run_id,
        "revisions": [revision_doc(r) for r in revisions],
        "quarantined": quarantined,
    }
    try:
        status = post_webhook(url, payload, timeout_s=settings.replan_webhook_timeout_s)
    except WebhookError as exc:
        # The revisions stay un-notified, so the next run sends them again.
        log.warning("re-plan webhook failed: %s", exc)
        return {"configured": True, "sent": False, "error": str(exc)}
    standing.mark_notified([(r.mission_id, r.revision) for r in revisions])
    return {"configured": True, "sent": True, "status": status, "revisions": len(revisions)}


# -- one run -------------------------------------------------------------------------------


def _prepare(
    standing: StandingStore,
    settings: Settings,
    run_id: str,
    report: dict[str, Any],
    describe: Describe | None = None,
    stop: threading.Event | None = None,
) -> None:
    """Run steps 2-5 of a run (blocking; runs in a thread)."""
    report["recovered_plans"] = standing.recover_orphans()
    if settings.terrain_inbox is not None:
        report["inbox"] = scan_inbox(
            standing,
            settings.terrain_inbox,
            max_cells=settings.max_dem_cells,
            describe=describe,
            stop=stop,
        )
    registered = []
    for tile in standing.unregistered_tiles():
        if standing.register_terrain(tile, source="api"):
            registered.append(tile.id)
    report["terrain_registered"] = registered
    report["settled"] = [
        _settled_doc(r) for r in settle(standing, tolerance_m=settings.replan_change_tolerance_m)
    ]
    versions = standing.terrain_versions()
    missions, _ = standing.list_missions(limit=1_000_000)
    for mission in missions:
        decision = decide(standing, mission, versions, buffer_m=settings.replan_corridor_buffer_m)
        report["skipped"].extend(decision.skipped)
        if decision.tile is None:
            continue
        try:
            revision, created = queue_revision(
                standing, mission, decision.tile, reason="new_terrain", run_id=run_id
            )
        except PlannerError as exc:
            report["skipped"].append(
                {"mission_id": mission.id, "tile_id": decision.tile.id, "reason": str(exc)}
            )
            continue
        if created:
            report["queued"].append(
                {
                    "mission_id": mission.id,
                    "revision": revision.revision,
                    "tile_id": revision.tile_id,
                    "plan_id": revision.plan_id,
                }
            )


def _settled_doc(revision: Revision) -> dict[str, Any]:
    return {
        "mission_id": revision.mission_id,
        "revision": revision.revision,
        "tile_id": revision.tile_id,
        "status": revision.status,
        "error_code": revision.error_code,
        "change": revision.change,
    }


async def _heartbeat(
    standing: StandingStore, holder: str, lease_s: float, lost: asyncio.Event
) -> None:
    while True:
        await asyncio.sleep(lease_s / 3)
        if not await asyncio.to_thread(standing.renew_lock, REPLAN_LOCK, holder, lease_s=lease_s):
            log.error("re-plan lock lost: another runner took it")
            lost.set()
            return


async def _wait(
    standing: StandingStore,
    settings: Settings,
    report: dict[str, Any],
    lost: asyncio.Event,
    jobs: JobRunner | None,
) -> bool:
    """Wait until no revision is pending, settling as plans finish; False on timeout."""
    deadline = time.monotonic() + settings.replan_timeout_s
    while True:
        if lost.is_set():
            raise LockLost("another runner took the re-plan lock")
        settled = await asyncio.to_thread(
            settle, standing, tolerance_m=settings.replan_change_tolerance_m
        )
        report["settled"].extend(_settled_doc(r) for r in settled)
        if not await asyncio.to_thread(standing.pending):
            return True
        if time.monotonic() > deadline:
            return False
        if jobs is not None:
            jobs.notify()
        await asyncio.sleep(settings.poll_interval_s)


def _decode_worker(jobs: JobRunner, settings: Settings) -> Describe:
    """Return a blocking `describe` that runs in the service's decode worker.

    Called from ``_prepare``'s thread, it hands the job to the event loop and waits, so
    an inbox file inside ``serve`` is decoded where uploads are: off the API process.
    """
    loop = asyncio.get_running_loop()

    def describe(data: bytes, options: dict[str, str | None]) -> dict[str, Any]:
        spec = UploadSpec(data=data, options=options, **WorkerLimits.of(settings))
        job = jobs.decode(describe_upload, spec, timeout_s=settings.decode_timeout_s)
        result: dict[str, Any] = asyncio.run_coroutine_threadsafe(job, loop).result()
        return result

    return describe


async def run_once(
    settings: Settings, store: Store, *, jobs: JobRunner | None = None
) -> dict[str, Any]:
    """Run the re-plan job once and return its report (also stored as the run's record).

    Parameters
    ----------
    settings : Settings
        Inbox, webhook, tolerances, lock lease, worker count.
    store : Store
        The migrated database.
    jobs : JobRunner, optional
        The service's running pool (``serve``). Without it the run starts a pool of
        ``settings.workers`` processes of its own while it has plans to wait for.

    Returns
    -------
    dict
        ``status`` is ``done``, ``incomplete`` (plans still pending at the time limit:
        the next run settles them), ``locked`` (another runner holds the lock; nothing
        was done) or ``failed``.
    """
    standing = StandingStore(store)
    holder = secrets.token_hex(12)
    lease_s = settings.replan_lock_lease_s
    if not await asyncio.to_thread(standing.acquire_lock, REPLAN_LOCK, holder, lease_s=lease_s):
        return {"status": "locked", "lock": standing.lock_holder(REPLAN_LOCK)}
    run = await asyncio.to_thread(standing.start_run)
    report: dict[str, Any] = {
        "run_id": run.id,
        "status": "failed",
        "queued": [],
        "skipped": [],
        "settled": [],
    }
    lost = asyncio.Event()
    heartbeat = asyncio.create_task(_heartbeat(standing, holder, lease_s, lost))
    status = "failed"
    try:
        describe = None if jobs is None else _decode_worker(jobs, settings)
        stop = threading.Event()  # a cancelled run's thread goes on: tell it to stop
        try:
            await asyncio.to_thread(_prepare, standing, settings, run.id, report, describe, stop)
        finally:
            stop.set()
        if lost.is_set():
            raise LockLost("another runner took the re-plan lock")
        complete = True
        if await asyncio.to_thread(standing.pending):
            if jobs is not None:
                jobs.notify()
                complete = await _wait(standing, settings, report, lost, jobs)
            else:
                pool_store = ReplanQueueStore(store.path, busy_timeout_s=store.busy_timeout_s)
                try:
                    async with JobRunner(settings, pool_store) as own:
                        own.notify()
                        complete = await _wait(standing, settings, report, lost, own)
                finally:
                    pool_store.close()
        quarantined = report.get("inbox", {}).get("quarantined", [])
        report["webhook"] = await asyncio.to_thread(
            _notify, standing, settings, run.id, quarantined
        )
        status = "done" if complete else "incomplete"
    except asyncio.CancelledError:
        status = "interrupted"
        raise
    except LockLost as exc:
        report["error"] = {"code": exc.code, "detail": str(exc)}
    except Exception:
        log.exception("re-plan run %s failed", run.id)
        report["error"] = {"code": "internal", "detail": "the re-plan run failed; it is logged"}
    finally:
        heartbeat.cancel()
        report["status"] = status
        # Synchronous on purpose: these two writes must happen even while cancelled.
        try:
            standing.finish_run(run.id, status, report)
        finally:  # whatever happened to the record, the next run must not wait for a lease
            if not lost.is_set():
                standing.release_lock(REPLAN_LOCK, holder)
    return report


@contextlib.asynccontextmanager
async def replan_loop(
    settings: Settings, store: Store, jobs: JobRunner
) -> AsyncIterator[asyncio.Task[None] | None]:
    """Run the re-plan job every ``settings.replan_interval_s`` while the block runs.

    Does nothing when the interval is not set. The lock keeps it from overlapping a
    cron run; a failed run is logged and the next one tries again.
    """
    interval = settings.replan_interval_s
    if interval is None:
        yield None
        return

    async def loop() -> None:
        while True:
            try:
                report = await run_once(settings, store, jobs=jobs)
                log.info(
                    "re-plan run %s: %s, %d queued, %d settled",
                    report.get("run_id"),
                    report["status"],
                    len(report.get("queued", [])),
                    len(report.get("settled", [])),
                )
            except asyncio.CancelledError:
                raise
            except Exception:
                log.exception("re-plan run failed")
            await asyncio.sleep(interval)

    task = asyncio.create_task(loop(), name="ridgevalley-replan")
    try:
        yield task
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
