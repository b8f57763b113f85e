use serde::{Deserialize, Serialize};
use unicode_normalization::UnicodeNormalization;

use super::Invalid;

/// Unicode's bidirectional formatting characters (UAX #9): invisible, they reorder what follows, so that
/// `invoice\u{202E}txt.exe` shows as `invoiceexe.txt`. No name carina stores needs them.
pub fn is_bidi_control(c: char) -> bool {
    matches!(c, '\u{061C}' | '\u{200E}' | '\u{200F}' | '\u{202A}'..='\u{202E}' | '\u{2066}'..='\u{2069}')
}

/// Text as carina stores it: in Unicode's composed form (NFC), so that "café" typed composed and decomposed
/// is one name, and without bidirectional controls.
pub fn normalised(field: &'static str, raw: &str) -> Result<String, Invalid> {
    if raw.chars().any(is_bidi_control) {
        return Err(Invalid::new(
            field,
            "must not contain bidirectional control characters (they make text show other than it is)",
        ));
    }
    Ok(raw.nfc().collect())
}

/// The start of a value a client sent, fit to quote in an error: a refused value may be any length.
pub fn quoted(raw: &str) -> String {
    const SHOWN: usize = 64;
    if raw.chars().count() <= SHOWN {
        format!("{raw:?}")
    } else {
        let start: String = raw.chars().take(SHOWN).collect();
        format!("{start:?}… ({} characters)", raw.chars().count())
    }
}

pub(super) fn checked(field: &'static str, raw: &str, max_chars: usize) -> Result<String, Invalid> {
    let value = normalised(field, raw)?;
    let value = value.trim();
    if value.is_empty() {
        return Err(Invalid::new(field, "must not be empty"));
    }
    if value.chars().count() > max_chars {
        return Err(Invalid::new(
            field,
            format!("must be at most {max_chars} characters"),
        ));
    }
    if value.chars().any(char::is_control) {
        return Err(Invalid::new(field, "must not contain control characters"));
    }
    Ok(value.to_owned())
}

/// A project's display name, unique on the server.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Name(String);

impl Name {
    pub fn parse(raw: &str) -> Result<Self, Invalid> {
        checked("name", raw, 200).map(Self)
    }
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// A subject's or session's label: short, pseudonymous, and safe to put in a path or a file name.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Label(String);

impl Label {
    pub fn parse(raw: &str) -> Result<Self, Invalid> {
        let value = checked("label", raw, 120)?;
        if value.contains(['/', '\\']) || value == "." || value == ".." {
            return Err(Invalid::new(
                "label",
                "must not contain '/' or '\\' nor be '.' or '..'",
            ));
        }
        Ok(Self(value))
    }
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// Free text describing a record; may be empty.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Description(String);

impl Description {
    pub fn parse(raw: &str) -> Result<Self, Invalid> {
        if raw.chars().count() > 10_000 {
            return Err(Invalid::new(
                "description",
                "must be at most 10000 characters",
            ));
        }
        if raw
            .chars()
            .any(|c| c.is_control() && c != '\n' && c != '\t' && c != '\r')
        {
            return Err(Invalid::new(
                "description",
                "must not contain control characters",
            ));
        }
        normalised("description", raw).map(Self)
    }
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// Who did something, as recorded beside uploads and jobs.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct UserName(String);

impl UserName {
    pub fn anonymous() -> Self {
        Self("anonymous".into())
    }
    pub fn parse(raw: &str) -> Result<Self, Invalid> {
        checked("user", raw, 120).map(Self)
    }
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

displayed_as_text!(Name, Label, Description, UserName);
parsed_from_string!(Name, Label, Description, UserName);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_trimmed_and_bounded() {
        assert_eq!(
            Name::parse("  Phantom study ").unwrap().as_str(),
            "Phantom study"
        );
        assert_eq!(Name::parse("   ").unwrap_err().field, "name");
        assert!(Name::parse(&"x".repeat(201)).is_err());
        assert!(Name::parse("a\u{0}b").is_err());
    }

    #[test]
    fn labels_cannot_escape_a_path() {
        assert!(Label::parse("S-001").is_ok());
        assert!(Label::parse("../S1").is_err());
        assert!(Label::parse("..").is_err());
        assert!(Label::parse("a\\b").is_err());
    }

    #[test]
    fn names_are_composed_and_shown_as_they_are() {
        let composed = Name::parse("caf\u{e9}").unwrap();
        let decomposed = Name::parse("cafe\u{301}").unwrap();
        assert_eq!(composed, decomposed);
        assert_eq!(
            Name::parse("scan\u{202E}gpj.exe").unwrap_err().field,
            "name"
        );
        assert!(Label::parse("S\u{2067}1").is_err());
        assert!(Description::parse("a\u{200F}b").is_err());
    }

    #[test]
    fn long_values_are_quoted_in_part() {
        assert_eq!(quoted("abc"), "\"abc\"");
        let long = quoted(&"x".repeat(5000));
        assert!(
            long.len() < 100 && long.ends_with("(5000 characters)"),
            "{long}"
        );
    }

    #[test]
    fn descriptions_keep_newlines() {
        assert!(Description::parse("line one\nline two").is_ok());
        assert!(Description::parse("bell\u{7}").is_err());
    }
}
