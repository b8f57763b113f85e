//! The airway motion model's files: what `carina airway` and `carina model` write into a folder, and what the
//! `build-airway-model` job stores as assets. One list of files for both, so the command line and the server
//! give the same outputs.
//!
//! `shape_model.json` (format `carina-shape-model`, version 1) holds the model; its fields are documented in the
//! README. `deformation.bin` holds the reference mesh and its per-vertex mode fields for the viewer, little
//! endian: `f32` vertices (V×3), `f32` offset field (V×3, the mean shape's displacement from the reference
//! phase), `f32` mode fields (K×V×3, per unit of b_k), `u32` triangles (T×3); V, T and K are in the JSON.

use anyhow::Context;
use carina_core::airway_model::{AirwayAnalysis, MotionModel};
use carina_core::mesh::export::{self, MeshFormat};
use serde_json::json;

use crate::domain::AssetKind;

pub struct OutputFile {
    pub name: String,
    pub kind: AssetKind,
    pub media_type: &'static str,
    pub bytes: Vec<u8>,
}

fn media_type(format: MeshFormat) -> &'static str {
    match format {
        MeshFormat::Stl => "model/stl",
        MeshFormat::Ply => "application/x-ply",
        MeshFormat::Obj => "model/obj",
        MeshFormat::Vtp => "application/xml",
    }
}

fn json_file(name: String, kind: AssetKind, value: &serde_json::Value) -> OutputFile {
    OutputFile {
        name,
        kind,
        media_type: "application/json",
        bytes: serde_json::to_vec_pretty(value).unwrap_or_default(),
    }
}

/// Stages 1–4 of one volume: mask, skeleton (JSON and VTP), the mesh in four formats, and the report.
pub fn airway_files(
    analysis: &AirwayAnalysis,
    prefix: &str,
    timings: &serde_json::Value,
) -> Vec<OutputFile> {
    let mut files = vec![OutputFile {
        name: format!("{prefix}mask.nii.gz"),
        kind: AssetKind::CtVolume,
        media_type: "application/gzip",
        bytes: carina_core::formats::nifti::encode_gz(&analysis.mask.to_volume()),
    }];
    files.push(json_file(
        format!("{prefix}skeleton.json"),
        AssetKind::Other,
        &serde_json::to_value(&analysis.skeleton).unwrap_or_default(),
    ));
    let lines: Vec<Vec<nalgebra::Point3<f64>>> = analysis
        .skeleton
        .branches
        .iter()
        .map(|b| b.points.iter().map(|&p| p.into()).collect())
        .collect();
    let radii: Vec<Vec<f64>> = analysis
        .skeleton
        .branches
        .iter()
        .map(|b| b.radii_mm.clone())
        .collect();
    let generations: Vec<i64> = analysis
        .skeleton
        .branches
        .iter()
        .map(|b| i64::from(b.generation))
        .collect();
    files.push(OutputFile {
        name: format!("{prefix}skeleton.vtp"),
        kind: AssetKind::Other,
        media_type: "application/xml",
        bytes: export::vtp_polylines(&lines, ("radius_mm", &radii), ("generation", &generations))
            .into_bytes(),
    });
    for format in MeshFormat::ALL {
        files.push(OutputFile {
            name: format!("{prefix}mesh.{}", format.extension()),
            kind: AssetKind::Mesh,
            media_type: media_type(format),
            bytes: format.encode(&analysis.mesh),
        });
    }
    let mut report = analysis.report();
    report["timings_s"] = timings.clone();
    files.push(json_file(
        format!("{prefix}report.json"),
        AssetKind::Report,
        &report,
    ));
    files
}

/// The model over all phases: `shape_model.json`, `deformation.bin`, the reference mesh and `report.json`.
pub fn model_files(
    model: &MotionModel,
    sources: &[String],
    phase_reports: Vec<serde_json::Value>,
) -> Vec<OutputFile> {
    let mesh = &model.reference_mesh;
    let mut bin: Vec<u8> =
        Vec::with_capacity(12 * mesh.vertices.len() * (2 + model.basis.modes.len()));
    let mut put = |v: f64| bin.extend_from_slice(&(v as f32).to_le_bytes());
    for p in &mesh.vertices {
        p.coords.iter().for_each(|&x| put(x));
    }
    for d in &model.basis.offset {
        d.iter().for_each(|&x| put(x));
    }
    for field in &model.basis.modes {
        for d in field {
            d.iter().for_each(|&x| put(x));
        }
    }
    for t in &mesh.triangles {
        for &i in t {
            bin.extend_from_slice(&i.to_le_bytes());
        }
    }
    let explained = model.model.explained();
    let shape_model = json!({
        "format": "carina-shape-model",
        "version": 1,
        "coordinates": "CT LPS mm",
        "phases": sources.iter().zip(&model.model.training_b).map(|(s, b)| json!({"source": s, "b": b})).collect::<Vec<_>>(),
        "reference_phase": model.reference,
        "points": model.model.points(),
        "labels": model.labels,
        "mean": model.model.mean,
        "modes": model.model.modes,
        "variances": model.model.variances,
        "explained": explained,
        "reference_mesh": "reference_mesh.ply",
        "deformation": {
            "file": "deformation.bin",
            "vertices": mesh.vertices.len(),
            "triangles": mesh.triangles.len(),
            "modes": model.basis.modes.len(),
            "b_sd": model.model.variances.iter().map(|v| v.sqrt()).collect::<Vec<_>>(),
            "layout": "little endian: f32 vertices[V][3], f32 offset[V][3], f32 modes[K][V][3], u32 triangles[T][3]",
        },
        "rbf_centres": model.basis.centres,
    });
    let mut report = model.report.clone();
    report["phase_reports"] = json!(phase_reports);
    vec![
        json_file(
            "shape_model.json".into(),
            AssetKind::ShapeModel,
            &shape_model,
        ),
        OutputFile {
            name: "deformation.bin".into(),
            kind: AssetKind::ShapeModel,
            media_type: "application/octet-stream",
            bytes: bin,
        },
        OutputFile {
            name: "reference_mesh.ply".into(),
            kind: AssetKind::Mesh,
            media_type: "application/x-ply",
            bytes: export::ply(mesh),
        },
        json_file("report.json".into(), AssetKind::Report, &report),
    ]
}

pub fn write_files(dir: &std::path::Path, files: &[OutputFile]) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for f in files {
        let path = dir.join(&f.name);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)?;
        }
        // Write beside and rename, so a crash leaves no half-written file under the final name.
        let tmp = path.with_extension("part");
        std::fs::write(&tmp, &f.bytes)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, &path).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}
