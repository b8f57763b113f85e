//! The Rerun web viewer's files, and each tracking job's recording for it.

use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};

use super::extract::ApiPath;
use super::problem::{ApiError, ApiResult, Code};
use super::AppState;
use crate::domain::JobId;
use crate::rerun_output::{viewer_file, RECORDING_FILE, VIEWER_VERSION};

/// `GET /rerun/{version}/{file}`: the viewer's script or Wasm. The version is in the path, so a browser keeps
/// them for good; a path of another version is not found rather than answered with this one.
pub async fn file(Path((version, name)): Path<(String, String)>, headers: HeaderMap) -> Response {
    if version != VIEWER_VERSION {
        return ApiError::not_found(format!(
            "carina serves the Rerun viewer {VIEWER_VERSION}, not {version}"
        ))
        .into_response();
    }
    let gzip = headers
        .get(header::ACCEPT_ENCODING)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|e| e.trim().starts_with("gzip")));
    // The first gzipped Wasm is compressed here: off the async threads.
    let found = tokio::task::spawn_blocking(move || viewer_file(&name, gzip).map(|f| (f, name)))
        .await
        .ok()
        .flatten();
    let Some((file, name)) = found else {
        return ApiError::not_found("the Rerun viewer has re_viewer.js and re_viewer_bg.wasm")
            .into_response();
    };
    let mut response = (
        StatusCode::OK,
        [
            (
                header::CONTENT_TYPE,
                HeaderValue::from_static(file.media_type),
            ),
            (
                header::CACHE_CONTROL,
                HeaderValue::from_static("public, max-age=31536000, immutable"),
            ),
            (header::VARY, HeaderValue::from_static("accept-encoding")),
            // What the viewer's loader reads its progress against (the Wasm's own size).
            (
                header::HeaderName::from_static("rerun-final-length"),
                HeaderValue::from(file.length),
            ),
        ],
        file.bytes,
    )
        .into_response();
    if file.gzipped {
        response
            .headers_mut()
            .insert(header::CONTENT_ENCODING, HeaderValue::from_static("gzip"));
    }
    tracing::debug!(file = %name, gzipped = file.gzipped, "served the Rerun viewer");
    response
}

/// A tracking job's Rerun recording (Rerun 0.36.3's `.rrd`), as its asset's content: what the web viewer reads.
#[utoipa::path(get, path = "/api/v1/jobs/{id}/recording.rrd", tag = "review",
    responses((status = 200, content_type = "application/octet-stream"),
              (status = 404, body = super::problem::Problem, description = "no such job, or `no_recording`")))]
pub async fn recording(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    headers: HeaderMap,
) -> ApiResult<Response> {
    let id = JobId::parse(&id)?;
    let job = state.queue.get_job(id).await?;
    for asset in &job.result_asset_ids {
        let asset = state.meta.get_asset(*asset).await?;
        if asset.file_name.as_str() == RECORDING_FILE {
            return super::assets::asset_content(&state, asset, &headers).await;
        }
    }
    Err(ApiError::new(
        StatusCode::NOT_FOUND,
        Code::NoRecording,
        format!(
            "job {id} ({}, {}) has no Rerun recording: track-video and re-track jobs write one when they succeed",
            job.kind.as_str(),
            job.state.as_str()
        ),
    ))
}
