//! DICOM CT series from a folder, a zip, or single files, through the `dicom-object` and `dicom-pixeldata`
//! crates (JPEG 2000, JPEG baseline and lossless, RLE and deflate transfer syntaxes decode).
//!
//! Slices are grouped into series by SeriesInstanceUID, or, where that is empty (as some exporters write it),
//! by frame of reference + orientation + matrix size; they are ordered along the slice normal by
//! ImagePositionPatient, never by file name or InstanceNumber. Enhanced (multi-frame) CT takes its geometry
//! from the shared and per-frame functional groups. What the reader notices — uneven or overlapping slices,
//! gantry tilt, duplicates, other series — it says in the warnings, with what it did about it.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use dicom_dictionary_std::tags;
use dicom_object::file::ReadPreamble;
use dicom_object::{DefaultDicomObject, InMemDicomObject, OpenFileOptions};
use dicom_pixeldata::{ConvertOptions, ModalityLutOption, PixelDecoder};
use nalgebra::{Matrix3, Vector3};

use super::samples::Rescale;
use super::{file_label, VolumeFile};
use crate::error::{FormatError, ReadLimits};
use crate::par_chunks;
use crate::volume::{CtVolume, Voxels};

/// One 2-D image of a series, whether its own file or a frame of an enhanced multi-frame object.
#[derive(Debug, Clone)]
struct Slice {
    source: usize,
    frame: u32,
    position: Vector3<f64>,
    row: Vector3<f64>,
    column: Vector3<f64>,
    pixel_spacing: [f64; 2],
    thickness: Option<f64>,
    rescale: Rescale,
}

struct Source {
    label: String,
    object: DefaultDicomObject,
}

fn text(obj: &InMemDicomObject, tag: dicom_core::Tag) -> Option<String> {
    obj.element_opt(tag)
        .ok()
        .flatten()
        .and_then(|e| e.to_str().ok())
        .map(|s| s.trim().trim_end_matches('\0').to_owned())
}

fn numbers(obj: &InMemDicomObject, tag: dicom_core::Tag) -> Option<Vec<f64>> {
    obj.element_opt(tag)
        .ok()
        .flatten()
        .and_then(|e| e.to_multi_float64().ok())
}

fn number(obj: &InMemDicomObject, tag: dicom_core::Tag) -> Option<f64> {
    numbers(obj, tag).and_then(|v| v.first().copied())
}

fn item(obj: &InMemDicomObject, sequence: dicom_core::Tag) -> Option<&InMemDicomObject> {
    obj.element_opt(sequence)
        .ok()
        .flatten()
        .and_then(|e| e.items())
        .and_then(|i| i.first())
}

/// Looks for `tag` in the object itself, then inside `sequence` of the given functional group items.
fn in_groups<'a>(
    groups: &[Option<&'a InMemDicomObject>],
    sequence: dicom_core::Tag,
) -> Option<&'a InMemDicomObject> {
    groups.iter().flatten().find_map(|g| item(g, sequence))
}

/// A file that does not parse as DICOM is skipped (and counted), as a folder may hold other files too; one
/// whose headers claim more bytes than it holds is an error naming the element.
pub(crate) fn open_bytes(
    label: &str,
    bytes: &[u8],
    limits: &ReadLimits,
) -> Result<Option<DefaultDicomObject>, FormatError> {
    if !sniff(bytes) && !bytes.starts_with(b"DICM") {
        return Ok(None);
    }
    super::dicom_lengths::check(bytes, limits)
        .map_err(|problem| FormatError::new(label, problem))?;
    // No value the parser reads can be larger than the file, or than the inflated data set of a deflated one;
    // a header that says otherwise must not decide a reservation (see `allocation_cap`).
    // 256×, for deflated data sets of very uniform images; at least 256 MB.
    let cap = (bytes.len() as u64)
        .saturating_mul(256)
        .max(256 << 20)
        .min(limits.max_decompressed_bytes.max(256 << 20));
    Ok(crate::allocation_cap::with_cap(cap as usize, || {
        OpenFileOptions::new()
            .read_preamble(ReadPreamble::Auto)
            .from_reader(std::io::Cursor::new(bytes))
            .ok()
    }))
}

/// How many frames of the declared matrix the pixel data can hold, so that a header's claims never decide an
/// allocation: native data holds its length over a frame's bytes; compressed data at least one fragment per
/// frame, and no frame decodes to more than 1024 times its share of the compressed bytes (RLE at its best is
/// 64:1, lossless JPEG far less) plus a megabyte.
fn frames_held(obj: &InMemDicomObject) -> u64 {
    let dim = |tag| number(obj, tag).unwrap_or(0.0).max(0.0) as u64;
    let bytes_per_sample = dim(tags::BITS_ALLOCATED).div_ceil(8).max(1);
    let frame_bytes = (dim(tags::ROWS) * dim(tags::COLUMNS))
        .saturating_mul(dim(tags::SAMPLES_PER_PIXEL).max(1))
        .saturating_mul(bytes_per_sample)
        .max(1);
    let Some(value) = obj
        .element_opt(tags::PIXEL_DATA)
        .ok()
        .flatten()
        .map(|e| e.value())
    else {
        return 0;
    };
    match value.fragments() {
        Some(fragments) => {
            let compressed: u64 = fragments.iter().map(|f| f.len() as u64).sum();
            let by_size = compressed.saturating_mul(1024).saturating_add(1 << 20) / frame_bytes;
            (fragments.len() as u64).min(by_size.max(1))
        }
        None => {
            value
                .primitive()
                .map_or(0, |p| p.calculate_byte_len() as u64)
                / frame_bytes
        }
    }
}

fn slices_of(source: usize, obj: &InMemDicomObject, file: &str) -> Result<Vec<Slice>, FormatError> {
    let frames = text(obj, tags::NUMBER_OF_FRAMES)
        .and_then(|n| n.parse::<u32>().ok())
        .unwrap_or(1);
    let shared = item(obj, tags::SHARED_FUNCTIONAL_GROUPS_SEQUENCE);
    let per_frame: Vec<&InMemDicomObject> = obj
        .element_opt(tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE)
        .ok()
        .flatten()
        .and_then(|e| e.items())
        .map(|items| items.iter().collect())
        .unwrap_or_default();
    let held = frames_held(obj);
    if u64::from(frames) > held {
        return Err(FormatError::new(
            file,
            format!(
                "declares {frames} frame(s) of {} × {} but its pixel data holds at most {held}",
                text(obj, tags::ROWS).unwrap_or_default(),
                text(obj, tags::COLUMNS).unwrap_or_default()
            ),
        ));
    }
    let mut out = Vec::with_capacity(frames as usize);
    for frame in 0..frames {
        let this = per_frame.get(frame as usize).copied();
        let groups = [this, shared];
        let position = in_groups(&groups, tags::PLANE_POSITION_SEQUENCE)
            .and_then(|g| numbers(g, tags::IMAGE_POSITION_PATIENT))
            .or_else(|| numbers(obj, tags::IMAGE_POSITION_PATIENT));
        let orientation = in_groups(&groups, tags::PLANE_ORIENTATION_SEQUENCE)
            .and_then(|g| numbers(g, tags::IMAGE_ORIENTATION_PATIENT))
            .or_else(|| numbers(obj, tags::IMAGE_ORIENTATION_PATIENT));
        let measures = in_groups(&groups, tags::PIXEL_MEASURES_SEQUENCE);
        let spacing = measures
            .and_then(|g| numbers(g, tags::PIXEL_SPACING))
            .or_else(|| numbers(obj, tags::PIXEL_SPACING));
        let thickness = measures
            .and_then(|g| number(g, tags::SLICE_THICKNESS))
            .or_else(|| number(obj, tags::SLICE_THICKNESS));
        let transformation = in_groups(&groups, tags::PIXEL_VALUE_TRANSFORMATION_SEQUENCE);
        let slope = transformation
            .and_then(|g| number(g, tags::RESCALE_SLOPE))
            .or_else(|| number(obj, tags::RESCALE_SLOPE))
            .unwrap_or(1.0);
        let intercept = transformation
            .and_then(|g| number(g, tags::RESCALE_INTERCEPT))
            .or_else(|| number(obj, tags::RESCALE_INTERCEPT))
            .unwrap_or(0.0);
        let (Some(p), Some(o), Some(s)) = (position, orientation, spacing) else {
            return Err(FormatError::new(
                file,
                "lacks ImagePositionPatient, ImageOrientationPatient or PixelSpacing, so it cannot be placed in space",
            ));
        };
        if p.len() < 3 || o.len() < 6 || s.len() < 2 {
            return Err(FormatError::new(
                file,
                "has a malformed position, orientation or pixel spacing",
            ));
        }
        let row = Vector3::new(o[0], o[1], o[2]);
        let column = Vector3::new(o[3], o[4], o[5]);
        if (row.norm() - 1.0).abs() > 1e-2
            || (column.norm() - 1.0).abs() > 1e-2
            || row.dot(&column).abs() > 1e-2
        {
            return Err(FormatError::new(
                file,
                format!("ImageOrientationPatient {o:?} is not two unit, orthogonal vectors"),
            ));
        }
        if !(s[0] > 0.0 && s[1] > 0.0) {
            return Err(FormatError::new(
                file,
                format!("PixelSpacing {s:?} is not positive"),
            ));
        }
        out.push(Slice {
            source,
            frame,
            position: Vector3::new(p[0], p[1], p[2]),
            row: row.normalize(),
            column: column.normalize(),
            pixel_spacing: [s[0], s[1]],
            thickness,
            rescale: Rescale { slope, intercept },
        });
    }
    Ok(out)
}

/// `f` over `items` on all cores, results in the items' order.
fn parallel_map<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    par_chunks::map_chunks(items, 1, 1, |_, chunk| {
        chunk.iter().map(&f).collect::<Vec<R>>()
    })
    .into_iter()
    .flatten()
    .collect()
}

/// Feeds `consider` the files inside a zip, or the file itself (handed on, not copied).
pub(crate) fn unpack(
    label: &str,
    bytes: Vec<u8>,
    limits: &ReadLimits,
    consider: &mut dyn FnMut(String, Vec<u8>),
) -> Result<(), FormatError> {
    if !bytes.starts_with(b"PK\x03\x04") {
        consider(label.to_owned(), bytes);
        return Ok(());
    }
    unpack_borrowed(label, &bytes, limits, &mut |name, data| {
        consider(name, data.into_owned())
    })
}

/// [`unpack`] of bytes the caller keeps: the file itself is lent, a zip's members are unzipped.
pub(crate) fn unpack_borrowed<'a>(
    label: &str,
    bytes: &'a [u8],
    limits: &ReadLimits,
    consider: &mut dyn FnMut(String, std::borrow::Cow<'a, [u8]>),
) -> Result<(), FormatError> {
    if !bytes.starts_with(b"PK\x03\x04") {
        consider(label.to_owned(), std::borrow::Cow::Borrowed(bytes));
        return Ok(());
    }
    let mut archive = zip::ZipArchive::new(std::io::Cursor::new(bytes))
        .map_err(|e| FormatError::new(label, format!("is a damaged zip: {e}")))?;
    let mut total: u64 = 0;
    for n in 0..archive.len() {
        let mut entry = archive
            .by_index(n)
            .map_err(|e| FormatError::new(label, format!("zip entry {n}: {e}")))?;
        if entry.is_dir() {
            continue;
        }
        let name = format!("{label}!{}", entry.name());
        let mut data = Vec::new();
        (&mut entry)
            .take(limits.max_decompressed_bytes.saturating_sub(total) + 1)
            .read_to_end(&mut data)
            .map_err(|e| FormatError::new(&name, format!("cannot be unzipped: {e}")))?;
        total += data.len() as u64;
        if total > limits.max_decompressed_bytes {
            return Err(FormatError::over_limit(
                label,
                "unzips to more than the configured limit",
            ));
        }
        consider(name, std::borrow::Cow::Owned(data));
    }
    Ok(())
}

/// The DICOM objects among `parsed`, the number of files that are not DICOM, and what was wrong with the
/// damaged ones (skipped, each named), or the error when nothing usable is left.
struct Gathered {
    sources: Vec<Source>,
    skipped: usize,
    damaged: Vec<String>,
}

fn sort_out(
    label: &str,
    parsed: Vec<(String, Result<Option<DefaultDicomObject>, FormatError>)>,
) -> Result<Gathered, FormatError> {
    let mut gathered = Gathered {
        sources: Vec::new(),
        skipped: 0,
        damaged: Vec::new(),
    };
    let mut first_damage = None;
    for (name, object) in parsed {
        match object {
            Ok(Some(object)) => gathered.sources.push(Source {
                label: name,
                object,
            }),
            Ok(None) => gathered.skipped += 1,
            Err(e) => {
                gathered.damaged.push(format!("{e}; the file was skipped"));
                first_damage.get_or_insert(e);
            }
        }
    }
    if gathered.sources.is_empty() {
        return Err(
            first_damage.unwrap_or_else(|| FormatError::empty(label, "holds no DICOM files"))
        );
    }
    Ok(gathered)
}

/// Lists the DICOM inputs at `path`: every file of a folder (recursively), the entries of a zip, or one file.
fn gather(path: &Path, limits: &ReadLimits) -> Result<Gathered, FormatError> {
    let label = file_label(path);
    if path.is_dir() {
        let mut stack = vec![path.to_path_buf()];
        let mut files: Vec<PathBuf> = Vec::new();
        while let Some(dir) = stack.pop() {
            let entries =
                std::fs::read_dir(&dir).map_err(|e| FormatError::io(file_label(&dir), e))?;
            for entry in entries.flatten() {
                let p = entry.path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    files.push(p);
                }
            }
        }
        files.sort();
        // Reading and parsing the files is most of an ingest; the cores share it, the order stays the files'.
        let parsed = parallel_map(&files, |f| {
            let name = file_label(f);
            let object = std::fs::read(f)
                .map_err(|e| FormatError::io(&name, e))
                .and_then(|bytes| open_bytes(&name, &bytes, limits));
            (name, object)
        });
        sort_out(&label, parsed)
    } else {
        let bytes = std::fs::read(path).map_err(|e| FormatError::io(&label, e))?;
        gather_bytes(&label, bytes, limits)
    }
}

/// The entries of a zip, or one file, held in memory.
fn gather_bytes(label: &str, bytes: Vec<u8>, limits: &ReadLimits) -> Result<Gathered, FormatError> {
    let mut entries = Vec::new();
    unpack(label, bytes, limits, &mut |name, data| {
        entries.push((name, data))
    })?;
    let parsed = parallel_map(&entries, |(name, data)| {
        (name.clone(), open_bytes(name, data, limits))
    });
    drop(entries);
    sort_out(label, parsed)
}

fn series_key(obj: &InMemDicomObject, slice: &Slice, rows: u32, columns: u32) -> String {
    match text(obj, tags::SERIES_INSTANCE_UID).filter(|s| !s.is_empty()) {
        Some(uid) => uid,
        None => format!(
            "frame of reference {} · orientation {:.3} {:.3} {:.3} {:.3} {:.3} {:.3} · {rows}×{columns}",
            text(obj, tags::FRAME_OF_REFERENCE_UID).unwrap_or_default(),
            slice.row.x, slice.row.y, slice.row.z, slice.column.x, slice.column.y, slice.column.z
        ),
    }
}

/// Reads the largest CT series found at `path` (a folder, a zip, or a file).
pub fn read_series(path: &Path, limits: &ReadLimits) -> Result<VolumeFile, FormatError> {
    assemble(&file_label(path), gather(path, limits)?, limits)
}

/// Reads the largest CT series in a zip, or a single DICOM file, held in memory (an upload).
pub fn read_series_bytes(
    label: &str,
    bytes: Vec<u8>,
    limits: &ReadLimits,
) -> Result<VolumeFile, FormatError> {
    assemble(label, gather_bytes(label, bytes, limits)?, limits)
}

fn assemble(
    label: &str,
    gathered: Gathered,
    limits: &ReadLimits,
) -> Result<VolumeFile, FormatError> {
    let Gathered {
        sources,
        skipped,
        damaged,
    } = gathered;
    let label = label.to_owned();
    let mut warnings = damaged;
    if skipped > 0 {
        warnings.push(format!("{skipped} file(s) are not DICOM and were skipped"));
    }
    let mut series: BTreeMap<String, Vec<Slice>> = BTreeMap::new();
    let mut sizes: BTreeMap<String, (u32, u32)> = BTreeMap::new();
    let mut empty_uid = false;
    for (n, source) in sources.iter().enumerate() {
        let obj: &InMemDicomObject = &source.object;
        let rows = text(obj, tags::ROWS)
            .and_then(|r| r.parse().ok())
            .unwrap_or(0);
        let columns = text(obj, tags::COLUMNS)
            .and_then(|c| c.parse().ok())
            .unwrap_or(0);
        if obj.element_opt(tags::PIXEL_DATA).ok().flatten().is_none() {
            warnings.push(format!(
                "{} has no pixel data and was skipped",
                source.label
            ));
            continue;
        }
        if text(obj, tags::SERIES_INSTANCE_UID).is_none_or(|s| s.is_empty()) {
            empty_uid = true;
        }
        for slice in slices_of(n, obj, &source.label)? {
            let key = series_key(obj, &slice, rows, columns);
            sizes.insert(key.clone(), (rows, columns));
            series.entry(key).or_default().push(slice);
        }
    }
    if empty_uid {
        warnings.push("SeriesInstanceUID is empty; slices were grouped by frame of reference, orientation and size".into());
    }
    let (key, mut slices) = series
        .iter()
        .max_by_key(|(_, s)| s.len())
        .map(|(k, s)| (k.clone(), s.clone()))
        .ok_or_else(|| FormatError::empty(&label, "holds no image with pixel data"))?;
    if series.len() > 1 {
        let others: Vec<String> = series
            .iter()
            .filter(|(k, _)| **k != key)
            .map(|(k, s)| format!("{k} ({} slices)", s.len()))
            .collect();
        warnings.push(format!(
            "{} other series were not read: {}",
            others.len(),
            others.join("; ")
        ));
    }
    let (rows, columns) = sizes[&key];
    let first = slices[0].clone();
    let normal = first.row.cross(&first.column);
    slices.sort_by(|a, b| normal.dot(&a.position).total_cmp(&normal.dot(&b.position)));
    // Slices at the same place (a re-export, or two echoes) are kept once.
    let before = slices.len();
    slices.dedup_by(|b, a| (normal.dot(&b.position) - normal.dot(&a.position)).abs() < 1e-3);
    if slices.len() < before {
        warnings.push(format!(
            "{} slice(s) repeat a position already taken and were dropped",
            before - slices.len()
        ));
    }
    let depth = slices.len();
    let voxels = rows as u64 * columns as u64 * depth as u64;
    if voxels == 0 {
        return Err(FormatError::new(
            &label,
            "the series has an empty image matrix",
        ));
    }
    if voxels > limits.max_voxels {
        return Err(FormatError::over_limit(
            &label,
            format!(
                "the series has {voxels} voxels, over the limit of {}",
                limits.max_voxels
            ),
        ));
    }
    let gaps: Vec<f64> = slices
        .windows(2)
        .map(|w| normal.dot(&(w[1].position - w[0].position)))
        .collect();
    let slice_spacing = if gaps.is_empty() {
        first.thickness.filter(|t| *t > 0.0).unwrap_or(1.0)
    } else {
        gaps.iter().sum::<f64>() / gaps.len() as f64
    };
    if let (Some(lo), Some(hi)) = (
        gaps.iter().copied().reduce(f64::min),
        gaps.iter().copied().reduce(f64::max),
    ) {
        if hi - lo > 0.01 * slice_spacing.max(1e-6) {
            warnings.push(format!(
                "slice spacing is not uniform ({lo:.3} to {hi:.3} mm); the volume uses the mean {slice_spacing:.3} mm, \
                 so slices may lie up to {:.3} mm from their true place (not resampled)",
                (hi - lo) * depth as f64 / 2.0
            ));
        }
    }
    if let Some(thickness) = first.thickness {
        if !gaps.is_empty() && thickness > slice_spacing + 1e-3 {
            warnings.push(format!(
                "slices overlap: thickness {thickness} mm, spacing {slice_spacing:.3} mm; kept as acquired"
            ));
        }
    }
    if depth > 1 {
        let along = slices[depth - 1].position - slices[0].position;
        let tilt = along
            .normalize()
            .dot(&normal)
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees();
        if tilt > 0.05 {
            warnings.push(format!(
                "gantry tilt of {tilt:.2}°: slices are stacked along the slice normal, which shifts them by up to \
                 {:.2} mm (not resampled)",
                along.norm() * tilt.to_radians().sin()
            ));
        }
    }
    if slices
        .iter()
        .any(|s| (s.row - first.row).norm() > 1e-3 || (s.column - first.column).norm() > 1e-3)
    {
        return Err(FormatError::new(
            &label,
            "the slices of the series are not all oriented alike",
        ));
    }

    // Decode and stack, each slice into its own plane of the output, in parallel. Values are rescaled per
    // slice (slope and intercept may differ between slices). Integral HU that fit i16 are kept as i16; if any
    // slice's do not, the series is decoded again as f32 (rare: a fractional slope, or PET-like ranges).
    let plane = rows as usize * columns as usize;
    let decode_all = |target: VoxelTarget| -> Result<Option<Voxels>, FormatError> {
        decode_stack(&sources, &slices, (rows, columns), target)
    };
    let voxels = match decode_all(VoxelTarget::I16)? {
        Some(voxels) => voxels,
        None => decode_all(VoxelTarget::F32)?
            .ok_or_else(|| FormatError::new(&label, "pixel data cannot be converted"))?,
    };
    debug_assert_eq!(voxels.len(), plane * depth);
    let direction = Matrix3::from_columns(&[first.row, first.column, normal]);
    // PixelSpacing is (between rows, between columns): the column step is along the row direction (i).
    let spacing = [
        first.pixel_spacing[1],
        first.pixel_spacing[0],
        slice_spacing.abs().max(1e-6),
    ];
    let origin = slices[0].position;
    let volume = CtVolume::new(
        [columns as usize, rows as usize, depth],
        spacing,
        origin.into(),
        direction,
        voxels,
    )
    .map_err(|e| FormatError::new(&label, e.to_string()))?;
    Ok(VolumeFile {
        volume,
        format: "dicom",
        warnings,
    })
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum VoxelTarget {
    I16,
    F32,
}

/// The slices' HU stacked in order. `None` when `target` is `I16` and some value is fractional or out of range.
fn decode_stack(
    sources: &[Source],
    slices: &[Slice],
    (rows, columns): (u32, u32),
    target: VoxelTarget,
) -> Result<Option<Voxels>, FormatError> {
    let plane = rows as usize * columns as usize;
    let depth = slices.len();
    // Each thread decodes a run of whole planes.
    let slices_of = |first: usize| &slices[first / plane.max(1)..];
    match target {
        VoxelTarget::I16 => {
            let mut out = vec![0i16; plane * depth];
            let fits = par_chunks::fill_chunks(&mut out, plane, 1, |first, planes| {
                for (out, slice) in planes.chunks_mut(plane.max(1)).zip(slices_of(first)) {
                    if !decode_slice(sources, slice, (rows, columns), Plane::I16(out))? {
                        return Ok(false);
                    }
                }
                Ok(true)
            })
            .into_iter()
            .try_fold(true, |fits, this| Ok::<bool, FormatError>(fits && this?))?;
            Ok(fits.then_some(Voxels::I16(out)))
        }
        VoxelTarget::F32 => {
            let mut out = vec![0f32; plane * depth];
            par_chunks::fill_chunks(&mut out, plane, 1, |first, planes| {
                for (out, slice) in planes.chunks_mut(plane.max(1)).zip(slices_of(first)) {
                    decode_slice(sources, slice, (rows, columns), Plane::F32(out))?;
                }
                Ok::<(), FormatError>(())
            })
            .into_iter()
            .collect::<Result<Vec<()>, FormatError>>()?;
            Ok(Some(Voxels::F32(out)))
        }
    }
}

enum Plane<'a> {
    I16(&'a mut [i16]),
    F32(&'a mut [f32]),
}

/// Native (uncompressed) little-endian transfer syntaxes, whose 16-bit pixel data the parser has already read
/// as `u16` values: implicit VR, explicit VR, and deflated explicit VR (inflated by then).
const NATIVE_LITTLE_ENDIAN: [&str; 3] = [
    "1.2.840.10008.1.2",
    "1.2.840.10008.1.2.1",
    "1.2.840.10008.1.2.1.99",
];

/// Writes one slice's HU into `out`; `false` when `out` is `I16` and a value does not fit it.
fn decode_slice(
    sources: &[Source],
    slice: &Slice,
    (rows, columns): (u32, u32),
    out: Plane<'_>,
) -> Result<bool, FormatError> {
    let source = &sources[slice.source];
    let plane = rows as usize * columns as usize;
    let obj: &InMemDicomObject = &source.object;
    let bits_allocated = number(obj, tags::BITS_ALLOCATED).unwrap_or(0.0);
    let samples_per_pixel = number(obj, tags::SAMPLES_PER_PIXEL).unwrap_or(1.0);
    let native = NATIVE_LITTLE_ENDIAN.contains(&source.object.meta().transfer_syntax());
    // The common case, straight from the parsed values: no intermediate copy of the slice, integer arithmetic.
    if native && bits_allocated == 16.0 && samples_per_pixel == 1.0 {
        if let Some(dicom_core::value::Value::Primitive(dicom_core::PrimitiveValue::U16(stored))) =
            obj.element_opt(tags::PIXEL_DATA)
                .ok()
                .flatten()
                .map(|e| e.value())
        {
            let start = slice.frame as usize * plane;
            let frame = stored.get(start..start + plane).ok_or_else(|| {
                FormatError::new(
                    &source.label,
                    format!("holds fewer pixels than frame {} needs", slice.frame),
                )
            })?;
            let signed = number(obj, tags::PIXEL_REPRESENTATION) == Some(1.0);
            let bits_stored = number(obj, tags::BITS_STORED)
                .filter(|b| (1.0..=16.0).contains(b))
                .unwrap_or(16.0) as u32;
            // Bits above BitsStored may hold overlays or garbage (PS3.5 8.1.1): masked, or sign-extended.
            let shift = 16 - bits_stored;
            let Rescale { slope, intercept } = slice.rescale;
            return Ok(match out {
                // CT's own case (slope 1, integral intercept) in i32, which the compiler vectorises well.
                Plane::I16(out)
                    if slope == 1.0 && intercept.fract() == 0.0 && intercept.abs() < 1e6 =>
                {
                    let intercept = intercept as i32;
                    if signed {
                        stack_i16(out, frame, |raw| {
                            i32::from(((raw << shift) as i16) >> shift) + intercept
                        })
                    } else {
                        let mask = u16::MAX >> shift;
                        stack_i16(out, frame, |raw| i32::from(raw & mask) + intercept)
                    }
                }
                Plane::I16(out)
                    if slope.fract() == 0.0
                        && intercept.fract() == 0.0
                        && slope.abs() < 65536.0
                        && intercept.abs() < 1e9 =>
                {
                    let (slope, intercept) = (i64::from(slope as i32), intercept as i64);
                    stack_i16_wide(out, frame, |raw| {
                        i64::from(stored_value(raw, signed, shift)) * slope + intercept
                    })
                }
                Plane::I16(_) => false,
                Plane::F32(out) => {
                    for (o, &raw) in out.iter_mut().zip(frame) {
                        *o = (slope * f64::from(stored_value(raw, signed, shift)) + intercept)
                            as f32;
                    }
                    true
                }
            });
        }
    }
    // Everything else (compressed syntaxes, 8 or 32 bits, big endian) through dicom-pixeldata.
    let decoded = source
        .object
        .decode_pixel_data_frame(slice.frame)
        .map_err(|e| {
            FormatError::new(&source.label, format!("pixel data cannot be decoded: {e}"))
        })?;
    if decoded.samples_per_pixel() != 1 {
        return Err(FormatError::new(
            &source.label,
            "has colour pixels; CT has one sample per pixel",
        ));
    }
    if decoded.rows() != rows || decoded.columns() != columns {
        return Err(FormatError::new(
            &source.label,
            "its image size differs from the rest of the series",
        ));
    }
    let raw = ConvertOptions::new().with_modality_lut(ModalityLutOption::None);
    let stored: Vec<f64> = decoded.to_vec_with_options(&raw).map_err(|e| {
        FormatError::new(
            &source.label,
            format!("pixel data cannot be converted: {e}"),
        )
    })?;
    let frame = stored.get(..plane).ok_or_else(|| {
        FormatError::new(
            &source.label,
            format!("holds fewer pixels than frame {} needs", slice.frame),
        )
    })?;
    // dicom-pixeldata takes all 16 bits as the value; bits above BitsStored are dropped here, as on the fast path.
    let bits_stored = number(obj, tags::BITS_STORED).unwrap_or(bits_allocated);
    let masked: Vec<f64>;
    let frame = if bits_allocated == 16.0 && (1.0..16.0).contains(&bits_stored) {
        let signed = number(obj, tags::PIXEL_REPRESENTATION) == Some(1.0);
        let shift = 16 - bits_stored as u32;
        masked = frame
            .iter()
            .map(|&v| f64::from(stored_value(v as i32 as u16, signed, shift)))
            .collect();
        &masked[..]
    } else {
        frame
    };
    let Rescale { slope, intercept } = slice.rescale;
    Ok(match out {
        Plane::I16(out) => {
            let mut fits = true;
            for (o, &v) in out.iter_mut().zip(frame) {
                let hu = slope * v + intercept;
                fits &=
                    hu.fract() == 0.0 && (f64::from(i16::MIN)..=f64::from(i16::MAX)).contains(&hu);
                *o = hu as i16;
            }
            fits
        }
        Plane::F32(out) => {
            for (o, &v) in out.iter_mut().zip(frame) {
                *o = (slope * v + intercept) as f32;
            }
            true
        }
    })
}

/// A stored 16-bit sample as its integer value: bits above BitsStored masked off, or the sign extended from it.
fn stored_value(raw: u16, signed: bool, shift: u32) -> i32 {
    if signed {
        i32::from(((raw << shift) as i16) >> shift)
    } else {
        i32::from(raw & (u16::MAX >> shift))
    }
}

/// Writes `hu(raw)` for each sample; `false` if one does not fit i16.
#[inline(always)]
fn stack_i16(out: &mut [i16], frame: &[u16], hu: impl Fn(u16) -> i32) -> bool {
    let mut fits = true;
    for (o, &raw) in out.iter_mut().zip(frame) {
        let v = hu(raw);
        fits &= i32::from(v as i16) == v;
        *o = v as i16;
    }
    fits
}

fn stack_i16_wide(out: &mut [i16], frame: &[u16], hu: impl Fn(u16) -> i64) -> bool {
    let mut fits = true;
    for (o, &raw) in out.iter_mut().zip(frame) {
        let v = hu(raw);
        fits &= i64::from(v as i16) == v;
        *o = v as i16;
    }
    fits
}

/// Whether `bytes` are a DICOM Part 10 file (the `DICM` magic after the 128-byte preamble).
pub fn sniff(bytes: &[u8]) -> bool {
    bytes.get(128..132) == Some(b"DICM")
}

/// Writes `volume` as a CT series, one Explicit VR Little Endian file per slice (`slice-0000.dcm`, …), with
/// fresh UIDs under the `2.25` (UUID) root. HU are stored as int16 with RescaleIntercept 0 and slope 1, or, for a
/// float volume, rounded to the nearest HU.
pub fn write_series(
    folder: &Path,
    volume: &CtVolume,
    series_description: &str,
) -> Result<(), FormatError> {
    use dicom_core::{DataElement, PrimitiveValue, VR};
    use dicom_object::FileMetaTableBuilder;
    const CT_IMAGE_STORAGE: &str = "1.2.840.10008.5.1.4.1.1.2";
    let label = file_label(folder);
    std::fs::create_dir_all(folder)
        .map_err(|e| FormatError::new(&label, format!("cannot be created: {e}")))?;
    // UUID-derived UIDs (PS3.5 B.2): the 2.25 root and a 128-bit number, here from the clock and process.
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    let base = now.as_nanos() ^ (u128::from(std::process::id()) << 96);
    let uid = |n: u128| format!("2.25.{}", base.wrapping_add(n));
    let (study, series, frame_of_reference) = (uid(0), uid(1), uid(2));
    let [nx, ny, nz] = volume.dims();
    let spacing = volume.spacing();
    let d = volume.direction();
    let ds =
        |values: &[f64]| PrimitiveValue::Strs(values.iter().map(|v| format!("{:.6}", v)).collect());
    for k in 0..nz {
        let position = volume.voxel_to_world(Vector3::new(0.0, 0.0, k as f64));
        let instance = format!("{series}.{}", k + 1);
        let mut obj = InMemDicomObject::new_empty();
        let mut put = |tag, vr, value: PrimitiveValue| {
            obj.put(DataElement::new(tag, vr, value));
        };
        put(
            tags::SOP_CLASS_UID,
            VR::UI,
            PrimitiveValue::from(CT_IMAGE_STORAGE),
        );
        put(
            tags::SOP_INSTANCE_UID,
            VR::UI,
            PrimitiveValue::from(instance.as_str()),
        );
        put(tags::MODALITY, VR::CS, PrimitiveValue::from("CT"));
        put(
            tags::SERIES_DESCRIPTION,
            VR::LO,
            PrimitiveValue::from(series_description),
        );
        put(
            tags::STUDY_INSTANCE_UID,
            VR::UI,
            PrimitiveValue::from(study.as_str()),
        );
        put(
            tags::SERIES_INSTANCE_UID,
            VR::UI,
            PrimitiveValue::from(series.as_str()),
        );
        put(
            tags::FRAME_OF_REFERENCE_UID,
            VR::UI,
            PrimitiveValue::from(frame_of_reference.as_str()),
        );
        put(
            tags::INSTANCE_NUMBER,
            VR::IS,
            PrimitiveValue::from(format!("{}", k + 1)),
        );
        put(
            tags::IMAGE_POSITION_PATIENT,
            VR::DS,
            ds(&[position.x, position.y, position.z]),
        );
        put(
            tags::IMAGE_ORIENTATION_PATIENT,
            VR::DS,
            ds(&[
                d[(0, 0)],
                d[(1, 0)],
                d[(2, 0)],
                d[(0, 1)],
                d[(1, 1)],
                d[(2, 1)],
            ]),
        );
        put(tags::PIXEL_SPACING, VR::DS, ds(&[spacing[1], spacing[0]]));
        put(tags::SLICE_THICKNESS, VR::DS, ds(&[spacing[2]]));
        put(tags::RESCALE_INTERCEPT, VR::DS, ds(&[0.0]));
        put(tags::RESCALE_SLOPE, VR::DS, ds(&[1.0]));
        put(tags::SAMPLES_PER_PIXEL, VR::US, PrimitiveValue::from(1u16));
        put(
            tags::PHOTOMETRIC_INTERPRETATION,
            VR::CS,
            PrimitiveValue::from("MONOCHROME2"),
        );
        put(tags::ROWS, VR::US, PrimitiveValue::from(ny as u16));
        put(tags::COLUMNS, VR::US, PrimitiveValue::from(nx as u16));
        put(tags::BITS_ALLOCATED, VR::US, PrimitiveValue::from(16u16));
        put(tags::BITS_STORED, VR::US, PrimitiveValue::from(16u16));
        put(tags::HIGH_BIT, VR::US, PrimitiveValue::from(15u16));
        put(
            tags::PIXEL_REPRESENTATION,
            VR::US,
            PrimitiveValue::from(1u16),
        );
        let plane: Vec<i16> = (0..ny)
            .flat_map(|j| (0..nx).map(move |i| (i, j)))
            .map(|(i, j)| {
                volume
                    .value(i, j, k)
                    .unwrap_or(0.0)
                    .round()
                    .clamp(-32768.0, 32767.0) as i16
            })
            .collect();
        put(tags::PIXEL_DATA, VR::OW, PrimitiveValue::I16(plane.into()));
        let path = folder.join(format!("slice-{k:04}.dcm"));
        let file = obj
            .with_meta(
                FileMetaTableBuilder::new()
                    .transfer_syntax("1.2.840.10008.1.2.1")
                    .media_storage_sop_class_uid(CT_IMAGE_STORAGE)
                    .media_storage_sop_instance_uid(instance.as_str()),
            )
            .map_err(|e| FormatError::new(file_label(&path), format!("cannot be encoded: {e}")))?;
        file.write_to_file(&path)
            .map_err(|e| FormatError::new(file_label(&path), format!("cannot be written: {e}")))?;
    }
    Ok(())
}
