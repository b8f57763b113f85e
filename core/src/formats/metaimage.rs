//! MetaImage (`.mha`, and `.mhd` with a detached data file), as written by ITK, PLUS and 3D Slicer.
//! No maintained Rust crate reads it; the format is a short text header of `Key = Value` lines ending with
//! `ElementDataFile`, followed (in `.mha`) by the raw or zlib-compressed samples.
//!
//! `TransformMatrix` holds, row by row, the direction cosines of the i, j and k axes (ITK's reading of it);
//! `Offset` (also `Position`, `Origin`) is the centre of the first voxel. ITK's world is LPS, like carina's.

use std::io::Write;
use std::path::{Path, PathBuf};

use flate2::read::ZlibDecoder;
use nalgebra::Matrix3;

use super::samples::{self, ElementType, Rescale};
use super::{file_label, read_up_to, VolumeFile};
use crate::error::{FormatError, ReadLimits};
use crate::volume::{CtVolume, Voxels};

/// The `Key = Value` header of a MetaImage file, in file order.
#[derive(Debug, Clone, Default)]
pub struct MetaHeader {
    pub fields: Vec<(String, String)>,
    /// Where the data begins in the file, just after the `ElementDataFile` line.
    pub data_offset: usize,
}

impl MetaHeader {
    /// Keys are matched without regard to case: writers differ.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.fields
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(key))
            .map(|(_, v)| v.as_str())
    }

    pub fn numbers(&self, file: &str, key: &str) -> Result<Option<Vec<f64>>, FormatError> {
        self.get(key)
            .map(|v| {
                v.split_whitespace()
                    .map(|n| {
                        n.parse::<f64>().map_err(|_| {
                            FormatError::new(file, format!("{key} has {n:?}, not a number"))
                        })
                    })
                    .collect()
            })
            .transpose()
    }

    /// PLUS sequence metafiles carry per-frame fields `Seq_Frame0000_…`; they hold tracking (and video), not CT.
    pub fn is_sequence(&self) -> bool {
        self.fields
            .iter()
            .any(|(k, _)| k.len() > 9 && k.as_bytes()[..9].eq_ignore_ascii_case(b"Seq_Frame"))
    }

    pub fn flag(&self, key: &str) -> bool {
        self.get(key)
            .is_some_and(|v| v.eq_ignore_ascii_case("true") || v == "1")
    }
}

/// Parses the header from the start of `bytes`. The data, if any, follows at `data_offset`.
pub fn parse_header(file: &str, bytes: &[u8]) -> Result<MetaHeader, FormatError> {
    let mut header = MetaHeader::default();
    let mut at = 0;
    while at < bytes.len() {
        let end = bytes[at..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |n| at + n + 1);
        let line = &bytes[at..end];
        at = end;
        let text = std::str::from_utf8(line)
            .map_err(|_| {
                FormatError::new(
                    file,
                    "the MetaImage header is not text before ElementDataFile",
                )
            })?
            .trim();
        if text.is_empty() {
            continue;
        }
        let Some((key, value)) = text.split_once('=') else {
            return Err(FormatError::new(
                file,
                format!("header line {text:?} is not `Key = Value`"),
            ));
        };
        let key = key.trim().to_owned();
        let last = key.eq_ignore_ascii_case("ElementDataFile");
        header.fields.push((key, value.trim().to_owned()));
        if last {
            header.data_offset = at;
            return Ok(header);
        }
    }
    if header.fields.is_empty() {
        return Err(FormatError::empty(file, "is empty"));
    }
    Err(FormatError::new(
        file,
        "the MetaImage header has no ElementDataFile line",
    ))
}

pub fn element_type(file: &str, name: &str) -> Result<ElementType, FormatError> {
    Ok(match name.to_ascii_uppercase().as_str() {
        "MET_UCHAR" => ElementType::U8,
        "MET_CHAR" => ElementType::I8,
        "MET_USHORT" => ElementType::U16,
        "MET_SHORT" => ElementType::I16,
        "MET_UINT" | "MET_ULONG" => ElementType::U32,
        "MET_INT" | "MET_LONG" => ElementType::I32,
        "MET_ULONG_LONG" => ElementType::U64,
        "MET_LONG_LONG" => ElementType::I64,
        "MET_FLOAT" => ElementType::F32,
        "MET_DOUBLE" => ElementType::F64,
        other => {
            return Err(FormatError::new(
                file,
                format!("ElementType {other} cannot hold CT values"),
            ))
        }
    })
}

fn three(
    file: &str,
    key: &str,
    values: Vec<f64>,
    ndims: usize,
    fill: f64,
) -> Result<[f64; 3], FormatError> {
    if values.len() < ndims {
        return Err(FormatError::new(
            file,
            format!("{key} has {} values for {ndims} dimensions", values.len()),
        ));
    }
    Ok([0, 1, 2].map(|n| values.get(n).copied().filter(|_| n < ndims).unwrap_or(fill)))
}

/// Reads a `.mha`, or a `.mhd` whose `ElementDataFile` names a file beside it.
pub fn read(path: &Path, limits: &ReadLimits) -> Result<VolumeFile, FormatError> {
    let file = file_label(path);
    let bytes = std::fs::read(path).map_err(|e| FormatError::io(&file, e))?;
    read_inner(&file, &bytes, path.parent(), limits)
}

/// Reads a `.mha` held in memory; a detached data file cannot be followed from here.
pub fn read_bytes(
    file: &str,
    bytes: &[u8],
    limits: &ReadLimits,
) -> Result<VolumeFile, FormatError> {
    read_inner(file, bytes, None, limits)
}

fn read_inner(
    file: &str,
    bytes: &[u8],
    folder: Option<&Path>,
    limits: &ReadLimits,
) -> Result<VolumeFile, FormatError> {
    let header = parse_header(file, bytes)?;
    let mut warnings = Vec::new();
    if header.is_sequence() {
        return Err(FormatError::new(
            file,
            "is a PLUS sequence metafile (tracked frames), not a CT volume; read it as a tracking log",
        ));
    }
    if let Some(kind) = header.get("ObjectType") {
        if !kind.eq_ignore_ascii_case("Image") {
            return Err(FormatError::new(
                file,
                format!("ObjectType is {kind}, not Image"),
            ));
        }
    }
    let ndims = header
        .get("NDims")
        .and_then(|n| n.parse::<usize>().ok())
        .ok_or_else(|| FormatError::new(file, "NDims is missing or not a number"))?;
    if !(2..=3).contains(&ndims) {
        return Err(FormatError::new(
            file,
            format!("NDims is {ndims}; a CT volume has 2 or 3"),
        ));
    }
    let dim_values = header
        .numbers(file, "DimSize")?
        .ok_or_else(|| FormatError::new(file, "DimSize is missing"))?;
    let dims_f = three(file, "DimSize", dim_values, ndims, 1.0)?;
    if dims_f.iter().any(|d| *d < 1.0 || d.fract() != 0.0) {
        return Err(FormatError::new(
            file,
            format!("DimSize {dims_f:?} is not a list of positive whole numbers"),
        ));
    }
    let dims = dims_f.map(|d| d as usize);
    let channels = header
        .get("ElementNumberOfChannels")
        .and_then(|c| c.parse::<usize>().ok())
        .unwrap_or(1);
    if channels != 1 {
        return Err(FormatError::new(
            file,
            format!("has {channels} channels per voxel; CT has one"),
        ));
    }
    let ty = element_type(
        file,
        header
            .get("ElementType")
            .ok_or_else(|| FormatError::new(file, "ElementType is missing"))?,
    )?;
    let spacing_values = match header.numbers(file, "ElementSpacing")? {
        Some(s) => s,
        None => header
            .numbers(file, "ElementSize")?
            .unwrap_or_else(|| vec![1.0; ndims]),
    };
    let spacing = three(file, "ElementSpacing", spacing_values, ndims, 1.0)?;
    let origin_values = ["Offset", "Position", "Origin"]
        .iter()
        .find_map(|k| header.numbers(file, k).transpose())
        .transpose()?
        .unwrap_or_else(|| vec![0.0; ndims]);
    let origin = three(file, "Offset", origin_values, ndims, 0.0)?;
    let matrix = ["TransformMatrix", "Rotation", "Orientation"]
        .iter()
        .find_map(|k| header.numbers(file, k).transpose())
        .transpose()?;
    let direction = match matrix {
        None => Matrix3::identity(),
        Some(m) if m.len() == ndims * ndims => {
            let mut d = Matrix3::identity();
            for axis in 0..ndims {
                for row in 0..ndims {
                    d[(row, axis)] = m[axis * ndims + row];
                }
            }
            d
        }
        Some(m) => {
            return Err(FormatError::new(
                file,
                format!(
                    "TransformMatrix has {} values, not {}",
                    m.len(),
                    ndims * ndims
                ),
            ))
        }
    };
    if let Some(centre) = header.numbers(file, "CenterOfRotation")? {
        if centre.iter().any(|c| *c != 0.0) {
            warnings.push(
                "CenterOfRotation is not zero; ITK ignores it for images, and so does carina"
                    .into(),
            );
        }
    }
    let big_endian = header.flag("BinaryDataByteOrderMSB") || header.flag("ElementByteOrderMSB");
    let voxels: u64 = super::declared_count(dims.iter().map(|&d| d as u64));
    if voxels > limits.max_voxels {
        return Err(FormatError::over_limit(
            file,
            format!(
                "declares {voxels} voxels, over the limit of {}",
                limits.max_voxels
            ),
        ));
    }
    let needed = voxels * ty.size() as u64;

    let data_file = header.get("ElementDataFile").unwrap_or("LOCAL");
    let detached: Option<Vec<u8>>;
    let (stored, stored_label): (&[u8], String) = if data_file.eq_ignore_ascii_case("LOCAL") {
        (&bytes[header.data_offset..], file.to_owned())
    } else if data_file.eq_ignore_ascii_case("LIST") || data_file.contains('%') {
        return Err(FormatError::unsupported(
            file,
            format!("ElementDataFile {data_file} (one file per slice) is not supported"),
        ));
    } else {
        let folder = folder.ok_or_else(|| {
            FormatError::new(
                file,
                format!("its voxels are in the separate file {data_file}, which was not given"),
            )
        })?;
        let data_path: PathBuf = folder.join(data_file);
        let label = file_label(&data_path);
        detached = Some(std::fs::read(&data_path).map_err(|e| FormatError::io(&label, e))?);
        (detached.as_deref().unwrap_or_default(), label)
    };
    // HeaderSize = -1 means the data is the last bytes of the file; a positive value skips that many bytes.
    let stored = match header.get("HeaderSize").and_then(|h| h.parse::<i64>().ok()) {
        Some(-1) if !header.flag("CompressedData") => {
            &stored[stored.len().saturating_sub(needed as usize)..]
        }
        Some(skip) if skip > 0 => stored.get(skip as usize..).unwrap_or_default(),
        _ => stored,
    };
    let raw = if header.flag("CompressedData") {
        let declared = header
            .get("CompressedDataSize")
            .and_then(|s| s.parse::<usize>().ok());
        let compressed = match declared {
            Some(n) if n <= stored.len() => &stored[..n],
            Some(n) => {
                return Err(FormatError::new(
                    &stored_label,
                    format!(
                        "holds {} compressed bytes, but CompressedDataSize is {n}",
                        stored.len()
                    ),
                ))
            }
            None => stored,
        };
        read_up_to(&mut ZlibDecoder::new(compressed), needed).map_err(|e| {
            FormatError::new(
                &stored_label,
                format!("compressed voxel data is damaged: {e}"),
            )
        })?
    } else {
        stored[..stored.len().min(needed as usize)].to_vec()
    };
    if (raw.len() as u64) < needed {
        return Err(FormatError::new(
            &stored_label,
            format!(
                "holds {} bytes of voxel data, but the header declares {needed}",
                raw.len()
            ),
        ));
    }
    let values = samples::decode(&raw, ty, big_endian, voxels as usize, Rescale::IDENTITY);
    let volume = CtVolume::new(dims, spacing, origin, direction, values)
        .map_err(|e| FormatError::new(file, e.to_string()))?;
    Ok(VolumeFile {
        volume,
        format: "metaimage",
        warnings,
    })
}

/// ITK's three-letter orientation code: for each axis, the side it points *from*.
fn anatomical_orientation(direction: &Matrix3<f64>) -> String {
    (0..3)
        .map(|axis| {
            let c = direction.column(axis);
            let (dominant, _) = c.iter().enumerate().fold((0, 0.0), |best, (n, v)| {
                if v.abs() > best.1 {
                    (n, v.abs())
                } else {
                    best
                }
            });
            match (dominant, c[dominant] > 0.0) {
                (0, true) => 'R',
                (0, false) => 'L',
                (1, true) => 'A',
                (1, false) => 'P',
                (2, true) => 'I',
                _ => 'S',
            }
        })
        .collect()
}

#[derive(Debug, Clone, Copy, Default)]
pub struct WriteOptions {
    /// zlib-compress the samples (`CompressedData = True`).
    pub compress: bool,
}

/// Writes `path` as `.mha` (data inside) or `.mhd` (data in a `.raw` or `.zraw` file beside it).
pub fn write(path: &Path, volume: &CtVolume, options: WriteOptions) -> Result<(), FormatError> {
    let file = file_label(path);
    let fail = |e: std::io::Error| FormatError::new(&file, format!("cannot be written: {e}"));
    let mut data = samples::encode_le(volume.voxels());
    if options.compress {
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        z.write_all(&data).map_err(fail)?;
        data = z.finish().map_err(fail)?;
    }
    let detached = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mhd"));
    let data_path = path.with_extension(if options.compress { "zraw" } else { "raw" });
    let data_name = data_path
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("data.raw")
        .to_owned();
    let d = volume.direction();
    let fmt = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let matrix: Vec<f64> = (0..3)
        .flat_map(|axis| (0..3).map(move |row| d[(row, axis)]))
        .collect();
    let [nx, ny, nz] = volume.dims();
    let mut header = String::new();
    header.push_str(
        "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\n",
    );
    header.push_str(&format!(
        "CompressedData = {}\n",
        if options.compress { "True" } else { "False" }
    ));
    if options.compress {
        header.push_str(&format!("CompressedDataSize = {}\n", data.len()));
    }
    header.push_str(&format!("TransformMatrix = {}\n", fmt(&matrix)));
    header.push_str(&format!("Offset = {}\n", fmt(&volume.origin())));
    header.push_str("CenterOfRotation = 0 0 0\n");
    header.push_str(&format!(
        "AnatomicalOrientation = {}\n",
        anatomical_orientation(&d)
    ));
    header.push_str(&format!("ElementSpacing = {}\n", fmt(&volume.spacing())));
    header.push_str(&format!("DimSize = {nx} {ny} {nz}\n"));
    header.push_str(match volume.voxels() {
        Voxels::I16(_) => "ElementType = MET_SHORT\n",
        Voxels::F32(_) => "ElementType = MET_FLOAT\n",
    });
    header.push_str(&format!(
        "ElementDataFile = {}\n",
        if detached {
            data_name.as_str()
        } else {
            "LOCAL"
        }
    ));
    let mut out = header.into_bytes();
    if detached {
        std::fs::write(&data_path, &data).map_err(|e| {
            FormatError::new(file_label(&data_path), format!("cannot be written: {e}"))
        })?;
    } else {
        out.extend(data);
    }
    std::fs::write(path, out).map_err(fail)
}

/// Whether `bytes` begin like a MetaImage header.
pub fn sniff(bytes: &[u8]) -> bool {
    let head = &bytes[..bytes.len().min(4096)];
    let text = String::from_utf8_lossy(head);
    let first = text
        .lines()
        .find(|l| !l.trim().is_empty())
        .unwrap_or_default();
    let key = first.split('=').next().unwrap_or_default().trim();
    ["ObjectType", "NDims", "Comment", "ObjectSubType"]
        .iter()
        .any(|k| key.eq_ignore_ascii_case(k))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn volume() -> CtVolume {
        let a = 0.25f64;
        let direction = Matrix3::new(a.cos(), -a.sin(), 0.0, a.sin(), a.cos(), 0.0, 0.0, 0.0, 1.0);
        let voxels: Vec<f32> = (0..5 * 4 * 3).map(|n| n as f32 * 0.5 - 1000.0).collect();
        CtVolume::new(
            [5, 4, 3],
            [0.6, 0.6, 1.5],
            [-250.125, -180.5, -1405.75],
            direction,
            Voxels::F32(voxels),
        )
        .unwrap()
    }

    #[test]
    fn every_layout_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let original = volume();
        for (name, compress) in [
            ("a.mha", false),
            ("b.mha", true),
            ("c.mhd", false),
            ("d.mhd", true),
        ] {
            let path = dir.path().join(name);
            write(&path, &original, WriteOptions { compress }).unwrap();
            let back = read(&path, &ReadLimits::default()).unwrap();
            assert!(back.volume.geometry_difference(&original) < 1e-9, "{name}");
            assert_eq!(back.volume.voxels(), original.voxels(), "{name}");
        }
        assert!(dir.path().join("c.raw").exists() && dir.path().join("d.zraw").exists());
    }

    #[test]
    fn itk_style_headers_with_quirks_are_read() {
        let mut bytes = b"ObjectType = Image\r\nNDims = 3\r\nDimSize =   2  1   1\r\nElementType = MET_USHORT\r\n\
            elementspacing = 0.5 0.5 2\r\nOffset = 1 -0 2e-005\r\nBinaryDataByteOrderMSB = True\r\n\
            ElementDataFile = LOCAL\r\n"
            .to_vec();
        bytes.extend([0x04, 0x00, 0x00, 0x18]);
        let f = read_bytes("quirks.mha", &bytes, &ReadLimits::default()).unwrap();
        assert_eq!(f.volume.dims(), [2, 1, 1]);
        assert_eq!(f.volume.spacing(), [0.5, 0.5, 2.0]);
        assert_eq!(f.volume.origin(), [1.0, 0.0, 2e-5]);
        assert_eq!(f.volume.voxels(), &Voxels::I16(vec![1024, 24]));
        assert_eq!(f.volume.voxel_to_world(Vector3::new(1.0, 0.0, 0.0)).x, 1.5);
    }

    #[test]
    fn broken_headers_name_the_problem() {
        let short = b"NDims = 3\nDimSize = 10 10 10\nElementType = MET_SHORT\nElementDataFile = LOCAL\n\x01\x02";
        let err = read_bytes("short.mha", short, &ReadLimits::default()).unwrap_err();
        assert!(err.problem.contains("declares 2000"), "{err}");
        let huge = b"NDims = 3\nDimSize = 100000 100000 100000\nElementType = MET_SHORT\nElementDataFile = LOCAL\n";
        assert!(read_bytes("huge.mha", huge, &ReadLimits::default())
            .unwrap_err()
            .problem
            .contains("over the limit"));
        let rgb = b"NDims = 3\nDimSize = 1 1 1\nElementNumberOfChannels = 3\nElementType = MET_UCHAR\nElementDataFile = LOCAL\nabc";
        assert!(read_bytes("rgb.mha", rgb, &ReadLimits::default())
            .unwrap_err()
            .problem
            .contains("channels"));
        let detached =
            b"NDims = 3\nDimSize = 1 1 1\nElementType = MET_UCHAR\nElementDataFile = x.raw\n";
        assert!(read_bytes("x.mhd", detached, &ReadLimits::default())
            .unwrap_err()
            .problem
            .contains("x.raw"));
        assert!(read_bytes("none.mha", b"NDims = 3\n", &ReadLimits::default()).is_err());
    }

    #[test]
    fn sequence_metafiles_are_not_taken_for_ct() {
        let seq =
            b"ObjectType = Image\nNDims = 3\nDimSize = 1 1 1\nSeq_Frame0000_Timestamp = 1.0\n\
            ElementType = MET_UCHAR\nElementDataFile = LOCAL\n\x00";
        let err = read_bytes("track.igs.mha", seq, &ReadLimits::default()).unwrap_err();
        assert!(err.problem.contains("tracking log"), "{err}");
    }

    #[test]
    fn orientation_codes_follow_itk() {
        assert_eq!(anatomical_orientation(&Matrix3::identity()), "RAI");
        assert_eq!(
            anatomical_orientation(&Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0))),
            "LPI"
        );
    }
}
