//! The `sequence_meta` parser of `oneocc_integration::parsers` on libFuzzer's inputs.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| (oneocc_integration::parsers::parser("sequence_meta").parse)(data));
