//! Points that move with breathing: control points, their correspondence across phases, the Active Shape Model.

pub mod active_shape_model;
pub mod control_points;
pub mod correspondence;
pub mod quality;
pub mod respiratory_phase;

pub use active_shape_model::ShapeModel;
