//! One instant of the bronchoscope's video as the registration sees it: a field of an interlaced frame (or the
//! whole of a progressive one), the lens's distortion removed, resampled onto a small undistorted pinhole image,
//! in linear light.
//!
//! A PAL frame holds two fields exposed 20 ms apart from two poses, so each field is its own observation: its
//! rows are taken alone, and the vertical interpolation runs between rows of the same field only. The
//! undistortion and the resampling are one lookup per output pixel (2 × 2 samples averaged, so that the
//! downsampling does not alias the mucosa's texture).

use image::RgbImage;
use nalgebra::Vector2;
use rayon::prelude::*;

use crate::camera::CameraCalibration;
use crate::render::Pinhole;

/// Which rows of a frame were exposed at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FieldParity {
    /// The even rows (0, 2, …): first in time in PAL.
    Top,
    /// The odd rows.
    Bottom,
    /// Every row: a progressive frame.
    Whole,
}

impl FieldParity {
    pub fn name(self) -> &'static str {
        match self {
            FieldParity::Top => "top",
            FieldParity::Bottom => "bottom",
            FieldParity::Whole => "whole",
        }
    }

    pub fn parse(text: &str) -> Option<Self> {
        [Self::Top, Self::Bottom, Self::Whole]
            .into_iter()
            .find(|f| f.name() == text)
    }
}

/// How the camera's pixel values relate to the light that reached the sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorResponse {
    /// The video's encoding gamma: linear light is `(value / 255)^gamma`.
    pub gamma: f64,
    /// Values at or above this (0–255) in any channel are clipped by the sensor.
    pub saturation: u8,
}

impl Default for SensorResponse {
    /// sRGB-like video (gamma 2.2), clipping near full scale.
    fn default() -> Self {
        Self {
            gamma: 2.2,
            saturation: 250,
        }
    }
}

/// Samples of one field of a frame at undistorted image-plane points (x/z, y/z of the ray): through the lens's
/// distortion onto the frame, bilinear between the field's own rows, in linear light.
pub struct FieldSampler<'a> {
    raw: &'a [u8],
    calibration: &'a CameraCalibration,
    response: &'a SensorResponse,
    linear: Vec<f32>,
    size: (usize, usize),
    /// The calibration's image to the frame's, per axis.
    scale: (f64, f64),
    first_row: usize,
    row_step: usize,
    field_rows: usize,
}

impl<'a> FieldSampler<'a> {
    /// `None` where the field has fewer than two rows or columns to interpolate between.
    pub fn new(
        frame: &'a RgbImage,
        parity: FieldParity,
        calibration: &'a CameraCalibration,
        response: &'a SensorResponse,
    ) -> Option<Self> {
        let (fw, fh) = (frame.width() as usize, frame.height() as usize);
        let (first_row, row_step) = match parity {
            FieldParity::Top => (0usize, 2usize),
            FieldParity::Bottom => (1, 2),
            FieldParity::Whole => (0, 1),
        };
        let field_rows = (fh.saturating_sub(first_row)).div_ceil(row_step);
        if fw < 2 || field_rows < 2 {
            return None;
        }
        Some(Self {
            raw: frame.as_raw(),
            calibration,
            response,
            linear: (0..=255u32)
                .map(|v| (f64::from(v) / 255.0).powf(response.gamma) as f32)
                .collect(),
            size: (fw, fh),
            scale: (
                fw as f64 / f64::from(calibration.image_size[0].max(1)),
                fh as f64 / f64::from(calibration.image_size[1].max(1)),
            ),
            first_row,
            row_step,
            field_rows,
        })
    }

    /// The linear RGB the lens saw along the ray through `ideal`, and whether the sensor clipped any of it;
    /// `None` outside the frame.
    pub fn at(&self, ideal: Vector2<f64>) -> Option<([f32; 3], bool)> {
        self.position(ideal).map(|at| self.at_position(at))
    }

    /// Where the ray through `ideal` meets the frame: its column and its row within the field; `None` outside.
    /// The same for every frame of a video's size and field order, so it can be looked up once.
    pub fn position(&self, ideal: Vector2<f64>) -> Option<(f64, f64)> {
        let c = self.calibration;
        let (sx, sy) = self.scale;
        let d = c.lens.distort(ideal);
        let x = (c.fx * d.x + c.skew * d.y + c.cx) * sx + 0.5 * (sx - 1.0);
        let y = (c.fy * d.y + c.cy) * sy + 0.5 * (sy - 1.0);
        let k = (y - self.first_row as f64) / self.row_step as f64;
        let fw = self.size.0;
        (x >= 0.0 && k >= 0.0 && x <= (fw - 1) as f64 && k <= (self.field_rows - 1) as f64)
            .then_some((x, k))
    }

    /// The field's linear RGB at a `position` in it, bilinear between the field's own rows, and whether the
    /// sensor clipped any of it.
    pub fn at_position(&self, (x, k): (f64, f64)) -> ([f32; 3], bool) {
        let fw = self.size.0;
        // Truncation is the floor here (both are at least 0), without the library call.
        let (x0, k0) = (x as usize, k as usize);
        let (x1, k1) = ((x0 + 1).min(fw - 1), (k0 + 1).min(self.field_rows - 1));
        let (ax, ak) = ((x - x0 as f64) as f32, (k - k0 as f64) as f32);
        let mut out = [0f32; 3];
        let mut clipped = false;
        for (kk, wk) in [(k0, 1.0 - ak), (k1, ak)] {
            let row = self.first_row + kk * self.row_step;
            for (xx, wx) in [(x0, 1.0 - ax), (x1, ax)] {
                let at = 3 * (row * fw + xx);
                for (c, o) in out.iter_mut().enumerate() {
                    let v = self.raw[at + c];
                    clipped |= v >= self.response.saturation && wk * wx > 0.0;
                    *o += wk * wx * self.linear[usize::from(v)];
                }
            }
        }
        (out, clipped)
    }
}

/// An undistorted, linear-light image of one field.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoField {
    /// The undistorted pinhole camera the image is sampled for (the calibration's intrinsics scaled to it).
    pub camera: Pinhole,
    /// Linear RGB, 0–1, row-major.
    pub rgb: Vec<[f32; 3]>,
    /// Whether the lens saw this pixel at all (inside the image circle and the frame).
    pub in_view: Vec<bool>,
    /// Whether any sample behind this pixel was clipped by the sensor.
    pub saturated: Vec<bool>,
    /// The encoding gamma the linear values were decoded with.
    pub gamma: f64,
}

/// Where each pixel of an undistorted field image samples its frame: the lens's distortion worked out once for
/// frames of one size and field order, rather than for every field (four rays a pixel through the lens model).
#[derive(Debug, Clone, PartialEq)]
pub struct FieldLayout {
    pub camera: Pinhole,
    parity: FieldParity,
    size: (u32, u32),
    /// Four samples a pixel (2 × 2 across it), each its column and row within the field; `None` outside the frame.
    samples: Vec<[Option<(f64, f64)>; 4]>,
}

impl FieldLayout {
    /// The layout of field `parity` of frames the size of `frame`, through `calibration` (made at the frame's size
    /// or scaled to it), on an undistorted image `width` pixels wide with the frame's aspect ratio.
    pub fn new(
        frame: &RgbImage,
        parity: FieldParity,
        calibration: &CameraCalibration,
        width: usize,
    ) -> Self {
        let (fw, fh) = (frame.width() as usize, frame.height() as usize);
        let width = width.max(2);
        let height = ((width * fh) as f64 / fw.max(1) as f64)
            .round()
            .clamp(2.0, 4.0 * width as f64) as usize;
        let camera = Pinhole::of_calibration(calibration, width, height);
        let response = SensorResponse::default();
        let samples = match FieldSampler::new(frame, parity, calibration, &response) {
            Some(sampler) => (0..width * height)
                .into_par_iter()
                .map(|k| {
                    let (i, j) = ((k % width) as f64, (k / width) as f64);
                    [(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)].map(|(di, dj)| {
                        sampler.position(Vector2::new(
                            (i + di - camera.cx) / camera.fx,
                            (j + dj - camera.cy) / camera.fy,
                        ))
                    })
                })
                .collect(),
            // Nothing to interpolate between: a field the lens saw none of.
            None => vec![[None; 4]; width * height],
        };
        Self {
            camera,
            parity,
            size: frame.dimensions(),
            samples,
        }
    }

    /// Whether `frame`'s field `parity` is laid out so.
    pub fn fits(&self, frame: &RgbImage, parity: FieldParity) -> bool {
        self.parity == parity && self.size == frame.dimensions()
    }
}

impl VideoField {
    /// The field `parity` of `frame`, through `calibration` (made at the frame's size or scaled to it), on an
    /// undistorted image `width` pixels wide with the frame's aspect ratio.
    pub fn from_frame(
        frame: &RgbImage,
        parity: FieldParity,
        calibration: &CameraCalibration,
        width: usize,
        response: &SensorResponse,
    ) -> Self {
        let layout = FieldLayout::new(frame, parity, calibration, width);
        Self::from_layout(&layout, frame, calibration, response)
    }

    /// `frame`'s field (the layout's field order) sampled where `layout` says; a frame of another size than the
    /// layout was made for is laid out anew.
    pub fn from_layout(
        layout: &FieldLayout,
        frame: &RgbImage,
        calibration: &CameraCalibration,
        response: &SensorResponse,
    ) -> Self {
        if layout.size != frame.dimensions() {
            let fresh = FieldLayout::new(frame, layout.parity, calibration, layout.camera.width);
            return Self::from_layout(&fresh, frame, calibration, response);
        }
        let camera = layout.camera;
        let (width, n) = (camera.width, camera.width * camera.height);
        let mut rgb = vec![[0f32; 3]; n];
        let mut in_view = vec![false; n];
        let mut saturated = vec![false; n];
        if let Some(sampler) = FieldSampler::new(frame, layout.parity, calibration, response) {
            rgb.par_chunks_mut(width)
                .zip(in_view.par_chunks_mut(width))
                .zip(saturated.par_chunks_mut(width))
                .zip(layout.samples.par_chunks(width))
                .for_each(|(((rgb, in_view), saturated), samples)| {
                    for (i, cell) in samples.iter().enumerate() {
                        // A pixel half outside the lens's circle is dropped rather than darkened.
                        if cell.iter().any(Option::is_none) {
                            continue;
                        }
                        let mut sum = [0f32; 3];
                        let mut clipped = false;
                        for at in cell.iter().flatten() {
                            let (value, clip) = sampler.at_position(*at);
                            for c in 0..3 {
                                sum[c] += value[c];
                            }
                            clipped |= clip;
                        }
                        rgb[i] = sum.map(|s| s / 4.0);
                        in_view[i] = true;
                        saturated[i] = clipped;
                    }
                });
        }
        Self {
            camera,
            rgb,
            in_view,
            saturated,
            gamma: response.gamma,
        }
    }

    pub fn width(&self) -> usize {
        self.camera.width
    }

    pub fn height(&self) -> usize {
        self.camera.height
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::LensModel;

    #[test]
    fn each_field_is_read_from_its_own_rows_and_the_lens_is_undone() {
        // A frame whose even rows are dark and odd rows bright: each field is uniform, and the two differ.
        let mut frame = RgbImage::new(80, 64);
        for (_, y, p) in frame.enumerate_pixels_mut() {
            *p = image::Rgb(if y % 2 == 0 { [64; 3] } else { [192; 3] });
        }
        let calibration = CameraCalibration::pinhole([80, 64], [60.0, 60.0], [39.5, 31.5]);
        let response = SensorResponse::default();
        let top = VideoField::from_frame(&frame, FieldParity::Top, &calibration, 40, &response);
        let bottom =
            VideoField::from_frame(&frame, FieldParity::Bottom, &calibration, 40, &response);
        assert_eq!((top.width(), top.height()), (40, 32));
        let dark = (64.0f64 / 255.0).powf(2.2) as f32;
        let bright = (192.0f64 / 255.0).powf(2.2) as f32;
        let inner = |f: &VideoField| {
            (2..30)
                .flat_map(|j| (2..38).map(move |i| j * 40 + i))
                .map(|n| f.rgb[n][0])
                .collect::<Vec<_>>()
        };
        assert!(inner(&top).iter().all(|v| (v - dark).abs() < 1e-5));
        assert!(inner(&bottom).iter().all(|v| (v - bright).abs() < 1e-5));
        // A dot where a distorting lens images the ray of ideal pixel (30, 20) of the 40-wide field comes back
        // there.
        let lens = CameraCalibration {
            lens: LensModel::RadialTangential {
                k: [-0.3, 0.08, 0.0, 0.0, 0.0, 0.0],
                p: [0.0, 0.0],
            },
            ..calibration.clone()
        };
        let camera = Pinhole::of_calibration(&lens, 40, 32);
        let ideal = Vector2::new(
            (30.0 - camera.cx) / camera.fx,
            (20.0 - camera.cy) / camera.fy,
        );
        let d = lens.lens.distort(ideal);
        let (x, y) = (60.0 * d.x + 39.5, 60.0 * d.y + 31.5);
        let mut dot = RgbImage::new(80, 64);
        for yy in 0..64u32 {
            for xx in 0..80u32 {
                if (f64::from(xx) - x).abs() < 2.5 && (f64::from(yy) - y).abs() < 2.5 {
                    dot.put_pixel(xx, yy, image::Rgb([255; 3]));
                }
            }
        }
        let field = VideoField::from_frame(&dot, FieldParity::Whole, &lens, 40, &response);
        // Its centre, within the half frame pixel (a quarter of the field's) the drawing rounds to.
        let (mut total, mut ci, mut cj) = (0.0, 0.0, 0.0);
        for (k, c) in field.rgb.iter().enumerate() {
            let v = f64::from(c[0]);
            total += v;
            ci += v * (k % 40) as f64;
            cj += v * (k / 40) as f64;
        }
        let (ci, cj) = (ci / total, cj / total);
        assert!(
            (ci - 30.0).abs() < 0.3 && (cj - 20.0).abs() < 0.3,
            "the dot's centre is at ({ci:.2}, {cj:.2})"
        );
        let brightest = (cj.round() * 40.0 + ci.round()) as usize;
        assert!(field.saturated[brightest]);
    }
}
