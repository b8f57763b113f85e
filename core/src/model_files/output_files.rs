//! The files of the airway model, named and typed once: what `carina airway` and `carina model` write into a
//! folder and what the `build-airway-model` job stores as assets are the same list.

use std::path::Path;

use super::{AirwayReport, DeformationFile, ModelReport, ShapeModelFile, VersionedJson};
use crate::airway_model::{AirwayAnalysis, MotionModel};
use crate::error::FormatError;
use crate::mesh::export::{self, MeshFormat};

/// What a file is to whoever stores it (the server files each role under an asset kind).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputRole {
    /// A label volume (NIfTI): the airway mask.
    Mask,
    /// The centre-line tree (JSON, VTP).
    Skeleton,
    Mesh,
    Report,
    /// `shape_model.json` and `deformation.bin`.
    ShapeModel,
    /// A registration's `poses.csv` and its per-field errors.
    Poses,
    /// Learned dynamics (`dynamics.json`).
    Dynamics,
}

#[derive(Debug, Clone)]
pub struct OutputFile {
    pub name: String,
    pub role: OutputRole,
    pub media_type: &'static str,
    pub bytes: Vec<u8>,
}

fn mesh_media_type(format: MeshFormat) -> &'static str {
    match format {
        MeshFormat::Stl => "model/stl",
        MeshFormat::Ply => "application/x-ply",
        MeshFormat::Obj => "model/obj",
        MeshFormat::Vtp => "application/xml",
    }
}

/// Stages 1–4 of one volume, each name after `prefix`: the mask, the skeleton (JSON and VTP), the mesh in four
/// formats, and the report.
pub fn airway_files(
    analysis: &AirwayAnalysis,
    report: &AirwayReport,
    prefix: &str,
) -> Vec<OutputFile> {
    let skeleton = &analysis.skeleton;
    let skeleton_vtp = || {
        let lines: Vec<Vec<nalgebra::Point3<f64>>> = skeleton
            .branches
            .iter()
            .map(|b| b.points.iter().map(|&p| p.into()).collect())
            .collect();
        let radii: Vec<Vec<f64>> = skeleton
            .branches
            .iter()
            .map(|b| b.radii_mm.clone())
            .collect();
        let generations: Vec<i64> = skeleton
            .branches
            .iter()
            .map(|b| i64::from(b.generation))
            .collect();
        export::vtp_polylines(&lines, ("radius_mm", &radii), ("generation", &generations))
            .into_bytes()
    };
    let mut planned: Vec<Planned<'_>> = vec![
        (
            format!("{prefix}mask.nii.gz"),
            OutputRole::Mask,
            "application/gzip",
            Box::new(|| crate::formats::nifti::encode_gz(&analysis.mask.to_volume())),
        ),
        (
            format!("{prefix}skeleton.json"),
            OutputRole::Skeleton,
            "application/json",
            Box::new(|| serde_json::to_vec_pretty(skeleton).unwrap_or_default()),
        ),
        (
            format!("{prefix}skeleton.vtp"),
            OutputRole::Skeleton,
            "application/xml",
            Box::new(skeleton_vtp),
        ),
    ];
    for format in MeshFormat::ALL {
        planned.push((
            format!("{prefix}mesh.{}", format.extension()),
            OutputRole::Mesh,
            mesh_media_type(format),
            Box::new(move || format.encode(&analysis.mesh)),
        ));
    }
    planned.push((
        format!("{prefix}report.json"),
        OutputRole::Report,
        "application/json",
        Box::new(|| report.to_json()),
    ));
    encode_all(planned)
}

/// A file to encode: its name, role, media type and how to make its bytes.
type Planned<'a> = (
    String,
    OutputRole,
    &'static str,
    Box<dyn Fn() -> Vec<u8> + Send + Sync + 'a>,
);

/// The files' bytes, encoded in parallel (the mask's gzip and the four meshes each take a good fraction of a
/// second on a chest), in the order planned.
fn encode_all(planned: Vec<Planned<'_>>) -> Vec<OutputFile> {
    use rayon::prelude::*;
    planned
        .into_par_iter()
        .map(|(name, role, media_type, encode)| OutputFile {
            name,
            role,
            media_type,
            bytes: encode(),
        })
        .collect()
}

/// The model over all phases: `shape_model.json`, `deformation.bin`, the reference mesh and `report.json`.
pub fn model_files(
    model: &MotionModel,
    shape_model: &ShapeModelFile,
    report: &ModelReport,
) -> Vec<OutputFile> {
    vec![
        OutputFile {
            name: "shape_model.json".into(),
            role: OutputRole::ShapeModel,
            media_type: "application/json",
            bytes: shape_model.to_json(),
        },
        OutputFile {
            name: shape_model.deformation.file.clone(),
            role: OutputRole::ShapeModel,
            media_type: "application/octet-stream",
            bytes: DeformationFile::of(&model.reference_mesh, &model.basis).encode(),
        },
        OutputFile {
            name: shape_model.reference_mesh.clone(),
            role: OutputRole::Mesh,
            media_type: "application/x-ply",
            bytes: export::ply(&model.reference_mesh),
        },
        OutputFile {
            name: "report.json".into(),
            role: OutputRole::Report,
            media_type: "application/json",
            bytes: report.to_json(),
        },
    ]
}

/// Writes `files` into `dir`, each beside its final name and then renamed, so that a crash leaves no
/// half-written file under a final name.
pub fn write_to_folder(dir: &Path, files: &[OutputFile]) -> Result<(), FormatError> {
    let label = |p: &Path| p.display().to_string();
    std::fs::create_dir_all(dir).map_err(|e| FormatError::io(label(dir), e))?;
    for f in files {
        let path = dir.join(&f.name);
        let tmp = dir.join(format!(".{}.part", f.name));
        std::fs::write(&tmp, &f.bytes).map_err(|e| {
            FormatError::of_kind(
                crate::error::FormatErrorKind::Unreadable,
                label(&tmp),
                format!("cannot be written: {e}"),
            )
        })?;
        std::fs::rename(&tmp, &path).map_err(|e| {
            FormatError::of_kind(
                crate::error::FormatErrorKind::Unreadable,
                label(&path),
                format!("cannot be written: {e}"),
            )
        })?;
    }
    Ok(())
}
