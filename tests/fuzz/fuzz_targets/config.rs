//! Fuzz target `config`: see `jservo_tests::fuzz::config`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| jservo_tests::fuzz::config(data));
