//! A tracking log's samples as JSON, optionally resampled at given video frame times.

use axum::extract::State;
use axum::http::StatusCode;
use axum::Json;
use carina_core::em::{resample, Alignment, Sample};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::assets::asset_id;
use super::extract::{ApiPath, ApiQuery};
use super::problem::{ApiError, ApiResult, Code, Problem};
use super::AppState;
use crate::domain::{AssetKind, Invalid};

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct SamplesQuery {
    /// Resample at these times (seconds on the video's clock), comma-separated, instead of listing the log.
    pub at: Option<String>,
    /// Resample at the frames of this video asset (its presentation times, from the stream).
    pub video: Option<String>,
    /// Resample at `frames` frames of `fps` from time 0 (with `fps`).
    pub frames: Option<usize>,
    pub fps: Option<f64>,
    /// Tracker clock minus video clock, seconds.
    #[serde(default)]
    pub clock_offset: f64,
    /// Largest gap between the two samples used for a frame, seconds (default 0.1).
    pub max_gap: Option<f64>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct SampleView {
    /// Seconds on the log's clock (or the frame's, when resampled).
    pub t: f64,
    /// Absent for a missing sample, or a frame with no valid sample near it.
    pub position: Option<[f64; 3]>,
    /// w, x, y, z: tool to tracker.
    pub rotation: Option<[f64; 4]>,
    pub error: Option<f64>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct ToolView {
    pub name: String,
    pub dof: u8,
    pub samples: Vec<SampleView>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct SamplesView {
    pub format: String,
    pub resampled: bool,
    pub tools: Vec<ToolView>,
}

fn view(t: f64, s: Option<&Sample>) -> SampleView {
    match s.filter(|s| s.is_valid()) {
        Some(s) => {
            let q = s.rotation.quaternion();
            SampleView {
                t,
                position: Some([s.position.x, s.position.y, s.position.z]),
                rotation: Some([q.w, q.i, q.j, q.k]),
                error: s.error,
            }
        }
        None => SampleView {
            t,
            position: None,
            rotation: None,
            error: None,
        },
    }
}

/// The samples of a tracking log, per tool; or, with `at` or `frames` + `fps`, the poses at those frame times.
#[utoipa::path(get, path = "/api/v1/assets/{id}/samples", tag = "assets", params(SamplesQuery),
    responses((status = 200, body = SamplesView), (status = 404, body = Problem), (status = 409, body = Problem),
              (status = 422, body = Problem)))]
pub async fn samples(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiQuery(query): ApiQuery<SamplesQuery>,
) -> ApiResult<Json<SamplesView>> {
    let asset = state.meta.get_asset(asset_id(&id)?).await?;
    if asset.kind != AssetKind::TrackingLog {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            Code::NotATrackingLog,
            format!("asset {} is a {}, not a tracking_log", asset.id, asset.kind),
        ));
    }
    let times: Option<Vec<f64>> = match (&query.at, query.frames, query.fps, &query.video) {
        (Some(at), None, None, None) => Some(
            at.split(',')
                .map(|t| t.trim().parse::<f64>().ok().filter(|t| t.is_finite()))
                .collect::<Option<_>>()
                .ok_or_else(|| Invalid::new("at", "must be comma-separated seconds"))?,
        ),
        (None, Some(frames), Some(fps), None)
            if fps > 0.0 && fps.is_finite() && frames <= 1_000_000 =>
        {
            Some((0..frames).map(|n| n as f64 / fps).collect())
        }
        (None, None, None, Some(video)) => {
            let video = state.meta.get_asset(asset_id(video)?).await?;
            if video.kind != AssetKind::Video {
                return Err(
                    Invalid::new("video", format!("asset {} is not a video", video.id)).into(),
                );
            }
            Some(super::frames::frame_table(&state, &video).await?.1.to_vec())
        }
        (None, None, None, None) => None,
        _ => {
            return Err(Invalid::new(
                "at",
                "give one of `at`, `frames` with a positive `fps` (up to 1e6 frames), or `video`",
            )
            .into())
        }
    };
    let max_gap = query.max_gap.unwrap_or(0.1);
    if !(max_gap > 0.0 && max_gap.is_finite()) {
        return Err(Invalid::new("max_gap", "must be a positive, finite number of seconds").into());
    }
    if !query.clock_offset.is_finite() {
        return Err(Invalid::new("clock_offset", "must be a finite number of seconds").into());
    }
    let log = state.decoded.tracking_log(&asset).await?;
    let alignment = Alignment {
        clock_offset: query.clock_offset,
        max_gap,
    };
    let view = tokio::task::spawn_blocking(move || -> Result<SamplesView, String> {
        let tools = log
            .tools
            .iter()
            .map(|tool| ToolView {
                name: tool.name.clone(),
                dof: tool.dof.count(),
                samples: match &times {
                    Some(times) => resample(tool, times, alignment)
                        .iter()
                        .zip(times)
                        .map(|(s, &t)| view(t, s.as_ref()))
                        .collect(),
                    None => tool.samples.iter().map(|s| view(s.time, Some(s))).collect(),
                },
            })
            .collect();
        Ok(SamplesView {
            format: log.format.to_owned(),
            resampled: times.is_some(),
            tools,
        })
    })
    .await
    .map_err(ApiError::internal)?
    .map_err(|e| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, Code::UnreadableFile, e))?;
    Ok(Json(view))
}
