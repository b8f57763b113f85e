//! axum's extractors with their rejections turned into problem documents, and the request conventions the
//! API shares: pagination and the acting user.

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::problem::ApiError;
use crate::domain::UserName;
use crate::store::Page;

#[derive(axum::extract::FromRequest)]
#[from_request(via(axum::Json), rejection(ApiError))]
pub struct ApiJson<T>(pub T);

#[derive(axum::extract::FromRequestParts)]
#[from_request(via(axum::extract::Query), rejection(ApiError))]
pub struct ApiQuery<T>(pub T);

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

/// Who is acting, from `X-Carina-User`; `anonymous` when absent.
pub struct Actor(pub UserName);

impl<S: Send + Sync> FromRequestParts<S> for Actor {
    type Rejection = ApiError;
    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, ApiError> {
        match parts.headers.get("x-carina-user") {
            None => Ok(Self(UserName::anonymous())),
            Some(value) => {
                let text = value.to_str().map_err(|_| {
                    ApiError::from(crate::domain::Invalid::new(
                        "x-carina-user",
                        "must be visible ASCII",
                    ))
                })?;
                Ok(Self(UserName::parse(text).map_err(|mut e| {
                    e.field = "x-carina-user";
                    ApiError::from(e)
                })?))
            }
        }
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
