-- One-time log-in links (what `carina demo` prints): a secret good for one log-in within minutes, kept as its
-- SHA-256 like every other secret, and gone once used.
CREATE TABLE login_tickets (
    token_sha256 TEXT PRIMARY KEY NOT NULL,
    user_id      TEXT NOT NULL REFERENCES users(id) ON DELETE CASCADE,
    created_at   BIGINT NOT NULL,
    expires_at   BIGINT NOT NULL
);
