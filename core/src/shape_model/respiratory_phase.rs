//! Stage 8 of the airway model: the respiratory phase from a 6-DoF reference sensor (paper Eq. 4):
//! b₁ = M · p_r (p_r p_rᵀ)⁻¹ = (M · p_r) / |p_r|², with s_r the mean-shape point nearest the sensor, p_r its three
//! rows of the first mode, and M the vector from s_r to the sensor. Taken literally M also holds the fixed offset
//! between the sensor and s_r (the sensor sits on the balloon, not on the airway), which shifts every b₁ by the
//! same amount, and the sensor moves as the balloon does, not exactly as s_r does (on the phantom its
//! excursion differs from s_r's by some per cent), which scales it. With sensor readings taken during the CT
//! phases, whose b₁ the model knows, both are calibrated by least squares (the offset alone from one reading);
//! with none, the recording's mean is taken as the model's mean and the scale left at 1.

use nalgebra::{Point3, Vector3};
use serde::Serialize;

use super::active_shape_model::ShapeModel;

#[derive(Debug, Clone, Serialize)]
pub struct PhaseFromSensor {
    /// The mean-shape point nearest the sensor, its index and position.
    pub point: usize,
    pub s_r: [f64; 3],
    /// Its rows of the first mode.
    pub p_r: [f64; 3],
    /// b₁ = scale · (Eq. 4) + offset.
    pub scale: f64,
    pub offset: f64,
    /// How the offset was found.
    pub calibration: &'static str,
}

impl PhaseFromSensor {
    /// `sensor` is a typical sensor position (CT coordinates), used to choose s_r. `calibration` pairs sensor
    /// readings taken during the CT phases with those phases' b₁; `recording` is used when there are none.
    pub fn new(
        model: &ShapeModel,
        sensor: &Point3<f64>,
        calibration: &[(Point3<f64>, f64)],
        recording: &[Point3<f64>],
    ) -> Option<Self> {
        let mode = model.modes.first()?;
        let (point, _) = (0..model.points())
            .map(|i| {
                let p = Point3::new(
                    model.mean[3 * i],
                    model.mean[3 * i + 1],
                    model.mean[3 * i + 2],
                );
                (i, (p - sensor).norm())
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))?;
        let s_r = Point3::new(
            model.mean[3 * point],
            model.mean[3 * point + 1],
            model.mean[3 * point + 2],
        );
        let p_r = Vector3::new(mode[3 * point], mode[3 * point + 1], mode[3 * point + 2]);
        if p_r.norm_squared() < 1e-18 {
            return None;
        }
        let mut me = Self {
            point,
            s_r: s_r.into(),
            p_r: p_r.into(),
            scale: 1.0,
            offset: 0.0,
            calibration: "none",
        };
        let n = calibration.len() as f64;
        let raw: Vec<f64> = calibration.iter().map(|(p, _)| me.raw(p)).collect();
        let mean_raw = raw.iter().sum::<f64>() / n.max(1.0);
        let mean_b = calibration.iter().map(|c| c.1).sum::<f64>() / n.max(1.0);
        let spread: f64 = raw.iter().map(|r| (r - mean_raw).powi(2)).sum();
        if calibration.len() >= 2 && spread > 1e-12 {
            me.scale = raw
                .iter()
                .zip(calibration)
                .map(|(r, c)| (r - mean_raw) * (c.1 - mean_b))
                .sum::<f64>()
                / spread;
            me.offset = mean_b - me.scale * mean_raw;
            me.calibration = "scale and offset fitted to sensor readings during the CT phases";
        } else if !calibration.is_empty() {
            me.offset = mean_b - mean_raw;
            me.calibration = "offset from a sensor reading during a CT phase";
        } else if !recording.is_empty() {
            me.offset = -recording.iter().map(|p| me.raw(p)).sum::<f64>() / recording.len() as f64;
            me.calibration = "the recording's mean taken as the model's mean";
        }
        Some(me)
    }

    /// Eq. 4 as written.
    pub fn raw(&self, sensor: &Point3<f64>) -> f64 {
        let p_r = Vector3::from(self.p_r);
        (sensor - Point3::from(self.s_r)).dot(&p_r) / p_r.norm_squared()
    }

    pub fn b1(&self, sensor: &Point3<f64>) -> f64 {
        self.scale * self.raw(sensor) + self.offset
    }
}

impl PhaseFromSensor {
    /// b₁ over a recording: `samples` are (time s, position in CT mm or `None` where the sensor was missing).
    /// Each valid sample's b₁ is the mean over the valid samples within ±`window_s`/2: the tracker's noise is far
    /// faster than breathing (0.4 s holds sixteen Aurora samples and a tenth of a breath).
    /// Missing samples stay missing.
    pub fn series(
        &self,
        samples: &[(f64, Option<Point3<f64>>)],
        window_s: f64,
    ) -> Vec<(f64, Option<f64>)> {
        let raw: Vec<(f64, Option<f64>)> = samples
            .iter()
            .map(|(t, p)| (*t, p.map(|p| self.b1(&p))))
            .collect();
        let half = window_s / 2.0;
        let mut lo = 0;
        let mut hi = 0;
        raw.iter()
            .map(|&(t, value)| {
                while lo < raw.len() && raw[lo].0 < t - half {
                    lo += 1;
                }
                while hi < raw.len() && raw[hi].0 <= t + half {
                    hi += 1;
                }
                let Some(_) = value else { return (t, None) };
                let near: Vec<f64> = raw[lo..hi].iter().filter_map(|r| r.1).collect();
                (t, Some(near.iter().sum::<f64>() / near.len() as f64))
            })
            .collect()
    }
}
