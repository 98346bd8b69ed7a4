//! The command line: argument definitions, dispatch and reporting. Every command's work is
//! the library's (`rangebody::pipeline` for the stages and the sources); this layer turns
//! arguments into its calls and its results into lines, JSON and exit codes.

mod archive_cmds;
mod choices;
mod demo;
mod import;
mod show;
mod simulate;
mod stage;

use clap::{Parser, Subcommand};
use rangebody::archive::{self, Archive};
use rangebody::error::Result;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

pub use import::ImportCmd;
pub use simulate::SimulateArgs;
pub use stage::RunCmd;

/// Exit codes (docs/cli.md): success; an error (one line on stderr); `validate` or
/// `verify` found problems in the archive; the command line did not parse (a usage error,
/// BSD's EX_USAGE).
pub const EXIT_ERROR: u8 = 1;
pub const EXIT_FOUND: u8 = 2;
pub const EXIT_USAGE: u8 = 64;

#[derive(Parser, Debug)]
#[command(
    name = "rangebody",
    version,
    about = "Structured-light range imaging of body parts into a movable model, kept in one HDF5 archive"
)]
pub struct Cli {
    /// No progress bars and no summaries (errors are still printed).
    #[arg(long, short, global = true)]
    pub quiet: bool,
    /// Refuse at once, instead of waiting, when another process is writing the archive.
    #[arg(long, global = true)]
    pub no_wait: bool,
    /// Log to stderr: -v each stage's jobs, timings and decisions (info), -vv more (debug).
    /// RUST_LOG (e.g. `RUST_LOG=rangebody=debug`) takes precedence; off by default.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Create a new, empty archive.
    New {
        archive: PathBuf,
        #[arg(long)]
        subject: String,
        /// Replace an existing file.
        #[arg(long)]
        force: bool,
    },
    /// Bring data into an archive.
    #[command(subcommand)]
    Import(ImportCmd),
    /// Run a stage.
    #[command(subcommand)]
    Run(RunCmd),
    /// Write an artifact to a file; the format follows OUT's extension. `all` writes every
    /// artifact in every format it has into the folder OUT, with a manifest.json.
    Export {
        archive: PathBuf,
        /// Archive group path, e.g. range/station0/pos0 or decode/station0/pos0[/column];
        /// `subject` (one MultiBlock .vtkhdf) or `all`.
        artifact: String,
        out: PathBuf,
        /// ASCII instead of binary (PLY).
        #[arg(long)]
        ascii: bool,
        /// With `all`: leave out artifacts under this group (e.g. captures), or whose name
        /// starts with this prefix when it ends in `*` (e.g. 'truth/bone_*'); repeatable.
        #[arg(long, value_name = "GROUP")]
        skip: Vec<String>,
        /// Print one JSON object: the files written, the seconds taken.
        #[arg(long)]
        json: bool,
    },
    /// Write the whole subject (the archive and its sidecar folder ARCHIVE.d/) into one
    /// self-contained HDF5 file, to move or send; every command reads it as an archive.
    Pack { archive: PathBuf, out: PathBuf },
    /// Turn a packed archive (or one made before sidecars) into ARCHIVE and its sidecar
    /// folder ARCHIVE.d/.
    Unpack { packed: PathBuf, archive: PathBuf },
    /// Copy an archive under a new name with its sidecars (hard-linked where possible).
    Copy { archive: PathBuf, out: PathBuf },
    /// Rename an archive with its sidecar folder (`mv` of the file alone breaks its links).
    Move { archive: PathBuf, out: PathBuf },
    /// Show the archive's tree: groups, datasets, shapes, dtypes, attributes, provenance.
    Inspect {
        archive: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Check an archive against the schema; non-zero exit when anything is wrong.
    Validate {
        archive: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Check the archive against its provenance: every recorded output's checksum against
    /// the stored dataset (tampered, missing), every record's inputs (stale: an input
    /// changed since, or was made by a stale record), and datasets no record covers
    /// (unrecorded); with --recompute, also re-run the stages on a copy and compare their
    /// outputs bit for bit (not reproduced). Non-zero exit when anything is found.
    Verify {
        archive: PathBuf,
        /// Only this stage's records (e.g. fuse, skin, fit).
        #[arg(long)]
        stage: Option<String>,
        /// Re-run every recorded stage (or --stage) on a temporary copy of the archive from
        /// its recorded command, in pipeline order, and compare each output with the stored
        /// one bit for bit.
        #[arg(long)]
        recompute: bool,
        #[arg(long)]
        json: bool,
    },
    /// Re-run a stage from its recorded command lines (one per record: decode and
    /// triangulate per capture, calibrate per station, deform per pose). Refuses stale
    /// inputs unless --force.
    Rerun {
        /// The stage: calibrate, decode, triangulate, fuse, skin, fit, deform or measure (the
        /// archive's records say which it holds; imports and simulate are sources, not re-run).
        stage: String,
        archive: PathBuf,
        /// Only the record of this output group (e.g. /poses/bend, /range/station0/pos0).
        #[arg(long)]
        output: Option<String>,
        #[arg(long)]
        force: bool,
        /// Print one JSON object: the records written, the seconds taken.
        #[arg(long)]
        json: bool,
    },
    /// Print the archive schema (JSON) or the format document generated from it.
    Schema {
        #[arg(long)]
        markdown: bool,
    },
    /// Render the pattern stacks a rig of stations would record of a subject (ground truth
    /// under /truth, the rig under /rig, the stacks under /captures).
    Simulate(SimulateArgs),
    /// Fit the anatomy template to the Visible Human bones (writes the JSON shipped as
    /// data/template/vhf.json).
    Template {
        /// Output JSON.
        out: PathBuf,
        /// Folder holding vhf-lower-limb/ (default: found as ../shared/data).
        #[arg(long)]
        data: Option<PathBuf>,
    },
    /// Draw a pose's start and last step side by side (PNG): the skin shaded (surface),
    /// wireframes of bones, calf and about 2 500 fat springs (anatomy), or the bones and
    /// the calf shaded through the translucent skin (xray); or a measured state's foot
    /// from above and from the side with each measurement drawn (measurements).
    Picture {
        archive: PathBuf,
        /// The pose (/poses/NAME); with --style measurements, a measured state: rest, or a
        /// pose (its last step).
        pose: String,
        out: PathBuf,
        #[arg(long, value_enum, default_value_t = choices::Style::Surface)]
        style: choices::Style,
    },
    /// Write a PNG of every artifact (captures' white frames, code maps and masks, range
    /// images, the fused surface, skin, anatomy and poses) and an index.html laying them
    /// out with the archive's summary.
    Preview {
        archive: PathBuf,
        out_dir: PathBuf,
        /// Print what was written as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Run the whole pipeline on the shipped real data into demo/.
    Demo {
        /// Output folder.
        #[arg(long, default_value = "demo")]
        out: PathBuf,
        /// Folder holding procam-chessboard/ (default: found as ../shared/data from here).
        #[arg(long)]
        data: Option<PathBuf>,
    },
}

/// The command line's definition, with each stage's parameters in its `--help`.
pub fn command() -> clap::Command {
    use clap::CommandFactory;
    Cli::command().mut_subcommand("run", |mut run| {
        for s in rangebody::pipeline::PIPELINE {
            run = run.mut_subcommand(s, |c| c.after_help(rangebody::pipeline::params_help(s)));
        }
        run
    })
}

/// Parses the arguments: the command line, or the exit code of help, a version, or a
/// usage error (printed).
pub fn parse() -> std::result::Result<Cli, ExitCode> {
    use clap::FromArgMatches;
    command()
        .try_get_matches()
        .and_then(|m| Cli::from_arg_matches(&m))
        .map_err(|e| {
            let _ = e.print();
            ExitCode::from(if e.use_stderr() { EXIT_USAGE } else { 0 })
        })
}

/// The summary lines of a command run with `--json`, collected instead of printed.
static SUMMARY: std::sync::Mutex<Option<Vec<String>>> = std::sync::Mutex::new(None);

fn summary() -> std::sync::MutexGuard<'static, Option<Vec<String>>> {
    SUMMARY.lock().unwrap_or_else(|e| e.into_inner())
}

/// Prints a summary line (unless quiet), or keeps it for the JSON object of `--json`.
fn say(quiet: bool, msg: impl AsRef<str>) {
    if let Some(lines) = summary().as_mut() {
        lines.push(msg.as_ref().to_string());
    } else if !quiet {
        println!("{}", msg.as_ref());
    }
}

/// Prints each line with [`say`].
fn say_all(quiet: bool, lines: &[String]) {
    for l in lines {
        say(quiet, l);
    }
}

/// Runs `f` (handed the quiet flag to use). With `json`, it runs quiet and then prints
/// one JSON object on stdout: `command`, `ok`, `seconds`, `summary` (the lines it would
/// have printed), `error` when it failed, and for an archive the provenance `records` it
/// wrote (none when it failed: the archive keeps its previous contents).
fn reported(
    json: bool,
    command: &str,
    archive: Option<&Path>,
    q: bool,
    f: impl FnOnce(bool) -> Result<()>,
) -> Result<()> {
    if !json {
        return f(q);
    }
    *summary() = Some(Vec::new());
    archive::log_records(true);
    let start = std::time::Instant::now();
    let r = f(true);
    let seconds = start.elapsed().as_secs_f64();
    let written = archive::log_records(false);
    let lines = summary().take().unwrap_or_default();
    let mut o = serde_json::json!({"command": command, "ok": r.is_ok(), "seconds": seconds, "summary": lines});
    if let Some(p) = archive {
        let records: Vec<archive::Record> = match (&r, Archive::open(p)) {
            (Ok(()), Ok(a)) => a
                .records()
                .into_iter()
                .filter(|x| written.contains(&(x.stage.clone(), x.output.clone())))
                .collect(),
            _ => Vec::new(),
        };
        o["archive"] = serde_json::json!(p);
        o["records"] = serde_json::to_value(records).expect("json");
    }
    if let Err(e) = &r {
        o["error"] = serde_json::json!(advised(e));
    }
    println!("{}", serde_json::to_string_pretty(&o).expect("json"));
    r
}

/// An error's line, with the command that supplies a missing input where one does.
pub fn advised(e: &rangebody::Error) -> String {
    let line = e.to_string();
    if let rangebody::Error::MissingInput { .. } = e {
        for (what, run) in [
            (
                "calibration captures",
                "rangebody import captures --calibration",
            ),
            ("/poses", "rangebody run deform --pose NAME"),
            ("/captures", "rangebody import captures"),
            ("/decode", "rangebody run decode"),
            ("/range", "rangebody run triangulate"),
            ("/fusion", "rangebody run fuse"),
            ("/skin", "rangebody run skin"),
            ("/anatomy", "rangebody run fit"),
            ("/rig/stations", "rangebody import calibration"),
            ("/truth", "rangebody simulate"),
        ] {
            if line.contains(what) && !line.contains("rangebody ") {
                return format!("{line} (run `{run}` first)");
            }
        }
    }
    line
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<ExitCode> {
    let q = cli.quiet;
    match cli.command {
        Command::Import(cmd) => import::run(cmd, q)?,
        Command::Run(cmd) => stage::run(cmd, q)?,
        Command::Rerun {
            stage,
            archive,
            output,
            force,
            json,
        } => stage::rerun(&stage, &archive, output.as_deref(), force, json, q)?,
        Command::Simulate(a) => simulate::run(&a, q)?,
        Command::Demo { out, data } => demo::demo(&out, data, q)?,
        Command::Export {
            archive,
            artifact,
            out,
            ascii,
            skip,
            json,
        } => show::export(&archive, &artifact, &out, ascii, &skip, json, q)?,
        Command::Picture {
            archive,
            pose,
            out,
            style,
        } => {
            rangebody::preview::picture(&archive, &pose, &out, style.name(), q)?;
            say(q, format!("wrote {}", out.display()));
        }
        Command::Preview {
            archive,
            out_dir,
            json,
        } => show::preview(&archive, &out_dir, json, q)?,
        Command::Template { out, data } => show::template(&out, data, q)?,
        other => return archive_cmds::run(other, q),
    }
    Ok(ExitCode::SUCCESS)
}
