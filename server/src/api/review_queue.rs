//! What a reviewer should look at next: the fields of a tracked video the tracker is least sure of, first,
//! leaving out those the reviewer has labelled, with how far through they are.

use axum::extract::State;
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::access::Caller;
use super::extract::{ApiPath, ApiQuery};
use super::problem::{ApiResult, Problem};
use super::registered_poses::{mode_of, registered_job};
use super::AppState;
use crate::domain::{Invalid, Verdict};
use crate::store::RegisteredPose;

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct QueueQuery {
    /// The poses reviewed (default f, a track's fused pose).
    pub mode: Option<String>,
    /// Only every Nth frame (default 1: every frame).
    pub every: Option<i64>,
    /// How many fields to list, 1 to 500 (default 50).
    pub limit: Option<usize>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct QueuedField {
    pub frame: i64,
    pub field: String,
    pub time_s: f64,
    pub roll_deg: f64,
    /// How unsure the tracker is: its roll spread (degrees) where it has one, else 180 × (1 − similarity) for a
    /// registration's pose, 180 for a field it refused.
    pub uncertainty: f64,
    pub status: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ReviewQueue {
    pub mode: String,
    pub every: i64,
    /// Fields in the sample.
    pub total: usize,
    /// Of those, the ones the caller has labelled.
    pub labelled: usize,
    /// The caller's unlabelled fields, the most uncertain first.
    pub next: Vec<QueuedField>,
}

fn uncertainty(pose: &RegisteredPose) -> f64 {
    if pose.status == "refused" || pose.camera_to_ct.is_none() {
        return 180.0;
    }
    match (&pose.spread, pose.similarity) {
        (Some(spread), _) => spread.roll_sd_deg,
        (None, Some(similarity)) => 180.0 * (1.0 - similarity.clamp(0.0, 1.0)),
        (None, None) => 0.0,
    }
}

/// The caller's review queue of a tracked video: its sampled fields the tracker is least sure of first, those
/// already labelled left out.
#[utoipa::path(get, path = "/api/v1/jobs/{id}/review-queue", tag = "review", params(QueueQuery),
    responses((status = 200, body = ReviewQueue), (status = 404, body = Problem), (status = 409, body = Problem),
              (status = 422, body = Problem)))]
pub async fn queue(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
    ApiQuery(query): ApiQuery<QueueQuery>,
) -> ApiResult<Json<ReviewQueue>> {
    let job = registered_job(&state, &id).await?;
    let mode = mode_of(Some(query.mode.as_deref().unwrap_or("f")))?.unwrap_or("f");
    let every = query.every.unwrap_or(1);
    if !(1..=10_000).contains(&every) {
        return Err(Invalid::new("every", "must be between 1 and 10000").into());
    }
    let limit = query.limit.unwrap_or(50);
    if !(1..=500).contains(&limit) {
        return Err(Invalid::new("limit", "must be between 1 and 500").into());
    }
    let poses = state
        .queue
        .job_poses(job, 0..i64::MAX, Some(mode), 100_000)
        .await?;
    let mine: std::collections::HashSet<(i64, &'static str)> = state
        .labels
        .current_labels(job, Some(caller.id))
        .await?
        .into_iter()
        .filter(|l| l.judgement.verdict != Verdict::Clear)
        .map(|l| (l.frame, l.field.name()))
        .collect();
    let labelled = |pose: &RegisteredPose| mine.contains(&(pose.frame as i64, pose.field.name()));
    let sample: Vec<&RegisteredPose> = poses
        .iter()
        .filter(|p| p.frame as i64 % every == 0)
        .collect();
    let done = sample.iter().filter(|p| labelled(p)).count();
    let mut next: Vec<&RegisteredPose> = sample.iter().copied().filter(|p| !labelled(p)).collect();
    // The least sure first; equal ones in the video's order.
    next.sort_by(|a, b| {
        uncertainty(b)
            .total_cmp(&uncertainty(a))
            .then(a.frame.cmp(&b.frame))
    });
    Ok(Json(ReviewQueue {
        mode: mode.to_owned(),
        every,
        total: sample.len(),
        labelled: done,
        next: next
            .into_iter()
            .take(limit)
            .map(|p| QueuedField {
                frame: p.frame as i64,
                field: p.field.name().to_owned(),
                time_s: p.time_s,
                roll_deg: p.roll_deg,
                uncertainty: uncertainty(p),
                status: p.status.clone(),
            })
            .collect(),
    }))
}
