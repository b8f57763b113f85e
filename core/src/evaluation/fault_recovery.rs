//! How each mode comes through the recording's faults: the EM tip's dropouts and its flagged (distorted) readings,
//! and the runs of damaged video fields. For each run of faulty fields, the error during it and how many fields
//! after it the mode takes to come back within twice its steady error (its RMS over the fields with no fault).

use serde::{Deserialize, Serialize};

use super::FieldError;
use crate::registration::VideoRegistration;

/// What went wrong in a run of fields.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Fault {
    /// No EM reading near the fields' times.
    EmDropout,
    /// The tracker flagged its readings (a distorted field).
    EmFlagged,
    /// The video fields are damaged (blur, bubbles, glare …).
    Damaged,
}

impl Fault {
    pub fn name(self) -> &'static str {
        match self {
            Fault::EmDropout => "em_dropout",
            Fault::EmFlagged => "em_flagged",
            Fault::Damaged => "damaged",
        }
    }
}

/// One mode through one run of faulty fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaultRecovery {
    pub mode: String,
    pub fault: Fault,
    /// The run's first field (its index in the registration) and its length, fields.
    pub first_field: usize,
    pub first_frame: usize,
    pub fields: usize,
    /// The mode's RMS position error relative to the airway over the fields with no fault, mm.
    pub steady_mm: f64,
    /// Its worst error in the run (fields the mode has no pose of left out), mm.
    pub worst_mm: Option<f64>,
    /// Fields after the run until the error is within twice the steady error (0: the first after it is);
    /// `None` when it is not within the fields looked at (up to the next fault, at most `LOOK_AHEAD`).
    pub fields_to_recover: Option<usize>,
}

/// How far after a run recovery is looked for, fields.
pub const LOOK_AHEAD: usize = 50;

/// The faults of each field of `registration`, with the phantom's damage from `errors` (any mode's).
fn faults_of(registration: &VideoRegistration, errors: &[FieldError]) -> Vec<Option<Fault>> {
    let damaged: std::collections::BTreeSet<(usize, &str)> = errors
        .iter()
        .filter(|e| e.damaged)
        .map(|e| (e.frame, e.field.as_str()))
        .collect();
    registration
        .fields
        .iter()
        .map(|f| {
            if f.sensor_in_ct.is_none() {
                Some(Fault::EmDropout)
            } else if f.em_flagged {
                Some(Fault::EmFlagged)
            } else if damaged.contains(&(f.frame, f.field.name())) {
                Some(Fault::Damaged)
            } else {
                None
            }
        })
        .collect()
}

/// The runs of one fault: `(fault, first field, end)`, fields by their index in the registration.
fn fault_runs(faults: &[Option<Fault>]) -> Vec<(Fault, usize, usize)> {
    let mut runs: Vec<(Fault, usize, usize)> = Vec::new();
    for (k, fault) in faults.iter().enumerate() {
        match (fault, runs.last_mut()) {
            (Some(f), Some((last, _, end))) if *last == *f && *end == k => *end = k + 1,
            (Some(f), _) => runs.push((*f, k, k + 1)),
            (None, _) => {}
        }
    }
    runs
}

/// The recording's runs of faults, from the registration (and, where there is truth, the phantom's damage in
/// `errors`): `(fault, first field, end)`.
pub fn faults_in(
    registration: &VideoRegistration,
    errors: &[FieldError],
) -> Vec<(Fault, usize, usize)> {
    fault_runs(&faults_of(registration, errors))
}

/// Every mode of `registration` through every run of faults.
pub fn fault_recoveries(
    registration: &VideoRegistration,
    errors: &[FieldError],
) -> Vec<FaultRecovery> {
    let faults = faults_of(registration, errors);
    let runs = fault_runs(&faults);
    let mut out = Vec::new();
    for mode in &registration.modes {
        let by_field: std::collections::BTreeMap<(usize, &str), f64> = errors
            .iter()
            .filter(|e| e.mode == mode.name())
            .map(|e| ((e.frame, e.field.as_str()), e.position_airway_mm))
            .collect();
        let error_at = |k: usize| {
            let f = &registration.fields[k];
            by_field.get(&(f.frame, f.field.name())).copied()
        };
        let clean: Vec<f64> = (0..faults.len())
            .filter(|&k| faults[k].is_none())
            .filter_map(error_at)
            .collect();
        if clean.is_empty() {
            continue;
        }
        let steady = (clean.iter().map(|e| e * e).sum::<f64>() / clean.len() as f64).sqrt();
        for &(fault, start, end) in &runs {
            let worst = (start..end)
                .filter_map(error_at)
                .fold(None, |w: Option<f64>, e| Some(w.map_or(e, |w| w.max(e))));
            let after =
                (end..faults.len().min(end + LOOK_AHEAD)).take_while(|&k| faults[k].is_none());
            let fields_to_recover = after
                .enumerate()
                .find(|&(_, k)| error_at(k).is_some_and(|e| e <= 2.0 * steady))
                .map(|(n, _)| n);
            out.push(FaultRecovery {
                mode: mode.name().into(),
                fault,
                first_field: start,
                first_frame: registration.fields[start].frame,
                fields: end - start,
                steady_mm: steady,
                worst_mm: worst,
                fields_to_recover,
            });
        }
    }
    out
}
