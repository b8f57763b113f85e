-- Who made and who last changed each record, and an append-only log of every change: who, what, when, and the
-- record before and after (as JSON). Records made before this column existed were made without sign-in.
ALTER TABLE projects ADD COLUMN created_by TEXT NOT NULL DEFAULT 'anonymous';
ALTER TABLE projects ADD COLUMN updated_by TEXT NOT NULL DEFAULT 'anonymous';
ALTER TABLE subjects ADD COLUMN created_by TEXT NOT NULL DEFAULT 'anonymous';
ALTER TABLE subjects ADD COLUMN updated_by TEXT NOT NULL DEFAULT 'anonymous';
ALTER TABLE sessions ADD COLUMN created_by TEXT NOT NULL DEFAULT 'anonymous';
ALTER TABLE sessions ADD COLUMN updated_by TEXT NOT NULL DEFAULT 'anonymous';
ALTER TABLE assets ADD COLUMN updated_by TEXT NULL;
UPDATE assets SET updated_by = created_by;

-- No foreign keys: the log outlives what it describes (a deleted project's entries stay).
CREATE TABLE audit_log (
    id          TEXT PRIMARY KEY NOT NULL,
    at          BIGINT NOT NULL,
    actor       TEXT NOT NULL,
    action      TEXT NOT NULL,
    entity      TEXT NOT NULL,
    entity_id   TEXT NOT NULL,
    project_id  TEXT NULL,
    before      TEXT NULL,
    after       TEXT NULL
);
CREATE INDEX audit_by_project ON audit_log (project_id, id);
CREATE INDEX audit_by_entity ON audit_log (entity_id, id);
