#![no_main]
//! NDI Track and Combined-API CSV exports.
use carina_core_fuzz::*;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        check_log(carina_core::tracking::read_ndi_csv("fuzz.csv", text));
    }
});
