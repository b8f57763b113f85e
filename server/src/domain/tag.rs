//! A tag a lab puts on its records: lower-case words a search can name (`phantom`, `site:leeds`, `qa.passed`).

use serde::{Deserialize, Serialize};

use super::Invalid;

#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Tag(String);

impl Tag {
    /// 1 to 64 letters, digits, `-`, `_`, `.` and `:`, starting with a letter or digit; upper case is lowered.
    pub fn parse(raw: &str) -> Result<Self, Invalid> {
        let value = raw.trim().to_lowercase();
        let fine = !value.is_empty()
            && value.chars().count() <= 64
            && value.chars().next().is_some_and(char::is_alphanumeric)
            && value
                .chars()
                .all(|c| c.is_alphanumeric() || "-_.:".contains(c));
        if !fine {
            return Err(Invalid::new(
                "tag",
                format!(
                    "{} is not a tag: 1 to 64 letters, digits, '-', '_', '.' or ':', starting with a letter or digit",
                    super::quoted(raw)
                ),
            ));
        }
        Ok(Self(value))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

parsed_from_string!(Tag);
displayed_as_text!(Tag);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_are_lowered_and_kept_to_their_alphabet() {
        assert_eq!(Tag::parse(" Site:Leeds ").unwrap().as_str(), "site:leeds");
        assert_eq!(Tag::parse("qa.passed_2").unwrap().as_str(), "qa.passed_2");
        for bad in [
            "",
            "-x",
            "a b",
            "a/b",
            "x".repeat(65).as_str(),
            "naïve\u{202e}",
        ] {
            assert!(Tag::parse(bad).is_err(), "{bad:?}");
        }
    }
}
