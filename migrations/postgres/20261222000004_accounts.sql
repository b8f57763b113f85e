-- People and how they prove who they are. Secrets are never stored: passwords as argon2id hashes, session and
-- API tokens as their SHA-256 (each is 256 random bits, so a digest cannot be guessed back).
CREATE TABLE users (
    id            TEXT PRIMARY KEY NOT NULL,
    name          TEXT NOT NULL UNIQUE,
    password_hash TEXT NOT NULL,
    is_admin      BIGINT NOT NULL DEFAULT 0,
    created_at    BIGINT NOT NULL,
    created_by    TEXT NOT NULL,
    -- Consecutive failed log-ins, and until when the next attempt is refused without being checked.
    failed_logins BIGINT NOT NULL DEFAULT 0,
    locked_until  BIGINT NULL
);

CREATE TABLE login_sessions (
    token_sha256 TEXT PRIMARY KEY NOT NULL,
    user_id      TEXT NOT NULL REFERENCES users(id) ON DELETE CASCADE,
    -- Sent back by the pages on every change: a cookie alone does not make a request carina's own.
    csrf_token   TEXT NOT NULL,
    created_at   BIGINT NOT NULL,
    expires_at   BIGINT NOT NULL
);
CREATE INDEX login_sessions_by_user ON login_sessions (user_id);

CREATE TABLE api_tokens (
    id           TEXT PRIMARY KEY NOT NULL,
    user_id      TEXT NOT NULL REFERENCES users(id) ON DELETE CASCADE,
    name         TEXT NOT NULL,
    token_sha256 TEXT NOT NULL UNIQUE,
    can_write    BIGINT NOT NULL,
    -- A JSON array of project ids the token is limited to; NULL for every project its user may reach.
    projects     TEXT NULL,
    created_at   BIGINT NOT NULL,
    expires_at   BIGINT NOT NULL,
    revoked_at   BIGINT NULL,
    UNIQUE (user_id, name)
);

-- A person's role in a project: owner, curator (data), reviewer (labels) or viewer (read).
CREATE TABLE memberships (
    project_id TEXT NOT NULL REFERENCES projects(id) ON DELETE CASCADE,
    user_id    TEXT NOT NULL REFERENCES users(id) ON DELETE CASCADE,
    role       TEXT NOT NULL CHECK (role IN ('owner', 'curator', 'reviewer', 'viewer')),
    granted_at BIGINT NOT NULL,
    granted_by TEXT NOT NULL,
    PRIMARY KEY (project_id, user_id)
);
CREATE INDEX memberships_by_user ON memberships (user_id);
