-- The tracker's poses beside the registration's: the modes of a track-video job (f, its product, the EM-only
-- smoother) join (b)–(e), and a pose may carry the tracker's spread and the measurements it used.
ALTER TABLE registered_poses DROP CONSTRAINT IF EXISTS registered_poses_mode_check;
ALTER TABLE registered_poses ADD CONSTRAINT registered_poses_mode_check
    CHECK (mode IN ('b', 'c', 'd', 'e', 'f', 'f_product', 'em_smoother'));
-- The tracker's spread (RMS distance of its particles from their mean, mm; of their view directions, degrees; the
-- roll's standard deviation) and `em=…;image=…;roll=…`; NULL for the registration's modes.
ALTER TABLE registered_poses ADD COLUMN position_spread_mm DOUBLE PRECISION NULL;
ALTER TABLE registered_poses ADD COLUMN direction_spread_deg DOUBLE PRECISION NULL;
ALTER TABLE registered_poses ADD COLUMN roll_sd_deg DOUBLE PRECISION NULL;
ALTER TABLE registered_poses ADD COLUMN measurements_used TEXT NULL;
