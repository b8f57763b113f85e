//! How alike a video field and a render are, the measure the pose search climbs. pq-space agreement is the
//! paper's; the intensity measures are what it is compared against.
//!
//! Every measure is higher for more alike, at most 1, and looks only at pixels the lens saw. A render that sees no
//! wall where the video shows one (or the reverse) scores lower for it, so that a pose outside the airway cannot
//! look good by seeing nothing.

use super::pq_space::ShadedField;
use super::video_field::VideoField;
use crate::render::Render;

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
}

/// The paper's measure: the reliability-weighted mean cosine between the video's and the render's normals. A
/// pixel the video trusts but where the render sees no wall counts as no agreement.
#[derive(Debug, Clone, Copy, Default)]
pub struct PqAgreement;

impl Similarity for PqAgreement {
    fn name(&self) -> &'static str {
        "pq"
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
