//! The HTTP API under `/api/v1`, the operations endpoints and the pages.

mod access;
mod assets;
mod audit;
pub mod bodies;
pub mod connections;
mod credentials;
mod dataset_versions;
mod em_samples;
mod extract;
mod frame_labels;
mod frames;
mod identity;
mod jobs;
mod label_export;
mod login;
mod members;
mod openapi;
mod operations;
pub mod origin;
mod pages;
mod preconditions;
mod problem;
mod projects;
mod rater_agreement;
mod re_track;
mod registered_poses;
mod rerun_viewer;
mod resumable_uploads;
mod review_queue;
pub mod routes;
mod security_headers;
mod sessions;
mod slices;
mod state;
mod subjects;
mod tags;
mod tokens;
mod users;

use axum::extract::DefaultBodyLimit;
use axum::Router;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::trace::TraceLayer;

pub use access::{Access, Locate};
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

/// How long a resumable upload that does not move is kept (ms).
pub fn resumable_upload_expiry_ms() -> i64 {
    resumable_uploads::EXPIRY_MS
}

/// The resumable uploads' service over this state's stores.
pub fn resumable_uploads_of(state: &AppState) -> crate::services::resumable_uploads::Uploads<'_> {
    resumable_uploads::uploads(state)
}

pub fn router(state: AppState) -> Router {
    let mut api = Router::new();
    let mut root = Router::new();
    for endpoint in routes::endpoints() {
        let route = endpoint.route;
        let handler = endpoint.handler.layer(axum::middleware::from_fn_with_state(
            (state.clone(), route.access),
            access::enforce,
        ));
        match route.path.strip_prefix(routes::API_PREFIX) {
            Some(inside) => api = api.route(inside, handler),
            None => root = root.route(route.path, handler),
        }
    }
    let api = api
        .fallback(|uri: axum::http::Uri| async move {
            ApiError::new(
                axum::http::StatusCode::NOT_FOUND,
                Code::RouteNotFound,
                format!("no API route at {}", uri.path()),
            )
        })
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(JSON_BODY_LIMIT));

    root.nest(routes::API_PREFIX, api)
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
        .layer(axum::middleware::from_fn_with_state(
            security_headers::page_policy(&state.config),
            security_headers::add,
        ))
        .layer(TraceLayer::new_for_http())
        .layer(CatchPanicLayer::custom(|_| {
            axum::response::IntoResponse::into_response(ApiError::internal(
                "a request handler panicked",
            ))
        }))
        .with_state(state)
}
