//! DICOM de-identified on its way in: a CT upload that is DICOM (a file, or a zip of them) is rewritten by
//! `carina_core::deidentification` under the project's key and the subject's pseudonym before it is checked and
//! stored, so that no identifying attribute reaches the blob store, the catalogue or a log. The upload as it
//! came is discarded, or kept beside the asset where the lab's configuration asks for it.

use std::convert::Infallible;

use bytes::Bytes;
use carina_core::deidentification::{
    applies_to, deidentify_upload, Deidentification, ProfileOptions, ProjectKey, Pseudonym,
};
use carina_core::error::ReadLimits;
use serde_json::{json, Value};

use crate::config::Config;
use crate::domain::FileName;
use crate::services::ingest::IngestError;
use crate::store::{BlobStore, MetadataStore, Session, Staged};

/// What the lab's configuration says about DICOM on ingest.
#[derive(Debug, Clone, Default)]
pub struct DicomPolicy {
    /// `None`: DICOM is stored as it comes (de-identified before it reaches carina).
    pub profile: Option<ProfileOptions>,
    pub keep_originals: bool,
    /// Store DICOM whose every instance already says Patient Identity Removed as it is (an import of a bundle
    /// another carina exported, which must arrive byte for byte).
    pub trust_marked: bool,
}

impl DicomPolicy {
    pub fn of_config(config: &Config) -> Self {
        Self {
            profile: config.deidentify_dicom.then_some(config.deidentification),
            keep_originals: config.keep_dicom_originals,
            trust_marked: false,
        }
    }
}

/// A de-identified upload, staged: what becomes the asset, and the upload as it came if it is kept.
pub struct Rewritten {
    pub staged: Staged,
    pub original: Option<Staged>,
    /// A name that says nothing of the patient (an export's file names often do).
    pub file_name: FileName,
    /// What was done, for the asset's metadata: the profile, its options and counts per attribute, no values.
    pub report: Value,
}

/// What became of a staged CT upload.
pub enum Outcome {
    Rewritten(Rewritten),
    /// Not DICOM (NIfTI, MetaImage, NRRD, or a zip without DICOM images): staged as it was.
    NotDicom(Staged),
}

/// De-identifies the staged upload if it is DICOM and the policy says so. On an error the staged upload is discarded.
pub async fn deidentify_staged(
    meta: &dyn MetadataStore,
    blobs: &BlobStore,
    policy: &DicomPolicy,
    session: &Session,
    staged: Staged,
) -> Result<Outcome, IngestError> {
    let Some(options) = &policy.profile else {
        return Ok(Outcome::NotDicom(staged));
    };
    let result = rewrite(meta, blobs, policy, options, session, &staged).await;
    match result {
        Ok(Some((rewritten, file_name, report))) => {
            let original = if policy.keep_originals {
                Some(staged)
            } else {
                blobs.discard(staged).await;
                None
            };
            Ok(Outcome::Rewritten(Rewritten {
                staged: rewritten,
                original,
                file_name,
                report,
            }))
        }
        Ok(None) => Ok(Outcome::NotDicom(staged)),
        Err(e) => {
            blobs.discard(staged).await;
            Err(e)
        }
    }
}

async fn rewrite(
    meta: &dyn MetadataStore,
    blobs: &BlobStore,
    policy: &DicomPolicy,
    options: &ProfileOptions,
    session: &Session,
    staged: &Staged,
) -> Result<Option<(Staged, FileName, Value)>, IngestError> {
    // A NIfTI volume of a few GB is told apart by its first bytes, without reading it into memory.
    if !applies_to(&blobs.staged_head(staged, 132).await?) {
        return Ok(None);
    }
    // One copy of the upload in memory: lent to the check for a mark, then handed to the rewrite (the shared
    // buffer is taken over, not copied, once the check has let it go).
    let bytes = blobs.staged_bytes(staged).await?;
    if policy.trust_marked {
        let lent = bytes.clone();
        let marked = tokio::task::spawn_blocking(move || {
            carina_core::deidentification::marked_deidentified(
                "the upload",
                &lent,
                &ReadLimits::default(),
            )
        })
        .await
        .map_err(|e| IngestError::Internal(e.to_string()))?;
        if marked {
            return Ok(None);
        }
    }
    let key = project_key(meta, session).await?;
    let subject = meta.get_subject(session.subject_id).await?;
    let pseudonym = Pseudonym {
        label: subject.label.as_str().to_owned(),
        date_shift_days: key.date_shift_days(&subject.id.to_string()),
    };
    let options_owned = *options;
    let done = tokio::task::spawn_blocking(move || {
        deidentify_upload(
            "the upload",
            Vec::from(bytes),
            &Deidentification {
                options: &options_owned,
                key: &key,
                pseudonym: &pseudonym,
            },
            &ReadLimits::default(),
        )
    })
    .await
    .map_err(|e| IngestError::Internal(e.to_string()))?
    .map_err(IngestError::Deidentification)?;
    let Some(done) = done else {
        return Ok(None);
    };
    let name = if done.is_zip {
        "ct-deidentified.zip"
    } else {
        "ct-deidentified.dcm"
    };
    let file_name = FileName::parse(name).map_err(|e| IngestError::Internal(e.to_string()))?;
    tracing::info!(
        instances = done.report.instances,
        left_out = done.report.files_left_out,
        "DICOM de-identified"
    );
    let report = json!({
        "profile": "DICOM PS3.15 Basic Application Level Confidentiality Profile",
        "options": options,
        "original_kept": policy.keep_originals,
        "instances": done.report.instances,
        "files_left_out": done.report.files_left_out,
        "private_attributes_removed": done.report.private_attributes_removed,
        "attributes": done.report.attributes,
    });
    let body = Bytes::from(done.bytes);
    let mut stream = futures::stream::iter([Ok::<_, Infallible>(body)]);
    let rewritten = blobs.stage(&mut stream, u64::MAX).await?;
    Ok(Some((rewritten, file_name, report)))
}

/// The project's key, made on its first DICOM upload.
async fn project_key(
    meta: &dyn MetadataStore,
    session: &Session,
) -> Result<ProjectKey, IngestError> {
    use argon2::password_hash::rand_core::{OsRng, RngCore};
    let mut fresh = [0u8; 32];
    OsRng.fill_bytes(&mut fresh);
    let stored = meta
        .project_key(session.project_id, &ProjectKey::from_bytes(fresh).to_hex())
        .await?;
    ProjectKey::from_hex(&stored).ok_or_else(|| {
        IngestError::Internal("the project's de-identification key is corrupt".into())
    })
}
