//! Fuzz target `urdf`: see `jservo_tests::fuzz::urdf`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| jservo_tests::fuzz::urdf(data));
