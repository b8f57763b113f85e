//! Volumes and their geometry.

pub mod bit_volume;
mod ct_volume;
pub mod mask_runs;
pub mod neighbourhood;
pub mod slice;
mod voxel_mask;

pub use bit_volume::BitVolume;
pub use ct_volume::{CtVolume, GeometryError, Voxels};
pub use mask_runs::{MaskRuns, Run};
pub use voxel_mask::{VoxelGrid, VoxelMask};
