//! A tracking job's recording for the Rerun viewer, logged field by field as the tracker settles each one (so
//! that a viewer connected to the job's live stream watches it track), on the video's timeline (`video`,
//! seconds) and by field (`field`: 2 × frame, plus 1 for a bottom field): the airway mesh deforming with the
//! model's b₁, the camera at the fused pose (mode f) with its pinhole and the video itself (the file, and the
//! frame each field shows), the particles as points, the virtual bronchoscope's view at the tracked pose, the
//! CT's three planes through the camera (where the job was given a CT), the tracker's spread and the registration's similarity as scalars, and at the end the whole trajectory.
//! Coordinates are the CT's (LPS mm); the camera's axes are OpenCV's (x right, y down, z along the view).

use std::collections::HashMap;
use std::path::Path;
use std::sync::Mutex;

use carina_core::camera::CameraCalibration;
use carina_core::localisation::{CameraTrack, FieldWatch, ParticleCloud, TrackedField};
use carina_core::model_files::DeformationFile;
use carina_core::registration::{FieldParity, Mode, VideoRegistration};
use carina_core::render::RenderScene;
use carina_core::volume::slice::{display_slice, index_at, pixel_at, slice_count, window, Plane};
use carina_core::CtVolume;
use nalgebra::Vector3;
use rerun::sink::LogSink;
use rerun::{
    AssetVideo, EncodedImage, LineStrips3D, Mesh3D, Pinhole, Points2D, Points3D, RecordingStream,
    RecordingStreamBuilder, Scalars, Transform3D, VideoFrameReference, ViewCoordinates,
};

use crate::services::virtual_views::{shaded_view, DeformedScene};

/// The mesh is logged again when the video has moved on this far (s): a breath is some four seconds.
const MESH_EVERY_S: f64 = 0.5;
/// The virtual view is rendered this often (s): five a second show the airway turn, at a few kB each.
const VIEW_EVERY_S: f64 = 0.2;
/// The particles are logged this often (s), at most `MAX_PARTICLES` of them, heaviest first.
const PARTICLES_EVERY_S: f64 = 0.1;
const MAX_PARTICLES: usize = 300;
/// The virtual view's width in the recording (pixels).
const VIEW_WIDTH: usize = 192;
/// The CT's planes through the camera are logged this often (s), in the lung window.
const PLANES_EVERY_S: f64 = 0.5;
const LUNG_WINDOW: (f64, f64) = (-600.0, 1500.0);

fn jpeg(image: &image::GrayImage) -> Result<EncodedImage, String> {
    let mut bytes = std::io::Cursor::new(Vec::new());
    image
        .write_to(&mut bytes, image::ImageFormat::Jpeg)
        .map_err(failed)?;
    Ok(
        EncodedImage::from_file_contents(bytes.into_inner())
            .with_media_type(rerun::MediaType::JPEG),
    )
}

/// The CT's axial, coronal and sagittal planes through `at` (LPS mm), each with the camera's place on it, as the
/// review page shows them (`ct/axial`, `ct/coronal`, `ct/sagittal`).
fn log_planes(rec: &RecordingStream, ct: &CtVolume, at: Vector3<f64>) -> Result<(), String> {
    for (plane, name) in [
        (Plane::Axial, "axial"),
        (Plane::Coronal, "coronal"),
        (Plane::Sagittal, "sagittal"),
    ] {
        let index = index_at(ct, plane, at).clamp(0, slice_count(ct, plane) as i64 - 1);
        let slice = display_slice(ct, plane, index as usize);
        let grey = window(&slice.values, LUNG_WINDOW.0, LUNG_WINDOW.1);
        let image = image::GrayImage::from_raw(slice.width as u32, slice.height as u32, grey)
            .ok_or_else(|| format!("the {name} slice is not {}×{}", slice.width, slice.height))?;
        rec.log(format!("ct/{name}"), &jpeg(&image)?)
            .map_err(failed)?;
        let (x, y) = pixel_at(ct, plane, at);
        rec.log(
            format!("ct/{name}/camera"),
            &Points2D::new([[x as f32, y as f32]])
                .with_radii([3.0f32])
                .with_colors([rerun::Color::from_rgb(255, 200, 0)]),
        )
        .map_err(failed)?;
    }
    Ok(())
}

/// The timeline value of a field: 2 × frame, plus 1 for a bottom field (what the review page moves the
/// viewer's time to).
pub fn field_number(frame: usize, field: FieldParity) -> i64 {
    2 * frame as i64 + i64::from(field == FieldParity::Bottom)
}

/// What the recording shows besides the track.
pub struct TrackScene<'a> {
    /// The video file's bytes (MP4), which the viewer decodes itself.
    pub video: Vec<u8>,
    pub calibration: &'a CameraCalibration,
    pub deformation: &'a DeformationFile,
    /// A CT of the session, whose three planes through the camera are shown as it moves.
    pub ct: Option<&'a CtVolume>,
}

/// The name every tracking job gives its recording.
pub const RECORDING_FILE: &str = "recording.rrd";

/// Per field, what the registration found: b₁ and the refined pose's similarity.
type Registered = HashMap<(usize, FieldParity), (f64, Option<f64>)>;

struct Logged {
    mesh_at: Option<f64>,
    planes_at: Option<f64>,
    view_at: Option<f64>,
    particles_at: Option<f64>,
    scene: DeformedScene,
    /// The first failure to log, reported when the recording is finished.
    error: Option<String>,
}

/// The recording being written (to its file and, where the job has one, its live stream) while the tracker runs.
pub struct TrackRecorder<'a> {
    rec: RecordingStream,
    deformation: &'a DeformationFile,
    calibration: &'a CameraCalibration,
    ct: Option<&'a CtVolume>,
    registered: Registered,
    logged: Mutex<Logged>,
}

fn vertices(mesh: &carina_core::mesh::TriangleMesh) -> Vec<[f32; 3]> {
    mesh.vertices
        .iter()
        .map(|p| [p.x as f32, p.y as f32, p.z as f32])
        .collect()
}

fn failed(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// A tracking job's recording, opened when the job starts (so that a viewer of its live stream is connected
/// before the first field is tracked), before its scene is known.
pub struct TrackRecording {
    rec: RecordingStream,
}

impl TrackRecording {
    /// Opens the recording `recording_id` (the job's, so that a page can name it to the viewer) on its file
    /// `path` and on `live` (a job's gRPC server).
    pub fn open(
        path: &Path,
        live: Option<Box<dyn LogSink>>,
        recording_id: &str,
    ) -> Result<Self, String> {
        let mut sinks: Vec<Box<dyn LogSink>> =
            vec![Box::new(rerun::sink::FileSink::new(path).map_err(failed)?)];
        sinks.extend(live);
        let rec = RecordingStreamBuilder::new("carina_track")
            .recording_id(recording_id)
            .set_sinks(sinks)
            .map_err(failed)?;
        rec.log_static("world", &ViewCoordinates::LBU())
            .map_err(failed)?;
        Ok(Self { rec })
    }

    /// Logs what does not change as the video plays, once the registration is done: the recorder that the
    /// tracker then shows each field to. `registration` gives each field's b₁ and similarity.
    pub fn begin_track<'a>(
        self,
        scene: TrackScene<'a>,
        registration: &VideoRegistration,
    ) -> Result<TrackRecorder<'a>, String> {
        let rec = self.rec;
        let reference = scene.deformation.deform(&[]);
        rec.log_static(
            "world/airway",
            &Mesh3D::new(vertices(&reference))
                .with_triangle_indices(reference.triangles.iter().copied())
                .with_albedo_factor(0xd98c8cff),
        )
        .map_err(failed)?;
        let c = scene.calibration;
        // The video's pinhole, and the virtual view's: the same camera at the view's smaller size.
        let [w, h] = c.image_size;
        let scale = VIEW_WIDTH as f64 / f64::from(w.max(1));
        for (path, s, size) in [
            ("world/camera/image", 1.0, [w as f32, h as f32]),
            (
                "world/camera/virtual",
                scale,
                [
                    VIEW_WIDTH as f32,
                    (f64::from(h) * scale).round().max(1.0) as f32,
                ],
            ),
        ] {
            rec.log_static(
                path,
                &Pinhole::new([
                    [(c.fx * s) as f32, 0.0, 0.0],
                    [0.0, (c.fy * s) as f32, 0.0],
                    [(c.cx * s) as f32, (c.cy * s) as f32, 1.0],
                ])
                .with_resolution(size)
                .with_camera_xyz(rerun::components::ViewCoordinates::RDF),
            )
            .map_err(failed)?;
        }
        rec.log_static(
            "world/camera/image/video",
            &AssetVideo::from_file_contents(scene.video, Some(rerun::MediaType::mp4())),
        )
        .map_err(failed)?;
        let registered = registration
            .fields
            .iter()
            .map(|f| {
                let similarity = f.pose(Mode::Refined).and_then(|p| p.similarity);
                ((f.frame, f.field), (f.b1, similarity))
            })
            .collect();
        Ok(TrackRecorder {
            rec,
            deformation: scene.deformation,
            calibration: scene.calibration,
            ct: scene.ct,
            registered,
            logged: Mutex::new(Logged {
                mesh_at: None,
                planes_at: None,
                view_at: None,
                particles_at: None,
                scene: (None, RenderScene::new(reference)),
                error: None,
            }),
        })
    }
}

impl TrackRecorder<'_> {
    fn log_field(
        &self,
        logged: &mut Logged,
        field: &TrackedField,
        particles: &ParticleCloud,
    ) -> Result<(), String> {
        let rec = &self.rec;
        let due = |at: Option<f64>, every: f64| at.is_none_or(|t| field.time_s - t >= every);
        rec.set_duration_secs("video", field.time_s);
        rec.set_time_sequence("field", field_number(field.frame, field.field));
        let registered = self.registered.get(&(field.frame, field.field)).copied();
        let b1 = registered.map(|(b1, _)| b1);
        if let Some(b1) = b1.filter(|_| due(logged.mesh_at, MESH_EVERY_S)) {
            let deformed = self.deformation.deform(&[b1]);
            rec.log(
                "world/airway",
                &Mesh3D::update_fields().with_vertex_positions(vertices(&deformed)),
            )
            .map_err(failed)?;
            rec.log("tracker/b1", &Scalars::single(b1))
                .map_err(failed)?;
            logged.mesh_at = Some(field.time_s);
        }
        let (t, q) = (field.pose.translation.vector, field.pose.rotation);
        rec.log(
            "world/camera",
            &Transform3D::from_translation_rotation(
                [t.x as f32, t.y as f32, t.z as f32],
                rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32]),
            ),
        )
        .map_err(failed)?;
        rec.log(
            "world/camera/image/video",
            &VideoFrameReference::new(rerun::components::VideoTimestamp::from_secs(field.time_s)),
        )
        .map_err(failed)?;
        if let Some(ct) = self.ct.filter(|_| due(logged.planes_at, PLANES_EVERY_S)) {
            log_planes(rec, ct, field.pose.translation.vector)?;
            logged.planes_at = Some(field.time_s);
        }
        if due(logged.particles_at, PARTICLES_EVERY_S) {
            let mut cloud: Vec<_> = particles.positions().collect();
            cloud.sort_by(|a, b| b.1.total_cmp(&a.1));
            cloud.truncate(MAX_PARTICLES);
            if !cloud.is_empty() {
                let heaviest = cloud[0].1.max(f64::MIN_POSITIVE);
                rec.log(
                    "world/particles",
                    &Points3D::new(
                        cloud
                            .iter()
                            .map(|(p, _)| [p.x as f32, p.y as f32, p.z as f32]),
                    )
                    .with_radii([0.15f32])
                    .with_colors(cloud.iter().map(|(_, w)| {
                        // The heavier the particle, the brighter its yellow.
                        let v = (255.0 * (0.25 + 0.75 * (w / heaviest).sqrt())) as u8;
                        rerun::Color::from_rgb(v, v, 0)
                    })),
                )
                .map_err(failed)?;
            }
            logged.particles_at = Some(field.time_s);
        }
        if let Some(b1) = b1.filter(|_| due(logged.view_at, VIEW_EVERY_S)) {
            let view = shaded_view(
                &mut logged.scene,
                self.deformation,
                self.calibration,
                &field.pose,
                b1,
                0.0,
                VIEW_WIDTH,
            )
            .map_err(failed)?;
            rec.log("world/camera/virtual", &jpeg(&view)?)
                .map_err(failed)?;
            logged.view_at = Some(field.time_s);
        }
        rec.log(
            "tracker/position_spread_mm",
            &Scalars::single(field.position_spread_mm),
        )
        .map_err(failed)?;
        rec.log("tracker/roll_sd_deg", &Scalars::single(field.roll_sd_deg))
            .map_err(failed)?;
        if let Some(s) = registered.and_then(|(_, s)| s) {
            rec.log("registration/similarity", &Scalars::single(s))
                .map_err(failed)?;
        }
        Ok(())
    }

    /// Logs the whole trajectory and writes out what is still buffered; the live stream, if any, ends here.
    pub fn finish(self, track: &CameraTrack) -> Result<(), String> {
        if let Some(error) = self.logged.into_inner().ok().and_then(|l| l.error) {
            return Err(error);
        }
        let trajectory: Vec<[f32; 3]> = track
            .fields
            .iter()
            .map(|f| {
                let t = f.pose.translation.vector;
                [t.x as f32, t.y as f32, t.z as f32]
            })
            .collect();
        self.rec
            .log_static("world/trajectory", &LineStrips3D::new([trajectory]))
            .map_err(failed)?;
        self.rec.flush_blocking().map_err(failed)?;
        Ok(())
    }
}

impl FieldWatch for TrackRecorder<'_> {
    fn field(&self, tracked: &TrackedField, particles: &ParticleCloud) {
        let Ok(mut logged) = self.logged.lock() else {
            return;
        };
        if logged.error.is_some() {
            return;
        }
        if let Err(e) = self.log_field(&mut logged, tracked, particles) {
            logged.error = Some(e);
        }
    }
}
