-- Tags a lab puts on its projects, subjects, sessions and assets, to find and select them by (searches, data set
-- versions). `project_id` is the record's project, for reach and for removal with it.
CREATE TABLE tags (
    entity      TEXT NOT NULL,
    entity_id   TEXT NOT NULL,
    tag         TEXT NOT NULL,
    project_id  TEXT NOT NULL REFERENCES projects(id) ON DELETE CASCADE,
    created_by  TEXT NOT NULL,
    created_at  BIGINT NOT NULL,
    PRIMARY KEY (entity, entity_id, tag)
);
CREATE INDEX tags_by_tag ON tags (tag, project_id);
