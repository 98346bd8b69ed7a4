//! The `rangebody` command: parse, dispatch, report errors (the commands are in `cli/`).

mod cli;

/// mimalloc keeps freed pages for reuse: with the system allocator every large buffer
/// (a decode writes ~14 MB of outputs) goes back to the OS and is page-faulted in again
/// on the next use, which halved decode throughput in bench/decode.rs.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The `log` records of the library to stderr: RUST_LOG when set, else -v (info) or -vv
/// (debug) for rangebody's own records, else none.
fn init_logging(verbose: u8) {
    let mut b = env_logger::Builder::new();
    b.format_timestamp_millis()
        .target(env_logger::Target::Stderr);
    match std::env::var("RUST_LOG") {
        Ok(spec) if !spec.trim().is_empty() => {
            b.parse_filters(&spec);
        }
        _ => {
            let level = match verbose {
                0 => log::LevelFilter::Off,
                1 => log::LevelFilter::Info,
                _ => log::LevelFilter::Debug,
            };
            b.filter_module("rangebody", level);
        }
    }
    b.init();
}

fn main() -> std::process::ExitCode {
    // Output piped into a reader that stops early (`| head`) ends the program quietly, as
    // for any Unix tool, instead of a panic on the failed write (Rust ignores SIGPIPE).
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of one signal before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // external links are resolved beside the archive only, never by a prefix from outside
    // SAFETY: no other thread runs yet.
    unsafe {
        std::env::remove_var("HDF5_EXT_PREFIX");
    }
    let cli = match cli::parse() {
        Ok(c) => c,
        Err(code) => return code,
    };
    init_logging(cli.verbose);
    rangebody::archive::lock::set_wait(!cli.no_wait, cli.quiet);
    match cli::run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("rangebody: error: {}", cli::advised(&e));
            std::process::ExitCode::from(cli::EXIT_ERROR)
        }
    }
}
