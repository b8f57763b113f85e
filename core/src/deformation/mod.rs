//! Meshes moved by displacements given at sparse control points: radial basis function interpolation (Eq. 4).

pub mod rbf;
