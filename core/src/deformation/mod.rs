//! Deforming meshes from sparse control points.

pub mod rbf;
