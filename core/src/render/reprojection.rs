//! A render seen again from a camera close by: each pixel's surface point, with its depth and normal, carried into
//! the other camera and splatted to the pixel it falls in, the nearest kept. It sees what a render from there
//! would, except surface the first camera did not see (behind a fold) and pixels its points were too sparse to
//! reach; a source sampled more finely than the target, from near the target's position, leaves few of either.
//! The roll's sweep scores every roll of the circle from one render this way.

use nalgebra::{Isometry3, Vector3};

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
    /// splatted to the pixel it falls in, with its own depth, normal (facing the target) and light.
    pub fn seen_from(
        &self,
        target_from_source: &Isometry3<f64>,
        target: &Pinhole,
        light: &LensLight,
    ) -> Render {
        // One pass in the points' order, on the caller's thread: which of two near points a pixel keeps depends
        // on the order they meet in (the rule is not transitive), so points split into chunks by the pool's size
        // and merged would give another render on another machine. The sweep that calls this scores its rolls
        // side by side, which keeps the cores busy.
        let mut kept = Splat::new(target.width * target.height);
        kept.points(&self.splatted, target_from_source, target);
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
        let pixels = splat.kept.len();
        let mut depth = vec![f64::INFINITY; pixels];
        let mut normal = vec![Vector3::zeros(); pixels];
        let mut shading = vec![0.0; pixels];
        for (m, p) in splat.point().enumerate() {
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
            seen: splat.point().map(|p| p != NONE).collect(),
            depth,
            normal,
            shading,
        }
    }
}

/// No point kept at a pixel.
const NONE: u32 = u32::MAX;

/// What a pixel holds: the point kept there (its number among the points), its depth and its distance from the
/// pixel's centre (squared, pixels). Side by side, so that the test and the store of a point touch one place.
#[derive(Debug, Clone, Copy)]
struct Kept {
    depth: f32,
    offset: f32,
    point: u32,
}

impl Kept {
    const EMPTY: Self = Self {
        depth: f32::INFINITY,
        offset: f32::INFINITY,
        point: NONE,
    };

    /// Whether a point at `depth`, `offset` from the pixel's centre, is kept over this one: of the points on one
    /// surface (depths within a tenth), the one nearest the pixel's centre; of points on different surfaces, the
    /// nearer surface.
    fn yields_to(&self, depth: f32, offset: f32) -> bool {
        if (depth - self.depth).abs() <= self.depth * 0.1 {
            offset < self.offset
        } else {
            depth < self.depth
        }
    }
}

/// Points splatted so far: per pixel the one kept.
struct Splat {
    kept: Vec<Kept>,
}

impl Splat {
    fn new(pixels: usize) -> Self {
        Self {
            kept: vec![Kept::EMPTY; pixels],
        }
    }

    fn point(&self) -> impl ExactSizeIterator<Item = u32> + '_ {
        self.kept.iter().map(|k| k.point)
    }

    /// Splats `points`, numbered from 0.
    fn points(
        &mut self,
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
            let offset = (x - u as f32) * (x - u as f32) + (y - v as f32) * (y - v as f32);
            let Some(kept) = self.kept.get_mut(v * target.width + u) else {
                continue;
            };
            if kept.yields_to(z, offset) {
                *kept = Kept {
                    depth: z,
                    offset,
                    point: n as u32,
                };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::tube;
    use super::super::RenderScene;
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn a_carried_render_is_the_same_on_any_number_of_cores() {
        // Points scattered through depths 10-12 mm, some twenty a target pixel: near points of a pixel are
        // within a tenth of each other in depth (they compete by their offset from its centre) or not (by depth),
        // a rule that is not transitive, so a split of the points among threads, each chunk's best merged, would
        // keep another point where the split falls otherwise: the render would depend on the machine's cores.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut points = SurfacePoints::default();
        for _ in 0..60_000 {
            let z: f64 = rng.random_range(10.0..12.0);
            let point = Vector3::new(
                rng.random_range(-0.95..0.95) * z,
                rng.random_range(-0.75..0.75) * z,
                z,
            );
            points
                .splatted
                .push([point.x as f32, point.y as f32, point.z as f32]);
            points.points.push(point);
            points.normals.push(-Vector3::z());
        }
        let light = LensLight::default();
        let target = Pinhole::centred(60, 48, 30.0);
        let pose = Isometry3::from_parts(
            Translation3::new(0.3, -0.2, 0.0),
            UnitQuaternion::from_scaled_axis(Vector3::z() * 0.3),
        );
        let carried = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| points.seen_from(&pose, &target, &light))
        };
        let one = carried(1);
        assert!(one.seen.iter().filter(|&&s| s).count() > 2000);
        for threads in [2, 3, 8] {
            let many = carried(threads);
            assert!(
                many.seen == one.seen && many.depth == one.depth,
                "{threads} threads: {} of {} pixels differ in depth",
                many.depth
                    .iter()
                    .zip(&one.depth)
                    .filter(|(a, b)| a != b)
                    .count(),
                one.depth.len()
            );
        }
    }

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
