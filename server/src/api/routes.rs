//! Every route carina answers, with who may call it. The router is built from this table and nothing else,
//! so a route cannot exist without its [`Access`]; the role × route test walks the same table.

use axum::http::Method;
use axum::routing::{delete, get, head, options, patch, post, put, MethodRouter};

use super::access::{Access, Locate};
use super::state::AppState;
use super::{
    assets, audit, dataset_versions, em_samples, frame_labels, frames, jobs, label_export, login,
    members, openapi, operations, rater_agreement, re_track, registered_poses, rerun_viewer,
    resumable_uploads, review_queue, sessions, slices, subjects, tags, tokens, users,
};
use crate::domain::ProjectRole::{Curator, Owner, Reviewer, Viewer};

/// One route: its method, its full path (axum's `{name}` captures) and who may call it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Route {
    pub method: Method,
    pub path: &'static str,
    pub access: Access,
}

pub(super) struct Endpoint {
    pub route: Route,
    pub handler: MethodRouter<AppState>,
}

/// Where the versioned API is mounted.
pub const API_PREFIX: &str = "/api/v1";

fn at(
    method: Method,
    path: &'static str,
    access: Access,
    handler: MethodRouter<AppState>,
) -> Endpoint {
    Endpoint {
        route: Route {
            method,
            path,
            access,
        },
        handler,
    }
}

const fn in_project(role: crate::domain::ProjectRole, locate: Locate) -> Access {
    Access::Project(role, locate)
}

// One line per route reads as the table it is.
#[rustfmt::skip]
pub(super) fn endpoints() -> Vec<Endpoint> {
    use super::projects;
    use Access::{Admin, Public, SignedIn, SignedInUnscoped};
    use Locate::{Asset, Job, Project, Session, SessionInBody, SessionInQuery, Subject};
    vec![
        // Probes and the API's own description answer anyone.
        at(Method::GET, "/healthz", Public, get(operations::healthz)),
        // The Rerun viewer's own files are no one's data.
        at(Method::GET, "/rerun/{version}/{file}", Public, get(rerun_viewer::file)),
        at(Method::GET, "/readyz", Public, get(operations::readyz)),
        at(Method::GET, "/metrics", SignedIn, get(operations::metrics)),
        at(Method::GET, "/api/v1/openapi.json", Public, get(openapi::document)),
        // People.
        at(Method::POST, "/api/v1/login", Public, post(login::login)),
        at(Method::POST, "/api/v1/logout", Public, post(login::logout)),
        at(Method::GET, "/api/v1/me", SignedIn, get(login::me)),
        at(Method::GET, "/api/v1/me/tokens", SignedIn, get(tokens::list)),
        at(Method::POST, "/api/v1/me/tokens", SignedInUnscoped, post(tokens::create)),
        at(Method::DELETE, "/api/v1/me/tokens/{id}", SignedIn, delete(tokens::revoke)),
        at(Method::GET, "/api/v1/users", SignedIn, get(users::list)),
        at(Method::POST, "/api/v1/users", Admin, post(users::create)),
        at(Method::PATCH, "/api/v1/users/{id}", Admin, patch(users::update)),
        at(Method::GET, "/api/v1/audit", Admin, get(audit::everything)),
        // The lab: projects, their members, subjects and sessions.
        at(Method::GET, "/api/v1/projects", SignedIn, get(projects::list)),
        at(Method::POST, "/api/v1/projects", SignedInUnscoped, post(projects::create)),
        at(Method::GET, "/api/v1/projects/{id}", in_project(Viewer, Project), get(projects::get)),
        at(Method::PATCH, "/api/v1/projects/{id}", in_project(Owner, Project), patch(projects::update)),
        at(Method::DELETE, "/api/v1/projects/{id}", in_project(Owner, Project), delete(projects::delete)),
        at(Method::GET, "/api/v1/projects/{id}/audit", in_project(Viewer, Project), get(audit::project)),
        at(Method::GET, "/api/v1/projects/{id}/members", in_project(Viewer, Project), get(members::list)),
        at(Method::PUT, "/api/v1/projects/{id}/members/{user_id}", in_project(Owner, Project), put(members::set)),
        at(Method::DELETE, "/api/v1/projects/{id}/members/{user_id}", in_project(Owner, Project), delete(members::remove)),
        at(Method::GET, "/api/v1/projects/{id}/subjects", in_project(Viewer, Project), get(subjects::list)),
        at(Method::POST, "/api/v1/projects/{id}/subjects", in_project(Curator, Project), post(subjects::create)),
        // Data sets: immutable versions of a selection, their bundles, bundles imported as projects.
        at(Method::GET, "/api/v1/projects/{id}/versions", in_project(Viewer, Project), get(dataset_versions::list)),
        at(Method::POST, "/api/v1/projects/{id}/versions", in_project(Curator, Project), post(dataset_versions::create)),
        at(Method::GET, "/api/v1/projects/{id}/versions/{version_id}", in_project(Viewer, Project), get(dataset_versions::get)),
        at(Method::GET, "/api/v1/projects/{id}/versions/{version_id}/bundle", in_project(Curator, Project), get(dataset_versions::bundle)),
        at(Method::POST, "/api/v1/bundles", SignedInUnscoped, post(dataset_versions::import)),
        // Tags on records, and the search by text and tags.
        at(Method::PUT, "/api/v1/projects/{id}/tags/{tag}", in_project(Curator, Project), put(tags::tag_project)),
        at(Method::DELETE, "/api/v1/projects/{id}/tags/{tag}", in_project(Curator, Project), delete(tags::untag_project)),
        at(Method::PUT, "/api/v1/subjects/{id}/tags/{tag}", in_project(Curator, Subject), put(tags::tag_subject)),
        at(Method::DELETE, "/api/v1/subjects/{id}/tags/{tag}", in_project(Curator, Subject), delete(tags::untag_subject)),
        at(Method::PUT, "/api/v1/sessions/{id}/tags/{tag}", in_project(Curator, Session), put(tags::tag_session)),
        at(Method::DELETE, "/api/v1/sessions/{id}/tags/{tag}", in_project(Curator, Session), delete(tags::untag_session)),
        at(Method::PUT, "/api/v1/assets/{id}/tags/{tag}", in_project(Curator, Asset), put(tags::tag_asset)),
        at(Method::DELETE, "/api/v1/assets/{id}/tags/{tag}", in_project(Curator, Asset), delete(tags::untag_asset)),
        at(Method::GET, "/api/v1/search", SignedIn, get(tags::search)),
        at(Method::GET, "/api/v1/subjects/{id}", in_project(Viewer, Subject), get(subjects::get)),
        at(Method::PATCH, "/api/v1/subjects/{id}", in_project(Curator, Subject), patch(subjects::update)),
        at(Method::DELETE, "/api/v1/subjects/{id}", in_project(Curator, Subject), delete(subjects::delete)),
        at(Method::GET, "/api/v1/subjects/{id}/sessions", in_project(Viewer, Subject), get(sessions::list)),
        at(Method::POST, "/api/v1/subjects/{id}/sessions", in_project(Curator, Subject), post(sessions::create)),
        at(Method::GET, "/api/v1/sessions/{id}", in_project(Viewer, Session), get(sessions::get)),
        at(Method::PATCH, "/api/v1/sessions/{id}", in_project(Curator, Session), patch(sessions::update)),
        at(Method::DELETE, "/api/v1/sessions/{id}", in_project(Curator, Session), delete(sessions::delete)),
        // Assets.
        at(Method::GET, "/api/v1/sessions/{id}/assets", in_project(Viewer, Session), get(assets::list)),
        at(Method::POST, "/api/v1/sessions/{id}/assets", in_project(Curator, Session), post(assets::upload)),
        // Resumable uploads (tus 1.0).
        at(Method::OPTIONS, "/api/v1/sessions/{id}/uploads", Public, options(resumable_uploads::discover)),
        at(Method::POST, "/api/v1/sessions/{id}/uploads", in_project(Curator, Session), post(resumable_uploads::create)),
        at(Method::HEAD, "/api/v1/sessions/{id}/uploads/{upload_id}", in_project(Curator, Session), head(resumable_uploads::offset)),
        at(Method::GET, "/api/v1/sessions/{id}/uploads/{upload_id}", in_project(Curator, Session), get(resumable_uploads::get)),
        at(Method::PATCH, "/api/v1/sessions/{id}/uploads/{upload_id}", in_project(Curator, Session), patch(resumable_uploads::append)),
        at(Method::DELETE, "/api/v1/sessions/{id}/uploads/{upload_id}", in_project(Curator, Session), delete(resumable_uploads::terminate)),
        at(Method::GET, "/api/v1/assets/{id}", in_project(Viewer, Asset), get(assets::get)),
        at(Method::PATCH, "/api/v1/assets/{id}", in_project(Curator, Asset), patch(assets::update)),
        at(Method::DELETE, "/api/v1/assets/{id}", in_project(Curator, Asset), delete(assets::delete)),
        at(Method::GET, "/api/v1/assets/{id}/audit", in_project(Viewer, Asset), get(audit::asset)),
        at(Method::GET, "/api/v1/assets/{id}/content", in_project(Viewer, Asset), get(assets::content)),
        at(Method::GET, "/api/v1/assets/{id}/slice.png", in_project(Viewer, Asset), get(slices::slice_png)),
        at(Method::GET, "/api/v1/assets/{id}/samples", in_project(Viewer, Asset), get(em_samples::samples)),
        at(Method::GET, "/api/v1/assets/{id}/frames/{n}", in_project(Viewer, Asset), get(frames::frame)),
        // Jobs.
        at(Method::GET, "/api/v1/job-kinds", SignedIn, get(jobs::kinds)),
        at(Method::GET, "/api/v1/jobs", in_project(Viewer, SessionInQuery), get(jobs::list)),
        at(Method::POST, "/api/v1/jobs", in_project(Curator, SessionInBody), post(jobs::submit)),
        at(Method::GET, "/api/v1/jobs/{id}", in_project(Viewer, Job), get(jobs::get)),
        at(Method::POST, "/api/v1/jobs/{id}/cancel", in_project(Curator, Job), post(jobs::cancel)),
        at(Method::GET, "/api/v1/jobs/{id}/log", in_project(Viewer, Job), get(jobs::log)),
        at(Method::GET, "/api/v1/jobs/{id}/poses", in_project(Viewer, Job), get(registered_poses::poses)),
        at(Method::GET, "/api/v1/jobs/{id}/render.png", in_project(Viewer, Job), get(registered_poses::render)),
        at(Method::GET, "/api/v1/jobs/{id}/events", in_project(Viewer, Job), get(jobs::job_events)),
        // Review: labels of a tracked video's fields, and how far raters agree.
        at(Method::GET, "/api/v1/jobs/{id}/labels", in_project(Viewer, Job), get(frame_labels::list)),
        at(Method::PUT, "/api/v1/jobs/{id}/labels/{frame}/{field}", in_project(Reviewer, Job), put(frame_labels::put)),
        at(Method::GET, "/api/v1/jobs/{id}/labels/{frame}/{field}/history", in_project(Viewer, Job), get(frame_labels::history)),
        at(Method::GET, "/api/v1/jobs/{id}/recording.rrd", in_project(Viewer, Job), get(rerun_viewer::recording)),
        at(Method::GET, "/api/v1/jobs/{id}/labels.csv", in_project(Viewer, Job), get(label_export::csv)),
        at(Method::GET, "/api/v1/jobs/{id}/labels.seq.mha", in_project(Viewer, Job), get(label_export::plus_sequence)),
        at(Method::POST, "/api/v1/jobs/{id}/re-track", in_project(Curator, Job), post(re_track::re_track)),
        at(Method::GET, "/api/v1/jobs/{id}/review-queue", in_project(Viewer, Job), get(review_queue::queue)),
        at(Method::GET, "/api/v1/jobs/{id}/agreement", in_project(Viewer, Job), get(rater_agreement::agreement_of)),
        at(Method::GET, "/api/v1/events/jobs", in_project(Viewer, SessionInQuery), get(jobs::all_job_events)),
    ]
}

/// The table, without the handlers: what the docs and the role × route test read.
pub fn table() -> Vec<Route> {
    endpoints().into_iter().map(|e| e.route).collect()
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    use utoipa::OpenApi;

    use super::*;

    #[test]
    fn every_route_is_listed_once() {
        let routes = table();
        let unique: BTreeSet<_> = routes.iter().map(|r| (r.method.as_str(), r.path)).collect();
        assert_eq!(unique.len(), routes.len(), "a route is listed twice");
    }

    /// The API's description and the table list the same routes: a handler documented but left out of the
    /// table (so unreachable) or routed but undocumented fails here.
    #[test]
    fn the_table_is_the_documented_api() {
        let documented: BTreeSet<(String, String)> = super::super::ApiDoc::openapi()
            .paths
            .paths
            .iter()
            .flat_map(|(path, item)| {
                let methods = [
                    ("GET", item.get.is_some()),
                    ("POST", item.post.is_some()),
                    ("PUT", item.put.is_some()),
                    ("PATCH", item.patch.is_some()),
                    ("DELETE", item.delete.is_some()),
                    ("HEAD", item.head.is_some()),
                    ("OPTIONS", item.options.is_some()),
                ];
                methods
                    .into_iter()
                    .filter(|(_, present)| *present)
                    .map(|(method, _)| (method.to_owned(), path.clone()))
                    .collect::<Vec<_>>()
            })
            .collect();
        let routed: BTreeSet<(String, String)> = table()
            .iter()
            .filter(|r| r.path.starts_with(API_PREFIX) && r.path != "/api/v1/openapi.json")
            .map(|r| (r.method.as_str().to_owned(), r.path.to_owned()))
            .collect();
        assert_eq!(
            documented.difference(&routed).collect::<Vec<_>>(),
            Vec::<&(String, String)>::new(),
            "documented but not routed"
        );
        assert_eq!(
            routed.difference(&documented).collect::<Vec<_>>(),
            Vec::<&(String, String)>::new(),
            "routed but not documented"
        );
    }
}
