//! Stages 4–8 of the airway model: control points on the surface, correspondence across phases, the Active
//! Shape Model of breathing and its quality measures, and the respiratory phase from a reference sensor.

pub mod active_shape_model;
pub mod control_points;
pub mod correspondence;
pub mod quality;
pub mod respiratory_phase;

pub use active_shape_model::ShapeModel;
