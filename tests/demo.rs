//! `carina demo`'s ingest of the phantom: every file becomes an asset of the project "Phantom", read by
//! content like an upload; a second start changes nothing; an interrupted ingest is done again, not doubled.

mod common;

use carina::cli::demo;
use carina::store::{MetadataStore, Page};
use common::{test_config, Backend, TestDatabase};

on_both_backends!(the_demo_phantom_is_ingested_once_and_completely);

async fn the_demo_phantom_is_ingested_once_and_completely(backend: Backend) {
    let data_dir = tempfile::tempdir().unwrap();
    let database = TestDatabase::for_backend(backend).await;
    let config = test_config(data_dir.path(), database.as_ref().map(|d| d.url.as_str()));
    // A short phantom in the demo's place, so that the demo does not generate its own.
    let dir = demo::phantom_dir(&config);
    let options = carina_core::phantom::Options {
        max_frames: Some(8),
        ..Default::default()
    };
    tokio::task::block_in_place(|| {
        carina_core::phantom::generate(
            demo::SEED,
            carina_core::phantom::Preset::Demo,
            &dir,
            &options,
            &carina_core::progress::Progress::none(),
        )
    })
    .unwrap();
    assert_eq!(
        tokio::task::block_in_place(|| demo::ensure_generated(&config)).unwrap(),
        dir
    );

    let (store, blobs) = carina::app::open_stores(&config).await.unwrap();
    // An ingest interrupted before its end leaves a project without "ingest complete": it is redone.
    store
        .create_project(carina::store::NewProject {
            name: carina::domain::Name::parse("Phantom").unwrap(),
            description: carina::domain::Description::parse("(ingesting)").unwrap(),
            created_by: carina::domain::UserName::anonymous(),
            owner: None,
        })
        .await
        .unwrap();
    for _ in 0..2 {
        demo::ensure_ingested(&*store, &blobs, &dir).await.unwrap();
    }
    let projects = store
        .list_projects(&carina::store::Reach::All, &Page::first(100))
        .await
        .unwrap();
    let phantom: Vec<_> = projects
        .iter()
        .filter(|p| p.name.as_str() == "Phantom")
        .collect();
    assert_eq!(phantom.len(), 1, "one project, not two");
    let project = phantom[0].id;
    let subjects = store
        .list_subjects(project, &Page::first(10))
        .await
        .unwrap();
    let subject = subjects[0].id;
    let sessions = store
        .list_sessions(subject, &Page::first(10))
        .await
        .unwrap();
    let session = sessions[0].id;
    let assets = store
        .list_assets(session, None, &Page::first(100))
        .await
        .unwrap();
    assert_eq!(assets.len(), 17);
    let kinds = |kind: &str| assets.iter().filter(|a| a.kind == kind).count();
    assert_eq!(
        (
            kinds("ct_volume"),
            kinds("video"),
            kinds("tracking_log"),
            kinds("camera_calibration")
        ),
        (6, 1, 3, 1)
    );
    for asset in &assets {
        let kind = asset.kind.to_string();
        if kind == "ct_volume" || kind == "tracking_log" || kind == "video" {
            assert_eq!(
                asset.metadata["format"]["kind"],
                kind.as_str(),
                "{}",
                asset.file_name
            );
        }
    }

    // The demo makes its account once and says how to log in: a one-time link each start, and the password
    // on the first only.
    let url = "http://127.0.0.1:8080/";
    let first = demo::ensure_demo_user(store.as_ref(), url).await.unwrap();
    let password = first
        .split("with the password ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .unwrap_or_else(|| panic!("{first}"));
    let ticket = |said: &str| {
        said.split("login.html#ticket=")
            .nth(1)
            .and_then(|rest| rest.split(' ').next())
            .unwrap_or_else(|| panic!("no one-time link in {said}"))
            .to_owned()
    };
    assert!(
        first.contains(&format!("opening {url}login.html#ticket=")),
        "{first}"
    );
    let again = demo::ensure_demo_user(store.as_ref(), url).await.unwrap();
    // The account owns the demo's project, once however often the demo starts.
    for _ in 0..2 {
        demo::ensure_demo_owner(&store).await.unwrap();
    }
    let members = carina::store::MembershipStore::members(store.as_ref(), project)
        .await
        .unwrap();
    assert_eq!(members.len(), 1);
    assert_eq!(
        (members[0].user.name.as_str(), members[0].role),
        ("demo", carina::domain::ProjectRole::Owner)
    );
    assert!(!again.contains(password), "{again}");
    assert_ne!(
        ticket(&first),
        ticket(&again),
        "each start has its own link"
    );
    let started = carina::services::accounts::log_in(store.as_ref(), "demo", password, 0, 1000)
        .await
        .unwrap();
    assert!(started.user.is_admin);
    let now = chrono::Utc::now().timestamp_millis();
    let by_link =
        carina::services::accounts::log_in_with_ticket(store.as_ref(), &ticket(&again), now, 1000)
            .await
            .unwrap();
    assert_eq!(by_link.user.name.as_str(), "demo");
    assert!(
        carina::services::accounts::log_in_with_ticket(store.as_ref(), &ticket(&again), now, 1000)
            .await
            .is_err(),
        "a one-time link works once"
    );
    let later = now + carina::services::accounts::TICKET_MS + 1;
    assert!(
        carina::services::accounts::log_in_with_ticket(
            store.as_ref(),
            &ticket(&first),
            later,
            1000
        )
        .await
        .is_err(),
        "a one-time link expires"
    );

    // The demo builds the airway motion model over the six phases: one job, however often it starts.
    for _ in 0..2 {
        demo::ensure_model_job(&store).await.unwrap();
    }
    use carina::store::{JobFilter, JobQueue};
    let filter = JobFilter {
        session_id: Some(session),
        state: None,
        reach: carina::store::Reach::All,
    };
    let jobs = store.list_jobs(&filter, &Page::first(10)).await.unwrap();
    assert_eq!(jobs.len(), 1);
    assert_eq!(
        jobs[0].kind.as_str(),
        carina::jobs::kinds::BUILD_AIRWAY_MODEL
    );
    let job_id = jobs[0].id;
    let app = carina::app::Application::build(config.clone(), carina::app::Role::Worker)
        .await
        .unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let worker = tokio::spawn(app.run_until(async {
        let _ = stopped.await;
    }));
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(600);
    let job = loop {
        let job = store.get_job(job_id).await.unwrap();
        if job.state.is_terminal() || std::time::Instant::now() > deadline {
            break job;
        }
        tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    };
    assert_eq!(job.state.as_str(), "succeeded", "{:?}", job.error);
    // Then the video tracked over the model (registered in modes b–e, fused in f): one job, however often the
    // demo starts.
    for _ in 0..2 {
        assert!(demo::ensure_track_job(&store).await.unwrap());
    }
    let jobs = store.list_jobs(&filter, &Page::first(10)).await.unwrap();
    let tracks: Vec<_> = jobs
        .iter()
        .filter(|j| j.kind.as_str() == carina::jobs::kinds::TRACK_VIDEO)
        .collect();
    assert_eq!(tracks.len(), 1);
    // The video, its calibration, the two EM logs, the fiducials, the shape model (two files) and a CT phase.
    assert_eq!(tracks[0].input_asset_ids.len(), 8);
    let track_id = tracks[0].id;
    let track = loop {
        let job = store.get_job(track_id).await.unwrap();
        if job.state.is_terminal() || std::time::Instant::now() > deadline {
            break job;
        }
        tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    };
    let _ = stop.send(());
    worker.await.unwrap().unwrap();
    assert_eq!(track.state.as_str(), "succeeded", "{:?}", track.error);
    // Every field of the demo's frames, each with the registration's four modes and the tracker's three: every
    // pose is in the database, the track's with its spread.
    let result = track.result.clone().unwrap();
    let fields = result["fields"].as_u64().unwrap() as usize;
    assert!(fields >= 2, "{result}");
    let poses = store
        .job_poses(track_id, 0..100_000, None, 100_000)
        .await
        .unwrap();
    let of = |mode: &str| poses.iter().filter(|p| p.mode.name() == mode).count();
    for mode in ["b", "c", "d", "e", "f_product", "em_smoother"] {
        assert_eq!(of(mode), fields, "{mode}");
    }
    let fused: Vec<_> = poses.iter().filter(|p| p.mode.name() == "f").collect();
    assert!(!fused.is_empty() && fused.len() <= fields);
    assert!(fused.iter().all(|p| p.camera_to_ct.is_some()
        && p.spread.as_ref().is_some_and(|s| s.position_mm.is_finite())));
    let result = job.result.clone().unwrap();
    assert!(
        result["modes"][0]["explained"].as_f64().unwrap() >= 0.9,
        "{result}"
    );
    assert_eq!(result["correspondence"]["branches_dropped"], 0);
    let outputs: Vec<String> = store
        .list_assets(session, None, &Page::first(200))
        .await
        .unwrap()
        .into_iter()
        .filter(|a| a.produced_by_job == Some(jobs[0].id))
        .map(|a| a.file_name.to_string())
        .collect();
    for name in [
        "shape_model.json",
        "deformation.bin",
        "reference_mesh.ply",
        "report.json",
        "phase-0-mesh.stl",
        "phase-5-mask.nii.gz",
    ] {
        assert!(
            outputs.iter().any(|o| o == name),
            "{name} not among {outputs:?}"
        );
    }
}
