//! carina's digital twin of the paper's deformable airway phantom, with the ground truth a physical one can
//! never give: the airway tree, its breathing, six CT phases, bronchoscope video, EM logs, calibrations and,
//! per video frame, the true camera pose and breathing state. Same seed, same bytes.
//!
//! [`generate`] writes it all into a folder with a `manifest.json` ([`crate::model_files::PhantomManifest`]).

pub mod airway_geometry;
pub mod airway_tree;
pub mod breathing;
pub mod bronchoscope_render;
pub mod camera_path;
pub mod ct_phase;

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde_json::json;

use airway_geometry::AirwayGeometry;
use airway_tree::{AirwayTree, TreeOptions};
use breathing::{BreathingCycle, BreathingField};
use bronchoscope_render::{Damage, Mucosa, RayTable};
use camera_path::{jitter, CameraPath, CameraPose};

use crate::camera::{CameraCalibration, LensModel};
use crate::em::{Dof, Sample, SampleStatus, Tool, TrackingLog};
use crate::model_files::phantom_manifest::{
    CalibrationEntry, CtPhaseEntry, DamagedFrame, EmEntry, GroundTruthEntry, VideoEntry,
};
use crate::model_files::{
    Fiducial, FiducialRegistration, FieldTruth, PhantomManifest, VersionedJson, FIELD_TRUTH_HEADER,
};
use crate::par_chunks;
use crate::progress::{Progress, Stopped};
use crate::registration::FieldParity;
use crate::FormatError;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// What `carina demo` serves: a smaller tree and a half-PAL video, generated in well under a minute.
    Demo,
    /// As the paper: ≥ 5 generations down to 2 mm lumen, full PAL video.
    Paper,
}

impl Preset {
    pub fn name(self) -> &'static str {
        match self {
            Self::Demo => "demo",
            Self::Paper => "paper",
        }
    }

    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "demo" => Some(Self::Demo),
            "paper" => Some(Self::Paper),
            _ => None,
        }
    }
}

/// Everything a preset decides.
#[derive(Debug, Clone)]
pub struct Spec {
    pub tree: TreeOptions,
    pub image_size: [u32; 2],
    /// Peak b₁ (mm of carina displacement) and breath period (s).
    pub amplitude: f64,
    pub period: f64,
    /// Scope speed, mm/s, and where it starts above the carina, mm.
    pub speed: f64,
    pub start_above_carina: f64,
    pub ct_noise_hu: f64,
    /// At most this many frames (the path is cut, never sped up).
    pub max_frames: usize,
}

impl Spec {
    pub fn of(preset: Preset) -> Self {
        match preset {
            Preset::Demo => Self {
                tree: TreeOptions {
                    max_generation: 5,
                    min_diameter: 3.0,
                    lung_points: 3000,
                    min_region_points: 12,
                },
                image_size: [360, 288],
                amplitude: 5.0,
                period: 4.0,
                speed: 14.0,
                start_above_carina: 40.0,
                ct_noise_hu: 18.0,
                max_frames: 600,
            },
            Preset::Paper => Self {
                tree: TreeOptions {
                    max_generation: 9,
                    min_diameter: 2.0,
                    lung_points: 12000,
                    min_region_points: 8,
                },
                image_size: [720, 576],
                amplitude: 6.0,
                period: 4.0,
                speed: 10.0,
                start_above_carina: 80.0,
                ct_noise_hu: 18.0,
                max_frames: 2000,
            },
        }
    }
}

#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Also write each CT phase as a DICOM series.
    pub dicom: bool,
    /// Also write the video's frames as lossless PNG.
    pub png_frames: bool,
    /// Cut the video at this many frames (tests).
    pub max_frames: Option<usize>,
}

#[derive(Debug, thiserror::Error)]
pub enum PhantomError {
    #[error("{0}")]
    Format(#[from] FormatError),
    #[error("{path}: {problem}")]
    Io { path: String, problem: String },
    #[error("ffmpeg: {0}")]
    Ffmpeg(String),
    #[error(transparent)]
    Stopped(#[from] Stopped),
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> PhantomError + '_ {
    move |e| PhantomError::Io {
        path: path.display().to_string(),
        problem: e.to_string(),
    }
}

/// The respiratory phases (fractions of a nominal breath) at which the six CT volumes are taken.
pub const CT_PHASES: [f64; 6] = [0.0, 0.15, 0.3, 0.45, 0.65, 0.85];
pub const FPS: f64 = 25.0;
/// PAL: the second field is exposed 20 ms after the first.
pub const FIELD_INTERVAL: f64 = 0.02;
pub const EM_HZ: f64 = 40.0;

/// The phantom's fixed transforms.
pub struct Rig {
    /// EM sensor frame → camera frame (OpenCV camera axes), mm.
    pub sensor_to_camera: Isometry3<f64>,
    /// Field generator frame → CT (LPS), mm.
    pub fg_to_ct: Isometry3<f64>,
    /// The EM log's clock minus the video's, s.
    pub clock_offset: f64,
}

fn rig(rng: &mut ChaCha8Rng) -> Rig {
    // The sensor sits 5 mm behind the lens, 1.2 mm off the axis, its coil along the scope.
    let sensor_to_camera = Isometry3::from_parts(
        Translation3::new(1.2, 0.0, -5.0),
        UnitQuaternion::from_euler_angles(0.0, 0.0, rng.random_range(-0.5..0.5)),
    );
    // The field generator lies beside the patient, its axes turned from the scanner's.
    let fg_to_ct = Isometry3::from_parts(
        Translation3::new(
            rng.random_range(-30.0..30.0),
            180.0,
            rng.random_range(-120.0..-80.0),
        ),
        UnitQuaternion::from_euler_angles(
            std::f64::consts::FRAC_PI_2,
            0.0,
            rng.random_range(-0.2..0.2),
        ),
    );
    Rig {
        sensor_to_camera,
        fg_to_ct,
        clock_offset: rng.random_range(1000.0..2000.0),
    }
}

/// The 120° wide-angle scope: Kannala–Brandt (equidistant) lens with a little extra distortion.
pub fn calibration(spec: &Spec, rig: &Rig) -> CameraCalibration {
    let [w, h] = spec.image_size;
    let f = (f64::from(w) / 2.0) / (60f64.to_radians());
    CameraCalibration {
        image_size: [w, h],
        fx: f,
        fy: f,
        cx: f64::from(w) / 2.0,
        cy: f64::from(h) / 2.0,
        skew: 0.0,
        lens: LensModel::Fisheye {
            k: [-0.012, 0.003, -0.0006, 0.0],
        },
        sensor_to_camera: Some(rig.sensor_to_camera),
    }
}

fn write(path: &Path, bytes: impl AsRef<[u8]>) -> Result<(), PhantomError> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io(parent))?;
    }
    std::fs::write(path, bytes).map_err(io(path))
}

/// The minimal rotation taking z to the coil's axis: how a 5-DoF tracker reports an orientation whose roll it
/// cannot know.
fn five_dof(axis: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::rotation_between(&Vector3::z(), axis).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    })
}

/// The airway tree a seed grows: the first thing drawn from the seed's generator, so that tests and later
/// stages can rebuild the phantom's anatomy without its video.
pub fn airway_tree(seed: u64, spec: &Spec) -> AirwayTree {
    AirwayTree::grow(&mut ChaCha8Rng::seed_from_u64(seed), &spec.tree)
}

/// The balloon's field for a tree: largest at the carina, zero at the fixed distal ends.
pub fn breathing_field(tree: &AirwayTree) -> BreathingField {
    BreathingField::new(tree.carina(), tree.distal_ends())
}

/// The CT grid: 1 mm voxels over the tree and the largest excursion, with a margin.
pub fn ct_grid(tree: &AirwayTree, spec: &Spec) -> ct_phase::CtGrid {
    let (lo, hi) = tree.bounds();
    let margin = spec.amplitude + 6.0;
    let origin = Point3::new(
        (lo.x - margin).floor(),
        (lo.y - margin).floor(),
        (lo.z - margin).floor(),
    );
    let dims = [0, 1, 2].map(|k| ((hi[k] + margin - origin[k]).ceil() as usize).max(1));
    ct_phase::CtGrid {
        origin,
        dims,
        spacing: 1.0,
    }
}

/// b₁ of the CT taken at `phase` (0–1) of a nominal breath of the preset's depth, inspiration peaking at 40 %.
pub fn phase_b1(spec: &Spec, phase: f64) -> f64 {
    let shaped = if phase < 0.4 {
        phase / 0.4 * 0.5
    } else {
        0.5 + (phase - 0.4) / 0.6 * 0.5
    };
    spec.amplitude * 0.5 * (1.0 - (2.0 * std::f64::consts::PI * shaped).cos())
}

/// Where the 6-DoF reference sensor sits on the balloon, in the reference state: below the carina, anterior.
pub fn reference_sensor_point(tree: &AirwayTree) -> Point3<f64> {
    tree.carina() + Vector3::new(0.0, -6.0, -14.0)
}

/// Writes the phantom into `out` and returns its manifest.
/// The phantom's anatomy and motion, drawn first from its seed: everything its ground truth's poses follow from.
struct Motion {
    /// The seed's stream, at what the rest of the phantom draws next.
    rng: ChaCha8Rng,
    tree: AirwayTree,
    field: BreathingField,
    path: CameraPath,
    frames: usize,
    duration: f64,
    cycle: BreathingCycle,
}

impl Motion {
    fn plan(seed: u64, spec: &Spec, max_frames: Option<usize>) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let tree = AirwayTree::grow(&mut rng, &spec.tree);
        let field = breathing_field(&tree);
        let path = CameraPath::plan(&tree, &mut rng, spec.speed, spec.start_above_carina);
        let frames = ((path.duration * FPS) as usize)
            .min(spec.max_frames)
            .min(max_frames.unwrap_or(usize::MAX))
            .max(1);
        let duration = frames as f64 / FPS;
        let cycle =
            BreathingCycle::irregular(&mut rng, duration + 2.0, spec.period, spec.amplitude);
        Self {
            rng,
            tree,
            field,
            path,
            frames,
            duration,
            cycle,
        }
    }
}

/// The true camera pose (camera → CT) of every field the phantom of `seed` would have, with its time, s: its
/// ground truth's poses without rendering a frame, for training dynamics on seeds whose video is not needed.
pub fn camera_trajectory(
    seed: u64,
    preset: Preset,
    max_frames: Option<usize>,
) -> Vec<(f64, Isometry3<f64>)> {
    let motion = Motion::plan(seed, &Spec::of(preset), max_frames);
    (0..motion.frames)
        .flat_map(|frame| (0..2).map(move |k| frame as f64 / FPS + k as f64 * FIELD_INTERVAL))
        .map(|t| {
            let (_, b1) = motion.cycle.at(t);
            let pose = motion.path.pose(&motion.tree, &motion.field, b1, t);
            (
                t,
                Isometry3::from_parts(Translation3::from(pose.position.coords), pose.rotation),
            )
        })
        .collect()
}

pub fn generate(
    seed: u64,
    preset: Preset,
    out: &Path,
    options: &Options,
    progress: &Progress<'_>,
) -> Result<PhantomManifest, PhantomError> {
    let spec = Spec::of(preset);
    std::fs::create_dir_all(out).map_err(io(out))?;

    // Tree and breathing.
    progress.enter("airway tree", 0.0)?;
    let Motion {
        mut rng,
        tree,
        field,
        path,
        frames,
        duration,
        cycle,
    } = Motion::plan(seed, &spec, options.max_frames);
    let rig = rig(&mut rng);
    let calibration = calibration(&spec, &rig);
    let bifurcation_ids: Vec<usize> = tree.bifurcations().map(|b| b.id).collect();
    write(&out.join("tree.json"), serde_json::to_vec_pretty(&json!({
        "coordinates": "CT LPS mm, reference (undeformed) state",
        "branches": tree.branches.iter().map(|b| json!({
            "id": b.id, "parent": b.parent, "children": b.children, "generation": b.generation,
            "start": [b.start.x, b.start.y, b.start.z], "end": [b.end.x, b.end.y, b.end.z],
            "radius_mm": b.radius, "wall_mm": b.wall, "vessel_radius_mm": b.vessel_radius,
        })).collect::<Vec<_>>(),
        "bifurcations": bifurcation_ids.iter().map(|&id| {
            let b = &tree.branches[id];
            json!({"id": id, "branch": id, "generation": b.generation, "position": [b.end.x, b.end.y, b.end.z], "children": b.children})
        }).collect::<Vec<_>>(),
        "carina_bifurcation": 0,
    })).unwrap_or_default())?;

    // CT phases.
    let grid = ct_grid(&tree, &spec);
    let mut ct_entries = Vec::new();
    let mut phase_truth = Vec::new();
    for (n, &phase) in CT_PHASES.iter().enumerate() {
        progress.enter("CT phases", 0.02 + 0.48 * n as f64 / CT_PHASES.len() as f64)?;
        let b1 = phase_b1(&spec, phase);
        let geometry = AirwayGeometry::at(&tree, &field, b1);
        let volume = ct_phase::rasterise_stopping(
            &geometry,
            &grid,
            spec.ct_noise_hu,
            seed.wrapping_mul(31).wrapping_add(n as u64),
            progress,
        )?;
        let name = format!("ct/phase-{n}.nii.gz");
        std::fs::create_dir_all(out.join("ct")).map_err(io(out))?;
        progress.check()?;
        crate::formats::nifti::write(&out.join(&name), &volume)?;
        let mut entry = CtPhaseEntry {
            path: name.clone(),
            phase,
            b1,
            dicom: None,
        };
        if options.dicom {
            progress.check()?;
            let folder = format!("ct/phase-{n}-dicom");
            crate::formats::dicom::write_series(
                &out.join(&folder),
                &volume,
                &format!("carina phantom phase {n}"),
            )?;
            entry.dicom = Some(folder);
        }
        ct_entries.push(entry);
        // The true lumen surface at this phase, and the reference sensor as it read during the scan (what a user
        // of the physical phantom records to index the CT phases to the breathing).
        let mesh_name = format!("ground_truth/mesh-phase-{n}.ply");
        progress.check()?;
        write(
            &out.join(&mesh_name),
            crate::mesh::export::ply(&ct_phase::true_surface(&geometry, &grid)),
        )?;
        let sensor = reference_sensor_point(&tree);
        let sensor = sensor + field.displacement(&sensor, b1);
        phase_truth.push(json!({
            "phase": phase, "b1": b1, "mesh": mesh_name,
            "reference_sensor_ct": [sensor.x, sensor.y, sensor.z],
            "bifurcations": bifurcation_ids.iter().map(|&id| {
                let p = tree.branches[id].end + field.displacement(&tree.branches[id].end, b1);
                json!({"id": id, "position": [p.x, p.y, p.z]})
            }).collect::<Vec<_>>(),
        }));
    }

    // Video, with the true pose of every frame.
    let table = RayTable::new(&calibration);
    let mucosa = Mucosa::new(seed as u32 ^ 0x5EED);
    let ref_lengths: Vec<f64> = tree.branches.iter().map(|b| b.length()).collect();
    let [w, h] = [table.width, table.height];
    let damaged: Vec<(usize, Damage)> = {
        let mut picks = Vec::new();
        for damage in [Damage::Bubbles, Damage::Blur, Damage::Saturation] {
            for _ in 0..2 {
                picks.push((rng.random_range(0..frames), damage));
            }
        }
        picks.sort_by_key(|p| p.0);
        picks.dedup_by_key(|p| p.0);
        picks
    };
    std::fs::create_dir_all(out.join("video")).map_err(io(out))?;
    let video_path = out.join("video/bronchoscopy.mp4");
    let mut encoder = crate::video::encoder(&video_path, w as u32, h as u32, FPS)
        .map_err(PhantomError::Ffmpeg)?;
    let mut truth_rows = format!("{FIELD_TRUTH_HEADER}\n");
    let mut rgb = vec![0u8; w * h * 3];
    for frame in 0..frames {
        progress.enter("video", 0.5 + 0.45 * frame as f64 / frames as f64)?;
        let damage = damaged.iter().find(|d| d.0 == frame).map(|d| d.1);
        let mut field_rows = Vec::new();
        for field_index in 0..2 {
            let t = frame as f64 / FPS + field_index as f64 * FIELD_INTERVAL;
            let (phase, b1) = cycle.at(t);
            let pose = path.pose(&tree, &field, b1, t);
            let geometry = AirwayGeometry::at(&tree, &field, b1);
            // Top field: even lines, first in time (PAL top field first).
            let rows: Vec<usize> = (field_index..h).step_by(2).collect();
            // The video processor's automatic exposure: a narrow airway has its walls close to the light.
            let radius = tree.branches[pose.branch].radius;
            let exposure = 90.0 * (radius / 7.0).powi(2).clamp(0.08, 2.0);
            let parts = par_chunks::map_chunks(&rows, 1, 1, |first, chunk| {
                let mut local = vec![0u8; w * h * 3];
                bronchoscope_render::render_rows(
                    &geometry,
                    &ref_lengths,
                    &pose,
                    &table,
                    &mucosa,
                    exposure,
                    chunk.iter().copied(),
                    &mut local,
                );
                (first..first + chunk.len(), local)
            });
            for (chunk, part) in parts {
                for &j in &rows[chunk] {
                    let range = 3 * j * w..3 * (j + 1) * w;
                    rgb[range.clone()].copy_from_slice(&part[range]);
                }
            }
            field_rows.push((t, phase, b1, pose));
        }
        bronchoscope_render::finish(&mut rgb, w, h, damage, seed ^ (frame as u64) << 20);
        encoder.push(&rgb).map_err(PhantomError::Ffmpeg)?;
        if options.png_frames {
            let png = out.join(format!("video/frames/{frame:05}.png"));
            std::fs::create_dir_all(out.join("video/frames")).map_err(io(out))?;
            image::save_buffer(&png, &rgb, w as u32, h as u32, image::ColorType::Rgb8).map_err(
                |e| PhantomError::Io {
                    path: png.display().to_string(),
                    problem: e.to_string(),
                },
            )?;
        }
        for (field_index, (t, phase, b1, pose)) in field_rows.iter().enumerate() {
            let ct = Isometry3::from_parts(Translation3::from(pose.position.coords), pose.rotation);
            let truth = FieldTruth {
                frame,
                time_s: *t,
                field: if field_index == 0 {
                    FieldParity::Top
                } else {
                    FieldParity::Bottom
                },
                phase: *phase,
                b1: *b1,
                branch: pose.branch,
                camera_to_ct: ct,
                camera_to_fg: rig.fg_to_ct.inverse() * ct,
                roll_deg: pose.roll_degrees,
                damage,
            };
            truth_rows.push_str(&truth.to_csv_row());
            truth_rows.push('\n');
        }
    }
    encoder.finish().map_err(PhantomError::Ffmpeg)?;
    write(&out.join("ground_truth/frames.csv"), &truth_rows)?;
    write(
        &out.join("ground_truth/phases.json"),
        serde_json::to_vec_pretty(&phase_truth).unwrap_or_default(),
    )?;

    // EM logs: the 5-DoF tip and the 6-DoF reference on the balloon, on the tracker's own clock.
    progress.enter("EM logs", 0.95)?;
    let (em, burst) = em_logs(&mut rng, &tree, &field, &path, &cycle, &rig, duration);
    let tip_only = TrackingLog {
        format: "ndi-track-csv",
        tools: vec![em.tools[0].clone()],
        warnings: vec![],
    };
    let reference_only = TrackingLog {
        format: "ndi-track-csv",
        tools: vec![em.tools[1].clone()],
        warnings: vec![],
    };
    write(
        &out.join("em/tip.csv"),
        crate::em::write_ndi_track_csv(&tip_only),
    )?;
    write(
        &out.join("em/reference.csv"),
        crate::em::write_ndi_track_csv(&reference_only),
    )?;
    write(
        &out.join("em/tracking.igs.mha"),
        crate::em::write_plus_sequence(&em),
    )?;

    // Calibration and registration.
    write(
        &out.join("calibration/camera.yml"),
        crate::camera::write_calibration_yaml(&calibration),
    )?;
    let noise = Normal::new(0.0, 0.4).expect("positive");
    let fiducials: Vec<Fiducial> = [
        ("sternal notch", Point3::new(0.0, -60.0, 60.0)),
        ("xiphoid", Point3::new(0.0, -75.0, -120.0)),
        ("right costal margin", Point3::new(-110.0, -40.0, -110.0)),
        ("left costal margin", Point3::new(110.0, -40.0, -110.0)),
        ("right axilla", Point3::new(-140.0, 10.0, 20.0)),
        ("left axilla", Point3::new(140.0, 10.0, 20.0)),
    ]
    .iter()
    .map(|(name, ct)| {
        let fg = rig.fg_to_ct.inverse() * ct;
        let measured = fg + Vector3::from_fn(|_, _| noise.sample(&mut rng));
        Fiducial {
            name: (*name).into(),
            ct: [ct.x, ct.y, ct.z],
            fg: [measured.x, measured.y, measured.z],
        }
    })
    .collect();
    let m = rig.fg_to_ct.to_homogeneous();
    let registration = FiducialRegistration {
        fg_to_ct: Some(std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))),
        fiducial_localisation_rms_mm: Some(0.4 * 3f64.sqrt()),
        fiducials,
    };
    write(
        &out.join("calibration/registration.json"),
        registration.to_json(),
    )?;
    let sensor_to_camera = rig.sensor_to_camera.to_homogeneous();
    let sensor_to_camera: Vec<Vec<f64>> = (0..4)
        .map(|r| (0..4).map(|c| sensor_to_camera[(r, c)]).collect())
        .collect();
    write(
        &out.join("ground_truth/breathing.json"),
        serde_json::to_vec_pretty(&json!({
            "field": field, "cycle": cycle, "clock_offset_s": rig.clock_offset,
            "sensor_to_camera": sensor_to_camera,
            "camera_path_branches": path.branches,
        }))
        .unwrap_or_default(),
    )?;

    let manifest = PhantomManifest {
        seed,
        preset: preset.name().into(),
        ct_phases: ct_entries,
        video: VideoEntry {
            path: "video/bronchoscopy.mp4".into(),
            fps: FPS,
            frames,
            width: w,
            height: h,
            interlaced: "top field first, 20 ms apart".into(),
            png_frames: options.png_frames.then(|| "video/frames".into()),
        },
        em: EmEntry {
            format: "ndi-track-csv".into(),
            tip: "em/tip.csv".into(),
            reference: "em/reference.csv".into(),
            plus_sequence: "em/tracking.igs.mha".into(),
            rate_hz: EM_HZ,
            tip_tool: em.tools[0].name.clone(),
            reference_tool: em.tools[1].name.clone(),
        },
        calibration: CalibrationEntry {
            camera: "calibration/camera.yml".into(),
            registration: "calibration/registration.json".into(),
        },
        ground_truth: GroundTruthEntry {
            frames: "ground_truth/frames.csv".into(),
            phases: "ground_truth/phases.json".into(),
            breathing: "ground_truth/breathing.json".into(),
            em_position_rms_mm: 1.0,
            em_axis_rms_deg: 0.5,
            em_distortion_burst_s: [burst.0, burst.1],
            damaged_frames: damaged
                .iter()
                .map(|&(frame, damage)| DamagedFrame { frame, damage })
                .collect(),
        },
        tree: "tree.json".into(),
    };
    // The manifest last, and only if no stop was asked: a folder without one is an unfinished phantom.
    progress.check()?;
    write(&manifest_path(out), manifest.to_json())?;
    progress.report("done", 1.0);
    Ok(manifest)
}

/// Aurora-like errors: position ≈ 1 mm RMS, orientation ≈ 0.5°, occasional dropouts, one distortion burst.
fn em_logs(
    rng: &mut ChaCha8Rng,
    tree: &AirwayTree,
    field: &BreathingField,
    path: &CameraPath,
    cycle: &BreathingCycle,
    rig: &Rig,
    duration: f64,
) -> (TrackingLog, (f64, f64)) {
    let position_noise = Normal::new(0.0, 1.0 / 3f64.sqrt()).expect("positive");
    let reference_noise = Normal::new(0.0, 0.4 / 3f64.sqrt()).expect("positive");
    let burst_start = rng.random_range(0.3..0.7) * duration;
    let burst = (burst_start, burst_start + 1.5);
    let burst_direction = Vector3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        1.0,
    )
    .normalize();
    let reference_point = reference_sensor_point(tree);
    let reference_rotation = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
    let ct_to_fg = rig.fg_to_ct.inverse();
    let mut tip = Vec::new();
    let mut reference = Vec::new();
    let mut dropout_left = 0;
    let samples = (duration * EM_HZ) as usize;
    for n in 0..samples {
        let t = n as f64 / EM_HZ;
        let (_, b1) = cycle.at(t);
        let pose: CameraPose = path.pose(tree, field, b1, t);
        let camera = Isometry3::from_parts(Translation3::from(pose.position.coords), pose.rotation);
        // sensor_to_camera maps sensor coordinates into the camera's: it is the sensor's pose in the camera frame.
        let sensor_fg = ct_to_fg * camera * rig.sensor_to_camera;
        let in_burst = t >= burst.0 && t <= burst.1;
        let distortion = if in_burst {
            6.0 * ((t - burst.0) / 1.5 * std::f64::consts::PI).sin()
        } else {
            0.0
        };
        let clock = t + rig.clock_offset;
        if dropout_left == 0 && rng.random_bool(0.008) {
            dropout_left = rng.random_range(1..8);
        }
        if dropout_left > 0 {
            dropout_left -= 1;
            tip.push(Sample::missing(clock));
        } else {
            let position = sensor_fg.translation.vector
                + Vector3::from_fn(|_, _| position_noise.sample(rng))
                + burst_direction * distortion;
            let axis = jitter(rng, 0.5 / 2f64.sqrt() * if in_burst { 6.0 } else { 1.0 })
                * (sensor_fg.rotation * Vector3::z());
            tip.push(Sample {
                time: clock,
                position,
                rotation: five_dof(&axis),
                status: SampleStatus::Valid,
                error: Some(if in_burst {
                    2.5 + distortion.abs() * 0.3
                } else {
                    rng.random_range(0.3..0.9)
                }),
            });
        }
        let moved = reference_point + field.displacement(&reference_point, b1);
        let fg = ct_to_fg * moved;
        reference.push(Sample {
            time: clock,
            position: fg.coords + Vector3::from_fn(|_, _| reference_noise.sample(rng)),
            rotation: jitter(rng, 0.3) * ct_to_fg.rotation * reference_rotation,
            status: SampleStatus::Valid,
            error: Some(rng.random_range(0.2..0.5)),
        });
    }
    let log = TrackingLog {
        format: "ndi-track-csv",
        tools: vec![
            Tool {
                name: "Tip 5DOF s/n:CARINA-T".into(),
                dof: Dof::Five,
                samples: tip,
            },
            Tool {
                name: "Reference 6DOF s/n:CARINA-R".into(),
                dof: Dof::Six,
                samples: reference,
            },
        ],
        warnings: vec![],
    };
    (log, burst)
}

/// Where a phantom folder's manifest lies.
pub fn manifest_path(out: &Path) -> PathBuf {
    out.join("manifest.json")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The phantom's own field, over the whole CT grid of both presets, at a depth beyond the deepest breath:
    /// x ↦ x + b₁ m(x) has det ∇ > 0 everywhere (no folding) and does not move the fixed distal ends.
    #[test]
    fn the_phantoms_breathing_never_folds_and_holds_the_ends() {
        for preset in [Preset::Demo, Preset::Paper] {
            let spec = Spec::of(preset);
            let tree = AirwayTree::grow(&mut ChaCha8Rng::seed_from_u64(1), &spec.tree);
            let field = BreathingField::new(tree.carina(), tree.distal_ends());
            let b1 = spec.amplitude * 1.25;
            let (lo, hi) = tree.bounds();
            let mut worst = f64::MAX;
            let step = 4.0;
            let mut x = lo.x;
            while x <= hi.x {
                let mut y = lo.y;
                while y <= hi.y {
                    let mut z = lo.z;
                    while z <= hi.z {
                        worst = worst.min(field.jacobian(&Point3::new(x, y, z), b1).determinant());
                        z += step;
                    }
                    y += step;
                }
                x += step;
            }
            assert!(worst > 0.2, "{}: smallest det ∇ {worst}", preset.name());
            for end in tree.distal_ends() {
                assert!(field.displacement(&end, b1).norm() < 1e-9);
            }
        }
    }
}
