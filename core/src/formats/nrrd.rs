//! NRRD (`.nrrd`, and `.nhdr` with a detached data file): raw, gzip and text encodings, `space`,
//! `space directions` and `space origin`, converted to LPS. No maintained Rust crate reads it.

use std::path::Path;

use flate2::read::GzDecoder;
use nalgebra::{Matrix3, Vector3};

use super::samples::{self, ElementType, Rescale};
use super::{file_label, read_up_to, VolumeFile};
use crate::error::{FormatError, ReadLimits};
use crate::volume::CtVolume;

fn element_type(file: &str, name: &str) -> Result<ElementType, FormatError> {
    let n = name.trim().to_ascii_lowercase();
    Ok(match n.as_str() {
        "signed char" | "int8" | "int8_t" => ElementType::I8,
        "uchar" | "unsigned char" | "uint8" | "uint8_t" => ElementType::U8,
        "short" | "short int" | "signed short" | "signed short int" | "int16" | "int16_t" => {
            ElementType::I16
        }
        "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => {
            ElementType::U16
        }
        "int" | "signed int" | "int32" | "int32_t" => ElementType::I32,
        "uint" | "unsigned int" | "uint32" | "uint32_t" => ElementType::U32,
        "longlong"
        | "long long"
        | "long long int"
        | "signed long long"
        | "signed long long int"
        | "int64"
        | "int64_t" => ElementType::I64,
        "ulonglong" | "unsigned long long" | "unsigned long long int" | "uint64" | "uint64_t" => {
            ElementType::U64
        }
        "float" => ElementType::F32,
        "double" => ElementType::F64,
        _ => {
            return Err(FormatError::new(
                file,
                format!("type {name:?} cannot hold CT values"),
            ))
        }
    })
}

/// Parses `(a,b,c)` or `none`.
fn vector(file: &str, text: &str) -> Result<Option<Vector3<f64>>, FormatError> {
    let t = text.trim();
    if t.eq_ignore_ascii_case("none") {
        return Ok(None);
    }
    let inner = t
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| FormatError::new(file, format!("{t:?} is not a vector like (1,0,0)")))?;
    let v: Vec<f64> = inner
        .split(',')
        .map(|n| n.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| FormatError::new(file, format!("{t:?} is not a vector of numbers")))?;
    if v.len() != 3 {
        return Err(FormatError::new(
            file,
            format!("{t:?} does not have 3 components"),
        ));
    }
    Ok(Some(Vector3::new(v[0], v[1], v[2])))
}

/// Splits `space directions` into its vectors: `(1,0,0) (0,1,0) none`.
fn vectors(file: &str, text: &str) -> Result<Vec<Option<Vector3<f64>>>, FormatError> {
    let mut out = Vec::new();
    let mut rest = text.trim();
    while !rest.is_empty() {
        if let Some(after) = rest.strip_prefix("none") {
            out.push(None);
            rest = after.trim_start();
            continue;
        }
        let end = rest.find(')').ok_or_else(|| {
            FormatError::new(file, format!("space directions {text:?} is not closed"))
        })?;
        out.push(vector(file, &rest[..=end])?);
        rest = rest[end + 1..].trim_start();
    }
    Ok(out)
}

/// Sign changes that take a NRRD `space` to LPS.
fn space_to_lps(file: &str, space: &str) -> Result<Vector3<f64>, FormatError> {
    Ok(match space.trim().to_ascii_lowercase().as_str() {
        "left-posterior-superior" | "lps" => Vector3::new(1.0, 1.0, 1.0),
        "right-anterior-superior" | "ras" => Vector3::new(-1.0, -1.0, 1.0),
        "left-anterior-superior" | "las" => Vector3::new(1.0, -1.0, 1.0),
        "scanner-xyz" | "3d-right-handed" => Vector3::new(1.0, 1.0, 1.0),
        other => {
            return Err(FormatError::new(
                file,
                format!("space {other:?} is not a 3-D patient space"),
            ))
        }
    })
}

pub fn read(path: &Path, limits: &ReadLimits) -> Result<VolumeFile, FormatError> {
    let file = file_label(path);
    let bytes = std::fs::read(path).map_err(|e| FormatError::io(&file, e))?;
    read_inner(&file, &bytes, path.parent(), limits)
}

pub fn read_bytes(
    file: &str,
    bytes: &[u8],
    limits: &ReadLimits,
) -> Result<VolumeFile, FormatError> {
    read_inner(file, bytes, None, limits)
}

pub fn sniff(bytes: &[u8]) -> bool {
    bytes.starts_with(b"NRRD000")
}

fn read_inner(
    file: &str,
    bytes: &[u8],
    folder: Option<&Path>,
    limits: &ReadLimits,
) -> Result<VolumeFile, FormatError> {
    if !sniff(bytes) {
        return Err(FormatError::new(
            file,
            "is not NRRD: it does not start with NRRD000",
        ));
    }
    let mut fields: Vec<(String, String)> = Vec::new();
    let mut at = 0;
    let mut first = true;
    while at < bytes.len() {
        let end = bytes[at..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |n| at + n + 1);
        let line = String::from_utf8_lossy(&bytes[at..end])
            .trim_end_matches(['\r', '\n'])
            .to_owned();
        at = end;
        if first {
            first = false;
            continue;
        }
        if line.is_empty() {
            break;
        }
        if line.starts_with('#') || line.contains(":=") {
            continue;
        }
        let (key, value) = line.split_once(": ").ok_or_else(|| {
            FormatError::new(file, format!("header line {line:?} is not `field: value`"))
        })?;
        fields.push((key.trim().to_ascii_lowercase(), value.trim().to_owned()));
    }
    let get = |k: &str| {
        fields
            .iter()
            .find(|(key, _)| key == k)
            .map(|(_, v)| v.as_str())
    };
    let need = |k: &str| {
        get(k).ok_or_else(|| FormatError::new(file, format!("the `{k}` field is missing")))
    };
    let ty = element_type(file, need("type")?)?;
    let dimension: usize = need("dimension")?
        .parse()
        .map_err(|_| FormatError::new(file, "dimension is not a number"))?;
    let sizes: Vec<u64> = need("sizes")?
        .split_whitespace()
        .map(|s| s.parse::<u64>())
        .collect::<Result<_, _>>()
        .map_err(|_| FormatError::new(file, "sizes is not a list of whole numbers"))?;
    if sizes.len() != dimension || sizes.contains(&0) {
        return Err(FormatError::new(
            file,
            format!("sizes {sizes:?} does not match dimension {dimension}"),
        ));
    }
    let mut warnings = Vec::new();
    let directions = get("space directions")
        .map(|d| vectors(file, d))
        .transpose()?;
    // Axes with a direction are spatial; any other axis must have size 1 for this to be one CT volume.
    let spatial: Vec<usize> = match &directions {
        Some(d) => {
            if d.len() != dimension {
                return Err(FormatError::new(
                    file,
                    format!(
                        "space directions has {} entries for {dimension} axes",
                        d.len()
                    ),
                ));
            }
            (0..dimension).filter(|&n| d[n].is_some()).collect()
        }
        None => (0..dimension).collect(),
    };
    if spatial.len() > 3
        || spatial.len() < 2
        || (0..dimension).any(|n| !spatial.contains(&n) && sizes[n] != 1)
    {
        return Err(FormatError::new(
            file,
            format!("has axes of sizes {sizes:?}; carina reads one 2-D or 3-D scalar volume"),
        ));
    }
    let mut dims = [1usize; 3];
    for (slot, &axis) in spatial.iter().enumerate() {
        dims[slot] = sizes[axis] as usize;
    }
    let voxels: u64 = super::declared_count(sizes.iter().copied());
    if voxels > limits.max_voxels {
        return Err(FormatError::over_limit(
            file,
            format!(
                "declares {voxels} voxels, over the limit of {}",
                limits.max_voxels
            ),
        ));
    }
    let (spacing, origin, direction) = match (&directions, get("space")) {
        (Some(d), Some(space)) => {
            let flip = space_to_lps(file, space)?;
            let mut spacing = [1.0; 3];
            let mut direction = Matrix3::identity();
            for (slot, &axis) in spatial.iter().enumerate() {
                let v = d[axis].unwrap_or_else(Vector3::zeros).component_mul(&flip);
                spacing[slot] = v.norm();
                if spacing[slot] > 0.0 {
                    direction.set_column(slot, &(v / spacing[slot]));
                }
            }
            if spatial.len() == 2 {
                let normal = direction.column(0).cross(&direction.column(1));
                direction.set_column(2, &normal.normalize());
            }
            let origin = get("space origin")
                .map(|o| vector(file, o))
                .transpose()?
                .flatten()
                .map_or(Vector3::zeros(), |o| o.component_mul(&flip));
            if let Some(units) = get("space units") {
                if !units
                    .split_whitespace()
                    .all(|u| u.trim_matches('"') == "mm")
                {
                    warnings.push(format!("space units are {units}; millimetres assumed"));
                }
            }
            (spacing, [origin.x, origin.y, origin.z], direction)
        }
        (None, space) => {
            if space.is_some() {
                warnings.push(
                    "space is given without space directions; axes taken as the space's own".into(),
                );
            }
            let spacings: Vec<f64> = get("spacings")
                .map(|s| {
                    s.split_whitespace()
                        .filter_map(|n| n.parse().ok())
                        .collect()
                })
                .unwrap_or_default();
            let spacing = [0, 1, 2].map(|n| {
                spacings
                    .get(n)
                    .copied()
                    .filter(|s: &f64| s.is_finite() && *s > 0.0)
                    .unwrap_or(1.0)
            });
            warnings.push(
                "no space directions: an axis-aligned volume at the origin is assumed".into(),
            );
            (spacing, [0.0; 3], Matrix3::identity())
        }
        (Some(_), None) => {
            return Err(FormatError::new(
                file,
                "space directions is given without a space",
            ))
        }
    };

    let needed = voxels * ty.size() as u64;
    let detached;
    let (stored, label): (&[u8], String) = match get("data file").or(get("datafile")) {
        None => (&bytes[at..], file.to_owned()),
        Some(name) if name.starts_with("LIST") || name.contains('%') => {
            return Err(FormatError::unsupported(
                file,
                format!("data file {name} (one file per slice) is not supported"),
            ))
        }
        Some(name) => {
            let folder = folder.ok_or_else(|| {
                FormatError::new(
                    file,
                    format!("its voxels are in the separate file {name}, which was not given"),
                )
            })?;
            let path = folder.join(name);
            let label = file_label(&path);
            detached = std::fs::read(&path).map_err(|e| FormatError::io(&label, e))?;
            (detached.as_slice(), label)
        }
    };
    let encoding = get("encoding").unwrap_or("raw").to_ascii_lowercase();
    let big_endian = get("endian").is_some_and(|e| e.eq_ignore_ascii_case("big"));
    let byte_skip: i64 = get("byte skip").and_then(|s| s.parse().ok()).unwrap_or(0);
    let values = match encoding.as_str() {
        "raw" | "gz" | "gzip" => {
            let stored = match byte_skip {
                -1 if encoding == "raw" => &stored[stored.len().saturating_sub(needed as usize)..],
                n if n > 0 => stored.get(n as usize..).unwrap_or_default(),
                _ => stored,
            };
            let raw = if encoding == "raw" {
                stored[..stored.len().min(needed as usize)].to_vec()
            } else {
                read_up_to(&mut GzDecoder::new(stored), needed).map_err(|e| {
                    FormatError::new(&label, format!("gzip voxel data is damaged: {e}"))
                })?
            };
            if (raw.len() as u64) < needed {
                return Err(FormatError::new(
                    &label,
                    format!(
                        "holds {} bytes of voxel data, but the header declares {needed}",
                        raw.len()
                    ),
                ));
            }
            samples::decode(&raw, ty, big_endian, voxels as usize, Rescale::IDENTITY)
        }
        "txt" | "text" | "ascii" => {
            let text = String::from_utf8_lossy(stored);
            let numbers: Vec<f64> = text
                .split_whitespace()
                .take(voxels as usize)
                .map(|n| n.parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|_| {
                    FormatError::new(
                        &label,
                        "text voxel data holds something that is not a number",
                    )
                })?;
            if (numbers.len() as u64) < voxels {
                return Err(FormatError::new(
                    &label,
                    format!(
                        "holds {} values, but the header declares {voxels}",
                        numbers.len()
                    ),
                ));
            }
            let raw: Vec<u8> = numbers.iter().flat_map(|v| v.to_le_bytes()).collect();
            samples::decode(
                &raw,
                ElementType::F64,
                false,
                voxels as usize,
                Rescale::IDENTITY,
            )
        }
        other => {
            return Err(FormatError::unsupported(
                file,
                format!("encoding {other} is not supported (raw, gzip and text are)"),
            ))
        }
    };
    let volume = CtVolume::new(dims, spacing, origin, direction, values)
        .map_err(|e| FormatError::new(file, e.to_string()))?;
    Ok(VolumeFile {
        volume,
        format: "nrrd",
        warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::Voxels;

    #[test]
    fn slicer_style_ras_gzip_file_is_read_into_lps() {
        let values: Vec<u8> = [-1000i16, 0, 40, 1200]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        std::io::Write::write_all(&mut gz, &values).unwrap();
        let mut bytes = b"NRRD0004\n# Complete NRRD file format specification at:\ntype: short\ndimension: 3\n\
            space: right-anterior-superior\nsizes: 2 2 1\nspace directions: (0.5,0,0) (0,0.5,0) (0,0,2)\n\
            kinds: domain domain domain\nendian: little\nencoding: gzip\nspace origin: (10,20,-30)\n\n"
            .to_vec();
        bytes.extend(gz.finish().unwrap());
        let f = read_bytes("ct.nrrd", &bytes, &ReadLimits::default()).unwrap();
        assert_eq!(f.volume.dims(), [2, 2, 1]);
        assert_eq!(f.volume.spacing(), [0.5, 0.5, 2.0]);
        assert_eq!(f.volume.origin(), [-10.0, -20.0, -30.0]);
        assert_eq!(
            f.volume.direction(),
            Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0))
        );
        assert_eq!(f.volume.voxels(), &Voxels::I16(vec![-1000, 0, 40, 1200]));
    }

    #[test]
    fn text_encoding_and_a_singleton_axis() {
        let bytes = b"NRRD0005\ntype: float\ndimension: 4\nsizes: 1 2 1 1\nspace: LPS\n\
            space directions: none (1,0,0) (0,1,0) (0,0,1)\nencoding: ascii\n\n-5.5 7\n";
        let f = read_bytes("t.nrrd", bytes, &ReadLimits::default()).unwrap();
        assert_eq!(f.volume.dims(), [2, 1, 1]);
        assert_eq!(f.volume.voxels(), &Voxels::F32(vec![-5.5, 7.0]));
    }

    #[test]
    fn broken_files_say_why() {
        let short = b"NRRD0004\ntype: short\ndimension: 3\nsizes: 4 4 4\nencoding: raw\n\n\x01\x02";
        assert!(read_bytes("s.nrrd", short, &ReadLimits::default())
            .unwrap_err()
            .problem
            .contains("declares 128"));
        let bz = b"NRRD0004\ntype: short\ndimension: 3\nsizes: 1 1 1\nencoding: bzip2\n\n";
        assert!(read_bytes("b.nrrd", bz, &ReadLimits::default())
            .unwrap_err()
            .problem
            .contains("bzip2"));
        let rgb = b"NRRD0004\ntype: uchar\ndimension: 4\nsizes: 3 2 2 2\nspace: RAS\nspace directions: none (1,0,0) (0,1,0) (0,0,1)\nencoding: raw\n\n";
        assert!(read_bytes("rgb.nrrd", rgb, &ReadLimits::default())
            .unwrap_err()
            .problem
            .contains("one 2-D or 3-D scalar"));
        assert!(read_bytes("x.nrrd", b"P6 1 1 255", &ReadLimits::default()).is_err());
    }
}
