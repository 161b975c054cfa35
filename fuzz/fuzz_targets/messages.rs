#![no_main]
//! Fuzz target `messages`: see `crypt3d_render::fuzzing::messages`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    crypt3d_render::fuzzing::messages(data);
});
