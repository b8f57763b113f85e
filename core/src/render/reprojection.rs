//! A render seen again from a camera close by: each pixel's surface point, with its depth and normal, carried into
//! the other camera and splatted to the pixel it falls in, the nearest kept. It sees what a render from there
//! would, except surface the first camera did not see (behind a fold) and pixels its points were too sparse to
//! reach; a source sampled more finely than the target, from near the target's position, leaves few of either.
//! The roll's sweep scores every roll of the circle from one render this way.

use nalgebra::{Isometry3, Vector3};
use rayon::prelude::*;

use super::{LensLight, Pinhole, Render};

/// The surface points a render saw, in its camera's frame, with their normals: ready to be seen from elsewhere,
/// as many times as wanted.
#[derive(Debug, Clone, Default)]
pub struct SurfacePoints {
    points: Vec<Vector3<f64>>,
    normals: Vec<Vector3<f64>>,
    /// The points again in single precision, which is all a splat's pixel and depth order need: half the memory
    /// for the loop that reads every point for every roll of a sweep. The kept point's own depth, normal and
    /// light are worked out from `points` in double.
    splatted: Vec<[f32; 3]>,
}

impl Render {
    /// Every pixel's surface point, this render having been made through `camera`.
    pub fn surface_points(&self, camera: &Pinhole) -> SurfacePoints {
        let mut out = SurfacePoints::default();
        for j in 0..self.height {
            for i in 0..self.width {
                let k = j * self.width + i;
                if !self.seen[k] {
                    continue;
                }
                let point = camera.ray(i, j) * self.depth[k];
                out.splatted
                    .push([point.x as f32, point.y as f32, point.z as f32]);
                out.points.push(point);
                out.normals.push(self.normal[k]);
            }
        }
        out
    }
}

impl SurfacePoints {
    /// The points as `target` sees them from a pose whose frame holds their camera at `target_from_source`: each
    /// splatted to the pixel it falls in, with its own depth, normal (facing the target) and light. The points are
    /// splatted in parallel chunks, each into its own image, and the images merged by the same rule.
    pub fn seen_from(
        &self,
        target_from_source: &Isometry3<f64>,
        target: &Pinhole,
        light: &LensLight,
    ) -> Render {
        // Below this a chunk's own image costs more to clear and merge than its points take to splat.
        const LEAST_CHUNK: usize = 8192;
        let pixels = target.width * target.height;
        let chunk = self
            .splatted
            .len()
            .div_ceil(rayon::current_num_threads())
            .max(LEAST_CHUNK);
        let kept = self
            .splatted
            .par_chunks(chunk)
            .enumerate()
            .map(|(c, points)| {
                let mut splat = Splat::new(pixels);
                splat.points(c * chunk, points, target_from_source, target);
                splat
            })
            // Merged in the chunks' order: which of two near points a pixel keeps depends on the order they
            // meet in, and rayon's split of a reduction changes from run to run.
            .collect::<Vec<Splat>>()
            .into_iter()
            .reduce(Splat::merge)
            .unwrap_or_else(|| Splat::new(pixels));
        self.render_kept(kept, target_from_source, target, light)
    }

    /// The render of the points `splat` kept: each pixel's normal and light worked out once, for the point that
    /// stayed, rather than for every point that passed through it (a carrier holds some ten a pixel).
    fn render_kept(
        &self,
        splat: Splat,
        target_from_source: &Isometry3<f64>,
        target: &Pinhole,
        light: &LensLight,
    ) -> Render {
        let rotation = target_from_source.rotation.to_rotation_matrix();
        let rotation = rotation.matrix();
        let shift = target_from_source.translation.vector;
        let pixels = splat.point.len();
        let mut depth = vec![f64::INFINITY; pixels];
        let mut normal = vec![Vector3::zeros(); pixels];
        let mut shading = vec![0.0; pixels];
        for (m, &p) in splat.point.iter().enumerate() {
            if p == NONE {
                continue;
            }
            let seen_from = rotation * self.points[p as usize] + shift;
            depth[m] = seen_from.z;
            let mut n = rotation * self.normals[p as usize];
            if n.dot(&seen_from) > 0.0 {
                n = -n;
            }
            let distance = seen_from.norm();
            normal[m] = n;
            shading[m] = light.radiance(-n.dot(&seen_from) / distance, distance);
        }
        Render {
            width: target.width,
            height: target.height,
            seen: splat.point.iter().map(|&p| p != NONE).collect(),
            depth,
            normal,
            shading,
        }
    }
}

/// No point kept at a pixel.
const NONE: u32 = u32::MAX;

/// Points splatted so far: per pixel the one kept (its number among the points), its depth and its distance from
/// the pixel's centre (squared, pixels).
struct Splat {
    depth: Vec<f32>,
    offset: Vec<f32>,
    point: Vec<u32>,
}

impl Splat {
    fn new(pixels: usize) -> Self {
        Self {
            depth: vec![f32::INFINITY; pixels],
            offset: vec![f32::INFINITY; pixels],
            point: vec![NONE; pixels],
        }
    }

    /// Whether a point at `depth`, `offset` from pixel `m`'s centre, is kept there over what is: of the points on
    /// one surface (depths within a tenth), the one nearest the pixel's centre; of points on different surfaces,
    /// the nearer surface.
    fn keeps(&self, m: usize, depth: f32, offset: f32) -> bool {
        let stored = self.depth[m];
        if (depth - stored).abs() <= stored * 0.1 {
            offset < self.offset[m]
        } else {
            depth < stored
        }
    }

    /// Splats `points`, numbered from `first`.
    fn points(
        &mut self,
        first: usize,
        points: &[[f32; 3]],
        target_from_source: &Isometry3<f64>,
        target: &Pinhole,
    ) {
        let r = target_from_source.rotation.to_rotation_matrix();
        let r = r.matrix().map(|v| v as f32);
        let t = target_from_source.translation.vector.map(|v| v as f32);
        let (fx, fy, cx, cy) = (
            target.fx as f32,
            target.fy as f32,
            target.cx as f32,
            target.cy as f32,
        );
        let (width, height) = (target.width as f32 - 0.5, target.height as f32 - 0.5);
        for (n, &[px, py, pz]) in points.iter().enumerate() {
            let z = r[(2, 0)] * px + r[(2, 1)] * py + r[(2, 2)] * pz + t.z;
            if z <= 1e-6 {
                continue;
            }
            let inverse = 1.0 / z;
            let x = fx * (r[(0, 0)] * px + r[(0, 1)] * py + r[(0, 2)] * pz + t.x) * inverse + cx;
            let y = fy * (r[(1, 0)] * px + r[(1, 1)] * py + r[(1, 2)] * pz + t.y) * inverse + cy;
            // Rounded by truncation (the library's round is a call on a portable build): in the image, x + ½ ≥ 0.
            if !(-0.5..width).contains(&x) || !(-0.5..height).contains(&y) {
                continue;
            }
            let (u, v) = ((x + 0.5) as usize, (y + 0.5) as usize);
            let m = v * target.width + u;
            let offset = (x - u as f32) * (x - u as f32) + (y - v as f32) * (y - v as f32);
            if !self.keeps(m, z, offset) {
                continue;
            }
            self.depth[m] = z;
            self.offset[m] = offset;
            self.point[m] = (first + n) as u32;
        }
    }

    fn merge(mut self, other: Self) -> Self {
        for m in 0..other.depth.len() {
            if other.depth[m].is_finite() && self.keeps(m, other.depth[m], other.offset[m]) {
                self.depth[m] = other.depth[m];
                self.offset[m] = other.offset[m];
                self.point[m] = other.point[m];
            }
        }
        self
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::tube;
    use super::super::RenderScene;
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn a_render_carried_to_a_turned_and_shifted_camera_sees_what_a_render_from_there_sees() {
        // A bend, so that no roll looks like another.
        let mut mesh = tube(6.0, 80.0, 96, 160);
        for v in &mut mesh.vertices {
            v.x += 0.002 * v.z * v.z;
        }
        let scene = RenderScene::new(mesh);
        let light = LensLight::default();
        let target = Pinhole::centred(60, 48, 30.0);
        let source_camera = Pinhole::centred(161, 161, 60.0);
        let source = Isometry3::translation(0.5, -0.3, 5.0);
        let source_render = scene.render(&source_camera, &source, &light, 200.0);
        for (roll, lever) in [(0.0, 0.0), (40.0, 1.2), (-135.0, 1.2), (170.0, 0.6)] {
            let turn = UnitQuaternion::from_scaled_axis(Vector3::z() * f64::to_radians(roll));
            let swing = turn * Vector3::new(lever, 0.0, 0.0);
            let pose = source * Isometry3::from_parts(Translation3::from(swing), turn);
            let direct = scene.render(&target, &pose, &light, 200.0);
            let carried = source_render.surface_points(&source_camera).seen_from(
                &(pose.inverse() * source),
                &target,
                &light,
            );
            let (mut both, mut only_one) = (0, 0);
            let (mut angles, mut depths) = (Vec::new(), Vec::new());
            for k in 0..direct.seen.len() {
                match (direct.seen[k], carried.seen[k]) {
                    (true, true) => {
                        both += 1;
                        angles.push(direct.normal[k].angle(&carried.normal[k]).to_degrees());
                        depths.push((direct.depth[k] - carried.depth[k]).abs() / direct.depth[k]);
                    }
                    (false, false) => {}
                    _ => only_one += 1,
                }
            }
            // A point lands on the pixel nearest it with its own depth and normal, not the pixel centre's: down
            // the tube, where the wall is seen edge on, that is a tenth of the depth; elsewhere far less.
            angles.sort_by(f64::total_cmp);
            depths.sort_by(f64::total_cmp);
            let median = angles[angles.len() / 2];
            let depth_median = depths[depths.len() / 2];
            let depth_p95 = depths[depths.len() * 95 / 100];
            eprintln!("roll {roll}: {both} pixels, {only_one} seen by one only, normals {median:.2}° apart (median), depth {depth_median:.4} / {depth_p95:.4} (median / p95)");
            assert!(
                depth_median < 0.01 && depth_p95 < 0.05,
                "roll {roll}: depth {depth_median} / {depth_p95}"
            );
            assert!(both > 2000, "roll {roll}: {both}");
            assert!(only_one * 50 <= both, "roll {roll}: {only_one} of {both}");
            assert!(median < 1.0, "roll {roll}: normals {median}° apart");
        }
    }
}
