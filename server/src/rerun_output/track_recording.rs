//! A tracking job's recording for the Rerun viewer, on the video's timeline (`video`, seconds) and by field
//! (`field`): the airway mesh deforming with the model's b₁, the camera's trajectory, the camera at the fused
//! pose (mode f) with its pinhole and the video itself (the file, and the frame each field shows), and the
//! tracker's spread and the registration's similarity as scalars. Coordinates are the CT's (LPS mm); the camera's
//! axes are OpenCV's (x right, y down, z along the view).

use std::path::Path;

use carina_core::camera::CameraCalibration;
use carina_core::localisation::CameraTrack;
use carina_core::model_files::DeformationFile;
use carina_core::registration::VideoRegistration;
use rerun::{
    AssetVideo, LineStrips3D, Mesh3D, Pinhole, RecordingStreamBuilder, Scalars, Transform3D,
    VideoFrameReference, ViewCoordinates,
};

/// The mesh is logged again when the video has moved on this far (s): a breath is some four seconds.
const MESH_EVERY_S: f64 = 0.5;

pub struct TrackRecording<'a> {
    /// The video file's bytes (MP4), which the viewer decodes itself.
    pub video: Vec<u8>,
    pub calibration: &'a CameraCalibration,
    pub registration: &'a VideoRegistration,
    pub track: &'a CameraTrack,
    pub deformation: &'a DeformationFile,
}

fn vertices(mesh: &carina_core::mesh::TriangleMesh) -> Vec<[f32; 3]> {
    mesh.vertices
        .iter()
        .map(|p| [p.x as f32, p.y as f32, p.z as f32])
        .collect()
}

/// Writes the recording to `path`.
pub fn write_track_recording(path: &Path, r: &TrackRecording) -> Result<(), String> {
    let rec = RecordingStreamBuilder::new("carina_track")
        .save(path)
        .map_err(|e| e.to_string())?;
    let fail = |e: rerun::RecordingStreamError| e.to_string();
    rec.log_static("world", &ViewCoordinates::LBU())
        .map_err(fail)?;
    let reference = r.deformation.deform(&[]);
    rec.log_static(
        "world/airway",
        &Mesh3D::new(vertices(&reference))
            .with_triangle_indices(reference.triangles.iter().copied())
            .with_albedo_factor(0xd98c8cff),
    )
    .map_err(fail)?;
    let trajectory: Vec<[f32; 3]> = r
        .track
        .fields
        .iter()
        .map(|f| {
            let t = f.pose.translation.vector;
            [t.x as f32, t.y as f32, t.z as f32]
        })
        .collect();
    rec.log_static("world/trajectory", &LineStrips3D::new([trajectory]))
        .map_err(fail)?;
    let c = r.calibration;
    rec.log_static(
        "world/camera/image",
        &Pinhole::new([
            [c.fx as f32, 0.0, 0.0],
            [0.0, c.fy as f32, 0.0],
            [c.cx as f32, c.cy as f32, 1.0],
        ])
        .with_resolution([c.image_size[0] as f32, c.image_size[1] as f32])
        .with_camera_xyz(rerun::components::ViewCoordinates::RDF),
    )
    .map_err(fail)?;
    rec.log_static(
        "world/camera/image/video",
        &AssetVideo::from_file_contents(r.video.clone(), Some(rerun::MediaType::mp4())),
    )
    .map_err(fail)?;
    let mut mesh_at: Option<f64> = None;
    for (n, field) in r.track.fields.iter().enumerate() {
        rec.set_duration_secs("video", field.time_s);
        rec.set_time_sequence("field", n as i64);
        let registered = r
            .registration
            .fields
            .iter()
            .find(|f| f.frame == field.frame && f.field == field.field);
        if let Some(b1) = registered.map(|f| f.b1) {
            if mesh_at.is_none_or(|t| field.time_s - t >= MESH_EVERY_S) {
                let deformed = r.deformation.deform(&[b1]);
                rec.log(
                    "world/airway",
                    &Mesh3D::update_fields().with_vertex_positions(vertices(&deformed)),
                )
                .map_err(fail)?;
                rec.log("tracker/b1", &Scalars::single(b1)).map_err(fail)?;
                mesh_at = Some(field.time_s);
            }
        }
        let (t, q) = (field.pose.translation.vector, field.pose.rotation);
        rec.log(
            "world/camera",
            &Transform3D::from_translation_rotation(
                [t.x as f32, t.y as f32, t.z as f32],
                rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32]),
            ),
        )
        .map_err(fail)?;
        rec.log(
            "world/camera/image/video",
            &VideoFrameReference::new(rerun::components::VideoTimestamp::from_secs(field.time_s)),
        )
        .map_err(fail)?;
        rec.log(
            "tracker/position_spread_mm",
            &Scalars::single(field.position_spread_mm),
        )
        .map_err(fail)?;
        rec.log("tracker/roll_sd_deg", &Scalars::single(field.roll_sd_deg))
            .map_err(fail)?;
        let similarity = registered
            .and_then(|f| f.pose(carina_core::registration::Mode::Refined))
            .and_then(|p| p.similarity);
        if let Some(s) = similarity {
            rec.log("registration/similarity", &Scalars::single(s))
                .map_err(fail)?;
        }
    }
    rec.flush_blocking().map_err(|e| e.to_string())?;
    Ok(())
}
