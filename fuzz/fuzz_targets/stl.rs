#![no_main]
//! converters::stl::read on arbitrary bytes: an error or a value, never a panic, a hang
//! or an allocation the file cannot justify.
use libfuzzer_sys::fuzz_target;
mod common;

fuzz_target!(|data: &[u8]| {
    let p = common::scratch("input.stl", data);
    let _ = converters::stl::read(&p);
});
