-- Terrain tiles and plans (the durable job queue).
-- Times are Unix seconds (REAL); JSON columns hold documents written by service/storage/store.py.

-- Uploaded terrain bytes, deduplicated by their sha256.
CREATE TABLE blobs (
    sha256     TEXT PRIMARY KEY,
    size_bytes INTEGER NOT NULL CHECK (size_bytes >= 0),
    data       BLOB NOT NULL
);

-- A tile is the bytes plus how to read them (file name, CRS, datum): its id hashes both.
CREATE TABLE tiles (
    id             TEXT PRIMARY KEY,
    content_sha256 TEXT NOT NULL REFERENCES blobs (sha256),
    name           TEXT NOT NULL,
    read_options   TEXT NOT NULL,
    metadata       TEXT NOT NULL,
    size_bytes     INTEGER NOT NULL,
    created_at     REAL NOT NULL,
    created_by     TEXT
);
CREATE INDEX tiles_content ON tiles (content_sha256);

-- One row per distinct planning request (its id derives from the normalised request).
CREATE TABLE plans (
    id           TEXT PRIMARY KEY,
    request_key  TEXT NOT NULL UNIQUE,
    tile_id      TEXT NOT NULL,
    request      TEXT NOT NULL,
    status       TEXT NOT NULL CHECK (status IN ('queued', 'running', 'done', 'failed')),
    progress     TEXT NOT NULL DEFAULT '{}',
    attempts     INTEGER NOT NULL DEFAULT 0,
    lease        TEXT,
    worker_pid   INTEGER,
    error_code   TEXT,
    error_detail TEXT,
    created_at   REAL NOT NULL,
    started_at   REAL,
    finished_at  REAL,
    updated_at   REAL NOT NULL,
    created_by   TEXT
);
CREATE INDEX plans_queue ON plans (status, created_at);
CREATE INDEX plans_tile ON plans (tile_id);

CREATE TABLE plan_results (
    plan_id       TEXT PRIMARY KEY REFERENCES plans (id) ON DELETE CASCADE,
    summary       TEXT NOT NULL,
    path_geojson  TEXT NOT NULL,
    mission       TEXT,
    mission_error TEXT
);
