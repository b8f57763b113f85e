//! NIfTI-1 and NIfTI-2 (`.nii`, `.nii.gz`, and `.hdr`/`.img` pairs), either byte order.
//!
//! Written here rather than through the `nifti` crate because that crate reads NIfTI-1 only and allocates from
//! the header's claims; NIfTI-2 is the same header with wider fields, so one reader serves both.
//!
//! Geometry follows the standard's methods: the sform when `sform_code > 0` (method 3), else the qform when
//! `qform_code > 0` (method 2), else pixdim scaling alone (method 1, flagged as a warning). NIfTI's world is
//! RAS; carina's is LPS, so the first two rows of the affine change sign on the way in and out.

use std::io::{Read, Write};
use std::path::Path;

use flate2::read::GzDecoder;
use nalgebra::{Matrix3, Matrix4, Quaternion, UnitQuaternion, Vector3};

use super::samples::{self, ElementType, Rescale};
use super::{file_label, is_gzip, read_up_to, VolumeFile};
use crate::error::{FormatError, ReadLimits};
use crate::volume::{CtVolume, Voxels};

#[derive(Debug, Clone, Copy, Default)]
pub struct NiftiOptions {
    /// Which volume of a 4-D file to read; without it a 4-D file is refused.
    pub volume_index: Option<usize>,
    pub limits: ReadLimits,
}

#[derive(Debug, Clone)]
struct Header {
    version: u8,
    big_endian: bool,
    dims: Vec<u64>,
    datatype: i16,
    pixdim: [f64; 8],
    vox_offset: u64,
    scl_slope: f64,
    scl_inter: f64,
    xyzt_units: i32,
    qform_code: i32,
    sform_code: i32,
    quatern: [f64; 3],
    qoffset: [f64; 3],
    srow: [[f64; 4]; 3],
    single_file: bool,
}

struct Fields<'a> {
    b: &'a [u8],
    be: bool,
}

impl Fields<'_> {
    fn bytes<const N: usize>(&self, at: usize) -> [u8; N] {
        let mut a = [0u8; N];
        a.copy_from_slice(&self.b[at..at + N]);
        if self.be {
            a.reverse();
        }
        a
    }
    fn i16(&self, at: usize) -> i16 {
        i16::from_le_bytes(self.bytes(at))
    }
    fn i32(&self, at: usize) -> i32 {
        i32::from_le_bytes(self.bytes(at))
    }
    fn i64(&self, at: usize) -> i64 {
        i64::from_le_bytes(self.bytes(at))
    }
    fn f32(&self, at: usize) -> f64 {
        f64::from(f32::from_le_bytes(self.bytes(at)))
    }
    fn f64(&self, at: usize) -> f64 {
        f64::from_le_bytes(self.bytes(at))
    }
}

fn parse_header(file: &str, b: &[u8]) -> Result<Header, FormatError> {
    let bad = |p: String| FormatError::new(file, p);
    if b.len() < 348 {
        return Err(bad(format!(
            "is {} bytes long, too short for a NIfTI header (348 bytes)",
            b.len()
        )));
    }
    let le = i32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    let be = i32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    let (version, big_endian) = match (le, be) {
        (348, _) => (1, false),
        (_, 348) => (1, true),
        (540, _) => (2, false),
        (_, 540) => (2, true),
        _ => {
            return Err(bad(format!(
                "is not NIfTI: sizeof_hdr is {le}, not 348 or 540"
            )))
        }
    };
    let f = Fields { b, be: big_endian };
    if version == 1 {
        let magic = &b[344..348];
        let single_file = match magic {
            b"n+1\0" => true,
            b"ni1\0" => false,
            _ => {
                return Err(bad(format!(
                    "NIfTI-1 magic is {magic:?}, not \"n+1\" or \"ni1\" (an Analyze 7.5 file?)"
                )))
            }
        };
        let mut dims = Vec::new();
        let ndim = f.i16(40);
        if !(1..=7).contains(&ndim) {
            return Err(bad(format!("dim[0] is {ndim}, not 1 to 7")));
        }
        for n in 1..=ndim as usize {
            let d = f.i16(40 + 2 * n);
            if d < 1 {
                return Err(bad(format!("dim[{n}] is {d}")));
            }
            dims.push(d as u64);
        }
        let mut pixdim = [0.0; 8];
        for (n, p) in pixdim.iter_mut().enumerate() {
            *p = f.f32(76 + 4 * n);
        }
        let vox_offset = f.f32(108);
        let srow = [0, 1, 2].map(|r| [0, 1, 2, 3].map(|c| f.f32(280 + 16 * r + 4 * c)));
        Ok(Header {
            version,
            big_endian,
            dims,
            datatype: f.i16(70),
            pixdim,
            vox_offset: if vox_offset.is_finite() && vox_offset >= 0.0 {
                vox_offset as u64
            } else {
                u64::MAX
            },
            scl_slope: f.f32(112),
            scl_inter: f.f32(116),
            xyzt_units: i32::from(b[123]),
            qform_code: i32::from(f.i16(252)),
            sform_code: i32::from(f.i16(254)),
            quatern: [f.f32(256), f.f32(260), f.f32(264)],
            qoffset: [f.f32(268), f.f32(272), f.f32(276)],
            srow,
            single_file,
        })
    } else {
        if b.len() < 540 {
            return Err(bad(format!(
                "is {} bytes long, too short for a NIfTI-2 header (540 bytes)",
                b.len()
            )));
        }
        let magic = &b[4..12];
        let single_file = match &magic[..4] {
            b"n+2\0" => true,
            b"ni2\0" => false,
            _ => {
                return Err(bad(format!(
                    "NIfTI-2 magic is {magic:?}, not \"n+2\" or \"ni2\""
                )))
            }
        };
        let ndim = f.i64(16);
        if !(1..=7).contains(&ndim) {
            return Err(bad(format!("dim[0] is {ndim}, not 1 to 7")));
        }
        let mut dims = Vec::new();
        for n in 1..=ndim as usize {
            let d = f.i64(16 + 8 * n);
            if d < 1 {
                return Err(bad(format!("dim[{n}] is {d}")));
            }
            dims.push(d as u64);
        }
        let mut pixdim = [0.0; 8];
        for (n, p) in pixdim.iter_mut().enumerate() {
            *p = f.f64(104 + 8 * n);
        }
        let srow = [0, 1, 2].map(|r| [0, 1, 2, 3].map(|c| f.f64(400 + 32 * r + 8 * c)));
        let vox_offset = f.i64(168);
        Ok(Header {
            version,
            big_endian,
            dims,
            datatype: f.i16(12),
            pixdim,
            vox_offset: u64::try_from(vox_offset).unwrap_or(u64::MAX),
            scl_slope: f.f64(176),
            scl_inter: f.f64(184),
            xyzt_units: f.i32(500),
            qform_code: f.i32(344),
            sform_code: f.i32(348),
            quatern: [f.f64(352), f.f64(360), f.f64(368)],
            qoffset: [f.f64(376), f.f64(384), f.f64(392)],
            srow,
            single_file,
        })
    }
}

fn element_type(file: &str, datatype: i16) -> Result<ElementType, FormatError> {
    Ok(match datatype {
        2 => ElementType::U8,
        4 => ElementType::I16,
        8 => ElementType::I32,
        16 => ElementType::F32,
        64 => ElementType::F64,
        256 => ElementType::I8,
        512 => ElementType::U16,
        768 => ElementType::U32,
        1024 => ElementType::I64,
        1280 => ElementType::U64,
        other => {
            let name = match other {
                32 | 1792 | 2048 => "complex",
                128 | 2304 => "RGB",
                1536 => "float128",
                _ => "unknown",
            };
            return Err(FormatError::new(
                file,
                format!("datatype {other} ({name}) cannot hold CT values"),
            ));
        }
    })
}

/// Millimetres per unit of the file's space.
fn space_scale(xyzt_units: i32, warnings: &mut Vec<String>) -> f64 {
    match xyzt_units & 0x07 {
        1 => 1000.0,
        3 => 0.001,
        2 => 1.0,
        _ => {
            warnings
                .push("spatial units are not given (xyzt_units = 0); millimetres assumed".into());
            1.0
        }
    }
}

/// (spacing, origin, direction) in LPS mm from the header's RAS geometry.
fn geometry(h: &Header, warnings: &mut Vec<String>) -> ([f64; 3], [f64; 3], Matrix3<f64>) {
    let mm = space_scale(h.xyzt_units, warnings);
    let ras_to_lps = Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0));
    let pix = |n: usize| {
        let p = h.pixdim[n].abs();
        if p > 0.0 && p.is_finite() {
            p
        } else {
            1.0
        }
    };
    let qform = || {
        let [b, c, d] = h.quatern;
        let a = (1.0 - (b * b + c * c + d * d)).max(0.0).sqrt();
        let rotation =
            UnitQuaternion::from_quaternion(Quaternion::new(a, b, c, d)).to_rotation_matrix();
        let qfac = if h.pixdim[0] < 0.0 { -1.0 } else { 1.0 };
        let linear = rotation.matrix()
            * Matrix3::from_diagonal(&Vector3::new(pix(1), pix(2), qfac * pix(3)));
        (linear, Vector3::from(h.qoffset))
    };
    let (linear_ras, offset_ras) = if h.sform_code > 0 {
        let m = Matrix3::from_fn(|r, c| h.srow[r][c]);
        let sform = (m, Vector3::new(h.srow[0][3], h.srow[1][3], h.srow[2][3]));
        if h.qform_code > 0 {
            let (ql, qo) = qform();
            let corner = Vector3::new(
                h.dims[0] as f64 - 1.0,
                h.dims.get(1).map_or(0.0, |&d| d as f64 - 1.0),
                h.dims.get(2).map_or(0.0, |&d| d as f64 - 1.0),
            );
            let gap = ((sform.0 * corner + sform.1) - (ql * corner + qo))
                .norm()
                .max((sform.1 - qo).norm());
            if gap > 1e-3 {
                warnings.push(format!(
                    "qform and sform disagree by up to {:.3} mm; the sform is used (NIfTI method 3)",
                    gap * mm
                ));
            }
        }
        sform
    } else if h.qform_code > 0 {
        qform()
    } else {
        warnings.push(
            "neither sform nor qform is set; geometry from pixdim alone (NIfTI method 1), origin at 0".into(),
        );
        (
            Matrix3::from_diagonal(&Vector3::new(pix(1), pix(2), pix(3))),
            Vector3::zeros(),
        )
    };
    let linear = ras_to_lps * linear_ras * mm;
    let origin = ras_to_lps * offset_ras * mm;
    let spacing = [0, 1, 2].map(|c| linear.column(c).norm());
    let mut direction = Matrix3::identity();
    for (c, &length) in spacing.iter().enumerate() {
        if length > 0.0 {
            direction.set_column(c, &(linear.column(c) / length));
        }
    }
    // Shear cannot be represented by spacing and direction cosines; say so and keep the nearest rotation.
    let gram = direction.transpose() * direction;
    if (gram - Matrix3::identity()).abs().max() > 1e-4 {
        warnings.push(
            "the affine contains shear; it was replaced by the nearest orthonormal directions"
                .into(),
        );
        let svd = direction.svd(true, true);
        if let (Some(u), Some(v_t)) = (svd.u, svd.v_t) {
            direction = u * v_t;
        }
    }
    (spacing, origin.into(), direction)
}

fn read_from(
    file: &str,
    mut source: Box<dyn Read + '_>,
    img: Option<&Path>,
    options: &NiftiOptions,
) -> Result<VolumeFile, FormatError> {
    let io = |e| FormatError::io(file, e);
    let mut header_bytes = read_up_to(&mut source, 348).map_err(io)?;
    let sizeof_hdr = header_bytes.get(..4).map(|b| {
        [
            i32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            i32::from_be_bytes([b[0], b[1], b[2], b[3]]),
        ]
    });
    if sizeof_hdr.is_some_and(|s| s.contains(&540)) {
        header_bytes.extend(read_up_to(&mut source, 540 - 348).map_err(io)?);
    }
    let h = parse_header(file, &header_bytes)?;
    let mut warnings = Vec::new();
    let ty = element_type(file, h.datatype)?;

    let spatial: Vec<u64> = (0..3)
        .map(|n| h.dims.get(n).copied().unwrap_or(1))
        .collect();
    let volumes: u64 = super::declared_count(h.dims.iter().skip(3).copied());
    if h.dims.iter().skip(4).any(|&d| d > 1) {
        return Err(FormatError::new(
            file,
            format!(
                "has {} dimensions {:?}; carina reads 3-D and 4-D files only",
                h.dims.len(),
                h.dims
            ),
        ));
    }
    let index = match (volumes, options.volume_index) {
        (1, None | Some(0)) => 0,
        (n, None) => {
            return Err(FormatError::new(
                file,
                format!(
                    "is 4-D with {n} volumes; choose one with a volume index (0 to {})",
                    n - 1
                ),
            ))
        }
        (n, Some(i)) if i as u64 >= n => {
            return Err(FormatError::new(
                file,
                format!("has {n} volumes; volume index {i} is out of range"),
            ))
        }
        (_, Some(i)) => i as u64,
    };
    let voxels: u64 = super::declared_count(spatial.iter().copied());
    if voxels > options.limits.max_voxels {
        return Err(FormatError::over_limit(
            file,
            format!(
                "declares {voxels} voxels per volume, over the limit of {}",
                options.limits.max_voxels
            ),
        ));
    }
    let volume_bytes = voxels * ty.size() as u64;
    let header_len = if h.version == 1 { 348 } else { 540 };
    let data = if h.single_file {
        if h.vox_offset < header_len as u64 {
            return Err(FormatError::new(
                file,
                format!("vox_offset {} lies inside the header", h.vox_offset),
            ));
        }
        let skip = h.vox_offset - header_len as u64 + index * volume_bytes;
        let skipped =
            std::io::copy(&mut (&mut source).take(skip), &mut std::io::sink()).map_err(io)?;
        if skipped < skip {
            return Err(FormatError::new(
                file,
                format!("ends before its voxel data at byte {}", h.vox_offset),
            ));
        }
        read_up_to(&mut source, volume_bytes).map_err(io)?
    } else {
        let img = img.ok_or_else(|| {
            FormatError::new(
                file,
                "is a .hdr header whose voxels are in a separate .img file, which was not given",
            )
        })?;
        let img_label = file_label(img);
        let bytes = std::fs::read(img).map_err(|e| FormatError::io(&img_label, e))?;
        let mut img_source: Box<dyn Read> = if is_gzip(&bytes) {
            Box::new(GzDecoder::new(std::io::Cursor::new(bytes)))
        } else {
            Box::new(std::io::Cursor::new(bytes))
        };
        let skip = h.vox_offset + index * volume_bytes;
        std::io::copy(&mut (&mut img_source).take(skip), &mut std::io::sink())
            .map_err(|e| FormatError::io(&img_label, e))?;
        read_up_to(&mut img_source, volume_bytes).map_err(|e| FormatError::io(&img_label, e))?
    };
    if (data.len() as u64) < volume_bytes {
        return Err(FormatError::new(
            file,
            format!(
                "holds {} bytes of voxel data, but its header declares {volume_bytes}",
                data.len()
            ),
        ));
    }
    let rescale = if h.scl_slope != 0.0 && h.scl_slope.is_finite() && h.scl_inter.is_finite() {
        Rescale {
            slope: h.scl_slope,
            intercept: h.scl_inter,
        }
    } else {
        Rescale::IDENTITY
    };
    let values = samples::decode(&data, ty, h.big_endian, voxels as usize, rescale);
    let (spacing, origin, direction) = geometry(&h, &mut warnings);
    let dims = [
        spatial[0] as usize,
        spatial[1] as usize,
        spatial[2] as usize,
    ];
    let volume = CtVolume::new(dims, spacing, origin, direction, values)
        .map_err(|e| FormatError::new(file, e.to_string()))?;
    Ok(VolumeFile {
        volume,
        format: if h.version == 1 { "nifti-1" } else { "nifti-2" },
        warnings,
    })
}

/// Reads a `.nii`, `.nii.gz`, or a `.hdr` with its `.img` beside it.
pub fn read(path: &Path, options: &NiftiOptions) -> Result<VolumeFile, FormatError> {
    let file = file_label(path);
    let bytes = std::fs::read(path).map_err(|e| FormatError::io(&file, e))?;
    let img = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("hdr"))
        .then(|| path.with_extension("img"))
        .filter(|p| p.exists())
        .or_else(|| {
            let name = path.file_name()?.to_str()?;
            let stem = name.strip_suffix(".hdr.gz")?;
            Some(path.with_file_name(format!("{stem}.img.gz"))).filter(|p| p.exists())
        });
    read_bytes_with_pair(&file, &bytes, img.as_deref(), options)
}

/// Reads a single-file NIfTI held in memory (an upload).
pub fn read_bytes(
    file: &str,
    bytes: &[u8],
    options: &NiftiOptions,
) -> Result<VolumeFile, FormatError> {
    read_bytes_with_pair(file, bytes, None, options)
}

fn read_bytes_with_pair(
    file: &str,
    bytes: &[u8],
    img: Option<&Path>,
    options: &NiftiOptions,
) -> Result<VolumeFile, FormatError> {
    let source: Box<dyn Read> = if is_gzip(bytes) {
        Box::new(GzDecoder::new(bytes).take(options.limits.max_decompressed_bytes))
    } else {
        Box::new(bytes)
    };
    read_from(file, source, img, options)
}

/// Whether `bytes` look like a NIfTI file (after gunzip), for format detection by content.
pub fn sniff(bytes: &[u8]) -> bool {
    let head = if is_gzip(bytes) {
        let mut out = Vec::new();
        let _ = GzDecoder::new(bytes).take(540).read_to_end(&mut out);
        out
    } else {
        bytes[..bytes.len().min(540)].to_vec()
    };
    parse_header("", &head).is_ok()
}

/// Which header [`write`] and [`encode`] produce.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NiftiVersion {
    /// 348-byte header, float32 geometry, dimensions up to 32767: what every tool reads.
    #[default]
    One,
    /// 540-byte header, float64 geometry, 64-bit dimensions.
    Two,
}

/// Writes a single-file NIfTI (`int16` or `float32`), gzip-compressed if the name ends in `.gz`, with the
/// geometry in both the sform and the qform (codes 1, scanner anatomical) and units of millimetres. NIfTI-1
/// unless asked for NIfTI-2, or a dimension exceeds NIfTI-1's 32767.
pub fn write(path: &Path, volume: &CtVolume) -> Result<(), FormatError> {
    write_version(path, volume, NiftiVersion::One)
}

pub fn write_version(
    path: &Path,
    volume: &CtVolume,
    version: NiftiVersion,
) -> Result<(), FormatError> {
    let file = file_label(path);
    let bytes = encode_version(volume, version);
    let gz = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("gz"));
    let bytes = if gz { gzip(&bytes) } else { bytes };
    std::fs::write(path, bytes)
        .map_err(|e| FormatError::new(&file, format!("cannot be written: {e}")))
}

/// Level 1: CT noise does not compress much harder at higher levels, and level 6 takes several times as long.
fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut encoder = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    // Writing into a Vec cannot fail.
    let _ = encoder.write_all(bytes);
    encoder.finish().unwrap_or_default()
}

/// The bytes of a `.nii.gz` holding `volume`.
pub fn encode_gz(volume: &CtVolume) -> Vec<u8> {
    gzip(&encode(volume))
}

/// The bytes of a single-file NIfTI-1 holding `volume` (NIfTI-2 if a dimension does not fit NIfTI-1).
pub fn encode(volume: &CtVolume) -> Vec<u8> {
    encode_version(volume, NiftiVersion::One)
}

/// What both header versions say about the geometry, in NIfTI's RAS+ convention.
struct NiftiGeometry {
    qfac: f64,
    quaternion: [f64; 3],
    origin_ras: Vector3<f64>,
    affine: Matrix4<f64>,
}

fn nifti_geometry(volume: &CtVolume) -> NiftiGeometry {
    let spacing = volume.spacing();
    let lps_to_ras = Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0));
    let direction_ras = lps_to_ras * volume.direction();
    let origin_ras = lps_to_ras * Vector3::from(volume.origin());
    // A reflection cannot be a quaternion; NIfTI carries it in qfac = pixdim[0] by flipping the k axis.
    let qfac: f64 = if direction_ras.determinant() < 0.0 {
        -1.0
    } else {
        1.0
    };
    let mut rotation = direction_ras;
    if qfac < 0.0 {
        let flipped = -rotation.column(2);
        rotation.set_column(2, &flipped);
    }
    let q = UnitQuaternion::from_matrix(&rotation);
    let q = if q.w < 0.0 {
        UnitQuaternion::new_unchecked(-q.into_inner())
    } else {
        q
    };
    let mut affine = Matrix4::identity();
    let linear = direction_ras * Matrix3::from_diagonal(&Vector3::from(spacing));
    affine.fixed_view_mut::<3, 3>(0, 0).copy_from(&linear);
    affine.fixed_view_mut::<3, 1>(0, 3).copy_from(&origin_ras);
    NiftiGeometry {
        qfac,
        quaternion: [q.i, q.j, q.k],
        origin_ras,
        affine,
    }
}

pub fn encode_version(volume: &CtVolume, version: NiftiVersion) -> Vec<u8> {
    let [nx, ny, nz] = volume.dims();
    let version = if [nx, ny, nz].iter().any(|&d| d > i16::MAX as usize) {
        NiftiVersion::Two
    } else {
        version
    };
    let (datatype, bitpix): (i16, i16) = match volume.voxels() {
        Voxels::I16(_) => (4, 16),
        Voxels::F32(_) => (16, 32),
    };
    let spacing = volume.spacing();
    let g = nifti_geometry(volume);
    let pixdim = [
        g.qfac, spacing[0], spacing[1], spacing[2], 1.0, 1.0, 1.0, 1.0,
    ];
    let put = |h: &mut Vec<u8>, at: usize, b: &[u8]| h[at..at + b.len()].copy_from_slice(b);
    let mut h;
    match version {
        NiftiVersion::One => {
            h = vec![0u8; 352];
            put(&mut h, 0, &348i32.to_le_bytes());
            let dim: [i16; 8] = [3, nx as i16, ny as i16, nz as i16, 1, 1, 1, 1];
            for (n, d) in dim.iter().enumerate() {
                put(&mut h, 40 + 2 * n, &d.to_le_bytes());
            }
            put(&mut h, 70, &datatype.to_le_bytes());
            put(&mut h, 72, &bitpix.to_le_bytes());
            for (n, p) in pixdim.iter().enumerate() {
                put(&mut h, 76 + 4 * n, &(*p as f32).to_le_bytes());
            }
            put(&mut h, 108, &352f32.to_le_bytes());
            put(&mut h, 112, &1f32.to_le_bytes());
            put(&mut h, 116, &0f32.to_le_bytes());
            h[123] = 2 | 8; // millimetres, seconds
            put(&mut h, 148, b"carina");
            put(&mut h, 252, &1i16.to_le_bytes());
            put(&mut h, 254, &1i16.to_le_bytes());
            for (n, v) in g.quaternion.iter().chain(g.origin_ras.iter()).enumerate() {
                put(&mut h, 256 + 4 * n, &(*v as f32).to_le_bytes());
            }
            for r in 0..3 {
                for c in 0..4 {
                    put(
                        &mut h,
                        280 + 16 * r + 4 * c,
                        &(g.affine[(r, c)] as f32).to_le_bytes(),
                    );
                }
            }
            put(&mut h, 344, b"n+1\0");
        }
        NiftiVersion::Two => {
            // 540-byte header, then the 4-byte extension flag (zero): data at 544.
            h = vec![0u8; 544];
            put(&mut h, 0, &540i32.to_le_bytes());
            put(&mut h, 4, b"n+2\0\r\n\x1a\n");
            put(&mut h, 12, &datatype.to_le_bytes());
            put(&mut h, 14, &bitpix.to_le_bytes());
            let dim: [i64; 8] = [3, nx as i64, ny as i64, nz as i64, 1, 1, 1, 1];
            for (n, d) in dim.iter().enumerate() {
                put(&mut h, 16 + 8 * n, &d.to_le_bytes());
            }
            for (n, p) in pixdim.iter().enumerate() {
                put(&mut h, 104 + 8 * n, &p.to_le_bytes());
            }
            put(&mut h, 168, &544i64.to_le_bytes());
            put(&mut h, 176, &1f64.to_le_bytes());
            put(&mut h, 184, &0f64.to_le_bytes());
            put(&mut h, 240, b"carina");
            put(&mut h, 344, &1i32.to_le_bytes());
            put(&mut h, 348, &1i32.to_le_bytes());
            for (n, v) in g.quaternion.iter().chain(g.origin_ras.iter()).enumerate() {
                put(&mut h, 352 + 8 * n, &v.to_le_bytes());
            }
            for r in 0..3 {
                for c in 0..4 {
                    put(
                        &mut h,
                        400 + 32 * r + 8 * c,
                        &g.affine[(r, c)].to_le_bytes(),
                    );
                }
            }
            put(&mut h, 500, &(2i32 | 8).to_le_bytes());
        }
    }
    h.extend(samples::encode_le(volume.voxels()));
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    fn volume(direction: Matrix3<f64>) -> CtVolume {
        let voxels: Vec<i16> = (0..4 * 3 * 2).map(|n| n as i16 * 10 - 1000).collect();
        CtVolume::new(
            [4, 3, 2],
            [0.75, 0.8, 1.25],
            [-177.956, 11.319, 94.302],
            direction,
            Voxels::I16(voxels),
        )
        .unwrap()
    }

    #[test]
    fn round_trip_keeps_geometry_and_values() {
        let a = 0.4f64;
        let rotations = [
            Matrix3::identity(),
            Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0)),
            Matrix3::new(a.cos(), 0.0, a.sin(), 0.0, 1.0, 0.0, -a.sin(), 0.0, a.cos()),
            Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0)),
        ];
        let dir = tempfile::tempdir().unwrap();
        for ((n, r), (version, name)) in rotations.into_iter().enumerate().flat_map(|r| {
            [
                (NiftiVersion::One, "nifti-1"),
                (NiftiVersion::Two, "nifti-2"),
            ]
            .map(|v| (r, v))
        }) {
            let original = volume(r);
            let path = dir.path().join(format!("v{n}-{name}.nii.gz"));
            write_version(&path, &original, version).unwrap();
            let back = read(&path, &NiftiOptions::default()).unwrap();
            assert_eq!(back.format, name);
            assert!(back.warnings.is_empty(), "{:?}", back.warnings);
            assert!(
                back.volume.geometry_difference(&original) < 1e-4,
                "rotation {n}: {}",
                back.volume.geometry_difference(&original)
            );
            assert_eq!(back.volume.voxels(), original.voxels());
            if version == NiftiVersion::Two {
                // float64 geometry: exact to rounding, not only to float32's 1e-5.
                assert!(back.volume.geometry_difference(&original) < 1e-9);
            }
        }
    }

    #[test]
    fn a_dimension_over_32767_is_written_as_nifti_2() {
        let long = CtVolume::new(
            [40000, 1, 1],
            [0.1, 1.0, 1.0],
            [0.0; 3],
            Matrix3::identity(),
            Voxels::I16(vec![-5; 40000]),
        )
        .unwrap();
        let bytes = encode(&long);
        let back = read_bytes("long.nii", &bytes, &NiftiOptions::default()).unwrap();
        assert_eq!(back.format, "nifti-2");
        assert_eq!(back.volume.dims(), [40000, 1, 1]);
    }

    #[test]
    fn big_endian_nifti_2_is_read() {
        // Build a NIfTI-2 header by hand, big-endian, 2×2×1 float32 with a slope.
        let mut h = vec![0u8; 544];
        h[0..4].copy_from_slice(&540i32.to_be_bytes());
        h[4..12].copy_from_slice(b"n+2\0\r\n\x1a\n");
        h[12..14].copy_from_slice(&16i16.to_be_bytes());
        h[14..16].copy_from_slice(&32i16.to_be_bytes());
        for (n, d) in [3i64, 2, 2, 1, 1, 1, 1, 1].iter().enumerate() {
            h[16 + 8 * n..24 + 8 * n].copy_from_slice(&d.to_be_bytes());
        }
        for (n, p) in [1.0f64, 2.0, 2.0, 3.0].iter().enumerate() {
            h[104 + 8 * n..112 + 8 * n].copy_from_slice(&p.to_be_bytes());
        }
        h[168..176].copy_from_slice(&544i64.to_be_bytes());
        h[176..184].copy_from_slice(&2.0f64.to_be_bytes());
        h[184..192].copy_from_slice(&(-1024.0f64).to_be_bytes());
        h[348..352].copy_from_slice(&1i32.to_be_bytes());
        let srow = [
            [2.0f64, 0.0, 0.0, 10.0],
            [0.0, 2.0, 0.0, 20.0],
            [0.0, 0.0, 3.0, 30.0],
        ];
        for (r, row) in srow.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                h[400 + 32 * r + 8 * c..408 + 32 * r + 8 * c].copy_from_slice(&v.to_be_bytes());
            }
        }
        h[500..504].copy_from_slice(&2i32.to_be_bytes());
        for v in [0.0f32, 512.0, 1024.25, 100.0] {
            h.extend(v.to_be_bytes());
        }
        let f = read_bytes("test.nii", &h, &NiftiOptions::default()).unwrap();
        assert_eq!(f.format, "nifti-2");
        assert_eq!(f.volume.dims(), [2, 2, 1]);
        assert_eq!(f.volume.spacing(), [2.0, 2.0, 3.0]);
        assert_eq!(f.volume.origin(), [-10.0, -20.0, 30.0]);
        assert_eq!(
            f.volume.voxels(),
            &Voxels::F32(vec![-1024.0, 0.0, 1024.5, -824.0])
        );
    }

    #[test]
    fn broken_files_are_refused_with_their_name() {
        let good = encode(&volume(Matrix3::identity()));
        let truncated = read_bytes(
            "cut.nii",
            &good[..good.len() - 10],
            &NiftiOptions::default(),
        )
        .unwrap_err();
        assert_eq!(truncated.file, "cut.nii");
        assert!(truncated.problem.contains("declares"), "{truncated}");
        let mut huge = good.clone();
        huge[42..44].copy_from_slice(&32767i16.to_le_bytes());
        huge[44..46].copy_from_slice(&32767i16.to_le_bytes());
        huge[46..48].copy_from_slice(&32767i16.to_le_bytes());
        let err = read_bytes("huge.nii", &huge, &NiftiOptions::default()).unwrap_err();
        assert!(err.problem.contains("over the limit"), "{err}");
        let mut four_d = good.clone();
        four_d[40..42].copy_from_slice(&4i16.to_le_bytes());
        four_d[48..50].copy_from_slice(&2i16.to_le_bytes());
        let err = read_bytes("fmri.nii", &four_d, &NiftiOptions::default()).unwrap_err();
        assert!(err.problem.contains("4-D with 2 volumes"), "{err}");
        assert!(read_bytes("junk.nii", b"hello", &NiftiOptions::default()).is_err());
        assert!(read_bytes("junk.nii", &[0u8; 400], &NiftiOptions::default()).is_err());
    }

    #[test]
    fn four_d_files_give_the_chosen_volume() {
        let v = volume(Matrix3::identity());
        let mut bytes = encode(&v);
        bytes[40..42].copy_from_slice(&4i16.to_le_bytes());
        bytes[48..50].copy_from_slice(&2i16.to_le_bytes());
        let second: Vec<u8> = (0..24i16).flat_map(|n| (n * 3).to_le_bytes()).collect();
        bytes.extend(second);
        let opts = NiftiOptions {
            volume_index: Some(1),
            ..NiftiOptions::default()
        };
        let f = read_bytes("fmri.nii", &bytes, &opts).unwrap();
        assert_eq!(f.volume.value(1, 0, 0), Some(3.0));
        let out = NiftiOptions {
            volume_index: Some(2),
            ..NiftiOptions::default()
        };
        assert!(read_bytes("fmri.nii", &bytes, &out)
            .unwrap_err()
            .problem
            .contains("out of range"));
    }
}
