//! The `rangebody` command: parse, dispatch, report errors.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = rangebody::cli::Cli::parse();
    match rangebody::cli::run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("rangebody: error: {e}");
            std::process::ExitCode::from(1)
        }
    }
}
