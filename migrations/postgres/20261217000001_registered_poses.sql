-- Every pose a register-video job found: one row per video field and evaluation mode, stored with the job's
-- success in one transaction, so that the review pages can page through them.
CREATE TABLE registered_poses (
    job_id     TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    mode       TEXT NOT NULL CHECK (mode IN ('b', 'c', 'd', 'e')),
    frame      BIGINT NOT NULL,
    field      TEXT NOT NULL CHECK (field IN ('top', 'bottom', 'whole')),
    time_s     DOUBLE PRECISION NOT NULL,
    -- The camera's pose in the CT (LPS mm, OpenCV camera axes); NULL where the field had no EM sample.
    x          DOUBLE PRECISION NULL,
    y          DOUBLE PRECISION NULL,
    z          DOUBLE PRECISION NULL,
    qw         DOUBLE PRECISION NULL,
    qx         DOUBLE PRECISION NULL,
    qy         DOUBLE PRECISION NULL,
    qz         DOUBLE PRECISION NULL,
    roll_deg   DOUBLE PRECISION NOT NULL,
    similarity DOUBLE PRECISION NULL,
    quality    DOUBLE PRECISION NULL,
    status     TEXT NOT NULL,
    refusal    TEXT NULL,
    b1         DOUBLE PRECISION NOT NULL,
    PRIMARY KEY (job_id, mode, frame, field)
);
