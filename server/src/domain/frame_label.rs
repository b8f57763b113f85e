//! A reviewer's say on one field of a tracked video: what they decided, and why when they rejected it.

use super::Invalid;

/// What a reviewer decided about the pose of one field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The pose is right.
    Accept,
    /// The pose is right but for its roll about the view axis, which the reviewer set.
    Correct,
    /// The pose (or the field) cannot be used, for the reasons given.
    Reject,
    /// The reviewer took their label back.
    Clear,
}

impl Verdict {
    pub fn parse(raw: &str) -> Result<Self, Invalid> {
        Ok(match raw {
            "accept" => Self::Accept,
            "correct" => Self::Correct,
            "reject" => Self::Reject,
            "clear" => Self::Clear,
            _ => {
                return Err(Invalid::new(
                    "verdict",
                    "must be accept, correct (with roll_deg), reject (with reasons) or clear",
                ))
            }
        })
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Accept => "accept",
            Self::Correct => "correct",
            Self::Reject => "reject",
            Self::Clear => "clear",
        }
    }
}

/// Why a field was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum RejectReason {
    Blur,
    Bubbles,
    Specular,
    OutsideAirway,
    WrongBranch,
    /// Anything else, said in the label's note.
    Other,
}

impl RejectReason {
    pub const ALL: [RejectReason; 6] = [
        Self::Blur,
        Self::Bubbles,
        Self::Specular,
        Self::OutsideAirway,
        Self::WrongBranch,
        Self::Other,
    ];

    pub fn parse(raw: &str) -> Result<Self, Invalid> {
        Self::ALL
            .into_iter()
            .find(|r| r.as_str() == raw)
            .ok_or_else(|| {
                Invalid::new(
                    "reasons",
                    "each must be blur, bubbles, specular, outside_airway, wrong_branch or other",
                )
            })
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Blur => "blur",
            Self::Bubbles => "bubbles",
            Self::Specular => "specular",
            Self::OutsideAirway => "outside_airway",
            Self::WrongBranch => "wrong_branch",
            Self::Other => "other",
        }
    }
}

/// A label's content, checked whole: a correction has a finite roll, a rejection at least one reason (and a
/// note when one is "other"), and nothing else carries a roll or reasons.
#[derive(Debug, Clone, PartialEq)]
pub struct Judgement {
    pub verdict: Verdict,
    /// The corrected roll, in (−180°, 180°], for [`Verdict::Correct`].
    pub roll_deg: Option<f64>,
    pub reasons: Vec<RejectReason>,
    pub note: String,
}

impl Judgement {
    pub fn parse(
        verdict: &str,
        roll_deg: Option<f64>,
        reasons: &[String],
        note: &str,
    ) -> Result<Self, Invalid> {
        let verdict = Verdict::parse(verdict)?;
        let mut reasons = reasons
            .iter()
            .map(|r| RejectReason::parse(r))
            .collect::<Result<Vec<_>, _>>()?;
        reasons.sort();
        reasons.dedup();
        let note = if note.trim().is_empty() {
            String::new()
        } else {
            super::text::checked("note", note, 2000)?
        };
        match verdict {
            Verdict::Correct => match roll_deg {
                Some(roll) if roll.is_finite() => {}
                _ => {
                    return Err(Invalid::new(
                        "roll_deg",
                        "a correction needs a finite roll in degrees",
                    ))
                }
            },
            _ if roll_deg.is_some() => {
                return Err(Invalid::new("roll_deg", "only a correction carries a roll"))
            }
            _ => {}
        }
        match verdict {
            Verdict::Reject if reasons.is_empty() => {
                return Err(Invalid::new(
                    "reasons",
                    "a rejection needs at least one reason",
                ))
            }
            Verdict::Reject if reasons.contains(&RejectReason::Other) && note.is_empty() => {
                return Err(Invalid::new("note", "say in the note what \"other\" is"))
            }
            Verdict::Reject => {}
            _ if !reasons.is_empty() => {
                return Err(Invalid::new("reasons", "only a rejection carries reasons"))
            }
            _ => {}
        }
        Ok(Self {
            verdict,
            roll_deg: roll_deg.map(carina_core::registration::wrap_degrees),
            reasons,
            note,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn judgements_are_whole() {
        let ok = Judgement::parse("correct", Some(190.0), &[], "").unwrap();
        assert_eq!(ok.roll_deg, Some(-170.0), "rolls wrap into (−180°, 180°]");
        assert_eq!(
            Judgement::parse("correct", None, &[], "")
                .unwrap_err()
                .field,
            "roll_deg"
        );
        assert_eq!(
            Judgement::parse("correct", Some(f64::NAN), &[], "")
                .unwrap_err()
                .field,
            "roll_deg"
        );
        assert_eq!(
            Judgement::parse("accept", Some(3.0), &[], "")
                .unwrap_err()
                .field,
            "roll_deg"
        );
        assert_eq!(
            Judgement::parse("reject", None, &[], "").unwrap_err().field,
            "reasons"
        );
        let other = ["other".to_owned()];
        assert_eq!(
            Judgement::parse("reject", None, &other, " ")
                .unwrap_err()
                .field,
            "note"
        );
        let rejected = Judgement::parse(
            "reject",
            None,
            &["specular".into(), "blur".into(), "blur".into()],
            "",
        )
        .unwrap();
        assert_eq!(
            rejected.reasons,
            [RejectReason::Blur, RejectReason::Specular]
        );
        assert_eq!(
            Judgement::parse("accept", None, &["blur".into()], "")
                .unwrap_err()
                .field,
            "reasons"
        );
        assert_eq!(
            Judgement::parse("maybe", None, &[], "").unwrap_err().field,
            "verdict"
        );
        assert_eq!(
            Judgement::parse("reject", None, &["smudge".into()], "")
                .unwrap_err()
                .field,
            "reasons"
        );
    }
}
