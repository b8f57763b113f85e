//! The tracking's figures: the paper's Fig. 3 (each field's distance from the first camera position, by the
//! truth, the EM tip and the fused track) and the errors over time with the recording's faults shaded.

use std::collections::BTreeMap;

use nalgebra::Vector3;

use super::fault_recovery::{faults_in, Fault};
use super::line_chart::{Band, LineChart, Series};
use super::{FieldError, PhantomTruth};
use crate::registration::{Mode, VideoRegistration};

fn colour(mode: Mode) -> &'static str {
    match mode {
        Mode::Em => "#999999",
        Mode::Breathing => "#e69f00",
        Mode::Roll => "#56b4e9",
        Mode::Refined => "#009e73",
        Mode::Fused => "#0072b2",
        Mode::FusedProduct => "#cc79a7",
        Mode::EmSmoothed => "#d55e00",
        Mode::FusedInLumen => "#000000",
    }
}

fn fault_colour(fault: Fault) -> (&'static str, &'static str) {
    match fault {
        Fault::EmDropout => ("#e41a1c", "EM dropout"),
        Fault::EmFlagged => ("#ff7f00", "EM flagged"),
        Fault::Damaged => ("#984ea3", "damaged video"),
    }
}

/// The shaded runs of faults, on the fields' time axis.
fn bands(registration: &VideoRegistration, errors: &[FieldError]) -> Vec<Band> {
    let fields = &registration.fields;
    let half = fields
        .windows(2)
        .map(|w| w[1].time_s - w[0].time_s)
        .find(|d| *d > 0.0)
        .unwrap_or(0.02)
        / 2.0;
    faults_in(registration, errors)
        .into_iter()
        .map(|(fault, start, end)| {
            let (colour, name) = fault_colour(fault);
            Band {
                from: fields[start].time_s - half,
                to: fields[end - 1].time_s + half,
                colour,
                name,
            }
        })
        .collect()
}

/// Fig. 3: the distance of the camera from where it first was, field by field: the truth (where there is one),
/// the EM tip carried into the CT (mode c) and the fused track (mode f).
pub fn distance_figure(
    registration: &VideoRegistration,
    truth: Option<&PhantomTruth>,
    errors: &[FieldError],
) -> String {
    let truths: BTreeMap<(usize, &str), Vector3<f64>> = truth
        .map(|t| {
            t.fields
                .iter()
                .map(|f| ((f.frame, f.field.name()), f.camera_to_ct.translation.vector))
                .collect()
        })
        .unwrap_or_default();
    let truth_at = |k: usize| {
        let f = &registration.fields[k];
        truths.get(&(f.frame, f.field.name())).copied()
    };
    let position = |k: usize, mode: Mode| {
        registration.fields[k]
            .pose(mode)
            .and_then(|p| p.pose)
            .map(|p| p.translation.vector)
    };
    let n = registration.fields.len();
    // The origin: the first true position, else the first fused one.
    let origin = (0..n)
        .find_map(truth_at)
        .or_else(|| (0..n).find_map(|k| position(k, Mode::Fused)))
        .unwrap_or_else(Vector3::zeros);
    let line =
        |name: &str, colour: &'static str, at: &dyn Fn(usize) -> Option<Vector3<f64>>| Series {
            name: name.to_owned(),
            colour,
            points: (0..n)
                .map(|k| {
                    (
                        registration.fields[k].time_s,
                        at(k).map(|p| (p - origin).norm()),
                    )
                })
                .collect(),
        };
    let mut series = Vec::new();
    if !truths.is_empty() {
        series.push(line("truth", "#000000", &truth_at));
    }
    series.push(line("EM tip (c)", colour(Mode::Breathing), &|k| {
        position(k, Mode::Breathing)
    }));
    series.push(line("fused (f)", colour(Mode::Fused), &|k| {
        position(k, Mode::Fused)
    }));
    LineChart {
        title: "Distance from the first camera position".into(),
        x_label: "time (s)".into(),
        y_label: "distance (mm)".into(),
        series,
        bands: bands(registration, errors),
    }
    .to_svg(900.0, 360.0)
}

/// Each of `modes`' position error relative to the airway over time (needs truth), the faults shaded.
pub fn error_figure(
    registration: &VideoRegistration,
    errors: &[FieldError],
    modes: &[Mode],
) -> String {
    let series = modes
        .iter()
        .map(|&mode| {
            let by_field: BTreeMap<(usize, &str), f64> = errors
                .iter()
                .filter(|e| e.mode == mode.name())
                .map(|e| ((e.frame, e.field.as_str()), e.position_airway_mm))
                .collect();
            Series {
                name: format!("({}) {}", mode.name(), short(mode)),
                colour: colour(mode),
                points: registration
                    .fields
                    .iter()
                    .map(|f| (f.time_s, by_field.get(&(f.frame, f.field.name())).copied()))
                    .collect(),
            }
        })
        .collect();
    LineChart {
        title: "Position error relative to the airway".into(),
        x_label: "time (s)".into(),
        y_label: "error (mm)".into(),
        series,
        bands: bands(registration, errors),
    }
    .to_svg(900.0, 360.0)
}

fn short(mode: Mode) -> &'static str {
    match mode {
        Mode::Em => "EM, static CT",
        Mode::Breathing => "EM tip",
        Mode::Roll => "roll",
        Mode::Refined => "pq-space",
        Mode::Fused => "fused",
        Mode::FusedProduct => "fused, product",
        Mode::EmSmoothed => "EM smoother",
        Mode::FusedInLumen => "fused, in the lumen",
    }
}
