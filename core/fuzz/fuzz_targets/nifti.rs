#![no_main]
//! NIfTI-1/2 headers, either byte order, gzip, 4-D.
use carina_core_fuzz::*;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    check_volume(carina_core::formats::nifti::read_bytes(
        "fuzz.nii",
        data,
        &carina_core::formats::nifti::NiftiOptions {
            limits: limits(),
            ..Default::default()
        },
    ));
});
