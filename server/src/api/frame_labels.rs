//! Reviewers label the fields of a tracked video: accept the pose, accept it with a corrected roll, reject it
//! with reasons, or take the label back. Each rater has their own label of each field; an edit appends its next
//! version and is made against the version the rater last saw (`If-Match`, or `If-None-Match: *` for a first
//! label), so two tabs of one rater never overwrite each other unseen.

use axum::extract::State;
use axum::http::{header, HeaderMap};
use axum::Json;
use serde::Deserialize;
use utoipa::{IntoParams, ToSchema};

use super::access::Caller;
use super::bodies::FrameLabel;
use super::extract::{ApiJson, ApiPath, ApiQuery};
use super::preconditions::{IfMatch, Tagged};
use super::problem::{ApiResult, Problem};
use super::registered_poses::{mode_of, registered_job};
use super::AppState;
use crate::domain::{Invalid, JobId, Judgement, UserName};
use crate::store::NewFrameLabel;
use carina_core::registration::{FieldParity, Mode};

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LabelField {
    /// The job's pose reviewed: b, c, d, e or f (a track's fused pose).
    pub mode: String,
    /// accept, correct, reject or clear.
    pub verdict: String,
    /// For correct: the roll the reviewer set, degrees.
    pub roll_deg: Option<f64>,
    /// For reject: blur, bubbles, specular, outside_airway, wrong_branch, other.
    #[serde(default)]
    pub reasons: Vec<String>,
    /// Needed when a reason is other.
    #[serde(default)]
    pub note: String,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct LabelsQuery {
    /// Whose labels: a rater's name, or `all` (default: the caller's own).
    pub rater: Option<String>,
}

fn field_of(raw: &str) -> ApiResult<FieldParity> {
    FieldParity::parse(raw)
        .ok_or_else(|| Invalid::new("field", "must be top, bottom or whole").into())
}

/// The rater's current labels of the job's fields, or every rater's (`?rater=all`).
#[utoipa::path(get, path = "/api/v1/jobs/{id}/labels", tag = "review", params(LabelsQuery),
    responses((status = 200, body = Vec<FrameLabel>), (status = 404, body = Problem), (status = 409, body = Problem)))]
pub async fn list(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
    ApiQuery(query): ApiQuery<LabelsQuery>,
) -> ApiResult<Json<Vec<FrameLabel>>> {
    let job = registered_job(&state, &id).await?;
    let labels = raters_labels(&state, &caller, job, query.rater.as_deref()).await?;
    Ok(Json(labels.into_iter().map(FrameLabel::from).collect()))
}

/// The current labels of `rater` (a name, `all`, or the caller's own without one).
pub(super) async fn raters_labels(
    state: &AppState,
    caller: &Caller,
    job: JobId,
    rater: Option<&str>,
) -> ApiResult<Vec<crate::store::FrameLabel>> {
    Ok(match rater {
        Some("all") => state.labels.current_labels(job, None).await?,
        None => state.labels.current_labels(job, Some(caller.id)).await?,
        Some(name) => {
            let name = UserName::parse(name).map_err(|mut e| {
                e.field = "rater";
                e
            })?;
            // Someone carina does not know has labelled nothing.
            match state.accounts.credentials(&name).await? {
                Some(rater) => {
                    state
                        .labels
                        .current_labels(job, Some(rater.user.id))
                        .await?
                }
                None => Vec::new(),
            }
        }
    })
}

/// The job's poses over the frames `labels` label (every mode).
pub(super) async fn poses_of_labelled(
    state: &AppState,
    job: JobId,
    labels: &[crate::store::FrameLabel],
) -> ApiResult<Vec<crate::store::RegisteredPose>> {
    let frames = labels.iter().map(|l| l.frame);
    let (from, to) = (
        frames.clone().min().unwrap_or(0),
        frames.max().map_or(0, |f| f + 1),
    );
    Ok(state
        .queue
        .job_poses(job, from..to, None, 1_000_000)
        .await?)
}

/// Label one field as the caller: the next version of their label of it.
#[utoipa::path(put, path = "/api/v1/jobs/{id}/labels/{frame}/{field}", tag = "review", request_body = LabelField,
    responses((status = 200, body = FrameLabel), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 409, body = Problem), (status = 412, body = Problem), (status = 422, body = Problem)))]
pub async fn put(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath((id, frame, field)): ApiPath<(String, String, String)>,
    IfMatch(if_match): IfMatch,
    headers: HeaderMap,
    ApiJson(body): ApiJson<LabelField>,
) -> ApiResult<Tagged<FrameLabel>> {
    let job = registered_job(&state, &id).await?;
    let frame: i64 = frame
        .parse()
        .ok()
        .filter(|f| *f >= 0)
        .ok_or_else(|| Invalid::new("frame", "must be a frame number, 0 or more"))?;
    let field = field_of(&field)?;
    let mode = mode_of(Some(&body.mode))?
        .and_then(Mode::parse)
        .ok_or_else(|| Invalid::new("mode", "is missing"))?;
    let judgement = Judgement::parse(&body.verdict, body.roll_deg, &body.reasons, &body.note)?;
    let has_pose = state
        .queue
        .job_poses(job, frame..frame + 1, Some(mode.name()), 16)
        .await?
        .iter()
        .any(|pose| pose.field == field);
    if !has_pose {
        return Err(Invalid::new(
            "frame",
            format!(
                "job {job} has no {} pose for frame {frame}, field {}",
                mode.name(),
                field.name()
            ),
        )
        .into());
    }
    // `If-None-Match: *` says the rater had no label of the field yet.
    let first = headers
        .get(header::IF_NONE_MATCH)
        .is_some_and(|v| v.as_bytes() == b"*");
    let expected = if first { Some(0) } else { if_match };
    let label = state
        .labels
        .label_field(
            NewFrameLabel {
                job_id: job,
                frame,
                field,
                rater_id: caller.id,
                rater: caller.name,
                mode,
                judgement,
            },
            expected,
        )
        .await?;
    Ok(Tagged(label.into()))
}

/// Every version of every rater's label of one field, oldest first: who said what, when.
#[utoipa::path(get, path = "/api/v1/jobs/{id}/labels/{frame}/{field}/history", tag = "review",
    responses((status = 200, body = Vec<FrameLabel>), (status = 404, body = Problem), (status = 422, body = Problem)))]
pub async fn history(
    State(state): State<AppState>,
    ApiPath((id, frame, field)): ApiPath<(String, String, String)>,
) -> ApiResult<Json<Vec<FrameLabel>>> {
    let job: JobId = registered_job(&state, &id).await?;
    let frame: i64 = frame
        .parse()
        .map_err(|_| Invalid::new("frame", "must be a frame number"))?;
    let versions = state
        .labels
        .label_history(job, frame, field_of(&field)?)
        .await?;
    Ok(Json(versions.into_iter().map(FrameLabel::from).collect()))
}
