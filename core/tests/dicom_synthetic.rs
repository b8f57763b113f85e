//! The DICOM reader on series written here with known geometry, for the cases the samples do not show:
//! uneven spacing, gantry tilt, repeated slices, several series, shuffled file names, rescale per slice.

use std::path::Path;

use carina_core::error::ReadLimits;
use carina_core::formats::dicom;
use dicom_core::{DataElement, PrimitiveValue, VR};
use dicom_dictionary_std::tags;
use dicom_object::{FileMetaTableBuilder, InMemDicomObject};

struct Slice<'a> {
    file: &'a str,
    series: &'a str,
    position: [f64; 3],
    orientation: [f64; 6],
    instance: i32,
    slope: f64,
    intercept: f64,
    fill: u16,
    bits_stored: u16,
    signed: bool,
    encoding: Encoding,
}

/// How the pixel data is stored: the fast native path, and the transfer syntaxes that go through the decoders.
#[derive(Clone, Copy, PartialEq)]
enum Encoding {
    ExplicitLittle,
    ImplicitLittle,
    ExplicitBig,
    Deflated,
    Rle,
}

impl Encoding {
    fn uid(self) -> &'static str {
        match self {
            Self::ExplicitLittle => "1.2.840.10008.1.2.1",
            Self::ImplicitLittle => "1.2.840.10008.1.2",
            Self::ExplicitBig => "1.2.840.10008.1.2.2",
            Self::Deflated => "1.2.840.10008.1.2.1.99",
            Self::Rle => "1.2.840.10008.1.2.5",
        }
    }
}

/// RLE Lossless (PS3.5 Annex G): one segment per byte plane, most significant first, each a PackBits stream,
/// written here as literal runs of at most 128 bytes.
fn rle_frame(pixels: &[u16]) -> Vec<u8> {
    let planes: [Vec<u8>; 2] = [
        pixels.iter().map(|p| (p >> 8) as u8).collect(),
        pixels.iter().map(|p| *p as u8).collect(),
    ];
    let mut segments = Vec::new();
    for plane in &planes {
        let mut segment = Vec::new();
        for run in plane.chunks(128) {
            segment.push((run.len() - 1) as u8);
            segment.extend_from_slice(run);
        }
        if segment.len() % 2 == 1 {
            segment.push(0);
        }
        segments.push(segment);
    }
    let mut header = [0u32; 16];
    header[0] = 2;
    header[1] = 64;
    header[2] = 64 + segments[0].len() as u32;
    let mut out: Vec<u8> = header.iter().flat_map(|h| h.to_le_bytes()).collect();
    for segment in segments {
        out.extend(segment);
    }
    out
}

fn strs(values: &[f64]) -> PrimitiveValue {
    PrimitiveValue::Strs(values.iter().map(|v| format!("{v}")).collect())
}

fn write_slice(dir: &Path, s: &Slice) {
    const CT: &str = "1.2.840.10008.5.1.4.1.1.2";
    let sop = format!("2.25.{}{}", s.instance, s.file.len());
    let mut obj = InMemDicomObject::new_empty();
    let put = |obj: &mut InMemDicomObject, tag, vr, value: PrimitiveValue| {
        obj.put(DataElement::new(tag, vr, value))
    };
    put(
        &mut obj,
        tags::SOP_CLASS_UID,
        VR::UI,
        PrimitiveValue::from(CT),
    );
    put(
        &mut obj,
        tags::SOP_INSTANCE_UID,
        VR::UI,
        PrimitiveValue::from(sop.as_str()),
    );
    put(&mut obj, tags::MODALITY, VR::CS, PrimitiveValue::from("CT"));
    put(
        &mut obj,
        tags::SERIES_INSTANCE_UID,
        VR::UI,
        PrimitiveValue::from(s.series),
    );
    put(
        &mut obj,
        tags::FRAME_OF_REFERENCE_UID,
        VR::UI,
        PrimitiveValue::from("2.25.77"),
    );
    put(
        &mut obj,
        tags::INSTANCE_NUMBER,
        VR::IS,
        PrimitiveValue::from(format!("{}", s.instance)),
    );
    put(
        &mut obj,
        tags::IMAGE_POSITION_PATIENT,
        VR::DS,
        strs(&s.position),
    );
    put(
        &mut obj,
        tags::IMAGE_ORIENTATION_PATIENT,
        VR::DS,
        strs(&s.orientation),
    );
    put(&mut obj, tags::PIXEL_SPACING, VR::DS, strs(&[0.5, 0.75]));
    put(&mut obj, tags::SLICE_THICKNESS, VR::DS, strs(&[1.0]));
    put(&mut obj, tags::RESCALE_SLOPE, VR::DS, strs(&[s.slope]));
    put(
        &mut obj,
        tags::RESCALE_INTERCEPT,
        VR::DS,
        strs(&[s.intercept]),
    );
    put(
        &mut obj,
        tags::SAMPLES_PER_PIXEL,
        VR::US,
        PrimitiveValue::from(1u16),
    );
    put(
        &mut obj,
        tags::PHOTOMETRIC_INTERPRETATION,
        VR::CS,
        PrimitiveValue::from("MONOCHROME2"),
    );
    put(&mut obj, tags::ROWS, VR::US, PrimitiveValue::from(3u16));
    put(&mut obj, tags::COLUMNS, VR::US, PrimitiveValue::from(4u16));
    put(
        &mut obj,
        tags::BITS_ALLOCATED,
        VR::US,
        PrimitiveValue::from(16u16),
    );
    put(
        &mut obj,
        tags::BITS_STORED,
        VR::US,
        PrimitiveValue::from(s.bits_stored),
    );
    put(
        &mut obj,
        tags::HIGH_BIT,
        VR::US,
        PrimitiveValue::from(s.bits_stored - 1),
    );
    put(
        &mut obj,
        tags::PIXEL_REPRESENTATION,
        VR::US,
        PrimitiveValue::from(u16::from(s.signed)),
    );
    // Pixel (row r, column c) holds fill + 10 r + c, so that the layout can be checked.
    let pixels: Vec<u16> = (0..3)
        .flat_map(|r| (0..4).map(move |c| s.fill + 10 * r + c))
        .collect();
    if s.encoding == Encoding::Rle {
        obj.put(DataElement::new(
            tags::PIXEL_DATA,
            VR::OB,
            dicom_core::value::PixelFragmentSequence::new(vec![], vec![rle_frame(&pixels)]),
        ));
    } else {
        put(
            &mut obj,
            tags::PIXEL_DATA,
            VR::OW,
            PrimitiveValue::U16(pixels.into()),
        );
    }
    let file = obj
        .with_meta(
            FileMetaTableBuilder::new()
                .transfer_syntax(s.encoding.uid())
                .media_storage_sop_class_uid(CT)
                .media_storage_sop_instance_uid(sop.as_str()),
        )
        .unwrap();
    file.write_to_file(dir.join(s.file)).unwrap();
}

const AXIAL: [f64; 6] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0];

fn slice<'a>(file: &'a str, z: f64, instance: i32) -> Slice<'a> {
    Slice {
        file,
        series: "2.25.1",
        position: [-10.0, 20.0, z],
        orientation: AXIAL,
        instance,
        slope: 1.0,
        intercept: -1024.0,
        fill: 1000 + instance as u16 * 100,
        bits_stored: 16,
        signed: false,
        encoding: Encoding::ExplicitLittle,
    }
}

#[test]
fn order_comes_from_positions_not_names_or_instance_numbers() {
    let dir = tempfile::tempdir().unwrap();
    // File names and instance numbers both run against the slice positions.
    for (n, (name, z)) in [("a", 4.0), ("b", 2.0), ("c", 0.0)].iter().enumerate() {
        write_slice(dir.path(), &slice(name, *z, n as i32));
    }
    let f = dicom::read_series(dir.path(), &ReadLimits::default()).unwrap();
    let v = &f.volume;
    assert_eq!(v.dims(), [4, 3, 3]);
    // PixelSpacing is (row spacing, column spacing) = (0.5, 0.75): the column step (along i) is 0.75 mm.
    assert_eq!(v.spacing(), [0.75, 0.5, 2.0]);
    assert_eq!(v.origin(), [-10.0, 20.0, 0.0]);
    // The slice at z = 0 is file "c", instance 2: fill 1200, less the intercept.
    assert_eq!(v.value(0, 0, 0), Some(1200.0 - 1024.0));
    assert_eq!(v.value(3, 2, 0), Some(1200.0 + 23.0 - 1024.0));
    assert_eq!(v.value(0, 0, 2), Some(1000.0 - 1024.0));
    assert!(f.warnings.is_empty(), "{:?}", f.warnings);
}

#[test]
fn uneven_spacing_duplicates_and_other_series_are_reported() {
    let dir = tempfile::tempdir().unwrap();
    write_slice(dir.path(), &slice("1", 0.0, 1));
    write_slice(dir.path(), &slice("2", 1.0, 2));
    write_slice(dir.path(), &slice("3", 3.0, 3));
    write_slice(dir.path(), &slice("3-again", 3.0, 4));
    write_slice(
        dir.path(),
        &Slice {
            series: "2.25.2",
            ..slice("scout", 0.0, 9)
        },
    );
    let f = dicom::read_series(dir.path(), &ReadLimits::default()).unwrap();
    assert_eq!(f.volume.dims()[2], 3);
    let said = f.warnings.join("\n");
    assert!(
        said.contains("slice spacing is not uniform (1.000 to 2.000 mm)"),
        "{said}"
    );
    assert!(said.contains("1 slice(s) repeat a position"), "{said}");
    assert!(
        said.contains("1 other series were not read: 2.25.2 (1 slices)"),
        "{said}"
    );
}

#[test]
fn gantry_tilt_is_measured_and_said() {
    let dir = tempfile::tempdir().unwrap();
    // Each slice 2 mm up and 0.2 mm back: a tilt of atan(0.1) = 5.71°.
    for n in 0..4 {
        let mut s = slice(["t0", "t1", "t2", "t3"][n], 2.0 * n as f64, n as i32);
        s.position[1] += 0.2 * n as f64;
        write_slice(dir.path(), &s);
    }
    let f = dicom::read_series(dir.path(), &ReadLimits::default()).unwrap();
    assert!(
        f.warnings
            .iter()
            .any(|w| w.contains("gantry tilt of 5.71°")),
        "{:?}",
        f.warnings
    );
}

#[test]
fn rescale_is_applied_per_slice_and_fractions_give_floats() {
    let dir = tempfile::tempdir().unwrap();
    write_slice(
        dir.path(),
        &Slice {
            slope: 0.5,
            intercept: -1000.0,
            ..slice("x", 0.0, 1)
        },
    );
    write_slice(
        dir.path(),
        &Slice {
            slope: 1.0,
            intercept: -1024.0,
            ..slice("y", 1.0, 2)
        },
    );
    let f = dicom::read_series(dir.path(), &ReadLimits::default()).unwrap();
    // 1101 · 0.5 − 1000 = −449.5 is not an integer, so the volume is float.
    assert_eq!(f.volume.value(1, 0, 0), Some(1101.0 * 0.5 - 1000.0));
    assert_eq!(f.volume.value(1, 0, 1), Some(1201.0 - 1024.0));
    assert!(matches!(f.volume.voxels(), carina_core::Voxels::F32(_)));
}

#[test]
fn mixed_orientations_in_one_series_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    write_slice(dir.path(), &slice("a", 0.0, 1));
    write_slice(
        dir.path(),
        &Slice {
            orientation: [1.0, 0.0, 0.0, 0.0, 0.0, -1.0],
            ..slice("b", 1.0, 2)
        },
    );
    // One SeriesInstanceUID, two orientations: not one volume, and the reader says so.
    let err = dicom::read_series(dir.path(), &ReadLimits::default()).unwrap_err();
    assert!(err.problem.contains("not all oriented alike"), "{err}");
}

#[test]
fn the_series_writer_round_trips_the_real_scan() {
    let original = carina_core::formats::nifti::read(
        &std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/data/ct/totalseg_example_ct_sm.nii.gz"),
        &Default::default(),
    )
    .unwrap()
    .volume;
    let dir = tempfile::tempdir().unwrap();
    dicom::write_series(dir.path(), &original, "round trip").unwrap();
    let back = dicom::read_series(dir.path(), &ReadLimits::default()).unwrap();
    assert_eq!(back.volume.voxels(), original.voxels());
    assert!(
        back.volume.geometry_difference(&original) < 1e-4,
        "{}",
        back.volume.geometry_difference(&original)
    );
    assert!(back.warnings.is_empty(), "{:?}", back.warnings);
}

/// The same three slices in every encoding read to the same HU, through the fast native path and the decoders.
#[test]
fn every_transfer_syntax_gives_the_same_hu() {
    let read = |encoding: Encoding| {
        let dir = tempfile::tempdir().unwrap();
        for (n, z) in [0.0, 1.5, 3.0].iter().enumerate() {
            write_slice(
                dir.path(),
                &Slice {
                    encoding,
                    ..slice(["p", "q", "r"][n], *z, n as i32)
                },
            );
        }
        dicom::read_series(dir.path(), &ReadLimits::default())
            .unwrap_or_else(|e| panic!("{}: {e}", encoding.uid()))
            .volume
    };
    let reference = read(Encoding::ExplicitLittle);
    assert_eq!(reference.value(3, 2, 1), Some(1100.0 + 23.0 - 1024.0));
    for encoding in [
        Encoding::ImplicitLittle,
        Encoding::ExplicitBig,
        Encoding::Deflated,
        Encoding::Rle,
    ] {
        let other = read(encoding);
        assert_eq!(other.voxels(), reference.voxels(), "{}", encoding.uid());
        assert_eq!(other.geometry_difference(&reference), 0.0);
    }
}

/// Bits above BitsStored can hold overlay planes or noise (PS3.5 8.1.1): they are masked off, or, for signed
/// pixels, the sign is extended from the high bit.
#[test]
fn bits_above_bits_stored_are_ignored() {
    let dir = tempfile::tempdir().unwrap();
    // 12 bits, unsigned: 0x3E8 (1000) with garbage 0xB in the top nibble.
    write_slice(
        dir.path(),
        &Slice {
            bits_stored: 12,
            fill: 0xB000 | 1000,
            intercept: 0.0,
            ..slice("u", 0.0, 1)
        },
    );
    let f = dicom::read_series(dir.path(), &ReadLimits::default()).unwrap();
    assert_eq!(f.volume.value(0, 0, 0), Some(1000.0));
    assert_eq!(f.volume.value(3, 2, 0), Some(1023.0));

    let dir = tempfile::tempdir().unwrap();
    // 12 bits, signed: −24 is 0xFE8 in 12-bit two's complement; garbage 0xA above it.
    for encoding in [Encoding::ExplicitLittle, Encoding::ExplicitBig] {
        write_slice(
            dir.path(),
            &Slice {
                bits_stored: 12,
                signed: true,
                fill: 0xAFE8,
                intercept: 0.0,
                encoding,
                ..slice("s", 0.0, 1)
            },
        );
        let f = dicom::read_series(dir.path(), &ReadLimits::default()).unwrap();
        assert_eq!(f.volume.value(0, 0, 0), Some(-24.0), "{}", encoding.uid());
        assert_eq!(f.volume.value(3, 2, 0), Some(-1.0), "{}", encoding.uid());
    }
}
