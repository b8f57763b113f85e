-- A record's version, raised by one on every change: its ETag, so that a client's `If-Match` can say which
-- version its edit was made against and an edit made against an older one is refused instead of lost.
ALTER TABLE projects ADD COLUMN version BIGINT NOT NULL DEFAULT 1;
ALTER TABLE subjects ADD COLUMN version BIGINT NOT NULL DEFAULT 1;
ALTER TABLE sessions ADD COLUMN version BIGINT NOT NULL DEFAULT 1;
ALTER TABLE assets ADD COLUMN version BIGINT NOT NULL DEFAULT 1;
