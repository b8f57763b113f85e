//! `POST /jobs/{id}/re-track`: a tracked video tracked again through the poses a rater accepted or corrected, as
//! a `re-track` job of the same session, inputs and parameters, the anchors recorded in its parameters (what the
//! labels were when it was asked for, whatever they become).

use axum::extract::State;
use axum::http::StatusCode;
use axum::Json;
use carina_core::registration::Mode;
use serde_json::{json, Value};

use super::access::Caller;
use super::bodies::Job;
use super::extract::{ApiPath, ApiQuery};
use super::frame_labels::{poses_of_labelled, raters_labels, LabelsQuery};
use super::jobs::queue_job;
use super::problem::{ApiError, ApiResult, Code, Problem};
use super::registered_poses::registered_job;
use super::AppState;
use crate::domain::{Invalid, JobKind};
use crate::jobs::kinds::{RE_TRACK, TRACK_VIDEO};
use crate::services::label_export::labelled_poses;

/// Queues a `re-track` of a tracked video through the caller's accepted labels (`?rater=NAME`: someone else's).
#[utoipa::path(post, path = "/api/v1/jobs/{id}/re-track", tag = "review", params(LabelsQuery),
    responses((status = 202, body = Job), (status = 404, body = Problem), (status = 409, body = Problem),
              (status = 422, body = Problem)))]
pub async fn re_track(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
    ApiQuery(query): ApiQuery<LabelsQuery>,
) -> ApiResult<(StatusCode, Json<Job>)> {
    let job = registered_job(&state, &id).await?;
    let tracked = state.queue.get_job(job).await?;
    if tracked.kind.as_str() != TRACK_VIDEO && tracked.kind.as_str() != RE_TRACK {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            Code::NotATrack,
            format!(
                "job {job} is a {} job: anchors steer a tracker, so re-track needs a track-video or re-track job",
                tracked.kind.as_str()
            ),
        ));
    }
    if query.rater.as_deref() == Some("all") {
        return Err(Invalid::new(
            "rater",
            "anchors are one rater's labels: name one (or none, for yours)",
        )
        .into());
    }
    let labels = raters_labels(&state, &caller, job, query.rater.as_deref()).await?;
    let poses = poses_of_labelled(&state, job, &labels).await?;
    let rater = query
        .rater
        .clone()
        .unwrap_or_else(|| caller.name.to_string());
    let anchors: Vec<Value> = labelled_poses(&labels, &poses)
        .into_iter()
        .filter(|l| l.is_accepted() && l.mode == Mode::Fused)
        .filter_map(|l| {
            let pose = l.camera_to_ct?;
            let (t, q) = (pose.translation.vector, pose.rotation);
            Some(json!({
                "frame": l.frame,
                "field": l.field.name(),
                "position": [t.x, t.y, t.z],
                "quaternion": [q.w, q.i, q.j, q.k],
            }))
        })
        .collect();
    if anchors.is_empty() {
        return Err(Invalid::new(
            "rater",
            format!("{rater} has accepted or corrected no field of job {job}'s track (mode f)"),
        )
        .into());
    }
    let mut parameters = tracked.parameters.as_object().cloned().unwrap_or_default();
    parameters.insert("anchors".into(), Value::Array(anchors));
    parameters.insert("from_job".into(), json!(job.to_string()));
    parameters.insert("rater".into(), json!(rater));
    let handler = state
        .registry
        .get(RE_TRACK)
        .ok_or_else(|| ApiError::internal("this server has no re-track handler"))?;
    let queued = queue_job(
        &state,
        handler,
        tracked.session_id,
        JobKind::parse(RE_TRACK)?,
        Value::Object(parameters),
        tracked.input_asset_ids.clone(),
        caller.name,
    )
    .await?;
    Ok((StatusCode::ACCEPTED, Json(queued)))
}
