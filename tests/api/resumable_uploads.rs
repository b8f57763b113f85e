//! Resumable uploads by tus 1.0, spoken by hand: discovery, creation with its metadata, appending in parts,
//! an offset that is not the upload's refused, a request broken off mid-way keeping what arrived, resuming from
//! HEAD's offset, the last byte making the asset (read as its kind, content byte for byte), a file refused as
//! its kind ending the upload, termination.

use carina::api::bodies::{Asset, ResumableUpload};

use crate::common::{
    assert_invalid, assert_problem, shared, spawn_app, Backend, TestApp, SMALL_CT,
};

crate::on_both_backends! { a_file_is_uploaded_in_parts_broken_off_and_resumed }

fn b64(text: &str) -> String {
    use base64::Engine;
    base64::engine::general_purpose::STANDARD.encode(text)
}

async fn create(app: &TestApp, session: &str, length: usize, metadata: &str) -> reqwest::Response {
    app.client
        .post(app.url(&format!("/api/v1/sessions/{session}/uploads")))
        .header("tus-resumable", "1.0.0")
        .header("upload-length", length.to_string())
        .header("upload-metadata", metadata)
        .send()
        .await
        .unwrap()
}

async fn patch(
    app: &TestApp,
    location: &str,
    offset: usize,
    body: reqwest::Body,
) -> reqwest::Response {
    app.client
        .patch(app.url(location))
        .header("tus-resumable", "1.0.0")
        .header("upload-offset", offset.to_string())
        .header("content-type", "application/offset+octet-stream")
        .body(body)
        .send()
        .await
        .unwrap()
}

async fn offset_of(app: &TestApp, location: &str) -> reqwest::Response {
    app.client
        .head(app.url(location))
        .header("tus-resumable", "1.0.0")
        .send()
        .await
        .unwrap()
}

fn header(r: &reqwest::Response, name: &str) -> String {
    r.headers()
        .get(name)
        .map(|v| v.to_str().unwrap().to_owned())
        .unwrap_or_default()
}

async fn a_file_is_uploaded_in_parts_broken_off_and_resumed(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let discovered = app
        .client
        .request(
            reqwest::Method::OPTIONS,
            app.url(&format!("/api/v1/sessions/{session}/uploads")),
        )
        .send()
        .await
        .unwrap();
    assert_eq!(discovered.status(), 204);
    assert_eq!(header(&discovered, "tus-version"), "1.0.0");
    assert!(header(&discovered, "tus-extension").contains("creation"));

    let file = shared(SMALL_CT);
    let metadata = format!(
        "filename {},kind {},filetype {}",
        b64("chest.nii.gz"),
        b64("ct_volume"),
        b64("application/gzip")
    );
    // Another version of the protocol, a missing name, and more than the server takes are refused.
    let old = app
        .client
        .post(app.url(&format!("/api/v1/sessions/{session}/uploads")))
        .header("tus-resumable", "0.2.2")
        .header("upload-length", "10")
        .send()
        .await
        .unwrap();
    assert_eq!(header(&old, "tus-version"), "1.0.0");
    assert_problem(old, 412, "tus_version").await;
    assert_invalid(
        create(&app, &session, 10, &format!("kind {}", b64("ct_volume"))).await,
        "upload-metadata",
    )
    .await;
    assert_problem(
        create(&app, &session, usize::MAX / 2, &metadata).await,
        413,
        "payload_too_large",
    )
    .await;

    let created = create(&app, &session, file.len(), &metadata).await;
    assert_eq!(created.status(), 201);
    assert_eq!(header(&created, "tus-resumable"), "1.0.0");
    assert!(!header(&created, "upload-expires").is_empty());
    let location = header(&created, "location");
    assert!(
        location.starts_with(&format!("/api/v1/sessions/{session}/uploads/")),
        "{location}"
    );

    let third = file.len() / 3;
    let first = patch(&app, &location, 0, file[..third].to_vec().into()).await;
    assert_eq!(first.status(), 204);
    assert_eq!(header(&first, "upload-offset"), third.to_string());
    let wrong = patch(&app, &location, 0, file[third..].to_vec().into()).await;
    assert_problem(wrong, 409, "upload_offset").await;

    // A request that breaks off after a chunk: what arrived is kept, and HEAD says how much.
    let sent = file[third..2 * third].to_vec();
    let chunks = futures::StreamExt::then(futures::stream::iter([true, false]), move |first| {
        let sent = sent.clone();
        async move {
            if first {
                Ok(sent)
            } else {
                // The chunk has gone out; then the network goes.
                tokio::time::sleep(std::time::Duration::from_millis(300)).await;
                Err(std::io::Error::other("the network went"))
            }
        }
    });
    let _ = app
        .client
        .patch(app.url(&location))
        .header("tus-resumable", "1.0.0")
        .header("upload-offset", third.to_string())
        .header("content-type", "application/offset+octet-stream")
        .body(reqwest::Body::wrap_stream(chunks))
        .send()
        .await;
    let mut at: usize = 0;
    for _ in 0..50 {
        let head = offset_of(&app, &location).await;
        assert_eq!(head.status(), 200);
        assert_eq!(header(&head, "upload-length"), file.len().to_string());
        at = header(&head, "upload-offset").parse().unwrap();
        if at > third {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    assert!(
        at > third && at <= 2 * third,
        "kept what arrived before the break: {at}"
    );
    let last = patch(&app, &location, at, file[at..].to_vec().into()).await;
    assert_eq!(
        last.status(),
        204,
        "{}",
        last.text().await.unwrap_or_default()
    );
    let last = patch(&app, &location, file.len(), Vec::new().into()).await;
    assert_eq!(last.status(), 204);
    let asset_id = header(&last, "carina-asset-id");
    let upload: ResumableUpload = app.get_as(&location).await;
    assert_eq!(
        upload.asset_id.map(|a| a.to_string()),
        Some(asset_id.clone())
    );
    assert_eq!(upload.received, file.len() as u64);
    let asset: Asset = app.get_as(&format!("/api/v1/assets/{asset_id}")).await;
    assert_eq!(asset.file_name.as_str(), "chest.nii.gz");
    assert_eq!(
        asset.metadata["format"]["dims"],
        serde_json::json!([122, 101, 30])
    );
    let content = app
        .get(&format!("/api/v1/assets/{asset_id}/content"))
        .await
        .bytes()
        .await
        .unwrap();
    assert!(content.as_ref() == file.as_slice(), "byte for byte");
    assert!(
        crate::common::files_under(
            &app.data_dir
                .path()
                .join(format!("blobs/uploads/{}", upload.id))
        )
        .is_empty(),
        "the parts go once the asset is stored"
    );

    // A CT that is not one: the last byte's request is refused, and the upload is gone.
    let junk = b"not a volume at all".to_vec();
    let created = create(&app, &session, junk.len(), &metadata).await;
    let location = header(&created, "location");
    assert_problem(
        patch(&app, &location, 0, junk.into()).await,
        422,
        "unreadable_file",
    )
    .await;
    assert_eq!(offset_of(&app, &location).await.status(), 404);

    // Given up: gone, with what it had received.
    let created = create(&app, &session, 100, &metadata).await;
    let location = header(&created, "location");
    assert_eq!(
        patch(&app, &location, 0, vec![1u8; 40].into())
            .await
            .status(),
        204
    );
    let ended = app
        .client
        .delete(app.url(&location))
        .header("tus-resumable", "1.0.0")
        .send()
        .await
        .unwrap();
    assert_eq!(ended.status(), 204);
    assert_eq!(offset_of(&app, &location).await.status(), 404);
    let assets: Vec<Asset> = app.assets(&session, "").await;
    assert_eq!(assets.len(), 1, "only the finished upload became an asset");
    app.stop().await;
}
