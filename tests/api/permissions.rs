//! Every role against every route. The routes come from carina's own table (`carina::api::routes::table`),
//! which the router is built from, so no route exists outside it; who may call each is this suite's own
//! [`POLICY`], so a route added without a line there, or with a weaker check than it says, fails. Each probe is harmless: a stale `If-Match`, a body that fails validation, a job that has
//! finished. What a caller may do is then read from the answer: let through (anything but 401 and 403, and
//! never "no such route"), or refused with the code the route's access names.

use std::collections::HashMap;
use std::time::Duration;

use crate::common::{assert_problem, read_as, spawn_app, Backend, TestApp};
use carina::api::bodies::{Asset, Project, Session, Subject, User};
use carina::api::routes::{table, Route};
use carina::api::{Access, Locate};
use carina::domain::ProjectRole;
use reqwest::Method;
use serde_json::{json, Value};

crate::on_both_backends! { every_role_meets_every_route, listings_show_only_the_callers_projects, members_are_managed_by_owners }

/// The records the probes touch: all in project `p`, but `other`.
struct Fixture {
    project: String,
    subject: String,
    session: String,
    asset: String,
    job: String,
    outsider_id: String,
    other_project: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Who {
    Anonymous,
    Outsider,
    Member(ProjectRole),
    Admin,
    /// The owner's token made without `--write`.
    OwnersReadOnlyToken,
    /// The owner's write token limited to another project.
    OwnersTokenForOtherProject,
}

const EVERYONE: [Who; 9] = [
    Who::Anonymous,
    Who::Outsider,
    Who::Member(ProjectRole::Viewer),
    Who::Member(ProjectRole::Reviewer),
    Who::Member(ProjectRole::Curator),
    Who::Member(ProjectRole::Owner),
    Who::Admin,
    Who::OwnersReadOnlyToken,
    Who::OwnersTokenForOtherProject,
];

#[derive(Debug, PartialEq, Eq)]
enum Outcome {
    Through,
    Refused(u16, &'static str),
}

fn changes_state(method: &Method) -> bool {
    !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS)
}

/// Who may call each route: this suite's own statement of carina's policy, written apart from the server's
/// table so that a route whose check is weaker than this, or a route this does not list, fails.
const POLICY: &[(&str, &str, &str)] = &[
    ("GET", "/healthz", "public"),
    ("GET", "/readyz", "public"),
    ("GET", "/metrics", "signed-in"),
    ("GET", "/api/v1/openapi.json", "public"),
    ("GET", "/rerun/{version}/{file}", "public"),
    ("POST", "/api/v1/login", "public"),
    ("POST", "/api/v1/logout", "public"),
    ("GET", "/api/v1/me", "signed-in"),
    ("GET", "/api/v1/me/tokens", "signed-in"),
    ("POST", "/api/v1/me/tokens", "unscoped"),
    ("DELETE", "/api/v1/me/tokens/{id}", "signed-in"),
    ("GET", "/api/v1/users", "signed-in"),
    ("POST", "/api/v1/users", "admin"),
    ("PATCH", "/api/v1/users/{id}", "admin"),
    ("GET", "/api/v1/audit", "admin"),
    ("GET", "/api/v1/projects", "signed-in"),
    ("POST", "/api/v1/projects", "unscoped"),
    ("GET", "/api/v1/projects/{id}", "viewer"),
    ("PATCH", "/api/v1/projects/{id}", "owner"),
    ("DELETE", "/api/v1/projects/{id}", "owner"),
    ("GET", "/api/v1/projects/{id}/audit", "viewer"),
    ("GET", "/api/v1/projects/{id}/members", "viewer"),
    ("PUT", "/api/v1/projects/{id}/members/{user_id}", "owner"),
    ("DELETE", "/api/v1/projects/{id}/members/{user_id}", "owner"),
    ("GET", "/api/v1/projects/{id}/versions", "viewer"),
    ("POST", "/api/v1/projects/{id}/versions", "curator"),
    (
        "GET",
        "/api/v1/projects/{id}/versions/{version_id}",
        "viewer",
    ),
    (
        "GET",
        "/api/v1/projects/{id}/versions/{version_id}/bundle",
        "curator",
    ),
    ("POST", "/api/v1/bundles", "unscoped"),
    ("GET", "/api/v1/projects/{id}/subjects", "viewer"),
    ("POST", "/api/v1/projects/{id}/subjects", "curator"),
    ("PUT", "/api/v1/projects/{id}/tags/{tag}", "curator"),
    ("DELETE", "/api/v1/projects/{id}/tags/{tag}", "curator"),
    ("PUT", "/api/v1/subjects/{id}/tags/{tag}", "curator"),
    ("DELETE", "/api/v1/subjects/{id}/tags/{tag}", "curator"),
    ("PUT", "/api/v1/sessions/{id}/tags/{tag}", "curator"),
    ("DELETE", "/api/v1/sessions/{id}/tags/{tag}", "curator"),
    ("PUT", "/api/v1/assets/{id}/tags/{tag}", "curator"),
    ("DELETE", "/api/v1/assets/{id}/tags/{tag}", "curator"),
    ("GET", "/api/v1/search", "signed-in"),
    ("GET", "/api/v1/subjects/{id}", "viewer"),
    ("PATCH", "/api/v1/subjects/{id}", "curator"),
    ("DELETE", "/api/v1/subjects/{id}", "curator"),
    ("GET", "/api/v1/subjects/{id}/sessions", "viewer"),
    ("POST", "/api/v1/subjects/{id}/sessions", "curator"),
    ("GET", "/api/v1/sessions/{id}", "viewer"),
    ("PATCH", "/api/v1/sessions/{id}", "curator"),
    ("DELETE", "/api/v1/sessions/{id}", "curator"),
    ("GET", "/api/v1/sessions/{id}/assets", "viewer"),
    ("POST", "/api/v1/sessions/{id}/assets", "curator"),
    ("OPTIONS", "/api/v1/sessions/{id}/uploads", "public"),
    ("POST", "/api/v1/sessions/{id}/uploads", "curator"),
    (
        "HEAD",
        "/api/v1/sessions/{id}/uploads/{upload_id}",
        "curator",
    ),
    (
        "GET",
        "/api/v1/sessions/{id}/uploads/{upload_id}",
        "curator",
    ),
    (
        "PATCH",
        "/api/v1/sessions/{id}/uploads/{upload_id}",
        "curator",
    ),
    (
        "DELETE",
        "/api/v1/sessions/{id}/uploads/{upload_id}",
        "curator",
    ),
    ("GET", "/api/v1/assets/{id}", "viewer"),
    ("PATCH", "/api/v1/assets/{id}", "curator"),
    ("DELETE", "/api/v1/assets/{id}", "curator"),
    ("GET", "/api/v1/assets/{id}/audit", "viewer"),
    ("GET", "/api/v1/assets/{id}/content", "viewer"),
    ("GET", "/api/v1/assets/{id}/slice.png", "viewer"),
    ("GET", "/api/v1/assets/{id}/samples", "viewer"),
    ("GET", "/api/v1/assets/{id}/frames/{n}", "viewer"),
    ("GET", "/api/v1/job-kinds", "signed-in"),
    ("GET", "/api/v1/jobs", "viewer"),
    ("POST", "/api/v1/jobs", "curator"),
    ("GET", "/api/v1/jobs/{id}", "viewer"),
    ("POST", "/api/v1/jobs/{id}/cancel", "curator"),
    ("GET", "/api/v1/jobs/{id}/log", "viewer"),
    ("GET", "/api/v1/jobs/{id}/poses", "viewer"),
    ("GET", "/api/v1/jobs/{id}/render.png", "viewer"),
    ("GET", "/api/v1/jobs/{id}/events", "viewer"),
    ("GET", "/api/v1/jobs/{id}/labels", "viewer"),
    (
        "PUT",
        "/api/v1/jobs/{id}/labels/{frame}/{field}",
        "reviewer",
    ),
    (
        "GET",
        "/api/v1/jobs/{id}/labels/{frame}/{field}/history",
        "viewer",
    ),
    ("GET", "/api/v1/jobs/{id}/agreement", "viewer"),
    ("GET", "/api/v1/jobs/{id}/review-queue", "viewer"),
    ("GET", "/api/v1/jobs/{id}/labels.csv", "viewer"),
    ("POST", "/api/v1/jobs/{id}/re-track", "curator"),
    ("GET", "/api/v1/jobs/{id}/labels.seq.mha", "viewer"),
    ("GET", "/api/v1/jobs/{id}/recording.rrd", "viewer"),
    ("GET", "/api/v1/events/jobs", "viewer"),
];

fn policy(route: &Route) -> &'static str {
    POLICY
        .iter()
        .find(|(method, path, _)| *method == route.method.as_str() && *path == route.path)
        .map(|(_, _, who)| *who)
        .unwrap_or_else(|| {
            panic!(
                "{} {} is routed but this suite's POLICY does not say who may call it",
                route.method, route.path
            )
        })
}

/// What `route` must do for `who`, by [`POLICY`].
fn expected(route: &Route, who: Who) -> Outcome {
    use Outcome::{Refused, Through};
    let needed = match policy(route) {
        "public" => return Through,
        "signed-in" => Access::SignedIn,
        "unscoped" => Access::SignedInUnscoped,
        "admin" => Access::Admin,
        role => Access::Project(ProjectRole::parse(role).unwrap(), Locate::Project),
    };
    match who {
        Who::Anonymous => return Refused(401, "unauthenticated"),
        Who::OwnersReadOnlyToken if changes_state(&route.method) => {
            return Refused(403, "read_only_token")
        }
        _ => {}
    }
    let role = match who {
        Who::Member(role) => Some(role),
        Who::OwnersReadOnlyToken | Who::OwnersTokenForOtherProject => Some(ProjectRole::Owner),
        _ => None,
    };
    let limited = who == Who::OwnersTokenForOtherProject;
    match needed {
        Access::Public => Through,
        Access::SignedIn => Through,
        Access::SignedInUnscoped if limited => Refused(403, "token_out_of_scope"),
        Access::SignedInUnscoped => Through,
        Access::Admin if who == Who::Admin => Through,
        Access::Admin => Refused(403, "forbidden"),
        Access::Project(_, _) if limited => Refused(403, "token_out_of_scope"),
        Access::Project(_, _) if who == Who::Admin => Through,
        Access::Project(needed, _) => match role {
            Some(role) if role.includes(needed) => Through,
            _ => Refused(403, "forbidden"),
        },
    }
}

/// A request for `route` that changes nothing whoever sends it.
fn probe(
    app: &TestApp,
    client: &reqwest::Client,
    route: &Route,
    f: &Fixture,
) -> reqwest::RequestBuilder {
    let stale = ("if-match", "\"v999\"");
    let under = |prefix: &str| route.path.starts_with(prefix);
    let id = if under("/api/v1/projects/") {
        f.project.as_str()
    } else if under("/api/v1/subjects/") {
        f.subject.as_str()
    } else if under("/api/v1/sessions/") {
        f.session.as_str()
    } else if under("/api/v1/assets/") {
        f.asset.as_str()
    } else if under("/api/v1/jobs/") {
        f.job.as_str()
    } else if under("/api/v1/users/") {
        f.outsider_id.as_str()
    } else {
        // A token id no one has: revoking it changes nothing.
        "01a29d8e-0000-7000-8000-000000000000"
    };
    let path = route
        .path
        .replace("{id}", id)
        .replace("{user_id}", &f.outsider_id)
        .replace("{n}", "0")
        .replace("{frame}", "0")
        .replace("{field}", "top")
        .replace("{version_id}", "01a29d8e-0000-7000-8000-000000000000")
        .replace("{upload_id}", "01a29d8e-0000-7000-8000-000000000000")
        // No such tag: a tag may not begin with '-', so putting or taking it off changes nothing.
        .replace("{tag}", "-not-a-tag")
        .replace("{version}", "0.36.3")
        .replace("{file}", "re_viewer.js");
    let request = client.request(route.method.clone(), app.url(&path));
    let with_session = |r: reqwest::RequestBuilder| r.query(&[("session_id", &f.session)]);
    match (route.method.as_str(), route.path) {
        ("GET", "/api/v1/jobs" | "/api/v1/events/jobs") => with_session(request),
        ("GET" | "HEAD" | "OPTIONS", _) => request,
        ("PATCH", _) if route.path.starts_with("/api/v1/users/") => {
            request.json(&json!({ "password": "short" }))
        }
        ("PATCH", _) => request.header(stale.0, stale.1).json(&json!({})),
        ("DELETE", "/api/v1/me/tokens/{id}" | "/api/v1/projects/{id}/members/{user_id}") => request,
        ("DELETE", _) => request.header(stale.0, stale.1),
        ("PUT", "/api/v1/projects/{id}/members/{user_id}") => {
            request.json(&json!({ "role": "emperor" }))
        }
        ("PUT", path) if path.ends_with("/tags/{tag}") => request,
        ("PUT", "/api/v1/jobs/{id}/labels/{frame}/{field}") => {
            request.json(&json!({ "mode": "f", "verdict": "maybe" }))
        }
        ("POST", "/api/v1/sessions/{id}/assets") => request
            .query(&[("kind", "not-a-kind"), ("file_name", "x.bin")])
            .header("content-type", "application/octet-stream")
            .body("x"),
        ("POST", "/api/v1/jobs") => {
            request.json(&json!({ "session_id": f.session, "kind": "not-a-kind" }))
        }
        // Cancelling a finished job leaves it as it is; logging out ends only a cookie's session.
        ("POST", "/api/v1/jobs/{id}/cancel" | "/api/v1/logout") => request,
        ("POST", "/api/v1/me/tokens") => request.json(&json!({ "name": "" })),
        ("POST", _) => request.json(&json!({})),
        _ => panic!(
            "no probe for {} {}: add one here, harmless for every caller",
            route.method, route.path
        ),
    }
}

async fn fixture(app: &TestApp) -> Fixture {
    let project: Project = app
        .post_as("/api/v1/projects", json!({ "name": "Guarded" }), 201)
        .await;
    let other: Project = app
        .post_as("/api/v1/projects", json!({ "name": "Elsewhere" }), 201)
        .await;
    let subject: Subject = app
        .post_as(
            &format!("/api/v1/projects/{}/subjects", project.id),
            json!({ "label": "S-1" }),
            201,
        )
        .await;
    let session: Session = app
        .post_as(
            &format!("/api/v1/subjects/{}/sessions", subject.id),
            json!({ "label": "bronchoscopy" }),
            201,
        )
        .await;
    let session_id = session.id.to_string();
    let asset: Asset = app
        .upload_ok(&session_id, "notes.txt", b"kept".to_vec())
        .await;
    let job: Value = app
        .post_as(
            "/api/v1/jobs",
            json!({ "session_id": session_id, "kind": "verify-assets", "inputs": [asset.id] }),
            202,
        )
        .await;
    let job = job["id"].as_str().unwrap().to_owned();
    app.wait_job(&job, Duration::from_secs(30), |j| j["state"] == "succeeded")
        .await;
    // The outsider exists before the probes so that user routes have someone to name.
    let _ = app.client_as("outsider", false, None).await;
    let users: Vec<User> = app.get_as("/api/v1/users").await;
    let outsider_id = users
        .iter()
        .find(|u| u.name.as_str() == "outsider")
        .unwrap()
        .id
        .to_string();
    Fixture {
        project: project.id.to_string(),
        subject: subject.id.to_string(),
        session: session_id,
        asset: asset.id.to_string(),
        job,
        outsider_id,
        other_project: other.id.to_string(),
    }
}

/// Gives `name` the role in the project, as its owner would.
async fn grant(app: &TestApp, project: &str, name: &str, role: &str) {
    let users: Vec<User> = app.get_as("/api/v1/users").await;
    let user = users.iter().find(|u| u.name.as_str() == name).unwrap();
    let response = app
        .client
        .put(app.url(&format!("/api/v1/projects/{project}/members/{}", user.id)))
        .json(&json!({ "role": role }))
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), 200, "{}", response.text().await.unwrap());
}

async fn every_role_meets_every_route(backend: Backend) {
    let app = spawn_app(backend).await;
    let f = fixture(&app).await;
    let mut clients: HashMap<String, reqwest::Client> = HashMap::new();
    clients.insert(format!("{:?}", Who::Anonymous), reqwest::Client::new());
    clients.insert(format!("{:?}", Who::Admin), app.client.clone());
    clients.insert(
        format!("{:?}", Who::Outsider),
        app.client_as("outsider", true, None).await,
    );
    for role in ProjectRole::ALL {
        let name = format!("a-{role}");
        let client = app.client_as(&name, true, None).await;
        grant(&app, &f.project, &name, role.as_str()).await;
        clients.insert(format!("{:?}", Who::Member(role)), client);
    }
    clients.insert(
        format!("{:?}", Who::OwnersReadOnlyToken),
        app.client_as("a-owner", false, None).await,
    );
    let other = carina::domain::ProjectId::parse(&f.other_project).unwrap();
    clients.insert(
        format!("{:?}", Who::OwnersTokenForOtherProject),
        app.client_as("a-owner", true, Some(vec![other])).await,
    );

    let assets_before = app.assets(&f.session, "").await.len();
    let routes = table();
    assert_eq!(
        routes.len(),
        POLICY.len(),
        "POLICY lists a route carina does not have"
    );
    let mut wrong = Vec::new();
    for route in &routes {
        for who in EVERYONE {
            let client = &clients[&format!("{who:?}")];
            let response = probe(&app, client, route, &f).send().await.unwrap();
            let status = response.status().as_u16();
            let is_problem = response
                .headers()
                .get("content-type")
                .is_some_and(|v| v.as_bytes().starts_with(b"application/problem+json"));
            // Event streams never end: their headers are the answer. A HEAD's answer has no body, so its
            // status alone is held to the policy.
            let code = if is_problem && route.method != Method::HEAD {
                response.json::<Value>().await.unwrap()["code"]
                    .as_str()
                    .unwrap_or("")
                    .to_owned()
            } else {
                String::new()
            };
            let got = match (status, code.as_str()) {
                (401 | 403, "") if route.method == Method::HEAD => match expected(route, who) {
                    Outcome::Refused(s, c) if s == status => Outcome::Refused(status, c),
                    _ => Outcome::Refused(status, "(no body)"),
                },
                (401 | 403, _) => Outcome::Refused(status, leak(code)),
                (_, "route_not_found" | "method_not_allowed") => {
                    panic!(
                        "{} {} is in the table but not routed",
                        route.method, route.path
                    )
                }
                _ => Outcome::Through,
            };
            let want = expected(route, who);
            if got != want {
                wrong.push(format!(
                    "{} {} as {who:?}: {got:?} where {want:?} (HTTP {status})",
                    route.method, route.path
                ));
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "{} wrong:\n{}",
        wrong.len(),
        wrong.join("\n")
    );

    // Nothing the probes did changed the project.
    let project: Project = app.get_as(&format!("/api/v1/projects/{}", f.project)).await;
    assert_eq!(project.version, 1);
    assert_eq!(app.assets(&f.session, "").await.len(), assets_before);
}

fn leak(code: String) -> &'static str {
    Box::leak(code.into_boxed_str())
}

async fn listings_show_only_the_callers_projects(backend: Backend) {
    let app = spawn_app(backend).await;
    let f = fixture(&app).await;
    let viewer = app.client_as("a-viewer", false, None).await;
    let outsider = app.client_as("outsider", false, None).await;
    grant(&app, &f.project, "a-viewer", "viewer").await;
    let names = |listing: Value| -> Vec<String> {
        listing["items"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["name"].as_str().unwrap().to_owned())
            .collect()
    };
    let get = |client: &reqwest::Client, path: &str| client.get(app.url(path)).send();
    let seen = read_as::<Value>(get(&viewer, "/api/v1/projects").await.unwrap(), 200).await;
    assert_eq!(names(seen), ["Guarded"]);
    let seen = read_as::<Value>(get(&outsider, "/api/v1/projects").await.unwrap(), 200).await;
    assert!(names(seen).is_empty());
    let everything =
        read_as::<Value>(get(&app.client, "/api/v1/projects").await.unwrap(), 200).await;
    assert_eq!(
        names(everything).len(),
        2,
        "an administrator sees every project"
    );

    // Jobs listed without a session are those of the caller's projects.
    let jobs = read_as::<Value>(get(&viewer, "/api/v1/jobs").await.unwrap(), 200).await;
    assert_eq!(jobs["items"].as_array().unwrap().len(), 1);
    let jobs = read_as::<Value>(get(&outsider, "/api/v1/jobs").await.unwrap(), 200).await;
    assert!(jobs["items"].as_array().unwrap().is_empty());
    let refused = outsider
        .get(app.url("/api/v1/jobs"))
        .query(&[("session_id", &f.session)])
        .send()
        .await
        .unwrap();
    assert_problem(refused, 403, "forbidden").await;

    // The stream of every job change shows the outsider nothing of the project; the viewer sees its jobs.
    let watch = |client: reqwest::Client| {
        let url = app.url("/api/v1/events/jobs");
        tokio::spawn(async move {
            let mut response = client.get(url).send().await.unwrap();
            let mut text = String::new();
            let deadline = tokio::time::Instant::now() + Duration::from_secs(4);
            while let Ok(Ok(Some(chunk))) =
                tokio::time::timeout_at(deadline, response.chunk()).await
            {
                text.push_str(&String::from_utf8_lossy(&chunk));
            }
            text
        })
    };
    let (seen_by_viewer, seen_by_outsider) = (watch(viewer.clone()), watch(outsider.clone()));
    tokio::time::sleep(Duration::from_millis(500)).await;
    let job: Value = app
        .post_as(
            "/api/v1/jobs",
            json!({ "session_id": f.session, "kind": "verify-assets", "inputs": [f.asset] }),
            202,
        )
        .await;
    let job = job["id"].as_str().unwrap();
    assert!(
        seen_by_viewer.await.unwrap().contains(job),
        "the viewer follows the project's jobs"
    );
    assert!(
        !seen_by_outsider.await.unwrap().contains(job),
        "the outsider sees none of them"
    );
}

async fn members_are_managed_by_owners(backend: Backend) {
    let app = spawn_app(backend).await;
    // Someone who is not an administrator makes a project, and so owns it.
    let founder = app.client_as("founder", true, None).await;
    let _ = app.client_as("helper", true, None).await;
    let made = founder
        .post(app.url("/api/v1/projects"))
        .json(&json!({ "name": "Founded" }))
        .send()
        .await
        .unwrap();
    let project: Project = read_as(made, 201).await;
    let members: Vec<Value> = read_as(
        founder
            .get(app.url(&format!("/api/v1/projects/{}/members", project.id)))
            .send()
            .await
            .unwrap(),
        200,
    )
    .await;
    assert_eq!(members.len(), 1);
    assert_eq!(
        (members[0]["user"].as_str(), members[0]["role"].as_str()),
        (Some("founder"), Some("owner"))
    );
    let founder_id = members[0]["user_id"].as_str().unwrap().to_owned();

    let users: Vec<User> = app.get_as("/api/v1/users").await;
    let helper = users
        .iter()
        .find(|u| u.name.as_str() == "helper")
        .unwrap()
        .id
        .to_string();
    let set = |client: &reqwest::Client, user: &str, role: &str| {
        client
            .put(app.url(&format!("/api/v1/projects/{}/members/{user}", project.id)))
            .json(&json!({ "role": role }))
            .send()
    };
    // The last owner cannot step down, nor be taken out.
    assert_problem(
        set(&founder, &founder_id, "viewer").await.unwrap(),
        409,
        "conflict",
    )
    .await;
    let out = founder
        .delete(app.url(&format!(
            "/api/v1/projects/{}/members/{founder_id}",
            project.id
        )))
        .send()
        .await
        .unwrap();
    assert_problem(out, 409, "conflict").await;
    let bad = assert_problem(
        set(&founder, &helper, "emperor").await.unwrap(),
        422,
        "invalid_field",
    )
    .await;
    assert_eq!(bad.field.as_deref(), Some("role"));
    let granted: Value = read_as(set(&founder, &helper, "curator").await.unwrap(), 200).await;
    assert_eq!(
        (granted["role"].as_str(), granted["granted_by"].as_str()),
        (Some("curator"), Some("founder"))
    );

    // The curator changes data but not who is in the project; made owner, they may.
    let helper_client = app.client_as("helper", true, None).await;
    let subject = helper_client
        .post(app.url(&format!("/api/v1/projects/{}/subjects", project.id)))
        .json(&json!({ "label": "S-9" }))
        .send()
        .await
        .unwrap();
    assert_eq!(subject.status(), 201);
    assert_problem(
        set(&helper_client, &helper, "owner").await.unwrap(),
        403,
        "forbidden",
    )
    .await;
    read_as::<Value>(set(&founder, &helper, "owner").await.unwrap(), 200).await;
    read_as::<Value>(
        set(&helper_client, &founder_id, "viewer").await.unwrap(),
        200,
    )
    .await;
    let renamed = founder
        .patch(app.url(&format!("/api/v1/projects/{}", project.id)))
        .json(&json!({ "name": "Taken" }))
        .send()
        .await
        .unwrap();
    assert_problem(renamed, 403, "forbidden").await;

    // Every change of membership is in the project's audit log, with who made it.
    let audit: Value = app
        .get_as(&format!("/api/v1/projects/{}/audit", project.id))
        .await;
    let memberships: Vec<(String, String)> = audit["items"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["entity"] == "membership")
        .map(|e| {
            (
                e["actor"].as_str().unwrap().to_owned(),
                e["after"]["role"].as_str().unwrap_or("").to_owned(),
            )
        })
        .collect();
    assert_eq!(
        memberships,
        [
            ("helper".to_owned(), "viewer".to_owned()),
            ("founder".to_owned(), "owner".to_owned()),
            ("founder".to_owned(), "curator".to_owned()),
        ]
    );
}
