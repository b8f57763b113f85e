//! Who made and changed each record, and the audit log of every change, on both backends.

use crate::common::{read_as, spawn_app, Backend, PLUS_BUFFER_LOG};
use carina::api::bodies::{Asset, AuditEntry, Project, Session, Subject};
use serde_json::{json, Value};

crate::on_both_backends! { every_change_is_logged_with_who_made_it }

async fn every_change_is_logged_with_who_made_it(backend: Backend) {
    let app = spawn_app(backend).await;
    let mut people = std::collections::HashMap::new();
    for name in ["ana", "ben", "cleo", "dan", "eve", "fay", "gus", "hal"] {
        people.insert(name, app.client_as_admin(name).await);
    }
    let send = |method: reqwest::Method, path: String, user: &'static str, body: Option<Value>| {
        let mut request = people[user].request(method, app.url(&path));
        if let Some(body) = body {
            request = request.json(&body);
        }
        request.send()
    };
    use reqwest::Method;
    let project: Project = read_as(
        send(
            Method::POST,
            "/api/v1/projects".into(),
            "ana",
            Some(json!({ "name": "Audited" })),
        )
        .await
        .unwrap(),
        201,
    )
    .await;
    assert_eq!(
        (project.created_by.as_str(), project.updated_by.as_str()),
        ("ana", "ana")
    );
    let subject: Subject = read_as(
        send(
            Method::POST,
            format!("/api/v1/projects/{}/subjects", project.id),
            "ben",
            Some(json!({ "label": "P-01" })),
        )
        .await
        .unwrap(),
        201,
    )
    .await;
    let session: Session = read_as(
        send(
            Method::POST,
            format!("/api/v1/subjects/{}/sessions", subject.id),
            "ben",
            Some(json!({ "label": "first" })),
        )
        .await
        .unwrap(),
        201,
    )
    .await;
    assert_eq!(session.created_by.as_str(), "ben");
    let renamed: Session = read_as(
        send(
            Method::PATCH,
            format!("/api/v1/sessions/{}", session.id),
            "cleo",
            Some(json!({ "description": "RB2 bleeding" })),
        )
        .await
        .unwrap(),
        200,
    )
    .await;
    assert_eq!(
        (renamed.created_by.as_str(), renamed.updated_by.as_str()),
        ("ben", "cleo")
    );
    let bytes = crate::common::shared(PLUS_BUFFER_LOG);
    let asset: Asset = read_as(
        people["dan"]
            .post(app.url(&format!(
                "/api/v1/sessions/{}/assets?kind=tracking_log&file_name=tip.mha",
                session.id
            )))
            .header("content-type", "application/octet-stream")
            .body(bytes)
            .send()
            .await
            .unwrap(),
        201,
    )
    .await;
    let edited: Asset = read_as(
        send(
            Method::PATCH,
            format!("/api/v1/assets/{}", asset.id),
            "eve",
            Some(json!({ "metadata": { "note": "phantom run 2" } })),
        )
        .await
        .unwrap(),
        200,
    )
    .await;
    assert_eq!(
        (edited.created_by.as_str(), edited.updated_by.as_str()),
        ("dan", "eve")
    );
    let gone = send(
        Method::DELETE,
        format!("/api/v1/assets/{}", asset.id),
        "fay",
        None,
    )
    .await
    .unwrap();
    assert_eq!(gone.status().as_u16(), 204);

    let log: Value = app
        .get_json(&format!("/api/v1/projects/{}/audit", project.id))
        .await;
    let entries: Vec<AuditEntry> = serde_json::from_value(log["items"].clone()).unwrap();
    let seen: Vec<(&str, &str, &str)> = entries
        .iter()
        .map(|e| (e.actor.as_str(), e.action.as_str(), e.entity.as_str()))
        .collect();
    assert_eq!(
        seen,
        vec![
            ("fay", "delete", "asset"),
            ("eve", "update", "asset"),
            ("dan", "create", "asset"),
            ("cleo", "update", "session"),
            ("ben", "create", "session"),
            ("ben", "create", "subject"),
            ("ana", "create", "project"),
        ],
        "newest first, every change"
    );
    let update = &entries[3];
    assert_eq!(update.before.as_ref().unwrap()["description"], "");
    assert_eq!(
        update.after.as_ref().unwrap()["description"],
        "RB2 bleeding"
    );
    assert!(entries[0].after.is_none() && entries[0].before.is_some());

    // One asset's own history, paged; still there after it is deleted.
    let first: Value = app
        .get_json(&format!("/api/v1/assets/{}/audit?limit=2", asset.id))
        .await;
    assert_eq!(first["items"].as_array().unwrap().len(), 2);
    let cursor = first["next_cursor"].as_str().unwrap();
    let rest: Value = app
        .get_json(&format!(
            "/api/v1/assets/{}/audit?limit=2&cursor={cursor}",
            asset.id
        ))
        .await;
    assert_eq!(rest["items"][0]["action"], "create");
    assert!(rest["next_cursor"].is_null());

    // Jobs submitted and cancelled are changes too. A slow verification, so that it is still going.
    let slow: Asset = read_as(
        app.client
            .post(app.url(&format!(
                "/api/v1/sessions/{}/assets?kind=other&file_name=big.bin",
                session.id
            )))
            .header("content-type", "application/octet-stream")
            .body(crate::common::test_bytes(4 << 20, 1))
            .send()
            .await
            .unwrap(),
        201,
    )
    .await;
    let job: Value = send(
        Method::POST,
        "/api/v1/jobs".into(),
        "gus",
        Some(json!({
            "session_id": session.id, "kind": carina::jobs::kinds::VERIFY_ASSETS, "inputs": [slow.id],
            "parameters": { "max_bytes_per_second": 65_536 }
        })),
    )
    .await
    .unwrap()
    .json()
    .await
    .unwrap();
    let job_id = job["id"].as_str().unwrap().to_owned();
    let cancelled = send(
        Method::POST,
        format!("/api/v1/jobs/{job_id}/cancel"),
        "hal",
        None,
    )
    .await
    .unwrap();
    assert_eq!(cancelled.status().as_u16(), 202);
    let log: Value = app
        .get_json(&format!("/api/v1/projects/{}/audit?limit=3", project.id))
        .await;
    let newest: Vec<(String, String, String)> = log["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            let text = |k: &str| e[k].as_str().unwrap().to_owned();
            (text("actor"), text("action"), text("entity_id"))
        })
        .collect();
    assert_eq!(newest[0], ("hal".into(), "cancel".into(), job_id.clone()));
    assert_eq!(newest[1], ("gus".into(), "submit".into(), job_id));
    let job_id = job["id"].as_str().unwrap();
    app.wait_job(job_id, std::time::Duration::from_secs(30), |j| {
        j["state"] == "cancelled"
    })
    .await;

    // Deleting the whole project leaves its log, which says so.
    let deleted = send(
        Method::DELETE,
        format!("/api/v1/projects/{}?cascade=true", project.id),
        "ana",
        None,
    )
    .await
    .unwrap();
    assert_eq!(deleted.status().as_u16(), 204);
    let after: Value = app
        .get_json(&format!("/api/v1/projects/{}/audit?limit=1", project.id))
        .await;
    assert_eq!(after["items"][0]["action"], "delete with contents");
    assert_eq!(after["items"][0]["actor"], "ana");
}
