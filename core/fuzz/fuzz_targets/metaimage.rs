#![no_main]
//! MetaImage headers with embedded data, raw or zlib.
use carina_core_fuzz::*;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    check_volume(carina_core::formats::metaimage::read_bytes(
        "fuzz.mha",
        data,
        &limits(),
    ));
});
