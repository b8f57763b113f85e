//! Registration: the EM tracker's field generator onto the CT (paired fiducials, or the tracked path against the
//! centre lines), and the video against renders of the airway (pq-space), field by field.

pub mod centre_line_icp;
pub mod field_pyramid;
pub mod field_quality;
pub mod image_turn;
pub mod paired_points;
pub mod pose_search;
pub mod pq_space;
pub mod roll;
pub mod roll_continuity;
pub mod similarity;
pub mod tracked_camera;
pub mod video_field;
pub mod video_registration;

pub use centre_line_icp::{
    register_breathing_path, register_path, register_tracked_path, CentreLines, IcpOptions,
    IcpRegistration, PathRegistrationError, TipSample,
};
pub use field_pyramid::{FieldPyramid, PyramidLayout};
pub use field_quality::{FieldQuality, QualityLimits, Refusal};
pub use paired_points::{register, target_error_rms, PairedPointRegistration, PairedPointsError};
pub use pose_search::{refine_pose, PoseEstimate, PoseSearch};
pub use pq_space::{normal_of, pq_from_video, PqField, ShadedField, ShadingModel};
pub use roll::{
    recover_roll, recover_roll_about, rolled, wrap_degrees, LensPlaces, RollEstimate, RollRig,
    RollSearch, RollSweep, SearchLevel,
};
pub use roll_continuity::{RollBelief, RollContinuity};
pub use similarity::{Observation, Similarity};
pub use tracked_camera::{roll_between, view_angle_between, TrackerRig};
pub use video_field::{FieldLayout, FieldParity, SensorResponse, VideoField};
pub use video_registration::{
    register_video, FieldOrder, FieldRegistration, FrameSource, Mode, ModePose, PoseStatus,
    RegistrationError, RegistrationInputs, RegistrationOptions, VideoRegistration,
};
