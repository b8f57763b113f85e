//! DICOM de-identified on ingest, over HTTP: the real JPEG 2000 series and a GE slice from `../shared/data`,
//! uploaded under names that are the patient's, are stored de-identified (nothing the profile names left, the
//! pixels and geometry as they were, the subject's pseudonym as the patient), the same in every upload to the
//! project; burned-in text and a label that names the patient are refused and leave nothing stored.

use std::io::Write;

use dicom_dictionary_std::tags;
use serde_json::json;

use crate::common::{assert_problem, read_as, shared, spawn_app, spawn_app_with, Backend, TestApp};

crate::on_both_backends! { dicom_is_deidentified_on_ingest }

fn series_zip() -> Vec<u8> {
    let dir = "ct/totalseg_example_ct_dicom";
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data")
        .join(dir);
    let mut names: Vec<String> = std::fs::read_dir(&root)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    for name in names {
        zip.start_file(
            format!("DOE_JANE/{name}"),
            zip::write::SimpleFileOptions::default(),
        )
        .unwrap();
        zip.write_all(&shared(&format!("{dir}/{name}"))).unwrap();
    }
    zip.finish().unwrap().into_inner()
}

fn members(bytes: &[u8]) -> Vec<Vec<u8>> {
    let mut archive = zip::ZipArchive::new(std::io::Cursor::new(bytes)).unwrap();
    (0..archive.len())
        .map(|n| {
            let mut data = Vec::new();
            std::io::Read::read_to_end(&mut archive.by_index(n).unwrap(), &mut data).unwrap();
            data
        })
        .collect()
}

fn parse(bytes: &[u8]) -> dicom_object::DefaultDicomObject {
    dicom_object::OpenFileOptions::new()
        .from_reader(std::io::Cursor::new(bytes))
        .unwrap()
}

fn text(object: &dicom_object::InMemDicomObject, tag: dicom_core::Tag) -> String {
    object
        .element(tag)
        .map(|e| e.to_str().unwrap().trim_end_matches(['\0', ' ']).to_owned())
        .unwrap_or_default()
}

async fn content(app: &TestApp, asset: &str) -> Vec<u8> {
    let response = app.get(&format!("/api/v1/assets/{asset}/content")).await;
    assert_eq!(response.status(), 200);
    response.bytes().await.unwrap().to_vec()
}

/// A session of a subject labelled `label` in a project of its own.
async fn session_of(app: &TestApp, label: &str) -> (String, String) {
    let project: carina::api::bodies::Project = app
        .post_as(
            "/api/v1/projects",
            json!({ "name": format!("P {}", uuid::Uuid::new_v4()) }),
            201,
        )
        .await;
    let session = session_in(app, &project.id.to_string(), label).await;
    (project.id.to_string(), session)
}

async fn session_in(app: &TestApp, project: &str, label: &str) -> String {
    let subject: carina::api::bodies::Subject = app
        .post_as(
            &format!("/api/v1/projects/{project}/subjects"),
            json!({ "label": label }),
            201,
        )
        .await;
    let session: carina::api::bodies::Session = app
        .post_as(
            &format!("/api/v1/subjects/{}/sessions", subject.id),
            json!({ "label": "ct" }),
            201,
        )
        .await;
    session.id.to_string()
}

async fn dicom_is_deidentified_on_ingest(backend: Backend) {
    let app = spawn_app(backend).await;
    let upload = series_zip();
    let originals: Vec<_> = members(&upload).iter().map(|m| parse(m)).collect();
    let (project, session) = session_of(&app, "CARINA-0007").await;
    let asset: carina::api::bodies::Asset = read_as(
        app.upload(&session, "ct_volume", "Doe_Jane_chest.zip", upload.clone())
            .await,
        201,
    )
    .await;
    assert_eq!(asset.file_name, "ct-deidentified.zip");
    let meta = &asset.metadata;
    assert!(meta.get("client_file_name").is_none(), "{meta}");
    assert_eq!(meta["deidentification"]["instances"], 20, "{meta}");
    assert_eq!(
        meta["deidentification"]["options"]["dates"], "remove",
        "{meta}"
    );
    assert_eq!(meta["format"]["dims"], json!([512, 512, 20]), "{meta}");
    let listed = serde_json::to_string(&app.assets(&session, "").await).unwrap();
    assert!(
        !listed.contains("Doe") && !listed.contains("DOE"),
        "{listed}"
    );

    let stored = content(&app, &asset.id.to_string()).await;
    assert!(
        !stored.windows(4).any(|w| w == b"DOE_"),
        "the zip's own names are gone"
    );
    let stored_members = members(&stored);
    assert_eq!(stored_members.len(), 20);
    for (before, after) in originals.iter().zip(&stored_members) {
        let after = parse(after);
        assert_eq!(text(&after, tags::PATIENT_NAME), "CARINA-0007");
        assert_eq!(text(&after, tags::PATIENT_ID), "CARINA-0007");
        assert_eq!(text(&after, tags::PATIENT_IDENTITY_REMOVED), "YES");
        let old = before.meta().media_storage_sop_instance_uid();
        assert!(
            !stored.windows(old.len()).any(|w| w == old.as_bytes()),
            "{old} is gone"
        );
        assert!(after
            .meta()
            .media_storage_sop_instance_uid()
            .starts_with("2.25."));
        for tag in [
            tags::STUDY_INSTANCE_UID,
            tags::FRAME_OF_REFERENCE_UID,
            tags::STUDY_DATE,
        ] {
            let was = text(before, tag);
            if !was.is_empty() {
                assert_ne!(text(&after, tag), was, "{tag:?}");
            }
        }
    }
    // Pixels and geometry as they were.
    let limits = carina_core::error::ReadLimits::default();
    let a =
        carina_core::formats::dicom::read_series_bytes("before", upload.clone(), &limits).unwrap();
    let b =
        carina_core::formats::dicom::read_series_bytes("after", stored.clone(), &limits).unwrap();
    assert_eq!(
        (a.volume.dims(), a.volume.spacing(), a.volume.origin()),
        (b.volume.dims(), b.volume.spacing(), b.volume.origin())
    );
    assert_eq!(a.volume.direction(), b.volume.direction());
    assert_eq!(a.volume.value_range(), b.volume.value_range());
    for (x, y, z) in [(0, 0, 0), (256, 256, 10), (300, 100, 19), (511, 511, 19)] {
        assert_eq!(a.volume.value(x, y, z), b.volume.value(x, y, z));
    }

    // The same series again, for the same subject: the same file, byte for byte (its UIDs are the project's).
    let again: carina::api::bodies::Asset = read_as(
        app.upload(&session, "ct_volume", "again.zip", upload.clone())
            .await,
        201,
    )
    .await;
    assert_eq!(again.sha256, asset.sha256);
    // Another subject of the project: the same UIDs, its own pseudonym.
    let other = session_in(&app, &project, "CARINA-0008").await;
    let theirs: carina::api::bodies::Asset = read_as(
        app.upload(&other, "ct_volume", "x.zip", upload.clone())
            .await,
        201,
    )
    .await;
    let theirs = parse(&members(&content(&app, &theirs.id.to_string()).await)[0]);
    let mine = parse(&stored_members[0]);
    assert_eq!(
        text(&theirs, tags::STUDY_INSTANCE_UID),
        text(&mine, tags::STUDY_INSTANCE_UID)
    );
    assert_eq!(text(&theirs, tags::PATIENT_NAME), "CARINA-0008");
    // Another project: other UIDs.
    let (_, elsewhere) = session_of(&app, "CARINA-0009").await;
    let foreign: carina::api::bodies::Asset = read_as(
        app.upload(&elsewhere, "ct_volume", "x.zip", upload.clone())
            .await,
        201,
    )
    .await;
    let foreign = parse(&members(&content(&app, &foreign.id.to_string()).await)[0]);
    assert_ne!(
        foreign.meta().media_storage_sop_instance_uid(),
        mine.meta().media_storage_sop_instance_uid()
    );

    // A slice whose Burned In Annotation is YES, and a subject named as the scan's patient: refused, nothing kept.
    let slice = shared("ct/single/pydicom_CT_small.dcm");
    let mut burned = parse(&slice);
    burned.put(dicom_core::DataElement::new(
        tags::BURNED_IN_ANNOTATION,
        dicom_core::VR::CS,
        dicom_core::PrimitiveValue::from("YES"),
    ));
    let mut burned_bytes = Vec::new();
    burned.write_all(&mut burned_bytes).unwrap();
    let blobs_before = app.blob_files().len();
    let (_, fresh) = session_of(&app, "CARINA-0010").await;
    let problem = assert_problem(
        app.upload(&fresh, "ct_volume", "a.dcm", burned_bytes).await,
        422,
        "burned_in_annotation",
    )
    .await;
    assert!(
        problem.detail.contains("Burned In Annotation"),
        "{problem:?}"
    );
    let patient = text(&parse(&slice), tags::PATIENT_NAME);
    let (_, named) = session_of(&app, &patient.replace('^', " ")).await;
    let problem = assert_problem(
        app.upload(&named, "ct_volume", "a.dcm", slice.clone())
            .await,
        422,
        "identifying_label",
    )
    .await;
    let family = patient.split('^').next().unwrap().to_owned();
    assert!(!problem.detail.contains(&family), "{problem:?}");
    assert!(app.assets(&fresh, "").await.is_empty() && app.assets(&named, "").await.is_empty());
    assert_eq!(
        app.blob_files().len(),
        blobs_before,
        "no blob left by a refusal"
    );
    app.stop().await;

    // A lab that keeps originals has both; one that de-identifies elsewhere stores the file as it came.
    let app = spawn_app_with(backend, |c| c.keep_dicom_originals = true).await;
    let (_, session) = session_of(&app, "CARINA-0011").await;
    let asset: carina::api::bodies::Asset = read_as(
        app.upload(&session, "ct_volume", "slice.dcm", slice.clone())
            .await,
        201,
    )
    .await;
    assert_eq!(asset.metadata["deidentification"]["original_kept"], true);
    let blobs = app.blob_files();
    assert_eq!(blobs.len(), 2, "{blobs:?}");
    let original = crate::common::sha256_hex(&slice);
    assert!(
        blobs
            .iter()
            .any(|p| p.to_string_lossy().contains(&original)),
        "{blobs:?}"
    );
    app.stop().await;

    let app = spawn_app_with(backend, |c| c.deidentify_dicom = false).await;
    let (_, session) = session_of(&app, "CARINA-0012").await;
    let asset: carina::api::bodies::Asset = read_as(
        app.upload(&session, "ct_volume", "slice.dcm", slice.clone())
            .await,
        201,
    )
    .await;
    assert_eq!(content(&app, &asset.id.to_string()).await, slice);
    assert!(asset.metadata.get("deidentification").is_none());
    app.stop().await;
}
