#![no_main]
//! converters::ply::read on arbitrary bytes: an error or a value, never a panic, a hang
//! or an allocation the file cannot justify.
use libfuzzer_sys::fuzz_target;
mod common;

fuzz_target!(|data: &[u8]| {
    let p = common::scratch("input.ply", data);
    let _ = converters::ply::read(&p);
});
