-- The secret each project derives its de-identified UIDs and its subjects' date shifts from (64 hex digits),
-- made the first time the project ingests DICOM.
CREATE TABLE project_keys (
    project_id          TEXT PRIMARY KEY NOT NULL REFERENCES projects(id) ON DELETE CASCADE,
    deidentification    TEXT NOT NULL,
    created_at          BIGINT NOT NULL
);

-- The file as it was uploaded, beside the de-identified asset made from it, where the lab keeps originals.
CREATE TABLE asset_originals (
    asset_id    TEXT PRIMARY KEY NOT NULL REFERENCES assets(id) ON DELETE CASCADE,
    sha256      TEXT NOT NULL,
    size_bytes  BIGINT NOT NULL,
    file_name   TEXT NOT NULL,
    created_at  BIGINT NOT NULL
);
CREATE INDEX asset_originals_by_sha256 ON asset_originals (sha256);
