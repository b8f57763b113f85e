//! Stage 3 of the airway model: the lumen's surface as a watertight triangle mesh, smoothed without shrinking,
//! and its export to the formats other tools read.

pub mod export;
pub mod lumen_field;
pub mod marching_cubes;
mod simplification;
pub mod taubin;
pub mod triangle_grid;
mod triangle_mesh;

pub use triangle_mesh::{MeshTopology, TriangleMesh};
