//! pq-space: the airway wall's surface gradients `p = ∂Z/∂X`, `q = ∂Z/∂Y` per pixel (normal ∝ (p, q, −1) in the
//! camera frame), from the video by shape from shading and from a render by its normals.
//!
//! Shape from shading under the bronchoscope's own constraints (Deligianni et al. 2003): a point light at the
//! lens, a Lambertian wall, 1/r² falloff and a locally planar patch give, at normalised image point (x, y), the
//! irradiance `E ∝ (1 − p x − q y)³ / (1 + x² + y²)^{3/2}` up to the albedo and the light's strength. With
//! `R_x = ∂ ln E / ∂x + 3x / (1 + x² + y²)` (and `R_y` alike) the patch's gradients are, in closed form,
//! `p = −R_x / (3 − x R_x − y R_y)`, `q = −R_y / (3 − x R_x − y R_y)`: independent of albedo and exposure, which is
//! why the video's automatic gain does not matter. A lens whose brightness falls off as `cos^m` of the angle off
//! its axis adds `m x / (1 + x² + y²)` to `R_x`; it is divided out first.
//!
//! The derivation assumes what real frames break, so every pixel carries a reliability weight: zero outside the
//! lens's view and where the sensor clipped; low on specular highlights and bubbles (whiter than the mucosa:
//! specular light keeps the lamp's colour, diffuse light takes the tissue's), in the dark far lumen (too little
//! light for a gradient above the noise), and where the closed form is ill-conditioned (a small denominator:
//! occluding edges and depth steps).

use nalgebra::Vector3;
use rayon::prelude::*;

use super::field_quality::{FieldQuality, QualityLimits};
use super::video_field::VideoField;
use crate::render::Render;

/// The settings of shape from shading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShadingModel {
    /// The lens's brightness falloff exponent m (cos^m of the angle off the optical axis), divided out.
    pub falloff_exponent: f64,
    /// The Gaussian smoothing of ln E before its gradient, in pixels of the working image.
    pub smoothing_px: f64,
    /// Below this encoded level (0–1, the video's own scale) a pixel is too dark to shade; weight rises to 1 by
    /// twice it.
    pub dark_level: f64,
    /// A pixel whiter than the frame's median chroma by this much (in g/r) is taken as specular.
    pub specular_whiteness: f64,
    /// When the field as a whole is refused.
    pub limits: QualityLimits,
}

impl Default for ShadingModel {
    fn default() -> Self {
        Self {
            falloff_exponent: 2.0,
            smoothing_px: 1.5,
            dark_level: 0.12,
            specular_whiteness: 0.12,
            limits: QualityLimits::default(),
        }
    }
}

/// Surface orientation per pixel of an undistorted image, with how much each is to be trusted (0–1).
///
/// pq-space proper (`p = −n_x / n_z`, `q = −n_y / n_z`) is unbounded where a wall runs parallel to the view, as an
/// airway's walls do when seen down its lumen, so the field keeps the unit normal itself (camera frame, facing
/// the camera) and gives p and q from it.
#[derive(Debug, Clone, PartialEq)]
pub struct PqField {
    pub width: usize,
    pub height: usize,
    pub normal: Vec<[f32; 3]>,
    pub weight: Vec<f32>,
}

impl PqField {
    /// A field of `width` × `height` with no weight anywhere.
    pub fn empty(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            normal: vec![[0.0, 0.0, -1.0]; width * height],
            weight: vec![0.0; width * height],
        }
    }

    /// The normals of a render; weight 1 where a surface is seen facing the camera, 0 elsewhere.
    pub fn of_render(render: &Render) -> Self {
        let mut field = Self::empty(render.width, render.height);
        for (k, (normal, &seen)) in render.normal.iter().zip(&render.seen).enumerate() {
            if seen && normal.z <= 0.0 {
                field.normal[k] = [normal.x as f32, normal.y as f32, normal.z as f32];
                field.weight[k] = 1.0;
            }
        }
        field
    }

    /// Pixel `k`'s unit normal.
    pub fn normal(&self, k: usize) -> Vector3<f64> {
        let [x, y, z] = self.normal[k];
        Vector3::new(f64::from(x), f64::from(y), f64::from(z))
    }

    /// Pixel `k`'s gradients (p, q), or none where the wall is seen edge on.
    pub fn pq(&self, k: usize) -> Option<(f64, f64)> {
        let n = self.normal(k);
        (n.z.abs() > 1e-6).then(|| (-n.x / n.z, -n.y / n.z))
    }

    /// The weighted fraction of the image's pixels.
    pub fn mean_weight(&self) -> f64 {
        self.weight.iter().map(|&w| f64::from(w)).sum::<f64>() / self.weight.len().max(1) as f64
    }
}

/// The unit normal ∝ (p, q, −1), facing a camera that looks along +z.
pub fn normal_of(p: f64, q: f64) -> Vector3<f64> {
    Vector3::new(p, q, -1.0) / (1.0 + p * p + q * q).sqrt()
}

/// A video field's pq-space and whether it can be registered.
#[derive(Debug, Clone, PartialEq)]
pub struct ShadedField {
    pub pq: PqField,
    pub quality: FieldQuality,
}

/// pq-space of a video field by shape from shading, on the field's own pinhole image, with the field's quality.
pub fn pq_from_video(field: &VideoField, model: &ShadingModel) -> ShadedField {
    let (width, height) = (field.width(), field.height());
    let camera = field.camera;
    let n = width * height;
    // The red channel: the mucosa's vessels and splashes change its albedo least, and blood absorbs the others.
    let usable: Vec<bool> = (0..n)
        .map(|k| field.in_view[k] && !field.saturated[k] && field.rgb[k][0] > 1e-6)
        .collect();
    // Whiteness as green over red, each channel smoothed first: the video's noise and its halved colour
    // resolution make a single pixel's chroma unreliable.
    let chroma: Vec<f32> = {
        let channel = |c: usize| -> Vec<f64> {
            let values: Vec<f64> = field.rgb.iter().map(|v| f64::from(v[c])).collect();
            gaussian(&values, width, height, model.smoothing_px)
        };
        let (red, green) = (channel(0), channel(1));
        red.iter()
            .zip(&green)
            .map(|(r, g)| if *r > 1e-6 { (g / r) as f32 } else { 0.0 })
            .collect()
    };
    let typical_chroma = median(
        (0..n)
            .filter(|&k| usable[k])
            .map(|k| f64::from(chroma[k]))
            .collect(),
    ) as f32;
    let whiter: Vec<f64> = chroma
        .iter()
        .map(|&c| f64::from(c - typical_chroma))
        .collect();
    // Specular light and bubbles: clipped, or whiter than the mucosa.
    let white_or_clipped: Vec<bool> = (0..n)
        .map(|k| field.saturated[k] || (usable[k] && whiter[k] > model.specular_whiteness))
        .collect();
    // ln E with the lens's falloff divided out, smoothed over the usable pixels only.
    let log_e: Vec<f64> = (0..n)
        .map(|k| {
            if !usable[k] {
                return 0.0;
            }
            let ray = camera.ray(k % width, k / width);
            let r2 = ray.x * ray.x + ray.y * ray.y;
            f64::from(field.rgb[k][0]).ln() + 0.5 * model.falloff_exponent * (1.0 + r2).ln()
        })
        .collect();
    let mask: Vec<f64> = usable.iter().map(|&u| f64::from(u8::from(u))).collect();
    let (smooth_log, smooth_mask) =
        masked_gaussian(&log_e, &mask, width, height, model.smoothing_px);
    let mut out = PqField::empty(width, height);
    out.normal
        .par_chunks_mut(width)
        .zip(out.weight.par_chunks_mut(width))
        .enumerate()
        .for_each(|(j, (n_row, w_row))| {
            if j == 0 || j + 1 >= height {
                return;
            }
            for i in 1..width.saturating_sub(1) {
                let k = j * width + i;
                let around = [k, k - 1, k + 1, k - width, k + width];
                if around.iter().any(|&a| !usable[a] || smooth_mask[a] < 0.5) {
                    continue;
                }
                // Gradients per unit of normalised image coordinate.
                let ex = (smooth_log[k + 1] - smooth_log[k - 1]) * 0.5 * camera.fx;
                let ey = (smooth_log[k + width] - smooth_log[k - width]) * 0.5 * camera.fy;
                let ray = camera.ray(i, j);
                let (x, y) = (ray.x, ray.y);
                let r = 3.0 / (1.0 + x * x + y * y);
                let (rx, ry) = (ex + r * x, ey + r * y);
                // n ∝ (p, q, −1) ∝ −(R_x, R_y, 3 − x R_x − y R_y). The last term is 3 / (1 − p x − q y) on a
                // plane the camera sees, so never negative; it is 0 for a wall parallel to the view (an airway
                // seen down its axis), where p and q are infinite but the normal is not.
                let denominator = (3.0 - x * rx - y * ry).max(0.0);
                let Some(normal) = Vector3::new(-rx, -ry, -denominator).try_normalize(1e-12) else {
                    continue;
                };
                // Reliability: bright enough (on the video's encoded scale, where its noise is even), not
                // specular, and inside the usable part of the view.
                let encoded = f64::from(field.rgb[k][0]).powf(1.0 / field.gamma);
                let lit = smoothstep(model.dark_level, 2.0 * model.dark_level, encoded);
                let diffuse = 1.0
                    - smoothstep(
                        0.5 * model.specular_whiteness,
                        model.specular_whiteness,
                        whiter[k],
                    );
                let coverage = smoothstep(0.5, 0.9, smooth_mask[k]);
                n_row[i] = [normal.x as f32, normal.y as f32, normal.z as f32];
                w_row[i] = (lit * diffuse * coverage) as f32;
            }
        });
    // A highlight's neighbourhood is unreliable too: its falloff bends the shading around it.
    let specular_halo = gaussian(
        &white_or_clipped
            .iter()
            .map(|&w| f64::from(u8::from(w)))
            .collect::<Vec<_>>(),
        width,
        height,
        model.smoothing_px * 1.5,
    );
    for (w, halo) in out.weight.iter_mut().zip(&specular_halo) {
        *w *= (1.0 - 4.0 * halo).clamp(0.0, 1.0) as f32;
    }
    // The field's quality, over the pixels the lens sees.
    let seen = field.in_view.iter().filter(|&&v| v).count().max(1) as f64;
    let fraction = |flag: &dyn Fn(usize) -> bool| {
        (0..n).filter(|&k| field.in_view[k] && flag(k)).count() as f64 / seen
    };
    let saturated = fraction(&|k| field.saturated[k]);
    let specular = fraction(&|k| white_or_clipped[k]);
    let weighted = out.weight.iter().map(|&w| f64::from(w)).sum::<f64>() / seen;
    // Fine detail: how far ln E departs from itself smoothed a little more, where the field is lit.
    let sharpness = {
        let (coarse, _) = masked_gaussian(&log_e, &mask, width, height, 2.0);
        median(
            (0..n)
                .filter(|&k| usable[k] && smooth_mask[k] > 0.99 && out.weight[k] > 0.5)
                .map(|k| (log_e[k] - coarse[k]).abs())
                .collect(),
        )
    };
    ShadedField {
        pq: out,
        quality: FieldQuality::judge(saturated, specular, sharpness, weighted, &model.limits),
    }
}

/// The middle value (the upper of the two middle ones), or 0 for none.
fn median(mut values: Vec<f64>) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let mid = values.len() / 2;
    *values.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// A normalised convolution: `values` smoothed over the pixels where `mask` is 1 only, so that what lies outside
/// it (the black beyond the image circle, clipped highlights) does not bleed in; with the smoothed mask.
fn masked_gaussian(
    values: &[f64],
    mask: &[f64],
    width: usize,
    height: usize,
    sigma: f64,
) -> (Vec<f64>, Vec<f64>) {
    let masked: Vec<f64> = values.iter().zip(mask).map(|(v, m)| v * m).collect();
    let blurred = gaussian(&masked, width, height, sigma);
    let weights = gaussian(mask, width, height, sigma);
    let smoothed = blurred
        .iter()
        .zip(&weights)
        .map(|(b, w)| if *w > 1e-6 { b / w } else { 0.0 })
        .collect();
    (smoothed, weights)
}

fn smoothstep(from: f64, to: f64, x: f64) -> f64 {
    let t = ((x - from) / (to - from)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// A separable Gaussian blur of σ pixels, edges clamped.
fn gaussian(values: &[f64], width: usize, height: usize, sigma: f64) -> Vec<f64> {
    if sigma <= 0.0 {
        return values.to_vec();
    }
    let radius = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f64> = {
        let k: Vec<f64> = (-radius..=radius)
            .map(|d| (-(d * d) as f64 / (2.0 * sigma * sigma)).exp())
            .collect();
        let sum: f64 = k.iter().sum();
        k.into_iter().map(|v| v / sum).collect()
    };
    let (w, h) = (width as isize, height as isize);
    // Along the rows: each row edge-padded once, each pixel a dot product with the kernel.
    let mut rows = vec![0.0; values.len()];
    rows.par_chunks_mut(width)
        .zip(values.par_chunks(width))
        .for_each(|(out, row)| {
            let padded: Vec<f64> = (-radius..w + radius)
                .map(|i| row[i.clamp(0, w - 1) as usize])
                .collect();
            for (i, o) in out.iter_mut().enumerate() {
                *o = padded[i..].iter().zip(&kernel).map(|(v, k)| k * v).sum();
            }
        });
    // Along the columns: each output row the kernel's weighted sum of whole rows, which vectorises.
    let mut out = vec![0.0; values.len()];
    out.par_chunks_mut(width).enumerate().for_each(|(j, out)| {
        for (t, k) in kernel.iter().enumerate() {
            let from = (j as isize + t as isize - radius).clamp(0, h - 1) as usize * width;
            for (o, v) in out.iter_mut().zip(&rows[from..from + width]) {
                *o += k * v;
            }
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::Pinhole;

    /// A video field of a Lambertian plane `Z = z0 + p X + q Y` under the lens's light, the lens's falloff
    /// included, encoded with gamma 2.2.
    fn plane_field(p: f64, q: f64, z0: f64, falloff: f64) -> VideoField {
        let camera = Pinhole::centred(64, 48, 40.0);
        let n = 64 * 48;
        let mut rgb = vec![[0f32; 3]; n];
        let normal = normal_of(p, q);
        for (k, c) in rgb.iter_mut().enumerate() {
            let ray = camera.ray(k % 64, k / 64);
            let z = z0 / (1.0 - p * ray.x - q * ray.y);
            let point = ray * z;
            let r = point.norm();
            let cos = -normal.dot(&(point / r));
            let e = 30.0 * cos / (r * r) * (ray.z / ray.norm()).powf(falloff);
            // Through the encoding and back, as a camera would store it.
            let encoded = (255.0 * e.powf(1.0 / 2.2)).round().clamp(0.0, 255.0) / 255.0;
            let linear = encoded.powf(2.2) as f32;
            *c = [linear, 0.5 * linear, 0.45 * linear];
        }
        VideoField {
            camera,
            rgb,
            in_view: vec![true; n],
            saturated: vec![false; n],
            gamma: 2.2,
        }
    }

    #[test]
    fn a_lit_plane_gives_back_its_gradients() {
        for (p, q) in [(0.0, 0.0), (0.4, -0.2), (-0.7, 0.5)] {
            let field = plane_field(p, q, 12.0, 2.0);
            let pq = pq_from_video(&field, &ShadingModel::default()).pq;
            let truth = normal_of(p, q);
            let mut angles: Vec<f64> = (0..pq.weight.len())
                .filter(|&k| pq.weight[k] > 0.5)
                .map(|k| {
                    pq.normal(k)
                        .dot(&truth)
                        .clamp(-1.0, 1.0)
                        .acos()
                        .to_degrees()
                })
                .collect();
            assert!(angles.len() > 1000, "{} weighted pixels", angles.len());
            angles.sort_by(f64::total_cmp);
            let median = angles[angles.len() / 2];
            assert!(median < 1.0, "plane ({p}, {q}): median {median:.2}°");
        }
        // Ignoring the lens's falloff bends the estimate: the model's exponent matters.
        let field = plane_field(0.0, 0.0, 12.0, 2.0);
        let model = ShadingModel {
            falloff_exponent: 0.0,
            ..Default::default()
        };
        let pq = pq_from_video(&field, &model).pq;
        let corner = 5 * 64 + 5;
        assert!(pq.normal(corner).dot(&Vector3::new(0.0, 0.0, -1.0)) < 0.995);
    }

    #[test]
    fn any_frame_gives_a_field_and_a_verdict_without_failing() {
        use crate::camera::CameraCalibration;
        use crate::registration::{FieldParity, SensorResponse};
        use image::RgbImage;
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let noise = RgbImage::from_fn(97, 61, |_, _| image::Rgb(rng.random()));
        let frames = [
            RgbImage::new(0, 0),
            RgbImage::new(1, 1),
            RgbImage::new(2, 3),
            RgbImage::new(720, 576),
            RgbImage::from_pixel(64, 48, image::Rgb([255; 3])),
            noise,
        ];
        // A calibration made for another size, and a degenerate one.
        let calibrations = [
            CameraCalibration::pinhole([720, 576], [400.0, 400.0], [359.5, 287.5]),
            CameraCalibration::pinhole([0, 0], [0.0, 0.0], [0.0, 0.0]),
        ];
        for frame in &frames {
            for calibration in &calibrations {
                for parity in [FieldParity::Top, FieldParity::Bottom, FieldParity::Whole] {
                    let field = VideoField::from_frame(
                        frame,
                        parity,
                        calibration,
                        40,
                        &SensorResponse::default(),
                    );
                    let shaded = pq_from_video(&field, &ShadingModel::default());
                    assert!(shaded
                        .pq
                        .weight
                        .iter()
                        .all(|w| w.is_finite() && (0.0..=1.0).contains(w)));
                    assert!(shaded.pq.normal.iter().flatten().all(|v| v.is_finite()));
                    // Black, white or noise: nothing to register.
                    assert!(shaded.quality.refusal.is_some(), "{:?}", shaded.quality);
                }
            }
        }
    }

    #[test]
    fn whiter_highlights_and_the_dark_are_not_trusted() {
        let mut field = plane_field(0.1, 0.1, 12.0, 2.0);
        // A white highlight in the middle; a dark corner.
        for j in 20..28 {
            for i in 28..36 {
                field.rgb[j * 64 + i] = [0.9, 0.85, 0.85];
            }
        }
        for j in 0..12 {
            for i in 0..12 {
                let c = &mut field.rgb[j * 64 + i];
                *c = c.map(|v| v * 0.001);
            }
        }
        let pq = pq_from_video(&field, &ShadingModel::default()).pq;
        assert_eq!(pq.weight[24 * 64 + 32], 0.0);
        assert!(pq.weight[6 * 64 + 6] < 0.05);
        assert!(pq.weight[40 * 64 + 50] > 0.9);
    }
}
