#![no_main]
//! NRRD headers with attached data: raw, gzip, text.
use carina_core_fuzz::*;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    check_volume(carina_core::formats::nrrd::read_bytes(
        "fuzz.nrrd",
        data,
        &limits(),
    ));
});
