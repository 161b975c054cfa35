#![no_main]
//! Fuzz target `readers_raw`: see `crypt3d_readers::fuzzing::raw`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    crypt3d_readers::fuzzing::raw(data);
});
