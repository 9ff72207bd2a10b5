"""Standing missions, their revisions, terrain versions and the re-plan lock (SQLite).

A *standing mission* is a saved planning request whose endpoints are WGS84 lon/lat, so
it outlives any one tile. Each plan of it is a *revision* on one tile; revisions are
numbered 1, 2, ... per mission, stay readable, and the latest *done* one is what
downloads and uploads use by default.

Terrain versions: every tile is terrain of the area under its footprint
(``bounds_lonlat``). Where footprints overlap, the tile uploaded last supersedes the
others. A mission is due for re-planning when a tile newer than the one its current
revision used holds both its endpoints and crosses its corridor (the latest path's
lon/lat bounding box with the endpoints, optionally buffered): geography decides, never
file names.

Idempotency and crash safety rest on three facts of the schema:

- ``UNIQUE (mission_id, tile_id)`` on revisions: a mission is planned on one terrain
  once, however often (or however many runners) ask;
- plans are content-addressed (``service.schemas.normalise_plan``): the same request on
  the same tile is the same plan row, so queueing it again is a no-op;
- settling a revision (its change report) is ``UPDATE ... WHERE status = 'pending'``.

So every step can be repeated after a crash and none is done twice.

The lock is a row of ``job_locks`` with a lease: a holder renews it while it runs; a
holder whose lease expired, or whose process on this host is gone, loses it to the next
runner.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import socket
import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from planner import LocalFrame
from planner.compare import path_deviation
from service import schemas
from service.storage.store import PlanResult, Store, StoreError, TileRecord
from service.work.runner import RETRYABLE_CODES
from service.work.worker import process_alive

RevisionStatus = Literal["pending", "done", "failed"]

REPLAN_LOCK = "replan"
"""Name of the lock row that one re-plan runner at a time holds."""

_M_PER_DEG_LAT = 111_320.0
"""Metres per degree of latitude (mean; used only to buffer bounding boxes)."""


class StandingError(StoreError):
    """Base of standing-mission failures; ``code`` is stable."""

    code = "standing_error"


class NoTerrainError(StandingError):
    """No stored tile holds both endpoints of a standing mission."""

    code = "no_terrain"


class EndpointOffTileError(StandingError):
    """An endpoint lies outside the chosen tile's footprint."""

    code = "point_off_terrain"


# -- records -----------------------------------------------------------------------------


BBox = tuple[float, float, float, float]
"""(west, south, east, north), WGS84 degrees."""


@dataclass(frozen=True)
class StandingMission:
    """A saved planning request (its ``template`` is a PlanCreate without the tile)."""

    id: str
    name: str
    vehicle: str | None
    template: dict[str, Any]
    start_lonlat: tuple[float, float]
    goal_lonlat: tuple[float, float]
    created_at: float
    created_by: str | None


@dataclass(frozen=True)
class Revision:
    """One plan of a standing mission on one tile, and how it differs from the one before."""

    mission_id: str
    revision: int
    tile_id: str
    plan_id: str
    base_revision: int | None
    reason: str
    status: RevisionStatus
    change: dict[str, Any] | None
    error_code: str | None
    error_detail: str | None
    bbox: BBox | None
    run_id: str | None
    created_at: float
    settled_at: float | None
    notified_at: float | None


@dataclass(frozen=True)
class TerrainVersion:
    """A tile as terrain of the area under its footprint."""

    tile_id: str
    bbox: BBox
    tile_created_at: float
    source: str
    source_path: str | None
    registered_at: float


@dataclass(frozen=True)
class InboxFile:
    """A file seen in the inbox folder, by content."""

    sha256: str
    name: str
    size_bytes: int
    status: Literal["ingested", "quarantined"]
    tile_id: str | None
    error_code: str | None
    error_detail: str | None
    seen_at: float


@dataclass(frozen=True)
class RunRecord:
    """One re-plan run and its report."""

    id: str
    started_at: float
    finished_at: float | None
    status: str
    report: dict[str, Any]


def _dumps(value: Any) -> str:
    return json.dumps(value, separators=(",", ":"), allow_nan=False)


def _mission(row: Any) -> StandingMission:
    return StandingMission(
        id=row["id"],
        name=row["name"],
        vehicle=row["vehicle"],
        template=json.loads(row["template"]),
        start_lonlat=(row["start_lon"], row["start_lat"]),
        goal_lonlat=(row["goal_lon"], row["goal_lat"]),
        created_at=row["created_at"],
        created_by=row["created_by"],
    )


def _revision(row: Any) -> Revision:
    bbox = None
    if row["west"] is not None:
        bbox = (row["west"], row["south"], row["east"], row["north"])
    return Revision(
        mission_id=row["mission_id"],
        revision=row["revision"],
        tile_id=row["tile_id"],
        plan_id=row["plan_id"],
        base_revision=row["base_revision"],
        reason=row["reason"],
        status=row["status"],
        change=None if row["change"] is None else json.loads(row["change"]),
        error_code=row["error_code"],
        error_detail=row["error_detail"],
        bbox=bbox,
        run_id=row["run_id"],
        created_at=row["created_at"],
        settled_at=row["settled_at"],
        notified_at=row["notified_at"],
    )


def _version(row: Any) -> TerrainVersion:
    return TerrainVersion(
        tile_id=row["tile_id"],
        bbox=(row["west"], row["south"], row["east"], row["north"]),
        tile_created_at=row["tile_created_at"],
        source=row["source"],
        source_path=row["source_path"],
        registered_at=row["registered_at"],
    )


def _inbox(row: Any) -> InboxFile:
    return InboxFile(
        sha256=row["sha256"],
        name=row["name"],
        size_bytes=row["size_bytes"],
        status=row["status"],
        tile_id=row["tile_id"],
        error_code=row["error_code"],
        error_detail=row["error_detail"],
        seen_at=row["seen_at"],
    )


def _run(row: Any) -> RunRecord:
    return RunRecord(
        id=row["id"],
        started_at=row["started_at"],
        finished_at=row["finished_at"],
        status=row["status"],
        report=json.loads(row["report"]),
    )


# -- geometry of footprints --------------------------------------------------------------


def tile_bbox(tile: TileRecord) -> BBox | None:
    """Return the tile's footprint ``(west, south, east, north)`` in degrees, or None."""
    b = tile.metadata.get("bounds_lonlat")
    if not b:
        return None
    return (float(b["west"]), float(b["south"]), float(b["east"]), float(b["north"]))


def bbox_contains(outer: BBox, lon: float, lat: float) -> bool:
    """Return True if (lon, lat) lies in `outer` (edges included, to 1e-9 degrees)."""
    west, south, east, north = outer
    eps = 1e-9
    return west - eps <= lon <= east + eps and south - eps <= lat <= north + eps


def bbox_intersects(a: BBox, b: BBox) -> bool:
    """Return True if two boxes overlap (touching edges count)."""
    return a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]


def buffered(box: BBox, buffer_m: float) -> BBox:
    """Grow a lon/lat box by `buffer_m` metres on every side (spherical approximation)."""
    if buffer_m <= 0:
        return box
    west, south, east, north = box
    dlat = buffer_m / _M_PER_DEG_LAT
    coslat = max(math.cos(math.radians(max(abs(south), abs(north)))), 1e-6)
    dlon = dlat / coslat
    return (west - dlon, max(south - dlat, -90.0), east + dlon, min(north + dlat, 90.0))


def corridor(mission: StandingMission, latest: Revision | None, *, buffer_m: float = 0.0) -> BBox:
    """Return the mission's corridor: its endpoints and its latest path, as a lon/lat box."""
    lons = [mission.start_lonlat[0], mission.goal_lonlat[0]]
    lats = [mission.start_lonlat[1], mission.goal_lonlat[1]]
    if latest is not None and latest.bbox is not None:
        lons += [latest.bbox[0], latest.bbox[2]]
        lats += [latest.bbox[1], latest.bbox[3]]
    return buffered((min(lons), min(lats), max(lons), max(lats)), buffer_m)


def path_lonlat(result: PlanResult) -> np.ndarray:
    """Return the plan's path as an array of shape (P, 2), float64: (lon, lat) degrees."""
    coordinates = schemas.path_feature(result.path_geojson).get("geometry", {}).get("coordinates")
    if not coordinates:
        return np.zeros((0, 2))
    return np.asarray(coordinates, dtype=np.float64)[:, :2]


def _bbox_of(lonlat: np.ndarray) -> BBox | None:
    if len(lonlat) == 0:
        return None
    return (
        float(lonlat[:, 0].min()),
        float(lonlat[:, 1].min()),
        float(lonlat[:, 0].max()),
        float(lonlat[:, 1].max()),
    )


def change_report(
    old: PlanResult, new: PlanResult, *, tolerance_m: float, spacing_m: float = 1.0
) -> dict[str, Any]:
    """Compare two results of one mission: how far the path moved, how its figures changed.

    Both paths are projected into one local frame (tangent at the centre of the new
    path's box) and compared with :func:`planner.compare.path_deviation`. The mission
    *changed* when either distance or the length moved by more than `tolerance_m`.
    """
    a, b = path_lonlat(old), path_lonlat(new)
    box = _bbox_of(b if len(b) else a) or (0.0, 0.0, 0.0, 0.0)
    frame = LocalFrame(lon0_deg=(box[0] + box[2]) / 2, lat0_deg=(box[1] + box[3]) / 2)
    ax, ay = frame.from_lonlat(a[:, 0], a[:, 1])
    bx, by = frame.from_lonlat(b[:, 0], b[:, 1])
    deviation = path_deviation(
        np.column_stack([ax, ay]), np.column_stack([bx, by]), spacing_m=spacing_m
    )
    old_report: dict[str, Any] = old.summary.get("report", {})
    new_report: dict[str, Any] = new.summary.get("report", {})
    report_change: dict[str, float | None] = {}
    for key in sorted(set(old_report) | set(new_report)):
        was, now = old_report.get(key), new_report.get(key)
        numbers = isinstance(was, int | float) and isinstance(now, int | float)
        report_change[key] = round(float(now) - float(was), 4) if numbers else None  # type: ignore[arg-type]
    old_len = float(old_report.get("length_m") or 0.0)
    new_len = float(new_report.get("length_m") or 0.0)
    changed = (
        deviation.max_m > tolerance_m
        or abs(new_len - old_len) > tolerance_m
        or old.summary.get("method") != new.summary.get("method")
    )
    return {
        "changed": bool(changed),
        "max_distance_m": round(deviation.max_m, 3),
        "mean_distance_m": round(deviation.mean_m, 3),
        "sample_spacing_m": round(deviation.spacing_m, 3),
        "length_m": {"old": old_len, "new": new_len, "change": round(new_len - old_len, 3)},
        "report_change": report_change,
        "method": {"old": old.summary.get("method"), "new": new.summary.get("method")},
        "tolerance_m": tolerance_m,
    }


# -- the repository ----------------------------------------------------------------------


class StandingStore:
    """Standing missions, revisions, terrain versions, the inbox, locks and runs.

    A thin layer over :class:`service.storage.store.Store` (same file, same connections and
    transactions); kept in its own module so that the plan repository stays as it is.
    """

    def __init__(self, store: Store) -> None:
        self.store = store

    # -- missions ----------------------------------------------------------------------

    def create_mission(
        self,
        *,
        name: str,
        vehicle: str | None,
        template: dict[str, Any],
        start_lonlat: tuple[float, float],
        goal_lonlat: tuple[float, float],
        created_by: str | None,
    ) -> StandingMission:
        """Insert a new standing mission (no revision yet) and return it."""
        mission = StandingMission(
            id=secrets.token_hex(12),
            name=name,
            vehicle=vehicle,
            template=template,
            start_lonlat=start_lonlat,
            goal_lonlat=goal_lonlat,
            created_at=time.time(),
            created_by=created_by,
        )
        with self.store.write() as conn:
            conn.execute(
                "INSERT INTO standing_missions (id, name, vehicle, template, start_lon, start_lat,"
                " goal_lon, goal_lat, created_at, created_by) VALUES (?,?,?,?,?,?,?,?,?,?)",
                (
                    mission.id,
                    name,
                    vehicle,
                    _dumps(template),
                    *start_lonlat,
                    *goal_lonlat,
                    mission.created_at,
                    created_by,
                ),
            )
        return mission

    def get_mission(self, mission_id: str) -> StandingMission | None:
        """Return the mission or None."""
        row = (
            self.store.read()
            .execute("SELECT * FROM standing_missions WHERE id = ?", (mission_id,))
            .fetchone()
        )
        return None if row is None else _mission(row)

    def list_missions(
        self, *, limit: int = 1000, offset: int = 0
    ) -> tuple[list[StandingMission], int]:
        """Return a page of missions, oldest first, and the total."""
        with self.store.snapshot() as conn:
            rows = conn.execute(
                "SELECT * FROM standing_missions ORDER BY created_at, id LIMIT ? OFFSET ?",
                (limit, offset),
            ).fetchall()
            total = int(conn.execute("SELECT COUNT(*) FROM standing_missions").fetchone()[0])
        return [_mission(r) for r in rows], total

    def delete_mission(self, mission_id: str) -> bool:
        """Delete a mission and its revisions (their plans stay); False if there was none."""
        with self.store.write() as conn:
            conn.execute("DELETE FROM standing_revisions WHERE mission_id = ?", (mission_id,))
            cur = conn.execute("DELETE FROM standing_missions WHERE id = ?", (mission_id,))
            return cur.rowcount == 1

    # -- revisions ---------------------------------------------------------------------

    def add_revision(
        self,
        mission_id: str,
        *,
        tile_id: str,
        plan_id: str,
        reason: str,
        run_id: str | None,
    ) -> tuple[Revision, bool]:
        """Add the mission's next revision on `tile_id` unless it has one there.

        Returns the revision (the existing one for a repeat) and whether it is new. The
        new revision is compared, once settled, with the latest done revision of now.
        """
        with self.store.write() as conn:
            row = conn.execute(
                "SELECT * FROM standing_revisions WHERE mission_id = ? AND tile_id = ?",
                (mission_id, tile_id),
            ).fetchone()
            if row is not None:
                return _revision(row), False
            number = int(
                conn.execute(
                    "SELECT COALESCE(MAX(revision), 0) + 1 FROM standing_revisions"
                    " WHERE mission_id = ?",
                    (mission_id,),
                ).fetchone()[0]
            )
            base = conn.execute(
                "SELECT MAX(revision) FROM standing_revisions WHERE mission_id = ?"
                " AND status = 'done'",
                (mission_id,),
            ).fetchone()[0]
            conn.execute(
                "INSERT INTO standing_revisions (mission_id, revision, tile_id, plan_id,"
                " base_revision, reason, status, run_id, created_at)"
                " VALUES (?, ?, ?, ?, ?, ?, 'pending', ?, ?)",
                (mission_id, number, tile_id, plan_id, base, reason, run_id, time.time()),
            )
            row = conn.execute(
                "SELECT * FROM standing_revisions WHERE mission_id = ? AND revision = ?",
                (mission_id, number),
            ).fetchone()
        return _revision(row), True

    def revisions(self, mission_id: str) -> list[Revision]:
        """Every revision of the mission, oldest first."""
        rows = self.store.read().execute(
            "SELECT * FROM standing_revisions WHERE mission_id = ? ORDER BY revision",
            (mission_id,),
        )
        return [_revision(r) for r in rows]

    def get_revision(self, mission_id: str, revision: int) -> Revision | None:
        """Return one revision or None."""
        row = (
            self.store.read()
            .execute(
                "SELECT * FROM standing_revisions WHERE mission_id = ? AND revision = ?",
                (mission_id, revision),
            )
            .fetchone()
        )
        return None if row is None else _revision(row)

    def latest_done(self, mission_id: str) -> Revision | None:
        """Return the newest revision that planned successfully: what downloads use by default."""
        row = (
            self.store.read()
            .execute(
                "SELECT * FROM standing_revisions WHERE mission_id = ? AND status = 'done'"
                " ORDER BY revision DESC LIMIT 1",
                (mission_id,),
            )
            .fetchone()
        )
        return None if row is None else _revision(row)

    def current(self, mission_id: str) -> Revision | None:
        """Return the newest revision that is done or still planning (whose terrain is in use)."""
        row = (
            self.store.read()
            .execute(
                "SELECT * FROM standing_revisions WHERE mission_id = ? AND status != 'failed'"
                " ORDER BY revision DESC LIMIT 1",
                (mission_id,),
            )
            .fetchone()
        )
        return None if row is None else _revision(row)

    def pending(self) -> list[Revision]:
        """Every revision whose plan has not been settled, oldest first."""
        rows = self.store.read().execute(
            "SELECT * FROM standing_revisions WHERE status = 'pending' ORDER BY created_at"
        )
        return [_revision(r) for r in rows]

    def settle_done(
        self, mission_id: str, revision: int, *, change: dict[str, Any] | None, bbox: BBox | None
    ) -> bool:
        """Mark a pending revision done with its change report; False if already settled."""
        west, south, east, north = bbox if bbox is not None else (None, None, None, None)
        with self.store.write() as conn:
            cur = conn.execute(
                "UPDATE standing_revisions SET status = 'done', change = ?, west = ?, south = ?,"
                " east = ?, north = ?, settled_at = ?"
                " WHERE mission_id = ? AND revision = ? AND status = 'pending'",
                (
                    None if change is None else _dumps(change),
                    west,
                    south,
                    east,
                    north,
                    time.time(),
                    mission_id,
                    revision,
                ),
            )
            return cur.rowcount == 1

    def settle_failed(self, mission_id: str, revision: int, *, code: str, detail: str) -> bool:
        """Mark a pending revision failed; False if already settled."""
        with self.store.write() as conn:
            cur = conn.execute(
                "UPDATE standing_revisions SET status = 'failed', error_code = ?,"
                " error_detail = ?, settled_at = ?"
                " WHERE mission_id = ? AND revision = ? AND status = 'pending'",
                (code, detail, time.time(), mission_id, revision),
            )
            return cur.rowcount == 1

    def unnotified(self) -> list[Revision]:
        """Settled revisions the webhook has not yet been told about, oldest first."""
        rows = self.store.read().execute(
            "SELECT * FROM standing_revisions WHERE status != 'pending' AND notified_at IS NULL"
            " ORDER BY settled_at, mission_id, revision"
        )
        return [_revision(r) for r in rows]

    def mark_notified(self, keys: list[tuple[str, int]]) -> None:
        """Record that the webhook accepted these ``(mission id, revision)`` revisions."""
        now = time.time()
        with self.store.write() as conn:
            conn.executemany(
                "UPDATE standing_revisions SET notified_at = ? WHERE mission_id = ?"
                " AND revision = ?",
                [(now, m, r) for m, r in keys],
            )

    # -- terrain versions --------------------------------------------------------------

    def register_terrain(
        self, tile: TileRecord, *, source: str, source_path: str | None = None
    ) -> bool:
        """Record `tile` as terrain of its footprint; False if known already or unplaced."""
        box = tile_bbox(tile)
        if box is None:
            return False
        with self.store.write() as conn:
            cur = conn.execute(
                "INSERT OR IGNORE INTO terrain_versions (tile_id, west, south, east, north,"
                " tile_created_at, source, source_path, registered_at)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (tile.id, *box, tile.created_at, source, source_path, time.time()),
            )
            return cur.rowcount == 1

    def unregistered_tiles(self) -> list[TileRecord]:
        """Return the stored tiles not yet known as terrain versions (e.g. API uploads)."""
        rows = self.store.read().execute(
            "SELECT t.id FROM tiles t LEFT JOIN terrain_versions v ON v.tile_id = t.id"
            " WHERE v.tile_id IS NULL ORDER BY t.created_at, t.id"
        )
        tiles = [self.store.get_tile(str(r[0])) for r in rows.fetchall()]
        return [t for t in tiles if t is not None]

    def terrain_versions(self) -> list[TerrainVersion]:
        """Every terrain version whose tile still exists, newest first."""
        rows = self.store.read().execute(
            "SELECT v.* FROM terrain_versions v JOIN tiles t ON t.id = v.tile_id"
            " ORDER BY v.tile_created_at DESC, v.tile_id"
        )
        return [_version(r) for r in rows]

    # -- inbox -------------------------------------------------------------------------

    def inbox_file(self, sha256: str) -> InboxFile | None:
        """Return what became of a file with these bytes, or None if never seen."""
        row = (
            self.store.read()
            .execute("SELECT * FROM inbox_files WHERE sha256 = ?", (sha256,))
            .fetchone()
        )
        return None if row is None else _inbox(row)

    def record_inbox(self, entry: InboxFile) -> None:
        """Record an inbox file's fate (the first record of the same bytes wins)."""
        with self.store.write() as conn:
            conn.execute(
                "INSERT OR IGNORE INTO inbox_files (sha256, name, size_bytes, status, tile_id,"
                " error_code, error_detail, seen_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    entry.sha256,
                    entry.name,
                    entry.size_bytes,
                    entry.status,
                    entry.tile_id,
                    entry.error_code,
                    entry.error_detail,
                    entry.seen_at,
                ),
            )

    def quarantined(self) -> list[InboxFile]:
        """Inbox files that failed to load, newest first."""
        rows = self.store.read().execute(
            "SELECT * FROM inbox_files WHERE status = 'quarantined' ORDER BY seen_at DESC"
        )
        return [_inbox(r) for r in rows]

    # -- plans of revisions ------------------------------------------------------------

    def recover_orphans(self, *, grace_s: float = 30.0) -> list[str]:
        """Queue again the plans of pending revisions whose worker is gone.

        A plan left ``running`` by a runner that was killed keeps its lease forever, and
        only a restart of *that* runner would re-queue it. A plan is orphaned when the
        worker process it names no longer exists on this host, or when no worker was
        recorded and the row has not moved for `grace_s`. Plans running in a live
        process (``ridgevalley serve``'s pool) are left alone. The lost attempt is not
        charged. Returns the plan ids re-queued.
        """
        now = time.time()
        rows = (
            self.store.read()
            .execute(
                "SELECT p.id, p.worker_pid, p.updated_at, p.lease FROM plans p"
                " JOIN standing_revisions r ON r.plan_id = p.id"
                " WHERE r.status = 'pending' AND p.status = 'running'"
            )
            .fetchall()
        )
        orphans = [
            (str(r["id"]), str(r["lease"]))
            for r in rows
            if (r["worker_pid"] is not None and not process_alive(int(r["worker_pid"])))
            or (r["worker_pid"] is None and now - float(r["updated_at"]) > grace_s)
        ]
        return [plan_id for plan_id, lease in orphans if self.requeue(plan_id, lease)]

    def requeue(self, plan_id: str, lease: str) -> bool:
        """Queue a running plan again if `lease` is still its lease (not charged)."""
        return self.store.requeue_running(plan_id, lease)

    # -- locks -------------------------------------------------------------------------

    def acquire_lock(self, name: str, holder: str, *, lease_s: float) -> bool:
        """Take the lock `name` for `holder` for `lease_s` seconds; False if someone has it.

        A lock whose lease ran out, or whose holder process on this host has died (a
        runner killed with -9), is taken over at once.
        """
        now, host, pid = time.time(), socket.gethostname(), os.getpid()
        with self.store.write() as conn:
            row = conn.execute("SELECT * FROM job_locks WHERE name = ?", (name,)).fetchone()
            if row is not None and row["holder"] != holder:
                dead = row["hostname"] == host and not process_alive(int(row["pid"]))
                if row["expires_at"] > now and not dead:
                    return False
            conn.execute(
                "INSERT OR REPLACE INTO job_locks (name, holder, pid, hostname, acquired_at,"
                " expires_at) VALUES (?, ?, ?, ?, ?, ?)",
                (name, holder, pid, host, now, now + lease_s),
            )
        return True

    def renew_lock(self, name: str, holder: str, *, lease_s: float) -> bool:
        """Extend `holder`'s lease; False if the lock is no longer theirs."""
        with self.store.write() as conn:
            cur = conn.execute(
                "UPDATE job_locks SET expires_at = ? WHERE name = ? AND holder = ?",
                (time.time() + lease_s, name, holder),
            )
            return cur.rowcount == 1

    def release_lock(self, name: str, holder: str) -> None:
        """Give the lock up (no-op if `holder` does not have it)."""
        with self.store.write() as conn:
            conn.execute("DELETE FROM job_locks WHERE name = ? AND holder = ?", (name, holder))

    def lock_holder(self, name: str) -> dict[str, Any] | None:
        """Who holds the lock and until when, or None."""
        row = (
            self.store.read().execute("SELECT * FROM job_locks WHERE name = ?", (name,)).fetchone()
        )
        return None if row is None else dict(row)

    # -- runs --------------------------------------------------------------------------

    def start_run(self) -> RunRecord:
        """Record a new run as running."""
        run = RunRecord(secrets.token_hex(8), time.time(), None, "running", {})
        with self.store.write() as conn:
            conn.execute(
                "INSERT INTO replan_runs (id, started_at, status) VALUES (?, ?, 'running')",
                (run.id, run.started_at),
            )
        return run

    def finish_run(self, run_id: str, status: str, report: dict[str, Any]) -> None:
        """Store the run's outcome and report."""
        with self.store.write() as conn:
            conn.execute(
                "UPDATE replan_runs SET status = ?, report = ?, finished_at = ? WHERE id = ?",
                (status, _dumps(report), time.time(), run_id),
            )

    def list_runs(self, *, limit: int = 20) -> list[RunRecord]:
        """Return the newest runs first."""
        rows = self.store.read().execute(
            "SELECT * FROM replan_runs ORDER BY started_at DESC LIMIT ?", (limit,)
        )
        return [_run(r) for r in rows]

    def get_run(self, run_id: str) -> RunRecord | None:
        """Return one run or None."""
        row = (
            self.store.read()
            .execute("SELECT * FROM replan_runs WHERE id = ?", (run_id,))
            .fetchone()
        )
        return None if row is None else _run(row)


# -- planning a standing mission ---------------------------------------------------------


def plan_create(mission: StandingMission, tile_id: str) -> schemas.PlanCreate:
    """Return the mission's planning request on `tile_id` (endpoints in lon/lat)."""
    return schemas.PlanCreate.model_validate({**mission.template, "tile_id": tile_id})


def check_on_tile(mission: StandingMission, tile: TileRecord) -> None:
    """Raise :class:`EndpointOffTileError` unless both endpoints lie on the tile's footprint."""
    box = tile_bbox(tile)
    if box is None:
        raise EndpointOffTileError(f"tile {tile.id} has no lon/lat footprint")
    for which, (lon, lat) in (("start", mission.start_lonlat), ("goal", mission.goal_lonlat)):
        if not bbox_contains(box, lon, lat):
            raise EndpointOffTileError(
                f"{which} (lon {lon:.6f}, lat {lat:.6f}) lies outside tile {tile.id} "
                f"(lon {box[0]:.6f}..{box[2]:.6f}, lat {box[1]:.6f}..{box[3]:.6f})"
            )


def newest_terrain_for(
    standing: StandingStore, start: tuple[float, float], goal: tuple[float, float]
) -> TileRecord:
    """Return the newest tile whose footprint holds both points.

    Raises
    ------
    NoTerrainError
        If no tile does.
    """
    for version in standing.terrain_versions():
        if bbox_contains(version.bbox, *start) and bbox_contains(version.bbox, *goal):
            tile = standing.store.get_tile(version.tile_id)
            if tile is not None:
                return tile
    raise NoTerrainError(
        f"no terrain holds both start {start} and goal {goal}; upload a tile covering them"
    )


def queue_revision(
    standing: StandingStore,
    mission: StandingMission,
    tile: TileRecord,
    *,
    reason: str,
    run_id: str | None,
) -> tuple[Revision, bool]:
    """Queue the plan of `mission` on `tile` and add it as the next revision.

    Both steps are idempotent (the plan is content-addressed, the revision unique per
    tile), so a crash between them is repaired by doing both again.

    Raises
    ------
    planner.errors.InvalidInputError
        If the endpoints cannot be converted to the tile's frame.
    """
    create = plan_create(mission, tile.id)
    key, stored = schemas.normalise_plan(create, tile)
    plan, _ = standing.store.create_plan(
        plan_id=key[:24],
        request_key=key,
        tile_id=tile.id,
        request=stored,
        created_by=mission.created_by,
        retry_codes=RETRYABLE_CODES,
    )
    return standing.add_revision(
        mission.id, tile_id=tile.id, plan_id=plan.id, reason=reason, run_id=run_id
    )


def settle(standing: StandingStore, *, tolerance_m: float) -> list[Revision]:
    """Settle every pending revision whose plan has finished; return those settled now.

    A done revision gets its path's bounding box and its change report against its
    base revision (none for a mission's first revision); a failed plan fails the
    revision with the plan's error, and the mission keeps its latest done revision.
    """
    settled: list[Revision] = []
    for revision in standing.pending():
        plan = standing.store.get_plan(revision.plan_id)
        if plan is None:
            ok = standing.settle_failed(
                revision.mission_id,
                revision.revision,
                code="plan_not_found",
                detail=f"plan {revision.plan_id} no longer exists",
            )
        elif plan.status == "failed":
            ok = standing.settle_failed(
                revision.mission_id,
                revision.revision,
                code=plan.error_code or "internal",
                detail=plan.error_detail or "",
            )
        elif plan.status == "done":
            ok = _settle_done(standing, revision, tolerance_m=tolerance_m)
        else:
            continue
        if ok:
            again = standing.get_revision(revision.mission_id, revision.revision)
            if again is not None:
                settled.append(again)
    return settled


def _settle_done(standing: StandingStore, revision: Revision, *, tolerance_m: float) -> bool:
    result = standing.store.get_result(revision.plan_id)
    if result is None:
        return standing.settle_failed(
            revision.mission_id,
            revision.revision,
            code="internal",
            detail=f"plan {revision.plan_id} is done but has no result",
        )
    change: dict[str, Any] | None = None
    if revision.base_revision is not None:
        base = standing.get_revision(revision.mission_id, revision.base_revision)
        old = None if base is None else standing.store.get_result(base.plan_id)
        if old is not None and base is not None:
            change = {
                "base_revision": base.revision,
                "old_tile_id": base.tile_id,
                "new_tile_id": revision.tile_id,
                **change_report(old, result, tolerance_m=tolerance_m),
            }
    return standing.settle_done(
        revision.mission_id, revision.revision, change=change, bbox=_bbox_of(path_lonlat(result))
    )


@dataclass(frozen=True)
class Decision:
    """What the terrain says about one mission: re-plan on `tile`, or why not."""

    mission_id: str
    tile: TileRecord | None
    skipped: list[dict[str, Any]]


def decide(
    standing: StandingStore,
    mission: StandingMission,
    versions: list[TerrainVersion],
    *,
    buffer_m: float,
) -> Decision:
    """Decide from geography alone whether newer terrain supersedes the mission's.

    The candidates are the terrain versions newer than the tile of the mission's current
    revision whose footprint crosses its corridor. The newest candidate holding both
    endpoints wins (the planner plans on one tile); newer ones that cross the corridor
    without holding both endpoints are reported as skipped.
    """
    current = standing.current(mission.id)
    latest = standing.latest_done(mission.id)
    box = corridor(mission, latest, buffer_m=buffer_m)
    current_tile = None if current is None else standing.store.get_tile(current.tile_id)
    since = -math.inf if current_tile is None else current_tile.created_at
    skipped: list[dict[str, Any]] = []
    for version in versions:  # newest first
        if version.tile_created_at <= since:  # the current tile, or older: nothing newer
            break
        if not bbox_intersects(version.bbox, box):
            continue
        holds = all(
            bbox_contains(version.bbox, lon, lat)
            for lon, lat in (mission.start_lonlat, mission.goal_lonlat)
        )
        if not holds:
            skipped.append(
                {
                    "mission_id": mission.id,
                    "tile_id": version.tile_id,
                    "reason": "the new terrain crosses the corridor but does not hold both "
                    "endpoints (a plan lies on one tile)",
                }
            )
            continue
        tried = standing.store.read().execute(
            "SELECT status, revision FROM standing_revisions WHERE mission_id = ? AND tile_id = ?",
            (mission.id, version.tile_id),
        )
        row = tried.fetchone()
        if row is not None and row["status"] == "failed":
            skipped.append(
                {
                    "mission_id": mission.id,
                    "tile_id": version.tile_id,
                    "reason": f"revision {row['revision']} on this terrain failed",
                }
            )
            continue
        tile = standing.store.get_tile(version.tile_id)
        if tile is not None:
            return Decision(mission.id, tile, skipped)
    return Decision(mission.id, None, skipped)
