//! A `build-airway-model` job over two phases of the `paper` phantom is cancelled within 2 s of the request in
//! the stages its record shows: one run to see the stages the record passes through, then one run per stage,
//! cancelled as soon as the record shows that stage. (Stages shorter than a heartbeat show only now and then, and
//! a phase read once is not read again: the decode service keeps it; `core/tests/cancellation.rs` stops the
//! pipeline in every one of its stages.)

mod common;

use std::time::{Duration, Instant};

use carina_core::phantom::{self, airway_geometry::AirwayGeometry, ct_phase, Preset, Spec};
use common::{spawn_app_with, Backend, TestApp};
use serde_json::{json, Value};

const PROMPT: Duration = Duration::from_secs(2);

fn paper_phase(n: usize) -> Vec<u8> {
    let spec = Spec::of(Preset::Paper);
    let tree = phantom::airway_tree(1, &spec);
    let field = phantom::breathing_field(&tree);
    let grid = phantom::ct_grid(&tree, &spec);
    let b1 = phantom::phase_b1(&spec, phantom::CT_PHASES[n]);
    let ct = ct_phase::rasterise(
        &AirwayGeometry::at(&tree, &field, b1),
        &grid,
        spec.ct_noise_hu,
        n as u64,
    );
    carina_core::formats::nifti::encode(&ct)
}

async fn submit(app: &TestApp, session: &str, inputs: &[String]) -> String {
    let response = app
        .post_json(
            "/api/v1/jobs",
            json!({"session_id": session, "kind": carina::jobs::kinds::BUILD_AIRWAY_MODEL, "inputs": inputs}),
        )
        .await;
    assert_eq!(response.status(), 202);
    let job: Value = response.json().await.unwrap();
    job["id"].as_str().unwrap().to_owned()
}

async fn record(app: &TestApp, job: &str) -> Value {
    app.get_json(&format!("/api/v1/jobs/{job}")).await
}

#[tokio::test(flavor = "multi_thread")]
async fn a_model_job_is_cancelled_promptly_in_every_stage() {
    // A heartbeat of 0.02 s (0.5 s by default) persists the stage often enough for the record to show the
    // shorter stages (on a fast machine a phase's stages, its CT decoded once, take some tens of milliseconds);
    // the cancellation is still carried by the heartbeat and checked by the stage.
    let app = spawn_app_with(Backend::Sqlite, |c| c.heartbeat_seconds = 0.02).await;
    let session = app.session().await;
    let mut inputs = Vec::new();
    for n in [0, 3] {
        let bytes = tokio::task::spawn_blocking(move || paper_phase(n))
            .await
            .unwrap();
        let response = app
            .upload(&session, "ct_volume", &format!("phase-{n}.nii"), bytes)
            .await;
        assert_eq!(response.status(), 201);
        let asset: Value = response.json().await.unwrap();
        inputs.push(asset["id"].as_str().unwrap().to_owned());
    }

    // The stages the job's record shows, in order, from a run left to finish.
    let job = submit(&app, &session, &inputs).await;
    let mut stages: Vec<String> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(300);
    loop {
        let r = record(&app, &job).await;
        let stage = r["stage"].as_str().unwrap_or_default().to_owned();
        if r["state"] == "running" && !stage.is_empty() && stages.last() != Some(&stage) {
            stages.push(stage);
        }
        if r["state"] == "succeeded" {
            break;
        }
        assert!(
            r["state"] == "running" || r["state"] == "queued",
            "the full run ended {r}"
        );
        assert!(Instant::now() < deadline, "the full run took too long");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    stages.dedup();
    let per_phase = stages.iter().filter(|s| s.starts_with("phase ")).count();
    let model = stages.iter().filter(|s| s.starts_with("model")).count();
    assert!(
        per_phase >= 4 && model >= 1,
        "the record showed too few stages to test: {stages:?}"
    );

    let mut slowest = (Duration::ZERO, String::new());
    let mut skipped = Vec::new();
    // The last stage stores the model's few small files and ends in the job's success, sooner than a heartbeat
    // can carry a cancellation there: not a target.
    for (at, target) in stages[..stages.len() - 1].iter().enumerate() {
        // A stage about as long as a heartbeat shows in some runs and not in others: up to three runs each, a
        // run that is past the stage being cancelled there and then.
        let mut attempt = None;
        for _ in 0..3 {
            let job = submit(&app, &session, &inputs).await;
            let deadline = Instant::now() + Duration::from_secs(300);
            let asked = loop {
                let r = record(&app, &job).await;
                let stage = r["stage"].as_str().unwrap_or_default();
                let past = stages[at + 1..].iter().any(|s| s == stage);
                if r["state"] == "running" && (stage == target || past) {
                    let cancel = app.cancel(&job).await;
                    assert_eq!(cancel.status(), 202);
                    if !past {
                        break Some(Instant::now());
                    }
                    while record(&app, &job).await["state"] == "running" {
                        tokio::time::sleep(Duration::from_millis(10)).await;
                    }
                    break None;
                }
                if r["state"] == "succeeded" {
                    break None;
                }
                assert!(Instant::now() < deadline, "never saw {target:?}");
                tokio::time::sleep(Duration::from_millis(10)).await;
            };
            if let Some(asked) = asked {
                attempt = Some((job, asked));
                break;
            }
        }
        let Some((job, asked)) = attempt else {
            // Every run passed through the stage between two looks at its record.
            skipped.push(target.clone());
            continue;
        };
        let ended = loop {
            let r = record(&app, &job).await;
            if r["state"] != "running" {
                break r;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
            assert!(asked.elapsed() < PROMPT * 5, "{target:?}: still running");
        };
        let took = asked.elapsed();
        assert_eq!(ended["state"], "cancelled", "{target:?}: {ended}");
        assert!(
            took < PROMPT,
            "{target:?}: cancelled {took:?} after the request"
        );
        assert!(ended["result_asset_ids"].as_array().unwrap().is_empty());
        if took > slowest.0 {
            slowest = (took, target.clone());
        }
    }
    eprintln!(
        "{} stages: {stages:?}; the slowest cancellation took {:?}, in {:?}; not caught: {skipped:?}",
        stages.len(),
        slowest.0,
        slowest.1
    );
    // A stage shorter than a heartbeat shows in the record only now and then; every stage of the pipeline is
    // stopped by itself in core/tests/cancellation.rs. Here: each phase, the model and the storing.
    let caught: Vec<&String> = stages[..stages.len() - 1]
        .iter()
        .filter(|s| !skipped.contains(*s))
        .collect();
    for part in ["phase 0: ", "phase 1: ", "model: ", "storing "] {
        assert!(
            caught.iter().any(|s| s.starts_with(part)),
            "no stage of {part:?} was cancelled: {caught:?}"
        );
    }
    assert!(
        caught.len() * 2 >= stages.len() - 1,
        "too many stages passed between two looks: {skipped:?} of {stages:?}"
    );
    app.stop().await;
}
