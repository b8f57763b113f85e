//! Localisation over time (the paper's section 2.2): the camera followed from field to field by Condensation,
//! fusing the EM tip and the image registration through learned dynamics.

mod condensation;

pub use condensation::{Condensation, Estimate, Fusion, Measurement, MeasurementError};
