use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::Invalid;

/// What an asset holds, in the words of the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum AssetKind {
    CtVolume,
    Video,
    TrackingLog,
    CameraCalibration,
    Mesh,
    ShapeModel,
    Report,
    Annotation,
    Other,
}

impl AssetKind {
    pub const ALL: [AssetKind; 9] = [
        Self::CtVolume,
        Self::Video,
        Self::TrackingLog,
        Self::CameraCalibration,
        Self::Mesh,
        Self::ShapeModel,
        Self::Report,
        Self::Annotation,
        Self::Other,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::CtVolume => "ct_volume",
            Self::Video => "video",
            Self::TrackingLog => "tracking_log",
            Self::CameraCalibration => "camera_calibration",
            Self::Mesh => "mesh",
            Self::ShapeModel => "shape_model",
            Self::Report => "report",
            Self::Annotation => "annotation",
            Self::Other => "other",
        }
    }
}

impl FromStr for AssetKind {
    type Err = Invalid;
    fn from_str(s: &str) -> Result<Self, Invalid> {
        Self::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| {
                let known: Vec<_> = Self::ALL.iter().map(|k| k.as_str()).collect();
                Invalid::new("kind", format!("{s:?} is not one of {}", known.join(", ")))
            })
    }
}

impl fmt::Display for AssetKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The client's name for an uploaded file, reduced to a safe base name. The blob store is content-addressed,
/// so this name never becomes a path; it is still cleaned because it comes back in Content-Disposition and
/// in exports, where `../` or a control character would do harm.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct FileName(String);

impl FileName {
    pub fn parse(raw: &str) -> Result<Self, Invalid> {
        let base = raw.rsplit(['/', '\\']).next().unwrap_or_default();
        let base = super::text::normalised("file_name", base)?;
        let cleaned: String = base.chars().filter(|c| !c.is_control()).collect();
        let cleaned = cleaned.trim();
        if cleaned.is_empty() || cleaned == "." || cleaned == ".." {
            return Err(Invalid::new(
                "file_name",
                format!("{} has no usable base name", super::text::quoted(raw)),
            ));
        }
        if cleaned.len() > 255 {
            return Err(Invalid::new("file_name", "must be at most 255 bytes"));
        }
        Ok(Self(cleaned.to_owned()))
    }
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// An RFC 6838 media type such as `application/dicom`, lower-cased, parameters kept.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct MediaType(String);

impl MediaType {
    pub fn octet_stream() -> Self {
        Self("application/octet-stream".into())
    }

    pub fn parse(raw: &str) -> Result<Self, Invalid> {
        let raw = raw.trim();
        let essence = raw.split(';').next().unwrap_or_default().trim();
        let token = |s: &str| {
            !s.is_empty()
                && s.len() <= 127
                && s.bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b"!#$&-^_.+".contains(&b))
        };
        match essence.split_once('/') {
            Some((t, s)) if token(t) && token(s) && raw.len() <= 255 && raw.is_ascii() => {
                Ok(Self(raw.to_ascii_lowercase()))
            }
            _ => Err(Invalid::new(
                "content-type",
                format!("{raw:?} is not a media type (type/subtype)"),
            )),
        }
    }
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// A SHA-256 digest as 64 lower-case hex digits: the address of a blob.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Sha256(String);

impl Sha256 {
    pub fn from_digest(bytes: &[u8]) -> Self {
        Self(hex::encode(bytes))
    }
    pub fn parse(raw: &str) -> Result<Self, Invalid> {
        if raw.len() == 64 && raw.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f')) {
            Ok(Self(raw.to_owned()))
        } else {
            Err(Invalid::new("sha256", "must be 64 lower-case hex digits"))
        }
    }
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for Sha256 {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

displayed_as_text!(FileName, MediaType);
equal_to_text!(AssetKind, Sha256);
parsed_from_string!(FileName, MediaType, Sha256);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_names_lose_their_directories() {
        assert_eq!(
            FileName::parse("../../etc/passwd").unwrap().as_str(),
            "passwd"
        );
        assert_eq!(
            FileName::parse("C:\\scans\\CT 1.dcm").unwrap().as_str(),
            "CT 1.dcm"
        );
        assert_eq!(FileName::parse("a\nb.nii").unwrap().as_str(), "ab.nii");
        assert!(FileName::parse("../").is_err());
        assert!(FileName::parse("..").is_err());
        assert!(FileName::parse("").is_err());
        assert!(FileName::parse("report\u{202E}txt.exe").is_err());
        assert_eq!(
            FileName::parse("cafe\u{301}.nii").unwrap().as_str(),
            "caf\u{e9}.nii"
        );
    }

    #[test]
    fn media_types_are_checked() {
        assert_eq!(
            MediaType::parse("Application/DICOM").unwrap().as_str(),
            "application/dicom"
        );
        assert!(MediaType::parse("video/mp4; codecs=avc1").is_ok());
        assert!(MediaType::parse("nonsense").is_err());
        assert!(MediaType::parse("a b/c").is_err());
    }

    #[test]
    fn asset_kinds_parse_their_own_names() {
        for kind in AssetKind::ALL {
            assert_eq!(kind.as_str().parse::<AssetKind>().unwrap(), kind);
        }
        let err = "ct".parse::<AssetKind>().unwrap_err();
        assert!(err.reason.contains("ct_volume"));
    }

    #[test]
    fn sha256_is_strict_hex() {
        assert!(Sha256::parse(&"a".repeat(64)).is_ok());
        assert!(Sha256::parse(&"A".repeat(64)).is_err());
        assert!(Sha256::parse("abc").is_err());
    }
}
