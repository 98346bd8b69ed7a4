#![no_main]
//! The OpenCV FileStorage reader (XML and YAML: the first byte picks the suffix, so both
//! parsers are reached) on arbitrary bytes.
use libfuzzer_sys::fuzz_target;
mod common;

fuzz_target!(|data: &[u8]| {
    let (ext, body) = match data.split_first() {
        Some((b, rest)) if b % 2 == 0 => ("xml", rest),
        Some((_, rest)) => ("yaml", rest),
        None => ("xml", data),
    };
    let p = common::scratch(&format!("input.{ext}"), body);
    let _ = rangebody::import::read_opencv_storage(&p);
});
