//! Where the phantom's bronchoscope goes: from the mid-trachea down one path of the tree (at least four
//! generations where the tree has them) and back, at a realistic speed, pausing at each bifurcation, its roll
//! changing as a bronchoscopist's wrist turns. The tip stays near the centerline of the airway as it is deformed
//! at each instant; it always looks distally, also while being withdrawn.

use nalgebra::{Matrix3, Point3, Rotation3, Unit, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::airway_tree::AirwayTree;
use super::breathing::BreathingField;

#[derive(Debug, Clone, serde::Serialize)]
pub struct CameraPath {
    /// Branch ids from the trachea down.
    pub branches: Vec<usize>,
    /// Centerline nodes (reference state): where the path starts, then each branch end, then where it stops.
    nodes: Vec<(usize, f64)>,
    /// (time s, arc length mm) knots of the motion, piecewise linear.
    motion: Vec<(f64, f64)>,
    /// Roll about the view axis: (time, degrees) knots, smoothly interpolated.
    roll: Vec<(f64, f64)>,
    pub duration: f64,
}

/// The camera at one instant, in CT coordinates.
#[derive(Debug, Clone, Copy)]
pub struct CameraPose {
    pub position: Point3<f64>,
    /// Camera to CT: columns are the camera's x (right), y (down) and z (view) axes.
    pub rotation: UnitQuaternion<f64>,
    /// Roll about the view axis relative to the path's reference frame, degrees.
    pub roll_degrees: f64,
    pub branch: usize,
}

impl CameraPath {
    pub fn plan(
        tree: &AirwayTree,
        rng: &mut ChaCha8Rng,
        speed: f64,
        start_above_carina: f64,
    ) -> Self {
        let mut branches = vec![0usize];
        loop {
            let b = &tree.branches[*branches.last().expect("starts at the trachea")];
            if b.children.is_empty() {
                break;
            }
            // The wider child most of the time, as the scope fits it better.
            let mut children = b.children.clone();
            children.sort_by(|x, y| {
                tree.branches[*y]
                    .radius
                    .total_cmp(&tree.branches[*x].radius)
            });
            let pick = if children.len() > 1 && rng.random_bool(0.3) {
                1
            } else {
                0
            };
            branches.push(children[pick]);
        }
        let trachea = &tree.branches[0];
        let start_fraction = (1.0 - start_above_carina / trachea.length()).clamp(0.0, 0.95);
        let mut nodes = vec![(0usize, start_fraction)];
        for &b in &branches {
            nodes.push((b, 1.0));
        }
        // Stop short of the last branch's end, where the lumen closes.
        let last = nodes.len() - 1;
        nodes[last].1 = 0.6;
        let length = |tree: &AirwayTree, nodes: &[(usize, f64)]| {
            let mut total = 0.0;
            let mut out = vec![0.0];
            for w in nodes.windows(2) {
                total +=
                    (node_point(tree, w[1], None, 0.0) - node_point(tree, w[0], None, 0.0)).norm();
                out.push(total);
            }
            out
        };
        let arcs = length(tree, &nodes);
        let mut motion = vec![(0.0, 0.0)];
        let mut t = 0.6;
        motion.push((t, 0.0));
        for w in arcs.windows(2) {
            t += (w[1] - w[0]) / (speed * rng.random_range(0.8..1.2));
            motion.push((t, w[1]));
            t += rng.random_range(0.4..1.0);
            motion.push((t, w[1]));
        }
        let deepest = *arcs.last().unwrap_or(&0.0);
        t += deepest / (speed * 1.3);
        motion.push((t, 0.0));
        t += 0.5;
        motion.push((t, 0.0));
        let duration = t;
        let mut roll = vec![(0.0, 0.0)];
        let mut at = 0.0;
        while at < duration {
            at += rng.random_range(1.5..3.5);
            roll.push((at, rng.random_range(-60.0..60.0)));
        }
        Self {
            branches,
            nodes,
            motion,
            roll,
            duration,
        }
    }

    fn arc_at(&self, t: f64) -> f64 {
        piecewise(&self.motion, t)
    }

    fn roll_at(&self, t: f64) -> f64 {
        // Smoothstep between knots: the wrist turns, it does not jump.
        let n = self.roll.partition_point(|(k, _)| *k <= t);
        if n == 0 {
            return self.roll[0].1;
        }
        if n >= self.roll.len() {
            return self.roll[self.roll.len() - 1].1;
        }
        let (t0, r0) = self.roll[n - 1];
        let (t1, r1) = self.roll[n];
        let s = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
        r0 + (r1 - r0) * s * s * (3.0 - 2.0 * s)
    }

    /// The point at arc length `s` along the path in the airway deformed by `b1`, and the branch it is in.
    fn point(
        &self,
        tree: &AirwayTree,
        field: &BreathingField,
        b1: f64,
        s: f64,
    ) -> (Point3<f64>, usize) {
        let mut walked = 0.0;
        let last = self.nodes.len().saturating_sub(2);
        for (n, w) in self.nodes.windows(2).enumerate() {
            let a = node_point(tree, w[0], None, 0.0);
            let b = node_point(tree, w[1], None, 0.0);
            let len = (b - a).norm();
            if s <= walked + len || n == last {
                let f = ((s - walked) / len.max(1e-9)).clamp(0.0, 1.0);
                let da = node_point(tree, w[0], Some(field), b1);
                let db = node_point(tree, w[1], Some(field), b1);
                return (da + (db - da) * f, w[1].0);
            }
            walked += len;
        }
        (node_point(tree, self.nodes[0], Some(field), b1), 0)
    }

    pub fn pose(&self, tree: &AirwayTree, field: &BreathingField, b1: f64, t: f64) -> CameraPose {
        let s = self.arc_at(t);
        let (position, branch) = self.point(tree, field, b1, s);
        let (ahead, _) = self.point(tree, field, b1, s + 6.0);
        let (behind, _) = self.point(tree, field, b1, (s - 2.0).max(0.0));
        let mut view = ahead - behind;
        if view.norm() < 1e-6 {
            view = tree.branches[0].direction();
        }
        let view = view.normalize();
        // Reference frame: image "up" towards the patient's anterior (−y), as a scope is usually held.
        let anterior = -Vector3::y();
        let mut up = anterior - view * view.dot(&anterior);
        if up.norm() < 1e-6 {
            up = Vector3::z() - view * view.z;
        }
        let down = -up.normalize();
        let right = down.cross(&view);
        let roll_degrees = self.roll_at(t);
        let base = Matrix3::from_columns(&[right, down, view]);
        let rolled = base
            * Rotation3::from_axis_angle(&Vector3::z_axis(), roll_degrees.to_radians())
                .into_inner();
        CameraPose {
            position,
            rotation: UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
                rolled,
            )),
            roll_degrees,
            branch,
        }
    }
}

/// A path node's point: `fraction` along branch `b`, deformed by the field at `b1` when given.
fn node_point(
    tree: &AirwayTree,
    (b, fraction): (usize, f64),
    field: Option<&BreathingField>,
    b1: f64,
) -> Point3<f64> {
    let br = &tree.branches[b];
    let (mut start, mut end) = (br.start, br.end);
    if let Some(f) = field {
        start += f.displacement(&br.start, b1);
        end += f.displacement(&br.end, b1);
    }
    start + (end - start) * fraction
}

fn piecewise(knots: &[(f64, f64)], t: f64) -> f64 {
    let n = knots.partition_point(|(k, _)| *k <= t);
    if n == 0 {
        return knots[0].1;
    }
    if n >= knots.len() {
        return knots[knots.len() - 1].1;
    }
    let (t0, v0) = knots[n - 1];
    let (t1, v1) = knots[n];
    v0 + (v1 - v0) * ((t - t0) / (t1 - t0).max(1e-12))
}

/// A small random rotation: axis uniform, angle normal with the given RMS (degrees).
pub fn jitter(rng: &mut ChaCha8Rng, rms_degrees: f64) -> UnitQuaternion<f64> {
    use rand_distr::{Distribution, Normal, StandardNormal};
    let axis: Vector3<f64> = Vector3::from_fn(|_, _| StandardNormal.sample(rng));
    let angle = Normal::new(0.0, rms_degrees.to_radians())
        .expect("positive")
        .sample(rng);
    match Unit::try_new(axis, 1e-9) {
        Some(axis) => UnitQuaternion::from_axis_angle(&axis, angle),
        None => UnitQuaternion::identity(),
    }
}
