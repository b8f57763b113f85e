#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|input: carina_fuzz::Exchange| {
    carina_fuzz::exchange(&input);
});
