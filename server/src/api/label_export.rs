//! A tracked video's labels as files: `labels.csv` (every current label with the pose it makes) and a PLUS
//! sequence of the accepted poses (tool-to-CT transforms), the caller's own labels by default, `?rater=NAME`
//! someone's, `?rater=all` everyone's.

use axum::extract::State;
use axum::http::{header, HeaderValue};
use axum::response::{IntoResponse, Response};
use carina_core::model_files::{write_labels_csv, write_labels_plus_sequence};

use super::access::Caller;
use super::extract::{ApiPath, ApiQuery};
use super::frame_labels::{poses_of_labelled, raters_labels, LabelsQuery};
use super::problem::{ApiResult, Problem};
use super::registered_poses::registered_job;
use super::AppState;
use crate::domain::JobId;
use crate::services::label_export::labelled_poses;

async fn rows(
    state: &AppState,
    caller: &Caller,
    id: &str,
    rater: Option<&str>,
) -> ApiResult<(JobId, Vec<carina_core::model_files::LabelledPose>)> {
    let job = registered_job(state, id).await?;
    let labels = raters_labels(state, caller, job, rater).await?;
    let poses = poses_of_labelled(state, job, &labels).await?;
    Ok((job, labelled_poses(&labels, &poses)))
}

fn download(bytes: Vec<u8>, media_type: &'static str, name: String) -> Response {
    let mut response = ([(header::CONTENT_TYPE, media_type)], bytes).into_response();
    if let Ok(value) = HeaderValue::from_str(&format!("attachment; filename=\"{name}\"")) {
        response
            .headers_mut()
            .insert(header::CONTENT_DISPOSITION, value);
    }
    response
}

/// The labels as CSV: frame, field, time, mode, rater, verdict, version, when, the tracker's roll and the
/// label's, the labelled pose (camera to CT, LPS mm, quaternion w x y z), reasons and note.
#[utoipa::path(get, path = "/api/v1/jobs/{id}/labels.csv", tag = "review", params(LabelsQuery),
    responses((status = 200, content_type = "text/csv"), (status = 404, body = Problem), (status = 409, body = Problem)))]
pub async fn csv(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
    ApiQuery(query): ApiQuery<LabelsQuery>,
) -> ApiResult<Response> {
    let (job, rows) = rows(&state, &caller, &id, query.rater.as_deref()).await?;
    Ok(download(
        write_labels_csv(&rows).into_bytes(),
        "text/csv; charset=utf-8",
        format!("{job}-labels.csv"),
    ))
}

/// The accepted and corrected poses as a tracker-only PLUS sequence (`CameraToCTTransform`, one frame per
/// labelled field at its video time, with `FrameNumber`, `VideoField`, `Rater`, `Verdict` and `RollDeg`).
#[utoipa::path(get, path = "/api/v1/jobs/{id}/labels.seq.mha", tag = "review", params(LabelsQuery),
    responses((status = 200, content_type = "application/octet-stream"), (status = 404, body = Problem),
              (status = 409, body = Problem)))]
pub async fn plus_sequence(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
    ApiQuery(query): ApiQuery<LabelsQuery>,
) -> ApiResult<Response> {
    let (job, rows) = rows(&state, &caller, &id, query.rater.as_deref()).await?;
    Ok(download(
        write_labels_plus_sequence(&rows),
        "application/octet-stream",
        format!("{job}-labels.seq.mha"),
    ))
}
