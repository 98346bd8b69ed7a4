//! Decode and import benchmarks (run by bench/run; prints one JSON object per line).
//!
//! decode: the real 1280×1024 capture_0 (10 column + 10 row bits with inverses, white,
//! black), 1 and 2 threads, the default parameters and the OpenCV preset; median of
//! repeated runs, in Mpixel/s (output pixels per second).
//! import: PNG decode + gzip/shuffle compress + HDF5 write per frame.

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use rangebody::archive::Archive;
use rangebody::capture::FrameLayout;
use rangebody::decode::{decode, DecodeParams};
use std::path::PathBuf;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn main() {
    let data = rangebody::phantom::find_data_dir().expect("shared data");
    let dir = data.join("procam-chessboard/capture_0");
    let t = Instant::now();
    let (cap, _) =
        rangebody::import::read_capture_dir(&dir, FrameLayout::opencv_graycode(1024, 768)).unwrap();
    let png_s = t.elapsed().as_secs_f64();
    let [nf, rows, cols] = cap.frames.shape();
    let mpix = (rows * cols) as f64 / 1e6;
    let reps: usize = std::env::var("BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(15);
    for threads in [1usize, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let mut cases = vec![
            ("default", DecodeParams::defaults_for(8)),
            ("opencv", DecodeParams::opencv_for(8)),
        ];
        if std::env::var_os("BENCH_PARTS").is_some() {
            let o = DecodeParams::opencv_for(8);
            cases.push((
                "stripe_smooth-only",
                DecodeParams {
                    stripe_smooth: 3,
                    ..o
                },
            ));
            cases.push((
                "spike-only",
                DecodeParams {
                    max_code_jump: 1.0,
                    min_support: 3,
                    ..o
                },
            ));
            cases.push((
                "smooth-only",
                DecodeParams {
                    smooth_radius: 1,
                    ..o
                },
            ));
        }
        for (name, p) in cases {
            let times: Vec<f64> = (0..reps)
                .map(|_| {
                    pool.install(|| {
                        let t = Instant::now();
                        let d = decode(&cap, &p).unwrap();
                        std::hint::black_box(&d);
                        t.elapsed().as_secs_f64()
                    })
                })
                .collect();
            let m = median(times);
            println!(
                "{{\"bench\":\"decode\",\"impl\":\"rangebody-{name}\",\"threads\":{threads},\"seconds\":{m:.6},\"mpix_per_s\":{:.1}}}",
                mpix / m
            );
        }
    }
    // import: PNG read (parallel) + archive write with compression, per frame
    let tmp = std::env::temp_dir().join(format!("rangebody-bench-{}.h5", std::process::id()));
    Archive::create(&tmp, "bench", true).unwrap();
    let t = Instant::now();
    Archive::modify(&tmp, |a| a.write_capture("s", "p", &cap, "bench")).unwrap();
    let write_s = t.elapsed().as_secs_f64();
    let _ = std::fs::remove_file(&tmp);
    println!(
        "{{\"bench\":\"import\",\"impl\":\"rangebody\",\"frames\":{nf},\"png_decode_ms_per_frame\":{:.2},\"write_ms_per_frame\":{:.2},\"total_ms_per_frame\":{:.2}}}",
        1e3 * png_s / nf as f64,
        1e3 * write_s / nf as f64,
        1e3 * (png_s + write_s) / nf as f64
    );
    let _ = PathBuf::new();
}
