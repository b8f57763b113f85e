//! Projects, subjects and sessions: created, listed, changed, refused and deleted.

use crate::common::{assert_problem, spawn_app, Backend};
use serde_json::{json, Value};

crate::on_both_backends!(lab_records_can_be_created_listed_changed_and_deleted,);

async fn lab_records_can_be_created_listed_changed_and_deleted(backend: Backend) {
    let app = spawn_app(backend).await;
    let mut ids = Vec::new();
    for name in ["Phantom study", "Clinical pilot", "Teaching set"] {
        let response = app
            .post_json("/api/v1/projects", json!({ "name": name }))
            .await;
        assert_eq!(response.status(), 201);
        let project: Value = response.json().await.unwrap();
        assert_eq!(project["name"], name);
        ids.push(project["id"].as_str().unwrap().to_owned());
    }
    let duplicate = app
        .post_json("/api/v1/projects", json!({ "name": "Phantom study" }))
        .await;
    assert_problem(duplicate, 409, "conflict").await;

    let first = app.get_json("/api/v1/projects?limit=2").await;
    assert_eq!(first["items"].as_array().unwrap().len(), 2);
    let cursor = first["next_cursor"].as_str().expect("a second page");
    let second = app
        .get_json(&format!("/api/v1/projects?limit=2&cursor={cursor}"))
        .await;
    assert_eq!(second["items"].as_array().unwrap().len(), 1);
    assert!(second["next_cursor"].is_null());
    let listed: Vec<&str> = first["items"]
        .as_array()
        .unwrap()
        .iter()
        .chain(second["items"].as_array().unwrap())
        .map(|p| p["id"].as_str().unwrap())
        .collect();
    assert_eq!(listed, ids.iter().map(String::as_str).collect::<Vec<_>>());

    let patched: Value = app
        .client
        .patch(app.url(&format!("/api/v1/projects/{}", ids[0])))
        .json(&json!({ "description": "Silicone airway, six CT phases" }))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(patched["description"], "Silicone airway, six CT phases");
    assert_eq!(patched["name"], "Phantom study");

    let subject: Value = app
        .post_json(
            &format!("/api/v1/projects/{}/subjects", ids[0]),
            json!({ "label": "PH-01" }),
        )
        .await
        .json()
        .await
        .unwrap();
    let subject_id = subject["id"].as_str().unwrap();
    let session = app
        .post_json(
            &format!("/api/v1/subjects/{subject_id}/sessions"),
            json!({ "label": "2026-11-30", "acquired_on": "2026-11-30" }),
        )
        .await;
    assert_eq!(session.status(), 201);
    let session: Value = session.json().await.unwrap();
    assert_eq!(session["project_id"], ids[0].as_str());
    let session_id = session["id"].as_str().unwrap();

    let cleared: Value = app
        .client
        .patch(app.url(&format!("/api/v1/sessions/{session_id}")))
        .json(&json!({ "acquired_on": null }))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert!(cleared["acquired_on"].is_null());
    assert_eq!(cleared["label"], "2026-11-30");

    let bad_date = app
        .post_json(
            &format!("/api/v1/subjects/{subject_id}/sessions"),
            json!({ "label": "x", "acquired_on": "30/11/2026" }),
        )
        .await;
    let problem = assert_problem(bad_date, 422, "invalid_field").await;
    assert_eq!(problem["field"], "acquired_on");

    let refused = app
        .client
        .delete(app.url(&format!("/api/v1/projects/{}", ids[0])))
        .send()
        .await
        .unwrap();
    assert_problem(refused, 409, "conflict").await;
    let deleted = app
        .client
        .delete(app.url(&format!("/api/v1/projects/{}?cascade=true", ids[0])))
        .send()
        .await
        .unwrap();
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
