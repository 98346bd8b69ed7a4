//! Commit benchmark (run by bench/run): what a stage costs on a subject holding ≥ 4 GB of
//! captures against the same subject without them. From BASE (bench/run's: the analytic
//! phantom at four stations × two positions, decoded and triangulated) it makes
//!
//! * `small.h5`: BASE without its captures;
//! * `big.h5`: BASE with synthetic captures added until its sidecars hold BENCH_CAPTURE_GB
//!   (default 4.2) GB: random 8-bit frames, which deflate cannot shrink, 22 frames of
//!   1280×1024 a capture;
//! * `big_packed.h5`: `big.h5` packed into one file, the layout of archives before
//!   sidecars, in which every commit copies the captures;
//!
//! then times `rangebody run fuse ARCHIVE --voxel 2 --force` (the binary, as a user runs
//! it; `--force` because the small archive's records name captures it no longer has) on
//! each, alternating, median of BENCH_REPS runs. Prints one JSON object per line.
//!
//! Usage: cargo bench --bench commit -- BASE OUT_DIR  (RANGEBODY_BIN: the binary, default
//! target/release/rangebody)

mod common;

use rangebody::archive::{self, Archive};
use rangebody::capture::{Capture, FrameLayout, Frames};
use std::path::{Path, PathBuf};
use std::time::Instant;

fn bytes_under(p: &Path) -> u64 {
    let mut n = std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
    if let Ok(d) = std::fs::read_dir(archive::sidecar::folder(p)) {
        n += d
            .flatten()
            .filter_map(|e| e.metadata().ok())
            .map(|m| m.len())
            .sum::<u64>();
    }
    n
}

/// xorshift64*: incompressible bytes, fast, the same every run.
fn noise(seed: u64, n: usize) -> Vec<u8> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut v = Vec::with_capacity(n + 8);
    while v.len() < n {
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        v.extend_from_slice(&x.wrapping_mul(0x2545_F491_4F6C_DD1D).to_le_bytes());
    }
    v.truncate(n);
    v
}

fn fuse_seconds(bin: &Path, a: &Path) -> f64 {
    let t = Instant::now();
    let o = std::process::Command::new(bin)
        .args(["--quiet", "run", "fuse"])
        .arg(a)
        .args(["--voxel", "2", "--force"])
        .output()
        .expect("run rangebody");
    assert!(
        o.status.success(),
        "{}: {}",
        a.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    t.elapsed().as_secs_f64()
}

fn main() {
    let args = common::positional(2, "cargo bench --bench commit -- BASE OUT_DIR");
    let (base, out) = (args[0].clone(), args[1].clone());
    let reps = common::reps(5);
    let gb: f64 = std::env::var("BENCH_CAPTURE_GB")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(4.2);
    let bin = PathBuf::from(
        std::env::var("RANGEBODY_BIN").unwrap_or_else(|_| "target/release/rangebody".into()),
    );
    std::fs::create_dir_all(&out).unwrap();
    let (small, big, packed) = (
        out.join("small.h5"),
        out.join("big.h5"),
        out.join("big_packed.h5"),
    );
    for p in [&small, &big, &packed] {
        archive::remove(p);
    }

    // the subject without captures: the links to them gone (their sidecars follow at the
    // next commit)
    archive::copy(&base, &small).unwrap();
    {
        let f = hdf5_metno::File::open_rw(&small).unwrap();
        f.unlink("captures").unwrap();
    }
    // the subject with ≥ gb GB of captures
    archive::copy(&base, &big).unwrap();
    let (w, h, frames) = (1280usize, 1024usize, 22usize);
    let layout = FrameLayout::gray_columns(1024);
    assert_eq!(layout.frames, frames);
    let mut k = 0u64;
    let t = Instant::now();
    while (bytes_under(&big) as f64) < gb * 1e9 {
        Archive::modify(&big, |a| {
            for _ in 0..8 {
                let v = noise(k, frames * h * w);
                let cap = Capture {
                    frames: Frames::U8(ndarray::Array3::from_shape_vec((frames, h, w), v).unwrap()),
                    layout: layout.clone(),
                };
                a.write_capture(
                    &format!("synthetic{}", k / 2),
                    &format!("pos{}", k % 2),
                    &cap,
                    "bench",
                )?;
                k += 1;
            }
            Ok(())
        })
        .unwrap();
    }
    eprintln!(
        "commit bench: {k} synthetic captures, {:.2} GB, written in {:.0} s",
        bytes_under(&big) as f64 / 1e9,
        t.elapsed().as_secs_f64()
    );
    archive::pack(&big, &packed).unwrap();

    let cases = [("small", &small), ("big", &big), ("big_packed", &packed)];
    let mut times: Vec<Vec<f64>> = vec![Vec::new(); cases.len()];
    for _ in 0..reps {
        for (i, (_, p)) in cases.iter().enumerate() {
            times[i].push(fuse_seconds(&bin, p));
        }
    }
    for ((name, p), mut t) in cases.iter().zip(times) {
        t.sort_by(|a, b| a.partial_cmp(b).unwrap());
        println!(
            "{}",
            serde_json::json!({
                "bench": "commit",
                "archive": name,
                "bytes": bytes_under(p),
                "root_bytes": std::fs::metadata(p).unwrap().len(),
                "stage": "run fuse --voxel 2",
                "seconds": t[t.len() / 2],
                "min": t[0],
                "max": t[t.len() - 1],
                "reps": t.len(),
            })
        );
    }
    for p in [&small, &big, &packed] {
        archive::remove(p);
    }
}
