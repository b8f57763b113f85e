//! PLUS toolkit sequence files (`.igs.mha`, `.seq.mha`, `.mha`/`.mhd`, and `.igs.nrrd`): a MetaImage (or NRRD) header whose
//! `Seq_FrameNNNN_<Field>` entries carry each frame's timestamp and, per tool, a 4×4 `…Transform` (row-major,
//! tool to tracker, mm) with its `…TransformStatus`. Tracker-only buffers declare `DimSize = 0 0 N`. A 4 × 4 matrix
//! under another name is read as a tool too, and any other field is named in the warnings.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3};

use super::{Dof, Sample, SampleStatus, Tool, TrackingLog};
use crate::formats::metaimage::{parse_header, MetaHeader};
use crate::FormatError;

/// What PLUS writes beside the transforms in each frame: its time stamps, frame number and statuses (a status
/// of a transform, or of a matrix field without the suffix, is read with it).
fn is_frame_bookkeeping(field: &str, fields: &BTreeMap<&str, &str>) -> bool {
    matches!(
        field,
        "Timestamp" | "UnfilteredTimestamp" | "FrameNumber" | "ImageStatus"
    ) || field
        .strip_suffix("Status")
        .is_some_and(|of| of.ends_with("Transform") || fields.contains_key(of))
}

/// Sixteen numbers: a 4 × 4 matrix written row by row.
fn is_matrix(value: &str) -> bool {
    let mut n = 0;
    for word in value.split_whitespace() {
        if word.parse::<f64>().is_err() {
            return false;
        }
        n += 1;
    }
    n == 16
}

/// `NeedleToTrackerTransform` → `Needle`; `StylusTipToReferenceTransform` → `StylusTipToReference`.
fn tool_name(field: &str) -> &str {
    field
        .strip_suffix("ToTrackerTransform")
        .or_else(|| field.strip_suffix("Transform"))
        .filter(|n| !n.is_empty())
        .unwrap_or(field)
}

fn matrix(file: &str, key: &str, text: &str) -> Result<Matrix4<f64>, FormatError> {
    let values: Vec<f64> = text
        .split_whitespace()
        .map(|n| n.parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| FormatError::new(file, format!("{key} is not a list of numbers")))?;
    match values.len() {
        16 => Ok(Matrix4::from_row_slice(&values)),
        12 => {
            let mut m = Matrix4::identity();
            m.fixed_view_mut::<3, 4>(0, 0)
                .copy_from(&nalgebra::Matrix3x4::from_row_slice(&values));
            Ok(m)
        }
        n => Err(FormatError::new(
            file,
            format!("{key} has {n} numbers, not 16"),
        )),
    }
}

/// The rotation nearest to a (possibly not quite orthonormal) 3×3 block, and how far the block was from one.
pub(crate) fn nearest_rotation(m: &Matrix3<f64>) -> (UnitQuaternion<f64>, f64) {
    let svd = m.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return (UnitQuaternion::identity(), f64::INFINITY);
    };
    let mut r = u * v_t;
    if r.determinant() < 0.0 {
        let mut u = u;
        let flipped = -u.column(2);
        u.set_column(2, &flipped);
        r = u * v_t;
    }
    let off = (m - r).abs().max();
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    // Entries so large that the decomposition itself loses its way give no rotation at all.
    let rotation_ok = (q.norm() - 1.0).abs() < 1e-9 && (r.determinant() - 1.0).abs() < 1e-6;
    if !off.is_finite() || !rotation_ok {
        return (UnitQuaternion::identity(), f64::INFINITY);
    }
    (q, off)
}

/// The header of a PLUS `.igs.nrrd`: NRRD fields (`sizes: …`, read as `DimSize`) and key/value pairs
/// (`Seq_Frame0000_Timestamp:=…`), up to the blank line that ends it.
fn nrrd_header(file: &str, bytes: &[u8]) -> Result<MetaHeader, FormatError> {
    let mut header = MetaHeader::default();
    let end = bytes
        .windows(2)
        .position(|w| w == b"\n\n")
        .map_or(bytes.len(), |n| n + 2);
    let text = std::str::from_utf8(&bytes[..end])
        .map_err(|_| FormatError::new(file, "the NRRD header is not text"))?;
    for line in text.lines().skip(1) {
        let line = line.trim_end_matches('\r');
        if line.is_empty() {
            break;
        }
        if line.starts_with('#') {
            continue;
        }
        if let Some((key, value)) = line.split_once(":=") {
            header
                .fields
                .push((key.trim().to_owned(), value.trim().to_owned()));
        } else if let Some((field, value)) = line.split_once(": ") {
            let field = if field.trim().eq_ignore_ascii_case("sizes") {
                "DimSize"
            } else {
                field.trim()
            };
            header
                .fields
                .push((field.to_owned(), value.trim().to_owned()));
        } else {
            return Err(FormatError::new(
                file,
                format!("NRRD header line {line:?} is neither `field: value` nor `key:=value`"),
            ));
        }
    }
    header.data_offset = end;
    Ok(header)
}

pub fn read_plus_sequence(file: &str, bytes: &[u8]) -> Result<TrackingLog, FormatError> {
    let header = if bytes.starts_with(b"NRRD") {
        nrrd_header(file, bytes)?
    } else {
        parse_header(file, bytes)?
    };
    if !header.is_sequence() {
        return Err(FormatError::new(
            file,
            "is a MetaImage without Seq_Frame fields, not a PLUS sequence",
        ));
    }
    let mut warnings = Vec::new();
    let mut frames: BTreeMap<u64, BTreeMap<&str, &str>> = BTreeMap::new();
    for (key, value) in &header.fields {
        let Some(rest) = key
            .get(9..)
            .filter(|_| key.as_bytes()[..9].eq_ignore_ascii_case(b"Seq_Frame"))
        else {
            continue;
        };
        let Some((number, field)) = rest.split_once('_') else {
            continue;
        };
        let Ok(index) = number.parse::<u64>() else {
            return Err(FormatError::new(
                file,
                format!("{key}: {number:?} is not a frame number"),
            ));
        };
        frames
            .entry(index)
            .or_default()
            .insert(field, value.as_str());
    }
    let declared = header
        .numbers(file, "DimSize")?
        .and_then(|d| d.last().copied())
        .map(|n| n as u64);
    if let Some(declared) = declared {
        if declared != frames.len() as u64 {
            warnings.push(format!(
                "the header declares {declared} frames but {} have fields; the fields are read",
                frames.len()
            ));
        }
    }
    let mut tools: BTreeMap<String, Tool> = BTreeMap::new();
    // Fields that are neither a transform nor what PLUS writes beside one, by name, with how many frames have
    // them: nothing a file holds is dropped without a word.
    let mut matrices_unsuffixed: BTreeMap<&str, usize> = BTreeMap::new();
    let mut not_read: BTreeMap<&str, usize> = BTreeMap::new();
    let mut unorthonormal = 0usize;
    let mut unusable = 0usize;
    for (index, fields) in &frames {
        let time = match fields.get("Timestamp") {
            Some(t) => t.trim().parse::<f64>().map_err(|_| {
                FormatError::new(
                    file,
                    format!("Seq_Frame{index:04}_Timestamp {t:?} is not a number"),
                )
            })?,
            None => {
                return Err(FormatError::new(
                    file,
                    format!("frame {index} has no Timestamp"),
                ));
            }
        };
        for (field, value) in fields {
            if !field.ends_with("Transform") {
                if is_frame_bookkeeping(field, fields) {
                    continue;
                }
                if !is_matrix(value) {
                    *not_read.entry(field).or_default() += 1;
                    continue;
                }
                // A 4 × 4 matrix under another name (PLUS's own test data has `Seq_Frame0000_Stylus`): a tool.
                *matrices_unsuffixed.entry(field).or_default() += 1;
            }
            let key = format!("Seq_Frame{index:04}_{field}");
            let status_field = format!("{field}Status");
            let ok = fields
                .get(status_field.as_str())
                .is_none_or(|s| s.trim().eq_ignore_ascii_case("OK"));
            let m = matrix(file, &key, value)?;
            let name = tool_name(field).to_owned();
            let tool = tools.entry(name.clone()).or_insert_with(|| Tool {
                name,
                dof: Dof::Six,
                samples: Vec::new(),
            });
            if !ok {
                tool.samples.push(Sample::missing(time));
                continue;
            }
            let (rotation, off) = nearest_rotation(&m.fixed_view::<3, 3>(0, 0).into_owned());
            let position = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
            if !off.is_finite() || !position.iter().all(|p| p.is_finite()) {
                unusable += 1;
                tool.samples.push(Sample::missing(time));
                continue;
            }
            if off > 1e-3 {
                unorthonormal += 1;
            }
            tool.samples.push(Sample {
                time,
                position,
                rotation,
                status: SampleStatus::Valid,
                error: None,
            });
        }
    }
    for (field, frames) in &matrices_unsuffixed {
        warnings.push(format!(
            "the field {field} holds a 4 × 4 matrix without PLUS's …Transform suffix (in {frames} frames); read as \
             the tool {field}"
        ));
    }
    for (field, frames) in &not_read {
        warnings.push(format!(
            "the field {field} (in {frames} frames) is not a transform, nor a timestamp or status; not read"
        ));
    }
    if unorthonormal > 0 {
        warnings.push(format!(
            "{unorthonormal} transforms are not rotations (scaled or sheared); the nearest rotation was used"
        ));
    }
    if unusable > 0 {
        warnings.push(format!(
            "{unusable} transforms have no rotation near them (non-finite or huge entries); marked missing"
        ));
    }
    if tools.is_empty() {
        return Err(FormatError::new(
            file,
            "has frames but no …Transform fields (nor any other 4 × 4 matrix)",
        ));
    }
    let mut tools: Vec<Tool> = tools.into_values().collect();
    for tool in &mut tools {
        tool.samples.sort_by(|a, b| a.time.total_cmp(&b.time));
    }
    Ok(TrackingLog {
        format: "plus-sequence",
        tools,
        warnings,
    })
}

/// One frame of a PLUS sequence to write: its time stamp and its fields (`Seq_FrameNNNN_<name> = <value>`), in
/// the order given.
#[derive(Debug, Clone, PartialEq)]
pub struct PlusFrame {
    pub timestamp: f64,
    pub fields: Vec<(String, String)>,
}

/// A 4 × 4 transform as PLUS writes it: sixteen numbers, row by row.
pub fn plus_matrix(rotation: &UnitQuaternion<f64>, position: &Vector3<f64>) -> String {
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(rotation.to_rotation_matrix().matrix());
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(position);
    let numbers: Vec<String> = (0..4)
        .flat_map(|r| (0..4).map(move |c| m[(r, c)]))
        .map(|v| format!("{v}"))
        .collect();
    numbers.join(" ")
}

/// Writes a tracker-only PLUS sequence (no image data, `DimSize = 0 0 N`) of the frames given.
pub fn write_plus_frames(frames: &[PlusFrame]) -> Vec<u8> {
    let mut out = String::new();
    let _ = write!(
        out,
        "ObjectType = Image\nNDims = 3\nAnatomicalOrientation = RAI\nBinaryData = True\n\
         BinaryDataByteOrderMSB = False\nCenterOfRotation = 0 0 0\nCompressedData = False\n\
         DimSize = 0 0 {}\nElementNumberOfChannels = 1\nElementSpacing = 1 1 1\nElementType = MET_UCHAR\n\
         Offset = 0 0 0\nTransformMatrix = 1 0 0 0 1 0 0 0 1\nUltrasoundImageOrientation = ??\n",
        frames.len()
    );
    for (n, frame) in frames.iter().enumerate() {
        let _ = writeln!(out, "Seq_Frame{n:04}_Timestamp = {}", frame.timestamp);
        for (name, value) in &frame.fields {
            let _ = writeln!(out, "Seq_Frame{n:04}_{name} = {value}");
        }
    }
    out.push_str("ElementDataFile = LOCAL\n");
    out.into_bytes()
}

/// Writes a tracker-only PLUS sequence: one frame per distinct sample time; a tool without a sample at a
/// frame's time is written as an identity transform with status INVALID, as PLUS does.
pub fn write_plus_sequence(log: &TrackingLog) -> Vec<u8> {
    let mut times: Vec<f64> = log
        .tools
        .iter()
        .flat_map(|t| t.samples.iter().map(|s| s.time))
        .collect();
    times.sort_by(f64::total_cmp);
    times.dedup();
    let mut cursor = vec![0usize; log.tools.len()];
    let frames: Vec<PlusFrame> = times
        .iter()
        .map(|&time| {
            let mut fields = Vec::new();
            for (n, tool) in log.tools.iter().enumerate() {
                // PLUS field names are identifiers: "sensor a" becomes "sensora".
                let name: String = tool
                    .name
                    .chars()
                    .filter(char::is_ascii_alphanumeric)
                    .collect();
                let field = format!(
                    "{}ToTrackerTransform",
                    if name.is_empty() { "Tool" } else { &name }
                );
                let sample = tool.samples.get(cursor[n]).filter(|s| s.time == time);
                let (m, status) = match sample {
                    Some(s) => {
                        cursor[n] += 1;
                        (
                            plus_matrix(&s.rotation, &s.position),
                            if s.is_valid() { "OK" } else { "INVALID" },
                        )
                    }
                    None => (
                        plus_matrix(&UnitQuaternion::identity(), &Vector3::zeros()),
                        "INVALID",
                    ),
                };
                fields.push((field.clone(), m));
                fields.push((format!("{field}Status"), status.to_owned()));
            }
            PlusFrame {
                timestamp: time,
                fields,
            }
        })
        .collect();
    write_plus_frames(&frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tool_names_lose_their_suffix() {
        assert_eq!(tool_name("NeedleToTrackerTransform"), "Needle");
        assert_eq!(
            tool_name("StylusTipToReferenceTransform"),
            "StylusTipToReference"
        );
        assert_eq!(tool_name("Transform"), "Transform");
    }

    #[test]
    fn written_sequences_read_back() {
        let rotation = UnitQuaternion::from_euler_angles(0.1, -0.4, 1.2);
        let sample = |t: f64, x: f64| Sample {
            time: t,
            position: Vector3::new(x, -20.5, 300.25),
            rotation,
            status: SampleStatus::Valid,
            error: None,
        };
        let log = TrackingLog {
            format: "carina-csv",
            tools: vec![
                Tool {
                    name: "Tip".into(),
                    dof: Dof::Six,
                    samples: vec![sample(0.0, 1.0), sample(0.025, 2.0)],
                },
                Tool {
                    name: "Reference".into(),
                    dof: Dof::Six,
                    samples: vec![sample(0.025, 9.0)],
                },
            ],
            warnings: vec![],
        };
        let bytes = write_plus_sequence(&log);
        let back = read_plus_sequence("w.igs.mha", &bytes).unwrap();
        assert!(back.warnings.is_empty(), "{:?}", back.warnings);
        let tip = back.tool("Tip").unwrap();
        assert_eq!(tip.valid_count(), 2);
        assert!((tip.samples[1].position - Vector3::new(2.0, -20.5, 300.25)).norm() < 1e-9);
        assert!(tip.samples[1].rotation.angle_to(&rotation) < 1e-9);
        let reference = back.tool("Reference").unwrap();
        assert_eq!(reference.samples.len(), 2);
        assert_eq!(reference.valid_count(), 1);
        assert_eq!(reference.samples[0].status, SampleStatus::Missing);
    }

    #[test]
    fn a_matrix_without_the_suffix_is_a_tool_and_other_fields_are_named() {
        let identity = "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1";
        let moved = "1 0 0 10.5 0 1 0 -2 0 0 1 3 0 0 0 1";
        let header = format!(
            "ObjectType = Image\nNDims = 3\nDimSize = 0 0 2\nElementType = MET_OTHER\n\
             Seq_Frame0000_Timestamp = 1.0\nSeq_Frame0000_Stylus = {identity}\nSeq_Frame0000_StylusStatus = OK\n\
             Seq_Frame0000_ProbeToTrackerTransform = {identity}\nSeq_Frame0000_ProbeToTrackerTransformStatus = OK\n\
             Seq_Frame0000_Comment = pivot calibration\n\
             Seq_Frame0001_Timestamp = 1.1\nSeq_Frame0001_Stylus = {moved}\nSeq_Frame0001_StylusStatus = INVALID\n\
             Seq_Frame0001_ProbeToTrackerTransform = {moved}\nSeq_Frame0001_ProbeToTrackerTransformStatus = OK\n\
             Seq_Frame0001_Comment = done\nElementDataFile = LOCAL\n"
        );
        let log = read_plus_sequence("stylus.igs.mha", header.as_bytes()).unwrap();
        let stylus = log.tool("Stylus").expect("the unsuffixed matrix is a tool");
        assert_eq!(stylus.samples.len(), 2);
        assert_eq!(stylus.valid_count(), 1, "its status field is read with it");
        let probe = log.tool("Probe").unwrap();
        assert!((probe.samples[1].position - Vector3::new(10.5, -2.0, 3.0)).norm() < 1e-12);
        assert_eq!(log.tools.len(), 2);
        let said = log.warnings.join("\n");
        assert!(
            said.contains("Stylus holds a 4 × 4 matrix") && said.contains("(in 2 frames)"),
            "{said}"
        );
        assert!(
            said.contains("the field Comment (in 2 frames) is not a transform"),
            "{said}"
        );
        assert!(!said.contains("StylusStatus"), "{said}");
    }
}
