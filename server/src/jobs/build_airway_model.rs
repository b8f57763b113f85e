//! `build-airway-model`: the airway motion model over a session's CT phases (issue 5's pipeline): for each CT,
//! segmentation, skeleton, mesh and control points; over all of them, correspondence, the shape model, its
//! measures and the deformation basis. Every file is stored as an asset of the session; with one CT only the
//! per-volume stages run.

use std::io::Read;

use bytes::Bytes;
use carina_core::airway_model::{self, AirwayInput, AirwayOptions, ModelOptions};
use serde_json::{json, Value};

use super::{JobContext, JobError, JobHandler};
use crate::domain::{AssetKind, Invalid, Sha256};
use crate::store::Asset;

pub struct BuildAirwayModel;

fn reference(parameters: &Value, inputs: usize) -> Result<usize, Invalid> {
    match parameters.get("reference") {
        None | Some(Value::Null) => Ok(0),
        Some(v) => match v.as_u64() {
            Some(r) if (r as usize) < inputs.max(1) => Ok(r as usize),
            _ => Err(Invalid::new(
                "parameters.reference",
                format!(
                    "must be the index (0 to {}) of one of the input CT volumes",
                    inputs.saturating_sub(1)
                ),
            )),
        },
    }
}

impl JobHandler for BuildAirwayModel {
    fn kind(&self) -> &'static str {
        "build-airway-model"
    }

    fn description(&self) -> &'static str {
        "Builds the airway motion model from the input CT volumes (the phases of one subject): airway mask, \
         skeleton, mesh and control points per phase, then correspondence, the Active Shape Model with its \
         measures and the RBF deformation basis; optional parameter reference (index of the phase whose mesh \
         is deformed)."
    }

    fn validate(&self, parameters: &Value, inputs: &[Asset]) -> Result<(), Invalid> {
        let Some(object) = parameters.as_object() else {
            return Err(Invalid::new("parameters", "must be a JSON object"));
        };
        if let Some(unknown) = object.keys().find(|k| *k != "reference") {
            return Err(Invalid::new(
                "parameters",
                format!("unknown parameter {unknown:?}"),
            ));
        }
        if inputs.is_empty() {
            return Err(Invalid::new(
                "inputs",
                "list the session's CT volumes (one or more)",
            ));
        }
        if let Some(other) = inputs.iter().find(|a| a.kind != AssetKind::CtVolume) {
            return Err(Invalid::new(
                "inputs",
                format!(
                    "{} ({}) is a {}, not a ct_volume",
                    other.id,
                    other.file_name,
                    other.kind.as_str()
                ),
            ));
        }
        reference(parameters, inputs.len())?;
        Ok(())
    }

    fn run(&self, ctx: &mut JobContext) -> Result<Value, JobError> {
        let reference = reference(&ctx.job.parameters, ctx.inputs.len())
            .map_err(|e| JobError::Failed(e.to_string()))?;
        let inputs = ctx.inputs.clone();
        let n = inputs.len() as f64;
        // Per-volume stages take most of the time when there are several phases.
        let share = if inputs.len() > 1 { 0.7 } else { 1.0 };
        let mut analyses = Vec::new();
        let mut reports = Vec::new();
        for (k, asset) in inputs.iter().enumerate() {
            ctx.checkpoint()?;
            ctx.set_stage(format!("phase {k}: reading {}", asset.file_name));
            let sha = Sha256::parse(&asset.sha256).map_err(|e| JobError::Failed(e.to_string()))?;
            let mut bytes = Vec::new();
            ctx.open_blob(&sha)?.read_to_end(&mut bytes).map_err(|e| {
                JobError::Failed(format!("{}: cannot be read: {e}", asset.file_name))
            })?;
            let volume = carina_core::formats::read_volume_bytes(
                &asset.file_name,
                &bytes,
                &Default::default(),
            )
            .map_err(|e| JobError::Failed(e.to_string()))?
            .volume;
            drop(bytes);
            let started = std::time::Instant::now();
            let analysis = {
                let ctx = &*ctx;
                airway_model::analyse(
                    AirwayInput::Ct(&volume),
                    &AirwayOptions::default(),
                    &mut |stage, f| {
                        ctx.set_stage(format!("phase {k}: {stage}"));
                        ctx.set_progress(share * (k as f64 + f) / n);
                    },
                )
            }
            .map_err(|e| JobError::Failed(format!("{} (phase {k}): {e}", asset.file_name)))?;
            let mut report = analysis.report();
            report["source"] = json!({"asset": asset.id, "file_name": asset.file_name});
            ctx.log(
                "info",
                format!(
                    "phase {k} ({}): {:.1} ml, {} branches, {} bifurcations, mesh {} triangles, in {:.1} s",
                    asset.file_name,
                    analysis.segmentation.volume_ml,
                    analysis.skeleton_report.branches,
                    analysis.skeleton_report.bifurcations.len(),
                    analysis.mesh_report.topology.triangles,
                    started.elapsed().as_secs_f64()
                ),
            );
            let prefix = format!("phase-{k}-");
            for file in crate::airway::airway_files(&analysis, &prefix, &json!({})) {
                ctx.add_output(
                    file.kind,
                    &file.name,
                    file.media_type,
                    Bytes::from(file.bytes),
                    json!({"job_kind": self.kind(), "phase": k, "source_asset": asset.id}),
                )?;
            }
            reports.push(report);
            analyses.push(analysis);
        }
        ctx.checkpoint()?;
        if analyses.len() < 2 {
            return Ok(json!({
                "phases": 1,
                "model": null,
                "reason": "one CT volume: the airway stages ran, a motion model needs two phases or more",
                "airway": reports.first(),
            }));
        }
        let sources: Vec<String> = inputs.iter().map(|a| a.file_name.clone()).collect();
        let model = {
            let ctx = &*ctx;
            airway_model::build(
                &analyses,
                &ModelOptions {
                    reference,
                    ..Default::default()
                },
                &mut |stage, f| {
                    ctx.set_stage(format!("model: {stage}"));
                    ctx.set_progress(share + (1.0 - share) * f);
                },
            )
        }
        .map_err(|e| JobError::Failed(e.to_string()))?;
        for file in crate::airway::model_files(&model, &sources, reports) {
            ctx.add_output(
                file.kind,
                &file.name,
                file.media_type,
                Bytes::from(file.bytes),
                json!({"job_kind": self.kind(), "model": true}),
            )?;
        }
        let r = &model.report;
        Ok(json!({
            "phases": analyses.len(),
            "reference_phase": reference,
            "points": model.model.points(),
            "modes": r["modes"],
            "compactness": r["compactness"],
            "generalisation_mm": r["generalisation_mm"],
            "generalisation_surface_mm": r["generalisation_surface_mm"],
            "specificity_mm": r["specificity_mm"],
            "specificity_surface_mm": r["specificity_surface_mm"],
            "correspondence": {
                "branches_matched": r["correspondence"]["branches_matched"],
                "branches_dropped": r["correspondence"]["branches_dropped"],
            },
        }))
    }
}
