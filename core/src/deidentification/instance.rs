//! One DICOM instance through the profile: the data set walked attribute by attribute, sequences item by item,
//! then the patient named by the pseudonym, the profile's own attributes added and the file meta group redone.

use dicom_core::value::{DataSetSequence, C};
use dicom_core::{DataElement, Length, PrimitiveValue, Tag, VR};
use dicom_dictionary_std::tags;
use dicom_object::InMemDicomObject;

use super::profile::{self, retained_by, Action, Rule};
use super::{shift_date, DateOption, Deidentification, DeidentificationError, Report};
use crate::error::{FormatError, ReadLimits};

/// The Media Storage Directory Storage SOP class: a DICOMDIR, which only indexes files by their old names.
const DICOMDIR: &str = "1.2.840.10008.1.3.10";

/// Writes the instance in `data` de-identified, or `None` when it is not a DICOM image carina keeps.
pub(super) fn deidentify(
    name: &str,
    data: &[u8],
    how: &Deidentification,
    limits: &ReadLimits,
) -> Result<Option<(Vec<u8>, Report)>, DeidentificationError> {
    let Some(mut object) = crate::formats::dicom::open_bytes(name, data, limits)? else {
        return Ok(None);
    };
    if uid_text(object.meta().media_storage_sop_class_uid()) == DICOMDIR {
        return Ok(None);
    }
    if text(&object, tags::BURNED_IN_ANNOTATION).is_some_and(|v| v.eq_ignore_ascii_case("YES")) {
        return Err(DeidentificationError::BurnedInAnnotation {
            file: name.to_owned(),
        });
    }
    if label_identifies(&object, &how.pseudonym.label) {
        return Err(DeidentificationError::LabelIdentifies {
            file: name.to_owned(),
        });
    }
    let mut walk = Walk {
        how,
        report: Report {
            instances: 1,
            ..Report::default()
        },
    };
    let named = [
        (tags::PATIENT_NAME, "Patient's Name"),
        (tags::PATIENT_ID, "Patient ID"),
    ]
    .map(|(tag, name)| (object.element_opt(tag).ok().flatten().is_some(), name));
    walk.data_set(&mut object);
    stamp(&mut object, how);
    // Emptied by the walk, then given the pseudonym.
    for (present, name) in named {
        if let Some(counts) = walk.report.attributes.get_mut(name).filter(|_| present) {
            counts.emptied -= 1;
            counts.replaced += 1;
        }
    }
    // The file meta group's copy of the SOP Instance UID goes the same way as the data set's; some exporters
    // leave the data set's empty and give it only here.
    let retain_uids = how.options.retain_uids;
    object.update_meta(|meta| {
        if !retain_uids {
            let original = uid_text(&meta.media_storage_sop_instance_uid).to_owned();
            if !original.is_empty() {
                meta.media_storage_sop_instance_uid = how.key.uid(&original);
            }
        }
        meta.source_application_entity_title = None;
        meta.sending_application_entity_title = None;
        meta.receiving_application_entity_title = None;
        meta.private_information_creator_uid = None;
        meta.private_information = None;
    });
    let mut bytes = Vec::with_capacity(data.len());
    object.write_all(&mut bytes).map_err(|e| {
        FormatError::unsupported(name, format!("cannot be written again de-identified: {e}"))
    })?;
    Ok(Some((bytes, walk.report)))
}

fn uid_text(s: &str) -> &str {
    s.trim_end_matches(['\0', ' '])
}

fn text(object: &InMemDicomObject, tag: Tag) -> Option<String> {
    object
        .element_opt(tag)
        .ok()
        .flatten()
        .and_then(|e| e.to_str().ok())
        .map(|s| s.trim().trim_end_matches('\0').to_owned())
}

/// Letters and digits only, upper case: `DOE^JANE` and `Doe, Jane` read alike.
fn folded(s: &str) -> String {
    s.chars()
        .filter(|c| c.is_alphanumeric())
        .flat_map(char::to_uppercase)
        .collect()
}

/// Whether the subject's label is (or holds) the patient's name or ID as the scan gives them.
fn label_identifies(object: &InMemDicomObject, label: &str) -> bool {
    let label = folded(label);
    if label.is_empty() {
        return false;
    }
    let id = text(object, tags::PATIENT_ID)
        .map(|s| folded(&s))
        .unwrap_or_default();
    if id.len() >= 4 && label.contains(&id) {
        return true;
    }
    let name = text(object, tags::PATIENT_NAME).unwrap_or_default();
    let whole = folded(&name);
    if whole.len() >= 3 && label == whole {
        return true;
    }
    // The family name (the first component of a PN), if long enough to mean something.
    let family = folded(name.split('^').next().unwrap_or(""));
    family.len() >= 4 && label.contains(&family)
}

struct Walk<'a> {
    how: &'a Deidentification<'a>,
    report: Report,
}

impl Walk<'_> {
    fn data_set(&mut self, object: &mut InMemDicomObject) {
        let tags: Vec<Tag> = object.tags().collect();
        for tag in tags {
            if profile::is_private(tag) {
                object.remove_element(tag);
                self.report.private_attributes_removed += 1;
                continue;
            }
            match profile::rule_for(tag) {
                Some(rule) if self.how.options.retains(rule.retained_by) => {
                    if rule.retained_by & retained_by::DATES != 0
                        && self.how.options.dates == DateOption::Shift
                    {
                        self.shift(object, tag, &rule);
                    }
                    self.items(object, tag);
                }
                Some(rule) => self.apply(object, tag, &rule),
                None => self.items(object, tag),
            }
        }
    }

    /// Into every item of a sequence the profile keeps.
    fn items(&mut self, object: &mut InMemDicomObject, tag: Tag) {
        if object.element(tag).map(|e| e.vr()).ok() != Some(VR::SQ) {
            return;
        }
        object.update_value(tag, |value| {
            if let Some(items) = value.items_mut() {
                for item in items.iter_mut() {
                    self.data_set(item);
                }
            }
        });
    }

    fn apply(&mut self, object: &mut InMemDicomObject, tag: Tag, rule: &Rule) {
        let Ok(vr) = object.element(tag).map(|e| e.vr()) else {
            return;
        };
        let counts = self.report.attributes.entry(rule.name).or_default();
        match rule.action {
            Action::Remove => {
                object.remove_element(tag);
                counts.removed += 1;
            }
            Action::Empty => {
                object.put(empty(tag, vr));
                counts.emptied += 1;
            }
            Action::Dummy => {
                object.put(dummy(tag, vr));
                counts.replaced += 1;
            }
            Action::Uid => {
                let values: Vec<String> = object
                    .element(tag)
                    .ok()
                    .and_then(|e| e.to_multi_str().ok())
                    .map(|v| {
                        v.iter()
                            .map(|u| match uid_text(u).trim() {
                                "" => String::new(),
                                u => self.how.key.uid(u),
                            })
                            .collect()
                    })
                    .unwrap_or_default();
                counts.uid_remapped += 1;
                object.put(DataElement::new(
                    tag,
                    VR::UI,
                    PrimitiveValue::Strs(C::from_vec(values)),
                ));
            }
            Action::References => self.items(object, tag),
        }
    }

    fn shift(&mut self, object: &mut InMemDicomObject, tag: Tag, rule: &Rule) {
        let Ok(element) = object.element(tag) else {
            return;
        };
        let vr = element.vr();
        if vr != VR::DA && vr != VR::DT {
            return;
        }
        let days = self.how.pseudonym.date_shift_days;
        let moved: Option<Vec<String>> = element
            .to_multi_str()
            .ok()
            .and_then(|values| values.iter().map(|v| shift_date(v, days)).collect());
        let counts = self.report.attributes.entry(rule.name).or_default();
        match moved {
            Some(values) => {
                object.put(DataElement::new(
                    tag,
                    vr,
                    PrimitiveValue::Strs(C::from_vec(values)),
                ));
                counts.date_shifted += 1;
            }
            None => {
                object.remove_element(tag);
                counts.removed += 1;
            }
        }
    }
}

fn empty(tag: Tag, vr: VR) -> DataElement<InMemDicomObject> {
    if vr == VR::SQ {
        DataElement::new(tag, vr, DataSetSequence::<InMemDicomObject>::empty())
    } else {
        DataElement::new(tag, vr, PrimitiveValue::Empty)
    }
}

/// A value of the right VR that says nothing: a fixed date and time, zero for numbers, "ANONYMOUS" for text.
fn dummy(tag: Tag, vr: VR) -> DataElement<InMemDicomObject> {
    let value = match vr {
        VR::SQ => {
            return DataElement::new(
                tag,
                vr,
                DataSetSequence::new(vec![InMemDicomObject::new_empty()], Length::UNDEFINED),
            )
        }
        VR::DA => PrimitiveValue::from("19000101"),
        VR::TM => PrimitiveValue::from("000000"),
        VR::DT => PrimitiveValue::from("19000101000000"),
        VR::IS | VR::DS => PrimitiveValue::from("0"),
        VR::AS => PrimitiveValue::from("000Y"),
        VR::UI => PrimitiveValue::from("2.25.0"),
        VR::US => PrimitiveValue::from(0_u16),
        VR::SS => PrimitiveValue::from(0_i16),
        VR::UL => PrimitiveValue::from(0_u32),
        VR::SL => PrimitiveValue::from(0_i32),
        VR::FL => PrimitiveValue::from(0_f32),
        VR::FD => PrimitiveValue::from(0_f64),
        VR::OB | VR::OW | VR::UN => PrimitiveValue::from(vec![0_u8, 0]),
        _ => PrimitiveValue::from("ANONYMOUS"),
    };
    DataElement::new(tag, vr, value)
}

/// The pseudonym in place of the patient, and what the profile says a de-identified instance must carry.
fn stamp(object: &mut InMemDicomObject, how: &Deidentification) {
    let label = how.pseudonym.label.as_str();
    object.put(DataElement::new(
        tags::PATIENT_NAME,
        VR::PN,
        PrimitiveValue::from(label),
    ));
    object.put(DataElement::new(
        tags::PATIENT_ID,
        VR::LO,
        PrimitiveValue::from(label),
    ));
    object.put(DataElement::new(
        tags::PATIENT_IDENTITY_REMOVED,
        VR::CS,
        PrimitiveValue::from("YES"),
    ));
    object.put(DataElement::new(
        tags::DEIDENTIFICATION_METHOD,
        VR::LO,
        PrimitiveValue::from("carina: PS3.15 Basic Application Confidentiality Profile"),
    ));
    let codes: Vec<InMemDicomObject> = how
        .options
        .method_codes()
        .into_iter()
        .map(|(value, meaning)| {
            InMemDicomObject::from_element_iter([
                DataElement::new(tags::CODE_VALUE, VR::SH, PrimitiveValue::from(value)),
                DataElement::new(
                    tags::CODING_SCHEME_DESIGNATOR,
                    VR::SH,
                    PrimitiveValue::from("DCM"),
                ),
                DataElement::new(tags::CODE_MEANING, VR::LO, PrimitiveValue::from(meaning)),
            ])
        })
        .collect();
    object.put(DataElement::new(
        tags::DEIDENTIFICATION_METHOD_CODE_SEQUENCE,
        VR::SQ,
        DataSetSequence::new(codes, Length::UNDEFINED),
    ));
    let temporal = match how.options.dates {
        DateOption::Remove => "REMOVED",
        DateOption::Shift => "MODIFIED",
        DateOption::Keep => "UNMODIFIED",
    };
    object.put(DataElement::new(
        tags::LONGITUDINAL_TEMPORAL_INFORMATION_MODIFIED,
        VR::CS,
        PrimitiveValue::from(temporal),
    ));
}
