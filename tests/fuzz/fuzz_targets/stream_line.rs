//! Fuzz target `stream_line`: see `jservo_tests::fuzz::stream_line`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| jservo_tests::fuzz::stream_line(data));
