//! `build-airway-model`: the airway motion model over a session's CT phases ([`airway_model::run`]): for each CT,
//! segmentation, skeleton, mesh and control points; over all of them, correspondence, the shape model, its
//! measures and the deformation basis. Every file is stored as an asset of the session; with one CT only the
//! per-volume stages run.

use carina_core::airway_model::{self, ModelOptions, PhaseInput, PipelineError, PipelineOptions};
use carina_core::error::{FormatError, FormatErrorKind};
use carina_core::model_files::airway_report::PhaseSource;
use carina_core::progress::Progress;
use serde_json::{json, Value};

use super::{JobContext, JobError, JobHandler};
use crate::domain::{AssetKind, Invalid};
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
        super::kinds::BUILD_AIRWAY_MODEL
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
        let reference =
            reference(&ctx.job.parameters, ctx.inputs.len()).map_err(JobError::failed)?;
        let inputs = ctx.inputs.clone();
        let options = PipelineOptions {
            model: ModelOptions {
                reference,
                ..Default::default()
            },
            ..Default::default()
        };
        let output = {
            let ctx = &*ctx;
            let phases = inputs
                .iter()
                .map(|asset| PhaseInput {
                    source: PhaseSource {
                        name: asset.file_name.to_string(),
                        asset: Some(asset.id.to_string()),
                    },
                    read: Box::new(move || read_volume(ctx, asset)),
                })
                .collect();
            airway_model::run(phases, &options, &Progress::new(ctx))
        };
        let output = match output {
            Ok(output) => output,
            Err(PipelineError::Stopped(_)) => return Err(ctx.stopped()),
            Err(e) => return Err(JobError::failed(e)),
        };
        for (k, phase) in output.phases.iter().enumerate() {
            let r = &phase.report;
            ctx.log(
                "info",
                format!(
                    "phase {k} ({}): {:.1} ml, {} branches, {} bifurcations, mesh {} triangles, in {:.1} s",
                    r.source.name,
                    r.segmentation.volume_ml,
                    r.skeleton.branches,
                    r.skeleton.bifurcations.len(),
                    r.mesh.topology.triangles,
                    r.timings_s.values().sum::<f64>()
                ),
            );
        }
        for part in 0..output.parts() {
            ctx.checkpoint()?;
            let phase = (part < output.phases.len()).then_some(part);
            ctx.set_stage(match phase {
                Some(k) => format!("storing phase {k}'s files"),
                None => "storing the model's files".to_owned(),
            });
            for file in output.part_files(part) {
                ctx.checkpoint()?;
                let metadata = match phase {
                    Some(k) => {
                        json!({"job_kind": self.kind(), "phase": k, "source_asset": inputs[k].id})
                    }
                    None => json!({"job_kind": self.kind(), "model": true}),
                };
                ctx.add_output_file(file, metadata)?;
            }
        }
        let Some(model) = &output.model else {
            return Ok(json!({
                "phases": 1,
                "model": null,
                "reason": "one CT volume: the airway stages ran, a motion model needs two phases or more",
                "airway": output.phases.first().map(|p| &p.report),
            }));
        };
        let r = &model.report;
        Ok(json!({
            "phases": r.phases,
            "reference_phase": r.reference_phase,
            "points": r.points,
            "modes": r.modes,
            "compactness": r.compactness,
            "generalisation_mm": r.generalisation_mm,
            "generalisation_surface_mm": r.generalisation_surface_mm,
            "specificity_mm": r.specificity_mm,
            "specificity_surface_mm": r.specificity_surface_mm,
            "correspondence": {
                "branches_matched": r.correspondence.branches_matched,
                "branches_dropped": r.correspondence.branches_dropped,
            },
        }))
    }
}

/// An input's volume through the decode service; the pipeline owns what it reads, so the cached volume is
/// copied (a fraction of a second beside the stages).
fn read_volume(ctx: &JobContext, asset: &Asset) -> Result<carina_core::CtVolume, FormatError> {
    use crate::services::decoded_assets::DecodeError;
    match ctx.volume(asset) {
        Ok(volume) => Ok(std::sync::Arc::unwrap_or_clone(volume)),
        Err(DecodeError::Unreadable(e)) => Err(e),
        Err(DecodeError::Storage(e)) => Err(FormatError::of_kind(
            FormatErrorKind::Unreadable,
            asset.file_name.as_str(),
            e,
        )),
    }
}
