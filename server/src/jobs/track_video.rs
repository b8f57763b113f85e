//! `track-video`: a session's video registered as `register-video` does (modes b–e) and the camera followed by
//! Condensation ([`track_registration`]: mode f, the product of the densities, the EM-only smoother), with learned
//! dynamics when the inputs list a `dynamics.json`. Every pose goes into the database with the job's success, the
//! track's with its spread and the measurements it used (`GET /jobs/{id}/poses` serves them beside the
//! registration's), and the track's files become assets of the session.

use carina_core::evaluation::distance_figure;
use carina_core::localisation::{
    default_camera_dynamics, field_step, track_registration_watched, AirwayLumen, Anchor, Fusion,
    LumenOptions, SmootherOptions, TrackingOptions,
};
use carina_core::model_files::{
    pose_rows, tracked_pose_rows, tracking_files, DynamicsFile, TrackerSettings, TrackingReport,
    VersionedJson,
};
use carina_core::registration::FieldParity;
use carina_core::registration::Mode;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde_json::{json, Value};

use super::register_video::{
    register_session, registration_parameters, session_roles, unreadable, Registered,
};
use super::{JobContext, JobError, JobHandler};
use crate::domain::{AssetKind, Invalid};
use crate::rerun_output::{TrackRecording, TrackScene, RECORDING_FILE};
use crate::store::Asset;

pub struct TrackVideo;

/// `re-track`: a tracked video tracked again through the poses reviewers accepted (anchors), each the most
/// trusted measurement of its field; the API's `POST /jobs/{id}/re-track` submits one from a rater's labels.
pub struct ReTrack;

const TRACKING: [&str; 4] = ["particles", "seed", "fusion", "lumen"];
const RETRACKING: [&str; 7] = [
    "particles",
    "seed",
    "fusion",
    "lumen",
    "anchors",
    "from_job",
    "rater",
];

/// The anchors of a `re-track` job: `[{"frame", "field", "position": [x, y, z], "quaternion": [w, x, y, z]}, …]`,
/// the camera (OpenCV axes) in the CT, LPS mm.
pub fn anchors(value: &Value) -> Result<Vec<Anchor>, Invalid> {
    let field = "parameters.anchors";
    let list = value
        .get("anchors")
        .and_then(Value::as_array)
        .filter(|a| !a.is_empty())
        .ok_or_else(|| Invalid::new(field, "must be a list of at least one accepted pose"))?;
    list.iter()
        .enumerate()
        .map(|(n, a)| {
            let bad = |what: &str| Invalid::new(field, format!("anchor {n}: {what}"));
            let numbers = |name: &str, count: usize| -> Result<Vec<f64>, Invalid> {
                let values: Vec<f64> = a
                    .get(name)
                    .and_then(Value::as_array)
                    .map(|v| {
                        v.iter()
                            .filter_map(Value::as_f64)
                            .filter(|x| x.is_finite())
                            .collect()
                    })
                    .unwrap_or_default();
                if values.len() == count {
                    Ok(values)
                } else {
                    Err(bad(&format!("{name} must be {count} finite numbers")))
                }
            };
            let frame =
                a.get("frame")
                    .and_then(Value::as_u64)
                    .ok_or_else(|| bad("frame must be a frame number"))? as usize;
            let parity = a
                .get("field")
                .and_then(Value::as_str)
                .and_then(FieldParity::parse)
                .ok_or_else(|| bad("field must be top, bottom or whole"))?;
            let p = numbers("position", 3)?;
            let q = numbers("quaternion", 4)?;
            let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
            if (norm - 1.0).abs() > 1e-3 {
                return Err(bad("quaternion must be of unit length"));
            }
            Ok(Anchor {
                frame,
                field: parity,
                camera_to_ct: Isometry3::from_parts(
                    Translation3::new(p[0], p[1], p[2]),
                    UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])),
                ),
            })
        })
        .collect()
}

/// The tracker's own parameters.
struct Tracker {
    particles: usize,
    seed: u64,
    fusion: Fusion,
    lumen: bool,
}

fn tracker(value: &Value) -> Result<Tracker, Invalid> {
    let object = value.as_object();
    let get = |name: &str| object.and_then(|o| o.get(name)).filter(|v| !v.is_null());
    let particles = match get("particles") {
        None => TrackingOptions::default().particles,
        Some(v) => match v.as_u64() {
            Some(n) if (10..=100_000).contains(&n) => n as usize,
            _ => {
                return Err(Invalid::new(
                    "parameters.particles",
                    "must be a whole number from 10 to 100000",
                ))
            }
        },
    };
    let seed = match get("seed") {
        None => 1,
        Some(v) => v
            .as_u64()
            .ok_or_else(|| Invalid::new("parameters.seed", "must be a whole number, 0 or more"))?,
    };
    let fusion = match get("fusion") {
        None => Fusion::Sum,
        Some(v) => v.as_str().and_then(Fusion::parse).ok_or_else(|| {
            Invalid::new(
                "parameters.fusion",
                "must be \"sum\" (the paper's Eq. 2) or \"product\"",
            )
        })?,
    };
    let lumen = match get("lumen") {
        None => false,
        Some(v) => v.as_bool().ok_or_else(|| {
            Invalid::new(
                "parameters.lumen",
                "must be true (also track with the particles outside the model's lumen weighted down, mode f_lumen) or false",
            )
        })?,
    };
    Ok(Tracker {
        particles,
        seed,
        fusion,
        lumen,
    })
}

impl JobHandler for TrackVideo {
    fn kind(&self) -> &'static str {
        super::kinds::TRACK_VIDEO
    }

    fn description(&self) -> &'static str {
        "Tracks the bronchoscope's camera through a video by Condensation (the paper's section 2.2): the video \
         registered as register-video does (b–e), then fused with the EM tip through AR(2) dynamics (f; beside \
         it the product of the densities, f_product, and an EM-only smoother). Inputs: register-video's, and \
         optionally learned dynamics (a dynamics.json from carina dynamics train) and a CT volume (its planes \
         through the camera in the Rerun recording). Parameters: frames (A..B), \
         every (N), tip_tool, reference_tool, clock_offset_s, centre_lines_from (a 4x4 field generator to CT \
         placement: EM registered to CT by the centre lines, without fiducials), particles (default 5000), seed, fusion (sum or \
         product), lumen (true: also f_lumen, the particles outside the model's lumen weighted down). Poses with their spread: GET /jobs/{id}/poses."
    }

    fn validate(&self, parameters: &Value, inputs: &[Asset]) -> Result<(), Invalid> {
        let p = registration_parameters(parameters, &TRACKING)?;
        tracker(parameters)?;
        session_roles(inputs, &p)?;
        Ok(())
    }

    fn run(&self, ctx: &mut JobContext) -> Result<Value, JobError> {
        track(self.kind(), ctx, &TRACKING, Vec::new())
    }
}

impl JobHandler for ReTrack {
    fn kind(&self) -> &'static str {
        super::kinds::RE_TRACK
    }

    fn description(&self) -> &'static str {
        "Tracks a video again as track-video does, through the poses reviewers accepted or corrected (anchors: \
         each the most trusted measurement of its field, setting the roll outright). POST /jobs/{id}/re-track \
         submits one for a tracked video from a rater's labels; or give track-video's inputs and parameters with \
         anchors ([{frame, field, position [x,y,z], quaternion [w,x,y,z]}], camera to CT) and optionally \
         from_job and rater, which are recorded."
    }

    fn validate(&self, parameters: &Value, inputs: &[Asset]) -> Result<(), Invalid> {
        let p = registration_parameters(parameters, &RETRACKING)?;
        tracker(parameters)?;
        anchors(parameters)?;
        session_roles(inputs, &p)?;
        Ok(())
    }

    fn run(&self, ctx: &mut JobContext) -> Result<Value, JobError> {
        let anchors = anchors(&ctx.job.parameters).map_err(JobError::failed)?;
        track(self.kind(), ctx, &RETRACKING, anchors)
    }
}

/// track-video's work, through `anchors` where a re-track gives them.
fn track(
    kind: &'static str,
    ctx: &mut JobContext,
    known: &[&str],
    anchors: Vec<Anchor>,
) -> Result<Value, JobError> {
    let started = std::time::Instant::now();
    let anchor_count = anchors.len();
    let mut p = registration_parameters(&ctx.job.parameters, known).map_err(JobError::failed)?;
    p.mode = Mode::Refined;
    let t = tracker(&ctx.job.parameters).map_err(JobError::failed)?;
    let inputs = ctx.inputs.clone();
    let r = session_roles(&inputs, &p).map_err(JobError::failed)?;
    // The dynamics are read and checked before any frame is registered.
    let learned = match r.dynamics {
        None => None,
        Some(asset) => {
            let name = asset.file_name.as_str();
            let model = DynamicsFile::from_json(name, &ctx.read_all(asset)?)
                .and_then(|file| file.camera_model(name))
                .map_err(|e| unreadable(asset, e))?;
            Some((model, format!("{} ({})", asset.file_name, asset.id)))
        }
    };
    // The recording for the Rerun viewer is written as the job goes, to a file of the job's own (stored with the
    // others at the end) and, where a port is free, to a live stream a viewer can watch meanwhile.
    let scratch = tempfile::tempdir().map_err(JobError::failed)?;
    let rrd = scratch.path().join(RECORDING_FILE);
    let live_port = ctx.open_live_stream();
    let recording = TrackRecording::open(
        &rrd,
        live_port.as_ref().map(|l| l.sink()),
        &ctx.job.id.to_string(),
    )
    .map_err(JobError::message)?;
    if let Some(port) = &live_port {
        ctx.set_live_port(Some(port.port()));
        ctx.log(
            "info",
            format!(
                "streaming the recording live: rerun+http://HOST:{}/proxy",
                port.port()
            ),
        );
    }
    let Registered {
        mut registration,
        em_to_ct,
        tip_tool,
        reference_tool,
        deformation,
    } = register_session(ctx, &p, &r)?;
    ctx.checkpoint()?;
    ctx.set_stage("tracking");
    let (dynamics, source) = learned.unwrap_or_else(|| {
        (
            default_camera_dynamics(field_step(&registration.fields).unwrap_or(0.02)),
            "constant velocity (built in)".to_owned(),
        )
    });
    let options = TrackingOptions {
        particles: t.particles,
        seed: t.seed,
        fusion: t.fusion,
        anchors,
        ..Default::default()
    };
    let lumen = if t.lumen {
        ctx.set_stage("filling the model's lumen");
        Some(
            AirwayLumen::along(&registration, &deformation, &LumenOptions::default()).ok_or_else(
                || {
                    JobError::failed(Invalid::new(
                        "parameters.lumen",
                        "no field has an EM pose to place the airway's box about",
                    ))
                },
            )?,
        )
    } else {
        None
    };
    let calibration = ctx
        .calibration(r.calibration)
        .map_err(|e| unreadable(r.calibration, e))?;
    let ct = match r.ct {
        Some(asset) => Some(ctx.volume(asset).map_err(|e| unreadable(asset, e))?),
        None => None,
    };
    let recorder = recording
        .begin_track(
            TrackScene {
                video: ctx.read_all(r.video)?,
                calibration: &calibration,
                deformation: &deformation,
                ct: ct.as_deref(),
            },
            &registration,
        )
        .map_err(JobError::message)?;
    ctx.set_stage("tracking");
    let track = track_registration_watched(
        &mut registration,
        &dynamics,
        &options,
        &SmootherOptions::default(),
        lumen.as_ref(),
        Some(&recorder),
    )
    .map_err(JobError::failed)?;
    ctx.set_stage("writing the Rerun recording");
    recorder.finish(&track).map_err(JobError::message)?;
    ctx.set_live_port(None);
    drop(live_port);
    ctx.checkpoint()?;
    ctx.set_stage("storing the poses");
    let report = TrackingReport::of(
        r.video.file_name.as_str(),
        &registration,
        &track,
        em_to_ct,
        TrackerSettings {
            dynamics: source,
            particles: t.particles,
            seed: t.seed,
            fusion: t.fusion.name().into(),
            lumen: t.lumen,
        },
        started,
        &[],
    );
    let figures = vec![(
        "distance.svg".to_owned(),
        distance_figure(&registration, None, &[]),
    )];
    for file in tracking_files(&track, &registration, &report, &[], figures) {
        ctx.add_output_file(file, json!({"job_kind": kind, "video_asset": r.video.id}))?;
    }
    let bytes = std::fs::read(&rrd).map_err(JobError::failed)?;
    ctx.add_output(
        AssetKind::Other,
        RECORDING_FILE,
        "application/octet-stream",
        bytes.into(),
        json!({"job_kind": kind, "video_asset": r.video.id, "rerun": "0.36.3"}),
    )?;
    // The registration's modes and the tracker's baselines as they are, mode f with its spread.
    let mut rows: Vec<_> = pose_rows(&registration)
        .into_iter()
        .filter(|row| row.mode != Mode::Fused)
        .collect();
    rows.extend(tracked_pose_rows(&track, &registration));
    ctx.add_poses(rows);
    Ok(json!({
        "fields": report.fields,
        "frames": report.frames,
        "modes": registration.modes.iter().map(|m| m.name()).collect::<Vec<_>>(),
        "em_to_ct": report.em_to_ct,
        "tracker": report.tracker,
        "track": report.track,
        "ms_per_field": report.ms_per_field,
        "tip_tool": tip_tool,
        "reference_tool": reference_tool,
        "anchors": anchor_count,
    }))
}
