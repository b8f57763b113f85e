use std::time::Instant;

use axum::extract::{MatchedPath, Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde_json::json;

use super::AppState;

/// Liveness: the process answers.
pub async fn healthz() -> Json<serde_json::Value> {
    Json(json!({ "status": "ok", "version": env!("CARGO_PKG_VERSION") }))
}

/// Readiness: the database and the blob store both answer.
pub async fn readyz(State(state): State<AppState>) -> Response {
    let database = state.meta.ping().await;
    let blobs = state.blobs.ping().await;
    let ready = database.is_ok() && blobs.is_ok();
    let describe = |r: Result<(), String>| match r {
        Ok(()) => json!("ok"),
        Err(e) => json!(e),
    };
    let body = json!({
        "status": if ready { "ready" } else { "unavailable" },
        "database": describe(database.map_err(|e| e.to_string())),
        "blob_store": describe(blobs.map_err(|e| e.to_string())),
    });
    let status = if ready {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    (status, Json(body)).into_response()
}

/// Prometheus text exposition: request counts and latencies, jobs by state, queue depth.
pub async fn metrics(State(state): State<AppState>) -> Response {
    if let Ok(counts) = state.queue.count_by_state().await {
        for (job_state, n) in counts {
            metrics::gauge!("carina_jobs", "state" => job_state.as_str()).set(n as f64);
            if job_state == crate::domain::JobState::Queued {
                metrics::gauge!("carina_queue_depth").set(n as f64);
            }
        }
    }
    let (entries, kib) = state.decoded.usage().await;
    metrics::gauge!("carina_decoded_assets").set(entries as f64);
    metrics::gauge!("carina_decoded_assets_bytes").set((kib * 1024) as f64);
    let (runs, kib) = state.frames.usage().await;
    metrics::gauge!("carina_decoded_frame_runs").set(runs as f64);
    metrics::gauge!("carina_decoded_frame_runs_bytes").set((kib * 1024) as f64);
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        state.metrics.render(),
    )
        .into_response()
}

/// Counts every request and its latency by method, route template and status.
pub async fn record_request(request: Request, next: Next) -> Response {
    let started = Instant::now();
    let method = request.method().to_string();
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_owned(), |p| p.as_str().to_owned());
    let response = next.run(request).await;
    let status = response.status().as_u16().to_string();
    let labels = [("method", method), ("route", route), ("status", status)];
    metrics::counter!("carina_http_requests_total", &labels).increment(1);
    metrics::histogram!("carina_http_request_duration_seconds", &labels)
        .record(started.elapsed().as_secs_f64());
    response
}
