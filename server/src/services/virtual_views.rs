//! The virtual bronchoscope's view at a registration job's stored pose: the job's shape model deformed to the
//! field's b₁ and rendered from the camera's pose, turned about its view axis by a roll override (what the
//! review's axial-rotation correction asks for as the reviewer drags). Each job's model is decoded and indexed
//! once and kept (moka, a few jobs), so that a render is a refit and a cast, not a rebuild.

use std::sync::{Arc, Mutex};

use carina_core::camera::CameraCalibration;
use carina_core::model_files::shape_model_file::DEFORMATION_FILE;
use carina_core::model_files::{DeformationFile, ShapeModelFile, VersionedJson};
use carina_core::registration::rolled;
use carina_core::registration::video_registration::AirwayAtBreath;
use carina_core::render::{LensLight, Pinhole, RenderScene};
use futures::TryStreamExt;
use moka::future::Cache;
use nalgebra::Isometry3;

use crate::domain::{AssetKind, JobId};
use crate::store::{Asset, BlobStore, JobQueue};

/// One job's model, ready to render.
struct JobScene {
    deformation: DeformationFile,
    calibration: CameraCalibration,
    /// The scene at the b₁ it was last deformed to; renders of one job take turns.
    scene: Mutex<DeformedScene>,
}

#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error("{0}")]
    Inputs(String),
    #[error("storage: {0}")]
    Storage(String),
}

pub struct VirtualViews {
    scenes: Cache<JobId, Arc<JobScene>>,
}

impl Default for VirtualViews {
    fn default() -> Self {
        Self {
            scenes: Cache::builder().max_capacity(4).build(),
        }
    }
}

async fn bytes_of(blobs: &BlobStore, asset: &Asset) -> Result<Vec<u8>, ViewError> {
    let stream = blobs
        .read(&asset.sha256, None)
        .await
        .map_err(|e| ViewError::Storage(e.to_string()))?;
    let chunks: Vec<bytes::Bytes> = stream
        .try_collect()
        .await
        .map_err(|e| ViewError::Storage(e.to_string()))?;
    Ok(chunks.concat())
}

async fn load(
    queue: &dyn JobQueue,
    blobs: &BlobStore,
    decoded: &crate::services::decoded_assets::DecodedAssets,
    job: JobId,
) -> Result<JobScene, ViewError> {
    let inputs = queue
        .job_inputs(job)
        .await
        .map_err(|e| ViewError::Storage(e.to_string()))?;
    let find = |kind: AssetKind, suffix: &str| {
        inputs
            .iter()
            .find(|a| a.kind == kind && a.file_name.as_str().ends_with(suffix))
            .ok_or_else(|| {
                ViewError::Inputs(format!(
                    "job {job} has no {} input named *{suffix}",
                    kind.as_str()
                ))
            })
    };
    let shape = find(AssetKind::ShapeModel, "shape_model.json")?;
    let deformation = find(AssetKind::ShapeModel, DEFORMATION_FILE)?;
    let calibration = find(AssetKind::CameraCalibration, "")?;
    let shape_model =
        ShapeModelFile::from_json(shape.file_name.as_str(), &bytes_of(blobs, shape).await?)
            .map_err(|e| ViewError::Inputs(e.to_string()))?;
    let deformation = DeformationFile::decode(
        deformation.file_name.as_str(),
        &bytes_of(blobs, deformation).await?,
        &shape_model.deformation,
    )
    .map_err(|e| ViewError::Inputs(e.to_string()))?;
    let calibration = decoded
        .calibration(calibration)
        .await
        .map_err(|e| ViewError::Inputs(e.to_string()))?;
    let scene = tokio::task::spawn_blocking(move || {
        let scene = RenderScene::new(deformation.deform(&[]));
        (deformation, scene)
    })
    .await
    .map_err(|e| ViewError::Storage(e.to_string()))?;
    Ok(JobScene {
        deformation: scene.0,
        calibration: (*calibration).clone(),
        scene: Mutex::new((None, scene.1)),
    })
}

impl VirtualViews {
    /// The shaded view (8-bit grey, `width` wide, the calibration's aspect) at `pose` with the airway at `b1`,
    /// turned by `roll_deg` about the view axis, as PNG.
    #[allow(clippy::too_many_arguments)]
    pub async fn render_png(
        &self,
        queue: &dyn JobQueue,
        blobs: &BlobStore,
        decoded: &crate::services::decoded_assets::DecodedAssets,
        job: JobId,
        pose: Isometry3<f64>,
        b1: f64,
        roll_deg: f64,
        width: usize,
    ) -> Result<Vec<u8>, ViewError> {
        let scene = self
            .scenes
            .try_get_with(job, async {
                load(queue, blobs, decoded, job).await.map(Arc::new)
            })
            .await
            .map_err(|e| match &*e {
                ViewError::Inputs(m) => ViewError::Inputs(m.clone()),
                ViewError::Storage(m) => ViewError::Storage(m.clone()),
            })?;
        tokio::task::spawn_blocking(move || render(&scene, pose, b1, roll_deg, width))
            .await
            .map_err(|e| ViewError::Storage(e.to_string()))?
    }
}

/// A scene of the airway, deformed to the b₁ it was last asked for (None: not yet deformed).
pub type DeformedScene = (Option<f64>, RenderScene);

/// The shaded view (8-bit grey with display gamma, `width` wide, the calibration's aspect) at `pose` turned by
/// `roll_deg` about the view axis, the airway of `scene` deformed to `b1` first if it is not there already.
pub fn shaded_view(
    scene: &mut DeformedScene,
    deformation: &DeformationFile,
    calibration: &CameraCalibration,
    pose: &Isometry3<f64>,
    b1: f64,
    roll_deg: f64,
    width: usize,
) -> Result<image::GrayImage, ViewError> {
    let [w, h] = calibration.image_size;
    let height = ((width as f64) * f64::from(h) / f64::from(w.max(1)))
        .round()
        .max(1.0) as usize;
    let camera = Pinhole::of_calibration(calibration, width, height);
    let (at, scene) = scene;
    if *at != Some(b1) {
        AirwayAtBreath::new(deformation)
            .deform(scene, Some(b1))
            .map_err(|e| ViewError::Inputs(e.to_string()))?;
        *at = Some(b1);
    }
    let render = scene.render(
        &camera,
        &rolled(pose, roll_deg),
        &LensLight::default(),
        200.0,
    );
    // Display gamma, as a video processor applies it.
    let grey: Vec<u8> = render
        .shading
        .iter()
        .map(|&s| (255.0 * s.clamp(0.0, 1.0).powf(1.0 / 2.2)).round() as u8)
        .collect();
    image::GrayImage::from_raw(width as u32, height as u32, grey)
        .ok_or_else(|| ViewError::Storage("render size".into()))
}

fn render(
    job: &JobScene,
    pose: Isometry3<f64>,
    b1: f64,
    roll_deg: f64,
    width: usize,
) -> Result<Vec<u8>, ViewError> {
    let image = {
        let mut guard = job
            .scene
            .lock()
            .map_err(|_| ViewError::Storage("a render panicked".into()))?;
        shaded_view(
            &mut guard,
            &job.deformation,
            &job.calibration,
            &pose,
            b1,
            roll_deg,
            width,
        )?
    };
    let mut out = std::io::Cursor::new(Vec::new());
    image
        .write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| ViewError::Storage(e.to_string()))?;
    Ok(out.into_inner())
}
