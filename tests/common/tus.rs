//! A tus 1.0 client for the crash and scale-out tests: create an upload, append at an offset (a body sent at once
//! or streamed in as the test feeds it), ask where it stands.

pub struct TusUpload {
    client: reqwest::Client,
    /// The upload's path, `/api/v1/uploads/<id>`, the same on every server sharing the catalogue.
    pub location: String,
}

impl TusUpload {
    /// Creates an upload of `length` bytes in `session` through the server at `base`.
    pub async fn create(
        client: &reqwest::Client,
        base: &str,
        session: &str,
        length: usize,
        metadata: &str,
    ) -> Self {
        let created = client
            .post(format!("{base}/api/v1/sessions/{session}/uploads"))
            .header("tus-resumable", "1.0.0")
            .header("upload-length", length.to_string())
            .header("upload-metadata", metadata)
            .send()
            .await
            .unwrap();
        assert_eq!(created.status(), 201, "{:?}", created.text().await);
        Self {
            client: client.clone(),
            location: created.headers()["location"].to_str().unwrap().to_owned(),
        }
    }

    /// PATCH at `offset` through the server at `base`.
    pub fn patch(
        &self,
        base: &str,
        offset: usize,
        body: reqwest::Body,
    ) -> impl std::future::Future<Output = reqwest::Result<reqwest::Response>> + Send + 'static
    {
        self.client
            .patch(format!("{base}{}", self.location))
            .header("tus-resumable", "1.0.0")
            .header("upload-offset", offset.to_string())
            .header("content-type", "application/offset+octet-stream")
            .body(body)
            .send()
    }

    /// The offset the server at `base` answers to HEAD.
    pub async fn offset(&self, base: &str) -> usize {
        let head = self
            .client
            .head(format!("{base}{}", self.location))
            .header("tus-resumable", "1.0.0")
            .send()
            .await
            .unwrap();
        assert_eq!(head.status(), 200);
        head.headers()["upload-offset"]
            .to_str()
            .unwrap()
            .parse()
            .unwrap()
    }
}

/// A request body the test feeds chunk by chunk through `rx` (and breaks off by dropping its sender).
pub fn streamed_body(
    mut rx: tokio::sync::mpsc::Receiver<Result<Vec<u8>, std::io::Error>>,
) -> reqwest::Body {
    reqwest::Body::wrap_stream(futures::stream::poll_fn(move |cx| rx.poll_recv(cx)))
}
