"""service.storage.store: migrations, the plan queue, its leases, concurrency without "locked"."""

from __future__ import annotations

import multiprocessing
import sqlite3
import sys
import threading
import time
from pathlib import Path

import pytest

from service.storage.store import (
    CacheRow,
    PlanResult,
    SchemaTooNewError,
    Store,
    StoreError,
    TileInUseError,
    TileRecord,
    load_migrations,
    split_sql,
)


@pytest.fixture
def store(tmp_path: Path):
    with Store.open(tmp_path / "db" / "t.sqlite3") as s:
        s.migrate()
        yield s


def tile(tile_id: str = "t1", sha: str = "s1") -> TileRecord:
    return TileRecord(
        id=tile_id, content_sha256=sha, name="x.tif", read_options={}, metadata={"a": 1},
        size_bytes=3, created_at=time.time(), created_by=None,
    )  # fmt: skip


def queue(store: Store, plan_id: str = "p1", tile_id: str = "t1"):
    return store.create_plan(
        plan_id=plan_id, request_key=f"key-{plan_id}", tile_id=tile_id,
        request={"create": {}}, created_by="ops",
    )  # fmt: skip


# -- migrations ---------------------------------------------------------------------------


def test_fresh_database_is_migrated_in_order(tmp_path: Path) -> None:
    migrations = load_migrations()
    assert [m.version for m in migrations] == list(range(1, len(migrations) + 1))
    with Store.open(tmp_path / "t.sqlite3") as s:
        assert s.schema_version() == 0
        assert s.migrate() == migrations[-1].version
        assert s.migrate() == migrations[-1].version  # idempotent
        tables = {
            r[0] for r in s.read().execute("SELECT name FROM sqlite_master WHERE type='table'")
        }
        assert {"blobs", "tiles", "plans", "plan_results", "stage_cache"} <= tables
        assert s.read().execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_upgrade_from_the_first_migration_keeps_data(tmp_path: Path) -> None:
    migrations = load_migrations()
    with Store.open(tmp_path / "t.sqlite3") as s:
        assert s.migrate(migrations[:1]) == 1
        s.put_tile(tile(), b"abc")
        assert s.migrate() == migrations[-1].version
        assert s.get_tile("t1") is not None and s.tile_data("t1") == b"abc"


def test_a_failing_migration_rolls_back_whole(tmp_path: Path) -> None:
    from service.storage.store import Migration

    broken = [*load_migrations(), Migration(99, "0099_x.sql", "CREATE TABLE ok (a);\nNOT SQL;")]
    with Store.open(tmp_path / "t.sqlite3") as s:
        with pytest.raises(sqlite3.OperationalError):
            s.migrate(broken)
        assert s.schema_version() == len(broken) - 1
        names = {r[0] for r in s.read().execute("SELECT name FROM sqlite_master")}
        assert "ok" not in names


def test_newer_schema_is_refused(tmp_path: Path) -> None:
    with Store.open(tmp_path / "t.sqlite3") as s:
        s.migrate()
        s.read().execute("PRAGMA user_version = 999")
        with pytest.raises(SchemaTooNewError):
            s.migrate()


def test_migration_files_are_numbered_without_gaps(tmp_path: Path, monkeypatch) -> None:
    package = tmp_path / "fake_migrations"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "0001_a.sql").write_text("CREATE TABLE a (x);")
    (package / "0003_c.sql").write_text("CREATE TABLE c (x);")
    (package / "notes.txt").write_text("ignored")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(StoreError, match=r"0003_c\.sql"):
        load_migrations("fake_migrations")
    sys.modules.pop("fake_migrations", None)


def test_split_sql_keeps_statements_whole() -> None:
    script = (
        "-- a comment; with a semicolon\n"
        "CREATE TABLE a (x TEXT DEFAULT 'a;b');\n\nCREATE INDEX i ON a (x);\n"
    )
    assert split_sql(script) == [
        "CREATE TABLE a (x TEXT DEFAULT 'a;b');",
        "CREATE INDEX i ON a (x);",
    ]
    with pytest.raises(StoreError):
        split_sql("CREATE TABLE a (x")


# -- tiles and plans ----------------------------------------------------------------------


def test_tiles_dedup_and_delete(store: Store) -> None:
    assert store.put_tile(tile(), b"abc")[1] is True
    assert store.put_tile(tile(), b"abc")[1] is False
    store.put_tile(tile("t2"), b"abc")  # same bytes, another reading of them
    assert store.read().execute("SELECT COUNT(*) FROM blobs").fetchone()[0] == 1
    queue(store, "p1", "t1")
    with pytest.raises(TileInUseError):
        store.delete_tile("t1")
    assert store.delete_tile("t2") is True
    assert store.tile_data("t1") == b"abc"  # still shared by t1


def test_same_plan_twice_is_one_row(store: Store) -> None:
    first, created = queue(store)
    again, created_again = queue(store)
    assert (created, created_again) == (True, False)
    assert again.id == first.id
    assert store.count_by_status() == {"queued": 1}


def test_leases_fence_out_stale_workers(store: Store) -> None:
    queue(store)
    claimed = store.claim_next("lease-a")
    assert claimed is not None and claimed.status == "running" and claimed.attempts == 1
    assert store.claim_next("lease-b") is None  # nothing else queued
    assert store.update_progress("p1", "lease-a", {"stage": "mesh"})
    assert not store.update_progress("p1", "lease-x", {"stage": "mesh"})
    # A restart re-queues it (without charging the attempt); the old lease is dead.
    assert store.recover_interrupted() == ["p1"]
    plan = store.get_plan("p1")
    assert plan.status == "queued" and plan.attempts == 0
    assert not store.update_progress("p1", "lease-a", {})
    result = PlanResult(
        plan_id="p1", summary={}, path_geojson="{}", missions=(), mission_error=None
    )
    assert not store.finish_done("p1", "lease-a", result, {})
    store.claim_next("lease-b")
    assert store.finish_done("p1", "lease-b", result, {"stage": None})
    assert store.get_plan("p1").status == "done"
    assert store.get_result("p1") == result


def test_lost_workers_are_retried_a_bounded_number_of_times(store: Store) -> None:
    queue(store)
    statuses = []
    for attempt in range(3):
        store.claim_next(f"lease-{attempt}")
        statuses.append(
            store.worker_lost(
                "p1", f"lease-{attempt}", max_attempts=3, code="worker_lost", detail="died"
            )
        )
    assert statuses == ["queued", "queued", "failed"]
    plan = store.get_plan("p1")
    assert (plan.status, plan.error_code, plan.attempts) == ("failed", "worker_lost", 3)
    # Posting the same request again gives it a fresh set of attempts (the failure said
    # nothing about the request).
    again, created = store.create_plan(
        plan_id="p1", request_key="key-p1", tile_id="t1", request={}, created_by=None,
        retry_codes=("worker_lost",),
    )  # fmt: skip
    assert created and again.status == "queued" and again.attempts == 0


def test_cache_rows_prune_by_version_and_size(store: Store) -> None:
    for i, version in enumerate(["1", "1", "old"]):
        store.cache_put(CacheRow(
            key=f"k{i}", stage="mesh", tile_id="t1", algorithm_version=version, codec_version=1,
            checksum="c", size_bytes=100, payload=b"x" * 100,
        ))  # fmt: skip
        time.sleep(0.01)
    assert store.cache_prune(algorithm_version="1", codec_version=1, max_bytes=150) == 2
    assert store.cache_get("k1") is not None  # the most recently used survives
    assert store.cache_stats() == {"entries": 1, "bytes": 100}


# -- concurrency --------------------------------------------------------------------------


def _hammer(path: str, worker: int, n: int) -> None:
    store = Store(Path(path), busy_timeout_s=30)
    for i in range(n):
        store.create_plan(
            plan_id=f"w{worker}-{i}", request_key=f"w{worker}-{i}", tile_id="t",
            request={"i": i}, created_by=None,
        )  # fmt: skip
        lease = f"l{worker}-{i}"
        plan = store.claim_next(lease)
        if plan is not None:
            store.update_progress(plan.id, lease, {"i": i})
            store.finish_failed(plan.id, lease, "x", "y")
        store.list_plans(limit=5)
    store.close()


def test_many_processes_and_threads_never_see_database_is_locked(store: Store) -> None:
    path = str(store.path)
    ctx = multiprocessing.get_context("spawn")
    processes = [ctx.Process(target=_hammer, args=(path, w, 60)) for w in range(4)]
    errors: list[BaseException] = []

    def reader() -> None:
        try:
            for _ in range(200):
                store.list_plans(limit=20)
                store.count_by_status()
        except BaseException as exc:  # collected and asserted below
            errors.append(exc)

    threads = [threading.Thread(target=reader) for _ in range(3)]
    for p in processes:
        p.start()
    for t in threads:
        t.start()
    for p in processes:
        p.join(120)
    for t in threads:
        t.join(120)
    assert [p.exitcode for p in processes] == [0, 0, 0, 0]
    assert errors == []
    assert sum(store.count_by_status().values()) == 240
