//! A registration job's poses, paged by frame, and the virtual view at one of them with a roll override.

use axum::extract::State;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::extract::{ApiPath, ApiQuery};
use super::problem::{ApiError, ApiResult, Code, Problem};
use super::AppState;
use crate::domain::{Invalid, JobId, JobState};
use crate::store::RegisteredPose;

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct PosesQuery {
    /// First frame (default 0).
    pub from: Option<i64>,
    /// Past the last frame (default `from` + 250, at most `from` + 2000).
    pub to: Option<i64>,
    /// One mode only: b, c, d or e (a registration's), f, f_product, em_smoother or f_lumen (a track's).
    pub mode: Option<String>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct PoseView {
    pub frame: usize,
    /// top, bottom or whole.
    pub field: String,
    pub time_s: f64,
    pub mode: String,
    /// The camera's position in the CT, LPS mm; absent without an EM sample.
    pub position: Option<[f64; 3]>,
    /// w, x, y, z: camera (OpenCV axes) to CT.
    pub quaternion: Option<[f64; 4]>,
    pub roll_deg: f64,
    pub similarity: Option<f64>,
    pub quality: Option<f64>,
    /// registered, no_tracker, refused or roll_unobservable.
    pub status: String,
    pub refusal: Option<String>,
    pub b1: f64,
    /// The tracker's spread and the measurements it used (mode f of a track-video job).
    pub spread: Option<SpreadView>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct SpreadView {
    /// The RMS distance of the particles from their mean, mm.
    pub position_mm: f64,
    /// The RMS angle of their view directions from the mean's, degrees.
    pub direction_deg: f64,
    /// The roll's standard deviation, degrees.
    pub roll_sd_deg: f64,
    /// What the field used: `em=used|widened|flagged|missing;image=used|refused|…;roll=used|refused|started|none`.
    pub measurements_used: String,
}

impl From<&RegisteredPose> for PoseView {
    fn from(p: &RegisteredPose) -> Self {
        Self {
            frame: p.frame,
            field: p.field.name().into(),
            time_s: p.time_s,
            mode: p.mode.name().into(),
            position: p.camera_to_ct.map(|c| c.translation.vector.into()),
            quaternion: p.camera_to_ct.map(|c| {
                let q = c.rotation;
                [q.w, q.i, q.j, q.k]
            }),
            roll_deg: p.roll_deg,
            similarity: p.similarity,
            quality: p.quality,
            status: p.status.clone(),
            refusal: p.refusal.clone(),
            b1: p.b1,
            spread: p.spread.as_ref().map(|s| SpreadView {
                position_mm: s.position_mm,
                direction_deg: s.direction_deg,
                roll_sd_deg: s.roll_sd_deg,
                measurements_used: s.used.clone(),
            }),
        }
    }
}

#[derive(Debug, Serialize, ToSchema)]
pub struct PosesPage {
    pub job_id: String,
    pub from: i64,
    pub to: i64,
    pub poses: Vec<PoseView>,
}

pub(super) fn mode_of(raw: Option<&str>) -> ApiResult<Option<&str>> {
    match raw {
        None => Ok(None),
        Some(m) if carina_core::registration::Mode::parse(m).is_some() => Ok(Some(m)),
        Some(m) => Err(Invalid::new(
            "mode",
            format!("{m:?} is not b, c, d, e, f, f_product, em_smoother or f_lumen"),
        )
        .into()),
    }
}

/// A registered job, or why there are no poses to read.
pub(super) async fn registered_job(state: &AppState, raw: &str) -> ApiResult<JobId> {
    let id = JobId::parse(raw)?;
    let job = state.queue.get_job(id).await?;
    if ![
        crate::jobs::kinds::REGISTER_VIDEO,
        crate::jobs::kinds::TRACK_VIDEO,
        crate::jobs::kinds::RE_TRACK,
    ]
    .contains(&job.kind.as_str())
    {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            Code::NotARegistration,
            format!(
                "job {id} is a {} job; poses come from register-video, track-video and re-track jobs",
                job.kind.as_str()
            ),
        ));
    }
    if job.state != JobState::Succeeded {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            Code::JobNotFinished,
            format!(
                "job {id} is {}: its poses are stored when it succeeds",
                job.state.as_str()
            ),
        ));
    }
    Ok(id)
}

/// The poses of a register-video or track-video job, frame by frame (each field, each mode; a track's mode f
/// with its spread).
#[utoipa::path(get, path = "/api/v1/jobs/{id}/poses", tag = "jobs", params(PosesQuery),
    responses((status = 200, body = PosesPage), (status = 404, body = Problem), (status = 409, body = Problem),
              (status = 422, body = Problem)))]
pub async fn poses(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiQuery(query): ApiQuery<PosesQuery>,
) -> ApiResult<Json<PosesPage>> {
    let job = registered_job(&state, &id).await?;
    let from = query.from.unwrap_or(0);
    if from < 0 {
        return Err(Invalid::new("from", "must be a frame number, 0 or more").into());
    }
    let to = query.to.unwrap_or(from + 250);
    if to <= from || to - from > 2000 {
        return Err(Invalid::new("to", "must be after `from`, by at most 2000 frames").into());
    }
    let mode = mode_of(query.mode.as_deref())?;
    let poses = state.queue.job_poses(job, from..to, mode, 100_000).await?;
    Ok(Json(PosesPage {
        job_id: job.to_string(),
        from,
        to,
        poses: poses.iter().map(PoseView::from).collect(),
    }))
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct RenderQuery {
    pub frame: i64,
    /// top (default) or bottom, or whole for progressive video.
    pub field: Option<String>,
    /// The pose of this mode (default: a track's f, else the last mode the registration ran).
    pub mode: Option<String>,
    /// Turn the view about its axis by this much more than the stored pose, degrees (default 0).
    pub roll: Option<f64>,
    /// Image width in pixels, 16 to 1024 (default 256); the height follows the calibration's aspect.
    pub width: Option<usize>,
}

/// The virtual view at a stored pose, turned by a roll override: the airway deformed to the field's b₁.
#[utoipa::path(get, path = "/api/v1/jobs/{id}/render.png", tag = "jobs", params(RenderQuery),
    responses((status = 200, content_type = "image/png"), (status = 404, body = Problem),
              (status = 409, body = Problem), (status = 422, body = Problem)))]
pub async fn render(
    State(state): State<AppState>,
    caller: super::access::Caller,
    ApiPath(id): ApiPath<String>,
    ApiQuery(query): ApiQuery<RenderQuery>,
) -> ApiResult<Response> {
    if let Err(wait) = state.render_rate.take(caller.id, std::time::Instant::now()) {
        let seconds = wait.as_secs_f64().ceil().max(1.0) as u64;
        return Err(ApiError::new(
            StatusCode::TOO_MANY_REQUESTS,
            Code::RateLimited,
            format!(
                "more than {} views a second: ask again in {:.2} s",
                state.config.render_requests_per_second,
                wait.as_secs_f64()
            ),
        )
        .with_header(header::RETRY_AFTER, HeaderValue::from(seconds)));
    }
    let job = registered_job(&state, &id).await?;
    if query.frame < 0 {
        return Err(Invalid::new("frame", "must be a frame number, 0 or more").into());
    }
    let roll = query.roll.unwrap_or(0.0);
    if !roll.is_finite() {
        return Err(Invalid::new("roll", "must be a number of degrees").into());
    }
    let width = query.width.unwrap_or(256);
    if !(16..=1024).contains(&width) {
        return Err(Invalid::new("width", "must be from 16 to 1024 pixels").into());
    }
    let field = query.field.as_deref().unwrap_or("top");
    if carina_core::registration::FieldParity::parse(field).is_none() {
        return Err(Invalid::new("field", format!("{field:?} is not top, bottom or whole")).into());
    }
    let mode = mode_of(query.mode.as_deref())?;
    let poses = state
        .queue
        .job_poses(job, query.frame..query.frame + 1, mode, 16)
        .await?;
    // Without a mode: a track's pose (f), else the last mode the registration ran.
    let of_field = || poses.iter().filter(|p| p.field.name() == field);
    let pose = of_field()
        .find(|p| mode.is_none() && p.mode == carina_core::registration::Mode::Fused)
        .or_else(|| {
            of_field()
                .filter(|p| carina_core::registration::Mode::ALL.contains(&p.mode))
                .max_by_key(|p| p.mode)
        })
        .or_else(|| of_field().next_back())
        .ok_or_else(|| {
            ApiError::new(
                StatusCode::NOT_FOUND,
                Code::NoPose,
                format!(
                    "job {job} registered no {field} field of frame {}",
                    query.frame
                ),
            )
        })?;
    let Some(camera) = pose.camera_to_ct else {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            Code::NoPose,
            format!(
                "frame {} ({field}) has no pose: {} (no EM sample near its time)",
                query.frame, pose.status
            ),
        ));
    };
    let png = state
        .views
        .render_png(
            state.queue.as_ref(),
            &state.blobs,
            &state.decoded,
            job,
            camera,
            pose.b1,
            roll,
            width,
        )
        .await
        .map_err(|e| match e {
            crate::services::virtual_views::ViewError::Inputs(m) => {
                ApiError::new(StatusCode::CONFLICT, Code::UnusableInputs, m)
            }
            crate::services::virtual_views::ViewError::Storage(m) => ApiError::internal(m),
        })?;
    Ok((StatusCode::OK, [(header::CONTENT_TYPE, "image/png")], png).into_response())
}
