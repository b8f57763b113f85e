//! De-identification against the real DICOM samples in `../shared/data/ct/`: every attribute of PS3.15 Table
//! E.1-1 that a sample holds is gone or replaced, no private attribute is left at any depth, the new UIDs hold
//! the series together, and the pixels and geometry read back exactly as before.

use std::collections::BTreeSet;
use std::io::Write;
use std::path::PathBuf;

use carina_core::deidentification::profile::{Action, BASIC_PROFILE};
use carina_core::deidentification::{
    deidentify_upload, DateOption, Deidentification, DeidentificationError, ProfileOptions,
    ProjectKey, Pseudonym,
};
use carina_core::error::ReadLimits;
use carina_core::formats::dicom;
use dicom_core::header::Header;
use dicom_core::{DataElement, PrimitiveValue, Tag, VR};
use dicom_dictionary_std::tags;
use dicom_object::{InMemDicomObject, OpenFileOptions};

fn sample(relative: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/ct")
        .join(relative)
}

fn series_files() -> Vec<Vec<u8>> {
    let mut paths: Vec<_> = std::fs::read_dir(sample("totalseg_example_ct_dicom"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    paths.sort();
    paths.iter().map(|p| std::fs::read(p).unwrap()).collect()
}

fn zipped(files: &[(String, Vec<u8>)]) -> Vec<u8> {
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    for (name, bytes) in files {
        zip.start_file(name.as_str(), zip::write::SimpleFileOptions::default())
            .unwrap();
        zip.write_all(bytes).unwrap();
    }
    zip.finish().unwrap().into_inner()
}

fn unzipped(bytes: &[u8]) -> Vec<(String, Vec<u8>)> {
    let mut archive = zip::ZipArchive::new(std::io::Cursor::new(bytes)).unwrap();
    (0..archive.len())
        .map(|n| {
            let mut entry = archive.by_index(n).unwrap();
            let mut data = Vec::new();
            std::io::Read::read_to_end(&mut entry, &mut data).unwrap();
            (entry.name().to_owned(), data)
        })
        .collect()
}

fn parse(bytes: &[u8]) -> dicom_object::DefaultDicomObject {
    OpenFileOptions::new()
        .from_reader(std::io::Cursor::new(bytes))
        .unwrap()
}

/// Every (tag, text) at any depth, sequences included.
fn all_values(object: &InMemDicomObject, into: &mut Vec<(Tag, String)>) {
    for element in object.iter() {
        if let Some(items) = element.items() {
            for item in items {
                all_values(item, into);
            }
        } else if let Ok(text) = element.to_str() {
            into.push((element.tag(), text.trim_end_matches(['\0', ' ']).to_owned()));
        }
    }
}

fn all_tags(object: &InMemDicomObject, into: &mut BTreeSet<Tag>) {
    for element in object.iter() {
        into.insert(element.tag());
        for item in element.items().unwrap_or(&[]) {
            all_tags(item, into);
        }
    }
}

fn text(object: &InMemDicomObject, tag: Tag) -> Option<String> {
    object
        .element_opt(tag)
        .ok()
        .flatten()
        .and_then(|e| e.to_str().ok())
        .map(|s| s.trim_end_matches(['\0', ' ']).to_owned())
}

const KEY: [u8; 32] = [0x5A; 32];

fn pseudonym() -> Pseudonym {
    Pseudonym {
        label: "CARINA-0001".into(),
        date_shift_days: -400,
    }
}

fn run(bytes: Vec<u8>, options: &ProfileOptions) -> carina_core::deidentification::Deidentified {
    let key = ProjectKey::from_bytes(KEY);
    let pseudonym = pseudonym();
    deidentify_upload(
        "upload",
        bytes,
        &Deidentification {
            options,
            key: &key,
            pseudonym: &pseudonym,
        },
        &ReadLimits::default(),
    )
    .unwrap()
    .expect("DICOM in it")
}

/// What the profile asks of `after` given `before`: each attribute of the table that `before` holds with a value
/// (at any depth) is absent from `after`, empty, or holds another value; no private attribute is left.
fn assert_profile_holds(
    before: &InMemDicomObject,
    after: &InMemDicomObject,
    options: &ProfileOptions,
) {
    let mut original = Vec::new();
    all_values(before, &mut original);
    let mut now = Vec::new();
    all_values(after, &mut now);
    let now: BTreeSet<(Tag, String)> = now.into_iter().collect();
    for rule in BASIC_PROFILE {
        let retained = (options.retain_device_identity && rule.retained_by & 2 != 0)
            || (options.retain_uids && rule.retained_by & 1 != 0)
            || (options.retain_institution_identity && rule.retained_by & 4 != 0)
            || (options.retain_patient_characteristics && rule.retained_by & 8 != 0)
            || (options.dates != DateOption::Remove && rule.retained_by & 16 != 0);
        if retained || rule.action == Action::References {
            continue;
        }
        for (tag, value) in original
            .iter()
            .filter(|(t, v)| *t == rule.tag && !v.is_empty())
        {
            assert!(
                !now.contains(&(*tag, value.clone())),
                "{} ({:04X},{:04X}) still holds {value:?}",
                rule.name,
                tag.0,
                tag.1
            );
        }
    }
    let mut left = BTreeSet::new();
    all_tags(after, &mut left);
    let private: Vec<_> = left.iter().filter(|t| t.0 % 2 == 1).collect();
    assert!(private.is_empty(), "private attributes left: {private:?}");
    assert_eq!(
        text(after, tags::PATIENT_NAME).as_deref(),
        Some("CARINA-0001")
    );
    assert_eq!(
        text(after, tags::PATIENT_ID).as_deref(),
        Some("CARINA-0001")
    );
    assert_eq!(
        text(after, tags::PATIENT_IDENTITY_REMOVED).as_deref(),
        Some("YES")
    );
    let codes: Vec<String> = after
        .element(tags::DEIDENTIFICATION_METHOD_CODE_SEQUENCE)
        .unwrap()
        .items()
        .unwrap()
        .iter()
        .map(|i| text(i, tags::CODE_VALUE).unwrap())
        .collect();
    assert_eq!(codes[0], "113100");
}

fn assert_same_volume(before: Vec<u8>, after: Vec<u8>) {
    let a = dicom::read_series_bytes("before", before, &ReadLimits::default()).unwrap();
    let b = dicom::read_series_bytes("after", after, &ReadLimits::default()).unwrap();
    assert_eq!(a.volume.dims(), b.volume.dims());
    assert_eq!(a.volume.spacing(), b.volume.spacing());
    assert_eq!(a.volume.origin(), b.volume.origin());
    assert_eq!(a.volume.direction(), b.volume.direction());
    let [nx, ny, nz] = a.volume.dims();
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                assert_eq!(
                    a.volume.value(x, y, z),
                    b.volume.value(x, y, z),
                    "voxel {x} {y} {z}"
                );
            }
        }
    }
}

#[test]
fn a_real_jpeg_2000_series_loses_what_the_profile_names_and_keeps_its_pixels() {
    let files = series_files();
    let upload = zipped(
        &files
            .iter()
            .enumerate()
            .map(|(n, f)| (format!("Patient_Doe/slice{n}"), f.clone()))
            .collect::<Vec<_>>(),
    );
    let options = ProfileOptions::default();
    let out = run(upload.clone(), &options);
    assert!(out.is_zip);
    assert_eq!(out.report.instances, files.len());
    assert_eq!(out.report.files_left_out, 0);
    let members = unzipped(&out.bytes);
    let names: Vec<_> = members.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names[0], "IM00001.dcm");
    assert_eq!(names[19], "IM00020.dcm");
    let key = ProjectKey::from_bytes(KEY);
    let mut series = BTreeSet::new();
    let mut studies = BTreeSet::new();
    let mut instances = BTreeSet::new();
    for (before, (_, after)) in files.iter().zip(&members) {
        let before = parse(before);
        let after = parse(after);
        assert_profile_holds(&before, &after, &options);
        // The sample's data sets have an empty SOP Instance UID (it is only in the file meta group): it stays
        // empty, and the file meta group's is replaced.
        assert_eq!(text(&after, tags::SOP_INSTANCE_UID).as_deref(), Some(""));
        let sop = after.meta().media_storage_sop_instance_uid().to_owned();
        assert_eq!(sop, key.uid(before.meta().media_storage_sop_instance_uid()));
        assert_eq!(
            after.meta().transfer_syntax(),
            before.meta().transfer_syntax()
        );
        instances.insert(sop);
        studies.insert(text(&after, tags::STUDY_INSTANCE_UID).unwrap());
        series.insert(text(&after, tags::SERIES_INSTANCE_UID));
        assert_eq!(
            text(&after, tags::LONGITUDINAL_TEMPORAL_INFORMATION_MODIFIED).as_deref(),
            Some("REMOVED")
        );
    }
    assert_eq!(instances.len(), files.len(), "every instance its own UID");
    assert_eq!(studies.len(), 1, "one study still");
    assert_eq!(series.len(), 1, "one series still");
    assert!(carina_core::deidentification::marked_deidentified(
        "out",
        &out.bytes,
        &ReadLimits::default()
    ));
    assert!(!carina_core::deidentification::marked_deidentified(
        "in",
        &upload,
        &ReadLimits::default()
    ));
    // Deterministic under the project's key.
    assert_eq!(run(upload.clone(), &options).bytes, out.bytes);
    assert_same_volume(upload, out.bytes);
}

#[test]
fn single_files_plain_and_enhanced_keep_their_volume() {
    for name in [
        "single/pydicom_CT_small.dcm",
        "single/pydicom-data_eCT_Supplemental.dcm",
    ] {
        let bytes = std::fs::read(sample(name)).unwrap();
        let options = ProfileOptions::default();
        let out = run(bytes.clone(), &options);
        assert!(!out.is_zip);
        assert_eq!(out.report.instances, 1);
        let before = parse(&bytes);
        let after = parse(&out.bytes);
        assert_profile_holds(&before, &after, &options);
        let sop = text(&after, tags::SOP_INSTANCE_UID).unwrap();
        assert!(sop.starts_with("2.25."), "{name}: {sop}");
        assert_eq!(after.meta().media_storage_sop_instance_uid(), sop, "{name}");
        // What the sample named of the patient, the institution and the study is nowhere in the file now.
        for tag in [
            tags::PATIENT_NAME,
            tags::PATIENT_ID,
            tags::INSTITUTION_NAME,
            tags::STUDY_INSTANCE_UID,
            tags::SERIES_INSTANCE_UID,
            tags::REFERRING_PHYSICIAN_NAME,
        ] {
            if let Some(v) = text(&before, tag).filter(|v| v.len() >= 6) {
                assert!(
                    !out.bytes.windows(v.len()).any(|w| w == v.as_bytes()),
                    "{name}: {tag:?} {v:?} is still in the bytes"
                );
            }
        }
        assert!(
            out.report.private_attributes_removed > 0 || name.contains("eCT"),
            "{name}"
        );
        assert_same_volume(bytes, out.bytes);
    }
}

#[test]
fn the_options_keep_what_they_name_and_move_dates_by_the_subjects_days() {
    let bytes = std::fs::read(sample("single/pydicom_CT_small.dcm")).unwrap();
    let before = parse(&bytes);
    let study_date = text(&before, tags::STUDY_DATE).unwrap();
    assert_eq!(study_date.len(), 8, "the sample has a study date");

    let shifted = ProfileOptions {
        dates: DateOption::Shift,
        retain_device_identity: true,
        retain_patient_characteristics: true,
        ..ProfileOptions::default()
    };
    let after = parse(&run(bytes.clone(), &shifted).bytes);
    assert_profile_holds(&before, &after, &shifted);
    let expected = carina_core::deidentification::shift_date(&study_date, -400).unwrap();
    assert_eq!(text(&after, tags::STUDY_DATE), Some(expected));
    assert_eq!(
        text(&after, tags::STUDY_TIME),
        text(&before, tags::STUDY_TIME)
    );
    assert_eq!(
        text(&after, tags::LONGITUDINAL_TEMPORAL_INFORMATION_MODIFIED).as_deref(),
        Some("MODIFIED")
    );
    for tag in [
        tags::STATION_NAME,
        tags::PATIENT_SEX,
        tags::PATIENT_AGE,
        tags::PATIENT_WEIGHT,
    ] {
        assert_eq!(text(&after, tag), text(&before, tag), "{tag:?} kept");
    }
    let codes: Vec<String> = after
        .element(tags::DEIDENTIFICATION_METHOD_CODE_SEQUENCE)
        .unwrap()
        .items()
        .unwrap()
        .iter()
        .map(|i| text(i, tags::CODE_VALUE).unwrap())
        .collect();
    assert_eq!(codes, ["113100", "113107", "113108", "113109"]);

    let full = ProfileOptions {
        dates: DateOption::Keep,
        retain_uids: true,
        ..ProfileOptions::default()
    };
    let after = parse(&run(bytes.clone(), &full).bytes);
    assert_eq!(text(&after, tags::STUDY_DATE), Some(study_date));
    assert_eq!(
        text(&after, tags::SOP_INSTANCE_UID),
        text(&before, tags::SOP_INSTANCE_UID)
    );
    assert!(text(&before, tags::STATION_NAME).is_some_and(|s| !s.is_empty()));
    assert_eq!(
        text(&after, tags::STATION_NAME).as_deref(),
        Some("ANONYMOUS")
    );
    assert_eq!(text(&after, tags::PATIENT_SEX).as_deref(), Some(""));
}

fn with(bytes: &[u8], element: DataElement<InMemDicomObject>) -> Vec<u8> {
    let mut object = parse(bytes);
    object.put(element);
    let mut out = Vec::new();
    object.write_all(&mut out).unwrap();
    out
}

#[test]
fn burned_in_text_and_a_label_that_names_the_patient_are_refused_without_saying_who() {
    let bytes = std::fs::read(sample("single/pydicom_CT_small.dcm")).unwrap();
    let name = text(&parse(&bytes), tags::PATIENT_NAME).unwrap();
    let burned = with(
        &bytes,
        DataElement::new(
            tags::BURNED_IN_ANNOTATION,
            VR::CS,
            PrimitiveValue::from("YES"),
        ),
    );
    let key = ProjectKey::from_bytes(KEY);
    let options = ProfileOptions::default();
    let go = |bytes: Vec<u8>, label: &str| {
        let pseudonym = Pseudonym {
            label: label.into(),
            date_shift_days: -400,
        };
        deidentify_upload(
            "upload",
            bytes,
            &Deidentification {
                options: &options,
                key: &key,
                pseudonym: &pseudonym,
            },
            &ReadLimits::default(),
        )
    };
    let err = go(
        zipped(&[("a".into(), bytes.clone()), ("b".into(), burned)]),
        "S-01",
    )
    .unwrap_err();
    assert!(
        matches!(err, DeidentificationError::BurnedInAnnotation { .. }),
        "{err}"
    );
    assert!(
        err.to_string().starts_with("upload, file 2 of 2: "),
        "{err}"
    );

    let family = name.split('^').next().unwrap().to_owned();
    for label in [
        name.clone(),
        format!("{family} scan 2"),
        name.replace('^', " ").to_lowercase(),
    ] {
        let err = go(bytes.clone(), &label).unwrap_err();
        assert!(
            matches!(err, DeidentificationError::LabelIdentifies { .. }),
            "{label}: {err}"
        );
        assert!(
            !err.to_string()
                .to_uppercase()
                .contains(&family.to_uppercase()),
            "{err}"
        );
    }
    let id = text(&parse(&bytes), tags::PATIENT_ID).unwrap();
    let err = go(bytes.clone(), &format!("P{id}")).unwrap_err();
    assert!(
        matches!(err, DeidentificationError::LabelIdentifies { .. }),
        "{err}"
    );
    assert!(go(bytes, "S-01").is_ok());
}

#[test]
fn what_is_not_a_dicom_image_is_left_out_and_a_zip_of_none_is_not_dicom() {
    let bytes = std::fs::read(sample("single/pydicom_CT_small.dcm")).unwrap();
    let out = run(
        zipped(&[
            ("notes.txt".into(), b"Jane Doe, MRN 123456".to_vec()),
            ("IM1".into(), bytes.clone()),
        ]),
        &ProfileOptions::default(),
    );
    assert_eq!(out.report.instances, 1);
    assert_eq!(out.report.files_left_out, 1);
    assert_eq!(unzipped(&out.bytes).len(), 1);
    assert!(!out.bytes.windows(8).any(|w| w == b"Jane Doe"));

    let key = ProjectKey::from_bytes(KEY);
    let pseudonym = pseudonym();
    let how = Deidentification {
        options: &ProfileOptions::default(),
        key: &key,
        pseudonym: &pseudonym,
    };
    let none = deidentify_upload(
        "frames.zip",
        zipped(&[("0001.png".into(), vec![0x89, b'P', b'N', b'G'])]),
        &how,
        &ReadLimits::default(),
    )
    .unwrap();
    assert!(none.is_none());
    let err = deidentify_upload(
        "x.dcm",
        b"not dicom at all".to_vec(),
        &how,
        &ReadLimits::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("x.dcm"), "{err}");
}
