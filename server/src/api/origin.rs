//! Who a request comes from, as far as HTTP can tell: the host it names and the page that sent it.
//!
//! carina usually listens on a clinician's own machine or a lab's LAN, where every web page the clinician opens
//! can send requests to it. Two checks keep those pages out:
//! - **Host.** A page whose domain was rebound to this machine's address (DNS rebinding) is same-origin with
//!   itself, so the browser lets it read every answer; its requests still name its own domain in `Host`. Only
//!   the names in `allowed_hosts` are answered.
//! - **Origin.** A cross-site form, or a `no-cors` fetch, can send a state-changing request without asking
//!   first. Browsers name the sending page in `Origin` (and `Sec-Fetch-Site`); a change is accepted only from
//!   carina's own origin, from one in `allowed_origins`, or from a client that is not a browser page at all
//!   (scripts send neither header).

use axum::extract::{Request, State};
use axum::http::{header, HeaderMap, Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::problem::{ApiError, Code};
use super::AppState;

/// A web origin: scheme, host and port, as RFC 6454 compares them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Origin {
    scheme: String,
    host: String,
    port: u16,
}

impl Origin {
    /// `scheme://host[:port]`, nothing after it (a trailing `/` is allowed); `None` for anything else,
    /// `null` included.
    pub fn parse(text: &str) -> Option<Self> {
        let url = url::Url::parse(text).ok()?;
        if !matches!(url.scheme(), "http" | "https")
            || !matches!(url.path(), "" | "/")
            || url.query().is_some()
            || url.fragment().is_some()
            || !url.username().is_empty()
            || url.password().is_some()
        {
            return None;
        }
        Some(Self {
            scheme: url.scheme().to_owned(),
            host: normalise_host(url.host_str()?),
            port: url.port_or_known_default()?,
        })
    }

    /// Whether a request carrying `Host: host` is addressed to this origin's server. The scheme is not in
    /// `Host`; behind a TLS proxy `https://carina.lab` arrives as `Host: carina.lab`, so a missing port in
    /// `Host` is taken as the origin's scheme's default.
    fn serves(&self, host: &RequestHost) -> bool {
        let default = if self.scheme == "https" { 443 } else { 80 };
        self.host == host.name && self.port == host.port.unwrap_or(default)
    }
}

/// The host a request names: `Host` (HTTP/1.1) or the URI's authority (HTTP/2).
#[derive(Debug, PartialEq, Eq)]
struct RequestHost {
    name: String,
    port: Option<u16>,
}

impl RequestHost {
    fn of(request: &Request) -> Option<Self> {
        let text = match request.headers().get(header::HOST) {
            Some(value) => value.to_str().ok()?.to_owned(),
            None => request.uri().authority()?.as_str().to_owned(),
        };
        Self::parse(&text)
    }

    fn parse(text: &str) -> Option<Self> {
        let text = text.trim();
        let (name, port) = if let Some(rest) = text.strip_prefix('[') {
            let (name, after) = rest.split_once(']')?;
            match after {
                "" => (name, None),
                _ => (name, Some(after.strip_prefix(':')?.parse().ok()?)),
            }
        } else {
            match text.rsplit_once(':') {
                Some((name, port)) => (name, Some(port.parse().ok()?)),
                None => (text, None),
            }
        };
        if name.is_empty() || name.contains(['/', '@', ' ', '[', ']']) {
            return None;
        }
        Some(Self {
            name: normalise_host(name),
            port,
        })
    }
}

/// Lower case, without brackets or the root's trailing dot: `LOCALHOST.` and `localhost` are one host.
fn normalise_host(host: &str) -> String {
    host.trim_start_matches('[')
        .trim_end_matches(']')
        .trim_end_matches('.')
        .to_ascii_lowercase()
}

/// Probes that say only whether the process is up; container platforms call them by the pod's address.
fn is_probe(path: &str) -> bool {
    matches!(path, "/healthz" | "/readyz")
}

/// Whether the method may change something (RFC 9110 §9.2.1: all but the safe ones).
pub(super) fn changes_state(method: &Method) -> bool {
    !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS)
}

/// Refuses requests that name a host carina does not serve, and changes sent by another site's pages.
pub async fn same_origin(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let path = request.uri().path();
    if is_probe(path) {
        return next.run(request).await;
    }
    let host = RequestHost::of(&request);
    let allowed = host.as_ref().is_some_and(|h| {
        state
            .config
            .allowed_hosts
            .iter()
            .any(|a| normalise_host(a) == h.name)
    });
    let Some(host) = host.filter(|_| allowed) else {
        // The name is not echoed: it is whatever the client chose to send.
        return ApiError::new(
            StatusCode::MISDIRECTED_REQUEST,
            Code::HostNotAllowed,
            "this server does not answer for the host the request names (Host header); \
             the configuration's allowed_hosts lists those it does",
        )
        .with_field("host")
        .into_response();
    };
    if changes_state(request.method()) {
        if let Err(refusal) = check_sender(request.headers(), &host, &state.config.allowed_origins)
        {
            return refusal.into_response();
        }
    }
    next.run(request).await
}

fn check_sender(
    headers: &HeaderMap,
    host: &RequestHost,
    allowed_origins: &[String],
) -> Result<(), ApiError> {
    let refuse = |detail: &str| {
        Err(ApiError::new(
            StatusCode::FORBIDDEN,
            Code::CrossOriginRequest,
            detail.to_owned(),
        )
        .with_field("origin"))
    };
    if let Some(value) = headers.get(header::ORIGIN) {
        let Some(origin) = value.to_str().ok().and_then(Origin::parse) else {
            return refuse(
                "a page with an opaque or unreadable Origin may not change data on this server",
            );
        };
        let listed = allowed_origins
            .iter()
            .filter_map(|o| Origin::parse(o))
            .any(|o| o == origin);
        if !(origin.serves(host) || listed) {
            return refuse(
                "a page from another origin may not change data on this server; \
                 add its origin to allowed_origins if it should",
            );
        }
        return Ok(());
    }
    // Without Origin (older browsers on some requests), the Fetch metadata still tells a foreign page apart.
    match headers.get("sec-fetch-site").and_then(|v| v.to_str().ok()) {
        None | Some("same-origin") | Some("none") => Ok(()),
        Some(_) => refuse("a page from another site may not change data on this server"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    fn host(text: &str) -> RequestHost {
        RequestHost::parse(text).unwrap()
    }

    #[test]
    fn hosts_are_read_with_and_without_ports() {
        assert_eq!(
            host("LocalHost.:8080"),
            RequestHost {
                name: "localhost".into(),
                port: Some(8080)
            }
        );
        assert_eq!(host("[::1]:9000").name, "::1");
        assert_eq!(host("[::1]").port, None);
        assert_eq!(host("carina.lab").port, None);
        for bad in ["", "a:b", "[::1", "[::1]x", "user@evil", "a b", ":80"] {
            assert!(RequestHost::parse(bad).is_none(), "{bad:?}");
        }
    }

    #[test]
    fn origins_compare_by_scheme_host_and_port() {
        let o = Origin::parse("http://localhost:8080").unwrap();
        assert!(o.serves(&host("localhost:8080")));
        assert!(!o.serves(&host("localhost:8081")));
        assert!(!o.serves(&host("localhost")));
        let proxied = Origin::parse("https://Carina.Lab/").unwrap();
        assert!(proxied.serves(&host("carina.lab")));
        assert!(proxied.serves(&host("carina.lab:443")));
        for bad in [
            "null",
            "file:///etc",
            "http://a/path",
            "http://u@a",
            "http://a?q",
            "",
        ] {
            assert!(Origin::parse(bad).is_none(), "{bad:?}");
        }
    }

    #[test]
    fn only_carinas_own_pages_or_no_page_may_change_data() {
        let here = host("127.0.0.1:8080");
        let with = |name: &'static str, value: &'static str| {
            let mut h = HeaderMap::new();
            h.insert(name, HeaderValue::from_static(value));
            h
        };
        assert!(check_sender(&HeaderMap::new(), &here, &[]).is_ok());
        assert!(check_sender(&with("origin", "http://127.0.0.1:8080"), &here, &[]).is_ok());
        assert!(check_sender(&with("origin", "http://evil.example"), &here, &[]).is_err());
        assert!(check_sender(&with("origin", "http://127.0.0.1:3000"), &here, &[]).is_err());
        assert!(check_sender(&with("origin", "null"), &here, &[]).is_err());
        let proxy = ["https://carina.lab".to_owned()];
        assert!(check_sender(&with("origin", "https://carina.lab"), &here, &proxy).is_ok());
        assert!(check_sender(&with("sec-fetch-site", "cross-site"), &here, &[]).is_err());
        assert!(check_sender(&with("sec-fetch-site", "same-site"), &here, &[]).is_err());
        assert!(check_sender(&with("sec-fetch-site", "same-origin"), &here, &[]).is_ok());
        assert!(check_sender(&with("sec-fetch-site", "none"), &here, &[]).is_ok());
    }
}
