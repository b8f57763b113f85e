//! `carina demo`'s ingest of the phantom: every file becomes an asset of the project "Phantom", read by
//! content like an upload; a second start changes nothing; an interrupted ingest is done again, not doubled.

mod common;

use carina::demo;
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
            &mut |_, _| {},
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
        })
        .await
        .unwrap();
    for _ in 0..2 {
        demo::ensure_ingested(&*store, &blobs, &dir).await.unwrap();
    }
    let projects = store.list_projects(&Page::first(100)).await.unwrap();
    let phantom: Vec<_> = projects.iter().filter(|p| p.name == "Phantom").collect();
    assert_eq!(phantom.len(), 1, "one project, not two");
    let project = carina::domain::ProjectId::parse(&phantom[0].id).unwrap();
    let subjects = store
        .list_subjects(project, &Page::first(10))
        .await
        .unwrap();
    let subject = carina::domain::SubjectId::parse(&subjects[0].id).unwrap();
    let sessions = store
        .list_sessions(subject, &Page::first(10))
        .await
        .unwrap();
    let session = carina::domain::SessionId::parse(&sessions[0].id).unwrap();
    let assets = store
        .list_assets(session, None, &Page::first(100))
        .await
        .unwrap();
    assert_eq!(assets.len(), 17);
    let kinds = |kind: &str| assets.iter().filter(|a| a.kind.to_string() == kind).count();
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
}
