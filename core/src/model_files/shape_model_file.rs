//! `shape_model.json` (format `carina-shape-model`): the Active Shape Model of breathing over the phases' control
//! points, in CT LPS mm, and where its deformation basis lies ([`DeformationLayout`], read by
//! [`super::DeformationFile`]).

use serde::{Deserialize, Serialize};

use super::VersionedJson;
use crate::airway_model::MotionModel;
use crate::shape_model::control_points::PointLabel;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeModelFile {
    /// Always `CT LPS mm`.
    pub coordinates: String,
    /// Each phase's source and its shape coefficients b.
    pub phases: Vec<PhaseShape>,
    /// The phase whose mesh the basis deforms.
    pub reference_phase: usize,
    /// Control points; the shape vectors are 3 × points long (x, y, z of each point in turn).
    pub points: usize,
    /// What each control point is, in the reference phase's branch ids.
    pub labels: Vec<PointLabel>,
    /// The mean shape s̄.
    pub mean: Vec<f64>,
    /// The modes P (unit vectors, largest variance first).
    pub modes: Vec<Vec<f64>>,
    /// λ_k, mm².
    pub variances: Vec<f64>,
    /// λ_k as a share of the total.
    pub explained: Vec<f64>,
    /// The reference mesh's file (PLY), beside this one.
    pub reference_mesh: String,
    pub deformation: DeformationLayout,
    /// Indices of the control points used as RBF centres.
    pub rbf_centres: Vec<usize>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhaseShape {
    pub source: String,
    pub b: Vec<f64>,
}

/// The counts [`super::DeformationFile`] needs to read `deformation.bin`, and that file's name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeformationLayout {
    pub file: String,
    /// V: the reference mesh's vertices.
    pub vertices: usize,
    /// T: its triangles.
    pub triangles: usize,
    /// K: the modes with a displacement field.
    pub modes: usize,
    /// √λ_k: one standard deviation of each mode, the scale of the viewer's slider.
    pub b_sd: Vec<f64>,
    /// The layout in words, for a person opening the file.
    pub layout: String,
}

pub const DEFORMATION_FILE: &str = "deformation.bin";
pub const REFERENCE_MESH_FILE: &str = "reference_mesh.ply";

impl ShapeModelFile {
    /// The mean shape's control points.
    /// The Active Shape Model the file holds (its mean, modes, variances and the training phases' b).
    pub fn active_shape_model(&self) -> crate::shape_model::ShapeModel {
        crate::shape_model::ShapeModel {
            mean: self.mean.clone(),
            modes: self.modes.clone(),
            variances: self.variances.clone(),
            training_b: self.phases.iter().map(|p| p.b.clone()).collect(),
        }
    }

    pub fn mean_points(&self) -> Vec<nalgebra::Point3<f64>> {
        self.mean
            .chunks_exact(3)
            .map(|c| nalgebra::Point3::new(c[0], c[1], c[2]))
            .collect()
    }

    /// The file of `model`, whose phases came from `sources`.
    pub fn of(model: &MotionModel, sources: &[String]) -> Self {
        let mesh = &model.reference_mesh;
        Self {
            coordinates: "CT LPS mm".into(),
            phases: sources
                .iter()
                .zip(&model.model.training_b)
                .map(|(s, b)| PhaseShape {
                    source: s.clone(),
                    b: b.clone(),
                })
                .collect(),
            reference_phase: model.reference,
            points: model.model.points(),
            labels: model.labels.clone(),
            mean: model.model.mean.clone(),
            modes: model.model.modes.clone(),
            variances: model.model.variances.clone(),
            explained: model.model.explained(),
            reference_mesh: REFERENCE_MESH_FILE.into(),
            deformation: DeformationLayout {
                file: DEFORMATION_FILE.into(),
                vertices: mesh.vertices.len(),
                triangles: mesh.triangles.len(),
                modes: model.basis.modes.len(),
                b_sd: model.model.variances.iter().map(|v| v.sqrt()).collect(),
                layout: super::deformation_file::LAYOUT.into(),
            },
            rbf_centres: model.basis.centres.clone(),
        }
    }
}

impl VersionedJson for ShapeModelFile {
    const FORMAT: &'static str = "carina-shape-model";
    const VERSION: u32 = 1;
}
