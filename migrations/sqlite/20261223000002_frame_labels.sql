-- What reviewers say about each field of a tracked or registered video: accept the pose, accept it with a
-- corrected roll, or reject it with reasons. Rows are never changed: each edit is the next version of one rater's
-- label of one field, so the table is the history and a label's current value is its latest version. The unique
-- version makes two writers of the same label unable to both append the same next version.
CREATE TABLE frame_labels (
    id       TEXT PRIMARY KEY NOT NULL,
    job_id   TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    frame    BIGINT NOT NULL,
    field    TEXT NOT NULL CHECK (field IN ('top', 'bottom', 'whole')),
    rater_id TEXT NOT NULL REFERENCES users(id),
    rater    TEXT NOT NULL,
    version  BIGINT NOT NULL,
    -- The pose reviewed: the job's mode (b to f) the rater was shown.
    mode     TEXT NOT NULL,
    -- accept, correct (accept with roll_deg), reject (with reasons), or clear (no label any more).
    verdict  TEXT NOT NULL CHECK (verdict IN ('accept', 'correct', 'reject', 'clear')),
    roll_deg REAL NULL,
    -- A JSON array of blur, bubbles, specular, outside_airway, wrong_branch, other.
    reasons  TEXT NOT NULL,
    note     TEXT NOT NULL,
    at       BIGINT NOT NULL,
    UNIQUE (job_id, frame, field, rater_id, version)
);
CREATE INDEX frame_labels_by_rater ON frame_labels (job_id, rater_id, frame, field);
