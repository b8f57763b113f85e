//! Data set versions, bundles and imports over HTTP: a version is an immutable manifest of the selection with
//! every asset's SHA-256; later edits and deletions change neither it nor its bundle; the bundle streams the
//! manifest byte for byte and every file at its path; importing it into another carina gives the same assets,
//! byte for byte, under the same subjects and sessions; a damaged bundle is refused and stores nothing.

use std::collections::BTreeMap;
use std::io::Read;

use carina::api::bodies::{Asset, DatasetVersion, ImportedBundle, Project, Session, Subject};
use serde_json::{json, Value};
use sha2::Digest;

use crate::common::{
    assert_invalid, assert_problem, read_as, spawn_app, spawn_app_with, Backend, TestApp, NDI_LOG,
    OPENCV_CALIBRATION, SMALL_CT,
};

crate::on_both_backends! { a_version_is_exported_and_imported_byte_for_byte }

async fn subject_session(app: &TestApp, project: &str, subject: &str, session: &str) -> String {
    let subject: Subject = app
        .post_as(
            &format!("/api/v1/projects/{project}/subjects"),
            json!({ "label": subject }),
            201,
        )
        .await;
    let session: Session = app
        .post_as(
            &format!("/api/v1/subjects/{}/sessions", subject.id),
            json!({ "label": session }),
            201,
        )
        .await;
    session.id.to_string()
}

/// The tar's files, by path.
fn untar(bytes: &[u8]) -> BTreeMap<String, Vec<u8>> {
    let mut archive = tar::Archive::new(bytes);
    archive
        .entries()
        .unwrap()
        .map(|e| {
            let mut e = e.unwrap();
            let path = e.path().unwrap().to_string_lossy().into_owned();
            let mut data = Vec::new();
            e.read_to_end(&mut data).unwrap();
            (path, data)
        })
        .collect()
}

fn sha(bytes: &[u8]) -> String {
    hex::encode(sha2::Sha256::digest(bytes))
}

async fn bundle(app: &TestApp, project: &str, version: &str) -> Vec<u8> {
    let response = app
        .get(&format!(
            "/api/v1/projects/{project}/versions/{version}/bundle"
        ))
        .await;
    assert_eq!(response.status(), 200);
    assert_eq!(response.headers()["content-type"], "application/x-tar");
    response.bytes().await.unwrap().to_vec()
}

async fn import(app: &TestApp, tar: Vec<u8>) -> reqwest::Response {
    app.client
        .post(app.url("/api/v1/bundles"))
        .header("content-type", "application/x-tar")
        .body(tar)
        .send()
        .await
        .unwrap()
}

async fn a_version_is_exported_and_imported_byte_for_byte(backend: Backend) {
    // The blob collection runs every half second here: a version must hold its blobs against it.
    let app = spawn_app_with(backend, |c| {
        c.gc_interval_hours = 0.5 / 3600.0;
        c.gc_grace_hours = 0.0;
    })
    .await;
    let project: Project = app
        .post_as("/api/v1/projects", json!({ "name": "Airways 2026" }), 201)
        .await;
    let project_id = project.id.to_string();
    let first = subject_session(&app, &project_id, "CARINA-0001", "ct-and-em").await;
    let second = subject_session(&app, &project_id, "CARINA-0002", "bronchoscopy").await;
    let ct = app.upload_shared(&first, "ct_volume", SMALL_CT).await;
    let log = app.upload_shared(&first, "tracking_log", NDI_LOG).await;
    let dicom = app
        .upload_shared(&second, "ct_volume", "ct/single/pydicom_CT_small.dcm")
        .await;
    let calibration = app
        .upload_shared(&second, "camera_calibration", OPENCV_CALIBRATION)
        .await;
    let sources: Vec<&Asset> = vec![&ct, &log, &dicom, &calibration];

    // A selection outside the project, an empty one and a repeated name are refused.
    let stranger = app.session().await;
    let refused = app
        .post_json(
            &format!("/api/v1/projects/{project_id}/versions"),
            json!({ "name": "v1", "sessions": [stranger] }),
        )
        .await;
    assert_invalid(refused, "selection").await;

    let version: DatasetVersion = app
        .post_as(
            &format!("/api/v1/projects/{project_id}/versions"),
            json!({ "name": "release-1", "description": "four files of two subjects" }),
            201,
        )
        .await;
    let again = app
        .post_json(
            &format!("/api/v1/projects/{project_id}/versions"),
            json!({ "name": "release-1" }),
        )
        .await;
    assert_problem(again, 409, "conflict").await;
    let listed: Vec<Value> = version.manifest["assets"].as_array().unwrap().clone();
    assert_eq!(listed.len(), 4);
    for asset in &sources {
        let entry = listed
            .iter()
            .find(|e| e["id"] == asset.id.to_string())
            .expect("in the manifest");
        assert_eq!(entry["sha256"], asset.sha256.as_str());
        assert_eq!(entry["size_bytes"], asset.size_bytes);
        assert_eq!(entry["file_name"], asset.file_name.as_str());
    }
    let only_second: DatasetVersion = app
        .post_as(
            &format!("/api/v1/projects/{project_id}/versions"),
            json!({ "name": "second-only", "sessions": [second], "assets": [log.id] }),
            201,
        )
        .await;
    assert_eq!(only_second.manifest["assets"].as_array().unwrap().len(), 3);

    let tar = bundle(&app, &project_id, &version.id.to_string()).await;
    let files = untar(&tar);
    assert_eq!(
        sha(&files["manifest.json"]),
        version.manifest_sha256.as_str(),
        "the cited digest"
    );
    for entry in &listed {
        let bytes = &files[entry["path"].as_str().unwrap()];
        assert_eq!(sha(bytes), entry["sha256"].as_str().unwrap());
    }
    let audit = String::from_utf8(files["audit.jsonl"].clone()).unwrap();
    assert!(
        audit
            .lines()
            .any(|l| l.contains(&ct.id.to_string()) && l.contains("\"create\"")),
        "{audit}"
    );

    // Later changes alter neither the version nor its bundle: the DICOM's asset is deleted, another added.
    let deleted = app.delete(&format!("/api/v1/assets/{}", dicom.id)).await;
    assert_eq!(deleted.status(), 204);
    app.upload_ok(&first, "notes.txt", b"added later".to_vec())
        .await;
    let throwaway = app
        .upload_ok(&first, "gone.txt", b"collected".to_vec())
        .await;
    assert_eq!(
        app.delete(&format!("/api/v1/assets/{}", throwaway.id))
            .await
            .status(),
        204
    );
    let blob_of = |sha: &str| {
        app.data_dir
            .path()
            .join("blobs/sha256")
            .join(&sha[..2])
            .join(sha)
    };
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    while blob_of(throwaway.sha256.as_str()).exists() {
        assert!(
            std::time::Instant::now() < deadline,
            "the collection did not run"
        );
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
    assert!(
        blob_of(dicom.sha256.as_str()).exists(),
        "the version holds the deleted asset's blob"
    );
    let same: DatasetVersion = app
        .get_as(&format!(
            "/api/v1/projects/{project_id}/versions/{}",
            version.id
        ))
        .await;
    assert_eq!(same.manifest_sha256, version.manifest_sha256);
    assert_eq!(same.manifest, version.manifest);
    assert_eq!(
        bundle(&app, &project_id, &version.id.to_string()).await,
        tar,
        "the same bytes"
    );

    // Into another carina: the same assets, byte for byte, under the same subjects and sessions.
    let other = spawn_app(backend).await;
    let imported: ImportedBundle = read_as(import(&other, tar.clone()).await, 201).await;
    let new_project = imported.project_id.to_string();
    assert_eq!(imported.version.name.as_str(), "release-1");
    assert_eq!(
        imported.version.manifest["imported_from"]["manifest_sha256"],
        version.manifest_sha256.as_str()
    );
    assert_eq!(
        imported.version.manifest["imported_from"]["version_id"],
        version.id.to_string()
    );
    let subjects: carina::api::Listing<Subject> = other
        .get_as(&format!("/api/v1/projects/{new_project}/subjects"))
        .await;
    let mut found = Vec::new();
    for subject in &subjects.items {
        let sessions: carina::api::Listing<Session> = other
            .get_as(&format!("/api/v1/subjects/{}/sessions", subject.id))
            .await;
        for session in &sessions.items {
            for asset in other.assets(&session.id.to_string(), "").await {
                let content = other
                    .get(&format!("/api/v1/assets/{}/content", asset.id))
                    .await;
                let bytes = content.bytes().await.unwrap();
                assert_eq!(sha(&bytes), asset.sha256.as_str());
                found.push((
                    subject.label.as_str().to_owned(),
                    session.label.as_str().to_owned(),
                    asset.kind.as_str().to_owned(),
                    asset.file_name.as_str().to_owned(),
                    asset.sha256.as_str().to_owned(),
                ));
            }
        }
    }
    let mut expected: Vec<_> = listed
        .iter()
        .map(|e| {
            let text = |k: &str| e[k].as_str().unwrap().to_owned();
            (
                text("subject"),
                text("session"),
                text("kind"),
                text("file_name"),
                text("sha256"),
            )
        })
        .collect();
    expected.sort();
    found.sort();
    assert_eq!(found, expected);
    // The DICOM kept its bytes (it says it is de-identified), though the importer de-identifies uploads.
    assert!(found.iter().any(|f| f.4 == dicom.sha256.as_str()));

    // A file that is not what the manifest says, a bundle without its manifest, and a form: refused, no project.
    let projects_before: carina::api::Listing<Project> = other.get_as("/api/v1/projects").await;
    let mut damaged = files.clone();
    let path = listed[0]["path"].as_str().unwrap().to_owned();
    damaged.get_mut(&path).unwrap()[0] ^= 0xFF;
    let problem =
        assert_problem(import(&other, retar(&damaged)).await, 422, "bundle_damaged").await;
    assert!(problem.detail.contains(&path), "{problem:?}");
    let mut headless = files.clone();
    headless.remove("manifest.json");
    assert_problem(
        import(&other, retar(&headless)).await,
        422,
        "bundle_damaged",
    )
    .await;
    let form = other
        .client
        .post(other.url("/api/v1/bundles"))
        .header("content-type", "application/json")
        .body("{}")
        .send()
        .await
        .unwrap();
    assert_problem(form, 415, "unsupported_media_type").await;
    let projects_after: carina::api::Listing<Project> = other.get_as("/api/v1/projects").await;
    assert_eq!(projects_after.items.len(), projects_before.items.len());
    other.stop().await;
    app.stop().await;
}

/// A tar of `files`, manifest first (as carina writes them).
fn retar(files: &BTreeMap<String, Vec<u8>>) -> Vec<u8> {
    let mut builder = tar::Builder::new(Vec::new());
    let mut order: Vec<&String> = files.keys().collect();
    order.sort_by_key(|p| (p.as_str() != "manifest.json", p.as_str()));
    for path in order {
        let data = &files[path];
        let mut header = tar::Header::new_ustar();
        header.set_size(data.len() as u64);
        header.set_mode(0o644);
        header.set_cksum();
        builder
            .append_data(&mut header, path, data.as_slice())
            .unwrap();
    }
    builder.into_inner().unwrap()
}
