#![no_main]
//! The capture importer on a folder of frames: the fuzzed bytes as the first PNG, valid
//! 8×6 8-bit PNGs as the rest (sizes, bit depths, chunks and truncation are all reached).
use libfuzzer_sys::fuzz_target;
mod common;

fuzz_target!(|data: &[u8]| {
    let layout = rangebody::capture::FrameLayout::gray_columns(8);
    let first = common::scratch("stack/00.png", data);
    let dir = first.parent().unwrap().to_path_buf();
    for k in 1..layout.frames {
        let p = dir.join(format!("{k:02}.png"));
        if !p.exists() {
            image::GrayImage::from_pixel(8, 6, image::Luma([128]))
                .save(&p)
                .unwrap();
        }
    }
    let _ = rangebody::import::read_capture_dir(&dir, layout);
});
