//! Projects, subjects and sessions: created, listed, changed, refused and deleted.

use crate::common::{assert_invalid, assert_problem, read_as, spawn_app, Backend};
use carina::api::bodies::{Project, Session, Subject};
use carina::api::Listing;
use serde_json::json;

crate::on_both_backends! { lab_records_can_be_created_listed_changed_and_deleted }

async fn lab_records_can_be_created_listed_changed_and_deleted(backend: Backend) {
    let app = spawn_app(backend).await;
    let mut ids = Vec::new();
    for name in ["Phantom study", "Clinical pilot", "Teaching set"] {
        let response = app
            .post_json("/api/v1/projects", json!({ "name": name }))
            .await;
        let project: Project = read_as(response, 201).await;
        assert_eq!(project.name, name);
        assert_eq!(project.created_at, project.updated_at);
        ids.push(project.id);
    }
    let duplicate = app
        .post_json("/api/v1/projects", json!({ "name": "Phantom study" }))
        .await;
    assert_problem(duplicate, 409, "conflict").await;

    let first: Listing<Project> = app.get_as("/api/v1/projects?limit=2").await;
    assert_eq!(first.items.len(), 2);
    let cursor = first.next_cursor.as_deref().expect("a second page");
    let second: Listing<Project> = app
        .get_as(&format!("/api/v1/projects?limit=2&cursor={cursor}"))
        .await;
    assert_eq!(second.items.len(), 1);
    assert!(second.next_cursor.is_none());
    let listed: Vec<_> = first
        .items
        .iter()
        .chain(&second.items)
        .map(|p| p.id)
        .collect();
    assert_eq!(listed, ids);

    let patched: Project = read_as(
        app.client
            .patch(app.url(&format!("/api/v1/projects/{}", ids[0])))
            .json(&json!({ "description": "Silicone airway, six CT phases" }))
            .send()
            .await
            .unwrap(),
        200,
    )
    .await;
    assert_eq!(patched.description, "Silicone airway, six CT phases");
    assert_eq!(patched.name, "Phantom study");

    let subject: Subject = read_as(
        app.post_json(
            &format!("/api/v1/projects/{}/subjects", ids[0]),
            json!({ "label": "PH-01" }),
        )
        .await,
        201,
    )
    .await;
    assert_eq!(subject.project_id, ids[0]);
    let subject_id = &subject.id.to_string();
    let session = app
        .post_json(
            &format!("/api/v1/subjects/{subject_id}/sessions"),
            json!({ "label": "2026-11-30", "acquired_on": "2026-11-30" }),
        )
        .await;
    let session: Session = read_as(session, 201).await;
    assert_eq!(session.project_id, ids[0]);
    assert_eq!(
        session.acquired_on.map(|d| d.to_string()).as_deref(),
        Some("2026-11-30")
    );
    let session_id = &session.id.to_string();

    let cleared: Session = read_as(
        app.client
            .patch(app.url(&format!("/api/v1/sessions/{session_id}")))
            .json(&json!({ "acquired_on": null }))
            .send()
            .await
            .unwrap(),
        200,
    )
    .await;
    assert!(cleared.acquired_on.is_none());
    assert_eq!(cleared.label, "2026-11-30");

    let bad_date = app
        .post_json(
            &format!("/api/v1/subjects/{subject_id}/sessions"),
            json!({ "label": "x", "acquired_on": "30/11/2026" }),
        )
        .await;
    assert_invalid(bad_date, "acquired_on").await;

    let refused = app.delete(&format!("/api/v1/projects/{}", ids[0])).await;
    assert_problem(refused, 409, "conflict").await;
    let deleted = app
        .delete(&format!("/api/v1/projects/{}?cascade=true", ids[0]))
        .await;
    assert_eq!(deleted.status(), 204);
    assert_problem(
        app.get(&format!("/api/v1/sessions/{session_id}")).await,
        404,
        "not_found",
    )
    .await;
    assert_problem(
        app.get(&format!("/api/v1/subjects/{subject_id}")).await,
        404,
        "not_found",
    )
    .await;
}
