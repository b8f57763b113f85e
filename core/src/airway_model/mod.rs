//! The airway motion model end to end (section 2.1 of the paper and Eq. 4): each stage is a plain function in
//! its own module ([`crate::segmentation`], [`crate::skeleton`], [`crate::mesh`], [`crate::shape_model`],
//! [`crate::deformation`]); this module runs them in order with progress and puts their reports together.

pub mod motion_model;
pub mod volume_analysis;

pub use motion_model::{build, ModelOptions, MotionModel};
pub use volume_analysis::{analyse, AirwayAnalysis, AirwayError, AirwayInput, AirwayOptions};
