//! The headers every answer carries so that a browser never runs, frames or sniffs what carina serves in a way
//! carina did not mean: pages load only carina's own scripts, nothing is framed, nothing is read by another
//! site's page, and a patient's scan is never taken for HTML.

use axum::extract::{Request, State};
use axum::http::{header, HeaderName, HeaderValue};
use axum::middleware::Next;
use axum::response::Response;

/// The SHA-256 of the import map inline in `static/index.html` (the pages load three.js through it); a page's
/// only inline script, allowed by its hash so that no other inline script runs. The test below keeps it true.
const IMPORT_MAP_SHA256: &str = "sha256-+mly31C+QQSAeXrtrKLIXFjPzAin+3Nu2O5/lqJcZv8=";

/// What the pages may load: their own scripts, styles and API, images carina draws (canvas blobs, data URLs),
/// the Rerun viewer's Wasm (compiled by the page: `'wasm-unsafe-eval'`, which lets no script be evaluated) and
/// the tracking jobs' live streams on their ports of carina's host.
pub fn page_policy(config: &crate::config::Config) -> HeaderValue {
    let live: String = (0..config.rerun_live_ports)
        .filter(|_| config.rerun_live_port != 0)
        .filter_map(|i| config.rerun_live_port.checked_add(i))
        .map(|port| format!(" http://*:{port} https://*:{port}"))
        .collect();
    let policy = format!(
        "default-src 'self'; script-src 'self' '{IMPORT_MAP_SHA256}' 'wasm-unsafe-eval'; style-src 'self'; \
         img-src 'self' data: blob:; connect-src 'self'{live}; object-src 'none'; base-uri 'none'; \
         form-action 'self'; frame-ancestors 'none'"
    );
    HeaderValue::from_str(&policy).unwrap_or(HeaderValue::from_static("default-src 'self'"))
}

/// A downloaded file is never a page: no script, no plug-in, its own opaque origin if a browser shows it.
pub const DOWNLOAD_POLICY: &str = "default-src 'none'; sandbox; frame-ancestors 'none'";

/// Adds the headers a handler did not set itself; `policy` is the pages' ([`page_policy`]).
pub async fn add(State(policy): State<HeaderValue>, request: Request, next: Next) -> Response {
    let mut response = next.run(request).await;
    let headers = response.headers_mut();
    let fixed: [(HeaderName, &str); 5] = [
        (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        (header::X_FRAME_OPTIONS, "DENY"),
        (header::REFERRER_POLICY, "same-origin"),
        (
            HeaderName::from_static("cross-origin-opener-policy"),
            "same-origin",
        ),
        (
            HeaderName::from_static("cross-origin-resource-policy"),
            "same-origin",
        ),
    ];
    for (name, value) in fixed {
        headers
            .entry(name)
            .or_insert(HeaderValue::from_static(value));
    }
    if !headers.contains_key(header::CONTENT_SECURITY_POLICY) {
        headers.insert(header::CONTENT_SECURITY_POLICY, policy);
    }
    response
}

#[cfg(test)]
mod tests {
    use super::*;
    use base64::Engine;
    use sha2::Digest;

    #[test]
    fn the_import_map_is_the_one_allowed_inline_script() {
        let page = include_str!("../../../static/index.html");
        let scripts: Vec<&str> = page
            .split("<script")
            .skip(1)
            .filter(|s| !s.trim_start().starts_with("type=\"module\" src="))
            .collect();
        assert_eq!(
            scripts.len(),
            1,
            "index.html has one inline script, the import map"
        );
        let body = scripts[0]
            .split_once('>')
            .and_then(|(_, rest)| rest.split_once("</script>"))
            .map(|(body, _)| body)
            .unwrap();
        let digest = base64::engine::general_purpose::STANDARD.encode(sha2::Sha256::digest(body));
        assert_eq!(
            IMPORT_MAP_SHA256,
            format!("sha256-{digest}"),
            "the import map changed: update IMPORT_MAP_SHA256"
        );
        let api_page = include_str!("../../../static/api.html");
        assert!(
            !api_page.contains("<style")
                && api_page
                    .split("<script")
                    .skip(1)
                    .all(|s| s.contains("src=")),
            "api.html has inline script or style, which the pages' policy refuses"
        );
    }
}
