//! The HTTP API under `/api/v1`, the operations endpoints and the pages.

mod assets;
mod audit;
pub mod bodies;
pub mod connections;
mod credentials;
mod em_samples;
mod extract;
mod frames;
mod identity;
mod jobs;
mod login;
mod openapi;
mod operations;
pub mod origin;
mod pages;
mod preconditions;
mod problem;
mod projects;
mod registered_poses;
mod security_headers;
mod sessions;
mod slices;
mod state;
mod subjects;

use axum::extract::DefaultBodyLimit;
use axum::routing::{get, post};
use axum::Router;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::trace::TraceLayer;

pub use extract::Listing;
pub use openapi::ApiDoc;
pub use problem::{ApiError, Code, Problem};
pub use state::AppState;

/// JSON bodies are small; files go through the streaming upload, which has its own limit.
const JSON_BODY_LIMIT: usize = 1024 * 1024;

async fn method_not_allowed() -> ApiError {
    ApiError::new(
        axum::http::StatusCode::METHOD_NOT_ALLOWED,
        Code::MethodNotAllowed,
        "this route does not take that method",
    )
}

pub fn router(state: AppState) -> Router {
    let api = Router::new()
        .route("/projects", get(projects::list).post(projects::create))
        .route(
            "/projects/{id}",
            get(projects::get)
                .patch(projects::update)
                .delete(projects::delete),
        )
        .route("/projects/{id}/audit", get(audit::project))
        .route(
            "/projects/{id}/subjects",
            get(subjects::list).post(subjects::create),
        )
        .route(
            "/subjects/{id}",
            get(subjects::get)
                .patch(subjects::update)
                .delete(subjects::delete),
        )
        .route(
            "/subjects/{id}/sessions",
            get(sessions::list).post(sessions::create),
        )
        .route(
            "/sessions/{id}",
            get(sessions::get)
                .patch(sessions::update)
                .delete(sessions::delete),
        )
        .route("/assets/{id}/audit", get(audit::asset))
        .route(
            "/sessions/{id}/assets",
            get(assets::list).post(assets::upload),
        )
        .route(
            "/assets/{id}",
            get(assets::get)
                .patch(assets::update)
                .delete(assets::delete),
        )
        .route("/assets/{id}/content", get(assets::content))
        .route("/assets/{id}/slice.png", get(slices::slice_png))
        .route("/assets/{id}/samples", get(em_samples::samples))
        .route("/assets/{id}/frames/{n}", get(frames::frame))
        .route("/job-kinds", get(jobs::kinds))
        .route("/jobs", get(jobs::list).post(jobs::submit))
        .route("/jobs/{id}", get(jobs::get))
        .route("/jobs/{id}/cancel", post(jobs::cancel))
        .route("/jobs/{id}/log", get(jobs::log))
        .route("/jobs/{id}/poses", get(registered_poses::poses))
        .route("/jobs/{id}/render.png", get(registered_poses::render))
        .route("/jobs/{id}/events", get(jobs::job_events))
        .route("/events/jobs", get(jobs::all_job_events))
        .route("/openapi.json", get(openapi::document))
        .route("/login", post(login::login))
        .route("/logout", post(login::logout))
        .route("/me", get(login::me))
        .fallback(|uri: axum::http::Uri| async move {
            ApiError::new(
                axum::http::StatusCode::NOT_FOUND,
                Code::RouteNotFound,
                format!("no API route at {}", uri.path()),
            )
        })
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(JSON_BODY_LIMIT));

    Router::new()
        .nest("/api/v1", api)
        .route("/healthz", get(operations::healthz))
        .route("/readyz", get(operations::readyz))
        .route("/metrics", get(operations::metrics))
        .method_not_allowed_fallback(method_not_allowed)
        .route_layer(axum::middleware::from_fn(operations::record_request))
        .fallback(pages::serve)
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            credentials::check,
        ))
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            origin::same_origin,
        ))
        .layer(axum::middleware::from_fn(security_headers::add))
        .layer(TraceLayer::new_for_http())
        .layer(CatchPanicLayer::custom(|_| {
            axum::response::IntoResponse::into_response(ApiError::internal(
                "a request handler panicked",
            ))
        }))
        .with_state(state)
}
