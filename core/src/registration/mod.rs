//! Registration: the EM tracker's field generator onto the CT (paired fiducials today; the tracked path against
//! the centre lines, and the video against renders, to come).

pub mod paired_points;

pub use paired_points::{register, target_error_rms, PairedPointRegistration, PairedPointsError};
