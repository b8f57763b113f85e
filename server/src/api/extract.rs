//! axum's extractors with their rejections turned into problem documents, and the request conventions the
//! API shares: pagination and the acting user.

use axum::body::Bytes;
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::request::Parts;
use axum::http::{header, HeaderMap, StatusCode};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::problem::{ApiError, Code};
use crate::domain::UserName;
use crate::store::Page;

/// A JSON body whose errors name the field at fault (`metadata.format`, `items[2].label`), which axum's `Json`
/// only writes into its message.
pub struct ApiJson<T>(pub T);

impl<T: DeserializeOwned, S: Send + Sync> FromRequest<S> for ApiJson<T> {
    type Rejection = ApiError;
    async fn from_request(request: Request, state: &S) -> Result<Self, ApiError> {
        if !is_json(request.headers()) {
            return Err(ApiError::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                Code::UnsupportedMediaType,
                "the request body must be JSON, sent with Content-Type: application/json",
            )
            .with_field("content-type"));
        }
        let bytes = Bytes::from_request(request, state)
            .await
            .map_err(|e| ApiError::new(e.status(), Code::UnreadableBody, e.body_text()))?;
        json_body(&bytes).map(Self)
    }
}

fn is_json(headers: &HeaderMap) -> bool {
    let Some(value) = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
    else {
        return false;
    };
    let essence = value.split(';').next().unwrap_or("").trim();
    essence.eq_ignore_ascii_case("application/json")
        || essence
            .rsplit_once('+')
            .is_some_and(|(_, suffix)| suffix.eq_ignore_ascii_case("json"))
}

/// Decodes a JSON body; a syntax error is 400 `malformed_json`, a value of the wrong shape 422 `invalid_field`
/// naming its path.
pub fn json_body<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    let mut deserializer = serde_json::Deserializer::from_slice(bytes);
    let value = serde_path_to_error::deserialize(&mut deserializer).map_err(|e| {
        let path = e.path().to_string();
        json_error(&path, e.into_inner())
    })?;
    // Trailing bytes after the value: `{"a":1} x`.
    deserializer.end().map_err(|e| json_error(".", e))?;
    Ok(value)
}

fn json_error(path: &str, error: serde_json::Error) -> ApiError {
    let message = error.to_string();
    if error.is_data() {
        let field = field_at(path, &message);
        ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            Code::InvalidField,
            format!("{field}: {message}"),
        )
        .with_field(field)
    } else {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            Code::MalformedJson,
            format!("the body is not JSON: {message}"),
        )
    }
}

/// The field a deserialisation error is about: its path, or for a missing or unknown field (reported at the
/// object holding it) that field below the path.
fn field_at(path: &str, message: &str) -> String {
    let named = ["missing field `", "unknown field `"]
        .iter()
        .find_map(|lead| message.strip_prefix(lead))
        .and_then(|rest| rest.split('`').next());
    let parent = if path == "." { "" } else { path };
    match named {
        // An unknown field is already the last step of the path; a missing one is not.
        Some(name) if parent == name || parent.ends_with(&format!(".{name}")) => parent.to_owned(),
        Some(name) if parent.is_empty() => name.to_owned(),
        Some(name) => format!("{parent}.{name}"),
        None if parent.is_empty() => "body".to_owned(),
        None => parent.to_owned(),
    }
}

/// A query string whose errors name the parameter at fault, as 422 `invalid_field` like every other wrong value.
pub struct ApiQuery<T>(pub T);

impl<T: DeserializeOwned, S: Send + Sync> FromRequestParts<S> for ApiQuery<T> {
    type Rejection = ApiError;
    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, ApiError> {
        query_string(parts.uri.query().unwrap_or("")).map(Self)
    }
}

pub fn query_string<T: DeserializeOwned>(query: &str) -> Result<T, ApiError> {
    let deserializer =
        serde_urlencoded::Deserializer::new(form_urlencoded::parse(query.as_bytes()));
    serde_path_to_error::deserialize(deserializer).map_err(|e| {
        let path = e.path().to_string();
        let message = e.into_inner().to_string();
        match field_at(&path, &message) {
            field if field == "body" => ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                Code::InvalidQuery,
                format!("the query string cannot be read: {message}"),
            ),
            field => ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                Code::InvalidField,
                format!("query parameter {field}: {message}"),
            )
            .with_field(field),
        }
    })
}

#[derive(axum::extract::FromRequestParts)]
#[from_request(via(axum::extract::Path), rejection(ApiError))]
pub struct ApiPath<T>(pub T);

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ListQuery {
    /// Items per page, 1 to 500 (default 50).
    pub limit: Option<u32>,
    /// `next_cursor` of the previous page.
    pub cursor: Option<String>,
}

impl ListQuery {
    /// One more than asked, to learn whether another page follows.
    pub fn page(&self) -> Result<Page, ApiError> {
        let limit = self.limit.unwrap_or(50);
        if !(1..=Page::MAX_LIMIT).contains(&limit) {
            return Err(ApiError::from(crate::domain::Invalid::new(
                "limit",
                format!("must be between 1 and {}", Page::MAX_LIMIT),
            )));
        }
        // A cursor is the id of the last item of a page, and ids are compared as text: anything else would
        // quietly give an empty page.
        if let Some(cursor) = &self.cursor {
            let canonical = uuid::Uuid::try_parse(cursor)
                .ok()
                .filter(|id| id.hyphenated().to_string() == *cursor);
            if canonical.is_none() {
                return Err(ApiError::from(crate::domain::Invalid::new(
                    "cursor",
                    "is not a cursor carina gave (pass a page's next_cursor unchanged)",
                )));
            }
        }
        Ok(Page {
            limit: limit + 1,
            after: self.cursor.clone(),
        })
    }
}

/// One page of a list.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Listing<T> {
    pub items: Vec<T>,
    /// Pass as `cursor` to get the next page; absent on the last page.
    pub next_cursor: Option<String>,
}

impl<T> Listing<T> {
    /// The page of bodies made from the store's `items` (one more than the page holds, when there is more).
    pub fn from_page<R>(mut items: Vec<R>, page: &Page, id: impl Fn(&R) -> String) -> Self
    where
        T: From<R>,
    {
        let wanted = (page.limit - 1) as usize;
        let next_cursor = if items.len() > wanted {
            items.truncate(wanted);
            items.last().map(id)
        } else {
            None
        };
        Self {
            items: items.into_iter().map(T::from).collect(),
            next_cursor,
        }
    }
}

/// Who is acting: the logged-in person (session cookie or API token). Every route that changes anything
/// requires one, so `anonymous` is only what a public route would record.
pub struct Actor(pub UserName);

impl<S: Send + Sync> FromRequestParts<S> for Actor {
    type Rejection = ApiError;
    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, ApiError> {
        // `credentials::check` has identified the caller of every API route and attached them.
        Ok(Self(
            parts
                .extensions
                .get::<super::identity::Identity>()
                .map_or_else(UserName::anonymous, |identity| identity.user.name.clone()),
        ))
    }
}

/// `?cascade=true` on deletes of records that have children.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct DeleteQuery {
    /// Delete everything below the record too.
    #[serde(default)]
    pub cascade: bool,
}
