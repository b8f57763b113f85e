//! Reviewers label a tracked video's fields: versions appended, never overwritten, each edit made against the
//! version its rater saw; several raters, and how far they agree with each other and with the tracker.

use crate::common::{assert_problem, read_as, TestApp};
use serde_json::{json, Value};

/// A served pose's rotation (its `quaternion`, w x y z).
fn rotation(pose: &Value) -> nalgebra::UnitQuaternion<f64> {
    let q: Vec<f64> = serde_json::from_value(pose["quaternion"].clone()).unwrap();
    nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
}

/// Labels the fields of the succeeded track or registration `job` of `session` as two reviewers and checks
/// what is stored and what the agreement says.
pub async fn reviewers_label_the_fields(app: &TestApp, session: &str, job: &str) {
    let record: Value = app.get_json(&format!("/api/v1/sessions/{session}")).await;
    let project = record["project_id"].as_str().unwrap();
    let users = |name: &'static str| async move {
        let client = app.client_as(name, true, None).await;
        let people: Vec<Value> = app.get_as("/api/v1/users").await;
        let id = people.iter().find(|p| p["name"] == name).unwrap()["id"]
            .as_str()
            .unwrap()
            .to_owned();
        (client, id)
    };
    let (ana, ana_id) = users("rev-ana").await;
    let (ben, ben_id) = users("rev-ben").await;
    let (vic, vic_id) = users("rev-vic").await;
    for (id, role) in [
        (&ana_id, "reviewer"),
        (&ben_id, "reviewer"),
        (&vic_id, "viewer"),
    ] {
        let granted = app
            .client
            .put(app.url(&format!("/api/v1/projects/{project}/members/{id}")))
            .json(&json!({ "role": role }))
            .send()
            .await
            .unwrap();
        assert_eq!(granted.status(), 200);
    }
    let poses = app
        .get_json(&format!("/api/v1/jobs/{job}/poses?mode=f&to=12"))
        .await;
    let tracked_roll = |frame: i64| {
        poses["poses"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["frame"] == frame && p["field"] == "top")
            .unwrap_or_else(|| panic!("no mode f pose of frame {frame}, top"))["roll_deg"]
            .as_f64()
            .unwrap()
    };
    let put = |client: &reqwest::Client, frame: i64, body: Value, precondition: (&str, String)| {
        client
            .put(app.url(&format!("/api/v1/jobs/{job}/labels/{frame}/top")))
            .header(precondition.0, precondition.1)
            .json(&body)
            .send()
    };
    let first = || ("if-none-match", "*".to_owned());
    let at = |version: i64| ("if-match", format!("\"v{version}\""));

    // A first label, then the same "first" again from another tab: the second learns of the first.
    let accepted = put(
        &ana,
        3,
        json!({ "mode": "f", "verdict": "accept" }),
        first(),
    )
    .await
    .unwrap();
    assert_eq!(accepted.headers()["etag"], "\"v1\"");
    let label: Value = read_as(accepted, 200).await;
    assert_eq!(
        (label["rater"].as_str(), label["version"].as_i64()),
        (Some("rev-ana"), Some(1))
    );
    let again = put(
        &ana,
        3,
        json!({ "mode": "f", "verdict": "reject", "reasons": ["blur"] }),
        first(),
    )
    .await
    .unwrap();
    let stale = assert_problem(again, 412, "precondition_failed").await;
    assert!(stale.detail.contains("version 1"), "{stale:?}");
    // A correction, wrapped into (−180°, 180°]; an edit against the old version is refused with the current ETag.
    let corrected: Value = read_as(
        put(
            &ana,
            3,
            json!({ "mode": "f", "verdict": "correct", "roll_deg": 190.0 }),
            at(1),
        )
        .await
        .unwrap(),
        200,
    )
    .await;
    assert_eq!(
        (
            corrected["version"].as_i64(),
            corrected["roll_deg"].as_f64()
        ),
        (Some(2), Some(-170.0))
    );
    let late = put(&ana, 3, json!({ "mode": "f", "verdict": "accept" }), at(1))
        .await
        .unwrap();
    assert_eq!(late.headers()["etag"], "\"v2\"");
    assert_problem(late, 412, "precondition_failed").await;
    // What a label must hold, by field.
    let bad = |body: Value| put(&ana, 4, body, first());
    for (body, field) in [
        (json!({ "mode": "f", "verdict": "reject" }), "reasons"),
        (
            json!({ "mode": "f", "verdict": "reject", "reasons": ["other"] }),
            "note",
        ),
        (json!({ "mode": "f", "verdict": "correct" }), "roll_deg"),
        (json!({ "mode": "q", "verdict": "accept" }), "mode"),
        (json!({ "mode": "f", "verdict": "perhaps" }), "verdict"),
    ] {
        let refused = assert_problem(bad(body).await.unwrap(), 422, "invalid_field").await;
        assert_eq!(refused.field.as_deref(), Some(field));
    }
    let nowhere = put(
        &ana,
        4000,
        json!({ "mode": "f", "verdict": "accept" }),
        first(),
    )
    .await
    .unwrap();
    assert_eq!(
        assert_problem(nowhere, 422, "invalid_field")
            .await
            .field
            .as_deref(),
        Some("frame")
    );
    // A viewer looks but does not label.
    let looked = put(
        &vic,
        3,
        json!({ "mode": "f", "verdict": "accept" }),
        first(),
    )
    .await
    .unwrap();
    assert_problem(looked, 403, "forbidden").await;

    // Two raters over frames 2 to 5: ana accepts 2 and 5, corrects 3 by +10°, rejects 4; ben accepts 2 and 4,
    // corrects 3 by +4° and 5 by −2°.
    let t = tracked_roll;
    let ana_says = [
        (2, json!({ "mode": "f", "verdict": "accept" }), first()),
        (
            3,
            json!({ "mode": "f", "verdict": "correct", "roll_deg": t(3) + 10.0 }),
            at(2),
        ),
        (
            4,
            json!({ "mode": "f", "verdict": "reject", "reasons": ["specular", "bubbles"] }),
            first(),
        ),
        (5, json!({ "mode": "f", "verdict": "accept" }), first()),
    ];
    for (frame, body, precondition) in ana_says {
        read_as::<Value>(put(&ana, frame, body, precondition).await.unwrap(), 200).await;
    }
    let ben_says = [
        (2, json!({ "mode": "f", "verdict": "accept" })),
        (
            3,
            json!({ "mode": "f", "verdict": "correct", "roll_deg": t(3) + 4.0 }),
        ),
        (4, json!({ "mode": "f", "verdict": "accept" })),
        (
            5,
            json!({ "mode": "f", "verdict": "correct", "roll_deg": t(5) - 2.0 }),
        ),
    ];
    for (frame, body) in ben_says {
        read_as::<Value>(put(&ben, frame, body, first()).await.unwrap(), 200).await;
    }
    // Each sees their own by default, everyone's on request.
    let own: Vec<Value> = read_as(
        ana.get(app.url(&format!("/api/v1/jobs/{job}/labels")))
            .send()
            .await
            .unwrap(),
        200,
    )
    .await;
    assert_eq!(own.len(), 4);
    assert!(own.iter().all(|l| l["rater"] == "rev-ana"));
    let rejected = own.iter().find(|l| l["frame"] == 4).unwrap();
    assert_eq!(rejected["reasons"], json!(["bubbles", "specular"]));
    let everyone: Vec<Value> = app
        .get_as(&format!("/api/v1/jobs/{job}/labels?rater=all"))
        .await;
    assert_eq!(everyone.len(), 8);
    let bens: Vec<Value> = app
        .get_as(&format!("/api/v1/jobs/{job}/labels?rater=rev-ben"))
        .await;
    assert_eq!(bens.len(), 4);
    // Nothing was overwritten: frame 3's history holds every version.
    let history: Vec<Value> = app
        .get_as(&format!("/api/v1/jobs/{job}/labels/3/top/history"))
        .await;
    let versions: Vec<(String, i64, String)> = history
        .iter()
        .map(|l| {
            (
                l["rater"].as_str().unwrap().to_owned(),
                l["version"].as_i64().unwrap(),
                l["verdict"].as_str().unwrap().to_owned(),
            )
        })
        .collect();
    assert_eq!(
        versions,
        [
            ("rev-ana".to_owned(), 1, "accept".to_owned()),
            ("rev-ana".to_owned(), 2, "correct".to_owned()),
            ("rev-ana".to_owned(), 3, "correct".to_owned()),
            ("rev-ben".to_owned(), 1, "correct".to_owned()),
        ]
    );

    // Agreement: roll differences ana − ben over 2, 3, 5 are 0, 6 and 2 (mean 8/3, sd √(28/3)); on accept or
    // reject ben always accepted, so κ is 0; ana against the tracker: 0, 10 and 0.
    let agreement: Value = app.get_as(&format!("/api/v1/jobs/{job}/agreement")).await;
    let pair = &agreement["pairs"][0];
    assert_eq!(
        (
            pair["a"].as_str(),
            pair["b"].as_str(),
            pair["fields"].as_u64()
        ),
        (Some("rev-ana"), Some("rev-ben"), Some(4))
    );
    let close = |value: &Value, want: f64| (value.as_f64().unwrap() - want).abs() < 1e-6;
    assert!(close(&pair["roll"]["mean_deg"], 8.0 / 3.0), "{pair}");
    assert!(
        close(&pair["roll"]["sd_deg"], (28.0f64 / 3.0).sqrt()),
        "{pair}"
    );
    assert!(close(&pair["kappa"], 0.0), "{pair}");
    let ana_row = agreement["raters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["rater"] == "rev-ana")
        .unwrap();
    assert_eq!(
        (
            ana_row["accepted"].as_u64(),
            ana_row["corrected"].as_u64(),
            ana_row["rejected"].as_u64()
        ),
        (Some(2), Some(1), Some(1))
    );
    assert!(
        close(&ana_row["against_tracker"]["mean_deg"], 10.0 / 3.0),
        "{ana_row}"
    );
    assert!(agreement["fleiss"].is_null(), "two raters: Cohen's κ only");

    // Taking a label back leaves its history, and it no longer counts.
    let cleared: Value = read_as(
        put(&ana, 4, json!({ "mode": "f", "verdict": "clear" }), at(1))
            .await
            .unwrap(),
        200,
    )
    .await;
    assert_eq!(cleared["version"], 2);
    let agreement: Value = app.get_as(&format!("/api/v1/jobs/{job}/agreement")).await;
    assert_eq!(agreement["pairs"][0]["fields"], 3);
    assert!(
        agreement["pairs"][0]["kappa"].is_null(),
        "both accepted every field left: κ undefined"
    );

    // The export: ana's labels as CSV (frame 4 taken back: three rows), ben's accepted poses as a PLUS
    // sequence whose frame 3 is the tracked pose turned by +4° about its view axis.
    let csv = ana
        .get(app.url(&format!("/api/v1/jobs/{job}/labels.csv")))
        .send()
        .await
        .unwrap();
    assert_eq!(csv.status(), 200);
    assert!(csv.headers()["content-disposition"]
        .to_str()
        .unwrap()
        .contains("labels.csv"));
    let csv = csv.text().await.unwrap();
    let rows = carina_core::model_files::parse_labels_csv("labels.csv", &csv).unwrap();
    let verdicts: Vec<(usize, &str)> = rows.iter().map(|r| (r.frame, r.verdict.name())).collect();
    assert_eq!(verdicts, [(2, "accept"), (3, "correct"), (5, "accept")]);
    assert!(rows.iter().all(|r| r.rater == "rev-ana"));
    let plus = app
        .client
        .get(app.url(&format!("/api/v1/jobs/{job}/labels.seq.mha?rater=rev-ben")))
        .send()
        .await
        .unwrap();
    assert_eq!(plus.status(), 200);
    let plus = plus.bytes().await.unwrap();
    let log = carina_core::em::read_plus_sequence("labels.seq.mha", &plus).unwrap();
    let camera = log.find_tool("CameraToCT").expect("the camera's poses");
    assert_eq!(camera.samples.len(), 4, "ben accepted or corrected 2 to 5");
    let pose_of = |frame: i64| {
        let p = poses["poses"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["frame"] == frame && p["field"] == "top")
            .unwrap();
        (p["time_s"].as_f64().unwrap(), rotation(p))
    };
    let (time_3, tracked_3) = pose_of(3);
    let exported_3 = camera
        .samples
        .iter()
        .find(|s| (s.time - time_3).abs() < 1e-6)
        .expect("frame 3 in the sequence");
    let turn = (tracked_3.inverse() * exported_3.rotation).scaled_axis();
    assert!(
        (turn - nalgebra::Vector3::z() * 4f64.to_radians()).norm() < 1e-5,
        "frame 3 turned by {turn:?}"
    );

    // Re-tracking through ben's accepted labels: a curator's job (a reviewer may not run one), of the same
    // session and inputs, whose mode f holds each anchored field at ben's labelled pose.
    let refused = ben
        .post(app.url(&format!("/api/v1/jobs/{job}/re-track")))
        .send()
        .await
        .unwrap();
    assert_problem(refused, 403, "forbidden").await;
    let nobody = app
        .client
        .post(app.url(&format!("/api/v1/jobs/{job}/re-track")))
        .send()
        .await
        .unwrap();
    assert_eq!(
        assert_problem(nobody, 422, "invalid_field")
            .await
            .field
            .as_deref(),
        Some("rater"),
        "the administrator labelled nothing"
    );
    let queued = app
        .client
        .post(app.url(&format!("/api/v1/jobs/{job}/re-track?rater=rev-ben")))
        .send()
        .await
        .unwrap();
    let queued: Value = read_as(queued, 202).await;
    assert_eq!(queued["kind"], "re-track");
    assert_eq!(queued["parameters"]["rater"], "rev-ben");
    assert_eq!(queued["parameters"]["anchors"].as_array().unwrap().len(), 4);
    let retracked = app
        .wait_job(
            queued["id"].as_str().unwrap(),
            std::time::Duration::from_secs(300),
            |j| j["state"] != "queued" && j["state"] != "running",
        )
        .await;
    assert_eq!(retracked["state"], "succeeded", "{retracked}");
    assert_eq!(retracked["result"]["anchors"], 4);
    let new_poses = app
        .get_json(&format!(
            "/api/v1/jobs/{}/poses?mode=f&to=12",
            queued["id"].as_str().unwrap()
        ))
        .await;
    let new_pose = |frame: i64| {
        new_poses["poses"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["frame"] == frame && p["field"] == "top")
            .unwrap()
            .clone()
    };
    // Frame 3: ben corrected the roll by +4°; the re-track's pose there is ben's, within the anchor's spread.
    let (_, tracked_3) = pose_of(3);
    let retracked_3 = new_pose(3);
    assert!(retracked_3["spread"]["measurements_used"]
        .as_str()
        .unwrap()
        .contains("roll=anchored"));
    let q: Vec<f64> = serde_json::from_value(retracked_3["quaternion"].clone()).unwrap();
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        q[0], q[1], q[2], q[3],
    ));
    let turn = (tracked_3.inverse() * q).scaled_axis();
    assert!(
        (turn.z.to_degrees() - 4.0).abs() < 2.0 && turn.xy().norm().to_degrees() < 0.5,
        "frame 3 re-tracked turned by {turn:?} from the track"
    );

    // The review queue: ana's unlabelled fields, the tracker's least sure first; every other frame on request.
    let queue_of = |every: i64| {
        let url = app.url(&format!(
            "/api/v1/jobs/{job}/review-queue?every={every}&limit=500"
        ));
        let ana = ana.clone();
        async move { read_as::<Value>(ana.get(url).send().await.unwrap(), 200).await }
    };
    let queue = queue_of(1).await;
    let total = queue["total"].as_u64().unwrap();
    assert_eq!(total as usize, poses["poses"].as_array().unwrap().len());
    assert_eq!(queue["labelled"], 3, "frames 2, 3 and 5; 4 was taken back");
    let next = queue["next"].as_array().unwrap();
    assert_eq!(next.len() as u64, total - 3);
    let uncertainties: Vec<f64> = next
        .iter()
        .map(|f| f["uncertainty"].as_f64().unwrap())
        .collect();
    assert!(
        uncertainties.windows(2).all(|w| w[0] >= w[1]),
        "{uncertainties:?}"
    );
    assert!(!next.iter().any(|f| f["frame"] == 3 && f["field"] == "top"));
    assert!(
        next.iter().any(|f| f["frame"] == 4 && f["field"] == "top"),
        "a cleared label is to do again"
    );
    let sampled = queue_of(2).await;
    assert!(sampled["next"]
        .as_array()
        .unwrap()
        .iter()
        .all(|f| f["frame"].as_i64().unwrap() % 2 == 0));
    assert_eq!(
        sampled["labelled"], 1,
        "of the even frames only 2 is labelled"
    );

    // Every label change is in the project's audit log, as its rater's.
    let label_changes = || async {
        let audit: Value = app
            .get_as(&format!("/api/v1/projects/{project}/audit?limit=500"))
            .await;
        audit["items"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|e| e["entity"] == "frame_label")
            .count()
    };
    assert_eq!(label_changes().await, 11);

    // Writers at once. Eight tabs each say "first label" of frame 8: one is stored, seven learn of it. Eight
    // edits of frame 9 with no precondition: all are stored, one version each, none lost to another.
    let firsts = futures::future::join_all((0..8).map(|_| {
        put(
            &ben,
            8,
            json!({ "mode": "f", "verdict": "accept" }),
            first(),
        )
    }))
    .await;
    let statuses: Vec<u16> = firsts
        .iter()
        .map(|r| r.as_ref().unwrap().status().as_u16())
        .collect();
    assert_eq!(
        statuses.iter().filter(|s| **s == 200).count(),
        1,
        "{statuses:?}"
    );
    assert_eq!(
        statuses.iter().filter(|s| **s == 412).count(),
        7,
        "{statuses:?}"
    );
    let blind = futures::future::join_all((0..8).map(|i| {
        ben.put(app.url(&format!("/api/v1/jobs/{job}/labels/9/top")))
            .json(&json!({ "mode": "f", "verdict": "correct", "roll_deg": f64::from(i) }))
            .send()
    }))
    .await;
    let mut versions = Vec::new();
    for answer in blind {
        let label: Value = read_as(answer.unwrap(), 200).await;
        versions.push(label["version"].as_i64().unwrap());
    }
    versions.sort();
    assert_eq!(versions, (1..=8).collect::<Vec<i64>>());
    assert_eq!(
        label_changes().await,
        11 + 1 + 8,
        "one audit entry per stored version"
    );
}
