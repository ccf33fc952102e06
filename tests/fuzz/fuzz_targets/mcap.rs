//! Fuzz target `mcap`: see `jservo_tests::fuzz::mcap`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| jservo_tests::fuzz::mcap(data));
