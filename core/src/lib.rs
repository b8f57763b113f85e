//! carina-core: the science and the formats of carina, with no HTTP, SQL or Rerun in it.
//!
//! Coordinates are DICOM patient coordinates (LPS: x towards the patient's left, y posterior, z towards the
//! head), in millimetres, everywhere in this crate. Readers convert into it; writers convert out of it.

pub mod airway_model;
pub mod allocation_cap;
pub mod camera;
pub mod deformation;
pub mod deidentification;
pub mod dynamics;
pub mod em;
pub mod error;
pub mod evaluation;
pub mod formats;
pub mod localisation;
pub mod mesh;
pub mod model_files;
pub mod par_chunks;
pub mod phantom;
pub mod progress;
pub mod registration;
pub mod render;
pub mod segmentation;
pub mod shape_model;
pub mod skeleton;
pub mod video;
pub mod volume;

pub use error::FormatError;
pub use volume::{CtVolume, Voxels};
