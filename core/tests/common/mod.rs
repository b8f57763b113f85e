//! A demo phantom generated with its motion model built, as `carina register` and `carina track` read it, for the
//! tests of the per-field registration and of tracking.

#![allow(dead_code)]

use std::path::PathBuf;

use carina_core::airway_model::{self, PhaseInput, PipelineOptions};
use carina_core::camera::CameraCalibration;
use carina_core::em::TrackingLog;
use carina_core::model_files::output_files::write_to_folder;
use carina_core::model_files::shape_model_file::DEFORMATION_FILE;
use carina_core::model_files::{
    DeformationFile, FiducialRegistration, PhantomManifest, ShapeModelFile, VersionedJson,
};
use carina_core::phantom::{self, Options, Preset};
use carina_core::progress::Progress;
use carina_core::registration::{
    register_video, FieldOrder, Mode, PoseStatus, RegistrationError, RegistrationInputs,
    RegistrationOptions, VideoRegistration,
};

/// The seeds a test runs on: those listed in the variable `name` (`1,12,3`), else `default`.
pub fn seeds(name: &str, default: &[u64]) -> Vec<u64> {
    std::env::var(name).map_or_else(
        |_| default.to_vec(),
        |s| s.split(',').map(|x| x.trim().parse().unwrap()).collect(),
    )
}

/// A generated phantom with its motion model built.
pub struct Case {
    _dir: tempfile::TempDir,
    pub folder: PathBuf,
    pub manifest: PhantomManifest,
    pub calibration: CameraCalibration,
    pub log: TrackingLog,
    pub fiducials: FiducialRegistration,
    pub shape_model: ShapeModelFile,
    pub deformation: DeformationFile,
    pub times: Vec<f64>,
    pub size: (u32, u32),
}

pub fn case(seed: u64, frames: usize) -> Case {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().to_owned();
    let options = Options {
        max_frames: Some(frames),
        ..Default::default()
    };
    let manifest =
        phantom::generate(seed, Preset::Demo, &folder, &options, &Progress::none()).unwrap();
    let at = |p: &str| folder.join(p);
    let paths: Vec<PathBuf> = manifest.ct_phases.iter().map(|c| at(&c.path)).collect();
    let phases = paths.iter().map(|p| PhaseInput::file(p)).collect();
    let output = airway_model::run(phases, &PipelineOptions::default(), &Progress::none()).unwrap();
    let model_dir = folder.join("model");
    write_to_folder(&model_dir, &output.files()).unwrap();
    let shape_model = ShapeModelFile::read(&model_dir.join("shape_model.json")).unwrap();
    let deformation = DeformationFile::decode(
        "deformation.bin",
        &std::fs::read(model_dir.join(DEFORMATION_FILE)).unwrap(),
        &shape_model.deformation,
    )
    .unwrap();
    let mut log = carina_core::em::read_tracking_log(&at(&manifest.em.tip)).unwrap();
    log.tools.extend(
        carina_core::em::read_tracking_log(&at(&manifest.em.reference))
            .unwrap()
            .tools,
    );
    let video = at(&manifest.video.path);
    Case {
        calibration: carina_core::camera::read_calibration(&at(&manifest.calibration.camera))
            .unwrap(),
        fiducials: FiducialRegistration::read(&at(&manifest.calibration.registration)).unwrap(),
        times: carina_core::video::frame_times(&video).unwrap(),
        size: (manifest.video.width as u32, manifest.video.height as u32),
        log,
        shape_model,
        deformation,
        manifest,
        folder,
        _dir: dir,
    }
}

impl Case {
    pub fn video(&self) -> PathBuf {
        self.folder.join(&self.manifest.video.path)
    }

    pub fn inputs<'a>(
        &'a self,
        calibration: &'a CameraCalibration,
        tip: &'a str,
    ) -> RegistrationInputs<'a> {
        RegistrationInputs {
            calibration,
            fg_to_ct: self.fiducials.register().unwrap().from_to,
            log: &self.log,
            tip_tool: tip,
            reference_tool: Some(&self.manifest.em.reference_tool),
            clock_offset_s: carina_core::em::starting_together(&self.log, &self.times),
            shape_model: &self.shape_model,
            deformation: &self.deformation,
            frame_times: &self.times,
            field_order: FieldOrder::TopFirst,
        }
    }

    pub fn register(
        &self,
        inputs: &RegistrationInputs<'_>,
        options: &RegistrationOptions,
    ) -> Result<VideoRegistration, RegistrationError> {
        let mut frames = carina_core::video::frame_stream(
            &self.video(),
            &self.times,
            options.frames.start,
            options.frames.end,
            self.size,
        )
        .unwrap();
        register_video(inputs, &mut frames, options, &Progress::none())
    }

    /// The first 40 frames registered by every mode, and the place of the first field whose image told the roll
    /// (its sensor unflagged); the fields before it take the roll carried back from it.
    pub fn register_from_start(
        &self,
        inputs: &RegistrationInputs<'_>,
    ) -> (VideoRegistration, usize) {
        let options = RegistrationOptions {
            frames: 0..40,
            ..Default::default()
        };
        let registration = self.register(inputs, &options).unwrap();
        let first_told = registration
            .fields
            .iter()
            .position(|f| {
                !f.em_flagged
                    && f.pose(Mode::Roll)
                        .is_some_and(|p| p.status == PoseStatus::Registered)
            })
            .unwrap_or(registration.fields.len());
        (registration, first_told)
    }
}
