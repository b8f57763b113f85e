//! Localisation over time (the paper's section 2.2): the camera followed from field to field by Condensation,
//! fusing the EM tip and the image registration through learned dynamics, the roll followed on its own, and the
//! EM-only baseline a user without images would have.

mod airway_lumen;
mod camera_tracking;
mod condensation;
mod em_smoother;
mod roll_track;

pub use airway_lumen::{AirwayLumen, LumenOptions};
pub use camera_tracking::{
    add_smoothed, constant_velocity_dynamics, curvature_covariance, default_camera_dynamics,
    field_step, smooth_em, track_camera, track_camera_watched, track_camera_within,
    track_registration, track_registration_watched, Anchor, CameraTrack, EmUse, FieldWatch,
    ImageUse, ParticleCloud, RollUse, SmootherOptions, TrackedField, TrackingError,
    TrackingOptions,
};
pub use condensation::{Condensation, Estimate, Fusion, Measurement, MeasurementError};
pub use em_smoother::ConstantVelocity;
pub use roll_track::{ReadingSource, RollReading, RollTrack, RollTracking};
