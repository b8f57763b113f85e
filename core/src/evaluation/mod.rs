//! Estimates against ground truth: the evaluation modes (b)–(f) on the phantom, how they come through its
//! faults, and how far the people reviewing them agree.

pub mod fault_recovery;
pub mod line_chart;
pub mod rater_agreement;
pub mod registration_figure;
pub mod registration_modes;
pub mod tracking_figures;

pub use fault_recovery::{fault_recoveries, faults_in, Fault, FaultRecovery};
pub use rater_agreement::{cohen_kappa, fleiss_kappa, roll_agreement, RollAgreement};
pub use registration_figure::{figure_fields, registration_figure, FigureRow};
pub use registration_modes::{field_errors, summarise, FieldError, ModeSummary, PhantomTruth};
pub use tracking_figures::{distance_figure, error_figure};
