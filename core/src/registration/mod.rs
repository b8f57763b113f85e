//! Registration: the EM tracker's field generator onto the CT (paired fiducials today; the tracked path against
//! the centre lines, and the video against renders, to come).

pub mod field_pyramid;
pub mod field_quality;
pub mod paired_points;
pub mod pose_search;
pub mod pq_space;
pub mod roll;
pub mod similarity;
pub mod video_field;

pub use field_pyramid::FieldPyramid;
pub use field_quality::{FieldQuality, QualityLimits, Refusal};
pub use paired_points::{register, target_error_rms, PairedPointRegistration, PairedPointsError};
pub use pose_search::{refine_pose, PoseEstimate, PoseSearch};
pub use pq_space::{normal_of, pq_from_video, PqField, ShadedField, ShadingModel};
pub use roll::{recover_roll, rolled, wrap_degrees, RollEstimate, RollSearch, SearchLevel};
pub use similarity::{Observation, Similarity};
pub use video_field::{FieldParity, SensorResponse, VideoField};
