//! `review`: many reviewers at once against a real server, over HTTP on loopback, for a fixed time: each pages
//! through a tracked video's poses and labels fields (accept, or correct the roll), editing its own earlier
//! labels against the version it last saw. Reports throughput and p50/p99 latency per kind of request, and checks
//! that every acknowledged label is stored once: each field's versions run 1, 2, 3… up to the number of
//! acknowledgements, no more and no fewer, and nothing answered 5xx.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use carina::domain::{Description, JobKind, Label, Name, ProjectRole, UserName};
use carina::store::{
    AccountStore, Finish, JobQueue, MembershipStore, MetadataStore, NewJob, NewProject, NewSession,
    NewSubject, RegisteredPose,
};
use carina_core::registration::{FieldParity, Mode};
use serde_json::{json, Value};

pub struct ReviewLoad {
    pub reviewers: usize,
    pub seconds: f64,
    pub frames: usize,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

#[derive(Default)]
struct Seen {
    /// Milliseconds, by kind of request.
    latency: BTreeMap<&'static str, Vec<f64>>,
    server_errors: usize,
    other_refusals: BTreeMap<u16, usize>,
    /// The first label write refused, for the report.
    first_refusal: Option<String>,
    /// Acknowledged label writes per (frame, field).
    acknowledged: BTreeMap<(usize, &'static str), i64>,
}

pub async fn review(config: carina::config::Config, load: &ReviewLoad) -> anyhow::Result<()> {
    let backend = if config.database_url().starts_with("postgres") {
        "postgresql"
    } else {
        "sqlite"
    };
    let (store, _) = carina::app::open_stores(&config).await?;
    let bench = UserName::parse("carina-bench")?;
    let owner = store
        .create_user(carina::store::accounts::NewUser {
            name: bench.clone(),
            password_hash: "!".into(),
            is_admin: false,
            created_by: bench.clone(),
        })
        .await?;
    let project = store
        .create_project(NewProject {
            name: Name::parse(&format!("review load {}", uuid::Uuid::now_v7()))?,
            description: Description::default(),
            created_by: bench.clone(),
            owner: Some(owner.id),
        })
        .await?;
    let subject = store
        .create_subject(NewSubject {
            project_id: project.id,
            label: Label::parse("LOAD-01")?,
            description: Description::default(),
            created_by: bench.clone(),
        })
        .await?;
    let session = store
        .create_session(NewSession {
            subject_id: subject.id,
            label: Label::parse("bench")?,
            acquired_on: None,
            description: Description::default(),
            created_by: bench.clone(),
        })
        .await?;
    // A tracked video of `frames` frames, its poses stored as a track job stores them; claimed here, before the
    // server's own workers start, so that no worker runs it.
    let job = store
        .submit(NewJob {
            session_id: session.id,
            kind: JobKind::parse("track-video")?,
            parameters: json!({}),
            inputs: vec![],
            created_by: bench.clone(),
            max_attempts: 1,
        })
        .await?;
    let (lease, _) = store
        .claim("carina-bench", 60_000)
        .await?
        .context("the job to claim")?;
    let poses: Vec<RegisteredPose> = (0..load.frames)
        .flat_map(|frame| {
            [FieldParity::Top, FieldParity::Bottom].map(|field| RegisteredPose {
                frame,
                field,
                time_s: frame as f64 / 25.0
                    + if field == FieldParity::Bottom {
                        0.02
                    } else {
                        0.0
                    },
                mode: Mode::Fused,
                camera_to_ct: Some(nalgebra::Isometry3::translation(
                    0.0,
                    0.0,
                    frame as f64 * 0.1,
                )),
                roll_deg: 0.0,
                similarity: Some(0.8),
                quality: Some(0.9),
                status: "registered".into(),
                refusal: None,
                b1: 0.0,
                spread: None,
            })
        })
        .collect();
    if !store
        .finish(
            &lease,
            Finish::Succeeded {
                result: json!({}),
                outputs: vec![],
                poses,
            },
        )
        .await?
    {
        bail!("the bench's job was taken by another worker");
    }
    // The reviewers, each with a token and the reviewer's role.
    let mut tokens = Vec::new();
    for n in 0..load.reviewers {
        let name = UserName::parse(&format!("reviewer-{n:03}"))?;
        let user = store
            .create_user(carina::store::accounts::NewUser {
                name: name.clone(),
                password_hash: "!".into(),
                is_admin: false,
                created_by: bench.clone(),
            })
            .await?;
        store
            .set_role(project.id, user.id, ProjectRole::Reviewer, &bench)
            .await?;
        let expires = chrono::Utc::now().timestamp_millis() + 86_400_000;
        let (secret, _) = carina::services::accounts::issue_token(
            store.as_ref(),
            name.as_str(),
            "load",
            true,
            None,
            expires,
        )
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
        tokens.push(secret);
    }
    let app = carina::app::Application::build(config, carina::app::Role::Server).await?;
    let addr = app.local_addr().context("no listening address")?;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(app.run_until(async {
        let _ = stopped.await;
    }));
    let base = format!("http://{addr}/api/v1/jobs/{}", job.id);
    let deadline = Instant::now() + Duration::from_secs_f64(load.seconds);
    let started = Instant::now();
    let mut tasks = Vec::new();
    for (n, token) in tokens.iter().enumerate() {
        let client = reqwest::Client::builder()
            .default_headers({
                let mut h = reqwest::header::HeaderMap::new();
                h.insert("authorization", format!("Bearer {token}").parse()?);
                h
            })
            .build()?;
        let base = base.clone();
        let frames = load.frames;
        tasks.push(tokio::spawn(async move {
            reviewer(client, base, frames, n as u64, deadline).await
        }));
    }
    let mut seen = Vec::new();
    for t in tasks {
        seen.push(t.await??);
    }
    let elapsed = started.elapsed().as_secs_f64();

    // Every acknowledged label stored once: each rater's current version of a field is the count of its writes,
    // and its history runs 1..=that count.
    let mut checked_fields = 0;
    let mut lost_or_duplicated = 0;
    let check = reqwest::Client::new();
    for (token, seen) in tokens.iter().zip(&seen) {
        let labels: Vec<Value> = check
            .get(format!("{base}/labels"))
            .bearer_auth(token)
            .send()
            .await?
            .json()
            .await?;
        let stored: BTreeMap<(usize, String), i64> = labels
            .iter()
            .map(|l| {
                (
                    (
                        l["frame"].as_u64().unwrap_or(0) as usize,
                        l["field"].as_str().unwrap_or("").to_owned(),
                    ),
                    l["version"].as_i64().unwrap_or(0),
                )
            })
            .collect();
        for ((frame, field), count) in &seen.acknowledged {
            checked_fields += 1;
            if stored.get(&(*frame, (*field).to_owned())) != Some(count) {
                lost_or_duplicated += 1;
            }
        }
        if stored.len() != seen.acknowledged.len() {
            lost_or_duplicated += stored.len().abs_diff(seen.acknowledged.len());
        }
    }
    let history: Vec<Value> = {
        let (frame, field) = seen[0]
            .acknowledged
            .keys()
            .next()
            .copied()
            .unwrap_or((0, "top"));
        check
            .get(format!("{base}/labels/{frame}/{field}/history"))
            .bearer_auth(&tokens[0])
            .send()
            .await?
            .json()
            .await?
    };
    let _ = stop.send(());
    let _ = server.await;

    let mut figures = serde_json::Map::new();
    let mut total = 0;
    for kind in ["poses", "labels", "label"] {
        let mut all: Vec<f64> = seen
            .iter()
            .flat_map(|s| s.latency.get(kind).cloned().unwrap_or_default())
            .collect();
        all.sort_by(f64::total_cmp);
        total += all.len();
        figures.insert(
            kind.into(),
            json!({ "requests": all.len(), "per_second": all.len() as f64 / elapsed,
                    "p50_ms": percentile(&all, 0.5), "p99_ms": percentile(&all, 0.99), "max_ms": all.last() }),
        );
    }
    let server_errors: usize = seen.iter().map(|s| s.server_errors).sum();
    let mut refusals: BTreeMap<u16, usize> = BTreeMap::new();
    for s in &seen {
        for (status, n) in &s.other_refusals {
            *refusals.entry(*status).or_default() += n;
        }
    }
    let acknowledged: i64 = seen.iter().flat_map(|s| s.acknowledged.values()).sum();
    let report = json!({
        "benchmark": "review",
        "backend": backend,
        "reviewers": load.reviewers,
        "seconds": elapsed,
        "frames": load.frames,
        "requests": total,
        "requests_per_second": total as f64 / elapsed,
        "by_kind": figures,
        "labels_acknowledged": acknowledged,
        "fields_checked": checked_fields,
        "lost_or_duplicated": lost_or_duplicated,
        "history_versions_of_one_field": history.iter().map(|h| h["version"].clone()).collect::<Vec<_>>(),
        "server_errors": server_errors,
        "refusals_by_status": refusals,
        "first_refusal": seen.iter().find_map(|s| s.first_refusal.clone()),
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    if server_errors > 0 || lost_or_duplicated > 0 {
        bail!("{server_errors} server errors, {lost_or_duplicated} labels lost or duplicated");
    }
    Ok(())
}

/// One reviewer until `deadline`: a page of poses around a frame, their own labels now and then, and a label
/// of one of the page's fields, edited against the version they last saw.
async fn reviewer(
    client: reqwest::Client,
    base: String,
    frames: usize,
    seed: u64,
    deadline: Instant,
) -> anyhow::Result<Seen> {
    let mut seen = Seen::default();
    let mut x = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut next = move |n: usize| {
        x = x
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((x >> 33) % n as u64) as usize
    };
    let mut versions: BTreeMap<(usize, &'static str), i64> = BTreeMap::new();
    let mut round = 0usize;
    while Instant::now() < deadline {
        round += 1;
        let from = next(frames.saturating_sub(25).max(1));
        let t = Instant::now();
        let r = client
            .get(format!("{base}/poses?from={from}&to={}", from + 25))
            .send()
            .await?;
        note(&mut seen, "poses", t, r.status().as_u16());
        r.bytes().await?;
        if round.is_multiple_of(5) {
            let t = Instant::now();
            let r = client.get(format!("{base}/labels")).send().await?;
            note(&mut seen, "labels", t, r.status().as_u16());
            r.bytes().await?;
        }
        let frame = from + next(25);
        let field: &'static str = if next(2) == 0 { "top" } else { "bottom" };
        let version = versions.get(&(frame, field)).copied().unwrap_or(0);
        let body = if next(3) == 0 {
            json!({ "mode": "f", "verdict": "correct", "roll_deg": (next(60) as f64) - 30.0 })
        } else {
            json!({ "mode": "f", "verdict": "accept" })
        };
        let t = Instant::now();
        let request = client.put(format!("{base}/labels/{frame}/{field}"));
        // A first label says the rater had none; an edit names the version it was made against.
        let request = if version == 0 {
            request.header("if-none-match", "*")
        } else {
            request.header("if-match", format!("\"v{version}\""))
        };
        let r = request.json(&body).send().await?;
        let status = r.status().as_u16();
        note(&mut seen, "label", t, status);
        if status == 200 {
            let label: Value = r.json().await?;
            let stored = label["version"].as_i64().unwrap_or(-1);
            versions.insert((frame, field), stored);
            *seen.acknowledged.entry((frame, field)).or_default() += 1;
        } else {
            let text = r.text().await?;
            if seen.first_refusal.is_none() {
                seen.first_refusal = Some(format!("{status}: {text}"));
            }
        }
    }
    Ok(seen)
}

fn note(seen: &mut Seen, kind: &'static str, started: Instant, status: u16) {
    seen.latency
        .entry(kind)
        .or_default()
        .push(started.elapsed().as_secs_f64() * 1000.0);
    if status >= 500 {
        seen.server_errors += 1;
    } else if status >= 300 {
        *seen.other_refusals.entry(status).or_default() += 1;
    }
}
