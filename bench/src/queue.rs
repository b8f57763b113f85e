//! `queue`: job claim + complete throughput on a backend with several worker threads.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

use anyhow::bail;
use serde_json::json;

use crate::support::bar;
use carina::domain::{Description, JobKind, Label, Name, UserName};
use carina::store::{Finish, JobQueue, MetadataStore, NewJob, NewProject, NewSession, NewSubject};

pub async fn queue(
    config: &carina::config::Config,
    jobs: u64,
    threads: usize,
) -> anyhow::Result<()> {
    let (store, _) = carina::app::open_stores(config).await?;
    let name = format!("bench {}", uuid::Uuid::now_v7());
    let project = store
        .create_project(NewProject {
            name: Name::parse(&name)?,
            description: Description::default(),
            created_by: UserName::parse("carina-bench")?,
            owner: None,
        })
        .await?;
    let subject = store
        .create_subject(NewSubject {
            project_id: project.id,
            label: Label::parse("bench")?,
            description: Description::default(),
            created_by: UserName::parse("carina-bench")?,
        })
        .await?;
    let session = store
        .create_session(NewSession {
            subject_id: subject.id,
            label: Label::parse("bench")?,
            acquired_on: None,
            description: Description::default(),
            created_by: UserName::parse("carina-bench")?,
        })
        .await?;
    let session_id = session.id;
    let progress = bar(jobs, "submit");
    let started = Instant::now();
    for _ in 0..jobs {
        store
            .submit(NewJob {
                session_id,
                kind: JobKind::parse("bench-noop")?,
                parameters: json!({}),
                inputs: vec![],
                created_by: UserName::anonymous(),
                max_attempts: 1,
            })
            .await?;
        progress.inc(1);
    }
    progress.finish_and_clear();
    let submit_seconds = started.elapsed().as_secs_f64();

    let done = Arc::new(AtomicU64::new(0));
    let runtime = tokio::runtime::Handle::current();
    let started = Instant::now();
    let workers: Vec<_> = (0..threads)
        .map(|w| {
            let store = store.clone();
            let done = done.clone();
            let runtime = runtime.clone();
            std::thread::spawn(move || -> anyhow::Result<()> {
                let owner = format!("bench-{w}");
                while let Some((lease, _)) = runtime.block_on(store.claim(&owner, 60_000))? {
                    let finished = runtime.block_on(store.finish(
                        &lease,
                        Finish::Succeeded {
                            result: json!({}),
                            outputs: vec![],
                            poses: vec![],
                        },
                    ))?;
                    if !finished {
                        bail!("a lease was lost during the benchmark");
                    }
                    done.fetch_add(1, Ordering::Relaxed);
                }
                Ok(())
            })
        })
        .collect();
    for worker in workers {
        worker
            .join()
            .map_err(|_| anyhow::anyhow!("worker panicked"))??;
    }
    let run_seconds = started.elapsed().as_secs_f64();
    let completed = done.load(Ordering::Relaxed);
    store
        .delete_project(project.id, true, None, &UserName::parse("carina-bench")?)
        .await?;
    let report = json!({
        "benchmark": "queue",
        "backend": store.backend().name(),
        "threads": threads,
        "jobs": completed,
        "submit_per_s": jobs as f64 / submit_seconds,
        "claim_complete_seconds": run_seconds,
        "claim_complete_per_s": completed as f64 / run_seconds,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
