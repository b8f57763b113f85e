//! How far a tracked video's raters agree, with each other and with the tracker.

use axum::extract::State;
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::extract::ApiPath;
use super::frame_labels::poses_of_labelled;
use super::problem::{ApiResult, Problem};
use super::registered_poses::registered_job;
use super::AppState;
use crate::services::rater_agreement::agreement;

/// Paired roll differences: Bland–Altman mean and 95 % limits of agreement, degrees.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RollLimits {
    pub pairs: usize,
    pub mean_deg: f64,
    pub sd_deg: f64,
    pub lower_deg: f64,
    pub upper_deg: f64,
}

impl From<carina_core::evaluation::RollAgreement> for RollLimits {
    fn from(a: carina_core::evaluation::RollAgreement) -> Self {
        Self {
            pairs: a.pairs,
            mean_deg: a.mean_deg,
            sd_deg: a.sd_deg,
            lower_deg: a.lower_deg,
            upper_deg: a.upper_deg,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RaterView {
    pub rater: String,
    pub accepted: usize,
    pub corrected: usize,
    pub rejected: usize,
    /// The rater's rolls less the tracker's over the fields they accepted (an accepted pose keeps the
    /// tracker's roll); absent under two such fields.
    pub against_tracker: Option<RollLimits>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PairView {
    pub a: String,
    pub b: String,
    /// Fields both labelled.
    pub fields: usize,
    /// Cohen's κ on accept or reject; absent where it is undefined (both always said the same one thing).
    pub kappa: Option<f64>,
    /// a's roll less b's over the fields both accepted.
    pub roll: Option<RollLimits>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FleissView {
    /// Fields every rater labelled.
    pub fields: usize,
    pub kappa: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AgreementView {
    pub raters: Vec<RaterView>,
    pub pairs: Vec<PairView>,
    /// Fleiss' κ on accept or reject, with three raters or more.
    pub fleiss: Option<FleissView>,
}

/// Agreement between the job's raters, and of each with the tracker, from their current labels.
#[utoipa::path(get, path = "/api/v1/jobs/{id}/agreement", tag = "review",
    responses((status = 200, body = AgreementView), (status = 404, body = Problem), (status = 409, body = Problem)))]
pub async fn agreement_of(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<Json<AgreementView>> {
    let job = registered_job(&state, &id).await?;
    let labels = state.labels.current_labels(job, None).await?;
    let poses = poses_of_labelled(&state, job, &labels).await?;
    let found = agreement(&labels, &poses);
    Ok(Json(AgreementView {
        raters: found
            .raters
            .into_iter()
            .map(|r| RaterView {
                rater: r.rater,
                accepted: r.accepted,
                corrected: r.corrected,
                rejected: r.rejected,
                against_tracker: r.against_tracker.map(RollLimits::from),
            })
            .collect(),
        pairs: found
            .pairs
            .into_iter()
            .map(|p| PairView {
                a: p.a,
                b: p.b,
                fields: p.fields,
                kappa: p.kappa,
                roll: p.roll.map(RollLimits::from),
            })
            .collect(),
        fleiss: found
            .fleiss
            .map(|(fields, kappa)| FleissView { fields, kappa }),
    }))
}
