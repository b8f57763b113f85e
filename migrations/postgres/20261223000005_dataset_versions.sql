-- Immutable, named snapshots of a selection of a project's assets: the manifest (canonical JSON, with every
-- asset's SHA-256) is written once and never changed; its own SHA-256 is what a paper cites beside the id.
CREATE TABLE dataset_versions (
    id                  TEXT PRIMARY KEY NOT NULL,
    project_id          TEXT NOT NULL REFERENCES projects(id) ON DELETE CASCADE,
    name                TEXT NOT NULL,
    description         TEXT NOT NULL DEFAULT '',
    manifest            TEXT NOT NULL,
    manifest_sha256     TEXT NOT NULL,
    -- The labels of the selection's tracked videos as they stood, one CSV per job (JSON: path -> text).
    label_files         TEXT NOT NULL DEFAULT '{}',
    created_by          TEXT NOT NULL,
    created_at          BIGINT NOT NULL,
    UNIQUE (project_id, name)
);
CREATE INDEX dataset_versions_by_project ON dataset_versions (project_id, id);

-- The blobs a version holds, so that collection keeps them after their assets are deleted.
CREATE TABLE dataset_version_blobs (
    version_id  TEXT NOT NULL REFERENCES dataset_versions(id) ON DELETE CASCADE,
    sha256      TEXT NOT NULL,
    PRIMARY KEY (version_id, sha256)
);
CREATE INDEX dataset_version_blobs_by_sha256 ON dataset_version_blobs (sha256);
