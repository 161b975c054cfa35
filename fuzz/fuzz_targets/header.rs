#![no_main]
//! Fuzz target `header`: see `crypt3d_format::fuzzing::header`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    crypt3d_format::fuzzing::header(data);
});
