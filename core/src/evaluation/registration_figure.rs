//! The picture of the paper's Fig. 2: for a few video fields, the field itself (undistorted, as the
//! registration sees it) beside the virtual bronchoscope's view at the pose each evaluation mode gave it, the
//! airway deformed to the field's b₁ where the mode deforms it. Where the truth is known (the phantom), the view at
//! the true pose comes second, so that each mode's view can be read against what it should have been.

use image::{Rgb, RgbImage};
use nalgebra::Isometry3;

use crate::camera::CameraCalibration;
use crate::model_files::DeformationFile;
use crate::registration::video_field::{SensorResponse, VideoField};
use crate::registration::video_registration::{
    AirwayAtBreath, FieldRegistration, Mode, PoseStatus,
};
use crate::render::{LensLight, Pinhole, RenderScene};

/// One row of the figure: a field's frame as decoded, its registration and, where known, its true pose.
pub struct FigureRow<'a> {
    pub frame: &'a RgbImage,
    pub registration: &'a FieldRegistration,
    pub truth: Option<Isometry3<f64>>,
}

const GAP: u32 = 4;
const BACKGROUND: Rgb<u8> = Rgb([24, 24, 24]);
/// Where a mode has no pose for the field (no EM sample): a dark red panel rather than a missing one.
const NO_POSE: Rgb<u8> = Rgb([70, 20, 20]);

/// The fields to show: `count` spread evenly over those every mode registered, on an image it could use and
/// an EM reading the tracker trusts.
pub fn figure_fields(fields: &[FieldRegistration], count: usize) -> Vec<usize> {
    let usable: Vec<usize> = fields
        .iter()
        .enumerate()
        .filter(|(_, f)| {
            !f.poses.is_empty()
                && f.poses
                    .iter()
                    .all(|p| p.pose.is_some() && p.status == PoseStatus::Registered)
                && f.quality.as_ref().is_none_or(|q| q.refusal.is_none())
                && !f.em_flagged
        })
        .map(|(n, _)| n)
        .collect();
    if usable.is_empty() || count == 0 {
        return Vec::new();
    }
    let count = count.min(usable.len());
    (0..count)
        .map(|k| usable[(k * 2 + 1) * usable.len() / (2 * count)])
        .collect()
}

/// The figure: one row per field, columns the video field, the view at the truth (where given) and the view in
/// each of `modes`; every panel `panel_width` wide with the video's aspect.
pub fn registration_figure(
    rows: &[FigureRow<'_>],
    calibration: &CameraCalibration,
    deformation: &DeformationFile,
    modes: &[Mode],
    panel_width: usize,
) -> RgbImage {
    let width = panel_width.max(16);
    let [cw, ch] = calibration.image_size;
    // A field is half the frame's rows but the same picture: shown at the frame's aspect.
    let height = ((width as f64) * f64::from(ch) / f64::from(cw.max(1)))
        .round()
        .max(1.0) as usize;
    let camera = Pinhole::of_calibration(calibration, width, height);
    let with_truth = rows.iter().any(|r| r.truth.is_some());
    let columns = 1 + usize::from(with_truth) + modes.len();
    let (pw, ph) = (width as u32, height as u32);
    let mut out = RgbImage::from_pixel(
        GAP + columns as u32 * (pw + GAP),
        GAP + rows.len() as u32 * (ph + GAP),
        BACKGROUND,
    );
    let airway = AirwayAtBreath::new(deformation);
    let mut scene = RenderScene::new(deformation.deform(&[]));
    let mut scene_b1: Option<Option<f64>> = None;
    for (r, row) in rows.iter().enumerate() {
        let y0 = GAP + r as u32 * (ph + GAP);
        let field = VideoField::from_frame(
            row.frame,
            row.registration.field,
            calibration,
            width,
            &SensorResponse::default(),
        );
        // The renders' light is in arbitrary units: each is exposed to the field's mean brightness, as the
        // camera's own exposure control does.
        let (sum, count) = field
            .rgb
            .iter()
            .zip(&field.in_view)
            .filter(|(_, seen)| **seen)
            .fold((0.0, 0usize), |(s, n), (c, _)| {
                (s + f64::from(c[0] + c[1] + c[2]) / 3.0, n + 1)
            });
        let brightness = sum / count.max(1) as f64;
        let video: Vec<[u8; 3]> = field
            .rgb
            .iter()
            .map(|c| c.map(|v| display(f64::from(v), field.gamma)))
            .collect();
        paste(&mut out, GAP, y0, width, &video);
        let mut column = 1u32;
        let mut view = |out: &mut RgbImage, pose: Option<Isometry3<f64>>, b1: Option<f64>| {
            let x0 = GAP + column * (pw + GAP);
            column += 1;
            let Some(pose) = pose else {
                paste(out, x0, y0, width, &vec![NO_POSE.0; width * height]);
                return;
            };
            if scene_b1 != Some(b1) && airway.deform(&mut scene, b1).is_ok() {
                scene_b1 = Some(b1);
            }
            let render = scene.render(&camera, &pose, &LensLight::default(), 200.0);
            let seen = render.seen.iter().filter(|s| **s).count().max(1);
            let mean = render.shading.iter().sum::<f64>() / seen as f64;
            let exposure = if mean > 0.0 { brightness / mean } else { 1.0 };
            let grey: Vec<[u8; 3]> = render
                .shading
                .iter()
                .map(|&s| [display(s * exposure, field.gamma); 3])
                .collect();
            paste(out, x0, y0, width, &grey);
        };
        let b1 = Some(row.registration.b1);
        if with_truth {
            view(&mut out, row.truth, b1);
        }
        for &mode in modes {
            let pose = row.registration.pose(mode).and_then(|p| p.pose);
            view(&mut out, pose, mode.deforms().then_some(b1).flatten());
        }
    }
    out
}

/// Linear light, 0–1, to an 8-bit display value through the video's gamma.
fn display(linear: f64, gamma: f64) -> u8 {
    (255.0 * linear.clamp(0.0, 1.0).powf(1.0 / gamma)).round() as u8
}

fn paste(out: &mut RgbImage, x0: u32, y0: u32, width: usize, pixels: &[[u8; 3]]) {
    for (n, p) in pixels.iter().enumerate() {
        let (i, j) = ((n % width) as u32, (n / width) as u32);
        out.put_pixel(x0 + i, y0 + j, Rgb(*p));
    }
}
