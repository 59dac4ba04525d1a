//! The `ros2_message` parser of `oneocc_integration::parsers` on libFuzzer's inputs.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| (oneocc_integration::parsers::parser("ros2_message").parse)(data));
