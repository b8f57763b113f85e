//! Tags and search over HTTP: tags put on projects, subjects, sessions and assets (once, however often asked),
//! refused when malformed or on no record, found again by text, tags, kind and project, taken off, recorded in the
//! audit log, and searched only within the caller's projects.

use carina::api::bodies::{Asset, Project, Session, Subject};
use carina::domain::ProjectRole;
use serde_json::{json, Value};

use crate::common::{assert_invalid, assert_problem, read_as, spawn_app, Backend, TestApp};

crate::on_both_backends! { records_are_tagged_and_found }

async fn put(app: &TestApp, client: &reqwest::Client, path: &str) -> reqwest::Response {
    client.put(app.url(path)).send().await.unwrap()
}

async fn search(client: &reqwest::Client, app: &TestApp, query: &str) -> Vec<Value> {
    read_as(
        client
            .get(app.url(&format!("/api/v1/search?{query}")))
            .send()
            .await
            .unwrap(),
        200,
    )
    .await
}

fn ids(hits: &[Value]) -> Vec<String> {
    hits.iter()
        .map(|h| {
            format!(
                "{}:{}",
                h["entity"].as_str().unwrap(),
                h["title"].as_str().unwrap()
            )
        })
        .collect()
}

async fn records_are_tagged_and_found(backend: Backend) {
    let app = spawn_app(backend).await;
    let project: Project = app
        .post_as(
            "/api/v1/projects",
            json!({ "name": "Airways of Leeds" }),
            201,
        )
        .await;
    let subject: Subject = app
        .post_as(
            &format!("/api/v1/projects/{}/subjects", project.id),
            json!({ "label": "CARINA-0100" }),
            201,
        )
        .await;
    let session: Session = app
        .post_as(
            &format!("/api/v1/subjects/{}/sessions", subject.id),
            json!({ "label": "first scope" }),
            201,
        )
        .await;
    let session_id = session.id.to_string();
    let notes: Asset = app
        .upload_ok(&session_id, "scope_notes.txt", b"fine".to_vec())
        .await;
    let other: Asset = app
        .upload_ok(&session_id, "raw_100%.bin", b"x".to_vec())
        .await;
    let c = &app.client;
    for path in [
        format!("/api/v1/projects/{}/tags/phantom", project.id),
        format!("/api/v1/sessions/{session_id}/tags/Site:Leeds"),
        format!("/api/v1/assets/{}/tags/qa.passed", notes.id),
        format!("/api/v1/assets/{}/tags/qa.passed", notes.id),
        format!("/api/v1/subjects/{}/tags/cohort-a", subject.id),
    ] {
        assert_eq!(put(&app, c, &path).await.status(), 204, "{path}");
    }
    assert_invalid(
        put(
            &app,
            c,
            &format!("/api/v1/assets/{}/tags/no%20spaces", notes.id),
        )
        .await,
        "tag",
    )
    .await;
    let nowhere = "01a29d8e-0000-7000-8000-000000000000";
    assert_problem(
        put(&app, c, &format!("/api/v1/assets/{nowhere}/tags/x")).await,
        404,
        "not_found",
    )
    .await;

    let hits = search(c, &app, "q=NOTES").await;
    assert_eq!(ids(&hits), ["asset:scope_notes.txt"]);
    assert_eq!(hits[0]["tags"], json!(["qa.passed"]), "tagged once");
    assert_eq!(hits[0]["id"], notes.id.to_string());
    assert_eq!(hits[0]["project_id"], project.id.to_string());
    assert_eq!(
        ids(&search(c, &app, "tags=qa.passed").await),
        ["asset:scope_notes.txt"]
    );
    assert_eq!(
        ids(&search(c, &app, "tags=site:leeds").await),
        ["session:first scope"]
    );
    assert_eq!(
        ids(&search(c, &app, "q=leeds").await),
        ["project:Airways of Leeds"]
    );
    assert_eq!(
        ids(&search(c, &app, "q=first&entity=session&tags=site:leeds,cohort-a").await),
        Vec::<String>::new()
    );
    assert_eq!(
        ids(&search(c, &app, "entity=subject&tags=cohort-a").await),
        ["subject:CARINA-0100"]
    );
    // LIKE's wildcards are the text's own characters.
    assert_eq!(
        ids(&search(c, &app, "q=100%25").await),
        ["asset:raw_100%.bin"]
    );
    assert_eq!(
        ids(&search(c, &app, "q=_100").await),
        ["asset:raw_100%.bin"]
    );
    let everything = search(c, &app, &format!("project_id={}", project.id)).await;
    assert_eq!(everything.len(), 5, "{everything:?}");
    assert_invalid(
        c.get(app.url("/api/v1/search?entity=job"))
            .send()
            .await
            .unwrap(),
        "entity",
    )
    .await;
    assert_invalid(
        c.get(app.url("/api/v1/search?tags=a,b%20c"))
            .send()
            .await
            .unwrap(),
        "tags",
    )
    .await;

    let untag = c
        .delete(app.url(&format!("/api/v1/assets/{}/tags/qa.passed", notes.id)))
        .send()
        .await
        .unwrap();
    assert_eq!(untag.status(), 204);
    assert!(search(c, &app, "tags=qa.passed").await.is_empty());
    let audit: Value = app
        .get_json(&format!("/api/v1/projects/{}/audit", project.id))
        .await;
    let actions: Vec<&str> = audit["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["action"].as_str().unwrap())
        .collect();
    assert_eq!(
        actions.iter().filter(|a| **a == "tag").count(),
        4,
        "{actions:?}"
    );
    assert_eq!(
        actions.iter().filter(|a| **a == "untag").count(),
        1,
        "{actions:?}"
    );
    let _ = other;

    // Only the caller's projects: a stranger finds nothing, a viewer of the project finds its records.
    let stranger = app.client_as("stranger", false, None).await;
    assert!(search(&stranger, &app, "q=scope").await.is_empty());
    let viewer = app.client_as("viewer", false, None).await;
    let users: Vec<carina::api::bodies::User> = app.get_as("/api/v1/users").await;
    let id = users
        .iter()
        .find(|u| u.name.as_str() == "viewer")
        .unwrap()
        .id;
    let granted = c
        .put(app.url(&format!("/api/v1/projects/{}/members/{id}", project.id)))
        .json(&json!({ "role": ProjectRole::Viewer.as_str() }))
        .send()
        .await
        .unwrap();
    assert_eq!(granted.status(), 200);
    assert_eq!(
        ids(&search(&viewer, &app, "q=notes").await),
        ["asset:scope_notes.txt"]
    );
    app.stop().await;
}
