-- An asset a finished job used is not forgotten when it is deleted: its row stays as a tombstone (who deleted
-- it and when), the job keeps naming it among its inputs, and its content goes once nothing else refers to it.
ALTER TABLE assets ADD COLUMN deleted_at BIGINT NULL;
ALTER TABLE assets ADD COLUMN deleted_by TEXT NULL;
