#![no_main]
//! The range-grid PLY importer (the Stanford scans) on arbitrary bytes.
use libfuzzer_sys::fuzz_target;
mod common;

fuzz_target!(|data: &[u8]| {
    let p = common::scratch("input.ply", data);
    let _ = rangebody::import::read_range_grid_ply(&p);
});
