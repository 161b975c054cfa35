#![no_main]
//! Fuzz target `readers_nrrd`: see `crypt3d_readers::fuzzing::nrrd`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    crypt3d_readers::fuzzing::nrrd(data);
});
