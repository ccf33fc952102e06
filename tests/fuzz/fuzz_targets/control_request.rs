//! Fuzz target `control_request`: see `jservo_tests::fuzz::control_request`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| jservo_tests::fuzz::control_request(data));
