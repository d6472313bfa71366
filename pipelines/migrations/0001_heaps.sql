-- heapscan's one schema, for SQLite and PostgreSQL alike: the SQL here is what both accept.
-- Times are milliseconds since the Unix epoch (UTC); ids are text the program makes.

-- One row per heap: from a batch manifest (origin 'batch') or an upload to the service (origin 'upload').
-- state: queued → running → done | failed. A running heap is leased to one worker until lease_until_ms.
CREATE TABLE heaps (
    id TEXT PRIMARY KEY,
    origin TEXT NOT NULL,
    images TEXT NOT NULL,
    idempotency_key TEXT UNIQUE,
    options TEXT NOT NULL,
    photo_count BIGINT NOT NULL,
    state TEXT NOT NULL,
    stage TEXT,
    progress DOUBLE PRECISION,
    attempts BIGINT NOT NULL,
    lease_owner TEXT,
    lease_until_ms BIGINT,
    result TEXT,
    error TEXT,
    advice TEXT,
    lat_deg DOUBLE PRECISION,
    lon_deg DOUBLE PRECISION,
    volume_m3 DOUBLE PRECISION,
    volume_low_m3 DOUBLE PRECISION,
    volume_high_m3 DOUBLE PRECISION,
    scale_source TEXT,
    photos TEXT,
    seconds DOUBLE PRECISION,
    created_ms BIGINT NOT NULL,
    updated_ms BIGINT NOT NULL
);
CREATE INDEX heaps_queue ON heaps (state, created_ms);
CREATE INDEX heaps_created ON heaps (created_ms);

-- Bearer tokens of the service, by their SHA-256 (hex); the token itself is shown once and never stored.
CREATE TABLE tokens (
    hash TEXT PRIMARY KEY,
    label TEXT NOT NULL,
    created_ms BIGINT NOT NULL
);
