//! What every benchmark binary parses (its positional arguments and BENCH_REPS) and the
//! pool of 2 threads the benchmarks run on.
#![allow(dead_code)] // each benchmark binary uses some of these

/// The positional arguments (cargo's own `--bench` flags left out), exiting with `usage`
/// when there are fewer than `n`.
pub fn positional(n: usize, usage: &str) -> Vec<std::path::PathBuf> {
    let args: Vec<std::path::PathBuf> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .map(std::path::PathBuf::from)
        .collect();
    if args.len() < n {
        eprintln!("usage: {usage}");
        std::process::exit(2);
    }
    args
}

/// Repetitions: BENCH_REPS, or `default`; at least one.
pub fn reps(default: usize) -> usize {
    std::env::var("BENCH_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
        .max(1)
}

/// The pool of 2 threads every benchmark runs on (the machine's cores; the peers get 2 too).
pub fn two_threads() -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .expect("a pool of 2 threads")
}

/// Runs `f` `reps` times (at least once): the median of its wall times in seconds, and
/// what its last run returned.
pub fn median_time<T>(reps: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut times = Vec::new();
    let mut last = None;
    for _ in 0..reps.max(1) {
        let t = std::time::Instant::now();
        last = Some(f());
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    (times[times.len() / 2], last.expect("ran at least once"))
}
