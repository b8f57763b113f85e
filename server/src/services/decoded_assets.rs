//! Decoding a stored asset (a CT volume, a video's frame table, an EM log, a camera calibration) once per
//! content: the slice, frame and sample endpoints and the jobs all come through here, and what was decoded is
//! kept in one cache bounded by the memory budget `decode_cache_mib` (moka: the entries used least are dropped
//! first). Keys are content hashes, so two assets with the same bytes share an entry, and a request that finds
//! a decode under way waits for it rather than starting a second one.

use std::path::PathBuf;
use std::sync::Arc;

use carina_core::camera::CameraCalibration;
use carina_core::em::TrackingLog;
use carina_core::{CtVolume, FormatError};
use moka::future::Cache;

use crate::domain::Sha256;
use crate::store::{Asset, BlobStore};

/// A form an asset is decoded to: how it is decoded (from the blob's bytes, or from its file for ffmpeg), and how
/// it is kept in [`Decoded`].
trait Decodable: Sized + Send + Sync + 'static {
    const FORM: Form;
    fn decode(name: &str, bytes: &[u8], path: &std::path::Path) -> Result<Self, FormatError>;
    fn kept(value: Arc<Self>) -> Decoded;
    fn from_kept(decoded: Decoded) -> Option<Arc<Self>>;
}

/// The forms, each with the reader that makes it: the cache's value and key types and the [`Decodable`] impls.
macro_rules! decoded_forms {
    ($($form:ident($ty:ty): |$name:ident, $bytes:ident, $path:ident| $decode:expr;)*) => {
        /// What the cache holds, by the form it was decoded to.
        #[derive(Clone)]
        enum Decoded {
            $($form(Arc<$ty>),)*
        }

        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        enum Form {
            $($form,)*
        }

        $(impl Decodable for $ty {
            const FORM: Form = Form::$form;
            #[allow(unused_variables)]
            fn decode($name: &str, $bytes: &[u8], $path: &std::path::Path) -> Result<Self, FormatError> {
                $decode
            }
            fn kept(value: Arc<Self>) -> Decoded {
                Decoded::$form(value)
            }
            fn from_kept(decoded: Decoded) -> Option<Arc<Self>> {
                match decoded {
                    Decoded::$form(value) => Some(value),
                    #[allow(unreachable_patterns)]
                    _ => None,
                }
            }
        })*
    };
}

decoded_forms! {
    Volume(CtVolume): |name, bytes, path| {
        Ok(carina_core::formats::read_volume_bytes(name, bytes, &Default::default())?.volume)
    };
    FrameTable(FrameTimes): |name, bytes, path| {
        Ok(FrameTimes(carina_core::video::frame_times(path)?))
    };
    TrackingLog(TrackingLog): |name, bytes, path| carina_core::em::read_tracking_log_bytes(name, bytes);
    Calibration(CameraCalibration): |name, bytes, path| {
        carina_core::camera::read_calibration_bytes(name, bytes)
    };
}

/// The time of each frame of a video, in seconds.
pub struct FrameTimes(pub Vec<f64>);

impl std::ops::Deref for FrameTimes {
    type Target = [f64];
    fn deref(&self) -> &[f64] {
        &self.0
    }
}

impl Decoded {
    /// About how much memory it holds, in KiB (the cache's unit), at least 1.
    fn weight_kib(&self) -> u32 {
        let bytes = match self {
            Self::Volume(v) => match v.voxels() {
                carina_core::volume::Voxels::I16(x) => x.len() * 2,
                carina_core::volume::Voxels::F32(x) => x.len() * 4,
            },
            Self::FrameTable(t) => t.0.len() * 8,
            // A sample is a time, a pose and its status: under 200 bytes.
            Self::TrackingLog(log) => log.tools.iter().map(|t| t.samples.len() * 200).sum(),
            Self::Calibration(_) => 1024,
        };
        (bytes / 1024).clamp(1, u32::MAX as usize) as u32
    }
}

#[derive(Debug, Clone, thiserror::Error)]
pub enum DecodeError {
    /// The stored bytes are not a readable file of the asset's kind.
    #[error(transparent)]
    Unreadable(#[from] FormatError),
    /// The blob could not be read, or (for a video) is not a local file.
    #[error("{0}")]
    Storage(String),
}

/// An entry of another form under a form's key: cannot happen, since the form is part of the key.
fn mismatched() -> DecodeError {
    DecodeError::Storage("the decode cache returned an entry of another form".into())
}

pub struct DecodedAssets {
    cache: Cache<(Sha256, Form), Decoded>,
    blobs: BlobStore,
}

impl DecodedAssets {
    pub fn new(blobs: BlobStore, budget_mib: u64) -> Self {
        let cache = Cache::builder()
            .max_capacity(budget_mib.saturating_mul(1024))
            .weigher(|_, decoded: &Decoded| decoded.weight_kib())
            .build();
        Self { cache, blobs }
    }

    /// Decoded entries kept now, and their weight in KiB (for the metrics).
    pub async fn usage(&self) -> (u64, u64) {
        self.cache.run_pending_tasks().await;
        (self.cache.entry_count(), self.cache.weighted_size())
    }

    async fn get<T: Decodable>(&self, asset: &Asset) -> Result<Arc<T>, DecodeError> {
        let name = asset.file_name.as_str().to_owned();
        let sha256 = asset.sha256.clone();
        let blobs = self.blobs.clone();
        let decoded = self
            .cache
            .try_get_with((asset.sha256.clone(), T::FORM), async move {
                // A video is decoded by ffmpeg from its file; everything else from its bytes.
                let (bytes, path) = if T::FORM == Form::FrameTable {
                    let path = blobs
                        .local_file(&sha256)
                        .await
                        .map_err(|e| DecodeError::Storage(e.to_string()))?;
                    (Vec::new(), path)
                } else {
                    let bytes = blobs
                        .read_all(&sha256)
                        .await
                        .map_err(|e| DecodeError::Storage(e.to_string()))?;
                    (bytes.to_vec(), PathBuf::new())
                };
                tokio::task::spawn_blocking(move || T::decode(&name, &bytes, &path))
                    .await
                    .map_err(|e| DecodeError::Storage(e.to_string()))?
                    .map(|value| T::kept(Arc::new(value)))
                    .map_err(DecodeError::Unreadable)
            })
            .await
            .map_err(|e| (*e).clone())?;
        T::from_kept(decoded).ok_or_else(mismatched)
    }

    /// The CT volume an asset holds.
    pub async fn volume(&self, asset: &Asset) -> Result<Arc<CtVolume>, DecodeError> {
        self.get(asset).await
    }

    /// A video asset's file and the time of each of its frames, in seconds.
    pub async fn frame_table(
        &self,
        asset: &Asset,
    ) -> Result<(PathBuf, Arc<FrameTimes>), DecodeError> {
        let path = self
            .blobs
            .local_file(&asset.sha256)
            .await
            .map_err(|e| DecodeError::Storage(e.to_string()))?;
        Ok((path, self.get(asset).await?))
    }

    /// The EM tracker log an asset holds.
    pub async fn tracking_log(&self, asset: &Asset) -> Result<Arc<TrackingLog>, DecodeError> {
        self.get(asset).await
    }

    /// The camera calibration an asset holds.
    pub async fn calibration(&self, asset: &Asset) -> Result<Arc<CameraCalibration>, DecodeError> {
        self.get(asset).await
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::{AssetId, AssetKind, FileName, MediaType, SessionId, UserName};
    use nalgebra::Matrix3;

    /// A NIfTI of `n` voxels, all `value`, stored as an asset.
    async fn stored_volume(blobs: &BlobStore, n: usize, value: i16) -> Asset {
        let volume = CtVolume::new(
            [n, 1, 1],
            [1.0; 3],
            [0.0; 3],
            Matrix3::identity(),
            carina_core::volume::Voxels::I16(vec![value; n]),
        )
        .unwrap();
        let bytes = carina_core::formats::nifti::encode(&volume);
        asset(blobs, bytes, "ct.nii").await
    }

    async fn asset(blobs: &BlobStore, bytes: Vec<u8>, name: &str) -> Asset {
        let blob = blobs.put_bytes(bytes.into()).await.unwrap();
        Asset {
            id: AssetId::generate(),
            session_id: SessionId::generate(),
            kind: AssetKind::CtVolume,
            file_name: FileName::parse(name).unwrap(),
            media_type: MediaType::octet_stream(),
            size_bytes: blob.size,
            sha256: blob.sha256,
            created_by: UserName::anonymous(),
            created_at: 0,
            metadata: serde_json::json!({}),
            produced_by_job: None,
            version: 1,
            updated_by: UserName::anonymous(),
        }
    }

    /// A blob store in a fresh folder (kept while the folder lives) and a decoder of `budget_mib` over it.
    async fn decoder(budget_mib: u64) -> (tempfile::TempDir, BlobStore, DecodedAssets) {
        let dir = tempfile::tempdir().unwrap();
        let blobs = BlobStore::open_local(dir.path().to_path_buf(), false)
            .await
            .unwrap();
        let decoded = DecodedAssets::new(blobs.clone(), budget_mib);
        (dir, blobs, decoded)
    }

    #[tokio::test]
    async fn a_volume_is_decoded_once_and_the_budget_holds() {
        let (_dir, blobs, decoded) = decoder(1).await;
        // 300 000 int16 voxels: about 586 KiB each, so a 1 MiB budget holds one of them.
        let first = stored_volume(&blobs, 300_000, 7).await;
        let a = decoded.volume(&first).await.unwrap();
        let b = decoded.volume(&first).await.unwrap();
        assert!(Arc::ptr_eq(&a, &b), "the second request decoded again");
        assert_eq!(a.dims(), [300_000, 1, 1]);
        for value in 1..4 {
            let other = stored_volume(&blobs, 300_000, value).await;
            decoded.volume(&other).await.unwrap();
        }
        let (entries, kib) = decoded.usage().await;
        assert!(
            kib <= 1024,
            "{entries} entries weigh {kib} KiB, over the 1024 KiB budget"
        );
        assert!(entries >= 1);
    }

    #[tokio::test]
    async fn unreadable_content_is_an_error_that_names_the_file() {
        let (_dir, blobs, decoded) = decoder(16).await;
        let broken = asset(&blobs, b"not a volume".to_vec(), "broken.nii").await;
        match decoded.volume(&broken).await {
            Err(DecodeError::Unreadable(e)) => {
                assert!(e.to_string().contains("broken.nii"), "{e}")
            }
            Err(e) => panic!("expected unreadable, got {e}"),
            Ok(_) => panic!("a broken file was decoded"),
        }
    }
}
