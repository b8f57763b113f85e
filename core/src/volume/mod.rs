//! Volumes and their geometry.

mod ct_volume;
pub mod slice;

pub use ct_volume::{CtVolume, GeometryError, Voxels};
