#![no_main]
//! Fuzz target `requests`: see `crypt3d_services::fuzzing::public_requests`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    crypt3d_services::fuzzing::public_requests(data);
});
