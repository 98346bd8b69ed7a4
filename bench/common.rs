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
