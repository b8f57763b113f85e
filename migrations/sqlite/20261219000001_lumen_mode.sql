-- The tracker's lumen option (mode f_lumen: the particles outside the model's lumen weighted down) joins the
-- modes a pose may be stored in. SQLite cannot change a CHECK in place: the table is built again with its rows.
CREATE TABLE registered_poses_next (
    job_id     TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,
    mode       TEXT NOT NULL CHECK (mode IN ('b', 'c', 'd', 'e', 'f', 'f_product', 'em_smoother', 'f_lumen')),
    frame      INTEGER NOT NULL,
    field      TEXT NOT NULL CHECK (field IN ('top', 'bottom', 'whole')),
    time_s     REAL NOT NULL,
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
    -- The tracker's spread (RMS distance of its particles from their mean, mm; of their view directions, degrees;
    -- the roll's standard deviation) and `em=…;image=…;roll=…`; NULL for the registration's modes.
    position_spread_mm   REAL NULL,
    direction_spread_deg REAL NULL,
    roll_sd_deg          REAL NULL,
    measurements_used    TEXT NULL,
    PRIMARY KEY (job_id, mode, frame, field)
);
INSERT INTO registered_poses_next
    SELECT job_id, mode, frame, field, time_s, x, y, z, qw, qx, qy, qz, roll_deg, similarity, quality, status,
           refusal, b1, position_spread_mm, direction_spread_deg, roll_sd_deg, measurements_used
    FROM registered_poses;
DROP TABLE registered_poses;
ALTER TABLE registered_poses_next RENAME TO registered_poses;
