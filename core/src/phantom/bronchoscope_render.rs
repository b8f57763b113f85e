//! The phantom's bronchoscope images, rendered on the CPU by casting each pixel's ray through the deformed airway
//! (exact ray–capsule intervals, merged to find where the ray leaves the lumen): a textured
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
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
    let visible = visible_capsules(geometry, &origin);
    // Tiles of 8 rows × 16 columns: each keeps only the capsules whose bounding sphere its cone of rays meets,
    // so that a ray tests a handful of capsules rather than the whole tree.
    let rows: Vec<usize> = rows.collect();
    for band in rows.chunks(8) {
        for column in (0..table.width).step_by(16) {
            let columns = column..(column + 16).min(table.width);
            let tile: Vec<(usize, Vector3<f64>)> = band
                .iter()
                .flat_map(|&j| columns.clone().map(move |i| j * table.width + i))
                .filter_map(|n| table.rays[n].map(|ray| (n, rotation * ray)))
                .collect();
            let sum: Vector3<f64> = tile.iter().map(|(_, d)| d).sum();
            let Some(axis) = sum.try_normalize(1e-12) else {
                for &(n, _) in &tile {
                    rgb[3 * n..3 * n + 3].fill(0);
                }
                continue;
            };
            let cone = tile
                .iter()
                .map(|(_, d)| d.dot(&axis).clamp(-1.0, 1.0).acos())
                .fold(0.0, f64::max);
            let candidates: Vec<usize> = visible
                .iter()
                .copied()
                .filter(|&n| {
                    let c = &geometry.capsules[n];
                    let centre = nalgebra::center(&c.a, &c.b);
                    let bound = (c.b - c.a).norm() / 2.0 + c.radius;
                    let to_centre = centre - origin;
                    let distance = to_centre.norm();
                    if distance <= bound {
                        return true;
                    }
                    let angle = (to_centre / distance).dot(&axis).clamp(-1.0, 1.0).acos();
                    angle - (bound / distance).asin() <= cone
                })
                .collect();
            for &(n, dir) in &tile {
                let colour = shade(
                    geometry,
                    &candidates,
                    ref_lengths,
                    &origin,
                    &dir,
                    mucosa,
                    exposure,
                ) * table.falloff[n];
                for c in 0..3 {
                    // Display gamma.
                    rgb[3 * n + c] =
                        (255.0 * colour[c].clamp(0.0, 1.0).powf(1.0 / 2.2)).round() as u8;
                }
            }
        }
    }
    // Pixels outside the lens's image circle (no ray) stay black.
    for &j in &rows {
        for i in 0..table.width {
            let n = j * table.width + i;
            if table.rays[n].is_none() {
                rgb[3 * n..3 * n + 3].fill(0);
            }
        }
    }
}

/// The interval of the ray `o + t d` (unit d) inside the capsule of segment `a`–`b` and radius `r`: a capsule is
/// convex, so it is the hull of the intervals inside its flat-capped cylinder and its two end spheres.
fn capsule_interval(
    o: &Point3<f64>,
    d: &Vector3<f64>,
    a: &Point3<f64>,
    b: &Point3<f64>,
    r: f64,
) -> Option<(f64, f64)> {
    let sphere = |centre: &Point3<f64>| {
        let oc = o - centre;
        let half_b = oc.dot(d);
        let disc = half_b * half_b - (oc.norm_squared() - r * r);
        (disc >= 0.0).then(|| (-half_b - disc.sqrt(), -half_b + disc.sqrt()))
    };
    let ba = b - a;
    let oc = o - a;
    let baba = ba.norm_squared();
    let bard = ba.dot(d);
    let baoc = ba.dot(&oc);
    let k2 = baba - bard * bard;
    let k1 = baba * oc.dot(d) - baoc * bard;
    let k0 = baba * oc.norm_squared() - baoc * baoc - r * r * baba;
    let infinite = if k2.abs() < 1e-12 {
        (k0 <= 0.0).then_some((f64::NEG_INFINITY, f64::INFINITY))
    } else {
        let disc = k1 * k1 - k2 * k0;
        (disc >= 0.0).then(|| ((-k1 - disc.sqrt()) / k2, (-k1 + disc.sqrt()) / k2))
    };
    let slab = if bard.abs() < 1e-12 {
        (0.0..=baba)
            .contains(&baoc)
            .then_some((f64::NEG_INFINITY, f64::INFINITY))
    } else {
        let (t0, t1) = (-baoc / bard, (baba - baoc) / bard);
        Some((t0.min(t1), t0.max(t1)))
    };
    let cylinder = match (infinite, slab) {
        (Some(c), Some(s)) if c.0.max(s.0) <= c.1.min(s.1) => Some((c.0.max(s.0), c.1.min(s.1))),
        _ => None,
    };
    [cylinder, sphere(a), sphere(b)]
        .into_iter()
        .flatten()
        .reduce(|x, y| (x.0.min(y.0), x.1.max(y.1)))
}

/// Where the ray from inside the airway first leaves the union of the lumen capsules, and through which one.
pub(crate) fn exit(
    geometry: &AirwayGeometry,
    candidates: &[usize],
    o: &Point3<f64>,
    d: &Vector3<f64>,
) -> Option<(f64, usize)> {
    let mut intervals: Vec<(f64, f64, usize)> = candidates
        .iter()
        .filter_map(|&n| {
            let c = &geometry.capsules[n];
            // A bounding sphere first: most capsules are nowhere near a given ray.
            let centre = nalgebra::center(&c.a, &c.b);
            let bound = (c.b - c.a).norm() / 2.0 + c.radius;
            let to_centre = centre - o;
            let along = to_centre.dot(d);
            if along < -bound || to_centre.norm_squared() - along * along > bound * bound {
                return None;
            }
            capsule_interval(o, d, &c.a, &c.b, c.radius)
                .filter(|(_, t1)| *t1 > 0.0)
                .map(|(t0, t1)| (t0, t1, n))
        })
        .collect();
    intervals.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut reach: Option<(f64, usize)> = None;
    for (t0, t1, n) in intervals {
        let current = reach.map_or(0.0, |r| r.0);
        if t0 > current + 1e-9 {
            break;
        }
        if t1 > current {
            reach = Some((t1, n));
        }
    }
    reach
}

/// Where a ray from inside the lumen meets the airway wall: the phantom's exact surface, for the renderer and
/// for the ground truth that the image registration is measured against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallHit {
    /// Along the unit ray, mm.
    pub distance: f64,
    /// The capsule (a piece of one branch) whose wall it is.
    pub capsule: usize,
    /// How far along that capsule's axis, 0 to 1.
    pub along: f64,
    /// The wall's unit normal pointing out of the lumen, into the tissue.
    pub outward: Vector3<f64>,
}

/// The wall that the ray `o + t d` (unit d, `o` inside the lumen) meets, among the `candidates` capsules (e.g.
/// [`visible_capsules`]).
pub fn wall_hit(
    geometry: &AirwayGeometry,
    candidates: &[usize],
    o: &Point3<f64>,
    d: &Vector3<f64>,
) -> Option<WallHit> {
    let (t, capsule) = exit(geometry, candidates, o, d)?;
    let p = o + d * t;
    let c = &geometry.capsules[capsule];
    let (_, along) = segment_distance(&p, &c.a, &c.b);
    let axis_point = c.a + (c.b - c.a) * along;
    Some(WallHit {
        distance: t,
        capsule,
        along,
        outward: (p - axis_point).normalize(),
    })
}

/// The capsules a frame can see: those within reach of the camera.
pub fn visible_capsules(geometry: &AirwayGeometry, camera: &Point3<f64>) -> Vec<usize> {
    (0..geometry.capsules.len())
        .filter(|&n| {
            let c = &geometry.capsules[n];
            segment_distance(camera, &c.a, &c.b).0 < 160.0 + c.radius
        })
        .collect()
}

#[allow(clippy::too_many_arguments)]
fn shade(
    geometry: &AirwayGeometry,
    candidates: &[usize],
    ref_lengths: &[f64],
    origin: &Point3<f64>,
    dir: &Vector3<f64>,
    mucosa: &Mucosa,
    exposure: f64,
) -> Vector3<f64> {
    let Some(hit) = wall_hit(geometry, candidates, origin, dir) else {
        return Vector3::zeros();
    };
    let (t, c, along, outward) = (
        hit.distance,
        &geometry.capsules[hit.capsule],
        hit.along,
        hit.outward,
    );
    let normal = -outward;
    let to_light = -dir;
    let r = t.max(1.0);
    let lambert = normal.dot(&to_light).max(0.0);
    let specular = 0.35 * lambert.powi(40);
    // Texture coordinates fixed to the tissue: along the reference branch, around it, per branch.
    let length = ref_lengths[c.branch];
    let axis = (c.b - c.a).normalize();
    let side = super::airway_geometry::perpendicular(&axis);
    let other = axis.cross(&side);
    let angle = outward.dot(&other).atan2(outward.dot(&side));
    let tex = [
        along * length + 37.0 * c.branch as f64,
        angle.cos() * c.radius * 2.0,
        angle.sin() * c.radius * 2.0,
    ];
    (mucosa.albedo(tex) * lambert + Vector3::repeat(specular)) * (exposure / (r * r))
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ray_leaves_a_capsule_where_geometry_says() {
        let (a, b) = (Point3::new(0.0, 0.0, 0.0), Point3::new(0.0, 0.0, 20.0));
        let o = Point3::new(0.0, 0.0, 5.0);
        // Along the axis: out through the far cap at z = 20 + r.
        let (t0, t1) = capsule_interval(&o, &Vector3::z(), &a, &b, 3.0).unwrap();
        assert!((t1 - 18.0).abs() < 1e-9 && (t0 + 8.0).abs() < 1e-9);
        // Across: out through the wall at r.
        let (_, t1) = capsule_interval(&o, &Vector3::x(), &a, &b, 3.0).unwrap();
        assert!((t1 - 3.0).abs() < 1e-9);
        // Missing it entirely.
        assert!(
            capsule_interval(&Point3::new(10.0, 0.0, 5.0), &Vector3::y(), &a, &b, 3.0).is_none()
        );
    }
}
