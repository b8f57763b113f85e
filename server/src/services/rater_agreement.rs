//! How far a job's raters agree with each other and with the tracker, from their current labels: for each
//! pair of raters, Cohen's κ on accept or reject over the fields both labelled and the Bland–Altman limits of
//! their rolls where both accepted; Fleiss' κ over the fields every rater labelled when there are three or
//! more; and each rater's rolls against the tracker's (an accepted pose is the tracker's roll, a corrected one
//! the rater's). The statistics are `carina_core::evaluation`'s.

use std::collections::{BTreeMap, HashMap};

use carina_core::evaluation::{cohen_kappa, fleiss_kappa, roll_agreement, RollAgreement};
use carina_core::registration::{FieldParity, Mode};

use crate::domain::Verdict;
use crate::store::{FrameLabel, RegisteredPose};

#[derive(Debug, Clone, PartialEq)]
pub struct RaterSummary {
    pub rater: String,
    pub accepted: usize,
    pub corrected: usize,
    pub rejected: usize,
    /// The rater's rolls less the tracker's, over the fields they accepted.
    pub against_tracker: Option<RollAgreement>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct PairAgreement {
    pub a: String,
    pub b: String,
    /// Fields both labelled.
    pub fields: usize,
    pub kappa: Option<f64>,
    /// a's roll less b's, over the fields both accepted.
    pub roll: Option<RollAgreement>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Agreement {
    pub raters: Vec<RaterSummary>,
    pub pairs: Vec<PairAgreement>,
    /// Over the fields every rater labelled, when there are three raters or more.
    pub fleiss: Option<(usize, Option<f64>)>,
}

type Field = (i64, &'static str);

/// What one rater said of one field: accepted at a roll, or rejected.
#[derive(Clone, Copy)]
enum Say {
    Accepted(Option<f64>),
    Rejected,
}

pub fn agreement(labels: &[FrameLabel], poses: &[RegisteredPose]) -> Agreement {
    let tracker: HashMap<(i64, FieldParity, Mode), f64> = poses
        .iter()
        .map(|p| ((p.frame as i64, p.field, p.mode), p.roll_deg))
        .collect();
    let mut said: BTreeMap<String, BTreeMap<Field, Say>> = BTreeMap::new();
    let mut raters = Vec::new();
    let mut by_rater: BTreeMap<String, Vec<&FrameLabel>> = BTreeMap::new();
    for label in labels
        .iter()
        .filter(|l| l.judgement.verdict != Verdict::Clear)
    {
        by_rater
            .entry(label.rater.as_str().to_owned())
            .or_default()
            .push(label);
    }
    for (rater, labels) in &by_rater {
        let mut summary = RaterSummary {
            rater: rater.clone(),
            accepted: 0,
            corrected: 0,
            rejected: 0,
            against_tracker: None,
        };
        let mut differences = Vec::new();
        let fields = said.entry(rater.clone()).or_default();
        for label in labels {
            let tracked = tracker
                .get(&(label.frame, label.field, label.mode))
                .copied();
            let say = match label.judgement.verdict {
                Verdict::Accept => {
                    summary.accepted += 1;
                    Say::Accepted(tracked)
                }
                Verdict::Correct => {
                    summary.corrected += 1;
                    Say::Accepted(label.judgement.roll_deg)
                }
                Verdict::Reject | Verdict::Clear => {
                    summary.rejected += 1;
                    Say::Rejected
                }
            };
            if let (Say::Accepted(Some(roll)), Some(tracked)) = (say, tracked) {
                differences.push((roll, tracked));
            }
            fields.insert((label.frame, label.field.name()), say);
        }
        summary.against_tracker = roll_agreement(&differences);
        raters.push(summary);
    }
    let names: Vec<&String> = said.keys().collect();
    // Category 0 is accepted (as it is or corrected), 1 rejected.
    let category = |say: &Say| usize::from(matches!(say, Say::Rejected));
    let mut pairs = Vec::new();
    for (i, a) in names.iter().enumerate() {
        for b in &names[i + 1..] {
            let (mut verdicts_a, mut verdicts_b, mut rolls) = (Vec::new(), Vec::new(), Vec::new());
            for (field, say_a) in &said[*a] {
                let Some(say_b) = said[*b].get(field) else {
                    continue;
                };
                verdicts_a.push(category(say_a));
                verdicts_b.push(category(say_b));
                if let (Say::Accepted(Some(x)), Say::Accepted(Some(y))) = (say_a, say_b) {
                    rolls.push((*x, *y));
                }
            }
            pairs.push(PairAgreement {
                a: (*a).clone(),
                b: (*b).clone(),
                fields: verdicts_a.len(),
                kappa: cohen_kappa(&verdicts_a, &verdicts_b, 2),
                roll: roll_agreement(&rolls),
            });
        }
    }
    let fleiss = (names.len() >= 3).then(|| {
        let everyone: Vec<Vec<usize>> = said[names[0]]
            .keys()
            .filter(|field| names.iter().all(|r| said[*r].contains_key(*field)))
            .map(|field| {
                let rejected = names
                    .iter()
                    .filter(|r| matches!(said[**r][field], Say::Rejected))
                    .count();
                vec![names.len() - rejected, rejected]
            })
            .collect();
        (everyone.len(), fleiss_kappa(&everyone))
    });
    Agreement {
        raters,
        pairs,
        fleiss,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::{JobId, Judgement, UserId, UserName};

    fn label(rater: &str, frame: i64, verdict: &str, roll: Option<f64>) -> FrameLabel {
        let reasons = if verdict == "reject" {
            vec!["blur".to_owned()]
        } else {
            Vec::new()
        };
        FrameLabel {
            job_id: JobId::generate(),
            frame,
            field: FieldParity::Top,
            rater_id: UserId::generate(),
            rater: UserName::parse(rater).unwrap(),
            version: 1,
            mode: Mode::Em,
            judgement: Judgement::parse(verdict, roll, &reasons, "").unwrap(),
            at: 0,
        }
    }

    #[test]
    fn three_raters_give_fleiss_kappa_over_the_fields_all_labelled() {
        // Frames 0–3 labelled by all three; frame 4 by two only. On 0–3: (accept, accept, accept),
        // (reject ×3), (accept, accept, reject), (accept, reject, reject).
        let says = [
            ("a", ["accept", "reject", "accept", "accept"]),
            ("b", ["accept", "reject", "accept", "reject"]),
            ("c", ["accept", "reject", "reject", "reject"]),
        ];
        let mut labels: Vec<FrameLabel> = says
            .iter()
            .flat_map(|(rater, verdicts)| {
                verdicts
                    .iter()
                    .enumerate()
                    .map(|(frame, v)| label(rater, frame as i64, v, None))
            })
            .collect();
        labels.push(label("a", 4, "accept", None));
        labels.push(label("b", 4, "clear", None));
        let found = agreement(&labels, &[]);
        assert_eq!(found.pairs.len(), 3);
        let (fields, kappa) = found.fleiss.unwrap();
        assert_eq!(
            fields, 4,
            "frame 4 is not everyone's, and a cleared label is none"
        );
        let counts = vec![vec![3, 0], vec![0, 3], vec![2, 1], vec![1, 2]];
        assert_eq!(kappa, fleiss_kappa(&counts));
        let a = &found.raters[0];
        assert_eq!((a.accepted, a.rejected), (4, 1));
        assert!(
            a.against_tracker.is_none(),
            "no tracker poses: nothing to compare"
        );
    }
}
