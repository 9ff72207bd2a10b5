-- Products of the endpoint-independent planner stages (mesh, features, distance fields).
-- key = sha256(stage, tile id, parameter fingerprints, planner.ALGORITHM_VERSION, codec
-- version); checksum = sha256 of payload, checked on every read.
CREATE TABLE stage_cache (
    key               TEXT PRIMARY KEY,
    stage             TEXT NOT NULL,
    tile_id           TEXT NOT NULL,
    algorithm_version TEXT NOT NULL,
    codec_version     INTEGER NOT NULL,
    checksum          TEXT NOT NULL,
    size_bytes        INTEGER NOT NULL,
    created_at        REAL NOT NULL,
    last_used_at      REAL NOT NULL,
    payload           BLOB NOT NULL
);
CREATE INDEX stage_cache_tile ON stage_cache (tile_id);
CREATE INDEX stage_cache_lru ON stage_cache (last_used_at);
