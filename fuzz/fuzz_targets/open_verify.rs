#![no_main]
//! Fuzz target `open_verify`: see `crypt3d_format::fuzzing::open_verify`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    crypt3d_format::fuzzing::open_verify(data);
});
