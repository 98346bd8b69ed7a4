//! Shared helpers for the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_rangebody")
}

/// ../shared/data from the project root.
pub fn data() -> PathBuf {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    assert!(
        d.join("procam-chessboard").is_dir(),
        "shared data not found at {}",
        d.display()
    );
    d
}

pub fn board() -> PathBuf {
    data().join("procam-chessboard")
}

pub fn run(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    let mut c = Command::new(bin());
    c.arg("--quiet");
    for a in args {
        c.arg(a);
    }
    c.output().expect("run rangebody")
}

pub fn ok(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    let o = run(args);
    assert!(
        o.status.success(),
        "rangebody failed: {}\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    o
}

/// Asserts a clean failure: non-zero exit, one line on stderr naming `needles`, no panic.
pub fn fails(args: &[&dyn AsRef<std::ffi::OsStr>], needles: &[&str]) -> String {
    let o = run(args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success(), "expected failure, got success: {err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    assert_eq!(
        o.status.code(),
        Some(1),
        "exit code for a clean error is 1: {err}"
    );
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "one-line error expected, got: {err}"
    );
    for n in needles {
        assert!(err.contains(n), "error should mention '{n}': {err}");
    }
    err
}

pub fn sha(path: &Path) -> Vec<u8> {
    use sha2::Digest;
    sha2::Sha256::digest(std::fs::read(path).expect("read")).to_vec()
}

/// A fresh archive with the real calibration imported.
pub fn archive_with_calibration(dir: &Path) -> PathBuf {
    let a = dir.join("a.h5");
    ok(&[&"new", &a, &"--subject", &"test"]);
    ok(&[
        &"import",
        &"calibration",
        &a,
        &board().join("calibration_result.xml"),
        &"--station",
        &"station0",
    ]);
    a
}

/// Writes a small synthetic OpenCV Gray-code capture (projector = camera, `w × h`):
/// 2·(cb + rb) + 2 frames.
pub fn synthetic_capture(dir: &Path, w: u32, h: u32) -> usize {
    std::fs::create_dir_all(dir).unwrap();
    let bits = |n: u32| (n as f64).log2().ceil() as u32;
    let (cb, rb) = (bits(w), bits(h));
    let mut frames: Vec<image::GrayImage> = Vec::new();
    for (nb, is_col) in [(cb, true), (rb, false)] {
        for k in 0..nb {
            let shift = nb - 1 - k;
            let img = image::GrayImage::from_fn(w, h, |x, y| {
                let v = if is_col { x } else { y };
                let g = v ^ (v >> 1);
                image::Luma([if (g >> shift) & 1 == 1 { 200 } else { 20 }])
            });
            let inv =
                image::GrayImage::from_fn(w, h, |x, y| image::Luma([220 - img.get_pixel(x, y)[0]]));
            frames.push(img);
            frames.push(inv);
        }
    }
    frames.push(image::GrayImage::from_pixel(w, h, image::Luma([220])));
    frames.push(image::GrayImage::from_pixel(w, h, image::Luma([10])));
    for (i, f) in frames.iter().enumerate() {
        f.save(dir.join(format!("frame_{i:02}.png"))).unwrap();
    }
    frames.len()
}

/// A synthetic 64×48 capture in `dir/cap`, imported as station0/pos0 of `archive`.
pub fn import_synthetic(dir: &Path, archive: &Path) {
    let cap = dir.join("cap");
    synthetic_capture(&cap, 64, 48);
    ok(&[
        &"import",
        &"captures",
        &archive,
        &cap,
        &"--station",
        &"station0",
        &"--layout",
        &"opencv-graycode:64x48",
    ]);
}

/// Imports the real procam-chessboard `capture` (e.g. "capture_0") as station0/`position`.
pub fn import_board(archive: &Path, capture: &str, position: &str) {
    ok(&[
        &"import",
        &"captures",
        &archive,
        &board().join(capture),
        &"--station",
        &"station0",
        &"--position",
        &position,
    ]);
}
