//! What carina gives the Rerun viewer: a recording (`.rrd`, Rerun 0.36.3's format) of each tracking job, written
//! by the job beside its other files and streamed live over gRPC while it runs, and the 0.36.3 web viewer's own
//! files, which carina serves so that its pages can show either.

mod live_stream;
mod track_recording;
mod web_viewer;

pub use live_stream::{own_origins, LivePort, LiveStreams};
pub use track_recording::{
    field_number, TrackRecorder, TrackRecording, TrackScene, RECORDING_FILE,
};
pub use web_viewer::{viewer_file, ViewerFile, VIEWER_VERSION};
