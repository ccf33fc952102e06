//! Fuzz target `measurement`: see `jservo_tests::fuzz::measurement`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| jservo_tests::fuzz::measurement(data));
