#![no_main]
//! A DICOM file or a zip of them (Part 10, compressed transfer syntaxes, multi-frame).
use carina_core_fuzz::*;
use libfuzzer_sys::fuzz_target;

// As carina's binaries do: the parser's reservations are capped while it reads (carina_core::allocation_cap).
#[global_allocator]
static ALLOCATOR: carina_core::allocation_cap::CappedAllocator = carina_core::allocation_cap::CappedAllocator;

fuzz_target!(|data: &[u8]| {
    check_volume(carina_core::formats::dicom::read_series_bytes(
        "fuzz.dcm",
        data.to_vec(),
        &limits(),
    ));
});
