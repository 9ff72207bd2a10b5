-- Standing missions and their revisions, terrain versions, the inbox, the re-plan lock.
-- Times are Unix seconds (REAL); JSON columns hold documents written by service/replan/standing.py.

-- A saved planning request whose endpoints are in lon/lat, so it outlives any one tile.
CREATE TABLE standing_missions (
    id          TEXT PRIMARY KEY,
    name        TEXT NOT NULL,
    vehicle     TEXT,
    template    TEXT NOT NULL,           -- PlanCreate document without tile_id
    start_lon   REAL NOT NULL,
    start_lat   REAL NOT NULL,
    goal_lon    REAL NOT NULL,
    goal_lat    REAL NOT NULL,
    created_at  REAL NOT NULL,
    created_by  TEXT
);

-- One plan of a standing mission on one tile. UNIQUE (mission_id, tile_id): a mission is
-- planned on a given terrain once, which makes re-planning idempotent.
CREATE TABLE standing_revisions (
    mission_id    TEXT NOT NULL REFERENCES standing_missions (id) ON DELETE CASCADE,
    revision      INTEGER NOT NULL CHECK (revision >= 1),
    tile_id       TEXT NOT NULL,
    plan_id       TEXT NOT NULL,
    base_revision INTEGER,               -- the revision it is compared with (the latest done)
    reason        TEXT NOT NULL,         -- created | new_terrain
    status        TEXT NOT NULL CHECK (status IN ('pending', 'done', 'failed')),
    change        TEXT,                  -- the change report (JSON), once settled
    error_code    TEXT,
    error_detail  TEXT,
    west REAL, south REAL, east REAL, north REAL,   -- lon/lat bbox of the path, once done
    run_id        TEXT,
    created_at    REAL NOT NULL,
    settled_at    REAL,
    notified_at   REAL,
    PRIMARY KEY (mission_id, revision),
    UNIQUE (mission_id, tile_id)
);
CREATE INDEX standing_revisions_pending ON standing_revisions (status);

-- Every tile known as terrain of an area, with its footprint. The newest tile (by upload
-- time) whose footprint holds a mission's corridor is the terrain that mission should use.
CREATE TABLE terrain_versions (
    tile_id       TEXT PRIMARY KEY,
    west REAL NOT NULL, south REAL NOT NULL, east REAL NOT NULL, north REAL NOT NULL,
    tile_created_at REAL NOT NULL,
    source        TEXT NOT NULL,         -- api | inbox
    source_path   TEXT,
    registered_at REAL NOT NULL
);
CREATE INDEX terrain_versions_age ON terrain_versions (tile_created_at);

-- Files seen in the inbox folder, by content: ingested into a tile or quarantined.
CREATE TABLE inbox_files (
    sha256       TEXT PRIMARY KEY,
    name         TEXT NOT NULL,
    size_bytes   INTEGER NOT NULL,
    status       TEXT NOT NULL CHECK (status IN ('ingested', 'quarantined')),
    tile_id      TEXT,
    error_code   TEXT,
    error_detail TEXT,
    seen_at      REAL NOT NULL
);

-- One row per named lock; a holder keeps it by renewing its lease.
CREATE TABLE job_locks (
    name        TEXT PRIMARY KEY,
    holder      TEXT NOT NULL,
    pid         INTEGER NOT NULL,
    hostname    TEXT NOT NULL,
    acquired_at REAL NOT NULL,
    expires_at  REAL NOT NULL
);

-- What each re-plan run did (its report is the job's output).
CREATE TABLE replan_runs (
    id          TEXT PRIMARY KEY,
    started_at  REAL NOT NULL,
    finished_at REAL,
    status      TEXT NOT NULL CHECK (status IN ('running', 'done', 'failed', 'interrupted')),
    report      TEXT NOT NULL DEFAULT '{}'
);
CREATE INDEX replan_runs_started ON replan_runs (started_at);
