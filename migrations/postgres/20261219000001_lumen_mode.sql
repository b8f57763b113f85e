-- The tracker's lumen option (mode f_lumen: the particles outside the model's lumen weighted down) joins the
-- modes a pose may be stored in.
ALTER TABLE registered_poses DROP CONSTRAINT IF EXISTS registered_poses_mode_check;
ALTER TABLE registered_poses ADD CONSTRAINT registered_poses_mode_check
    CHECK (mode IN ('b', 'c', 'd', 'e', 'f', 'f_product', 'em_smoother', 'f_lumen'));
