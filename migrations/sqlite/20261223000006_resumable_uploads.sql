-- Uploads in progress by the tus 1.0 protocol: the bytes received so far sit in `<data_dir>/uploads/<id>.part`;
-- `received` is how many of them are on stable storage (what HEAD answers). Once all have arrived the file is
-- ingested like any upload and `asset_id` names the asset it became.
CREATE TABLE resumable_uploads (
    id          TEXT PRIMARY KEY NOT NULL,
    session_id  TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    kind        TEXT NOT NULL,
    file_name   TEXT NOT NULL,
    media_type  TEXT NOT NULL,
    length      BIGINT NOT NULL,
    received    BIGINT NOT NULL DEFAULT 0,
    asset_id    TEXT NULL REFERENCES assets(id) ON DELETE SET NULL,
    created_by  TEXT NOT NULL,
    created_at  BIGINT NOT NULL,
    updated_at  BIGINT NOT NULL
);
CREATE INDEX resumable_uploads_by_session ON resumable_uploads (session_id, id);
