//! The browser pages in `static/`, built into the binary so that `carina` runs from anywhere; with
//! `static_dir` set they are read from disk instead, for development.

use axum::extract::{Request, State};
use axum::http::{header, HeaderValue, Method, StatusCode, Uri};
use axum::response::{IntoResponse, Response};

use super::problem::{ApiError, Code};
use super::AppState;

/// The digest of `static/` as it was when the binary was built (see `build.rs`).
pub const EMBEDDED_DIGEST: &str = env!("PAGES_DIGEST");

#[derive(rust_embed::RustEmbed)]
#[folder = "../static"]
struct Pages;

pub async fn serve(State(state): State<AppState>, uri: Uri, request: Request) -> Response {
    // Pages are only read.
    if !matches!(*request.method(), Method::GET | Method::HEAD) {
        return ApiError::new(
            StatusCode::METHOD_NOT_ALLOWED,
            Code::MethodNotAllowed,
            format!("{} serves pages to GET only", uri.path()),
        )
        .with_header(header::ALLOW, HeaderValue::from_static("GET, HEAD"))
        .into_response();
    }
    let path = uri.path().trim_start_matches('/');
    let path = if path.is_empty() || path.ends_with('/') {
        format!("{path}index.html")
    } else {
        path.to_owned()
    };
    if path
        .split('/')
        .any(|part| part == ".." || part.starts_with('.'))
    {
        return ApiError::not_found(format!("no page at {}", uri.path())).into_response();
    }
    let content = match &state.config.static_dir {
        Some(dir) => tokio::fs::read(dir.join(&path)).await.ok(),
        None => Pages::get(&path).map(|f| f.data.into_owned()),
    };
    match content {
        Some(bytes) => {
            let mime = mime_guess::from_path(&path).first_or_octet_stream();
            (
                StatusCode::OK,
                [
                    (header::CONTENT_TYPE, mime.essence_str().to_owned()),
                    (header::CACHE_CONTROL, "no-cache".to_owned()),
                    (
                        header::HeaderName::from_static("x-carina-pages"),
                        if state.config.static_dir.is_some() {
                            "from-disk".to_owned()
                        } else {
                            EMBEDDED_DIGEST.to_owned()
                        },
                    ),
                ],
                bytes,
            )
                .into_response()
        }
        None => ApiError::not_found(format!("no page at {}", uri.path())).into_response(),
    }
}
