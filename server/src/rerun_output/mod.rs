//! What carina gives the Rerun viewer: a recording (`.rrd`, Rerun 0.36.3's format) of each tracking job, written
//! by the job beside its other files.

mod track_recording;

pub use track_recording::{write_track_recording, TrackRecording};
