//! How alike a video field and a render are, the measure the pose search climbs. pq-space agreement is the
//! paper's; the intensity measures are what it is compared against.
//!
//! Every measure is higher for more alike, at most 1, and looks only at pixels the lens saw. A render that sees no
//! wall where the video shows one (or the reverse) scores lower for it, so that a pose outside the airway cannot
//! look good by seeing nothing.

use nalgebra::{Matrix2, Matrix2x3, Matrix3x6, Matrix6, Vector2, Vector3, Vector6};
use rayon::prelude::*;

use super::pq_space::ShadedField;
use super::video_field::VideoField;
use crate::render::{Pinhole, Render};

/// One video field, ready to be compared with renders from the same pinhole camera.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    pub video: &'a VideoField,
    pub shaded: &'a ShadedField,
}

/// A similarity between a video field and a render of the same size.
pub trait Similarity: Sync {
    fn name(&self) -> &'static str;
    /// Higher is more alike, at most 1; 0 or below when nothing agrees.
    fn score(&self, observed: &Observation<'_>, render: &Render) -> f64;
    /// Whether [`Similarity::linearise`] gives anything.
    fn linearises(&self) -> bool {
        false
    }
    /// `1 − score` near the render's pose to second order, where the measure is a sum of squares whose change
    /// with the camera's motion a render can tell: what a Gauss–Newton step needs. `None` for a measure that
    /// cannot (the intensity measures: their statistics are global), which is then searched without gradients.
    fn linearise(
        &self,
        _observed: &Observation<'_>,
        _render: &Render,
        _camera: &Pinhole,
    ) -> Option<Linearisation> {
        None
    }
    /// The gradient and Hessian of [`Similarity::linearise`] in the shift across the view alone (x and y, mm):
    /// what the roll search needs to put the lens at its best place for a roll, which a measure may give more
    /// cheaply than its whole model.
    fn linearise_across(
        &self,
        observed: &Observation<'_>,
        render: &Render,
        camera: &Pinhole,
    ) -> Option<(Vector2<f64>, Matrix2<f64>)> {
        let model = self.linearise(observed, render, camera)?;
        Some((
            model.gradient.fixed_rows::<2>(0).into_owned(),
            model.hessian.fixed_view::<2, 2>(0, 0).into_owned(),
        ))
    }
}

/// A cost and its Gauss–Newton gradient and Hessian in a small motion δ = (shift in mm, turn in radians) of the
/// camera in its own frame (the pose `pose · exp δ`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Linearisation {
    /// `1 − score` at the render's pose.
    pub cost: f64,
    pub gradient: Vector6<f64>,
    pub hessian: Matrix6<f64>,
}

impl Linearisation {
    /// The measure's score at the render's pose.
    pub fn score(&self) -> f64 {
        1.0 - self.cost
    }
}

/// The paper's measure: the reliability-weighted mean cosine between the video's and the render's normals. A
/// pixel the video trusts but where the render sees no wall counts as no agreement.
#[derive(Debug, Clone, Copy, Default)]
pub struct PqAgreement;

impl Similarity for PqAgreement {
    fn name(&self) -> &'static str {
        "pq"
    }

    fn linearises(&self) -> bool {
        true
    }

    fn score(&self, observed: &Observation<'_>, render: &Render) -> f64 {
        let pq = &observed.shaded.pq;
        let (mut agreement, mut total) = (0.0, 0.0);
        for k in 0..pq.weight.len().min(render.seen.len()) {
            let w = f64::from(pq.weight[k]);
            if w <= 0.0 {
                continue;
            }
            total += w;
            if render.seen[k] {
                agreement += w * pq.normal(k).dot(&render.normal[k]);
            }
        }
        if total > 0.0 {
            agreement / total
        } else {
            0.0
        }
    }

    /// The shift's two columns of [`PqAgreement::linearise`]'s Jacobian alone: a pixel's normal slides with the
    /// flow `f / z` per millimetre across the view, and does not turn. One row after another: the roll search
    /// asks for it from every roll of its sweep at once, on every core.
    fn linearise_across(
        &self,
        observed: &Observation<'_>,
        render: &Render,
        camera: &Pinhole,
    ) -> Option<(Vector2<f64>, Matrix2<f64>)> {
        let pq = &observed.shaded.pq;
        let (width, height) = (render.width, render.height);
        if pq.weight.len() != width * height || render.seen.len() != width * height {
            return None;
        }
        let (mut total, mut gradient, mut hessian) = (0.0, Vector2::zeros(), Matrix2::zeros());
        for j in 0..height {
            for i in 0..width {
                let k = j * width + i;
                let w = f64::from(pq.weight[k]);
                if w <= 0.0 {
                    continue;
                }
                total += w;
                if !render.seen[k] {
                    continue;
                }
                let Some((along_i, along_j, z)) = slopes_and_depth(render, k, i, j) else {
                    continue;
                };
                let residual = render.normal[k] - pq.normal(k);
                let (x, y) = (along_i * (camera.fx / z), along_j * (camera.fy / z));
                gradient += w * Vector2::new(x.dot(&residual), y.dot(&residual));
                let xy = x.dot(&y);
                hessian += w * Matrix2::new(x.norm_squared(), xy, xy, y.norm_squared());
            }
        }
        (total > 0.0).then(|| (gradient / total, hessian / total))
    }

    /// For unit normals `1 − n_v · n_r = |n_r − n_v|² / 2`, so `1 − score` is a weighted sum of squares of the
    /// residuals `n_r − n_v`. Each pixel's render normal changes with the camera's motion in two ways: the
    /// surface point it sees slides across the image (the render's own image gradient of its normals, times the
    /// flow the pixel's depth gives, as in direct visual odometry), and the normal's coordinates turn with the
    /// camera. A pixel the video trusts where the render sees nothing costs its whole weight and has no
    /// gradient.
    fn linearise(
        &self,
        observed: &Observation<'_>,
        render: &Render,
        camera: &Pinhole,
    ) -> Option<Linearisation> {
        let pq = &observed.shaded.pq;
        let (width, height) = (render.width, render.height);
        if pq.weight.len() != width * height || render.seen.len() != width * height {
            return None;
        }
        // Row by row on every core: each row's sums of weight, cost, gradient and Hessian.
        let row = |j: usize| {
            let mut sums = Sums::default();
            for i in 0..width {
                let k = j * width + i;
                let w = f64::from(pq.weight[k]);
                if w <= 0.0 {
                    continue;
                }
                sums.total += w;
                if !render.seen[k] {
                    sums.cost += w;
                    continue;
                }
                let n = render.normal[k];
                let residual = n - pq.normal(k);
                sums.cost += w * residual.norm_squared() / 2.0;
                let Some((along_i, along_j, z)) = slopes_and_depth(render, k, i, j) else {
                    continue;
                };
                let point = camera.ray(i, j) * z;
                // The pixel's motion with the surface point's motion in the camera frame.
                let projection = Matrix2x3::new(
                    camera.fx / z,
                    0.0,
                    -camera.fx * point.x / (z * z),
                    0.0,
                    camera.fy / z,
                    -camera.fy * point.y / (z * z),
                );
                let slope = nalgebra::Matrix3x2::from_columns(&[along_i, along_j]) * projection;
                // Moving the camera by (v, ω) moves the point by −v − ω × p in its frame, and the point's
                // normal N(u) is seen at u + flow: at a fixed pixel the render's normal loses slope · flow
                // and turns by −ω × n.
                let turn = -slope * point.cross_matrix() + n.cross_matrix();
                let mut jacobian = Matrix3x6::zeros();
                jacobian.fixed_view_mut::<3, 3>(0, 0).copy_from(&slope);
                jacobian.fixed_view_mut::<3, 3>(0, 3).copy_from(&turn);
                sums.gradient += w * jacobian.transpose() * residual;
                sums.hessian += w * jacobian.transpose() * jacobian;
            }
            sums
        };
        let Sums {
            total,
            cost,
            gradient,
            hessian,
        } = (0..height)
            .into_par_iter()
            .map(row)
            // Rows summed in their order, not in the tree rayon's work stealing happens to split: the same
            // pose gives the same step on every run.
            .collect::<Vec<Sums>>()
            .into_iter()
            .fold(Sums::default(), Sums::add);
        if total <= 0.0 {
            return None;
        }
        Some(Linearisation {
            cost: cost / total,
            gradient: gradient / total,
            hessian: hessian / total,
        })
    }
}

/// A linearisation's sums over pixels, before they are divided by the total weight.
#[derive(Debug, Clone, Copy)]
struct Sums {
    total: f64,
    cost: f64,
    gradient: Vector6<f64>,
    hessian: Matrix6<f64>,
}

impl Default for Sums {
    fn default() -> Self {
        Self {
            total: 0.0,
            cost: 0.0,
            gradient: Vector6::zeros(),
            hessian: Matrix6::zeros(),
        }
    }
}

impl Sums {
    fn add(self, other: Self) -> Self {
        Self {
            total: self.total + other.total,
            cost: self.cost + other.cost,
            gradient: self.gradient + other.gradient,
            hessian: self.hessian + other.hessian,
        }
    }
}

/// The render's normal's rate of change per pixel at `k` along one image axis (`at` its coordinate on that axis
/// of `len`, neighbours `stride` apart): central where both neighbours see a surface, one-sided where one does.
/// Across an occluding edge it is the jump from one surface to the other, which is how the edge's motion
/// changes the image, as an intensity edge does in Lucas–Kanade.
fn normal_slope(
    render: &Render,
    k: usize,
    at: usize,
    len: usize,
    stride: usize,
) -> Option<Vector3<f64>> {
    let before = (at > 0 && render.seen[k - stride]).then(|| k - stride);
    let after = (at + 1 < len && render.seen[k + stride]).then(|| k + stride);
    match (before, after) {
        (Some(b), Some(a)) => Some((render.normal[a] - render.normal[b]) / 2.0),
        (Some(b), None) => Some(render.normal[k] - render.normal[b]),
        (None, Some(a)) => Some(render.normal[a] - render.normal[k]),
        (None, None) => None,
    }
}

/// The render's normal slopes along the rows and the columns at pixel `k` = (`i`, `j`), and its depth: what a
/// pixel's normal changes by as the view slides across it. `None` where the normal has no slope there.
fn slopes_and_depth(
    render: &Render,
    k: usize,
    i: usize,
    j: usize,
) -> Option<(Vector3<f64>, Vector3<f64>, f64)> {
    let (width, height) = (render.width, render.height);
    let along_i = normal_slope(render, k, i, width, 1)?;
    let along_j = normal_slope(render, k, j, height, width)?;
    Some((along_i, along_j, nearest_depth(render, i, j)))
}

/// The nearest depth seen at `(i, j)` and its four neighbours: an occluding edge moves with its nearer side.
fn nearest_depth(render: &Render, i: usize, j: usize) -> f64 {
    let (width, height) = (render.width, render.height);
    let k = j * width + i;
    let mut z = render.depth[k];
    let neighbours = [
        (i > 0).then(|| k - 1),
        (i + 1 < width).then(|| k + 1),
        (j > 0).then(|| k - width),
        (j + 1 < height).then(|| k + width),
    ];
    for m in neighbours.into_iter().flatten() {
        if render.seen[m] {
            z = z.min(render.depth[m]);
        }
    }
    z
}

/// The pixels both images can be compared at: the logarithms of the video's linear red and of the render's
/// shading. Logarithms, because the 1/r² falloff spans decades and the bright near wall would otherwise be all
/// that counts.
fn paired_log_intensities(observed: &Observation<'_>, render: &Render) -> Vec<(f64, f64)> {
    let video = observed.video;
    (0..video.rgb.len().min(render.shading.len()))
        .filter(|&k| video.in_view[k] && !video.saturated[k])
        .map(|k| {
            (
                f64::from(video.rgb[k][0]).max(1e-4).ln(),
                render.shading[k].max(1e-4).ln(),
            )
        })
        .collect()
}

/// Normalised cross-correlation of the video's intensity with the render's shading: blind to the exposure and
/// the albedo's mean, not to its texture.
#[derive(Debug, Clone, Copy, Default)]
pub struct IntensityNcc;

impl Similarity for IntensityNcc {
    fn name(&self) -> &'static str {
        "ncc"
    }

    fn score(&self, observed: &Observation<'_>, render: &Render) -> f64 {
        let pairs = paired_log_intensities(observed, render);
        let n = pairs.len() as f64;
        if n < 2.0 {
            return 0.0;
        }
        let (ma, mb) = pairs
            .iter()
            .fold((0.0, 0.0), |(x, y), (a, b)| (x + a / n, y + b / n));
        let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
        for (a, b) in &pairs {
            ab += (a - ma) * (b - mb);
            aa += (a - ma) * (a - ma);
            bb += (b - mb) * (b - mb);
        }
        if aa <= 0.0 || bb <= 0.0 {
            return 0.0;
        }
        ab / (aa * bb).sqrt()
    }
}

/// Normalised mutual information (Studholme's (H(A) + H(B)) / H(A, B), minus 1 so that unrelated images score
/// 0 and identical ones 1) of the log intensities, in 32 bins each.
#[derive(Debug, Clone, Copy, Default)]
pub struct MutualInformation;

impl Similarity for MutualInformation {
    fn name(&self) -> &'static str {
        "nmi"
    }

    fn score(&self, observed: &Observation<'_>, render: &Render) -> f64 {
        const BINS: usize = 32;
        let pairs = paired_log_intensities(observed, render);
        if pairs.len() < 2 {
            return 0.0;
        }
        let range = |pick: fn(&(f64, f64)) -> f64| {
            pairs
                .iter()
                .map(pick)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                    (lo.min(v), hi.max(v))
                })
        };
        let (a_range, b_range) = (range(|p| p.0), range(|p| p.1));
        let bin = |v: f64, (lo, hi): (f64, f64)| {
            if hi > lo {
                (((v - lo) / (hi - lo)) * BINS as f64).min(BINS as f64 - 1.0) as usize
            } else {
                0
            }
        };
        let mut joint = vec![0f64; BINS * BINS];
        for &(a, b) in &pairs {
            joint[bin(a, a_range) * BINS + bin(b, b_range)] += 1.0;
        }
        let n = pairs.len() as f64;
        let entropy = |counts: &mut dyn Iterator<Item = f64>| -> f64 {
            counts
                .filter(|&c| c > 0.0)
                .map(|c| {
                    let p = c / n;
                    -p * p.ln()
                })
                .sum()
        };
        let h_a = entropy(&mut (0..BINS).map(|i| joint[i * BINS..(i + 1) * BINS].iter().sum()));
        let h_b = entropy(&mut (0..BINS).map(|j| (0..BINS).map(|i| joint[i * BINS + j]).sum()));
        let h_ab = entropy(&mut joint.iter().copied());
        if h_ab <= 0.0 {
            return 0.0;
        }
        (h_a + h_b) / h_ab - 1.0
    }
}

/// Every measure carina has, the paper's first.
pub fn all_measures() -> Vec<Box<dyn Similarity>> {
    vec![
        Box::new(PqAgreement),
        Box::new(IntensityNcc),
        Box::new(MutualInformation),
    ]
}
