//! A walk over the element headers of a DICOM file that checks every declared value length against the bytes
//! that are really there, before `dicom-object` parses it: the parser reserves (and zero-fills) what a header
//! declares, so a 40 kB file claiming a 1.5 GB element would otherwise take 1.5 GB (found by the fuzzer).
//!
//! The walk follows PS3.5 §7: explicit VR with 2- or 4-byte lengths by VR, implicit VR with 4-byte lengths,
//! either byte order, sequences and items of defined or undefined length, encapsulated pixel data fragments.
//! A deflated data set (PS3.5 A.5) is inflated here first, up to the configured limit.

use std::io::Read;

use dicom_core::dictionary::{DataDictionary, DataDictionaryEntry};
use dicom_dictionary_std::StandardDataDictionary;

use crate::error::ReadLimits;

const UNDEFINED: u32 = 0xFFFF_FFFF;
const MAX_DEPTH: usize = 64;

#[derive(Clone, Copy)]
struct Encoding {
    explicit: bool,
    big_endian: bool,
}

/// Whether an explicit-VR element of this VR has a 2-byte length. Anything else, an unknown VR included, is read
/// (as the parser reads it) with a 4-byte one.
fn has_short_length(vr: &[u8]) -> bool {
    matches!(
        vr,
        b"AE"
            | b"AS"
            | b"AT"
            | b"CS"
            | b"DA"
            | b"DS"
            | b"DT"
            | b"FL"
            | b"FD"
            | b"IS"
            | b"LO"
            | b"LT"
            | b"PN"
            | b"SH"
            | b"SL"
            | b"SS"
            | b"ST"
            | b"TM"
            | b"UI"
            | b"UL"
            | b"US"
    )
}

struct Walk<'a> {
    bytes: &'a [u8],
    at: usize,
    encoding: Encoding,
}

/// What stops a level of the walk.
#[derive(Clone, Copy, PartialEq)]
enum Level {
    /// The top level, or an item or sequence of defined length: ends at `end`.
    Bounded,
    /// An undefined-length sequence: ends at its delimiter (FFFE,E0DD).
    Sequence,
    /// An undefined-length item: ends at its delimiter (FFFE,E00D).
    Item,
    /// Encapsulated pixel data: items are fragments (opaque), ending at (FFFE,E0DD).
    Fragments,
}

impl Walk<'_> {
    fn u16(&self, at: usize, big_endian: bool) -> Option<u16> {
        let b: [u8; 2] = self.bytes.get(at..at + 2)?.try_into().ok()?;
        Some(if big_endian {
            u16::from_be_bytes(b)
        } else {
            u16::from_le_bytes(b)
        })
    }

    fn u32(&self, at: usize, big_endian: bool) -> Option<u32> {
        let b: [u8; 4] = self.bytes.get(at..at + 4)?.try_into().ok()?;
        Some(if big_endian {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        })
    }

    fn claim(&self, tag: (u16, u16), length: u32, end: usize) -> Result<(), String> {
        let left = end.saturating_sub(self.at);
        if length as usize > left {
            return Err(format!(
                "element ({:04X},{:04X}) declares {length} bytes but only {left} remain",
                tag.0, tag.1
            ));
        }
        Ok(())
    }

    /// Walks elements from `self.at` to `end` (or to the delimiter `level` waits for). A header cut short by
    /// the end of the file ends the walk: the parser reports that itself without reserving anything.
    fn level(&mut self, end: usize, level: Level, depth: usize) -> Result<(), String> {
        if depth > MAX_DEPTH {
            return Err(format!("sequences are nested more than {MAX_DEPTH} deep"));
        }
        let Encoding {
            explicit,
            big_endian,
        } = self.encoding;
        while self.at + 8 <= end {
            let (Some(group), Some(element)) = (
                self.u16(self.at, big_endian),
                self.u16(self.at + 2, big_endian),
            ) else {
                return Ok(());
            };
            let tag = (group, element);
            if group == 0xFFFE {
                let Some(length) = self.u32(self.at + 4, big_endian) else {
                    return Ok(());
                };
                self.at += 8;
                match element {
                    0xE0DD if matches!(level, Level::Sequence | Level::Fragments) => return Ok(()),
                    0xE00D if level == Level::Item => return Ok(()),
                    0xE0DD | 0xE00D => continue,
                    _ if length == UNDEFINED && level != Level::Fragments => {
                        self.level(end, Level::Item, depth + 1)?
                    }
                    _ => {
                        self.claim(tag, length, end)?;
                        let item_end = self.at + length as usize;
                        if level != Level::Fragments {
                            self.level(item_end, Level::Bounded, depth + 1)?;
                        }
                        self.at = item_end;
                    }
                }
                continue;
            }
            let (vr, length, header) = if explicit {
                let vr = [self.bytes[self.at + 4], self.bytes[self.at + 5]];
                let long = !has_short_length(&vr);
                if long {
                    let Some(length) = self.u32(self.at + 8, big_endian) else {
                        return Ok(());
                    };
                    (vr, length, 12)
                } else {
                    let Some(length) = self.u16(self.at + 6, big_endian) else {
                        return Ok(());
                    };
                    (vr, u32::from(length), 8)
                }
            } else {
                let Some(length) = self.u32(self.at + 4, big_endian) else {
                    return Ok(());
                };
                let is_sequence = StandardDataDictionary
                    .by_tag(dicom_core::Tag(group, element))
                    .is_some_and(|e| e.vr().relaxed() == dicom_core::VR::SQ);
                (if is_sequence { *b"SQ" } else { *b"??" }, length, 8)
            };
            self.at += header;
            let pixel_data = tag == (0x7FE0, 0x0010);
            if length == UNDEFINED {
                if pixel_data {
                    self.level(end, Level::Fragments, depth + 1)?;
                } else {
                    // SQ, UN (an implicit-VR sequence inside explicit VR), or a private tag read as one.
                    self.level(end, Level::Sequence, depth + 1)?;
                }
                continue;
            }
            self.claim(tag, length, end)?;
            let value_end = self.at + length as usize;
            if &vr == b"SQ" {
                self.level(value_end, Level::Bounded, depth + 1)?;
            }
            self.at = value_end;
        }
        Ok(())
    }
}

/// Checks a Part 10 file's declared lengths (or a bare data set's, in implicit VR little endian). `Err` says
/// which element claims more than there is.
pub(crate) fn check(bytes: &[u8], limits: &ReadLimits) -> Result<(), String> {
    let start = if bytes.get(128..132) == Some(b"DICM") {
        132
    } else if bytes.starts_with(b"DICM") {
        4
    } else {
        let mut walk = Walk {
            bytes,
            at: 0,
            encoding: Encoding {
                explicit: false,
                big_endian: false,
            },
        };
        return walk.level(bytes.len(), Level::Bounded, 0);
    };
    // The file meta group: explicit VR little endian, group 0002 only.
    let mut walk = Walk {
        bytes,
        at: start,
        encoding: Encoding {
            explicit: true,
            big_endian: false,
        },
    };
    let mut transfer_syntax = String::new();
    // Where (0002,0000) says the group ends: the parser may trust it over the elements themselves.
    let mut group_end: Option<usize> = None;
    while walk.u16(walk.at, false) == Some(0x0002) {
        let element = walk.u16(walk.at + 2, false).unwrap_or(0);
        let before = walk.at;
        // One element at a time, so that the group's end is found without its length element.
        let Some(length) = walk.u16(walk.at + 6, false) else {
            return Ok(());
        };
        let vr = bytes.get(walk.at + 4..walk.at + 6).unwrap_or_default();
        let short = has_short_length(vr);
        let (length, header) = if !short {
            match walk.u32(walk.at + 8, false) {
                Some(l) => (l, 12),
                None => return Ok(()),
            }
        } else {
            (u32::from(length), 8)
        };
        walk.at += header;
        walk.claim((0x0002, element), length, bytes.len())?;
        if element == 0x0000 && length == 4 {
            group_end = walk
                .u32(walk.at, false)
                .map(|n| walk.at + 4 + n as usize)
                .filter(|&end| end <= bytes.len());
        }
        if element == 0x0010 {
            transfer_syntax = String::from_utf8_lossy(&bytes[walk.at..walk.at + length as usize])
                .trim_end_matches(['\0', ' '])
                .to_owned();
        }
        walk.at += length as usize;
        debug_assert!(walk.at > before);
    }
    let data_set = walk.at;
    match transfer_syntax.as_str() {
        "1.2.840.10008.1.2" => {
            walk.encoding = Encoding {
                explicit: false,
                big_endian: false,
            }
        }
        "1.2.840.10008.1.2.2" => {
            walk.encoding = Encoding {
                explicit: true,
                big_endian: true,
            }
        }
        "1.2.840.10008.1.2.1.99" => {
            let mut inflated = Vec::new();
            flate2::read::DeflateDecoder::new(&bytes[data_set..])
                .take(limits.max_decompressed_bytes + 1)
                .read_to_end(&mut inflated)
                .map_err(|e| format!("the deflated data set cannot be inflated: {e}"))?;
            if inflated.len() as u64 > limits.max_decompressed_bytes {
                return Err(
                    "the deflated data set inflates to more than the configured limit".into(),
                );
            }
            let mut inner = Walk {
                bytes: &inflated,
                at: 0,
                encoding: Encoding {
                    explicit: true,
                    big_endian: false,
                },
            };
            return inner.level(inflated.len(), Level::Bounded, 0);
        }
        // Explicit VR little endian, and every compressed syntax (whose data sets are encoded so).
        _ => {}
    }
    walk.level(bytes.len(), Level::Bounded, 0)?;
    if let Some(start) = group_end.filter(|&end| end != data_set) {
        walk.at = start;
        walk.level(bytes.len(), Level::Bounded, 0)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn part10(data_set: &[u8], transfer_syntax: &str) -> Vec<u8> {
        let mut ts = transfer_syntax.as_bytes().to_vec();
        if ts.len() % 2 == 1 {
            ts.push(0);
        }
        let mut out = vec![0u8; 128];
        out.extend_from_slice(b"DICM");
        out.extend_from_slice(&[0x02, 0x00, 0x10, 0x00, b'U', b'I']);
        out.extend_from_slice(&(ts.len() as u16).to_le_bytes());
        out.extend_from_slice(&ts);
        out.extend_from_slice(data_set);
        out
    }

    #[test]
    fn a_claim_beyond_the_file_is_named() {
        // (7FE0,0010) OW, 4-byte length 1.5 GB, and 4 bytes of data.
        let mut data = vec![0xE0, 0x7F, 0x10, 0x00, b'O', b'W', 0, 0];
        data.extend_from_slice(&1_500_000_000u32.to_le_bytes());
        data.extend_from_slice(&[1, 2, 3, 4]);
        let err = check(
            &part10(&data, "1.2.840.10008.1.2.1"),
            &ReadLimits::default(),
        )
        .unwrap_err();
        assert_eq!(
            err,
            "element (7FE0,0010) declares 1500000000 bytes but only 4 remain"
        );
    }

    #[test]
    fn nested_sequences_of_both_lengths_and_fragments_are_walked() {
        let le = |v: u32| v.to_le_bytes();
        let mut data = Vec::new();
        // (0008,1140) SQ undefined length { item undefined { (0008,1150) UI "1.2" } item delimiter } seq delimiter
        data.extend_from_slice(&[0x08, 0x00, 0x40, 0x11, b'S', b'Q', 0, 0]);
        data.extend_from_slice(&le(UNDEFINED));
        data.extend_from_slice(&[0xFE, 0xFF, 0x00, 0xE0]);
        data.extend_from_slice(&le(UNDEFINED));
        data.extend_from_slice(&[
            0x08, 0x00, 0x50, 0x11, b'U', b'I', 4, 0, b'1', b'.', b'2', 0,
        ]);
        data.extend_from_slice(&[0xFE, 0xFF, 0x0D, 0xE0, 0, 0, 0, 0]);
        data.extend_from_slice(&[0xFE, 0xFF, 0xDD, 0xE0, 0, 0, 0, 0]);
        // Encapsulated pixel data: empty offset table, one 4-byte fragment, delimiter.
        data.extend_from_slice(&[0xE0, 0x7F, 0x10, 0x00, b'O', b'B', 0, 0]);
        data.extend_from_slice(&le(UNDEFINED));
        data.extend_from_slice(&[0xFE, 0xFF, 0x00, 0xE0, 0, 0, 0, 0]);
        data.extend_from_slice(&[0xFE, 0xFF, 0x00, 0xE0]);
        data.extend_from_slice(&le(4));
        data.extend_from_slice(&[0xFF, 0xD8, 0xFF, 0xD9]);
        data.extend_from_slice(&[0xFE, 0xFF, 0xDD, 0xE0, 0, 0, 0, 0]);
        check(
            &part10(&data, "1.2.840.10008.1.2.4.90"),
            &ReadLimits::default(),
        )
        .unwrap();
        // A fragment claiming more than is left.
        let mut bad = data.clone();
        let at = bad.len() - 16;
        bad[at..at + 4].copy_from_slice(&le(4000));
        let err = check(
            &part10(&bad, "1.2.840.10008.1.2.4.90"),
            &ReadLimits::default(),
        )
        .unwrap_err();
        assert!(err.contains("(FFFE,E000) declares 4000 bytes"), "{err}");
    }
}
