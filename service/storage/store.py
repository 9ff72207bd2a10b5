"""The SQLite repository: tiles, plans (the durable job queue), results and the stage cache.

One database file, shared by the API process and every worker process:

- WAL journal, so readers never wait for the writer and the writer never waits for
  readers; ``busy_timeout`` makes a second writer wait its turn instead of failing.
- Every write runs in ``BEGIN IMMEDIATE``: the write lock is taken at the start of the
  transaction, never upgraded from a read lock halfway through. An upgrade that collides
  with another writer fails at once with "database is locked" whatever the busy timeout
  (SQLite cannot wait there without risking deadlock), so no transaction here ever needs
  one.
- One connection per thread (connections are not shared between threads), opened lazily.
- Schema changes are the numbered files of the ``migrations`` package, applied in order
  by :meth:`Store.migrate`, each in its own transaction together with
  ``PRAGMA user_version``.

Plans carry a *lease*: a random token set when a worker claims the plan. A worker writes
progress and results only while its lease is current, so a worker orphaned by a service
restart (its plan re-queued and claimed again) can never overwrite the new attempt.
"""

from __future__ import annotations

import json
import re
import sqlite3
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar, Literal, Protocol

PlanStatus = Literal["queued", "running", "done", "failed"]
ACTIVE: tuple[PlanStatus, ...] = ("queued", "running")

_MIGRATION_NAME = re.compile(r"^(\d{4})_[a-z0-9_]+\.sql$")


class StoreError(Exception):
    """Base of repository failures that clients may see; ``code`` is stable."""

    code = "store_error"


class SchemaTooNewError(StoreError):
    """The database was migrated by a newer ridgevalley than this one."""

    code = "schema_too_new"


class TileInUseError(StoreError):
    """A tile cannot be deleted while plans on it are queued or running."""

    code = "tile_in_use"


@dataclass(frozen=True)
class Migration:
    """One numbered schema migration file."""

    version: int
    name: str
    sql: str


def load_migrations(package: str = "migrations") -> list[Migration]:
    """Return the migrations shipped in `package`, ordered, checked for gaps and duplicates."""
    found: list[Migration] = []
    for entry in resources.files(package).iterdir():
        match = _MIGRATION_NAME.match(entry.name)
        if match:
            found.append(Migration(int(match.group(1)), entry.name, entry.read_text("utf-8")))
    found.sort(key=lambda m: m.version)
    for expected, migration in enumerate(found, start=1):
        if migration.version != expected:
            raise StoreError(f"migrations must be numbered 0001, 0002, ...: found {migration.name}")
    return found


def split_sql(script: str) -> list[str]:
    """Split a migration script into complete statements (comments and blanks dropped).

    ``sqlite3.executescript`` would commit any open transaction first, so migrations run
    statement by statement inside their own transaction instead.
    """
    statements: list[str] = []
    pending = ""
    for line in script.splitlines(keepends=True):
        if not pending and (not line.strip() or line.lstrip().startswith("--")):
            continue
        pending += line
        if sqlite3.complete_statement(pending):
            statements.append(pending.strip())
            pending = ""
    if pending.strip():
        raise StoreError(f"incomplete SQL statement in migration: {pending.strip()[:60]}")
    return statements


# -- records -----------------------------------------------------------------------------


@dataclass(frozen=True)
class TileRecord:
    """A stored terrain tile (its bytes are read separately with :meth:`Store.tile_data`)."""

    id: str
    content_sha256: str
    name: str
    read_options: dict[str, Any]
    metadata: dict[str, Any]
    size_bytes: int
    created_at: float
    created_by: str | None


@dataclass(frozen=True)
class PlanRecord:
    """A plan and its job state."""

    id: str
    request_key: str
    tile_id: str
    request: dict[str, Any]
    status: PlanStatus
    progress: dict[str, Any]
    attempts: int
    lease: str | None
    worker_pid: int | None
    error_code: str | None
    error_detail: str | None
    created_at: float
    started_at: float | None
    finished_at: float | None
    updated_at: float
    created_by: str | None
    error_hint: dict[str, Any] | None = None


@dataclass(frozen=True)
class PlanResult:
    """What a successful plan produced."""

    plan_id: str
    summary: dict[str, Any]
    path_geojson: str
    missions: tuple[dict[str, Any], ...]
    """The route's missions (``codec.mission_to_dict``): one, or consecutive parts; none
    when the path could not become a mission (then `mission_error` says why)."""
    mission_error: dict[str, str] | None
    fence: list[dict[str, Any]] | None = None
    """The geofence items sent with the missions (``codec.item_to_dict``), if any."""
    rally: list[dict[str, Any]] | None = None
    """The rally point items sent with the missions (``codec.item_to_dict``), if any."""


@dataclass(frozen=True)
class CacheRow:
    """One stage-cache entry as stored."""

    key: str
    stage: str
    tile_id: str
    algorithm_version: str
    codec_version: int
    checksum: str
    size_bytes: int
    payload: bytes


class CacheStore(Protocol):
    """What the stage cache needs of a store (:class:`Store`, or a Dask worker's stand-in)."""

    def cache_get(self, key: str) -> CacheRow | None: ...  # noqa: D102
    def cache_put(self, row: CacheRow) -> None: ...  # noqa: D102
    def cache_delete(self, key: str) -> None: ...  # noqa: D102


class PlanStore(CacheStore, Protocol):
    """What one plan attempt needs of a store.

    :class:`Store` on the API host; on a Dask worker, which never sees the database,
    :class:`service.work.remote.RemoteStore` serves the same calls from what the runner
    sent and keeps what the attempt wrote for the runner to store.
    """

    def set_worker(self, plan_id: str, lease: str, pid: int) -> bool: ...  # noqa: D102
    def get_plan(self, plan_id: str) -> PlanRecord | None: ...  # noqa: D102
    def get_tile(self, tile_id: str) -> TileRecord | None: ...  # noqa: D102
    def tile_data(self, tile_id: str) -> bytes | None: ...  # noqa: D102
    def update_progress(self, plan_id: str, lease: str, progress: dict[str, Any]) -> bool: ...  # noqa: D102
    def finish_done(  # noqa: D102
        self, plan_id: str, lease: str, result: PlanResult, progress: dict[str, Any]
    ) -> bool: ...
    def finish_failed(  # noqa: D102
        self,
        plan_id: str,
        lease: str,
        code: str,
        detail: str,
        progress: dict[str, Any] | None = None,
        hint: dict[str, Any] | None = None,
    ) -> bool: ...


def _tile(row: sqlite3.Row) -> TileRecord:
    return TileRecord(
        id=row["id"],
        content_sha256=row["content_sha256"],
        name=row["name"],
        read_options=json.loads(row["read_options"]),
        metadata=json.loads(row["metadata"]),
        size_bytes=row["size_bytes"],
        created_at=row["created_at"],
        created_by=row["created_by"],
    )


def _plan(row: sqlite3.Row) -> PlanRecord:
    return PlanRecord(
        id=row["id"],
        request_key=row["request_key"],
        tile_id=row["tile_id"],
        request=json.loads(row["request"]),
        status=row["status"],
        progress=json.loads(row["progress"]),
        attempts=row["attempts"],
        lease=row["lease"],
        worker_pid=row["worker_pid"],
        error_code=row["error_code"],
        error_detail=row["error_detail"],
        created_at=row["created_at"],
        started_at=row["started_at"],
        finished_at=row["finished_at"],
        updated_at=row["updated_at"],
        created_by=row["created_by"],
        error_hint=json.loads(row["error_hint"]) if row["error_hint"] else None,
    )


def _missions(text: str | None) -> tuple[dict[str, Any], ...]:
    """Read the ``mission`` column's parts.

    The column holds ``{"parts", "fence"}``; older rows a list of parts, or one mission.
    """
    if text is None:
        return ()
    value = json.loads(text)
    if isinstance(value, dict) and "parts" in value:
        return tuple(value["parts"])
    return tuple(value) if isinstance(value, list) else (value,)


def _extra(text: str | None, key: str) -> list[dict[str, Any]] | None:
    """Read the ``mission`` column's fence or rally items (None: none, or an older row)."""
    if text is None:
        return None
    value = json.loads(text)
    return value.get(key) if isinstance(value, dict) and "parts" in value else None


def _dumps(value: Any) -> str:
    # NaN is allowed: MAVLink "keep yaw" params are NaN and must round-trip.
    return json.dumps(value, separators=(",", ":"), allow_nan=True)


class Store:
    """The repository over one SQLite file; safe to use from many threads and processes.

    Parameters
    ----------
    path : Path
        The database file (created with its folder if missing).
    busy_timeout_s : float
        How long a writer waits for another writer before giving up.
    """

    QUEUE_FILTER: ClassVar[str] = ""
    """Extra SQL condition on the plans :meth:`claim_next` may take (subclasses narrow it)."""

    def __init__(self, path: Path, *, busy_timeout_s: float = 30.0) -> None:
        self.path = Path(path)
        self.busy_timeout_s = busy_timeout_s
        self._local = threading.local()
        self._all: list[sqlite3.Connection] = []
        self._lock = threading.Lock()
        self.path.parent.mkdir(parents=True, exist_ok=True)

    @classmethod
    @contextmanager
    def open(cls, path: Path, *, busy_timeout_s: float = 30.0) -> Iterator[Store]:
        """Open the store for a ``with`` block and close every connection after it."""
        store = cls(path, busy_timeout_s=busy_timeout_s)
        try:
            yield store
        finally:
            store.close()

    # -- connections and transactions --------------------------------------------------

    def _conn(self) -> sqlite3.Connection:
        conn: sqlite3.Connection | None = getattr(self._local, "conn", None)
        if conn is None:
            # isolation_level=None: no implicit transactions; `write()` opens them itself.
            conn = sqlite3.connect(
                self.path,
                timeout=self.busy_timeout_s,
                isolation_level=None,
                check_same_thread=False,  # closed from `close()`; used by one thread only
            )
            conn.row_factory = sqlite3.Row
            conn.execute(f"PRAGMA busy_timeout = {int(self.busy_timeout_s * 1000)}")
            conn.execute("PRAGMA journal_mode = WAL")
            # NORMAL is durable in WAL mode against process crashes (kill -9); an OS crash
            # may lose the last commits but never corrupts the file.
            conn.execute("PRAGMA synchronous = NORMAL")
            conn.execute("PRAGMA foreign_keys = ON")
            self._local.conn = conn
            with self._lock:
                self._all.append(conn)
        return conn

    @contextmanager
    def write(self) -> Iterator[sqlite3.Connection]:
        """Run a block in one ``BEGIN IMMEDIATE`` transaction (committed unless it raises)."""
        conn = self._conn()
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield conn
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    def read(self) -> sqlite3.Connection:
        """Return the thread's connection for single reads (each statement is its own snapshot)."""
        return self._conn()

    @contextmanager
    def snapshot(self) -> Iterator[sqlite3.Connection]:
        """Run several reads against one consistent snapshot."""
        conn = self._conn()
        conn.execute("BEGIN")
        try:
            yield conn
        finally:
            conn.execute("COMMIT")

    def close(self) -> None:
        """Close every connection this store opened (in any thread)."""
        with self._lock:
            for conn in self._all:
                conn.close()
            self._all.clear()
        self._local = threading.local()

    # -- schema ------------------------------------------------------------------------

    def schema_version(self) -> int:
        """``PRAGMA user_version``: the number of the last migration applied."""
        return int(self.read().execute("PRAGMA user_version").fetchone()[0])

    def migrate(self, migrations: list[Migration] | None = None) -> int:
        """Apply the migrations above the database's version, in order; return the version.

        Each migration and its ``PRAGMA user_version`` commit together, so a failure leaves
        the database at the previous version. Safe to run from several processes at once.

        Raises
        ------
        SchemaTooNewError
            If the database is at a version this code does not know.
        """
        migrations = load_migrations() if migrations is None else migrations
        latest = migrations[-1].version if migrations else 0
        for migration in migrations:
            with self.write() as conn:
                current = int(conn.execute("PRAGMA user_version").fetchone()[0])
                if current > latest:
                    raise SchemaTooNewError(
                        f"database {self.path} is at schema version {current}, newer than "
                        f"this ridgevalley knows ({latest}); upgrade ridgevalley"
                    )
                if migration.version <= current:
                    continue
                for statement in split_sql(migration.sql):
                    conn.execute(statement)
                conn.execute(f"PRAGMA user_version = {migration.version:d}")
        version = self.schema_version()
        if version > latest:
            raise SchemaTooNewError(
                f"database {self.path} is at schema version {version}, newer than this "
                f"ridgevalley knows ({latest}); upgrade ridgevalley"
            )
        return version

    # -- tiles -------------------------------------------------------------------------

    def put_tile(self, tile: TileRecord, data: bytes) -> tuple[TileRecord, bool]:
        """Store a tile and its bytes unless a tile with its id exists.

        Returns
        -------
        (TileRecord, bool)
            The stored tile (the existing one for a duplicate) and whether it is new.
        """
        with self.write() as conn:
            row = conn.execute("SELECT * FROM tiles WHERE id = ?", (tile.id,)).fetchone()
            if row is not None:
                return _tile(row), False
            conn.execute(
                "INSERT OR IGNORE INTO blobs (sha256, size_bytes, data) VALUES (?, ?, ?)",
                (tile.content_sha256, len(data), data),
            )
            conn.execute(
                "INSERT INTO tiles (id, content_sha256, name, read_options, metadata,"
                " size_bytes, created_at, created_by) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    tile.id,
                    tile.content_sha256,
                    tile.name,
                    _dumps(tile.read_options),
                    _dumps(tile.metadata),
                    tile.size_bytes,
                    tile.created_at,
                    tile.created_by,
                ),
            )
        return tile, True

    def get_tile(self, tile_id: str) -> TileRecord | None:
        """Return the tile or None."""
        row = self.read().execute("SELECT * FROM tiles WHERE id = ?", (tile_id,)).fetchone()
        return None if row is None else _tile(row)

    def rename_tile(self, tile_id: str, name: str) -> TileRecord | None:
        """Give a tile a new display name (how it is read stays as uploaded); None if absent."""
        with self.write() as conn:
            conn.execute("UPDATE tiles SET name = ? WHERE id = ?", (name, tile_id))
            row = conn.execute("SELECT * FROM tiles WHERE id = ?", (tile_id,)).fetchone()
        return None if row is None else _tile(row)

    def list_tiles(self, *, limit: int = 100, offset: int = 0) -> tuple[list[TileRecord], int]:
        """Return a page of tiles, newest first, and the total count."""
        with self.snapshot() as conn:
            rows = conn.execute(
                "SELECT * FROM tiles ORDER BY created_at DESC, id LIMIT ? OFFSET ?",
                (limit, offset),
            ).fetchall()
            total = int(conn.execute("SELECT COUNT(*) FROM tiles").fetchone()[0])
        return [_tile(r) for r in rows], total

    def tile_data(self, tile_id: str) -> bytes | None:
        """Return the tile's file bytes or None."""
        row = (
            self.read()
            .execute(
                "SELECT b.data FROM tiles t JOIN blobs b ON b.sha256 = t.content_sha256"
                " WHERE t.id = ?",
                (tile_id,),
            )
            .fetchone()
        )
        return None if row is None else bytes(row[0])

    def delete_tile(self, tile_id: str) -> bool:
        """Delete a tile, its cache entries and (if unshared) its bytes.

        Finished plans on the tile keep their results. Returns False if there was no tile.

        Raises
        ------
        TileInUseError
            If plans on it are queued or running.
        """
        with self.write() as conn:
            row = conn.execute(
                "SELECT content_sha256 FROM tiles WHERE id = ?", (tile_id,)
            ).fetchone()
            if row is None:
                return False
            active = conn.execute(
                "SELECT COUNT(*) FROM plans WHERE tile_id = ? AND status IN ('queued', 'running')",
                (tile_id,),
            ).fetchone()[0]
            if active:
                raise TileInUseError(
                    f"tile {tile_id} has {active} queued or running plan(s); try again later"
                )
            conn.execute("DELETE FROM tiles WHERE id = ?", (tile_id,))
            conn.execute("DELETE FROM stage_cache WHERE tile_id = ?", (tile_id,))
            conn.execute(
                "DELETE FROM blobs WHERE sha256 = ?"
                " AND NOT EXISTS (SELECT 1 FROM tiles WHERE content_sha256 = ?)",
                (row[0], row[0]),
            )
        return True

    # -- plans -------------------------------------------------------------------------

    def create_plan(
        self,
        *,
        plan_id: str,
        request_key: str,
        tile_id: str,
        request: dict[str, Any],
        created_by: str | None,
        retry_codes: tuple[str, ...] = (),
    ) -> tuple[PlanRecord, bool]:
        """Queue a plan unless the same request exists; return it and whether it was queued.

        An existing plan that failed with one of `retry_codes` (failures that say nothing
        about the request, e.g. a lost worker) is queued again with fresh attempts.
        """
        now = time.time()
        with self.write() as conn:
            row = conn.execute("SELECT * FROM plans WHERE id = ?", (plan_id,)).fetchone()
            if row is None:
                conn.execute(
                    "INSERT INTO plans (id, request_key, tile_id, request, status, created_at,"
                    " updated_at, created_by) VALUES (?, ?, ?, ?, 'queued', ?, ?, ?)",
                    (plan_id, request_key, tile_id, _dumps(request), now, now, created_by),
                )
                created = True
            elif row["status"] == "failed" and row["error_code"] in retry_codes:
                conn.execute(
                    "UPDATE plans SET status = 'queued', attempts = 0, lease = NULL,"
                    " worker_pid = NULL, error_code = NULL, error_detail = NULL, error_hint = NULL,"
                    " progress = '{}',"
                    " started_at = NULL, finished_at = NULL, updated_at = ? WHERE id = ?",
                    (now, plan_id),
                )
                created = True
            else:
                created = False
            plan = _plan(conn.execute("SELECT * FROM plans WHERE id = ?", (plan_id,)).fetchone())
        return plan, created

    def get_plan(self, plan_id: str) -> PlanRecord | None:
        """Return the plan or None."""
        row = self.read().execute("SELECT * FROM plans WHERE id = ?", (plan_id,)).fetchone()
        return None if row is None else _plan(row)

    def list_plans(
        self, *, status: PlanStatus | None = None, limit: int = 100, offset: int = 0
    ) -> tuple[list[PlanRecord], int]:
        """Return a page of plans, newest first, optionally of one status, and the total."""
        where, args = ("WHERE status = ?", (status,)) if status else ("", ())
        with self.snapshot() as conn:
            rows = conn.execute(
                f"SELECT * FROM plans {where} ORDER BY created_at DESC, id LIMIT ? OFFSET ?",
                (*args, limit, offset),
            ).fetchall()
            total = int(conn.execute(f"SELECT COUNT(*) FROM plans {where}", args).fetchone()[0])
        return [_plan(r) for r in rows], total

    def count_by_status(self) -> dict[str, int]:
        """Return ``{status: count}`` over all plans."""
        rows = self.read().execute("SELECT status, COUNT(*) FROM plans GROUP BY status")
        return {str(status): int(n) for status, n in rows}

    def claim_next(self, lease: str) -> PlanRecord | None:
        """Mark the oldest queued plan running under `lease` and return it (None: queue empty)."""
        now = time.time()
        with self.write() as conn:
            row = conn.execute(
                "SELECT id FROM plans WHERE status = 'queued'"
                + self.QUEUE_FILTER
                + " ORDER BY created_at, id LIMIT 1"
            ).fetchone()
            if row is None:
                return None
            conn.execute(
                "UPDATE plans SET status = 'running', lease = ?, attempts = attempts + 1,"
                " worker_pid = NULL, started_at = ?, updated_at = ?, progress = '{}'"
                " WHERE id = ?",
                (lease, now, now, row["id"]),
            )
            return _plan(conn.execute("SELECT * FROM plans WHERE id = ?", (row["id"],)).fetchone())

    def set_worker(self, plan_id: str, lease: str, pid: int) -> bool:
        """Record which process runs the plan; False if the lease is no longer current."""
        with self.write() as conn:
            cur = conn.execute(
                "UPDATE plans SET worker_pid = ?, updated_at = ? WHERE id = ? AND lease = ?"
                " AND status = 'running'",
                (pid, time.time(), plan_id, lease),
            )
            return cur.rowcount == 1

    def update_progress(self, plan_id: str, lease: str, progress: dict[str, Any]) -> bool:
        """Store the plan's progress; False if the lease is no longer current."""
        with self.write() as conn:
            cur = conn.execute(
                "UPDATE plans SET progress = ?, updated_at = ? WHERE id = ? AND lease = ?"
                " AND status = 'running'",
                (_dumps(progress), time.time(), plan_id, lease),
            )
            return cur.rowcount == 1

    def finish_done(
        self, plan_id: str, lease: str, result: PlanResult, progress: dict[str, Any]
    ) -> bool:
        """Store the result and mark the plan done; False if the lease is no longer current."""
        now = time.time()
        with self.write() as conn:
            cur = conn.execute(
                "UPDATE plans SET status = 'done', progress = ?, finished_at = ?, updated_at = ?,"
                " lease = NULL, worker_pid = NULL"
                " WHERE id = ? AND lease = ? AND status = 'running'",
                (_dumps(progress), now, now, plan_id, lease),
            )
            if cur.rowcount != 1:
                return False
            conn.execute(
                "INSERT OR REPLACE INTO plan_results (plan_id, summary, path_geojson, mission,"
                " mission_error) VALUES (?, ?, ?, ?, ?)",
                (
                    plan_id,
                    _dumps(result.summary),
                    result.path_geojson,
                    _dumps(
                        {
                            "parts": list(result.missions),
                            "fence": result.fence,
                            "rally": result.rally,
                        }
                    )
                    if result.missions
                    else None,
                    None if result.mission_error is None else _dumps(result.mission_error),
                ),
            )
        return True

    def finish_failed(
        self,
        plan_id: str,
        lease: str,
        code: str,
        detail: str,
        progress: dict[str, Any] | None = None,
        hint: dict[str, Any] | None = None,
    ) -> bool:
        """Mark the plan failed with a stable code; False if the lease is no longer current.

        `hint`: what the client may try next (e.g. ``{"connecting_slope_deg": 31.2}``).
        """
        now = time.time()
        with self.write() as conn:
            if progress is not None:
                conn.execute(
                    "UPDATE plans SET progress = ? WHERE id = ? AND lease = ?",
                    (_dumps(progress), plan_id, lease),
                )
            cur = conn.execute(
                "UPDATE plans SET status = 'failed', error_code = ?, error_detail = ?,"
                " error_hint = ?, finished_at = ?, updated_at = ?, lease = NULL,"
                " worker_pid = NULL WHERE id = ? AND lease = ? AND status = 'running'",
                (code, detail, _dumps(hint) if hint else None, now, now, plan_id, lease),
            )
            return cur.rowcount == 1

    def cancel_plan(self, plan_id: str, detail: str) -> bool:
        """Fail a queued or running plan with code ``cancelled``; False if it had finished.

        Its lease is dropped, so a worker still computing it stops at its next progress
        check (it finds the lease gone) and its result is never stored.
        """
        now = time.time()
        with self.write() as conn:
            cur = conn.execute(
                "UPDATE plans SET status = 'failed', error_code = 'cancelled', error_detail = ?,"
                " finished_at = ?, updated_at = ?, lease = NULL, worker_pid = NULL"
                " WHERE id = ? AND status IN ('queued', 'running')",
                (detail, now, now, plan_id),
            )
            return cur.rowcount == 1

    def count_unfinished(self, created_by: str | None = None) -> int:
        """Return how many plans are queued or running (of one operator when given)."""
        sql = "SELECT COUNT(*) FROM plans WHERE status IN ('queued', 'running')"
        args: tuple[Any, ...] = ()
        if created_by is not None:
            sql += " AND created_by = ?"
            args = (created_by,)
        return int(self.read().execute(sql, args).fetchone()[0])

    def worker_lost(
        self, plan_id: str, lease: str, *, max_attempts: int, code: str, detail: str
    ) -> PlanStatus | None:
        """Handle a worker that died mid-plan: queue the plan again, or fail it at the limit.

        Returns the new status, or None if the lease was no longer current.
        """
        now = time.time()
        with self.write() as conn:
            row = conn.execute(
                "SELECT attempts FROM plans WHERE id = ? AND lease = ? AND status = 'running'",
                (plan_id, lease),
            ).fetchone()
            if row is None:
                return None
            if row["attempts"] >= max_attempts:
                conn.execute(
                    "UPDATE plans SET status = 'failed', error_code = ?, error_detail = ?,"
                    " finished_at = ?, updated_at = ?, lease = NULL, worker_pid = NULL"
                    " WHERE id = ?",
                    (code, detail, now, now, plan_id),
                )
                return "failed"
            conn.execute(
                "UPDATE plans SET status = 'queued', lease = NULL, worker_pid = NULL,"
                " updated_at = ? WHERE id = ?",
                (now, plan_id),
            )
            return "queued"

    def requeue_running(self, plan_id: str, lease: str) -> bool:
        """Queue a running plan again if `lease` is still its lease, not charging the attempt.

        For a claimer that gives a plan back unrun (a re-plan run stopped early, an orphan
        whose worker died with its runner). Returns False if the lease was no longer current.
        """
        with self.write() as conn:
            cur = conn.execute(
                "UPDATE plans SET status = 'queued', lease = NULL, worker_pid = NULL,"
                " attempts = MAX(attempts - 1, 0), updated_at = ?"
                " WHERE id = ? AND lease = ? AND status = 'running'",
                (time.time(), plan_id, lease),
            )
            return cur.rowcount == 1

    def recover_interrupted(self) -> list[str]:
        """Queue again every plan left running by a previous service process.

        The interrupted attempt is not charged to the plan: the service stopped, not the
        plan. Returns the ids re-queued.
        """
        now = time.time()
        with self.write() as conn:
            ids = [str(r[0]) for r in conn.execute("SELECT id FROM plans WHERE status = 'running'")]
            conn.execute(
                "UPDATE plans SET status = 'queued', lease = NULL, worker_pid = NULL,"
                " attempts = MAX(attempts - 1, 0), updated_at = ? WHERE status = 'running'",
                (now,),
            )
        return ids

    def get_result(self, plan_id: str) -> PlanResult | None:
        """Return the plan's result or None."""
        row = (
            self.read()
            .execute("SELECT * FROM plan_results WHERE plan_id = ?", (plan_id,))
            .fetchone()
        )
        if row is None:
            return None
        return PlanResult(
            plan_id=row["plan_id"],
            summary=json.loads(row["summary"]),
            path_geojson=row["path_geojson"],
            missions=_missions(row["mission"]),
            fence=_extra(row["mission"], "fence"),
            rally=_extra(row["mission"], "rally"),
            mission_error=None
            if row["mission_error"] is None
            else json.loads(row["mission_error"]),
        )

    # -- stage cache -------------------------------------------------------------------

    def cache_get(self, key: str) -> CacheRow | None:
        """Return the cache entry or None (its use time is refreshed)."""
        row = self.read().execute("SELECT * FROM stage_cache WHERE key = ?", (key,)).fetchone()
        if row is None:
            return None
        with self.write() as conn:
            conn.execute(
                "UPDATE stage_cache SET last_used_at = ? WHERE key = ?", (time.time(), key)
            )
        return CacheRow(
            key=row["key"],
            stage=row["stage"],
            tile_id=row["tile_id"],
            algorithm_version=row["algorithm_version"],
            codec_version=row["codec_version"],
            checksum=row["checksum"],
            size_bytes=row["size_bytes"],
            payload=bytes(row["payload"]),
        )

    def cache_has(self, keys: Sequence[str]) -> bool:
        """Say whether every one of `keys` has a cache entry (its payload is not read)."""
        marks = ",".join("?" * len(keys))
        (found,) = (
            self.read()
            .execute(f"SELECT COUNT(*) FROM stage_cache WHERE key IN ({marks})", tuple(keys))
            .fetchone()
        )
        return int(found) == len(set(keys))

    def cache_put(self, row: CacheRow) -> None:
        """Insert or replace a cache entry."""
        now = time.time()
        with self.write() as conn:
            conn.execute(
                "INSERT OR REPLACE INTO stage_cache (key, stage, tile_id, algorithm_version,"
                " codec_version, checksum, size_bytes, created_at, last_used_at, payload)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    row.key,
                    row.stage,
                    row.tile_id,
                    row.algorithm_version,
                    row.codec_version,
                    row.checksum,
                    row.size_bytes,
                    now,
                    now,
                    row.payload,
                ),
            )

    def cache_delete(self, key: str) -> None:
        """Remove a cache entry (e.g. one found corrupt)."""
        with self.write() as conn:
            conn.execute("DELETE FROM stage_cache WHERE key = ?", (key,))

    def cache_prune(self, *, algorithm_version: str, codec_version: int, max_bytes: int) -> int:
        """Drop entries of other versions, then the least recently used beyond `max_bytes`.

        Returns the number of entries removed.
        """
        with self.write() as conn:
            removed = conn.execute(
                "DELETE FROM stage_cache WHERE algorithm_version != ? OR codec_version != ?",
                (algorithm_version, codec_version),
            ).rowcount
            total = 0
            doomed: list[str] = []
            for key, size in conn.execute(
                "SELECT key, size_bytes FROM stage_cache ORDER BY last_used_at DESC"
            ).fetchall():
                total += int(size)
                if total > max_bytes:
                    doomed.append(str(key))
            conn.executemany("DELETE FROM stage_cache WHERE key = ?", [(k,) for k in doomed])
        return int(removed) + len(doomed)

    def cache_stats(self) -> dict[str, int]:
        """Return ``{"entries": n, "bytes": total}`` of the stage cache."""
        row = (
            self.read()
            .execute("SELECT COUNT(*), COALESCE(SUM(size_bytes), 0) FROM stage_cache")
            .fetchone()
        )
        return {"entries": int(row[0]), "bytes": int(row[1])}
