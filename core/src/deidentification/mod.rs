//! De-identification of DICOM on its way in, by the Basic Application Level Confidentiality Profile of DICOM
//! PS3.15 Annex E with the options a lab chooses: every attribute of Table E.1-1 removed, emptied, replaced by a
//! dummy or, for UIDs, by a UID derived from it under the project's key (the same UID maps to the same new one
//! across uploads, so a series sent twice, or a study sent in parts, still holds together); private attributes
//! removed; the patient named by the subject's pseudonym. Pixel data and geometry are not touched. An image
//! flagged as showing burned-in text is refused: carina does not clean pixels.
//!
//! Written here on `dicom-object` rather than taken from a crate: the Rust anonymisers build on other majors of
//! dicom-rs and implement neither the option columns nor the refusals the profile asks for.

mod dates;
mod instance;
pub mod profile;
mod project_key;

use std::collections::BTreeMap;
use std::io::Write;

use rayon::prelude::*;

pub use dates::shift_date;
pub use project_key::ProjectKey;

use crate::error::{FormatError, ReadLimits};

/// What the lab keeps of what the basic profile would remove (the option columns of Table E.1-1 that carina
/// implements; the "clean" options are not offered, so what they would clean is removed).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProfileOptions {
    /// Retain UIDs Option: the original UIDs stay (linkable to the hospital's PACS).
    pub retain_uids: bool,
    /// Retain Device Identity Option: station name, serial numbers, software versions stay.
    pub retain_device_identity: bool,
    /// Retain Institution Identity Option.
    pub retain_institution_identity: bool,
    /// Retain Patient Characteristics Option: sex, age, size, weight, ethnic group, smoking and pregnancy status.
    pub retain_patient_characteristics: bool,
    /// The Retain Longitudinal Temporal Information options.
    pub dates: DateOption,
}

/// What becomes of dates and times.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DateOption {
    /// The basic profile: removed, emptied or replaced by a dummy.
    #[default]
    Remove,
    /// Retain Longitudinal Temporal Information with Modified Dates: every date moved by the subject's own
    /// number of days (the same for all of one subject's scans, so intervals between them hold), times kept.
    Shift,
    /// Retain Longitudinal Temporal Information with Full Dates.
    Keep,
}

impl ProfileOptions {
    fn retains(&self, retained_by: u8) -> bool {
        use profile::retained_by::*;
        (self.retain_uids && retained_by & UIDS != 0)
            || (self.retain_device_identity && retained_by & DEVICE != 0)
            || (self.retain_institution_identity && retained_by & INSTITUTION != 0)
            || (self.retain_patient_characteristics && retained_by & PATIENT != 0)
            || (self.dates != DateOption::Remove && retained_by & DATES != 0)
    }

    /// The codes of CID 7050 for the profile and its options in use, for De-identification Method Code Sequence.
    fn method_codes(&self) -> Vec<(&'static str, &'static str)> {
        let mut codes = vec![("113100", "Basic Application Confidentiality Profile")];
        match self.dates {
            DateOption::Remove => {}
            DateOption::Keep => codes.push((
                "113106",
                "Retain Longitudinal Temporal Information Full Dates Option",
            )),
            DateOption::Shift => codes.push((
                "113107",
                "Retain Longitudinal Temporal Information Modified Dates Option",
            )),
        }
        if self.retain_patient_characteristics {
            codes.push(("113108", "Retain Patient Characteristics Option"));
        }
        if self.retain_device_identity {
            codes.push(("113109", "Retain Device Identity Option"));
        }
        if self.retain_uids {
            codes.push(("113110", "Retain UIDs Option"));
        }
        if self.retain_institution_identity {
            codes.push(("113112", "Retain Institution Identity Option"));
        }
        codes
    }
}

/// Who the scan is of, as carina knows them: the subject's pseudonym and the days its dates move by.
#[derive(Debug, Clone)]
pub struct Pseudonym {
    /// Written as Patient's Name and Patient ID.
    pub label: String,
    /// Added to every date under [`DateOption::Shift`] (negative: earlier).
    pub date_shift_days: i64,
}

/// Everything one de-identification needs.
#[derive(Debug, Clone)]
pub struct Deidentification<'a> {
    pub options: &'a ProfileOptions,
    pub key: &'a ProjectKey,
    pub pseudonym: &'a Pseudonym,
}

#[derive(Debug, thiserror::Error)]
pub enum DeidentificationError {
    /// Not DICOM, or DICOM that cannot be parsed or written again.
    #[error(transparent)]
    Format(#[from] FormatError),
    /// (0028,0301) Burned In Annotation is YES: the pixels may show who the patient is.
    #[error("{file}: its Burned In Annotation (0028,0301) is YES, so the pixels may show who the patient is; carina does not clean pixel data (the profile's Clean Pixel Data Option), so it refuses the image")]
    BurnedInAnnotation { file: String },
    /// The subject's label is the scan's patient name or ID: it is no pseudonym.
    #[error("{file}: the subject's label is the patient's name or ID in the scan; subject labels must be pseudonyms, so rename the subject and upload again")]
    LabelIdentifies { file: String },
}

/// What was done, by attribute name, without a single value: it goes into the asset's metadata and the logs.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Report {
    /// DICOM instances written.
    pub instances: usize,
    /// Files of a zip that are not DICOM images (a DICOMDIR, a note, a viewer), left out.
    pub files_left_out: usize,
    /// How many times each action was taken, by the attribute's name in Table E.1-1.
    pub attributes: BTreeMap<&'static str, Counts>,
    pub private_attributes_removed: usize,
}

/// Per attribute: how often it was removed, emptied, replaced by a dummy, given a new UID, moved in time.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Counts {
    #[serde(skip_serializing_if = "is_zero")]
    pub removed: usize,
    #[serde(skip_serializing_if = "is_zero")]
    pub emptied: usize,
    #[serde(skip_serializing_if = "is_zero")]
    pub replaced: usize,
    #[serde(skip_serializing_if = "is_zero")]
    pub uid_remapped: usize,
    #[serde(skip_serializing_if = "is_zero")]
    pub date_shifted: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl Report {
    fn merge(&mut self, other: Report) {
        self.instances += other.instances;
        self.files_left_out += other.files_left_out;
        self.private_attributes_removed += other.private_attributes_removed;
        for (name, c) in other.attributes {
            let mine = self.attributes.entry(name).or_default();
            mine.removed += c.removed;
            mine.emptied += c.emptied;
            mine.replaced += c.replaced;
            mine.uid_remapped += c.uid_remapped;
            mine.date_shifted += c.date_shifted;
        }
    }
}

/// One instance written again, with what was done to it.
type Written = (Vec<u8>, Report);

/// The de-identified upload: a DICOM file for a DICOM file, a zip of `IM00001.dcm`… for a zip.
#[derive(Debug)]
pub struct Deidentified {
    pub bytes: Vec<u8>,
    pub is_zip: bool,
    pub report: Report,
}

/// Whether `bytes` hold DICOM that de-identification applies to: a DICOM file, or a zip (whose members are
/// looked at by [`deidentify_upload`]).
pub fn applies_to(bytes: &[u8]) -> bool {
    crate::formats::dicom::sniff(bytes) || bytes.starts_with(b"PK\x03\x04")
}

/// Whether every DICOM instance in `bytes` (a file, or the members of a zip) says it has been de-identified
/// (Patient Identity Removed, (0012,0062), is YES), and there is at least one: a file carina (or another
/// de-identifier) has already processed, which an import keeps byte for byte.
pub fn marked_deidentified(label: &str, bytes: &[u8], limits: &ReadLimits) -> bool {
    let mut members = Vec::new();
    if crate::formats::dicom::unpack_borrowed(label, bytes, limits, &mut |_, data| {
        members.push(data)
    })
    .is_err()
    {
        return false;
    }
    let mut instances = 0;
    for data in &members {
        match crate::formats::dicom::open_bytes(label, data, limits) {
            Ok(Some(object)) => {
                let removed = object
                    .element_opt(dicom_dictionary_std::tags::PATIENT_IDENTITY_REMOVED)
                    .ok()
                    .flatten()
                    .and_then(|e| e.to_str().ok())
                    .is_some_and(|v| v.trim_end_matches(['\0', ' ']).eq_ignore_ascii_case("YES"));
                if !removed {
                    return false;
                }
                instances += 1;
            }
            Ok(None) => {}
            Err(_) => return false,
        }
    }
    instances > 0
}

/// De-identifies a DICOM file or a zip of them. `label` names the upload in errors; members are named by their
/// position, never by their own names (which are often the patient's). A zip that holds no DICOM image is
/// returned as `Ok(None)`: it is someone else's business (PNG frames of a video).
pub fn deidentify_upload(
    label: &str,
    bytes: Vec<u8>,
    how: &Deidentification,
    limits: &ReadLimits,
) -> Result<Option<Deidentified>, DeidentificationError> {
    let is_zip = bytes.starts_with(b"PK\x03\x04");
    let mut members = Vec::new();
    crate::formats::dicom::unpack(label, bytes, limits, &mut |_, data| members.push(data))?;
    let count = members.len();
    let results: Vec<Result<Option<Written>, DeidentificationError>> = members
        .into_par_iter()
        .enumerate()
        .map(|(n, data)| {
            let name = if is_zip {
                format!("{label}, file {} of {count}", n + 1)
            } else {
                label.to_owned()
            };
            instance::deidentify(&name, &data, how, limits)
        })
        .collect();
    let mut report = Report::default();
    let mut written = Vec::new();
    for result in results {
        match result? {
            Some((bytes, r)) => {
                report.merge(r);
                written.push(bytes);
            }
            None => report.files_left_out += 1,
        }
    }
    if written.is_empty() {
        return if is_zip {
            Ok(None)
        } else {
            Err(FormatError::empty(label, "is not a DICOM image").into())
        };
    }
    if !is_zip {
        let bytes = written.pop().expect("one file");
        return Ok(Some(Deidentified {
            bytes,
            is_zip,
            report,
        }));
    }
    Ok(Some(Deidentified {
        bytes: zip_members(label, &written)?,
        is_zip,
        report,
    }))
}

fn zip_members(label: &str, files: &[Vec<u8>]) -> Result<Vec<u8>, FormatError> {
    let failed =
        |e: &dyn std::fmt::Display| FormatError::new(label, format!("cannot be zipped again: {e}"));
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let options = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .large_file(files.iter().any(|f| f.len() as u64 >= u32::MAX as u64));
    for (n, file) in files.iter().enumerate() {
        zip.start_file(format!("IM{:05}.dcm", n + 1), options)
            .map_err(|e| failed(&e))?;
        zip.write_all(file).map_err(|e| failed(&e))?;
    }
    Ok(zip.finish().map_err(|e| failed(&e))?.into_inner())
}
