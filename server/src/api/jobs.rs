use std::convert::Infallible;
use std::time::Duration;

use axum::extract::State;
use axum::http::StatusCode;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::Json;
use futures::{Stream, StreamExt};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::access::Caller;
use super::assets::asset_id;
use super::bodies::{Job, JobLogEntry};
use super::extract::{Actor, ApiJson, ApiPath, ApiQuery, ListQuery, Listing};
use super::problem::{ApiError, ApiResult, Problem};
use super::sessions::session_id;
use super::AppState;
use crate::domain::{Invalid, JobId, JobKind, JobState, SessionId};
use crate::store::{self, JobFilter, NewJob};

/// How often progress streams look at the database; workers may live in other processes.
const STREAM_POLL: Duration = Duration::from_millis(250);

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SubmitJob {
    /// The session the job works on; its results are stored there.
    pub session_id: String,
    /// A kind from `GET /api/v1/job-kinds`.
    pub kind: String,
    #[serde(default = "empty_object")]
    #[schema(value_type = Object)]
    pub parameters: serde_json::Value,
    /// Input assets, in the order the job uses them; all from the job's session.
    #[serde(default)]
    pub inputs: Vec<String>,
}

fn empty_object() -> serde_json::Value {
    serde_json::json!({})
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct JobListQuery {
    pub limit: Option<u32>,
    pub cursor: Option<String>,
    pub session_id: Option<String>,
    /// queued, running, succeeded, failed or cancelled.
    pub state: Option<String>,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct LogQuery {
    /// Only lines after this `seq`.
    #[serde(default)]
    pub after: i64,
    pub limit: Option<u32>,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct EventsQuery {
    /// Only jobs of this session.
    pub session_id: Option<String>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct JobKindInfo {
    pub kind: String,
    pub description: String,
}

fn job_id(raw: &str) -> ApiResult<JobId> {
    Ok(JobId::parse(raw)?)
}

/// The job kinds this server runs.
#[utoipa::path(get, path = "/api/v1/job-kinds", tag = "jobs", responses((status = 200, body = Vec<JobKindInfo>)))]
pub async fn kinds(State(state): State<AppState>) -> Json<Vec<JobKindInfo>> {
    Json(
        state
            .registry
            .kinds()
            .map(|h| JobKindInfo {
                kind: h.kind().into(),
                description: h.description().into(),
            })
            .collect(),
    )
}

/// Submit a job. It is checked at once and queued; a worker picks it up.
#[utoipa::path(post, path = "/api/v1/jobs", tag = "jobs", request_body = SubmitJob,
    responses((status = 202, body = Job), (status = 404, body = Problem), (status = 409, body = Problem),
              (status = 422, body = Problem)))]
pub async fn submit(
    State(state): State<AppState>,
    Actor(user): Actor,
    ApiJson(body): ApiJson<SubmitJob>,
) -> ApiResult<(StatusCode, Json<Job>)> {
    let session = session_id(&body.session_id)?;
    let kind = JobKind::parse(&body.kind)?;
    let handler = state.registry.get(kind.as_str()).ok_or_else(|| {
        let known: Vec<_> = state.registry.kinds().map(|h| h.kind()).collect();
        ApiError::from(Invalid::new(
            "kind",
            format!(
                "this server cannot run {:?}; it runs {}",
                kind.as_str(),
                known.join(", ")
            ),
        ))
    })?;
    let inputs = body
        .inputs
        .iter()
        .map(|raw| asset_id(raw))
        .collect::<Result<Vec<_>, _>>()?;
    let job = queue_job(
        &state,
        handler,
        session,
        kind,
        body.parameters,
        inputs,
        user,
    )
    .await?;
    Ok((StatusCode::ACCEPTED, Json(job)))
}

/// Checks a job against its handler and queues it: what `POST /jobs` and the routes that make a job for the
/// caller (a re-track) share.
pub(super) async fn queue_job(
    state: &AppState,
    handler: std::sync::Arc<dyn crate::jobs::JobHandler>,
    session: SessionId,
    kind: JobKind,
    parameters: serde_json::Value,
    inputs: Vec<crate::domain::AssetId>,
    user: crate::domain::UserName,
) -> ApiResult<Job> {
    let mut input_assets = Vec::with_capacity(inputs.len());
    for &id in &inputs {
        input_assets.push(state.meta.get_asset(id).await?);
    }
    handler.validate(&parameters, &input_assets)?;
    let job = state
        .queue
        .submit(NewJob {
            session_id: session,
            kind,
            parameters,
            inputs,
            created_by: user,
            max_attempts: state.config.max_attempts,
        })
        .await?;
    state.wake.notify_one();
    Ok(job.into())
}

/// List jobs of the projects the caller reaches, optionally of one session or in one state.
#[utoipa::path(get, path = "/api/v1/jobs", tag = "jobs", params(JobListQuery),
    responses((status = 200, body = Listing<Job>)))]
pub async fn list(
    State(state): State<AppState>,
    caller: Caller,
    ApiQuery(query): ApiQuery<JobListQuery>,
) -> ApiResult<Json<Listing<Job>>> {
    let page = ListQuery {
        limit: query.limit,
        cursor: query.cursor,
    }
    .page()?;
    let filter = JobFilter {
        session_id: query.session_id.as_deref().map(session_id).transpose()?,
        state: query
            .state
            .as_deref()
            .map(str::parse::<JobState>)
            .transpose()?,
        reach: caller.reach,
    };
    let items = state.queue.list_jobs(&filter, &page).await?;
    Ok(Json(Listing::from_page(items, &page, |j| j.id.to_string())))
}

/// Get a job: state, progress, stage, attempt, timings, inputs and result assets.
#[utoipa::path(get, path = "/api/v1/jobs/{id}", tag = "jobs",
    responses((status = 200, body = Job), (status = 404, body = Problem)))]
pub async fn get(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<Json<Job>> {
    Ok(Json(state.queue.get_job(job_id(&id)?).await?.into()))
}

/// Cancel a job: a queued job at once, a running one at its next checkpoint. Finished jobs are unchanged.
#[utoipa::path(post, path = "/api/v1/jobs/{id}/cancel", tag = "jobs",
    responses((status = 202, body = Job), (status = 404, body = Problem)))]
pub async fn cancel(
    State(state): State<AppState>,
    Actor(user): Actor,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<(StatusCode, Json<Job>)> {
    let id = job_id(&id)?;
    let job = state.queue.get_job(id).await?;
    if job.state.is_terminal() {
        return Ok((StatusCode::OK, Json(job.into())));
    }
    Ok((
        StatusCode::ACCEPTED,
        Json(state.queue.request_cancel(id, &user).await?.into()),
    ))
}

/// Read a job's log, every attempt's lines in order.
#[utoipa::path(get, path = "/api/v1/jobs/{id}/log", tag = "jobs", params(LogQuery),
    responses((status = 200, body = Vec<JobLogEntry>), (status = 404, body = Problem)))]
pub async fn log(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiQuery(query): ApiQuery<LogQuery>,
) -> ApiResult<Json<Vec<JobLogEntry>>> {
    let lines = state
        .queue
        .read_log(job_id(&id)?, query.after, query.limit.unwrap_or(1000))
        .await?;
    Ok(Json(lines.into_iter().map(JobLogEntry::from).collect()))
}

fn job_event(job: &store::Job) -> Event {
    Event::default()
        .event("job")
        .id(format!("{}", job.updated_at))
        .json_data(Job::from(job.clone()))
        .unwrap_or_else(|_| Event::default().event("error"))
}

/// A Server-Sent-Events stream of one job: an event `job` with the job's record whenever it changes, ending
/// after the job reaches a final state.
#[utoipa::path(get, path = "/api/v1/jobs/{id}/events", tag = "jobs",
    responses((status = 200, content_type = "text/event-stream"), (status = 404, body = Problem)))]
pub async fn job_events(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<Sse<impl Stream<Item = Result<Event, Infallible>>>> {
    let id = job_id(&id)?;
    let first = state.queue.get_job(id).await?;
    let stop = state.shutdown.clone().cancelled_owned();
    let stream = futures::stream::unfold(
        (state, Some(first), None::<i64>),
        move |(state, pending, last_seen)| async move {
            let mut pending = pending;
            loop {
                if let Some(job) = pending.take() {
                    let seen = job.updated_at;
                    let done = job.state.is_terminal();
                    let event = job_event(&job);
                    // After a final state the next poll yields nothing, which ends the stream.
                    let next = if done { i64::MAX } else { seen };
                    return Some((Ok(event), (state, None, Some(next))));
                }
                if last_seen == Some(i64::MAX) {
                    return None;
                }
                tokio::time::sleep(STREAM_POLL).await;
                match state.queue.get_job(id).await {
                    Ok(job) if Some(job.updated_at) != last_seen => pending = Some(job),
                    Ok(_) => {}
                    Err(_) => return None,
                }
            }
        },
    );
    Ok(Sse::new(stream.take_until(stop)).keep_alive(KeepAlive::default()))
}

/// A Server-Sent-Events stream of every job change on the server (or in one session): an event `job` each time.
#[utoipa::path(get, path = "/api/v1/events/jobs", tag = "jobs", params(EventsQuery),
    responses((status = 200, content_type = "text/event-stream")))]
pub async fn all_job_events(
    State(state): State<AppState>,
    caller: Caller,
    ApiQuery(query): ApiQuery<EventsQuery>,
) -> ApiResult<Sse<impl Stream<Item = Result<Event, Infallible>>>> {
    let session = query.session_id.as_deref().map(session_id).transpose()?;
    let visible = Visible::new(caller.reach);
    let stop = state.shutdown.clone().cancelled_owned();
    let cursor = Cursor {
        at: crate::domain::now_ms(),
        seen_at: Vec::new(),
    };
    let stream = futures::stream::unfold(
        (
            state,
            cursor,
            std::collections::VecDeque::<store::Job>::new(),
            visible,
        ),
        move |(state, mut cursor, mut ready, mut visible)| async move {
            loop {
                if let Some(job) = ready.pop_front() {
                    return Some((Ok(job_event(&job)), (state, cursor, ready, visible)));
                }
                tokio::time::sleep(STREAM_POLL).await;
                let Ok(changed) = state.queue.jobs_changed_since(cursor.at - 1, 500).await else {
                    return None;
                };
                for job in changed {
                    if !cursor.advance(&job) {
                        continue;
                    }
                    if session.is_none_or(|s| s == job.session_id)
                        && visible.shows(&state, job.session_id).await
                    {
                        ready.push_back(job);
                    }
                }
            }
        },
    );
    Ok(Sse::new(stream.take_until(stop)).keep_alive(KeepAlive::default()))
}

/// Which sessions' jobs a stream may show its caller: those of projects they reach, each session's project
/// looked up once.
struct Visible {
    reach: store::Reach,
    known: std::collections::HashMap<SessionId, bool>,
}

impl Visible {
    fn new(reach: store::Reach) -> Self {
        Self {
            reach,
            known: Default::default(),
        }
    }

    async fn shows(&mut self, state: &AppState, session: SessionId) -> bool {
        if self.reach == store::Reach::All {
            return true;
        }
        if let Some(known) = self.known.get(&session) {
            return *known;
        }
        let shown = matches!(
            state.meta.project_of(store::InProject::Session(session)).await,
            Ok(Some(project)) if self.reach.includes(project)
        );
        self.known.insert(session, shown);
        shown
    }
}

/// Position in the stream of job changes. Changes are read from `at` inclusive, because another change may
/// commit later with the same millisecond; the ids already sent for that millisecond are skipped.
struct Cursor {
    at: i64,
    seen_at: Vec<JobId>,
}

impl Cursor {
    /// Whether `job`'s change is new, moving the cursor past it.
    fn advance(&mut self, job: &store::Job) -> bool {
        if job.updated_at < self.at || (job.updated_at == self.at && self.seen_at.contains(&job.id))
        {
            return false;
        }
        if job.updated_at > self.at {
            self.at = job.updated_at;
            self.seen_at.clear();
        }
        self.seen_at.push(job.id);
        true
    }
}
