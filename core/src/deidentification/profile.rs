//! The attributes of DICOM PS3.15 Table E.1-1 (the Basic Application Level Confidentiality Profile), each with
//! the profile's action and the options that keep it. Written out from the standard, by tag, so that a reader can
//! check a row against the table; `tests` hold it to the rules the table itself follows.

use dicom_core::Tag;

/// What the basic profile does to an attribute (Table E.1-1a). Where the table gives a choice by the IOD's
/// type (X/Z, X/D, Z/D, X/Z/D), the weakest action that is valid whatever the type is taken: an empty value
/// where the choice allows one, a dummy where it demands a value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// X: the attribute is removed.
    Remove,
    /// Z (and X/Z, X/Z/U*'s sequences without references): replaced by a zero-length value.
    Empty,
    /// D (and X/D, Z/D, X/Z/D): replaced by a non-zero-length dummy of its VR.
    Dummy,
    /// U: every UID in it replaced by one derived from it, the same for the same UID within a project.
    Uid,
    /// X/Z/U*: a sequence of references kept, the UIDs inside it replaced as U.
    References,
}

/// The option columns of Table E.1-1 under which an attribute is kept (K) or, for the dates, shifted (C).
pub mod retained_by {
    pub const NONE: u8 = 0;
    /// Retain UIDs Option.
    pub const UIDS: u8 = 1;
    /// Retain Device Identity Option.
    pub const DEVICE: u8 = 1 << 1;
    /// Retain Institution Identity Option.
    pub const INSTITUTION: u8 = 1 << 2;
    /// Retain Patient Characteristics Option.
    pub const PATIENT: u8 = 1 << 3;
    /// Retain Longitudinal Temporal Information (Full Dates: kept; Modified Dates: shifted).
    pub const DATES: u8 = 1 << 4;
}

#[derive(Debug, Clone, Copy)]
pub struct Rule {
    pub tag: Tag,
    pub name: &'static str,
    pub action: Action,
    /// A combination of [`retained_by`] flags.
    pub retained_by: u8,
}

const fn rule(
    group: u16,
    element: u16,
    name: &'static str,
    action: Action,
    retained_by: u8,
) -> Rule {
    Rule {
        tag: Tag(group, element),
        name,
        action,
        retained_by,
    }
}

use retained_by::{DATES, DEVICE, INSTITUTION, NONE, PATIENT, UIDS};
use Action::{Dummy as D, Empty as Z, References as R, Remove as X, Uid as U};

/// Table E.1-1, by tag. Repeating groups (curves 50xx, overlays 60xx) and private attributes are handled by
/// [`group_rule`] and the caller.
pub const BASIC_PROFILE: &[Rule] = &[
    rule(0x0000, 0x1000, "Affected SOP Instance UID", X, NONE),
    rule(0x0002, 0x0003, "Media Storage SOP Instance UID", U, UIDS),
    rule(
        0x0004,
        0x1511,
        "Referenced SOP Instance UID in File",
        U,
        UIDS,
    ),
    rule(0x0008, 0x0012, "Instance Creation Date", D, DATES),
    rule(0x0008, 0x0013, "Instance Creation Time", D, DATES),
    rule(0x0008, 0x0014, "Instance Creator UID", U, UIDS),
    rule(0x0008, 0x0015, "Instance Coercion DateTime", X, DATES),
    rule(0x0008, 0x0017, "Acquisition UID", U, UIDS),
    rule(0x0008, 0x0018, "SOP Instance UID", U, UIDS),
    rule(0x0008, 0x0020, "Study Date", Z, DATES),
    rule(0x0008, 0x0021, "Series Date", D, DATES),
    rule(0x0008, 0x0022, "Acquisition Date", Z, DATES),
    rule(0x0008, 0x0023, "Content Date", D, DATES),
    rule(0x0008, 0x0024, "Overlay Date", X, DATES),
    rule(0x0008, 0x0025, "Curve Date", X, DATES),
    rule(0x0008, 0x002A, "Acquisition DateTime", D, DATES),
    rule(0x0008, 0x0030, "Study Time", Z, DATES),
    rule(0x0008, 0x0031, "Series Time", D, DATES),
    rule(0x0008, 0x0032, "Acquisition Time", Z, DATES),
    rule(0x0008, 0x0033, "Content Time", D, DATES),
    rule(0x0008, 0x0034, "Overlay Time", X, DATES),
    rule(0x0008, 0x0035, "Curve Time", X, DATES),
    rule(0x0008, 0x0050, "Accession Number", Z, NONE),
    rule(0x0008, 0x0058, "Failed SOP Instance UID List", U, UIDS),
    rule(0x0008, 0x0080, "Institution Name", D, INSTITUTION),
    rule(0x0008, 0x0081, "Institution Address", X, INSTITUTION),
    rule(0x0008, 0x0082, "Institution Code Sequence", D, INSTITUTION),
    rule(0x0008, 0x0090, "Referring Physician's Name", Z, NONE),
    rule(0x0008, 0x0092, "Referring Physician's Address", X, NONE),
    rule(
        0x0008,
        0x0094,
        "Referring Physician's Telephone Numbers",
        X,
        NONE,
    ),
    rule(
        0x0008,
        0x0096,
        "Referring Physician Identification Sequence",
        X,
        NONE,
    ),
    rule(0x0008, 0x0201, "Timezone Offset From UTC", X, DATES),
    rule(0x0008, 0x1010, "Station Name", D, DEVICE),
    rule(0x0008, 0x1030, "Study Description", X, NONE),
    rule(0x0008, 0x103E, "Series Description", X, NONE),
    rule(
        0x0008,
        0x1040,
        "Institutional Department Name",
        X,
        INSTITUTION,
    ),
    rule(
        0x0008,
        0x1041,
        "Institutional Department Type Code Sequence",
        X,
        INSTITUTION,
    ),
    rule(0x0008, 0x1048, "Physician(s) of Record", X, NONE),
    rule(
        0x0008,
        0x1049,
        "Physician(s) of Record Identification Sequence",
        X,
        NONE,
    ),
    rule(0x0008, 0x1050, "Performing Physician's Name", X, NONE),
    rule(
        0x0008,
        0x1052,
        "Performing Physician Identification Sequence",
        X,
        NONE,
    ),
    rule(
        0x0008,
        0x1060,
        "Name of Physician(s) Reading Study",
        X,
        NONE,
    ),
    rule(
        0x0008,
        0x1062,
        "Physician(s) Reading Study Identification Sequence",
        X,
        NONE,
    ),
    rule(0x0008, 0x1070, "Operators' Name", D, NONE),
    rule(0x0008, 0x1072, "Operator Identification Sequence", D, NONE),
    rule(0x0008, 0x1080, "Admitting Diagnoses Description", X, NONE),
    rule(0x0008, 0x1084, "Admitting Diagnoses Code Sequence", X, NONE),
    rule(0x0008, 0x1110, "Referenced Study Sequence", R, NONE),
    rule(
        0x0008,
        0x1111,
        "Referenced Performed Procedure Step Sequence",
        R,
        NONE,
    ),
    rule(0x0008, 0x1120, "Referenced Patient Sequence", X, NONE),
    rule(0x0008, 0x1140, "Referenced Image Sequence", R, NONE),
    rule(0x0008, 0x1155, "Referenced SOP Instance UID", U, UIDS),
    rule(0x0008, 0x1195, "Transaction UID", U, UIDS),
    rule(0x0008, 0x2111, "Derivation Description", X, NONE),
    rule(0x0008, 0x2112, "Source Image Sequence", R, NONE),
    rule(0x0008, 0x3010, "Irradiation Event UID", U, UIDS),
    rule(0x0008, 0x4000, "Identifying Comments", X, NONE),
    rule(0x0008, 0x9123, "Creator-Version UID", U, UIDS),
    rule(0x0010, 0x0010, "Patient's Name", Z, NONE),
    rule(0x0010, 0x0020, "Patient ID", Z, NONE),
    rule(0x0010, 0x0021, "Issuer of Patient ID", X, NONE),
    rule(
        0x0010,
        0x0024,
        "Issuer of Patient ID Qualifiers Sequence",
        X,
        NONE,
    ),
    rule(0x0010, 0x0030, "Patient's Birth Date", Z, NONE),
    rule(0x0010, 0x0032, "Patient's Birth Time", X, NONE),
    rule(0x0010, 0x0040, "Patient's Sex", Z, PATIENT),
    rule(
        0x0010,
        0x0050,
        "Patient's Insurance Plan Code Sequence",
        X,
        NONE,
    ),
    rule(
        0x0010,
        0x0101,
        "Patient's Primary Language Code Sequence",
        X,
        NONE,
    ),
    rule(
        0x0010,
        0x0102,
        "Patient's Primary Language Modifier Code Sequence",
        X,
        NONE,
    ),
    rule(0x0010, 0x1000, "Other Patient IDs", X, NONE),
    rule(0x0010, 0x1001, "Other Patient Names", X, NONE),
    rule(0x0010, 0x1002, "Other Patient IDs Sequence", X, NONE),
    rule(0x0010, 0x1005, "Patient's Birth Name", X, NONE),
    rule(0x0010, 0x1010, "Patient's Age", X, PATIENT),
    rule(0x0010, 0x1020, "Patient's Size", X, PATIENT),
    rule(0x0010, 0x1030, "Patient's Weight", X, PATIENT),
    rule(0x0010, 0x1040, "Patient's Address", X, NONE),
    rule(0x0010, 0x1050, "Insurance Plan Identification", X, NONE),
    rule(0x0010, 0x1060, "Patient's Mother's Birth Name", X, NONE),
    rule(0x0010, 0x1080, "Military Rank", X, NONE),
    rule(0x0010, 0x1081, "Branch of Service", X, NONE),
    rule(0x0010, 0x1090, "Medical Record Locator", X, NONE),
    rule(0x0010, 0x1100, "Referenced Patient Photo Sequence", X, NONE),
    rule(0x0010, 0x2000, "Medical Alerts", X, NONE),
    rule(0x0010, 0x2110, "Allergies", X, NONE),
    rule(0x0010, 0x2150, "Country of Residence", X, NONE),
    rule(0x0010, 0x2152, "Region of Residence", X, NONE),
    rule(0x0010, 0x2154, "Patient's Telephone Numbers", X, NONE),
    rule(0x0010, 0x2155, "Patient's Telecom Information", X, NONE),
    rule(0x0010, 0x2160, "Ethnic Group", X, PATIENT),
    rule(0x0010, 0x2180, "Occupation", X, NONE),
    rule(0x0010, 0x21A0, "Smoking Status", X, PATIENT),
    rule(0x0010, 0x21B0, "Additional Patient History", X, NONE),
    rule(0x0010, 0x21C0, "Pregnancy Status", X, PATIENT),
    rule(0x0010, 0x21D0, "Last Menstrual Date", X, DATES),
    rule(0x0010, 0x21F0, "Patient's Religious Preference", X, NONE),
    rule(0x0010, 0x2203, "Patient's Sex Neutered", Z, PATIENT),
    rule(0x0010, 0x2297, "Responsible Person", X, NONE),
    rule(0x0010, 0x2299, "Responsible Organization", X, NONE),
    rule(0x0010, 0x4000, "Patient Comments", X, NONE),
    rule(0x0018, 0x0010, "Contrast/Bolus Agent", D, NONE),
    rule(0x0018, 0x1000, "Device Serial Number", D, DEVICE),
    rule(0x0018, 0x1002, "Device UID", U, UIDS | DEVICE),
    rule(0x0018, 0x1004, "Plate ID", X, DEVICE),
    rule(0x0018, 0x1005, "Generator ID", X, DEVICE),
    rule(0x0018, 0x1007, "Cassette ID", X, DEVICE),
    rule(0x0018, 0x1008, "Gantry ID", X, DEVICE),
    rule(0x0018, 0x1009, "Unique Device Identifier", X, DEVICE),
    rule(0x0018, 0x100A, "UDI Sequence", X, DEVICE),
    rule(
        0x0018,
        0x100B,
        "Manufacturer's Device Class UID",
        U,
        UIDS | DEVICE,
    ),
    rule(0x0018, 0x1012, "Date of Secondary Capture", X, DATES),
    rule(0x0018, 0x1014, "Time of Secondary Capture", X, DATES),
    rule(0x0018, 0x1020, "Software Versions", X, DEVICE),
    rule(0x0018, 0x1030, "Protocol Name", D, NONE),
    rule(0x0018, 0x1072, "Radiopharmaceutical Start Time", X, DATES),
    rule(0x0018, 0x1073, "Radiopharmaceutical Stop Time", X, DATES),
    rule(
        0x0018,
        0x1078,
        "Radiopharmaceutical Start DateTime",
        X,
        DATES,
    ),
    rule(
        0x0018,
        0x1079,
        "Radiopharmaceutical Stop DateTime",
        X,
        DATES,
    ),
    rule(0x0018, 0x1200, "Date of Last Calibration", X, DATES),
    rule(0x0018, 0x1201, "Time of Last Calibration", X, DATES),
    rule(
        0x0018,
        0x1400,
        "Acquisition Device Processing Description",
        D,
        DEVICE,
    ),
    rule(0x0018, 0x4000, "Acquisition Comments", X, NONE),
    rule(0x0018, 0x700A, "Detector ID", D, DEVICE),
    rule(0x0018, 0x9074, "Frame Acquisition DateTime", X, DATES),
    rule(0x0018, 0x9151, "Frame Reference DateTime", X, DATES),
    rule(0x0018, 0x9371, "X-Ray Detector ID", D, DEVICE),
    rule(0x0018, 0x9424, "Acquisition Protocol Description", X, NONE),
    rule(0x0018, 0x9516, "Start Acquisition DateTime", X, DATES),
    rule(0x0018, 0x9517, "End Acquisition DateTime", X, DATES),
    rule(0x0018, 0x9701, "Decay Correction DateTime", X, DATES),
    rule(0x0018, 0xA003, "Contribution Description", X, NONE),
    rule(0x0020, 0x000D, "Study Instance UID", U, UIDS),
    rule(0x0020, 0x000E, "Series Instance UID", U, UIDS),
    rule(0x0020, 0x0010, "Study ID", Z, NONE),
    rule(0x0020, 0x0052, "Frame of Reference UID", U, UIDS),
    rule(
        0x0020,
        0x0200,
        "Synchronization Frame of Reference UID",
        U,
        UIDS,
    ),
    rule(0x0020, 0x3401, "Modifying Device ID", X, DEVICE),
    rule(0x0020, 0x3404, "Modifying Device Manufacturer", X, DEVICE),
    rule(0x0020, 0x3406, "Modified Image Description", X, NONE),
    rule(0x0020, 0x4000, "Image Comments", X, NONE),
    rule(0x0020, 0x9158, "Frame Comments", X, NONE),
    rule(0x0020, 0x9161, "Concatenation UID", U, UIDS),
    rule(0x0020, 0x9164, "Dimension Organization UID", U, UIDS),
    rule(0x0028, 0x1199, "Palette Color Lookup Table UID", U, UIDS),
    rule(
        0x0028,
        0x1214,
        "Large Palette Color Lookup Table UID",
        U,
        UIDS,
    ),
    rule(0x0028, 0x4000, "Image Presentation Comments", X, NONE),
    rule(0x0032, 0x0012, "Study ID Issuer", X, NONE),
    rule(0x0032, 0x1020, "Scheduled Study Location", X, NONE),
    rule(0x0032, 0x1021, "Scheduled Study Location AE Title", X, NONE),
    rule(0x0032, 0x1030, "Reason for Study", X, NONE),
    rule(0x0032, 0x1032, "Requesting Physician", X, NONE),
    rule(0x0032, 0x1033, "Requesting Service", X, NONE),
    rule(0x0032, 0x1060, "Requested Procedure Description", Z, NONE),
    rule(0x0032, 0x1070, "Requested Contrast Agent", X, NONE),
    rule(0x0032, 0x4000, "Study Comments", X, NONE),
    rule(0x0038, 0x0010, "Admission ID", X, NONE),
    rule(0x0038, 0x0011, "Issuer of Admission ID", X, NONE),
    rule(
        0x0038,
        0x001E,
        "Scheduled Patient Institution Residence",
        X,
        NONE,
    ),
    rule(0x0038, 0x0020, "Admitting Date", X, DATES),
    rule(0x0038, 0x0021, "Admitting Time", X, DATES),
    rule(0x0038, 0x0040, "Discharge Diagnosis Description", X, NONE),
    rule(0x0038, 0x0050, "Special Needs", X, NONE),
    rule(0x0038, 0x0060, "Service Episode ID", X, NONE),
    rule(0x0038, 0x0061, "Issuer of Service Episode ID", X, NONE),
    rule(0x0038, 0x0062, "Service Episode Description", X, NONE),
    rule(0x0038, 0x0300, "Current Patient Location", X, NONE),
    rule(0x0038, 0x0400, "Patient's Institution Residence", X, NONE),
    rule(0x0038, 0x0500, "Patient State", X, NONE),
    rule(0x0038, 0x1234, "Referenced Patient Alias Sequence", X, NONE),
    rule(0x0038, 0x4000, "Visit Comments", X, NONE),
    rule(0x0040, 0x0001, "Scheduled Station AE Title", X, DEVICE),
    rule(
        0x0040,
        0x0002,
        "Scheduled Procedure Step Start Date",
        X,
        DATES,
    ),
    rule(
        0x0040,
        0x0003,
        "Scheduled Procedure Step Start Time",
        X,
        DATES,
    ),
    rule(
        0x0040,
        0x0004,
        "Scheduled Procedure Step End Date",
        X,
        DATES,
    ),
    rule(
        0x0040,
        0x0005,
        "Scheduled Procedure Step End Time",
        X,
        DATES,
    ),
    rule(
        0x0040,
        0x0006,
        "Scheduled Performing Physician's Name",
        X,
        NONE,
    ),
    rule(
        0x0040,
        0x0007,
        "Scheduled Procedure Step Description",
        X,
        NONE,
    ),
    rule(
        0x0040,
        0x000B,
        "Scheduled Performing Physician Identification Sequence",
        X,
        NONE,
    ),
    rule(0x0040, 0x0010, "Scheduled Station Name", X, DEVICE),
    rule(
        0x0040,
        0x0011,
        "Scheduled Procedure Step Location",
        X,
        DEVICE,
    ),
    rule(0x0040, 0x0012, "Pre-Medication", X, NONE),
    rule(0x0040, 0x0241, "Performed Station AE Title", X, DEVICE),
    rule(0x0040, 0x0242, "Performed Station Name", X, DEVICE),
    rule(0x0040, 0x0243, "Performed Location", X, DEVICE),
    rule(
        0x0040,
        0x0244,
        "Performed Procedure Step Start Date",
        X,
        DATES,
    ),
    rule(
        0x0040,
        0x0245,
        "Performed Procedure Step Start Time",
        X,
        DATES,
    ),
    rule(
        0x0040,
        0x0250,
        "Performed Procedure Step End Date",
        X,
        DATES,
    ),
    rule(
        0x0040,
        0x0251,
        "Performed Procedure Step End Time",
        X,
        DATES,
    ),
    rule(0x0040, 0x0253, "Performed Procedure Step ID", X, NONE),
    rule(
        0x0040,
        0x0254,
        "Performed Procedure Step Description",
        X,
        NONE,
    ),
    rule(0x0040, 0x0275, "Request Attributes Sequence", X, NONE),
    rule(
        0x0040,
        0x0280,
        "Comments on the Performed Procedure Step",
        X,
        NONE,
    ),
    rule(0x0040, 0x0555, "Acquisition Context Sequence", X, NONE),
    rule(0x0040, 0x1001, "Requested Procedure ID", X, NONE),
    rule(
        0x0040,
        0x1002,
        "Reason for the Requested Procedure",
        X,
        NONE,
    ),
    rule(0x0040, 0x1004, "Patient Transport Arrangements", X, NONE),
    rule(0x0040, 0x1005, "Requested Procedure Location", X, NONE),
    rule(
        0x0040,
        0x1010,
        "Names of Intended Recipients of Results",
        X,
        NONE,
    ),
    rule(
        0x0040,
        0x1011,
        "Intended Recipients of Results Identification Sequence",
        X,
        NONE,
    ),
    rule(
        0x0040,
        0x1101,
        "Person Identification Code Sequence",
        D,
        NONE,
    ),
    rule(0x0040, 0x1102, "Person's Address", X, NONE),
    rule(0x0040, 0x1103, "Person's Telephone Numbers", X, NONE),
    rule(0x0040, 0x1400, "Requested Procedure Comments", X, NONE),
    rule(
        0x0040,
        0x2001,
        "Reason for the Imaging Service Request",
        X,
        NONE,
    ),
    rule(0x0040, 0x2008, "Order Entered By", X, NONE),
    rule(0x0040, 0x2009, "Order Enterer's Location", X, NONE),
    rule(0x0040, 0x2010, "Order Callback Phone Number", X, NONE),
    rule(
        0x0040,
        0x2016,
        "Placer Order Number / Imaging Service Request",
        Z,
        NONE,
    ),
    rule(
        0x0040,
        0x2017,
        "Filler Order Number / Imaging Service Request",
        Z,
        NONE,
    ),
    rule(0x0040, 0x2400, "Imaging Service Request Comments", X, NONE),
    rule(
        0x0040,
        0x3001,
        "Confidentiality Constraint on Patient Data Description",
        X,
        NONE,
    ),
    rule(
        0x0040,
        0x4023,
        "Referenced General Purpose Scheduled Procedure Step Transaction UID",
        U,
        UIDS,
    ),
    rule(
        0x0040,
        0x4025,
        "Scheduled Station Name Code Sequence",
        X,
        DEVICE,
    ),
    rule(
        0x0040,
        0x4027,
        "Scheduled Station Geographic Location Code Sequence",
        X,
        DEVICE,
    ),
    rule(
        0x0040,
        0x4028,
        "Performed Station Name Code Sequence",
        X,
        DEVICE,
    ),
    rule(
        0x0040,
        0x4030,
        "Performed Station Geographic Location Code Sequence",
        X,
        DEVICE,
    ),
    rule(
        0x0040,
        0x4034,
        "Scheduled Human Performers Sequence",
        X,
        NONE,
    ),
    rule(0x0040, 0x4035, "Actual Human Performers Sequence", X, NONE),
    rule(0x0040, 0x4036, "Human Performer's Organization", X, NONE),
    rule(0x0040, 0x4037, "Human Performer's Name", X, NONE),
    rule(
        0x0040,
        0x4050,
        "Performed Procedure Step Start DateTime",
        X,
        DATES,
    ),
    rule(
        0x0040,
        0x4051,
        "Performed Procedure Step End DateTime",
        X,
        DATES,
    ),
    rule(0x0040, 0xA027, "Verifying Organization", X, NONE),
    rule(0x0040, 0xA030, "Verification DateTime", D, DATES),
    rule(0x0040, 0xA073, "Verifying Observer Sequence", D, NONE),
    rule(0x0040, 0xA075, "Verifying Observer Name", D, NONE),
    rule(0x0040, 0xA078, "Author Observer Sequence", X, NONE),
    rule(0x0040, 0xA07A, "Participant Sequence", X, NONE),
    rule(0x0040, 0xA07C, "Custodial Organization Sequence", X, NONE),
    rule(0x0040, 0xA082, "Participation DateTime", X, DATES),
    rule(
        0x0040,
        0xA088,
        "Verifying Observer Identification Code Sequence",
        Z,
        NONE,
    ),
    rule(0x0040, 0xA120, "DateTime", X, DATES),
    rule(0x0040, 0xA121, "Date", X, DATES),
    rule(0x0040, 0xA122, "Time", X, DATES),
    rule(0x0040, 0xA123, "Person Name", D, NONE),
    rule(0x0040, 0xA124, "UID", U, UIDS),
    rule(0x0040, 0xA730, "Content Sequence", X, NONE),
    rule(
        0x0040,
        0xDB0C,
        "Template Extension Organization UID",
        U,
        UIDS,
    ),
    rule(0x0040, 0xDB0D, "Template Extension Creator UID", U, UIDS),
    rule(0x0050, 0x0020, "Device Description", X, DEVICE),
    rule(0x0070, 0x0001, "Graphic Annotation Sequence", D, NONE),
    rule(0x0070, 0x0084, "Content Creator's Name", Z, NONE),
    rule(
        0x0070,
        0x0086,
        "Content Creator's Identification Code Sequence",
        X,
        NONE,
    ),
    rule(0x0070, 0x031A, "Fiducial UID", U, UIDS),
    rule(0x0088, 0x0140, "Storage Media File-set UID", U, UIDS),
    rule(0x0088, 0x0200, "Icon Image Sequence", X, NONE),
    rule(0x0088, 0x0904, "Topic Title", X, NONE),
    rule(0x0088, 0x0906, "Topic Subject", X, NONE),
    rule(0x0088, 0x0910, "Topic Author", X, NONE),
    rule(0x0088, 0x0912, "Topic Keywords", X, NONE),
    rule(0x0400, 0x0100, "Digital Signature UID", X, NONE),
    rule(0x0400, 0x0105, "Digital Signature DateTime", X, DATES),
    rule(0x0400, 0x0115, "Certificate of Signer", X, NONE),
    rule(0x0400, 0x0310, "Certified Timestamp", X, NONE),
    rule(
        0x0400,
        0x0402,
        "Referenced Digital Signature Sequence",
        X,
        NONE,
    ),
    rule(
        0x0400,
        0x0403,
        "Referenced SOP Instance MAC Sequence",
        X,
        NONE,
    ),
    rule(0x0400, 0x0404, "MAC", X, NONE),
    rule(0x0400, 0x0550, "Modified Attributes Sequence", X, NONE),
    rule(0x0400, 0x0561, "Original Attributes Sequence", X, NONE),
    rule(0x2030, 0x0020, "Text String", X, NONE),
    rule(0x3006, 0x0024, "Referenced Frame of Reference UID", U, UIDS),
    rule(0x3006, 0x00C2, "Related Frame of Reference UID", U, UIDS),
    rule(0x300A, 0x0013, "Dose Reference UID", U, UIDS),
    rule(0x300E, 0x0008, "Reviewer Name", Z, NONE),
    rule(0x4000, 0x0010, "Arbitrary", X, NONE),
    rule(0x4000, 0x4000, "Text Comments", X, NONE),
    rule(0x4008, 0x0042, "Results ID Issuer", X, NONE),
    rule(0x4008, 0x0102, "Interpretation Recorder", X, NONE),
    rule(0x4008, 0x010A, "Interpretation Transcriber", X, NONE),
    rule(0x4008, 0x010B, "Interpretation Text", X, NONE),
    rule(0x4008, 0x010C, "Interpretation Author", X, NONE),
    rule(0x4008, 0x0111, "Interpretation Approver Sequence", X, NONE),
    rule(
        0x4008,
        0x0114,
        "Physician Approving Interpretation",
        X,
        NONE,
    ),
    rule(
        0x4008,
        0x0115,
        "Interpretation Diagnosis Description",
        X,
        NONE,
    ),
    rule(
        0x4008,
        0x0118,
        "Results Distribution List Sequence",
        X,
        NONE,
    ),
    rule(0x4008, 0x0119, "Distribution Name", X, NONE),
    rule(0x4008, 0x011A, "Distribution Address", X, NONE),
    rule(0x4008, 0x0202, "Interpretation ID Issuer", X, NONE),
    rule(0x4008, 0x0300, "Impressions", X, NONE),
    rule(0x4008, 0x4000, "Results Comments", X, NONE),
    rule(0x4FFE, 0x0001, "MAC Parameters Sequence", X, NONE),
    rule(0xFFFA, 0xFFFA, "Digital Signatures Sequence", X, NONE),
    rule(0xFFFC, 0xFFFC, "Data Set Trailing Padding", X, NONE),
];

/// The rule for `tag`, from the table or from its repeating groups: curve data (50xx,xxxx), overlay data
/// (60xx,3000) and overlay comments (60xx,4000) are removed.
pub fn rule_for(tag: Tag) -> Option<Rule> {
    if let Ok(i) = BASIC_PROFILE.binary_search_by_key(&(tag.0, tag.1), |r| (r.tag.0, r.tag.1)) {
        return Some(BASIC_PROFILE[i]);
    }
    group_rule(tag)
}

fn group_rule(tag: Tag) -> Option<Rule> {
    let repeating = tag.0 & 0xFF01 == tag.0 & 0xFF00 && tag.0 & 0x00FF <= 0x1E;
    match tag.0 & 0xFF00 {
        0x5000 if repeating => Some(rule(tag.0, tag.1, "Curve Data", X, NONE)),
        0x6000 if repeating && tag.1 == 0x3000 => Some(rule(tag.0, tag.1, "Overlay Data", X, NONE)),
        0x6000 if repeating && tag.1 == 0x4000 => {
            Some(rule(tag.0, tag.1, "Overlay Comments", X, NONE))
        }
        _ => None,
    }
}

/// Private attributes (odd groups) are removed: the profile's Retain Safe Private Option needs a list of the
/// safe ones per creator, which carina does not keep.
pub fn is_private(tag: Tag) -> bool {
    tag.0 % 2 == 1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_is_in_tag_order_without_repeats() {
        for pair in BASIC_PROFILE.windows(2) {
            assert!(
                (pair[0].tag.0, pair[0].tag.1) < (pair[1].tag.0, pair[1].tag.1),
                "{} before {}",
                pair[0].name,
                pair[1].name
            );
        }
    }

    #[test]
    fn every_uid_row_is_kept_by_the_retain_uids_option_and_no_other_row_is() {
        for r in BASIC_PROFILE {
            assert_eq!(
                r.action == U,
                r.retained_by & UIDS != 0,
                "{} ({:04X},{:04X})",
                r.name,
                r.tag.0,
                r.tag.1
            );
        }
    }

    #[test]
    fn the_identity_of_the_patient_is_never_retained_by_an_option() {
        for tag in [
            Tag(0x0010, 0x0010),
            Tag(0x0010, 0x0020),
            Tag(0x0010, 0x0030),
        ] {
            assert_eq!(rule_for(tag).unwrap().retained_by, NONE);
        }
    }

    #[test]
    fn repeating_groups_and_private_groups() {
        assert_eq!(rule_for(Tag(0x6002, 0x3000)).unwrap().name, "Overlay Data");
        assert_eq!(
            rule_for(Tag(0x601E, 0x4000)).unwrap().name,
            "Overlay Comments"
        );
        assert!(rule_for(Tag(0x6000, 0x0010)).is_none(), "overlay rows stay");
        assert!(
            rule_for(Tag(0x6020, 0x3000)).is_none(),
            "6020 is not an overlay group"
        );
        assert_eq!(rule_for(Tag(0x5004, 0x0010)).unwrap().name, "Curve Data");
        assert!(is_private(Tag(0x0029, 0x1010)));
        assert!(!is_private(Tag(0x0028, 0x0010)));
    }
}
