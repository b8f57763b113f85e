#![no_main]
//! PLUS sequence metafiles (MetaImage or NRRD headers with per-frame fields).
use carina_core_fuzz::*;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    check_log(carina_core::tracking::read_plus_sequence(
        "fuzz.igs.mha",
        data,
    ));
});
