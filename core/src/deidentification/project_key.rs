//! The project's secret, from which its new UIDs and its subjects' date shifts are derived: the same original
//! UID gives the same new one in every upload to the project, and nothing outside the project can tell which
//! original it came from.

use hmac::{Hmac, Mac};
use sha2::Sha256;

/// 32 random bytes, kept by the server per project.
#[derive(Clone, PartialEq, Eq)]
pub struct ProjectKey([u8; 32]);

impl std::fmt::Debug for ProjectKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ProjectKey(…)")
    }
}

/// Dates move back by at least a year and at most ten.
const SHIFT_DAYS: std::ops::RangeInclusive<i64> = 365..=3652;

impl ProjectKey {
    pub fn from_bytes(bytes: [u8; 32]) -> Self {
        Self(bytes)
    }

    /// Reads the key from its 64 hexadecimal digits.
    pub fn from_hex(text: &str) -> Option<Self> {
        let bytes = hex::decode(text.trim()).ok()?;
        Some(Self(bytes.try_into().ok()?))
    }

    pub fn to_hex(&self) -> String {
        hex::encode(self.0)
    }

    fn mac(&self, domain: &str, value: &str) -> [u8; 32] {
        let mut mac = Hmac::<Sha256>::new_from_slice(&self.0).expect("HMAC takes any key length");
        mac.update(domain.as_bytes());
        mac.update(&[0]);
        mac.update(value.as_bytes());
        mac.finalize().into_bytes().into()
    }

    /// The new UID for `original`: `2.25.` and a 128-bit number (PS3.5 B.2), derived by HMAC-SHA-256.
    pub fn uid(&self, original: &str) -> String {
        let original = original.trim_end_matches(['\0', ' ']).trim();
        let digest = self.mac("uid", original);
        let mut n = [0u8; 16];
        n.copy_from_slice(&digest[..16]);
        format!("2.25.{}", u128::from_be_bytes(n))
    }

    /// The days that the dates of the subject with this (stable, carina-given) identifier move by: between one
    /// and ten years back, the same for every scan of the subject.
    pub fn date_shift_days(&self, subject: &str) -> i64 {
        let digest = self.mac("date-shift", subject);
        let n = u64::from_be_bytes(digest[..8].try_into().expect("8 bytes"));
        let span = (SHIFT_DAYS.end() - SHIFT_DAYS.start() + 1) as u64;
        -(SHIFT_DAYS.start() + (n % span) as i64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uids_are_stable_within_a_key_distinct_across_keys_and_valid() {
        let a = ProjectKey::from_bytes([7; 32]);
        let b = ProjectKey::from_bytes([8; 32]);
        let uid = "1.2.840.113619.2.55.3.604688119.971.1293738543.345";
        assert_eq!(a.uid(uid), a.uid(&format!("{uid}\0")));
        assert_ne!(a.uid(uid), b.uid(uid));
        assert_ne!(a.uid(uid), a.uid("1.2.3"));
        for key in [&a, &b] {
            let new = key.uid(uid);
            assert!(new.starts_with("2.25.") && new.len() <= 64, "{new}");
            assert!(new[5..].bytes().all(|c| c.is_ascii_digit()));
            assert!(!new[5..].starts_with('0'));
        }
    }

    #[test]
    fn date_shifts_are_a_year_to_ten_back_and_stable() {
        let key = ProjectKey::from_bytes([1; 32]);
        let mut seen = std::collections::BTreeSet::new();
        for n in 0..200 {
            let subject = format!("subject-{n}");
            let days = key.date_shift_days(&subject);
            assert_eq!(days, key.date_shift_days(&subject));
            assert!((-3652..=-365).contains(&days), "{days}");
            seen.insert(days);
        }
        assert!(seen.len() > 150, "shifts spread out: {}", seen.len());
    }

    #[test]
    fn the_key_reads_back_from_hex_and_is_not_printed() {
        let key = ProjectKey::from_bytes([0xAB; 32]);
        assert_eq!(ProjectKey::from_hex(&key.to_hex()), Some(key.clone()));
        assert_eq!(ProjectKey::from_hex("abcd"), None);
        assert!(!format!("{key:?}").contains("ab"));
    }
}
