"""Planning on a Dask cluster: the job runner's connection to a ``distributed`` scheduler.

With ``dask_scheduler`` set, :class:`~service.work.runner.JobRunner` submits plan
attempts and feature-line requests to the cluster through :class:`DaskExecutor` instead
of its local worker processes; ``replan --once`` runs a runner too, so it fans its plans
out the same way. The database stays on the API host and only the runner writes it:

- **Sent** from the API host once per tile, not per plan: a tile's bytes and the
  stage-cache rows a plan can reuse (mesh, lines, distance fields, sight grid,
  visibility, viewsheds), each scattered once (``Client.scatter``) and kept on the
  cluster while the runner holds its future (the last ``dask_tiles_held`` tiles); a
  worker that needs them copies them from the worker that has them, once. Per plan: the
  plan and tile records, a few kilobytes.
- **Received**: the attempt's :class:`~service.work.remote.RemoteOutcome` (result or
  failure, and the stage rows it computed, which the runner stores in the cache), and
  its progress as Dask events on :data:`~service.work.remote.PROGRESS_TOPIC`, which the
  runner writes to the plan row.

Failures: a worker that dies mid-plan is the scheduler's to handle (it runs the task
again on another worker, up to its ``allowed-failures``); when it gives up
(``KilledWorker``) the runner charges the plan one attempt, as for a local worker. If
the dead worker held the only copy of the tile's data (the scheduler's active memory
manager keeps one replica of scattered data), the scheduler cancels the task instead:
the executor sends the data again and resubmits, up to :data:`DATA_LOST_RETRIES` times,
then reports :class:`DataLostError` (charged like ``KilledWorker``). A lost
scheduler connection gives the plan back to the queue uncharged; the runner keeps
reconnecting and says why in ``GET /v1/health`` meanwhile.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import secrets
from collections import OrderedDict
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

from service.config import Settings, SettingsError, is_loopback
from service.storage.store import PlanRecord, Store, TileRecord
from service.work.remote import (
    PROGRESS_TOPIC,
    RemoteFeatures,
    RemoteJob,
    RemoteOutcome,
    run_features_remote,
    run_plan_remote,
    worker_environ,
)
from service.work.tiles import TileGoneError
from service.work.worker import FeatureSpec, JobSpec, feature_cache_keys, plan_cache_keys

if TYPE_CHECKING:
    from distributed import Client, Future, Security

log = logging.getLogger(__name__)

State = Literal["connecting", "connected", "unreachable"]

TRIM_VARIABLE = "MALLOC_TRIM_THRESHOLD_"
"""glibc's trim threshold; the Dask nanny sets it to 64 KiB in every worker by default,
which turns off glibc's adaptive mmap threshold: each large numpy temporary is then a
fresh mapping, page-faulted in and unmapped again (measured: 55x the page faults of a
plain process, the demo plan 1.5x to 1.9x slower)."""

ROWS_HELD_BYTES = 2 * 2**30
"""Cached stage rows kept on the cluster between plans, at most (least recently used go)."""

RECONNECT_S = 2.0
"""Pause between connection attempts, and between checks of a live connection."""


class DaskUnavailableError(Exception):
    """The Dask scheduler cannot be reached (or the connection was lost meanwhile)."""

    code = "dask_unavailable"


DATA_LOST_RETRIES = 2
"""Resubmissions of an attempt whose input data died with a worker."""


class DataLostError(Exception):
    """Workers kept dying with the attempt's input data on them; the plan is charged."""


class DaskMissingError(SettingsError):
    """``dask_scheduler`` is set but the ``distributed`` package is not installed."""


def security(settings: Settings) -> Security | None:
    """Return the TLS security of the scheduler connection (None for tcp://)."""
    from distributed import Security

    if settings.dask_tls_ca_file is None:
        return None
    return Security(
        tls_ca_file=str(settings.dask_tls_ca_file),
        tls_client_cert=str(settings.dask_tls_cert_file),
        tls_client_key=str(settings.dask_tls_key_file),
        require_encryption=True,
    )


def check_installed() -> None:
    """Raise :class:`DaskMissingError` unless ``distributed`` can be imported."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise DaskMissingError(
            "dask_scheduler is set but the 'distributed' package is missing: "
            "pip install 'ridgevalley[dask]'"
        ) from None


@dataclass
class _Held:
    """A tile's data on the cluster: its bytes and cached stage rows, as futures."""

    data: Future[Any]
    rows: dict[str, Future[Any]] = field(default_factory=dict)
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)


class DaskExecutor:
    """The runner's connection to a Dask scheduler, kept up in the background.

    Parameters
    ----------
    settings
        ``dask_scheduler`` and the ``dask_*`` settings.
    store
        The database; read for tiles and cache rows, written for progress.
    on_change
        Called when the connection comes up or goes down (the runner's wake-up).
    """

    def __init__(
        self,
        settings: Settings,
        store: Store,
        *,
        on_change: Callable[[], None],
        db: Callable[..., Awaitable[Any]] = asyncio.to_thread,
    ) -> None:
        assert settings.dask_scheduler is not None
        check_installed()
        self.settings, self.store, self.on_change = settings, store, on_change
        self._db = db  # runs a blocking call (the store's) off the event loop
        self.address: str = settings.dask_scheduler
        self.client: Client | None = None
        self.state: State = "connecting"
        self.detail: str | None = None
        self.workers = 0
        self.threads = 0
        self.memory_limits: list[int] = []
        self.sent_bytes = 0
        """Bytes scattered to the cluster so far (each tile and row once, to every worker)."""
        self._held: OrderedDict[str, _Held] = OrderedDict()
        self._row_sizes: OrderedDict[tuple[str, str], int] = OrderedDict()  # LRU of rows held
        self._tile_lock = asyncio.Lock()
        self._lost = asyncio.Event()  # set when the current connection goes down
        self._watch: asyncio.Task[None] | None = None
        self._pending: dict[str, tuple[str, dict[str, Any]]] = {}
        self._flushing: set[str] = set()
        self._flushers: set[asyncio.Future[None]] = set()
        self._inflight: dict[str, Future[Any]] = {}  # lease -> the attempt's future
        self._stopped: set[str] = set()  # leases we cancelled (their cancel is expected)
        self._checked: set[str] = set()  # workers whose settings were looked at
        self._scheduler_id: str | None = None  # the scheduler of the current connection
        self._live: set[str] = set()  # leases of attempts between submit and their end
        self._features: set[Future[Any]] = set()  # feature tasks on the cluster now
        self.advice: str | None = None

    # -- connection ----------------------------------------------------------------------

    async def start(self) -> None:
        """Start connecting (in the background: an unreachable scheduler does not block)."""
        self._watch = asyncio.create_task(self._keep_connected(), name="ridgevalley-dask")

    async def close(self) -> None:
        """Drop the connection (futures held on the cluster are released)."""
        if self._watch is not None:
            self._watch.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._watch
        await self._drop("the service is shutting down", state="unreachable")
        flushers = list(self._flushers)
        for task in flushers:
            task.cancel()
        await asyncio.gather(*flushers, return_exceptions=True)

    @property
    def connected(self) -> bool:
        """True while the scheduler answers."""
        return self.client is not None and self.state == "connected"

    @property
    def capacity(self) -> int:
        """Plan attempts the cluster can take now: its worker threads less feature tasks."""
        return max(0, self.threads - len(self._features)) if self.connected else 0

    def info(self) -> dict[str, Any]:
        """Describe the executor for ``GET /v1/health``."""
        return {
            "kind": "dask",
            "address": self.address,
            "state": self.state,
            "detail": self.detail,
            "workers": self.workers,
            "threads": self.threads,
            "worker_memory_limit_bytes": min(self.memory_limits) if self.memory_limits else None,
            "running": len(self._inflight),
            "tiles_held": len(self._held),
            "sent_bytes": self.sent_bytes,
            "fallback_local": self.settings.dask_fallback_local,
            "advice": self.advice,
        }

    async def _keep_connected(self) -> None:
        while True:
            try:
                if self.client is None:
                    await self._connect()
                else:
                    await self._refresh()
            except Exception:  # a bug must not end the reconnect loop: say it, go on
                log.exception("Dask scheduler %s: checking the connection failed", self.address)
                with contextlib.suppress(Exception):
                    await self._drop("checking the connection failed", state="unreachable")
            await asyncio.sleep(RECONNECT_S)

    async def _connect(self) -> None:
        from distributed import Client

        timeout_s = self.settings.dask_connect_timeout_s
        client = Client(
            self.address,
            asynchronous=True,
            security=security(self.settings),
            timeout=timeout_s,
            set_as_default=False,
        )
        try:
            await asyncio.wait_for(_opened(client), timeout_s + 5)
        except BaseException as exc:  # failed, or we are closing: a half-made client
            with contextlib.suppress(Exception):  # closes now, not in the garbage collector
                await asyncio.wait_for(client.close(), 5)
            if not isinstance(exc, Exception):
                raise
            # Any failure to connect: say it, and try again later.
            self._set_state("unreachable", f"cannot reach the Dask scheduler: {_reason(exc)}")
            return
        client.subscribe_topic(PROGRESS_TOPIC, self._on_progress)
        self.client = client
        self._lost = asyncio.Event()
        await self._refresh()

    async def _refresh(self) -> None:
        client = self.client
        assert client is not None
        try:
            if client.status != "running":
                raise ConnectionError(f"client is {client.status}")
            scheduler = client.scheduler
            assert scheduler is not None
            identity = await asyncio.wait_for(
                scheduler.identity(), self.settings.dask_connect_timeout_s
            )
        except Exception as exc:  # the connection is gone, whatever the exception says
            await self._drop(f"lost the Dask scheduler: {_reason(exc)}", state="unreachable")
            return
        scheduler_id = identity.get("id")
        if self._scheduler_id is not None and scheduler_id != self._scheduler_id:
            # The client reconnected by itself, to a scheduler that holds none of our
            # data, events or topic subscriptions: start over as after a lost link.
            await self._drop("the Dask scheduler restarted", state="connecting")
            return
        self._scheduler_id = scheduler_id
        workers = identity.get("workers", {})
        if set(workers) != self._checked:
            await self._check_workers(client, set(workers))
        self.workers = len(workers)
        exposed = _plaintext_workers(self.settings, workers)
        if exposed:
            await self._drop(
                f"refused: {len(exposed)} Dask worker(s) talk plain TCP outside loopback "
                f"({exposed[0]}); use tls:// or set dask_allow_plaintext",
                state="unreachable",
            )
            return
        self.threads = sum(int(w.get("nthreads", 0)) for w in workers.values())
        self.memory_limits = [
            int(w["memory_limit"]) for w in workers.values() if w.get("memory_limit")
        ]
        detail = None if self.threads else "the scheduler has no workers yet"
        self._set_state("connected", detail)

    async def _check_workers(self, client: Client, workers: set[str]) -> None:
        """Look for worker settings known to slow planning down; say so in :meth:`info`."""
        try:
            found = await asyncio.wait_for(
                client.run(worker_environ, TRIM_VARIABLE, workers=list(workers)),
                self.settings.dask_connect_timeout_s,
            )
        except Exception:  # a worker leaving meanwhile: look again at the next refresh
            return
        self._checked = workers
        trimmed = sorted(str(v) for v in found.values() if v is not None)
        self.advice = (
            f"{len(trimmed)} of {len(found)} Dask workers run with {TRIM_VARIABLE}="
            f"{trimmed[0]} (the Dask nanny's default), which makes planning about 1.5x "
            "slower (every large array is a fresh mapping); start them with the dask "
            "config distributed.nanny.pre-spawn-environ."
            f"{TRIM_VARIABLE}: null (see the README)"
            if trimmed
            else None
        )
        if self.advice:
            log.warning("%s", self.advice)

    async def _drop(self, detail: str, *, state: State) -> None:
        client, self.client = self.client, None
        self._checked = set()
        self._scheduler_id = None
        self._lost.set()
        self._held.clear()
        self._row_sizes.clear()
        self._inflight.clear()
        self.workers = self.threads = 0
        self._set_state(state, detail)
        if client is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(client.close(), 5)

    def _set_state(self, state: State, detail: str | None) -> None:
        changed = state != self.state
        self.state, self.detail = state, detail
        if changed:
            (log.info if state == "connected" else log.warning)(
                "Dask scheduler %s: %s%s", self.address, state, f" ({detail})" if detail else ""
            )
            self.on_change()

    # -- data on the cluster -------------------------------------------------------------

    async def _tile_data(self, client: Client, tile: TileRecord) -> _Held:
        async with self._tile_lock:  # two plans on a new tile send it once
            held = self._held.get(tile.id)
            if held is None:
                data = await self._db(self.store.tile_data, tile.id)
                if data is None:
                    raise TileGoneError(f"tile {tile.id} was deleted")
                future = await self._scatter(client, data)
                self.sent_bytes += len(data)
                held = self._held[tile.id] = _Held(future)
        self._held.move_to_end(tile.id)
        while len(self._held) > self.settings.dask_tiles_held:
            gone, _ = self._held.popitem(last=False)  # its futures are released with it
            self._forget_sizes(gone)
        return held

    async def _scatter(self, client: Client, value: Any) -> Future[Any]:
        """Send `value` to the cluster; any failure is the cluster's, not the plan's."""
        try:
            future: Future[Any] = await client.scatter(value, hash=False)
        except Exception as exc:  # no workers yet (TimeoutError), the link going down, ...
            raise DaskUnavailableError(
                f"could not send data to the Dask cluster: {_reason(exc)}"
            ) from exc
        return future

    async def _rows(
        self, client: Client, held: _Held, tile_id: str, keys: list[str]
    ) -> dict[str, Future[Any]]:
        async with held.lock:
            for key in keys:
                if key in held.rows:
                    self._row_sizes.move_to_end((tile_id, key))
                    continue
                row = await self._db(self.store.cache_get, key)
                if row is None or row.tile_id != tile_id:
                    continue
                held.rows[key] = await self._scatter(client, row)
                self._row_sizes[(tile_id, key)] = row.size_bytes
                self.sent_bytes += row.size_bytes
            rows = {key: held.rows[key] for key in keys if key in held.rows}
        self._trim_rows(keep=set(rows))
        return rows

    def _trim_rows(self, keep: set[str]) -> None:
        """Release the least recently used rows past :data:`ROWS_HELD_BYTES` (not `keep`)."""
        total = sum(self._row_sizes.values())
        for tile_id, key in list(self._row_sizes):
            if total <= ROWS_HELD_BYTES:
                break
            held = self._held.get(tile_id)
            if key in keep and held is not None:
                continue
            total -= self._row_sizes.pop((tile_id, key))
            if held is not None:
                held.rows.pop(key, None)

    def _store_rows(self, outcome: RemoteOutcome) -> None:
        """Write the rows an attempt computed, drop the ones it found bad (in a thread)."""
        for row in outcome.cache_put:
            self.store.cache_put(row)
        for key in outcome.cache_deleted:
            self.store.cache_delete(key)

    def _data_lost(self, tile_id: str, held: _Held, what: str) -> None:
        """Forget a tile's data on the cluster: a worker died with its only copy."""
        log.warning("%s: its task was cancelled, the tile's data died with a worker; "
                    "sending it again", what)  # fmt: skip
        if self._held.get(tile_id) is held:  # not a copy another plan has sent since
            del self._held[tile_id]
            self._forget_sizes(tile_id)

    def _forget_sizes(self, tile_id: str) -> None:
        for row in [k for k in self._row_sizes if k[0] == tile_id]:
            del self._row_sizes[row]

    def _forget_rows(self, tile_id: str, outcome: RemoteOutcome) -> None:
        held = self._held.get(tile_id)
        if held is not None:
            for key in outcome.cache_deleted:
                held.rows.pop(key, None)
                self._row_sizes.pop((tile_id, key), None)

    # -- jobs ----------------------------------------------------------------------------

    async def _await(self, future: Future[Any]) -> Any:
        """Wait for `future`, or raise :class:`DaskUnavailableError` if the link drops."""
        lost = self._lost

        async def value() -> Any:
            return await future

        result = asyncio.ensure_future(value())
        gone = asyncio.ensure_future(lost.wait())
        try:
            await asyncio.wait({result, gone}, return_when=asyncio.FIRST_COMPLETED)
        except BaseException:
            result.cancel()
            raise
        finally:
            gone.cancel()
        if not result.done():
            result.cancel()
            raise DaskUnavailableError(self.detail or "lost the Dask scheduler")
        return result.result()

    async def _scheduler_answers(self, client: Client) -> bool:
        """Return True if the scheduler still answers a moment later (only workers went).

        A cluster shutting down loses its workers first; a moment later its scheduler
        is gone too, and that is no reason to charge the plan.
        """
        await asyncio.sleep(RECONNECT_S)
        scheduler = client.scheduler
        if not self.connected or client.status != "running" or scheduler is None:
            return False
        try:
            await asyncio.wait_for(scheduler.identity(), self.settings.dask_connect_timeout_s)
        except Exception:
            return False
        return True

    def _client(self) -> Client:
        if self.client is None or not self.connected:
            raise DaskUnavailableError(self.detail or "the Dask scheduler is not connected")
        return self.client

    async def run_plan(self, plan: PlanRecord, tile: TileRecord, spec: JobSpec) -> RemoteOutcome:
        """Run one attempt on the cluster; store its cache rows; return its outcome.

        The caller stores the result or failure under the attempt's lease.

        Raises
        ------
        DaskUnavailableError
            No connection, or it was lost while the attempt ran (the plan is not at fault).
        distributed.KilledWorker
            Workers kept dying while running it (``allowed-failures`` of the scheduler).
        DataLostError
            Workers kept dying with its data, or none could take the data again.
        concurrent.futures.CancelledError
            It was stopped through :meth:`stop`.
        """
        client = self._client()
        keys = await self._db(plan_cache_keys, plan, tile)
        job = RemoteJob(spec=spec, plan=plan, tile=tile, stop_event=_stop_name(spec.lease))
        lease = spec.lease
        self._live.add(lease)
        try:
            outcome = await self._run(
                client, tile, keys, run_plan_remote, job, what=f"plan {plan.id}",
                key=f"ridgevalley-plan-{plan.id}-{lease[:8]}", lease=lease,
            )  # fmt: skip
        finally:
            self._live.discard(lease)
        return outcome

    async def run_features(self, spec: FeatureSpec, tile: TileRecord) -> str:
        """Return a tile's ridge/valley GeoJSON computed on the cluster (rows stored).

        Raises what :func:`service.work.worker.run_features` raises, and
        :class:`DaskUnavailableError`, :class:`DataLostError`.
        """
        client = self._client()
        keys = await self._db(feature_cache_keys, spec, tile)
        job = RemoteFeatures(spec=spec, tile=tile)
        outcome = await self._run(
            client, tile, keys, run_features_remote, job, what=f"features of tile {tile.id}",
            key=f"ridgevalley-features-{tile.id[:12]}-{secrets.token_hex(4)}", lease=None,
        )  # fmt: skip
        assert outcome.text is not None
        return outcome.text

    async def _run(
        self,
        client: Client,
        tile: TileRecord,
        keys: list[str],
        fn: Callable[..., RemoteOutcome],
        job: RemoteJob | RemoteFeatures,
        *,
        what: str,
        key: str,
        lease: str | None,
    ) -> RemoteOutcome:
        """Send the tile and its rows, run ``fn(job, data, rows)``, store its rows.

        Resubmits (with the data sent again) when the task was cancelled because a
        worker died with the data's only copy; an attempt stopped through
        :meth:`stop` re-raises the cancellation.
        """
        lost = 0  # times a worker died with this task's data
        for attempt in range(DATA_LOST_RETRIES + 1):
            try:
                held = await self._tile_data(client, tile)
                rows = await self._rows(client, held, tile.id, keys)
            except DaskUnavailableError as exc:
                if lost and await self._scheduler_answers(client):
                    # A worker died running it and none can take the data again (the
                    # only one is restarting, perhaps to die of this plan once more):
                    # charged as a death, so that a plan that kills workers ends.
                    raise DataLostError(
                        f"a worker died running {what} and no worker could take it again"
                    ) from exc
                raise
            future = client.submit(
                fn, job, held.data, rows, key=f"{key}-{attempt}", pure=False, retries=0
            )
            if lease is None:
                self._features.add(future)
            else:
                self._inflight[lease] = future
            try:
                outcome: RemoteOutcome = await self._await(future)
                break
            except concurrent.futures.CancelledError as exc:
                if lease is not None and lease in self._stopped:
                    raise
                if getattr(exc, "reason", None) == "scheduler-connection-lost" or (
                    client.status != "running"
                ):
                    raise DaskUnavailableError(f"lost the Dask scheduler: {exc}") from None
                self._data_lost(tile.id, held, what)
                lost += 1
            except asyncio.CancelledError:
                # The runner's deadline, or the service closing: stop it there too.
                if lease is not None:
                    await asyncio.shield(self.stop(lease))
                else:
                    with contextlib.suppress(Exception):
                        await asyncio.shield(asyncio.wait_for(client.cancel(future), 5))
                raise
            finally:
                if lease is None:
                    self._features.discard(future)
                else:
                    self._inflight.pop(lease, None)
        else:
            raise DataLostError(f"the cluster lost the data of {what} {attempt + 1} times")
        await self._db(self._store_rows, outcome)
        self._forget_rows(tile.id, outcome)
        return outcome

    async def stop(self, lease: str) -> None:
        """Ask the attempt under `lease` to stop, and release its task on the cluster."""
        from distributed import Event

        client = self.client
        if client is None or lease not in self._live:
            return  # ended already (its forget() may have run): nothing to stop or leak
        future = self._inflight.get(lease)
        self._stopped.add(lease)
        with contextlib.suppress(Exception):
            await asyncio.wait_for(Event(_stop_name(lease), client=client).set(), 5)
        if future is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(client.cancel(future), 5)

    async def forget(self, lease: str) -> None:
        """Drop the stop event of a finished attempt from the scheduler (if one was set)."""
        from distributed import Event

        if self.client is not None and lease in self._stopped:  # only a set event is kept
            with contextlib.suppress(Exception):
                await asyncio.wait_for(Event(_stop_name(lease), client=self.client).clear(), 5)
        self._stopped.discard(lease)

    # -- progress ------------------------------------------------------------------------

    def _on_progress(self, event: tuple[float, dict[str, Any]]) -> None:
        """Keep an attempt's latest progress; one writer per plan stores it in order."""
        _, message = event
        try:
            plan_id, lease, doc = message["plan_id"], message["lease"], message["progress"]
        except (TypeError, KeyError):
            return
        self._pending[plan_id] = (lease, doc)
        if plan_id not in self._flushing:
            self._flushing.add(plan_id)
            task = asyncio.ensure_future(self._flush(plan_id))
            self._flushers.add(task)
            task.add_done_callback(self._flushers.discard)

    async def _flush(self, plan_id: str) -> None:
        try:
            while plan_id in self._pending:
                lease, doc = self._pending.pop(plan_id)
                current = await self._db(self.store.update_progress, plan_id, lease, doc)
                if not current and lease in self._inflight:
                    await self.stop(lease)  # cancelled or re-queued meanwhile
        except Exception:
            log.exception("storing the progress of plan %s failed", plan_id)
        finally:
            self._flushing.discard(plan_id)


async def _opened(client: Client) -> None:
    """Await the client's connection (``wait_for`` needs a coroutine, not an awaitable)."""
    await client


def _plaintext_workers(settings: Settings, workers: dict[str, Any]) -> list[str]:
    """Return the worker addresses that plain TCP would reach outside loopback.

    A loopback scheduler address says nothing of its workers: they may join it over the
    network, and then tiles and code cross it unencrypted all the same.
    """
    if settings.dask_allow_plaintext:
        return []
    exposed = []
    for address in workers:
        scheme, _, rest = str(address).partition("://")
        if scheme != "tcp":
            continue
        if not is_loopback(rest.rsplit(":", 1)[0]):
            exposed.append(str(address))
    return exposed


def _stop_name(lease: str) -> str:
    return f"ridgevalley-stop-{lease}"


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__
