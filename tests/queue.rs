//! The job queue's guarantees, checked directly on the store — on SQLite and on PostgreSQL.

mod common;

use std::collections::HashSet;
use std::sync::Arc;
use std::time::Duration;

use carina::domain::{
    AssetId, AssetKind, FileName, JobKind, JobState, MediaType, Sha256, UserName,
};
use carina::store::{
    Finish, Heartbeat, JobQueue, ManualClock, NewAsset, NewJob, SqlStore, StoredBlob,
};
use common::{Backend, TestDatabase};
use serde_json::json;

struct Queue {
    store: Arc<SqlStore>,
    /// The store's time, moved by hand: a lease expires when the test says so, however loaded the machine.
    clock: Arc<ManualClock>,
    session: carina::domain::SessionId,
    _dir: tempfile::TempDir,
    _db: Option<TestDatabase>,
}

async fn queue(backend: Backend) -> Queue {
    let dir = tempfile::tempdir().unwrap();
    let db = TestDatabase::for_backend(backend).await;
    let url = match &db {
        Some(db) => db.url.clone(),
        None => format!("sqlite://{}?mode=rwc", dir.path().join("q.db").display()),
    };
    let clock = Arc::new(ManualClock::starting_now());
    let store = Arc::new(
        SqlStore::connect(&url, 10)
            .await
            .unwrap()
            .with_clock(clock.clone()),
    );
    let (_, session) = common::store_session(store.as_ref(), "Q", &UserName::anonymous()).await;
    Queue {
        store,
        clock,
        session,
        _dir: dir,
        _db: db,
    }
}

impl Queue {
    async fn submit(&self, max_attempts: u32) -> carina::domain::JobId {
        let job = self
            .store
            .submit(NewJob {
                session_id: self.session,
                kind: JobKind::parse(carina::jobs::kinds::VERIFY_ASSETS).unwrap(),
                parameters: json!({}),
                inputs: vec![],
                created_by: UserName::anonymous(),
                max_attempts,
            })
            .await
            .unwrap();
        job.id
    }

    fn output(&self, name: &str) -> NewAsset {
        NewAsset {
            id: AssetId::generate(),
            session_id: self.session,
            kind: AssetKind::Report,
            file_name: FileName::parse(name).unwrap(),
            media_type: MediaType::parse("application/json").unwrap(),
            blob: StoredBlob {
                sha256: Sha256::parse(&"ab".repeat(32)).unwrap(),
                size: 2,
            },
            created_by: UserName::anonymous(),
            metadata: json!({}),
            original: None,
        }
    }
}

on_both_backends!(
    concurrent_workers_never_claim_the_same_job,
    an_expired_lease_is_claimed_again_and_the_stale_worker_is_fenced_off,
    a_job_that_loses_its_last_attempt_fails,
    cancellation_reaches_queued_and_running_jobs,
    a_released_job_runs_again,
    a_crashed_process_on_this_machine_gives_its_job_back_at_once,
);

async fn concurrent_workers_never_claim_the_same_job(backend: Backend) {
    let q = queue(backend).await;
    let mut submitted = HashSet::new();
    for _ in 0..24 {
        submitted.insert(q.submit(3).await);
    }
    let mut tasks = Vec::new();
    for w in 0..4 {
        let store = q.store.clone();
        tasks.push(tokio::spawn(async move {
            let mut mine = Vec::new();
            while let Some((lease, job)) = store.claim(&format!("w{w}"), 60_000).await.unwrap() {
                assert_eq!(lease.attempt, 1);
                assert!(store
                    .finish(
                        &lease,
                        Finish::Succeeded {
                            result: json!({}),
                            outputs: vec![],
                            poses: vec![],
                        }
                    )
                    .await
                    .unwrap());
                mine.push(job.id);
            }
            mine
        }));
    }
    let mut claimed = Vec::new();
    for t in tasks {
        claimed.extend(t.await.unwrap());
    }
    let unique: HashSet<_> = claimed.iter().cloned().collect();
    assert_eq!(claimed.len(), 24, "every job claimed once");
    assert_eq!(unique, submitted);
    let counts = q.store.count_by_state().await.unwrap();
    assert!(counts.contains(&(JobState::Succeeded, 24)), "{counts:?}");
}

async fn an_expired_lease_is_claimed_again_and_the_stale_worker_is_fenced_off(backend: Backend) {
    let q = queue(backend).await;
    let id = q.submit(3).await;
    let (first, _) = q.store.claim("dead-worker", 100).await.unwrap().unwrap();
    assert_eq!(first.attempt, 1);
    assert!(
        q.store.claim("other", 100).await.unwrap().is_none(),
        "the lease is still held"
    );
    q.clock.advance(Duration::from_millis(99));
    assert!(
        q.store.claim("other", 100).await.unwrap().is_none(),
        "the lease is held to its last millisecond"
    );
    q.clock.advance(Duration::from_millis(2));
    let (second, job) = q.store.claim("live-worker", 60_000).await.unwrap().unwrap();
    assert_eq!(second.job_id, id);
    assert_eq!(second.attempt, 2);
    assert_eq!(job.attempt, 2);
    let log = q.store.read_log(id, 0, 10).await.unwrap();
    assert!(
        log.iter().any(|l| l.attempt == 1
            && l.level == "warn"
            && l.message.contains("dead-worker")
            && l.message.contains("stopped answering")),
        "the lost lease is in the job's log: {log:?}"
    );

    assert_eq!(
        q.store
            .heartbeat(&first, 60_000, 0.5, "late", None)
            .await
            .unwrap(),
        Heartbeat::Lost
    );
    let stale = Finish::Succeeded {
        result: json!({ "from": "stale" }),
        outputs: vec![q.output("stale.json")],
        poses: vec![],
    };
    assert!(
        !q.store.finish(&first, stale).await.unwrap(),
        "a stale worker cannot finish"
    );
    assert_eq!(
        q.store
            .heartbeat(&second, 60_000, 0.5, "halfway", Some(9877))
            .await
            .unwrap(),
        Heartbeat::Held {
            cancel_requested: false
        }
    );
    let running = q.store.get_job(id).await.unwrap();
    assert_eq!(running.progress, 0.5);
    assert_eq!(running.stage, "halfway");
    assert_eq!(
        running.live_port,
        Some(9877),
        "the live stream's port is kept"
    );

    let fresh = Finish::Succeeded {
        result: json!({ "from": "fresh" }),
        outputs: vec![q.output("fresh.json")],
        poses: vec![],
    };
    assert!(q.store.finish(&second, fresh).await.unwrap());
    let done = q.store.get_job(id).await.unwrap();
    assert_eq!(done.state, JobState::Succeeded);
    assert_eq!(done.attempt, 2);
    assert_eq!(done.live_port, None, "a finished job streams nothing");
    assert_eq!(done.result, Some(json!({ "from": "fresh" })));
    assert_eq!(
        done.result_asset_ids.len(),
        1,
        "one result, from the live attempt"
    );
    let again = Finish::Succeeded {
        result: json!({}),
        outputs: vec![q.output("twice.json")],
        poses: vec![],
    };
    assert!(
        !q.store.finish(&second, again).await.unwrap(),
        "a job completes once"
    );
    assert_eq!(q.store.get_job(id).await.unwrap().result_asset_ids.len(), 1);
}

async fn a_crashed_process_on_this_machine_gives_its_job_back_at_once(backend: Backend) {
    let q = queue(backend).await;
    let id = q.submit(3).await;
    let me = carina::jobs::WorkerIdentity::of_this_process();
    // A process of this machine that is gone: no process has the largest ids.
    let mine = me.owner(0);
    let host = mine.split(':').next().unwrap();
    let gone = format!("{host}:{}:gone:worker-0", u32::MAX - 1);
    let (lease, _) = q.store.claim(&gone, 60_000).await.unwrap().unwrap();
    let alive = q.submit(3).await;
    let (held, _) = q
        .store
        .claim("carina@elsewhere:1:x:worker-0", 60_000)
        .await
        .unwrap()
        .unwrap();
    assert_eq!(held.job_id, alive);
    carina::jobs::reclaim_outlived_leases(q.store.as_ref(), &me).await;
    let (again, _) = q
        .store
        .claim(&me.owner(0), 60_000)
        .await
        .unwrap()
        .expect("the dead process's job is claimable before its lease would end");
    assert_eq!((again.job_id, again.attempt), (id, 2));
    assert_eq!(lease.attempt, 1);
    assert!(
        q.store.claim(&me.owner(1), 60_000).await.unwrap().is_none(),
        "another machine's live lease is left alone"
    );
    let log = q.store.read_log(id, 0, 10).await.unwrap();
    assert!(
        log.iter()
            .any(|l| l.message.contains("is gone from this machine")),
        "{log:?}"
    );
}

async fn a_job_that_loses_its_last_attempt_fails(backend: Backend) {
    let q = queue(backend).await;
    let id = q.submit(1).await;
    q.store.claim("w", 50).await.unwrap().unwrap();
    q.clock.advance(Duration::from_millis(51));
    assert!(q.store.claim("w2", 50).await.unwrap().is_none());
    let job = q.store.get_job(id).await.unwrap();
    assert_eq!(job.state, JobState::Failed);
    assert!(job.error.unwrap().contains("stopped answering"));
}

async fn cancellation_reaches_queued_and_running_jobs(backend: Backend) {
    let q = queue(backend).await;
    let queued = q.submit(3).await;
    let job = q
        .store
        .request_cancel(queued, &UserName::anonymous())
        .await
        .unwrap();
    assert_eq!(job.state, JobState::Cancelled);
    assert!(
        q.store.claim("w", 60_000).await.unwrap().is_none(),
        "a cancelled job is never claimed"
    );

    let running = q.submit(3).await;
    let (lease, _) = q.store.claim("w", 60_000).await.unwrap().unwrap();
    assert_eq!(
        q.store
            .request_cancel(running, &UserName::anonymous())
            .await
            .unwrap()
            .state,
        JobState::Running
    );
    assert_eq!(
        q.store
            .heartbeat(&lease, 60_000, 0.2, "x", None)
            .await
            .unwrap(),
        Heartbeat::Held {
            cancel_requested: true
        }
    );
    assert!(q.store.finish(&lease, Finish::Cancelled).await.unwrap());
    assert_eq!(
        q.store.get_job(running).await.unwrap().state,
        JobState::Cancelled
    );
}

async fn a_released_job_runs_again(backend: Backend) {
    let q = queue(backend).await;
    let id = q.submit(3).await;
    let (lease, _) = q.store.claim("w", 60_000).await.unwrap().unwrap();
    q.store
        .append_log(id, lease.attempt, "info", "first try")
        .await
        .unwrap();
    assert!(q.store.finish(&lease, Finish::Released).await.unwrap());
    assert_eq!(q.store.get_job(id).await.unwrap().state, JobState::Queued);
    // Graceful restarts, one after another, never use up the job's attempts.
    for _ in 0..5 {
        let (lease, _) = q.store.claim("w", 60_000).await.unwrap().unwrap();
        assert_eq!(lease.attempt, 1);
        assert!(q.store.finish(&lease, Finish::Released).await.unwrap());
    }
    let (again, _) = q.store.claim("w", 60_000).await.unwrap().unwrap();
    assert_eq!(again.attempt, 1, "a release gives its attempt back");
    assert!(q
        .store
        .finish(
            &again,
            Finish::Failed {
                error: "bad input".into()
            }
        )
        .await
        .unwrap());
    let job = q.store.get_job(id).await.unwrap();
    assert_eq!(job.state, JobState::Failed);
    assert_eq!(job.error.as_deref(), Some("bad input"));
    let log = q.store.read_log(id, 0, 10).await.unwrap();
    assert_eq!(log.len(), 1);
    assert_eq!(log[0].attempt, 1);
}
