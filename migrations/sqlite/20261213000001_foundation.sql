-- carina metadata schema, SQLite flavour. Times are Unix epoch milliseconds (UTC) so that both backends
-- share one representation and leases compare as plain integers.
CREATE TABLE projects (
    id          TEXT PRIMARY KEY NOT NULL,
    name        TEXT NOT NULL UNIQUE,
    description TEXT NOT NULL DEFAULT '',
    created_at  BIGINT NOT NULL,
    updated_at  BIGINT NOT NULL
);

-- A subject is one person or phantom, known inside its project by a pseudonymous label.
CREATE TABLE subjects (
    id          TEXT PRIMARY KEY NOT NULL,
    project_id  TEXT NOT NULL REFERENCES projects(id) ON DELETE CASCADE,
    label       TEXT NOT NULL,
    description TEXT NOT NULL DEFAULT '',
    created_at  BIGINT NOT NULL,
    updated_at  BIGINT NOT NULL,
    UNIQUE (project_id, label)
);

-- A session is one acquisition: its CT phases, videos, EM logs and calibrations.
CREATE TABLE sessions (
    id          TEXT PRIMARY KEY NOT NULL,
    subject_id  TEXT NOT NULL REFERENCES subjects(id) ON DELETE CASCADE,
    label       TEXT NOT NULL,
    acquired_on TEXT NULL,
    description TEXT NOT NULL DEFAULT '',
    created_at  BIGINT NOT NULL,
    updated_at  BIGINT NOT NULL,
    UNIQUE (subject_id, label)
);

CREATE TABLE jobs (
    id               TEXT PRIMARY KEY NOT NULL,
    session_id       TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    kind             TEXT NOT NULL,
    parameters       TEXT NOT NULL,
    state            TEXT NOT NULL CHECK (state IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    progress         DOUBLE PRECISION NOT NULL DEFAULT 0,
    stage            TEXT NOT NULL DEFAULT '',
    attempt          BIGINT NOT NULL DEFAULT 0,
    max_attempts     BIGINT NOT NULL,
    cancel_requested BIGINT NOT NULL DEFAULT 0,
    lease_owner      TEXT NULL,
    lease_expires_at BIGINT NULL,
    created_by       TEXT NOT NULL,
    created_at       BIGINT NOT NULL,
    started_at       BIGINT NULL,
    finished_at      BIGINT NULL,
    updated_at       BIGINT NOT NULL,
    error            TEXT NULL,
    result           TEXT NULL
);
CREATE INDEX jobs_by_state ON jobs (state, created_at);
CREATE INDEX jobs_by_session ON jobs (session_id, id);
CREATE INDEX jobs_by_update ON jobs (updated_at);

CREATE TABLE assets (
    id              TEXT PRIMARY KEY NOT NULL,
    session_id      TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    kind            TEXT NOT NULL,
    file_name       TEXT NOT NULL,
    media_type      TEXT NOT NULL,
    size_bytes      BIGINT NOT NULL,
    sha256          TEXT NOT NULL,
    created_by      TEXT NOT NULL,
    created_at      BIGINT NOT NULL,
    metadata        TEXT NOT NULL DEFAULT '{}',
    produced_by_job TEXT NULL REFERENCES jobs(id) ON DELETE SET NULL
);
CREATE INDEX assets_by_session ON assets (session_id, id);
CREATE INDEX assets_by_sha256 ON assets (sha256);
CREATE INDEX assets_by_job ON assets (produced_by_job);

CREATE TABLE job_inputs (
    job_id   TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    asset_id TEXT NOT NULL REFERENCES assets(id) ON DELETE CASCADE,
    position BIGINT NOT NULL,
    PRIMARY KEY (job_id, asset_id)
);

CREATE TABLE job_logs (
    id      INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id  TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    attempt BIGINT NOT NULL,
    at      BIGINT NOT NULL,
    level   TEXT NOT NULL,
    message TEXT NOT NULL
);
CREATE INDEX job_logs_by_job ON job_logs (job_id, id);
