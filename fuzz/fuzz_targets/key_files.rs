#![no_main]
//! Fuzz target `key_files`: see `crypt3d_protocol::fuzzing::key_files`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    crypt3d_protocol::fuzzing::key_files(data);
});
