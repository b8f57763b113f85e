//! `dynamics.json`: learned AR(2) dynamics ([`Ar2Model`]) with what they were learned from, for a tracker to read
//! back. Matrices are written row by row; B is lower triangular (C = B Bᵀ).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::VersionedJson;
use crate::dynamics::Ar2Model;
use crate::FormatError;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DynamicsFile {
    /// What each component of the state is, in order (e.g. `x_mm`, `view_across_rad`).
    pub components: Vec<String>,
    /// The time between successive states, s.
    pub time_step_s: f64,
    pub a1: Vec<Vec<f64>>,
    pub a2: Vec<Vec<f64>>,
    /// D, in x_t = A₁ x_{t−1} + A₂ x_{t−2} + D + B w_t.
    pub offset: Vec<f64>,
    /// x̄ = (I − A₁ − A₂)⁻¹ D; absent where the dynamics drift and have none.
    pub mean: Option<Vec<f64>>,
    pub b: Vec<Vec<f64>>,
    /// Each component's own coefficients read as a damped oscillator (for people; the reader ignores it).
    pub oscillators: Vec<OscillatorReading>,
    pub training: TrainingSummary,
    /// The log-likelihood of sequences held out of training, where some were.
    pub held_out: Option<HeldOut>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OscillatorReading {
    pub component: String,
    pub frequency_hz: f64,
    pub damping_per_s: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingSummary {
    /// Where each training sequence came from (a file, a phantom seed).
    pub sources: Vec<String>,
    pub steps: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeldOut {
    pub sources: Vec<String>,
    pub steps: usize,
    pub log_likelihood_per_step: f64,
}

impl VersionedJson for DynamicsFile {
    const FORMAT: &'static str = "carina-dynamics";
    const VERSION: u32 = 1;
}

fn rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|r| m.row(r).iter().copied().collect())
        .collect()
}

impl DynamicsFile {
    /// The file for `model`, its components named `components`.
    pub fn of_model(
        model: &Ar2Model,
        components: Vec<String>,
        training: TrainingSummary,
        held_out: Option<HeldOut>,
    ) -> Self {
        let oscillators = model
            .oscillators()
            .into_iter()
            .zip(&components)
            .map(|(o, name)| OscillatorReading {
                component: name.clone(),
                frequency_hz: o.frequency_hz,
                damping_per_s: o.damping_per_s,
            })
            .collect();
        Self {
            components,
            time_step_s: model.time_step_s,
            a1: rows(&model.a1),
            a2: rows(&model.a2),
            offset: model.offset.iter().copied().collect(),
            mean: model.mean.as_ref().map(|m| m.iter().copied().collect()),
            b: rows(&model.b),
            oscillators,
            training,
            held_out,
        }
    }

    /// The model of a camera's dynamics (the 5 components of [`CAMERA_STATE`](crate::dynamics::CAMERA_STATE)),
    /// `file` named in what is wrong.
    pub fn camera_model(&self, file: &str) -> Result<Ar2Model, FormatError> {
        use crate::dynamics::CAMERA_STATE;
        let model = self.model(file)?;
        if model.dimension() != CAMERA_STATE.len() {
            return Err(FormatError::new(
                file,
                format!(
                    "the dynamics have {} components ({}); a camera's have {} ({})",
                    model.dimension(),
                    self.components.join(", "),
                    CAMERA_STATE.len(),
                    CAMERA_STATE.join(", ")
                ),
            ));
        }
        Ok(model)
    }

    /// The file as [`write_to_folder`](super::output_files::write_to_folder) writes it, named `name`.
    pub fn output(&self, name: &str) -> super::OutputFile {
        super::OutputFile {
            name: name.to_owned(),
            role: super::OutputRole::Dynamics,
            media_type: "application/json",
            bytes: self.to_json(),
        }
    }

    /// Reads and checks the file at `path`.
    pub fn read(path: &std::path::Path) -> Result<Self, FormatError> {
        let file = path.display().to_string();
        let read = <Self as VersionedJson>::read(path)?;
        read.model(&file)?;
        Ok(read)
    }

    /// The dynamics, every matrix checked for its shape, B for being lower triangular with a positive diagonal,
    /// and every number for being finite; `file` names the file in errors.
    pub fn model(&self, file: &str) -> Result<Ar2Model, FormatError> {
        let d = self.components.len();
        let bad = |problem: String| FormatError::new(file, problem);
        if d == 0 {
            return Err(bad("`components` is empty: dynamics of no state".into()));
        }
        let positive = |x: f64| x > 0.0 && x.is_finite();
        if !positive(self.time_step_s) {
            return Err(bad(format!(
                "`time_step_s` is {}, not a positive number of seconds",
                self.time_step_s
            )));
        }
        let matrix = |name: &str, rows: &[Vec<f64>]| -> Result<DMatrix<f64>, FormatError> {
            if rows.len() != d || rows.iter().any(|r| r.len() != d) {
                return Err(bad(format!(
                    "`{name}` is not {d} × {d} (one row and column per component)"
                )));
            }
            if rows.iter().flatten().any(|v| !v.is_finite()) {
                return Err(bad(format!("`{name}` has a number that is not finite")));
            }
            Ok(DMatrix::from_fn(d, d, |r, c| rows[r][c]))
        };
        let a1 = matrix("a1", &self.a1)?;
        let a2 = matrix("a2", &self.a2)?;
        let b = matrix("b", &self.b)?;
        if (0..d).any(|r| (r + 1..d).any(|c| b[(r, c)] != 0.0)) {
            return Err(bad("`b` is not lower triangular".into()));
        }
        if (0..d).any(|i| !positive(b[(i, i)])) {
            return Err(bad(
                "`b` has a diagonal entry that is not positive (C = B Bᵀ must be positive definite)".into(),
            ));
        }
        if self.offset.len() != d || self.offset.iter().any(|v| !v.is_finite()) {
            return Err(bad(format!("`offset` is not {d} finite numbers")));
        }
        Ok(Ar2Model::new(
            self.time_step_s,
            a1,
            a2,
            DVector::from_column_slice(&self.offset),
            b,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> Ar2Model {
        crate::dynamics::breathing_and_nodding()
    }

    fn file() -> DynamicsFile {
        DynamicsFile::of_model(
            &model(),
            vec!["x_mm".into(), "y_mm".into()],
            TrainingSummary {
                sources: vec!["seed 1".into()],
                steps: 100,
            },
            None,
        )
    }

    #[test]
    fn dynamics_are_read_back_as_they_were_written() {
        let written = file();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("dynamics.json");
        std::fs::write(&path, written.to_json()).unwrap();
        let read = DynamicsFile::read(&path).unwrap();
        assert_eq!(read, written);
        let back = read.model("dynamics.json").unwrap();
        let original = model();
        assert!((back.a1 - &original.a1).norm() < 1e-15);
        assert!((back.a2 - &original.a2).norm() < 1e-15);
        assert!((back.b - &original.b).norm() < 1e-15);
        assert!((back.mean.unwrap() - original.mean.unwrap()).norm() < 1e-9);
        assert!((read.oscillators[1].frequency_hz - 1.0).abs() < 1e-9);
    }

    #[test]
    fn a_file_that_does_not_hold_dynamics_is_refused_with_the_field_named() {
        type Spoil = Box<dyn Fn(&mut DynamicsFile)>;
        let cases: Vec<(Spoil, &str)> = vec![
            (
                Box::new(|f| {
                    f.a1.pop();
                }),
                "`a1` is not 2 × 2",
            ),
            (Box::new(|f| f.b[0][1] = 0.5), "`b` is not lower triangular"),
            (Box::new(|f| f.b[1][1] = -0.2), "`b` has a diagonal entry"),
            (
                Box::new(|f| f.a2[0][0] = f64::INFINITY),
                "`a2` has a number that is not finite",
            ),
            (
                Box::new(|f| f.offset.push(1.0)),
                "`offset` is not 2 finite numbers",
            ),
            (Box::new(|f| f.time_step_s = 0.0), "`time_step_s` is 0"),
            (Box::new(|f| f.components.clear()), "`components` is empty"),
        ];
        for (spoil, says) in cases {
            let mut f = file();
            spoil(&mut f);
            let e = f.model("dyn.json").unwrap_err().to_string();
            assert!(e.contains("dyn.json") && e.contains(says), "{e}");
        }
        // Another format, or not JSON at all.
        let e = DynamicsFile::from_json(
            "dyn.json",
            br#"{"format":"carina-fiducial-registration","version":1}"#,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("carina-fiducial-registration"), "{e}");
        assert!(DynamicsFile::from_json("dyn.json", b"[1, 2").is_err());
    }
}
