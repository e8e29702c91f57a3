-- The session store: maps with every revision, sessions with their start, and each session's
-- event log. One schema for SQLite and PostgreSQL (TEXT and BIGINT only). Revisions are the
-- grid's 64-bit fingerprint as 16 hex digits; times are milliseconds since the Unix epoch.

CREATE TABLE map_revisions (
    map_id TEXT NOT NULL,
    revision TEXT NOT NULL,
    -- "bundled" (from the maps folder) or "uploaded"
    source TEXT NOT NULL,
    -- the grid in MovingAI text
    grid TEXT NOT NULL,
    created_ms BIGINT NOT NULL,
    PRIMARY KEY (map_id, revision)
);

-- The revision new events of a map's sessions use; `version` counts its changes, so a change
-- made from a stale head is refused (compare and swap).
CREATE TABLE map_heads (
    map_id TEXT PRIMARY KEY,
    revision TEXT NOT NULL,
    version BIGINT NOT NULL
);

CREATE TABLE sessions (
    id TEXT PRIMARY KEY,
    map_id TEXT NOT NULL,
    -- the map revision the session started on
    map_revision TEXT NOT NULL,
    policy TEXT NOT NULL,
    -- SHA-256 of the model file the session started with (none for a heuristic)
    model_sha256 TEXT,
    -- the u64 seed, its bits as a signed 64-bit integer
    seed BIGINT NOT NULL,
    -- the instance as created (JSON, `map` = the map id)
    instance TEXT NOT NULL,
    -- the assignments creating the session answered (JSON)
    first_reply TEXT NOT NULL,
    created_ms BIGINT NOT NULL
);

-- Every accepted event, numbered from 1 per session: a replica appends the number it expects,
-- and the primary key makes exactly one of two racing replicas win.
CREATE TABLE events (
    session_id TEXT NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
    seq BIGINT NOT NULL,
    -- the client's id for the event, when it gave one: a retry is answered from the log
    event_id TEXT,
    event TEXT NOT NULL,
    -- the map revision the event was applied on
    map_revision TEXT NOT NULL,
    reply TEXT NOT NULL,
    at_ms BIGINT NOT NULL,
    PRIMARY KEY (session_id, seq),
    UNIQUE (session_id, event_id)
);
