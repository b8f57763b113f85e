-- Every pose a register-video job found: one row per video field and evaluation mode, stored with the job's
-- success in one transaction, so that the review pages can page through them.
CREATE TABLE registered_poses (
    job_id     TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    mode       TEXT NOT NULL CHECK (mode IN ('b', 'c', 'd', 'e')),
    frame      INTEGER NOT NULL,
    field      TEXT NOT NULL CHECK (field IN ('top', 'bottom', 'whole')),
    time_s     REAL NOT NULL,
    -- The camera's pose in the CT (LPS mm, OpenCV camera axes); NULL where the field had no EM sample.
    x          REAL NULL,
    y          REAL NULL,
    z          REAL NULL,
    qw         REAL NULL,
    qx         REAL NULL,
    qy         REAL NULL,
    qz         REAL NULL,
    roll_deg   REAL NOT NULL,
    similarity REAL NULL,
    quality    REAL NULL,
    status     TEXT NOT NULL,
    refusal    TEXT NULL,
    b1         REAL NOT NULL,
    PRIMARY KEY (job_id, mode, frame, field)
);
