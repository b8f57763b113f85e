-- The port a running job streams its Rerun recording on (gRPC), while it runs; NULL otherwise.
ALTER TABLE jobs ADD COLUMN live_port INTEGER;
