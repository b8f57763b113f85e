//! Volumes and their geometry.

mod ct_volume;

pub use ct_volume::{CtVolume, GeometryError, Voxels};
