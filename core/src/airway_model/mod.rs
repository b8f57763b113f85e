//! The §2.1 pipeline end to end: CT phases → mask, skeleton, mesh → shape model → deformation basis; one call.

pub mod motion_model;
pub mod pipeline;
pub mod volume_analysis;

pub use motion_model::{build, ModelOptions, MotionModel};
pub use pipeline::{run, PhaseInput, PipelineError, PipelineOptions, PipelineOutput};
pub use volume_analysis::{analyse, AirwayAnalysis, AirwayError, AirwayInput, AirwayOptions};
