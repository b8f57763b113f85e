//! The turn of the view about its axis from one field to the next, read from the video alone. The mucosa's
//! texture (its vessels, its folds, its mottling) is fixed to the wall and turns with the scope, so two fields
//! 20 ms apart say how far the hand turned between them even where the airway's shape says nothing of the roll
//! (down a straight, round bronchus), and without any render.
//!
//! Each field is sampled on rings about the optical axis in the undistorted image plane (the lens's distortion
//! taken out, so that a turn of the camera about its axis is a shift along the rings' angle and nothing else),
//! in log light so that the light's fall with distance (a product) becomes a sum the rings' high-pass removes.
//! The turn is the angular shift that best correlates the two fields' rings; a ring may match the other field's
//! ring a step in or out, as moving along the bronchus carries the texture outwards.

use image::RgbImage;
use nalgebra::Vector2;
use rayon::prelude::*;

use super::video_field::{FieldParity, FieldSampler, SensorResponse};
use crate::camera::CameraCalibration;

/// How a field is sampled and how far a turn is looked for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TurnOptions {
    /// Rings about the axis, spaced evenly in log radius.
    pub rings: usize,
    /// Samples round each ring.
    pub angles: usize,
    /// The innermost ring's radius in the image plane (tan of the angle off the axis); the outermost is the
    /// widest circle the frame holds whole.
    pub inner: f64,
    /// The largest turn between two fields looked for, degrees (a hand turns a scope some tens of degrees a
    /// second: a few degrees in 20 ms).
    pub max_turn_deg: f64,
    /// The high-pass along each ring: the shading over this many degrees is taken out, the texture kept.
    pub smooth_deg: f64,
    /// Light below this (linear, 0–1) is the dark far lumen or outside the lens's circle: no texture there.
    pub dark: f32,
    /// A turn whose correlation is below this is not told (a damaged field, a field all lumen or all blur).
    pub min_correlation: f64,
    /// Where two fields do not agree as they are, the view may have swung between them (a hand swings a scope
    /// by up to a few degrees a field as it turns it, and the rings, about the axis, then no longer meet the
    /// same wall): swings up to this far (degrees) are looked for, `swing_steps` sizes of it in 12 directions.
    /// 0 looks for none.
    pub max_swing_deg: f64,
    pub swing_steps: usize,
}

impl Default for TurnOptions {
    fn default() -> Self {
        Self {
            rings: 24,
            angles: 360,
            inner: 0.12,
            max_turn_deg: 10.0,
            smooth_deg: 20.0,
            dark: 0.004,
            min_correlation: 0.35,
            max_swing_deg: 3.0,
            swing_steps: 3,
        }
    }
}

/// One field's texture on the rings: high-passed log light, ring by ring, and which samples saw texture.
#[derive(Debug, Clone, PartialEq)]
pub struct RingTexture {
    rings: usize,
    angles: usize,
    /// The innermost ring's radius, and the log of one ring's radius over the one inside it.
    inner: f64,
    ratio: f64,
    values: Vec<f32>,
    /// 1 where the sample saw texture, else 0; and the values times it: the correlation's sums without a branch.
    mask: Vec<f32>,
    masked: Vec<f32>,
}

/// The turn between two fields: degrees of the camera's own turn about its view axis, positive as the roll of
/// [`super::rolled`] (the image content turns the other way), and how well the fields agree at it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageTurn {
    pub degrees: f64,
    pub correlation: f64,
}

/// Where each ring sample's 2 × 2 points fall in the frames of one video (one size, one field, one lens): the
/// lens's distortion worked out once, not for every field.
#[derive(Debug, Clone, PartialEq)]
pub struct RingLayout {
    parity: FieldParity,
    size: (u32, u32),
    rings: usize,
    angles: usize,
    inner: f64,
    ratio: f64,
    /// Four per sample, ring by ring; `None` outside the frame.
    points: Vec<Option<(f64, f64)>>,
}

impl RingLayout {
    /// The rings of `options` on frames like `frame` (its size; any frame of the video will do), field `parity`,
    /// through `calibration`, turned by `turn` radians (a field as a camera turned so about its axis would sample
    /// it, parallax aside: for tests); `None` where the frame has no field or too little of the lens's view.
    pub fn new(
        frame: &RgbImage,
        parity: FieldParity,
        calibration: &CameraCalibration,
        options: &TurnOptions,
        turn: f64,
    ) -> Option<Self> {
        let response = SensorResponse::default();
        let sampler = FieldSampler::new(frame, parity, calibration, &response)?;
        let outer = widest_circle(&sampler)?;
        let (rings, angles) = (options.rings.max(2), options.angles.max(8));
        if outer <= options.inner * 1.5 {
            return None;
        }
        let ratio = (outer / options.inner).ln() / (rings - 1) as f64;
        // Each sample the mean over its own cell of the ring (2 × 2 points across its angle and radius): the
        // frame's texture is finer than the outer rings' samples, and sampled at points it would alias, which
        // draws a fraction of a sample's turn off its true value.
        let cell = std::f64::consts::TAU / angles as f64;
        let mut points = Vec::with_capacity(rings * angles * 4);
        for k in 0..rings {
            for a in 0..angles {
                for dk in [-0.25, 0.25] {
                    let radius = options.inner * (ratio * (k as f64 + dk)).exp();
                    for da in [-0.25, 0.25] {
                        let theta = cell * (a as f64 + da) + turn;
                        points.push(
                            sampler
                                .position(Vector2::new(radius * theta.cos(), radius * theta.sin())),
                        );
                    }
                }
            }
        }
        Some(Self {
            parity,
            size: frame.dimensions(),
            rings,
            angles,
            inner: options.inner,
            ratio,
            points,
        })
    }

    /// Whether `frame`'s field `parity` is laid out so.
    pub fn fits(&self, frame: &RgbImage, parity: FieldParity) -> bool {
        self.parity == parity && self.size == frame.dimensions()
    }
}

impl RingTexture {
    /// The field `parity` of `frame`, through `calibration`, on the rings of `options`; `None` where the frame has
    /// no field to sample.
    pub fn of_field(
        frame: &RgbImage,
        parity: FieldParity,
        calibration: &CameraCalibration,
        response: &SensorResponse,
        options: &TurnOptions,
    ) -> Option<Self> {
        let layout = RingLayout::new(frame, parity, calibration, options, 0.0)?;
        Self::of_frame(&layout, frame, calibration, response, options)
    }

    /// `frame`'s field on the rings of `layout` (made for frames of its size and field order).
    pub fn of_frame(
        layout: &RingLayout,
        frame: &RgbImage,
        calibration: &CameraCalibration,
        response: &SensorResponse,
        options: &TurnOptions,
    ) -> Option<Self> {
        if layout.size != frame.dimensions() {
            return None;
        }
        let sampler = FieldSampler::new(frame, layout.parity, calibration, response)?;
        let (rings, angles) = (layout.rings, layout.angles);
        let mut values = vec![0f32; rings * angles];
        let mut mask = vec![0f32; rings * angles];
        for (i, cell) in layout.points.chunks_exact(4).enumerate() {
            let (mut sum, mut seen, mut clipped) = (0f32, 0u32, false);
            for at in cell.iter().flatten() {
                let (rgb, clip) = sampler.at_position(*at);
                sum += (rgb[0] + rgb[1] + rgb[2]) / 3.0;
                seen += 1;
                clipped |= clip;
            }
            let light = sum / seen.max(1) as f32;
            if seen == 4 && !clipped && light > options.dark {
                values[i] = light.ln();
                mask[i] = 1.0;
            }
        }
        let mut texture = Self {
            rings,
            angles,
            inner: layout.inner,
            ratio: layout.ratio,
            values,
            mask,
            masked: Vec::new(),
        };
        texture.smooth_along(3);
        texture.high_pass(options.smooth_deg);
        texture.masked = texture
            .values
            .iter()
            .zip(&texture.mask)
            .map(|(v, m)| v * m)
            .collect();
        Some(texture)
    }

    /// Ring `k`'s radius in the image plane.
    fn ring_radius(&self, k: usize) -> f64 {
        self.inner * (self.ratio * k as f64).exp()
    }

    /// Whether sample `i` saw texture.
    fn saw(&self, i: usize) -> bool {
        self.mask[i] > 0.0
    }

    /// Each ring smoothed `times` by 1-2-1 along its angle (where a sample and both neighbours saw texture): what
    /// is left near the rings' sampling limit is what linear interpolation between samples gets wrong, and it
    /// would draw a fraction of a sample's turn away from its value.
    fn smooth_along(&mut self, times: usize) {
        let n = self.angles;
        for _ in 0..times {
            for k in 0..self.rings {
                let row = k * n;
                let before: Vec<f32> = self.values[row..row + n].to_vec();
                for j in 0..n {
                    let (l, r) = (row + (j + n - 1) % n, row + (j + 1) % n);
                    if self.saw(row + j) && self.saw(l) && self.saw(r) {
                        self.values[row + j] = 0.25
                            * (before[(j + n - 1) % n] + 2.0 * before[j] + before[(j + 1) % n]);
                    }
                }
            }
        }
    }

    /// Each ring less its running mean over `window_deg` (over the samples that saw texture).
    fn high_pass(&mut self, window_deg: f64) {
        let n = self.angles;
        let half = ((window_deg / 360.0 * n as f64) / 2.0).round().max(1.0) as isize;
        for k in 0..self.rings {
            let row = k * n;
            let (values, mask) = (&self.values[row..row + n], &self.mask[row..row + n]);
            // Circular running sums, as prefix sums over the ring laid out three times.
            let mut sum = vec![0f64; 3 * n + 1];
            let mut count = vec![0f64; 3 * n + 1];
            for i in 0..3 * n {
                let j = i % n;
                sum[i + 1] = sum[i] + f64::from(values[j] * mask[j]);
                count[i + 1] = count[i] + f64::from(mask[j]);
            }
            let mut out = vec![0f32; n];
            for (j, o) in out.iter_mut().enumerate() {
                if mask[j] == 0.0 {
                    continue;
                }
                let lo = (n as isize + j as isize - half) as usize;
                let hi = (n as isize + j as isize + half + 1) as usize;
                let c = count[hi] - count[lo];
                *o = (f64::from(values[j]) - (sum[hi] - sum[lo]) / c) as f32;
            }
            self.values[row..row + n].copy_from_slice(&out);
        }
    }

    /// The correlation of `self` (the later field) with `earlier` at a shift of `shift` samples and a ring offset
    /// of `ring_offset` (this field's ring k against the earlier's ring k − offset): normalised over the pairs
    /// both saw.
    fn correlation(&self, earlier: &RingTexture, shift: isize, ring_offset: isize) -> f64 {
        let n = self.angles;
        let shift = shift.rem_euclid(n as isize) as usize;
        let (mut ab, mut aa, mut bb) = (0f32, 0f32, 0f32);
        for k in 0..self.rings as isize {
            let e = k - ring_offset;
            if e < 0 || e >= earlier.rings as isize {
                continue;
            }
            let (row, erow) = (k as usize * n, e as usize * n);
            let (x, mx) = (&self.masked[row..row + n], &self.mask[row..row + n]);
            let (y, my) = (
                &earlier.masked[erow..erow + n],
                &earlier.mask[erow..erow + n],
            );
            // The later's sample a against the earlier's a − shift: two runs, either side of the wrap.
            for (a0, b0, len) in [(shift, 0, n - shift), (0, n - shift, shift)] {
                let (p, q, r) = masked_products(
                    &x[a0..a0 + len],
                    &mx[a0..a0 + len],
                    &y[b0..b0 + len],
                    &my[b0..b0 + len],
                );
                ab += p;
                aa += q;
                bb += r;
            }
        }
        if aa <= 0.0 || bb <= 0.0 {
            return 0.0;
        }
        f64::from(ab) / (f64::from(aa) * f64::from(bb)).sqrt()
    }
}

/// Σ x·y, Σ x²·my and Σ y²·mx over runs of equal length. Summed in lanes of eight, so that the compiler can keep
/// them in vector registers (one running sum each would be a chain of dependent additions it may not reorder):
/// of the turn's own work, this is the largest part in a profile of the tracking benchmark (some two fifths).
fn masked_products(x: &[f32], mx: &[f32], y: &[f32], my: &[f32]) -> (f32, f32, f32) {
    const LANES: usize = 8;
    let (mut ab, mut aa, mut bb) = ([0f32; LANES], [0f32; LANES], [0f32; LANES]);
    let chunks = x
        .chunks_exact(LANES)
        .zip(mx.chunks_exact(LANES))
        .zip(y.chunks_exact(LANES).zip(my.chunks_exact(LANES)));
    for ((x, mx), (y, my)) in chunks {
        for l in 0..LANES {
            ab[l] += x[l] * y[l];
            aa[l] += x[l] * x[l] * my[l];
            bb[l] += y[l] * y[l] * mx[l];
        }
    }
    let (mut p, mut q, mut r) = (ab.iter().sum(), aa.iter().sum(), bb.iter().sum::<f32>());
    let tail = x.len() - x.len() % LANES;
    for i in tail..x.len() {
        p += x[i] * y[i];
        q += x[i] * x[i] * my[i];
        r += y[i] * y[i] * mx[i];
    }
    (p, q, r)
}

impl RingTexture {
    /// The texture at fractional ring `u` and angle `v`, bilinear, with its slopes along both; `None` off the
    /// rings or where a neighbour saw no texture.
    fn sample(&self, u: f64, v: f64) -> Option<(f64, f64, f64)> {
        let (k0, j0) = (u.floor(), v.floor());
        if k0 < 0.0 || k0 + 1.0 >= self.rings as f64 {
            return None;
        }
        let (tu, tv) = (u - k0, v - j0);
        let n = self.angles as isize;
        let at = |k: f64, j: f64| {
            let i = k as usize * self.angles + (j as isize).rem_euclid(n) as usize;
            self.saw(i).then(|| f64::from(self.values[i]))
        };
        let (a, b, c, d) = (
            at(k0, j0)?,
            at(k0, j0 + 1.0)?,
            at(k0 + 1.0, j0)?,
            at(k0 + 1.0, j0 + 1.0)?,
        );
        let value = (1.0 - tu) * ((1.0 - tv) * a + tv * b) + tu * ((1.0 - tv) * c + tv * d);
        let du = (1.0 - tv) * (c - a) + tv * (d - b);
        let dv = (1.0 - tu) * (b - a) + tu * (d - c);
        Some((value, du, dv))
    }

    /// The turn from `start_deg` refined by Gauss–Newton on the squared difference between the two fields carried
    /// to the instant halfway between them by the flow between them: the turn about the axis, a shift of the whole
    /// image and each ring's own outward spread (moving along a bronchus spreads the near wall faster than the
    /// far). Without the shift and the spread, the wall's flow round a lumen seen off-centre, where half the
    /// rings are dark, leaves a turn of some hundredths of a degree a field that a steady motion adds up; and
    /// carrying only one field, interpolated, against the other, sampled, draws the turn to whole samples. The
    /// turn moves a point along its ring exactly; the shift and the spread, small between two fields, are taken to
    /// first order in the rings' coordinates. Returns the turn and the shift, the later field's content against
    /// the earlier's, in the image plane.
    fn refine_turn(
        &self,
        earlier: &RingTexture,
        start_deg: f64,
        start_spread: f64,
    ) -> Option<(f64, Vector2<f64>)> {
        let rings = self.rings;
        let unknowns = 3 + rings;
        let mut x = nalgebra::DVector::<f64>::zeros(unknowns);
        // The content's turn in the image (radians), against the camera's.
        x[0] = -start_deg.to_radians();
        for k in 0..rings {
            x[3 + k] = start_spread;
        }
        let step = std::f64::consts::TAU / self.angles as f64;
        let radii: Vec<f64> = (0..rings).map(|k| self.ring_radius(k)).collect();
        let directions: Vec<(f64, f64)> = (0..self.angles)
            .map(|a| (step * a as f64).sin_cos())
            .map(|(s, c)| (c, s))
            .collect();
        let mut normal = nalgebra::DMatrix::<f64>::zeros(unknowns, unknowns);
        let mut rhs = nalgebra::DVector::<f64>::zeros(unknowns);
        let mut pairs: Vec<Pair> = Vec::with_capacity(rings * self.angles);
        for _ in 0..6 {
            normal.fill(0.0);
            rhs.fill(0.0);
            pairs.clear();
            let (mut ab, mut bb) = (0f64, 0f64);
            for (k, &radius) in radii.iter().enumerate() {
                for (a, &(c, s)) in directions.iter().enumerate() {
                    // The shift along the ring's outward and round directions, over the radius.
                    let (out, round) = (
                        (x[1] * c + x[2] * s) / radius,
                        (-x[1] * s + x[2] * c) / radius,
                    );
                    // Per unit of each unknown: the ring coordinate u and the angle coordinate v moved, for the
                    // earlier field carried by half the flow back (the later one moves the other way).
                    let du = [
                        0.0,
                        -c / (radius * self.ratio),
                        -s / (radius * self.ratio),
                        -1.0 / self.ratio,
                    ];
                    let dv = [-1.0 / step, s / (radius * step), -c / (radius * step), 0.0];
                    let half_u = 0.5 * (-(x[3 + k] + out) / self.ratio);
                    let half_v = 0.5 * ((-x[0] - round) / step);
                    let (k, a) = (k as f64, a as f64);
                    let (Some((ve, eu, ev)), Some((vl, lu, lv))) = (
                        earlier.sample(k + half_u, a + half_v),
                        self.sample(k - half_u, a - half_v),
                    ) else {
                        continue;
                    };
                    let de: [f64; 4] = std::array::from_fn(|m| 0.5 * (eu * du[m] + ev * dv[m]));
                    let dl: [f64; 4] = std::array::from_fn(|m| -0.5 * (lu * du[m] + lv * dv[m]));
                    ab += vl * ve;
                    bb += ve * ve;
                    pairs.push(Pair {
                        ring: k as usize,
                        later: vl,
                        earlier: ve,
                        later_slope: dl,
                        earlier_slope: de,
                    });
                }
            }
            if bb <= 0.0 || pairs.len() < 100 {
                return None;
            }
            let gain = ab / bb;
            // The normal equations by blocks: the three shared unknowns, each ring's spread against them, and the
            // spreads' own diagonal (no ring's spread meets another's).
            let mut shared = [[0f64; 3]; 3];
            let mut cross = vec![[0f64; 3]; rings];
            let mut own = vec![0f64; rings];
            let mut shared_rhs = [0f64; 3];
            let mut own_rhs = vec![0f64; rings];
            for pair in &pairs {
                let residual = pair.later - gain * pair.earlier;
                let j: [f64; 4] =
                    std::array::from_fn(|m| pair.later_slope[m] - gain * pair.earlier_slope[m]);
                for m in 0..3 {
                    shared_rhs[m] -= j[m] * residual;
                    for l in 0..3 {
                        shared[m][l] += j[m] * j[l];
                    }
                    cross[pair.ring][m] += j[m] * j[3];
                }
                own[pair.ring] += j[3] * j[3];
                own_rhs[pair.ring] -= j[3] * residual;
            }
            for m in 0..3 {
                rhs[m] = shared_rhs[m];
                for l in 0..3 {
                    normal[(m, l)] = shared[m][l];
                }
            }
            for k in 0..rings {
                rhs[3 + k] = own_rhs[k];
                normal[(3 + k, 3 + k)] = own[k];
                for m in 0..3 {
                    normal[(m, 3 + k)] = cross[k][m];
                    normal[(3 + k, m)] = cross[k][m];
                }
            }
            // A little damping keeps a ring that saw little from swinging its spread.
            for d in 0..unknowns {
                normal[(d, d)] = normal[(d, d)] * (1.0 + 1e-3) + 1e-9;
            }
            let delta = normal.clone().lu().solve(&rhs)?;
            x += &delta;
            if delta[0].abs() < 2e-5 {
                break;
            }
        }
        let degrees = -x[0].to_degrees();
        let shift = Vector2::new(x[1], x[2]);
        (degrees.is_finite() && shift.iter().all(|v| v.is_finite())).then_some((degrees, shift))
    }
}

/// The directions a swing of the view is looked for in, evenly round the axis.
const SWING_DIRECTIONS: usize = 12;
/// A shift left by the refinement below this (in the image plane: 0.1° of swing) is not carried further, and a
/// swing is carried at most this many times.
const SMALL_SHIFT: f64 = 0.0017;
const MAX_SWING_STEPS: usize = 3;

impl RingTexture {
    /// The texture a camera swung by `swing` (a rotation vector across its view, radians, in its own x and y)
    /// would have seen on the same rings, from this one: the rings' points carried by the swing into this field's
    /// view and sampled there. A swing, unlike a turn, moves the wall across the rings, and the parallax of a wall
    /// some millimetres away over the lens's travel in 20 ms is left to the refinement's shift.
    fn swung(&self, swing: Vector2<f64>) -> RingTexture {
        let rotation =
            nalgebra::Rotation3::from_scaled_axis(nalgebra::Vector3::new(swing.x, swing.y, 0.0));
        let step = std::f64::consts::TAU / self.angles as f64;
        let mut values = vec![0f32; self.values.len()];
        let mut mask = vec![0f32; self.values.len()];
        let round: Vec<(f64, f64)> = (0..self.angles)
            .map(|a| (step * a as f64).sin_cos())
            .collect();
        for k in 0..self.rings {
            let radius = self.ring_radius(k);
            for (a, &(s, c)) in round.iter().enumerate() {
                let ray = rotation * nalgebra::Vector3::new(radius * c, radius * s, 1.0);
                if ray.z <= 0.0 {
                    continue;
                }
                let (x, y) = (ray.x / ray.z, ray.y / ray.z);
                let u = ((x * x + y * y).sqrt() / self.inner).ln() / self.ratio;
                let v = y.atan2(x).rem_euclid(std::f64::consts::TAU) / step;
                if let Some((value, _, _)) = self.sample(u, v) {
                    let i = k * self.angles + a;
                    values[i] = value as f32;
                    mask[i] = 1.0;
                }
            }
        }
        let masked = values.iter().zip(&mask).map(|(v, m)| v * m).collect();
        RingTexture {
            values,
            mask,
            masked,
            ..self.clone()
        }
    }
}

/// One sample both fields saw, for the Gauss–Newton step: its ring, the two values, and how each moves with the
/// unknowns (the turn, the shift's two parts, the ring's spread).
struct Pair {
    ring: usize,
    later: f64,
    earlier: f64,
    later_slope: [f64; 4],
    earlier_slope: [f64; 4],
}

/// The widest circle about the axis the frame holds whole (its radius in the image plane), found along the
/// frame's shorter half-axes.
fn widest_circle(sampler: &FieldSampler<'_>) -> Option<f64> {
    let directions = [
        Vector2::new(1.0, 0.0),
        Vector2::new(-1.0, 0.0),
        Vector2::new(0.0, 1.0),
        Vector2::new(0.0, -1.0),
    ];
    sampler.at(Vector2::zeros())?;
    let mut widest = f64::INFINITY;
    for d in directions {
        let (mut inside, mut outside) = (0.0, 0.05);
        while sampler.at(d * outside).is_some() {
            inside = outside;
            outside *= 2.0;
            if outside > 64.0 {
                break;
            }
        }
        for _ in 0..30 {
            let mid = 0.5 * (inside + outside);
            if sampler.at(d * mid).is_some() {
                inside = mid;
            } else {
                outside = mid;
            }
        }
        widest = widest.min(inside);
    }
    (widest.is_finite() && widest > 0.0).then_some(0.98 * widest)
}

/// The camera's turn about its axis from `earlier` to `later` (fields sampled alike), or `None` where their
/// textures do not agree at any turn within `options.max_turn_deg`.
pub fn image_turn(
    earlier: &RingTexture,
    later: &RingTexture,
    options: &TurnOptions,
) -> Option<ImageTurn> {
    if earlier.rings != later.rings || earlier.angles != later.angles {
        return None;
    }
    let n = later.angles;
    let step = 360.0 / n as f64;
    let reach = (options.max_turn_deg / step).ceil() as isize;
    let peak_of = |earlier: &RingTexture| {
        let mut best: Option<(f64, isize, isize)> = None;
        for ring_offset in -1..=1 {
            for shift in -reach..=reach {
                let c = later.correlation(earlier, shift, ring_offset);
                if best.is_none_or(|(b, _, _)| c > b) {
                    best = Some((c, shift, ring_offset));
                }
            }
        }
        best
    };
    let (mut peak, mut shift, mut ring_offset) = peak_of(earlier)?;
    // The swing (a rotation vector across the view, radians) that carries the earlier field to the later one's
    // view, where the view swung between them; and the earlier field as seen so.
    let mut swing = Vector2::zeros();
    let mut swung: Option<RingTexture> = None;
    if peak < options.min_correlation && options.max_swing_deg > 0.0 {
        // Smallest swings first, the 12 directions of one size side by side; the first size that brings the
        // fields to agree is taken (the refinement below carries the swing on from there). A field the swing
        // search runs for costs some fifty times one that agrees as it is.
        let steps = options.swing_steps.max(1);
        for size in 1..=steps {
            let magnitude = (options.max_swing_deg * size as f64 / steps as f64).to_radians();
            let candidates: Vec<_> = (0..SWING_DIRECTIONS)
                .into_par_iter()
                .map(|direction| {
                    let (s, c) = (std::f64::consts::TAU * direction as f64
                        / SWING_DIRECTIONS as f64)
                        .sin_cos();
                    let candidate_swing = Vector2::new(c, s) * magnitude;
                    let candidate = earlier.swung(candidate_swing);
                    let found = peak_of(&candidate);
                    (candidate_swing, candidate, found)
                })
                .collect();
            for (candidate_swing, candidate, found) in candidates {
                if let Some(found) = found.filter(|found| found.0 > peak) {
                    (peak, shift, ring_offset) = found;
                    (swing, swung) = (candidate_swing, Some(candidate));
                }
            }
            if peak >= options.min_correlation {
                break;
            }
        }
    }
    if peak < options.min_correlation || shift.abs() == reach {
        return None;
    }
    let coarse = -(shift as f64) * step;
    let spread = ring_offset as f64 * later.ratio;
    let (mut degrees, mut moved) =
        later.refine_turn(swung.as_ref().unwrap_or(earlier), coarse, spread)?;
    // The refinement's shift is the swing's first order only, and a swing of a degree or more, the rings'
    // outer parts moving further than their middle, draws the turn: the earlier field is carried through the
    // swing the shift says and the turn refined again, until what is left of the shift is small.
    if options.max_swing_deg > 0.0 {
        for _ in 0..MAX_SWING_STEPS {
            if moved.norm() < SMALL_SHIFT {
                break;
            }
            // A swing about the camera's x moves the content along y, about y along −x.
            swing += Vector2::new(moved.y, -moved.x);
            if swing.norm() > 2.0 * options.max_swing_deg.to_radians() {
                return None;
            }
            let carried = earlier.swung(swing);
            (degrees, moved) = later.refine_turn(&carried, degrees, spread)?;
            swung = Some(carried);
        }
    }
    if (degrees - coarse).abs() > 4.0 * step {
        return None;
    }
    let correlation = match &swung {
        Some(carried) => {
            later.correlation(carried, -(degrees / step).round() as isize, ring_offset)
        }
        None => peak,
    };
    if correlation < options.min_correlation {
        return None;
    }
    // The content at angle θ in the later field was at θ − shift in the earlier: it turned by +shift in the image,
    // which the camera's turn about its view axis does the other way.
    Some(ImageTurn {
        degrees,
        correlation,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A mottled wall seen through a pinhole: the texture at image-plane point `p` (a sum of waves, some fine),
    /// the lumen dark in the middle.
    fn wall(p: Vector2<f64>) -> f64 {
        let (x, y) = (p.x, p.y);
        let mottle = (23.0 * x + 3.0 * (7.0 * y).sin()).sin()
            * (17.0 * y + 2.0 * (11.0 * x).cos()).cos()
            + 0.5 * (41.0 * x - 29.0 * y).sin()
            + 0.3 * (63.0 * y + 5.0 * x).cos();
        let lumen = (p.norm() / 0.25).min(1.0);
        (0.35 + 0.1 * mottle) * lumen
    }

    /// A 360 × 288 frame whose pixel at image-plane point p shows `wall(carry(p))`.
    fn frame(
        calibration: &CameraCalibration,
        carry: impl Fn(Vector2<f64>) -> Vector2<f64>,
    ) -> RgbImage {
        RgbImage::from_fn(360, 288, |i, j| {
            let p = Vector2::new(
                (f64::from(i) - calibration.cx) / calibration.fx,
                (f64::from(j) - calibration.cy) / calibration.fy,
            );
            let v = (255.0 * wall(carry(p)).clamp(0.0, 1.0).powf(1.0 / 2.2)).round() as u8;
            image::Rgb([v, v, v])
        })
    }

    fn turned(p: Vector2<f64>, degrees: f64) -> Vector2<f64> {
        let (s, c) = degrees.to_radians().sin_cos();
        Vector2::new(c * p.x - s * p.y, s * p.x + c * p.y)
    }

    fn textures(
        calibration: &CameraCalibration,
        later: impl Fn(Vector2<f64>) -> Vector2<f64>,
    ) -> (RingTexture, RingTexture) {
        let options = TurnOptions::default();
        let response = SensorResponse::default();
        let of = |f: &RgbImage| {
            RingTexture::of_field(f, FieldParity::Whole, calibration, &response, &options).unwrap()
        };
        (
            of(&frame(calibration, |p| p)),
            of(&frame(calibration, later)),
        )
    }

    #[test]
    fn a_camera_turned_about_its_axis_is_read_to_a_hundredth_of_a_degree() {
        let calibration = CameraCalibration::pinhole([360, 288], [160.0, 160.0], [179.5, 143.5]);
        for degrees in [-3.3, -0.8, 0.0, 0.37, 1.0, 4.2] {
            // A camera turned by +α about its view sees the wall turned by −α: the later pixel at p shows the
            // earlier content at p turned by +α.
            let (earlier, later) = textures(&calibration, |p| turned(p, degrees));
            let turn = image_turn(&earlier, &later, &TurnOptions::default()).unwrap();
            assert!(
                (turn.degrees - degrees).abs() < 0.01,
                "{degrees}° read as {:.4}°",
                turn.degrees
            );
            assert!(turn.correlation > 0.9, "{turn:?}");
        }
    }

    #[test]
    fn moving_along_the_bronchus_and_across_it_does_not_read_as_a_turn() {
        let calibration = CameraCalibration::pinhole([360, 288], [160.0, 160.0], [179.5, 143.5]);
        // The wall spreads out as the camera moves on (3 % a field) and shifts as it moves sideways, while it turns
        // by 0.6°.
        let (earlier, later) = textures(&calibration, |p| {
            turned(p, 0.6) * 0.97 + Vector2::new(0.004, -0.003)
        });
        let turn = image_turn(&earlier, &later, &TurnOptions::default()).unwrap();
        assert!((turn.degrees - 0.6).abs() < 0.03, "{turn:?}");
    }

    /// Where the later camera's pixel at `p` looks in the earlier camera's image, the later camera swung by
    /// `swing_deg` about the axis across its view at `across_deg` from x, and turned by `turn_deg` about its view.
    fn swung(p: Vector2<f64>, across_deg: f64, swing_deg: f64, turn_deg: f64) -> Vector2<f64> {
        let (s, c) = across_deg.to_radians().sin_cos();
        let swing = nalgebra::Rotation3::from_scaled_axis(
            nalgebra::Vector3::new(c, s, 0.0) * swing_deg.to_radians(),
        );
        let turn =
            nalgebra::Rotation3::from_scaled_axis(nalgebra::Vector3::z() * turn_deg.to_radians());
        let ray = swing * turn * nalgebra::Vector3::new(p.x, p.y, 1.0);
        Vector2::new(ray.x / ray.z, ray.y / ray.z)
    }

    #[test]
    fn a_turn_is_read_through_a_swing_of_the_view() {
        let calibration = CameraCalibration::pinhole([360, 288], [160.0, 160.0], [179.5, 143.5]);
        let without = TurnOptions {
            max_swing_deg: 0.0,
            ..TurnOptions::default()
        };
        for (across, swing, turn) in [(20.0, 2.0, 1.2), (-100.0, 2.6, -0.7), (170.0, 1.4, 2.5)] {
            let (earlier, later) = textures(&calibration, |p| swung(p, across, swing, turn));
            let plain = image_turn(&earlier, &later, &without);
            let read = image_turn(&earlier, &later, &TurnOptions::default()).unwrap();
            assert!(
                (read.degrees - turn).abs() < 0.05,
                "{turn}° swung {swing}° read as {read:?}"
            );
            // Without the swings the two larger go unread, and the smaller is read less well.
            assert!(
                plain.is_none_or(|p| (p.degrees - turn).abs() > (read.degrees - turn).abs()),
                "{plain:?} against {read:?}"
            );
            assert_eq!(plain.is_none(), swing >= 2.0, "{plain:?}");
        }
    }

    #[test]
    fn a_field_without_texture_or_turned_too_far_tells_no_turn() {
        let calibration = CameraCalibration::pinhole([360, 288], [160.0, 160.0], [179.5, 143.5]);
        let options = TurnOptions::default();
        let response = SensorResponse::default();
        let flat = RgbImage::from_pixel(360, 288, image::Rgb([90, 90, 90]));
        let blank =
            RingTexture::of_field(&flat, FieldParity::Whole, &calibration, &response, &options)
                .unwrap();
        let (earlier, _) = textures(&calibration, |p| p);
        assert_eq!(image_turn(&earlier, &blank, &options), None);
        // Further than the search reaches between two fields.
        let (earlier, later) = textures(&calibration, |p| turned(p, 25.0));
        assert_eq!(image_turn(&earlier, &later, &options), None);
    }
}
