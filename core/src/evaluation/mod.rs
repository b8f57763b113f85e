//! Estimates against ground truth: the evaluation modes (b)–(f) on the phantom, and how they come through its
//! faults.

pub mod fault_recovery;
pub mod registration_figure;
pub mod registration_modes;

pub use fault_recovery::{fault_recoveries, Fault, FaultRecovery};
pub use registration_figure::{figure_fields, registration_figure, FigureRow};
pub use registration_modes::{field_errors, summarise, FieldError, ModeSummary, PhantomTruth};
