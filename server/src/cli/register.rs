//! `carina register`: the per-field registration of a bronchoscopy video in every evaluation mode up to the one
//! asked for, from a phantom's manifest or from plain files, with a progress bar; `poses.csv` and `report.json`
//! (and, against a phantom's truth, `field_errors.csv`) written into a folder.

use std::path::{Path, PathBuf};

use anyhow::Context;
use carina_core::camera::{read_calibration, CameraCalibration};
use carina_core::em::{read_tracking_log, Dof, TrackingLog};
use carina_core::evaluation::{field_errors, PhantomTruth};
use carina_core::model_files::output_files::write_to_folder;
use carina_core::model_files::shape_model_file::DEFORMATION_FILE;
use carina_core::model_files::{
    register_em_to_ct, registration_files, DeformationFile, EmToCt, EmToCtError, EmToCtReport,
    FiducialRegistration, PhantomManifest, RegistrationReport, ShapeModelFile, TrackedTip,
    VersionedJson,
};
use carina_core::progress::Progress;
use carina_core::registration::{
    register_video, FieldOrder, Mode, RegistrationInputs, RegistrationOptions,
};

use super::progress_bar::TerminalProgress;

/// What `carina register` is asked.
pub struct RegisterArgs {
    pub recording: super::RecordingArgs,
    pub mode: String,
    /// How many fields `figure.png` shows.
    pub figure_fields: usize,
}

/// `A..B` (B excluded), `A..` or `N` (one frame).
pub fn frame_range(text: Option<&str>) -> anyhow::Result<std::ops::Range<usize>> {
    let Some(text) = text else {
        return Ok(0..usize::MAX);
    };
    let number = |s: &str| {
        s.trim()
            .parse::<usize>()
            .with_context(|| format!("--frames {text:?}: {s:?} is not a frame number"))
    };
    let range = match text.split_once("..") {
        Some((a, "")) => number(a)?..usize::MAX,
        Some((a, b)) => number(a)?..number(b)?,
        None => {
            let n = number(text)?;
            n..n + 1
        }
    };
    if range.start >= range.end {
        anyhow::bail!("--frames {text:?} holds no frame (write A..B with A < B)");
    }
    Ok(range)
}

pub struct Inputs {
    pub video: PathBuf,
    calibration: CameraCalibration,
    log: TrackingLog,
    /// Absent where the registration is by the centre lines and no fiducials file was given.
    fiducials: Option<FiducialRegistration>,
    tip_tool: String,
    reference_tool: Option<String>,
    truth_folder: Option<PathBuf>,
}

fn gather(args: &super::RecordingArgs) -> anyhow::Result<Inputs> {
    let (video, calibration, em, registration, named, truth_folder) = match &args.manifest {
        Some(manifest) => {
            let folder = manifest.parent().unwrap_or(Path::new("."));
            let m = PhantomManifest::read(manifest)?;
            // The NDI logs rather than the PLUS sequence: they carry the tracker's error per sample.
            (
                folder.join(&m.video.path),
                folder.join(&m.calibration.camera),
                vec![folder.join(&m.em.tip), folder.join(&m.em.reference)],
                Some(folder.join(&m.calibration.registration)),
                Some((m.em.tip_tool.clone(), m.em.reference_tool.clone())),
                Some(folder.to_owned()),
            )
        }
        None => {
            let need = |p: &Option<PathBuf>, flag: &str| {
                p.clone().with_context(|| {
                    format!("give --manifest, or {flag} with --video, --em, --calibration and --registration (or --centre-lines-from)")
                })
            };
            let registration = match &args.centre_lines_from {
                Some(_) => args.registration.clone(),
                None => Some(need(&args.registration, "--registration")?),
            };
            (
                need(&args.video, "--video")?,
                need(&args.calibration, "--calibration")?,
                vec![need(&args.em, "--em")?],
                registration,
                None,
                None,
            )
        }
    };
    let calibration = read_calibration(&calibration)?;
    let mut log = read_tracking_log(&em[0])?;
    for more in &em[1..] {
        log.tools.extend(read_tracking_log(more)?.tools);
    }
    let em = &em[0];
    let fiducials = registration
        .map(|path| FiducialRegistration::read(&path))
        .transpose()?;
    let tip_tool = args
        .tip_tool
        .clone()
        .or_else(|| named.as_ref().map(|n| n.0.clone()))
        .or_else(|| log.only_tool(Dof::Five).map(|t| t.name.clone()))
        .with_context(|| {
            format!(
                "{}: no tip tool: the log has no single 5-DoF tool; name it with --tip-tool (tools: {})",
                em.display(),
                log.tool_names()
            )
        })?;
    let reference_tool = args
        .reference_tool
        .clone()
        .or_else(|| named.as_ref().map(|n| n.1.clone()))
        .or_else(|| log.only_tool(Dof::Six).map(|t| t.name.clone()));
    Ok(Inputs {
        video,
        calibration,
        log,
        fiducials,
        tip_tool,
        reference_tool,
        truth_folder,
    })
}

/// The field generator → CT placement an ICP registration starts from: `{"fg_to_ct": [[…], …]}`, 4 × 4, rigid.
fn read_placement(path: &Path) -> anyhow::Result<nalgebra::Isometry3<f64>> {
    #[derive(serde::Deserialize)]
    struct Placement {
        fg_to_ct: [[f64; 4]; 4],
    }
    let name = path.display();
    let bytes = std::fs::read(path).with_context(|| format!("{name}: cannot be read"))?;
    let placement: Placement = serde_json::from_slice(&bytes).with_context(|| {
        format!("{name}: not a placement (a JSON object with fg_to_ct, a 4 × 4 matrix row by row)")
    })?;
    carina_core::model_files::rigid_transform(&placement.fg_to_ct).with_context(|| {
        format!(
            "{name}: fg_to_ct is not a rigid transform (a rotation, a shift and the row 0 0 0 1)"
        )
    })
}

/// A recording read and checked, ready to register: its inputs, the model and the EM ↔ CT registration.
pub struct Prepared {
    pub inputs: Inputs,
    pub shape_model: ShapeModelFile,
    pub deformation: DeformationFile,
    pub fg_to_ct: nalgebra::Isometry3<f64>,
    pub em_to_ct: EmToCtReport,
    pub info: carina_core::video::VideoInfo,
    pub times: Vec<f64>,
    pub clock_offset_s: f64,
    pub frames: std::ops::Range<usize>,
}

/// Reads every input of a recording and the model, and registers EM to CT from the fiducials.
pub fn prepare(args: &super::RecordingArgs) -> anyhow::Result<Prepared> {
    let frames = frame_range(args.frames.as_deref())?;
    let inputs = gather(args)?;
    let shape_path = args.model.join("shape_model.json");
    let shape_model = ShapeModelFile::read(&shape_path)?;
    let deformation_path = args.model.join(DEFORMATION_FILE);
    let bytes = std::fs::read(&deformation_path)
        .with_context(|| format!("{}: cannot be read", deformation_path.display()))?;
    let deformation = DeformationFile::decode(
        &deformation_path.display().to_string(),
        &bytes,
        &shape_model.deformation,
    )?;
    let start = args
        .centre_lines_from
        .as_deref()
        .map(read_placement)
        .transpose()?;
    let way = EmToCt::choose(start.as_ref(), inputs.fiducials.as_ref()).map_err(|e| match e {
        EmToCtError::NoWay => {
            anyhow::anyhow!("no fiducials: give --registration, or --centre-lines-from")
        }
        e => e.into(),
    })?;
    let tip = TrackedTip {
        log: &inputs.log,
        tip: &inputs.tip_tool,
        reference: inputs.reference_tool.as_deref(),
        max_error_mm: carina_core::registration::RegistrationOptions::default().max_em_error_mm,
    };
    let (fg_to_ct, em_to_ct) = register_em_to_ct(way, tip, &shape_model).with_context(|| {
        match &args.centre_lines_from {
            Some(path) => format!("EM ↔ CT by the centre lines from {}", path.display()),
            None => "EM ↔ CT from the fiducials".to_owned(),
        }
    })?;
    let info = carina_core::video::probe(&inputs.video)?;
    let times = carina_core::video::frame_times(&inputs.video)?;
    let clock_offset_s = args
        .clock_offset
        .unwrap_or_else(|| carina_core::em::starting_together(&inputs.log, &times));
    Ok(Prepared {
        inputs,
        shape_model,
        deformation,
        fg_to_ct,
        em_to_ct,
        info,
        times,
        clock_offset_s,
        frames,
    })
}

impl Prepared {
    /// Registers the recording's frames up to `mode`, every `every`-th, with a progress bar; gives the
    /// registration and the bar's record of its stages.
    pub fn register(
        &self,
        mode: Mode,
        every: usize,
    ) -> anyhow::Result<(carina_core::registration::VideoRegistration, String)> {
        let registration_inputs = RegistrationInputs {
            calibration: &self.inputs.calibration,
            fg_to_ct: self.fg_to_ct,
            log: &self.inputs.log,
            tip_tool: &self.inputs.tip_tool,
            reference_tool: self.inputs.reference_tool.as_deref(),
            clock_offset_s: self.clock_offset_s,
            shape_model: &self.shape_model,
            deformation: &self.deformation,
            frame_times: &self.times,
            field_order: FieldOrder::of_probe(&self.info.field_order, self.info.interlaced),
        };
        let options = RegistrationOptions {
            up_to: mode,
            frames: self.frames.clone(),
            every: every.max(1),
            ..Default::default()
        };
        let first = self.frames.start.min(self.times.len());
        let mut stream = carina_core::video::frame_stream(
            &self.inputs.video,
            &self.times,
            first,
            self.frames.end,
            (self.info.width, self.info.height),
        )?;
        let bar = TerminalProgress::new(12);
        let result = register_video(
            &registration_inputs,
            &mut stream,
            &options,
            &Progress::new(&bar),
        );
        let stages = bar.finish();
        Ok((result?, stages))
    }

    /// The phantom's truth, where the inputs are a phantom's.
    pub fn truth(&self) -> anyhow::Result<Option<PhantomTruth>> {
        Ok(match &self.inputs.truth_folder {
            Some(folder) => Some(PhantomTruth::read(folder, &self.shape_model)?),
            None => None,
        })
    }
}

pub fn register(args: &RegisterArgs) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let mode = Mode::parse(&args.mode)
        .filter(|m| Mode::ALL.contains(m))
        .with_context(|| format!("--mode {:?} is not b, c, d or e", args.mode))?;
    let prepared = prepare(&args.recording)?;
    let (registration, stages) = prepared.register(mode, args.recording.every)?;
    let Prepared {
        inputs,
        deformation,
        em_to_ct,
        times,
        ..
    } = &prepared;
    let truth = prepared.truth()?;
    let errors = truth.as_ref().map_or_else(Vec::new, |truth| {
        field_errors(&registration, truth, deformation)
    });
    let report = RegistrationReport::of(
        &inputs.video.display().to_string(),
        &registration,
        em_to_ct.clone(),
        &errors,
    );
    let out = &args.recording.out;
    write_to_folder(out, &registration_files(&registration, &report, &errors))?;
    if args.figure_fields > 0 {
        let figure = out.join("figure.png");
        write_figure(
            &figure,
            inputs,
            times,
            &registration,
            truth.as_ref(),
            deformation,
            args.figure_fields,
        )?;
    }
    eprintln!("{stages}");
    println!(
        "registered {} fields of {} frames ({} ms a field, wall) into {} in {:.1} s",
        report.fields,
        report.frames,
        report.ms_per_field.round(),
        out.display(),
        started.elapsed().as_secs_f64()
    );
    for m in &report.modes {
        println!(
            "  ({}) {:<44} position {:.2} mm, airway {:.2} mm, direction {:.2}°, roll {:.1}°{}, inside lumen {:.1} %",
            m.mode,
            m.description,
            m.position_rmse_mm,
            m.position_rmse_airway_mm,
            m.direction_rmse_deg,
            m.roll_rmse_deg,
            m.roll_rmse_observable_deg
                .map_or(String::new(), |r| format!(" ({r:.1}° over {} observable)", m.roll_observable_fields)),
            100.0 * m.inside_lumen_fraction
        );
    }
    Ok(())
}

/// The paper's Fig. 2 for a few of the registered fields: each field beside its views in every mode (and at the
/// truth, against a phantom).
fn write_figure(
    path: &Path,
    inputs: &Inputs,
    times: &[f64],
    registration: &carina_core::registration::VideoRegistration,
    truth: Option<&PhantomTruth>,
    deformation: &DeformationFile,
    count: usize,
) -> anyhow::Result<()> {
    use carina_core::evaluation::{figure_fields, registration_figure, FigureRow};
    let chosen = figure_fields(&registration.fields, count);
    if chosen.is_empty() {
        eprintln!("no field was registered in every mode: no figure");
        return Ok(());
    }
    let frames = chosen
        .iter()
        .map(|&n| {
            let frame = registration.fields[n].frame;
            carina_core::video::frame_rgb(&inputs.video, times, frame, None)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let rows: Vec<FigureRow<'_>> = chosen
        .iter()
        .zip(&frames)
        .map(|(&n, frame)| {
            let field = &registration.fields[n];
            FigureRow {
                frame,
                registration: field,
                truth: truth.and_then(|t| {
                    t.fields
                        .iter()
                        .find(|f| f.frame == field.frame && f.field == field.field)
                        .map(|f| f.camera_to_ct)
                }),
            }
        })
        .collect();
    let image = registration_figure(
        &rows,
        &inputs.calibration,
        deformation,
        &registration.modes,
        240,
    );
    image
        .save(path)
        .with_context(|| format!("{}: cannot be written", path.display()))?;
    let shown: Vec<String> = rows
        .iter()
        .map(|r| format!("{} {}", r.registration.frame, r.registration.field.name()))
        .collect();
    eprintln!(
        "{}: fields {} (columns: the field{}, then the modes {})",
        path.display(),
        shown.join(", "),
        if truth.is_some() { ", the truth" } else { "" },
        registration
            .modes
            .iter()
            .map(|m| m.name())
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}
