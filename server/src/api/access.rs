//! Who may call which route. Every route is declared with its [`Access`] in one table (`routes`), and the
//! router is built from that table, so no route exists without a check. The check runs after routing and
//! before the handler: it finds the project the request touches (from the path's id, the query's
//! `session_id` or the body's), and refuses anyone whose role there, or whose API token, does not allow it.
//!
//! Refusals: no credential is 401 `unauthenticated`; a role too low or none is 403 `forbidden`; a token
//! limited to other projects is 403 `token_out_of_scope`. A record that does not exist is 404 for everyone
//! logged in: there is nothing to protect.

use axum::body::Body;
use axum::extract::{FromRequestParts, RawPathParams, Request, State};
use axum::http::StatusCode;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use serde::Deserialize;

use super::identity::{Credential, Identity};
use super::problem::{ApiError, ApiResult, Code};
use super::AppState;
use crate::domain::{
    AssetId, JobId, ProjectId, ProjectRole, SessionId, SubjectId, UserId, UserName,
};
use crate::store::{InProject, Reach, StoreError};

/// Where a route finds the project it touches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Locate {
    /// The path's `{id}` names a project.
    Project,
    Subject,
    Session,
    Asset,
    Job,
    /// The query's `session_id`, when it is given; without it the route answers for every project the
    /// caller reaches (listings filter by [`Reach`]).
    SessionInQuery,
    /// The JSON body's `session_id`.
    SessionInBody,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Anyone, logged in or not: log-in, the probes, the API's description.
    Public,
    /// Anyone logged in. What such a route lists is limited to the projects the caller reaches.
    SignedIn,
    /// Anyone logged in whose credential is not limited to some projects: making a project, or a token.
    SignedInUnscoped,
    /// This role, or a higher one, in the project the request touches (an administrator passes any).
    Project(ProjectRole, Locate),
    /// An administrator.
    Admin,
}

/// The logged-in caller as handlers see them once the check has passed.
#[derive(Debug, Clone)]
pub struct Caller {
    pub id: UserId,
    pub name: UserName,
    /// The projects this request may show: the one it is about, or for a listing every project the caller
    /// reaches.
    pub reach: Reach,
}

/// The projects a token is limited to, if it is.
fn token_limit(identity: &Identity) -> Option<&[ProjectId]> {
    match &identity.credential {
        Credential::Token(token) => token.projects.as_deref(),
        Credential::Session { .. } => None,
    }
}

fn unauthenticated() -> ApiError {
    ApiError::new(
        StatusCode::UNAUTHORIZED,
        Code::Unauthenticated,
        "log in (POST /api/v1/login) or send an API token (Authorization: Bearer carina_…)",
    )
}

fn forbidden(detail: String) -> ApiError {
    ApiError::new(StatusCode::FORBIDDEN, Code::Forbidden, detail)
}

async fn reach_of(state: &AppState, identity: &Identity) -> ApiResult<Reach> {
    let limit = token_limit(identity);
    if identity.user.is_admin {
        return Ok(limit.map_or(Reach::All, |ids| Reach::Only(ids.to_vec())));
    }
    let mut ids: Vec<ProjectId> = state
        .memberships
        .projects_of(identity.user.id)
        .await?
        .into_iter()
        .map(|(project, _)| project)
        .collect();
    if let Some(limit) = limit {
        ids.retain(|p| limit.contains(p));
    }
    Ok(Reach::Only(ids))
}

/// Refuses unless the caller holds `needed` in `project` (an administrator holds every role).
async fn require_role(
    state: &AppState,
    identity: &Identity,
    project: ProjectId,
    needed: ProjectRole,
) -> ApiResult<()> {
    if token_limit(identity).is_some_and(|ids| !ids.contains(&project)) {
        return Err(ApiError::new(
            StatusCode::FORBIDDEN,
            Code::TokenOutOfScope,
            format!("this API token is limited to other projects than {project}"),
        ));
    }
    if identity.user.is_admin {
        return Ok(());
    }
    match state.memberships.role_in(identity.user.id, project).await? {
        Some(role) if role.includes(needed) => Ok(()),
        Some(role) => Err(forbidden(format!(
            "this needs the role {needed} in project {project}; {} is {role} there",
            identity.user.name
        ))),
        None => Err(forbidden(format!(
            "{} has no role in project {project}; its owner can add them",
            identity.user.name
        ))),
    }
}

fn path_id(params: &RawPathParams) -> ApiResult<&str> {
    params
        .iter()
        .find(|(key, _)| *key == "id")
        .map(|(_, value)| value)
        .ok_or_else(|| ApiError::internal("a route located by its path has no {id}"))
}

/// The record a path id names, parsed as the route's handler parses it.
fn record_in_path(locate: Locate, raw: &str) -> ApiResult<InProject> {
    Ok(match locate {
        Locate::Project => InProject::Project(ProjectId::parse(raw)?),
        Locate::Subject => InProject::Subject(SubjectId::parse(raw)?),
        Locate::Session => InProject::Session(SessionId::parse(raw)?),
        Locate::Asset => InProject::Asset(AssetId::parse(raw)?),
        Locate::Job => InProject::Job(JobId::parse(raw)?),
        Locate::SessionInQuery | Locate::SessionInBody => {
            return Err(ApiError::internal("not a path locator"))
        }
    })
}

async fn project_of(state: &AppState, record: InProject) -> ApiResult<ProjectId> {
    let (entity, id) = match record {
        InProject::Project(id) => ("project", id.to_string()),
        InProject::Subject(id) => ("subject", id.to_string()),
        InProject::Session(id) => ("session", id.to_string()),
        InProject::Asset(id) => ("asset", id.to_string()),
        InProject::Job(id) => ("job", id.to_string()),
    };
    state
        .meta
        .project_of(record)
        .await?
        .ok_or_else(|| ApiError::from(StoreError::NotFound { entity, id }))
}

#[derive(Deserialize)]
struct SessionField {
    session_id: Option<String>,
}

fn session_in_query(query: Option<&str>) -> ApiResult<Option<SessionId>> {
    // Other parameters are the handler's to read; an unreadable query is refused by it just the same.
    let Ok(SessionField { session_id }) = serde_urlencoded::from_str(query.unwrap_or("")) else {
        return Ok(None);
    };
    Ok(session_id.as_deref().map(SessionId::parse).transpose()?)
}

/// Reads the body to find its `session_id`, and puts the bytes back for the handler.
async fn session_in_body(request: Request) -> ApiResult<(Request, Option<SessionId>)> {
    let (parts, body) = request.into_parts();
    let bytes = axum::body::to_bytes(body, super::JSON_BODY_LIMIT)
        .await
        .map_err(|_| {
            ApiError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                Code::PayloadTooLarge,
                format!("a JSON body is at most {} bytes", super::JSON_BODY_LIMIT),
            )
        })?;
    // A body without a readable `session_id` names no project, and its handler refuses it for that; nothing
    // is done for it.
    let session = serde_json::from_slice::<SessionField>(&bytes)
        .ok()
        .and_then(|f| f.session_id)
        .map(|raw| SessionId::parse(&raw))
        .transpose()?;
    Ok((Request::from_parts(parts, Body::from(bytes)), session))
}

/// The check: the route's `access` against the caller the credentials layer attached.
pub async fn enforce(
    State((state, access)): State<(AppState, Access)>,
    request: Request,
    next: Next,
) -> Response {
    match admit(&state, access, request).await {
        Ok(request) => next.run(request).await,
        Err(e) => e.into_response(),
    }
}

async fn admit(state: &AppState, access: Access, request: Request) -> ApiResult<Request> {
    if access == Access::Public {
        return Ok(request);
    }
    let identity = request
        .extensions()
        .get::<Identity>()
        .cloned()
        .ok_or_else(unauthenticated)?;
    let (mut request, project) = match access {
        Access::Admin if !identity.user.is_admin => {
            return Err(forbidden(format!(
                "only an administrator may do this; {} is not one",
                identity.user.name
            )))
        }
        Access::SignedInUnscoped if token_limit(&identity).is_some() => {
            return Err(ApiError::new(
                StatusCode::FORBIDDEN,
                Code::TokenOutOfScope,
                "an API token limited to some projects cannot do this; log in or use an unlimited token",
            ))
        }
        Access::Public | Access::Admin | Access::SignedIn | Access::SignedInUnscoped => {
            (request, None)
        }
        Access::Project(role, Locate::SessionInQuery) => {
            let session = session_in_query(request.uri().query())?;
            (request, session.map(|s| (role, InProject::Session(s))))
        }
        Access::Project(role, Locate::SessionInBody) => {
            let (request, session) = session_in_body(request).await?;
            (request, session.map(|s| (role, InProject::Session(s))))
        }
        Access::Project(role, locate) => {
            let (mut parts, body) = request.into_parts();
            let params = RawPathParams::from_request_parts(&mut parts, &())
                .await
                .map_err(|_| ApiError::internal("the route's path parameters are unreadable"))?;
            let record = record_in_path(locate, path_id(&params)?)?;
            (Request::from_parts(parts, body), Some((role, record)))
        }
    };
    // A request about one project shows that project only; one about none (listings) every project the
    // caller reaches.
    let reach = match project {
        Some((role, record)) => {
            let project = project_of(state, record).await?;
            require_role(state, &identity, project, role).await?;
            Reach::Only(vec![project])
        }
        None => reach_of(state, &identity).await?,
    };
    let caller = Caller {
        id: identity.user.id,
        name: identity.user.name.clone(),
        reach,
    };
    request.extensions_mut().insert(caller);
    Ok(request)
}

impl<S: Send + Sync> FromRequestParts<S> for Caller {
    type Rejection = ApiError;
    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        _: &S,
    ) -> Result<Self, ApiError> {
        // Only routes that are not public have a caller; a handler of a public route asking for one is a bug
        // in the table, and refusing is the safe answer to it.
        parts
            .extensions
            .get::<Caller>()
            .cloned()
            .ok_or_else(unauthenticated)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_query_names_the_session_or_nothing() {
        let id = SessionId::generate();
        let query = format!("limit=5&session_id={id}&state=queued");
        assert_eq!(session_in_query(Some(&query)).unwrap(), Some(id));
        assert_eq!(session_in_query(Some("limit=5")).unwrap(), None);
        assert_eq!(session_in_query(None).unwrap(), None);
        assert_eq!(
            session_in_query(Some("session_id=nope"))
                .unwrap_err()
                .field
                .as_deref(),
            Some("session_id")
        );
    }
}
