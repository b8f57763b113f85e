//! Estimates against ground truth: the registration's evaluation modes (b)–(e) on the phantom.

pub mod registration_figure;
pub mod registration_modes;

pub use registration_figure::{figure_fields, registration_figure, FigureRow};
pub use registration_modes::{field_errors, summarise, FieldError, ModeSummary, PhantomTruth};
