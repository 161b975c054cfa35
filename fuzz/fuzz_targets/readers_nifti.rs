#![no_main]
//! Fuzz target `readers_nifti`: see `crypt3d_readers::fuzzing::nifti`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    crypt3d_readers::fuzzing::nifti(data);
});
