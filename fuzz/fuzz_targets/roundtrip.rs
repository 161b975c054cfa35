#![no_main]
//! Fuzz target `roundtrip`: see `crypt3d_format::fuzzing::roundtrip`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    crypt3d_format::fuzzing::roundtrip(data);
});
