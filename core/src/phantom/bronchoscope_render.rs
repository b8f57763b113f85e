//! The phantom's bronchoscope images, rendered on the CPU by sphere tracing the deformed airway: a textured
//! mucosa (procedural Perlin texture, vessels, red splashes) under a point light at the camera with 1/r²
//! falloff, Lambertian plus Blinn–Phong specular reflection, vignetting, the calibrated wide-angle lens (each
//! pixel's ray comes from the calibration's own undistortion, so the image carries its distortion exactly),
//! and sensor noise.

use nalgebra::{Point2, Point3, Vector3};
use noise::{NoiseFn, Perlin};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::airway_geometry::{segment_distance, AirwayGeometry};
use super::camera_path::CameraPose;
use crate::camera::CameraCalibration;

/// Unit ray directions in the camera frame, one per pixel, row-major.
pub struct RayTable {
    pub width: usize,
    pub height: usize,
    rays: Vec<Option<Vector3<f64>>>,
    /// cos² of each ray's angle off the optical axis, for vignetting.
    falloff: Vec<f64>,
}

impl RayTable {
    pub fn new(calibration: &CameraCalibration) -> Self {
        let [w, h] = calibration.image_size;
        let (width, height) = (w as usize, h as usize);
        let mut rays = Vec::with_capacity(width * height);
        let mut falloff = Vec::with_capacity(width * height);
        for j in 0..height {
            for i in 0..width {
                let ray = calibration
                    .normalise(Point2::new(i as f64 + 0.5, j as f64 + 0.5))
                    .map(|n| Vector3::new(n.x, n.y, 1.0).normalize());
                falloff.push(ray.map_or(0.0, |r| r.z * r.z));
                rays.push(ray);
            }
        }
        Self {
            width,
            height,
            rays,
            falloff,
        }
    }
}

pub struct Mucosa {
    base: Perlin,
    vessels: Perlin,
    splashes: Perlin,
}

impl Mucosa {
    pub fn new(seed: u32) -> Self {
        Self {
            base: Perlin::new(seed),
            vessels: Perlin::new(seed.wrapping_add(1)),
            splashes: Perlin::new(seed.wrapping_add(2)),
        }
    }

    /// Albedo (linear RGB) at a texture point fixed to the tissue.
    fn albedo(&self, t: [f64; 3]) -> Vector3<f64> {
        let fine = self.base.get([t[0] * 0.6, t[1] * 0.6, t[2] * 0.6]);
        let coarse = self.base.get([t[0] * 0.12, t[1] * 0.12, t[2] * 0.12]);
        let mut colour = Vector3::new(0.82, 0.42, 0.36) * (1.0 + 0.12 * fine + 0.15 * coarse);
        // Vessels: thin lines where a noise field crosses zero.
        let v = self
            .vessels
            .get([t[0] * 0.25, t[1] * 0.25, t[2] * 0.25])
            .abs();
        if v < 0.035 {
            colour = colour.lerp(&Vector3::new(0.55, 0.08, 0.1), 1.0 - v / 0.035);
        }
        // The phantom's red splashes.
        let s = self.splashes.get([t[0] * 0.18, t[1] * 0.18, t[2] * 0.18]);
        if s > 0.42 {
            colour = colour.lerp(
                &Vector3::new(0.75, 0.04, 0.05),
                ((s - 0.42) / 0.06).min(1.0),
            );
        }
        colour
    }
}

/// How a frame is spoilt, as real bronchoscopy frames are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Damage {
    Bubbles,
    Blur,
    Saturation,
}

/// Renders the rows `rows` (e.g. one field's) of an image into `rgb` (width × height × 3).
#[allow(clippy::too_many_arguments)]
pub fn render_rows(
    geometry: &AirwayGeometry,
    ref_lengths: &[f64],
    pose: &CameraPose,
    table: &RayTable,
    mucosa: &Mucosa,
    exposure: f64,
    rows: impl Iterator<Item = usize>,
    rgb: &mut [u8],
) {
    let rotation = pose.rotation.to_rotation_matrix();
    let origin = pose.position;
    for j in rows {
        for i in 0..table.width {
            let n = j * table.width + i;
            let colour = table.rays[n]
                .map(|ray| {
                    let dir = rotation * ray;
                    shade(geometry, ref_lengths, &origin, &dir, mucosa, exposure) * table.falloff[n]
                })
                .unwrap_or_else(Vector3::zeros);
            for c in 0..3 {
                // Display gamma.
                rgb[3 * n + c] = (255.0 * colour[c].clamp(0.0, 1.0).powf(1.0 / 2.2)).round() as u8;
            }
        }
    }
}

fn shade(
    geometry: &AirwayGeometry,
    ref_lengths: &[f64],
    origin: &Point3<f64>,
    dir: &Vector3<f64>,
    mucosa: &Mucosa,
    exposure: f64,
) -> Vector3<f64> {
    let mut t = 0.0;
    for _ in 0..160 {
        let p = origin + dir * t;
        let probe = geometry.probe(&p);
        if probe.lumen > -0.02 && probe.branch != usize::MAX {
            let c = &geometry.capsules[probe.branch];
            let axis_point = c.a + (c.b - c.a) * probe.along;
            let outward = (p - axis_point).normalize();
            let normal = -outward;
            let to_light = -dir;
            let r = t.max(1.0);
            let lambert = normal.dot(&to_light).max(0.0);
            let specular = 0.35 * lambert.powi(40);
            // Texture coordinates fixed to the tissue: along the reference branch, around it, per branch.
            let (_, along) = segment_distance(&p, &c.a, &c.b);
            let length = ref_lengths[probe.branch];
            let side = super::airway_geometry::perpendicular(&(c.b - c.a).normalize());
            let other = (c.b - c.a).normalize().cross(&side);
            let angle = outward.dot(&other).atan2(outward.dot(&side));
            let tex = [
                along * length + 37.0 * probe.branch as f64,
                angle.cos() * c.radius * 2.0,
                angle.sin() * c.radius * 2.0,
            ];
            let albedo = mucosa.albedo(tex);
            let radiance = (albedo * lambert + Vector3::repeat(specular)) * (exposure / (r * r));
            return radiance;
        }
        if probe.lumen > 0.0 {
            return Vector3::zeros();
        }
        t += (-probe.lumen).max(0.05);
        if t > 250.0 {
            break;
        }
    }
    Vector3::zeros()
}

/// Sensor noise, and the damage of a spoilt frame, applied to a finished frame.
pub fn finish(rgb: &mut [u8], width: usize, height: usize, damage: Option<Damage>, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    match damage {
        Some(Damage::Saturation) => {
            for v in rgb.iter_mut() {
                *v = (f64::from(*v) * 2.6).min(255.0) as u8;
            }
        }
        Some(Damage::Blur) => {
            let src = rgb.to_vec();
            let r = 4i64;
            for j in 0..height as i64 {
                for i in 0..width as i64 {
                    for c in 0..3 {
                        let (mut sum, mut n) = (0u32, 0u32);
                        for dj in -r..=r {
                            let jj = j + dj;
                            if jj < 0 || jj >= height as i64 {
                                continue;
                            }
                            for di in -r..=r {
                                let ii = i + di;
                                if ii < 0 || ii >= width as i64 {
                                    continue;
                                }
                                sum += u32::from(src[3 * (jj as usize * width + ii as usize) + c]);
                                n += 1;
                            }
                        }
                        rgb[3 * (j as usize * width + i as usize) + c] = (sum / n.max(1)) as u8;
                    }
                }
            }
        }
        Some(Damage::Bubbles) => {
            use rand::Rng;
            for _ in 0..rng.random_range(4..9) {
                let (cx, cy) = (
                    rng.random_range(0.0..width as f64),
                    rng.random_range(0.0..height as f64),
                );
                let radius = rng.random_range(4.0..0.08 * width as f64);
                for j in 0..height {
                    for i in 0..width {
                        let d = ((i as f64 - cx).powi(2) + (j as f64 - cy).powi(2)).sqrt() / radius;
                        if d < 1.0 {
                            // A bright rim and a glint, as a mucus bubble shows under the scope's light.
                            let rim = (1.0 - (d - 0.85).abs() / 0.15).max(0.0);
                            let glint = if d < 0.25 { 1.0 - d / 0.25 } else { 0.0 };
                            for c in 0..3 {
                                let v = &mut rgb[3 * (j * width + i) + c];
                                *v = (f64::from(*v) + 200.0 * rim.max(glint)).min(255.0) as u8;
                            }
                        }
                    }
                }
            }
        }
        None => {}
    }
    let noise = Normal::new(0.0, 2.5).expect("positive");
    for v in rgb.iter_mut() {
        *v = (f64::from(*v) + noise.sample(&mut rng))
            .round()
            .clamp(0.0, 255.0) as u8;
    }
}
