//! `register-video`: the per-field registration of a session's bronchoscopy video in the evaluation modes of the
//! paper's Fig. 2 ([`register_video`]), over its EM log(s), camera calibration, fiducials and shape model. Every
//! pose goes into the database with the job's success (`GET /jobs/{id}/poses` pages through them), and
//! `poses.csv` and `report.json` become assets of the session.

use carina_core::em::{Dof, TrackingLog};
use carina_core::model_files::shape_model_file::DEFORMATION_FILE;
use carina_core::model_files::{
    pose_rows, register_em_to_ct, registration_files, DeformationFile, EmToCt, EmToCtError,
    FiducialRegistration, RegistrationReport, ShapeModelFile, TrackedTip, VersionedJson,
};
use carina_core::progress::Progress;
use carina_core::registration::{
    register_video, FieldOrder, Mode, RegistrationError, RegistrationInputs, RegistrationOptions,
};
use serde_json::{json, Value};

use super::{JobContext, JobError, JobHandler};
use crate::domain::{AssetKind, Invalid};
use crate::store::Asset;

pub struct RegisterVideo;

/// The job's parameters, checked once.
pub(super) struct Parameters {
    pub mode: Mode,
    frames: std::ops::Range<usize>,
    every: usize,
    tip_tool: Option<String>,
    reference_tool: Option<String>,
    clock_offset_s: Option<f64>,
    /// Where EM is registered to CT without fiducials: the field generator → CT placement the tracked path's
    /// fit to the centre lines starts from.
    pub centre_lines_from: Option<nalgebra::Isometry3<f64>>,
}

const KNOWN: [&str; 7] = [
    "mode",
    "frames",
    "every",
    "tip_tool",
    "reference_tool",
    "clock_offset_s",
    "centre_lines_from",
];

fn parameters(value: &Value) -> Result<Parameters, Invalid> {
    registration_parameters(value, &[])
}

/// The registration's parameters of a job that also takes `also` (which its own kind checks).
pub(super) fn registration_parameters(value: &Value, also: &[&str]) -> Result<Parameters, Invalid> {
    let Some(object) = value.as_object() else {
        return Err(Invalid::new("parameters", "must be a JSON object"));
    };
    let known: Vec<&str> = KNOWN
        .iter()
        .copied()
        .filter(|k| also.is_empty() || *k != "mode")
        .chain(also.iter().copied())
        .collect();
    if let Some(unknown) = object.keys().find(|k| !known.contains(&k.as_str())) {
        return Err(Invalid::new(
            "parameters",
            format!(
                "unknown parameter {unknown:?} (known: {})",
                known.join(", ")
            ),
        ));
    }
    let text = |name: &str| -> Result<Option<String>, Invalid> {
        match object.get(name) {
            None | Some(Value::Null) => Ok(None),
            Some(Value::String(s)) => Ok(Some(s.clone())),
            Some(_) => Err(Invalid::new(
                "parameters",
                format!("{name} must be a string"),
            )),
        }
    };
    let mode = match text("mode")? {
        None => Mode::Refined,
        Some(m) => Mode::parse(&m)
            .filter(|m| Mode::ALL.contains(m))
            .ok_or_else(|| Invalid::new("parameters.mode", format!("{m:?} is not b, c, d or e")))?,
    };
    let frames = match text("frames")? {
        None => 0..usize::MAX,
        Some(f) => crate::cli::frame_range(Some(&f))
            .map_err(|e| Invalid::new("parameters.frames", e.to_string()))?,
    };
    let every = match object.get("every") {
        None | Some(Value::Null) => 1,
        Some(v) => match v.as_u64() {
            Some(n) if (1..=10_000).contains(&n) => n as usize,
            _ => {
                return Err(Invalid::new(
                    "parameters.every",
                    "must be a whole number from 1 to 10000",
                ))
            }
        },
    };
    let clock_offset_s = match object.get("clock_offset_s") {
        None | Some(Value::Null) => None,
        Some(v) => Some(v.as_f64().filter(|x| x.is_finite()).ok_or_else(|| {
            Invalid::new("parameters.clock_offset_s", "must be a number of seconds")
        })?),
    };
    let centre_lines_from = match object.get("centre_lines_from") {
        None | Some(Value::Null) => None,
        Some(v) => Some(placement(v)?),
    };
    Ok(Parameters {
        mode,
        frames,
        every,
        tip_tool: text("tip_tool")?,
        reference_tool: text("reference_tool")?,
        clock_offset_s,
        centre_lines_from,
    })
}

/// `centre_lines_from`: a rigid 4 × 4 field generator → CT transform, row by row, as `carina register
/// --centre-lines-from` reads it from a file's `fg_to_ct`.
fn placement(value: &Value) -> Result<nalgebra::Isometry3<f64>, Invalid> {
    let field = "parameters.centre_lines_from";
    let rows: [[f64; 4]; 4] = serde_json::from_value(value.clone()).map_err(|_| {
        Invalid::new(
            field,
            "must be a 4 × 4 matrix row by row (the field generator → CT placement the fit starts from)",
        )
    })?;
    if rows.iter().flatten().any(|x| !x.is_finite()) {
        return Err(Invalid::new(field, "every entry must be a finite number"));
    }
    carina_core::model_files::rigid_transform(&rows).ok_or_else(|| {
        Invalid::new(
            field,
            "is not a rigid transform (a rotation, a shift in mm and the row 0 0 0 1)",
        )
    })
}

/// The inputs by role.
pub(super) struct Roles<'a> {
    pub video: &'a Asset,
    pub calibration: &'a Asset,
    logs: Vec<&'a Asset>,
    shape_model: &'a Asset,
    deformation: &'a Asset,
    /// The fiducials; absent only where EM is registered to CT by the centre lines (where they are given they
    /// measure that fit against their true placement, if they know it).
    fiducials: Option<&'a Asset>,
    /// Learned dynamics (`carina-dynamics`, named `…dynamics.json`), for a track.
    pub dynamics: Option<&'a Asset>,
    /// A CT volume of the session, whose planes through the camera a track's recording shows.
    pub ct: Option<&'a Asset>,
}

fn is_dynamics(asset: &Asset) -> bool {
    asset.kind == AssetKind::Other && asset.file_name.as_str().ends_with("dynamics.json")
}

fn roles<'a>(inputs: &'a [Asset], p: &Parameters) -> Result<Roles<'a>, Invalid> {
    let roles = session_roles(inputs, p)?;
    if let Some(d) = roles.dynamics {
        return Err(Invalid::new(
            "inputs",
            format!(
                "{} ({}) is learned dynamics: a registration does not take them (a track-video job does)",
                d.id, d.file_name
            ),
        ));
    }
    Ok(roles)
}

/// The inputs of a registration or a track, by role; the fiducials may be left out where `p` registers EM to CT
/// by the centre lines.
pub(super) fn session_roles<'a>(inputs: &'a [Asset], p: &Parameters) -> Result<Roles<'a>, Invalid> {
    let of = |kind: AssetKind| {
        inputs
            .iter()
            .filter(move |a| a.kind == kind && !is_dynamics(a))
    };
    let at_most_one = |kind: AssetKind, what: &str| -> Result<Option<&Asset>, Invalid> {
        let mut found = of(kind);
        match (found.next(), found.next()) {
            (Some(a), Some(b)) => Err(Invalid::new(
                "inputs",
                format!(
                    "two {} assets ({} and {}): list one {what}",
                    kind.as_str(),
                    a.file_name,
                    b.file_name
                ),
            )),
            (a, _) => Ok(a),
        }
    };
    let one = |kind: AssetKind, what: &str| -> Result<&Asset, Invalid> {
        at_most_one(kind, what)?.ok_or_else(|| {
            Invalid::new(
                "inputs",
                format!("list the session's {what} (a {} asset)", kind.as_str()),
            )
        })
    };
    let video = one(AssetKind::Video, "bronchoscopy video")?;
    let calibration = one(AssetKind::CameraCalibration, "camera calibration")?;
    let logs: Vec<&Asset> = of(AssetKind::TrackingLog).collect();
    if logs.is_empty() {
        return Err(Invalid::new(
            "inputs",
            "list the session's EM tracking log(s) (tracking_log assets with the tip and reference sensors)",
        ));
    }
    let models: Vec<&Asset> = of(AssetKind::ShapeModel).collect();
    let named = |suffix: &str| {
        models
            .iter()
            .find(|a| a.file_name.as_str().ends_with(suffix))
            .copied()
    };
    let (Some(shape_model), Some(deformation)) =
        (named("shape_model.json"), named(DEFORMATION_FILE))
    else {
        return Err(Invalid::new(
            "inputs",
            "list the shape model's shape_model.json and deformation.bin (the build-airway-model job's shape_model outputs)",
        ));
    };
    let what = "fiducials of the EM ↔ CT registration (carina-fiducial-registration JSON)";
    let fiducials = match p.centre_lines_from {
        None => Some(at_most_one(AssetKind::Other, what)?.ok_or_else(|| {
            Invalid::new(
                "inputs",
                format!(
                    "list the session's {what} (an other asset), or register EM to CT without them by the \
                     centre lines (parameters.centre_lines_from)"
                ),
            )
        })?),
        Some(_) => at_most_one(AssetKind::Other, what)?,
    };
    if let Some(extra) = inputs.iter().find(|a| {
        !matches!(
            a.kind,
            AssetKind::Video
                | AssetKind::CameraCalibration
                | AssetKind::TrackingLog
                | AssetKind::ShapeModel
                | AssetKind::CtVolume
                | AssetKind::Other
        )
    }) {
        return Err(Invalid::new(
            "inputs",
            format!(
                "{} ({}) is a {}: a registration takes a video, a calibration, EM logs, the shape model, fiducials and a CT volume",
                extra.id,
                extra.file_name,
                extra.kind.as_str()
            ),
        ));
    }
    let mut dynamics = inputs.iter().filter(|a| is_dynamics(a));
    let (dynamics, extra) = (dynamics.next(), dynamics.next());
    if let Some(extra) = extra {
        return Err(Invalid::new(
            "inputs",
            format!(
                "two dynamics files ({} and {}): list one",
                dynamics.map_or("", |d| d.file_name.as_str()),
                extra.file_name
            ),
        ));
    }
    let ct = at_most_one(
        AssetKind::CtVolume,
        "CT volume (whose planes a track's recording shows)",
    )?;
    Ok(Roles {
        video,
        calibration,
        logs,
        shape_model,
        deformation,
        fiducials,
        dynamics,
        ct,
    })
}

pub(super) fn unreadable(asset: &Asset, e: impl std::fmt::Display) -> JobError {
    JobError::message(format!("input {} ({}): {e}", asset.id, asset.file_name))
}

impl JobHandler for RegisterVideo {
    fn kind(&self) -> &'static str {
        super::kinds::REGISTER_VIDEO
    }

    fn description(&self) -> &'static str {
        "Registers a bronchoscopy video field by field in the evaluation modes of the paper's Fig. 2 (b: EM tip \
         in the static CT; c: airway deformed to b1(t); d: roll from the image; e: pq-space 6-DoF refinement). \
         Inputs: the video, its camera calibration (with sensor_to_camera), the EM log(s), the fiducials, and the \
         shape model's shape_model.json and deformation.bin. Parameters: mode (last mode, default e), frames \
         (A..B), every (N), tip_tool, reference_tool, clock_offset_s, centre_lines_from (a 4x4 field generator \
         to CT placement, row by row: EM registered to CT by the tracked path against the centre lines, from \
         there; the fiducials are then optional and, where given, measure the fit). Poses: GET /jobs/{id}/poses."
    }

    fn validate(&self, parameters_value: &Value, inputs: &[Asset]) -> Result<(), Invalid> {
        roles(inputs, &parameters(parameters_value)?)?;
        Ok(())
    }

    fn run(&self, ctx: &mut JobContext) -> Result<Value, JobError> {
        let p = parameters(&ctx.job.parameters).map_err(JobError::failed)?;
        let inputs = ctx.inputs.clone();
        let r = roles(&inputs, &p).map_err(JobError::failed)?;
        let Registered {
            registration,
            em_to_ct,
            tip_tool,
            reference_tool,
            ..
        } = register_session(ctx, &p, &r)?;
        ctx.checkpoint()?;
        ctx.set_stage("storing the poses");
        let report =
            RegistrationReport::of(r.video.file_name.as_str(), &registration, em_to_ct, &[]);
        for file in registration_files(&registration, &report, &[]) {
            ctx.add_output_file(
                file,
                json!({"job_kind": self.kind(), "video_asset": r.video.id}),
            )?;
        }
        ctx.add_poses(pose_rows(&registration));
        Ok(json!({
            "fields": report.fields,
            "frames": report.frames,
            "modes": registration.modes.iter().map(|m| m.name()).collect::<Vec<_>>(),
            "em_to_ct": report.em_to_ct,
            "b1_calibration": report.b1_calibration,
            "ms_per_field": report.ms_per_field,
            "refusals": report.refusals,
            "tip_tool": tip_tool,
            "reference_tool": reference_tool,
        }))
    }
}

/// A session's video registered, with how EM was put onto the CT and the tools it read.
pub(super) struct Registered {
    pub registration: carina_core::registration::VideoRegistration,
    pub em_to_ct: carina_core::model_files::EmToCtReport,
    pub tip_tool: String,
    pub reference_tool: Option<String>,
    /// The model's deformation the registration deformed the airway by.
    pub deformation: carina_core::model_files::DeformationFile,
}

/// Reads a session's inputs and registers its video up to `p.mode`, reporting progress through `ctx`.
pub(super) fn register_session(
    ctx: &mut JobContext,
    p: &Parameters,
    r: &Roles<'_>,
) -> Result<Registered, JobError> {
    ctx.set_stage("reading the inputs");
    let (video_path, times) = ctx
        .frame_table(r.video)
        .map_err(|e| unreadable(r.video, e))?;
    let info = carina_core::video::probe(&video_path).map_err(|e| unreadable(r.video, e))?;
    let calibration = ctx
        .calibration(r.calibration)
        .map_err(|e| unreadable(r.calibration, e))?;
    let mut log = TrackingLog {
        format: "merged",
        tools: Vec::new(),
        warnings: Vec::new(),
    };
    for asset in &r.logs {
        log.tools.extend(
            ctx.tracking_log(asset)
                .map_err(|e| unreadable(asset, e))?
                .tools
                .clone(),
        );
    }
    let fiducials = match r.fiducials {
        None => None,
        Some(asset) => Some(
            FiducialRegistration::from_json(asset.file_name.as_str(), &ctx.read_all(asset)?)
                .map_err(|e| unreadable(asset, e))?,
        ),
    };
    let shape_model = ShapeModelFile::from_json(
        r.shape_model.file_name.as_str(),
        &ctx.read_all(r.shape_model)?,
    )
    .map_err(|e| unreadable(r.shape_model, e))?;
    let deformation = DeformationFile::decode(
        r.deformation.file_name.as_str(),
        &ctx.read_all(r.deformation)?,
        &shape_model.deformation,
    )
    .map_err(|e| unreadable(r.deformation, e))?;
    let tip_tool = p
        .tip_tool
        .clone()
        .or_else(|| log.only_tool(Dof::Five).map(|t| t.name.clone()))
        .ok_or_else(|| {
            JobError::message(format!(
                "the EM logs have no single 5-DoF tool for the tip: name it with parameters.tip_tool (tools: {})",
                log.tool_names()
            ))
        })?;
    let reference_tool = p
        .reference_tool
        .clone()
        .or_else(|| log.only_tool(Dof::Six).map(|t| t.name.clone()));
    // The roles were checked at submission: fiducials are missing only beside a placement.
    let failed = |e: EmToCtError| match (e, r.fiducials) {
        (EmToCtError::Fiducials(e), Some(asset)) => unreadable(asset, e),
        (e, _) => JobError::message(format!("{e} (parameters.centre_lines_from)")),
    };
    let way = EmToCt::choose(p.centre_lines_from.as_ref(), fiducials.as_ref()).map_err(failed)?;
    if matches!(way, EmToCt::CentreLines { .. }) {
        ctx.set_stage("registering EM to CT by the centre lines");
    }
    let tip = TrackedTip {
        log: &log,
        tip: &tip_tool,
        reference: reference_tool.as_deref(),
        max_error_mm: RegistrationOptions::default().max_em_error_mm,
    };
    let (fg_to_ct, em_to_ct) = register_em_to_ct(way, tip, &shape_model).map_err(failed)?;
    let clock_offset_s = p
        .clock_offset_s
        .unwrap_or_else(|| carina_core::em::starting_together(&log, &times));
    let registration_inputs = RegistrationInputs {
        calibration: &calibration,
        fg_to_ct,
        log: &log,
        tip_tool: &tip_tool,
        reference_tool: reference_tool.as_deref(),
        clock_offset_s,
        shape_model: &shape_model,
        deformation: &deformation,
        frame_times: &times,
        field_order: FieldOrder::of_probe(&info.field_order, info.interlaced),
    };
    let options = RegistrationOptions {
        up_to: p.mode,
        frames: p.frames.clone(),
        every: p.every,
        ..Default::default()
    };
    let mut stream = carina_core::video::frame_stream(
        &video_path,
        &times,
        p.frames.start.min(times.len()),
        p.frames.end,
        (info.width, info.height),
    )
    .map_err(|e| unreadable(r.video, e))?;
    let registration = {
        let ctx = &*ctx;
        register_video(
            &registration_inputs,
            &mut stream,
            &options,
            &Progress::new(ctx),
        )
    };
    let registration = match registration {
        Ok(registration) => registration,
        Err(RegistrationError::Stopped(_)) => return Err(ctx.stopped()),
        Err(e) => return Err(JobError::failed(e)),
    };
    Ok(Registered {
        registration,
        em_to_ct,
        tip_tool,
        reference_tool,
        deformation,
    })
}
