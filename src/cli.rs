//! Command-line interface: argument definitions and the commands behind them.

use crate::archive::{self, Archive};
use crate::capture::FrameLayout;
use crate::decode::{self, DecodeParams};
use crate::error::{Error, Result};
use crate::export::{self, ExportOptions};
use crate::import::{self, CalibrationOptions};
use crate::range::{self, TriangulateParams};
use crate::rig::{CodedAxes, Pose};
use crate::schema::Schema;
use clap::{Args, Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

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
        /// The stage: calibrate, decode, triangulate, fuse, skin, fit or deform.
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
    /// or wireframes of bones, calf and about 2 500 fat springs (anatomy).
    Picture {
        archive: PathBuf,
        /// The pose (/poses/NAME).
        pose: String,
        out: PathBuf,
        #[arg(long, default_value = "surface")]
        style: String,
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

#[derive(Args, Debug, Clone)]
pub struct SimulateArgs {
    /// The archive (created when missing).
    pub archive: PathBuf,
    /// The subject: any triangle mesh (.stl, .ply, .obj), in millimetres after scaling.
    #[arg(long, conflicts_with = "phantom")]
    pub subject_mesh: Option<PathBuf>,
    /// A built-in phantom: `vhf` (the Visible Human leg and foot, the default without
    /// --subject-mesh) or `analytic` (a few thousand triangles, for fast tests).
    #[arg(long)]
    pub phantom: Option<String>,
    /// Folder holding vhf-lower-limb/ (default: found as ../shared/data).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Scale applied to the mesh (e.g. 1000 for metres).
    #[arg(long, default_value_t = 1.0)]
    pub subject_scale: f64,
    /// The mesh's up axis (x, y or z; the Stanford scans are y-up); turned to world z.
    #[arg(long, default_value = "z")]
    pub up: String,
    /// Keep the mesh where it is instead of standing it on the floor at the origin.
    #[arg(long)]
    pub keep_position: bool,
    /// Stations around the subject.
    #[arg(long, default_value_t = 4)]
    pub stations: usize,
    /// Stage positions per station.
    #[arg(long, default_value_t = 2)]
    pub positions: usize,
    /// Camera distance from the subject's axis (mm).
    #[arg(long, default_value_t = 800.0)]
    pub distance: f64,
    /// Degrees between stage positions.
    #[arg(long, default_value_t = 20.0)]
    pub step: f64,
    /// Sensor noise σ (grey levels).
    #[arg(long, default_value_t = 1.0)]
    pub noise: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// No floor plane under the subject.
    #[arg(long)]
    pub no_floor: bool,
    /// Also render the captures a calibration needs: per station four handheld boards and,
    /// at every stage position (at least three), a reference prism with boards on its
    /// faces (marked as calibration captures, for `run calibrate`).
    #[arg(long)]
    pub calibration_captures: bool,
    /// Also project row stripes (OpenCV's layout) instead of columns only.
    #[arg(long)]
    pub row_code: bool,
    /// The cameras' image size, WxH pixels (the field of view stays that of the default
    /// 1280x1024 camera: the focal length scales with the width).
    #[arg(long, default_value = "1280x1024", value_parser = parse_camera)]
    pub camera: (u32, u32),
    /// Print one JSON object: the records written, the seconds taken.
    #[arg(long)]
    pub json: bool,
}

#[derive(Subcommand, Debug)]
pub enum ImportCmd {
    /// A folder of 8- or 16-bit PNG frames of one station and stage position.
    Captures {
        archive: PathBuf,
        dir: PathBuf,
        #[arg(long)]
        station: String,
        #[arg(long, default_value = "pos0")]
        position: String,
        /// A named layout (opencv-graycode[:WxH], gray-columns:W) or a JSON layout file.
        /// Default: opencv-graycode at the station's projector resolution (1024x768 without one).
        #[arg(long)]
        layout: Option<String>,
        /// The frames show the reference object: a capture for `run calibrate`.
        #[arg(long)]
        calibration: bool,
        /// Print one JSON object: the records written, the seconds taken.
        #[arg(long)]
        json: bool,
    },
    /// A range image from another scanner (a range-grid PLY, e.g. the Stanford scans),
    /// placed in the world by --conf (a Stanford .conf) or --pose, to /range/S/P.
    Range {
        archive: PathBuf,
        file: PathBuf,
        /// A Stanford .conf naming the file's pose (bmesh FILE tx ty tz qx qy qz qw).
        #[arg(long)]
        conf: Option<PathBuf>,
        /// The pose instead: tx,ty,tz,qx,qy,qz,qw (world = R(q)ᵀ·v + t, file units).
        #[arg(long)]
        pose: Option<String>,
        /// Millimetres per file unit (1000 for the Stanford scans, which are in metres).
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        #[arg(long, default_value = "imported")]
        station: String,
        /// Default: the file's stem.
        #[arg(long)]
        position: Option<String>,
        /// Print one JSON object: the records written, the seconds taken.
        #[arg(long)]
        json: bool,
    },
    /// A mesh or point cloud from another tool (.ply, .obj, .stl) as ground truth
    /// (/truth/NAME, for scoring), as range data (/range/S/P, points only, for fusion) or
    /// as the skin (/skin/net, its vertices the nodes, for fit and deform), scaled to
    /// millimetres and placed by --pose.
    Mesh {
        archive: PathBuf,
        file: PathBuf,
        /// truth, range or skin.
        #[arg(long = "as", value_name = "truth|range|skin")]
        as_: String,
        /// Skin: the spring model, net or cloth.
        #[arg(long, default_value = "cloth")]
        model: String,
        /// The truth mesh's name (/truth/NAME; default: the file's stem).
        #[arg(long)]
        name: Option<String>,
        /// Millimetres per file unit (1000 for metres).
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        /// tx,ty,tz,qx,qy,qz,qw (world = scale·(R(q)ᵀ·v + t), file units).
        #[arg(long)]
        pose: Option<String>,
        /// Range data: the station it is filed under.
        #[arg(long, default_value = "imported")]
        station: String,
        /// Range data: the position (default: the file's stem).
        #[arg(long)]
        position: Option<String>,
        /// Print one JSON object: the records written, the seconds taken.
        #[arg(long)]
        json: bool,
    },
    /// An OpenCV FileStorage calibration (XML or YAML) as written by procam-calibration.
    Calibration {
        archive: PathBuf,
        file: PathBuf,
        #[arg(long)]
        station: String,
        /// Projector resolution, WIDTHxHEIGHT (the file does not record it).
        #[arg(long, default_value = "1024x768")]
        projector_size: String,
        /// Axes the projector codes: column, row or column,row.
        #[arg(long, default_value = "column,row")]
        coded: String,
        /// Station pose in the world: upright (camera looks along +y, z up) or identity.
        #[arg(long, default_value = "upright")]
        world: String,
        /// Print one JSON object: the records written, the seconds taken.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Args, Debug, Clone)]
pub struct StageArgs {
    pub archive: PathBuf,
    #[arg(long)]
    pub station: Option<String>,
    /// Only these positions (capture names; repeatable).
    #[arg(long)]
    pub position: Vec<String>,
    /// Stage parameter, KEY=VALUE (repeatable).
    #[arg(long = "param", value_name = "KEY=VALUE")]
    pub params: Vec<String>,
    /// Run even when an input was made from data that changed since (a stale input; see
    /// `inspect` and `verify`).
    #[arg(long)]
    pub force: bool,
    /// Print one JSON object instead of the summary: the provenance records written, the
    /// seconds taken and the summary lines (see docs/cli.md).
    #[arg(long)]
    pub json: bool,
}

impl StageArgs {
    /// These options as the command line `rerun` repeats: `run STAGE` with the selection
    /// and the parameters (not the archive, not --force), then `extra`.
    pub fn command(&self, stage: &str, extra: &[String]) -> Vec<String> {
        let mut v = vec!["run".to_string(), stage.to_string()];
        if let Some(s) = &self.station {
            v.extend(["--station".to_string(), s.clone()]);
        }
        for p in &self.position {
            v.extend(["--position".to_string(), p.clone()]);
        }
        for kv in &self.params {
            v.extend(["--param".to_string(), kv.clone()]);
        }
        v.extend(extra.iter().cloned());
        v
    }

    /// The same options narrowed to one station.
    fn only_station(&self, station: &str) -> StageArgs {
        StageArgs {
            station: Some(station.to_string()),
            ..self.clone()
        }
    }

    /// The same options narrowed to one station and capture.
    fn only(&self, station: &str, position: &str) -> StageArgs {
        StageArgs {
            station: Some(station.to_string()),
            position: vec![position.to_string()],
            ..self.clone()
        }
    }
}

/// `--name value` pairs of a command line, leaving out absent options.
fn opts(pairs: &[(&str, Option<String>)]) -> Vec<String> {
    pairs
        .iter()
        .filter_map(|(k, v)| v.as_ref().map(|v| [format!("--{k}"), v.clone()]))
        .flatten()
        .collect()
}

#[derive(Subcommand, Debug)]
pub enum RunCmd {
    /// Decode Gray codes of captures into space codes.
    Decode(StageArgs),
    /// Triangulate decoded captures into range images.
    Triangulate(StageArgs),
    /// Fuse range images into the extended octree (/fusion).
    Fuse(FuseArgs),
    /// Sample the fused surface into the skin's spring net (/skin/net).
    Skin(SkinArgs),
    /// Fit the anatomy (bones, joints, calf muscle, fat) to the skin (/anatomy)
    Fit(FitArgs),
    /// Bend the model at its joints in steps (the paper's loop), relaxing skin and fat at
    /// each: /poses/<name>
    Deform(DeformArgs),
    /// Calibrate stations (camera, projector, world frame) from their decoded
    /// calibration captures of a reference object; writes /rig/stations/*.
    Calibrate(CalibrateArgs),
}

#[derive(Args, Debug, Clone)]
pub struct FuseArgs {
    #[command(flatten)]
    pub stage: StageArgs,
    /// Voxel edge (mm).
    #[arg(long, default_value_t = 1.0)]
    pub voxel: f64,
}

#[derive(Args, Debug, Clone)]
pub struct SkinArgs {
    #[command(flatten)]
    pub stage: StageArgs,
    /// Sampling size (mm): one node per cell of this size the fused surface crosses.
    #[arg(long, default_value_t = 2.0)]
    pub spacing: f64,
    /// Spring model: net (the paper's elastic net) or cloth (its elastic cloth).
    #[arg(long, default_value = "cloth")]
    pub model: String,
}

#[derive(Args, Debug, Clone)]
pub struct FitArgs {
    #[command(flatten)]
    pub stage: StageArgs,
    /// The template: vhf (shipped, fitted to the Visible Human bones) or a template JSON.
    #[arg(long, default_value = "vhf")]
    pub template: String,
}

#[derive(Args, Debug, Clone)]
pub struct DeformArgs {
    #[command(flatten)]
    pub stage: StageArgs,
    /// The pose's name (/poses/NAME; replaced if it exists).
    #[arg(long)]
    pub pose: String,
    /// JOINT:DEGREES, flexion positive (repeatable; joints: knee, ankle, mtp1…mtp5, or
    /// mtp for all five). Joints not named keep the start pose's angle.
    #[arg(long = "joint", value_name = "JOINT:DEGREES")]
    pub joints: Vec<String>,
    /// Steps from the start to the angles.
    #[arg(long, default_value_t = 20)]
    pub steps: usize,
    /// Start from this stored pose's last step instead of the rest shape.
    #[arg(long)]
    pub from: Option<String>,
}

#[derive(Args, Debug, Clone)]
pub struct CalibrateArgs {
    #[command(flatten)]
    pub stage: StageArgs,
    /// The reference object: chessboard:COLSxROWS:SQUARE_MM (inner corners), or a JSON
    /// file of boards (see docs/pipeline.md). Default: the reference the calibration
    /// captures name (simulate --calibration-captures records it).
    #[arg(long)]
    pub reference: Option<String>,
    /// Projector resolution WIDTHxHEIGHT, when the capture layout does not give both.
    #[arg(long)]
    pub projector_size: Option<String>,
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
        o["error"] = serde_json::json!(e.to_string());
    }
    println!("{}", serde_json::to_string_pretty(&o).expect("json"));
    r
}

impl RunCmd {
    /// The stage's name and its common options.
    fn stage(&self) -> (&'static str, &StageArgs) {
        match self {
            RunCmd::Decode(a) => ("decode", a),
            RunCmd::Triangulate(a) => ("triangulate", a),
            RunCmd::Fuse(a) => ("fuse", &a.stage),
            RunCmd::Skin(a) => ("skin", &a.stage),
            RunCmd::Fit(a) => ("fit", &a.stage),
            RunCmd::Deform(a) => ("deform", &a.stage),
            RunCmd::Calibrate(a) => ("calibrate", &a.stage),
        }
    }
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<ExitCode> {
    let q = cli.quiet;
    match cli.command {
        Command::New {
            archive,
            subject,
            force,
        } => {
            Archive::create(&archive, &subject, force)?;
            say(
                q,
                format!("created {} (subject {subject})", archive.display()),
            );
        }
        Command::Import(ImportCmd::Captures {
            archive,
            dir,
            station,
            position,
            layout,
            calibration,
            json,
        }) => reported(json, "import captures", Some(&archive), q, |q| {
            import_captures(&archive, &dir, &station, &position, layout.as_deref(), q)?;
            if calibration {
                Archive::modify(&archive, |a| {
                    a.mark_calibration_capture(&station, &position)
                })?;
            }
            Ok(())
        })?,
        Command::Import(ImportCmd::Range {
            archive,
            file,
            conf,
            pose,
            scale,
            station,
            position,
            json,
        }) => reported(json, "import range", Some(&archive), q, |q| {
            import_range(
                &archive,
                &file,
                conf.as_deref(),
                pose.as_deref(),
                scale,
                &station,
                position.as_deref(),
                q,
            )
        })?,
        Command::Import(ImportCmd::Mesh {
            archive,
            file,
            as_,
            model,
            name,
            scale,
            pose,
            station,
            position,
            json,
        }) => reported(json, "import mesh", Some(&archive), q, |q| {
            import_mesh(
                &archive,
                &file,
                &as_,
                &model,
                name.as_deref(),
                scale,
                pose.as_deref(),
                &station,
                position.as_deref(),
                q,
            )
        })?,
        Command::Import(ImportCmd::Calibration {
            archive,
            file,
            station,
            projector_size,
            coded,
            world,
            json,
        }) => reported(json, "import calibration", Some(&archive), q, |q| {
            import_calibration(
                &archive,
                &file,
                &station,
                &projector_size,
                &coded,
                &world,
                q,
            )
        })?,
        Command::Run(cmd) => {
            let (name, stage) = cmd.stage();
            let what = format!("run {name}");
            reported(stage.json, &what, Some(&stage.archive), q, |q| match &cmd {
                RunCmd::Decode(a) => run_decode(a, q),
                RunCmd::Triangulate(a) => run_triangulate(a, q),
                RunCmd::Calibrate(a) => run_calibrate(a, q),
                RunCmd::Fuse(a) => run_fuse(a, q),
                RunCmd::Skin(a) => run_skin(a, q),
                RunCmd::Fit(a) => run_fit(a, q),
                RunCmd::Deform(a) => run_deform(a, q),
            })?
        }
        Command::Picture {
            archive,
            pose,
            out,
            style,
        } => picture(&archive, &pose, &out, &style, q)?,
        Command::Export {
            archive,
            artifact,
            out,
            ascii,
            skip,
            json,
        } => reported(json, "export", None, q, |q| {
            let a = Archive::open(&archive)?;
            if artifact == "all" {
                let bar = crate::progress::bar(1, "export", q);
                let tick = |i: usize, n: usize, what: &str| {
                    bar.set_length(n as u64);
                    bar.set_position(i as u64);
                    bar.set_message(what.to_string());
                };
                let cells = export::export_all(&a, &out, &skip, &ExportOptions { ascii }, &tick);
                bar.finish_and_clear();
                let cells = cells?;
                let files: usize = cells.iter().map(|c| c.files.len()).sum();
                say(
                    q,
                    format!(
                        "wrote {} artifact × format cells ({files} files) and manifest.json to {}",
                        cells.len(),
                        out.display()
                    ),
                );
                return Ok(());
            }
            if !skip.is_empty() {
                return Err(Error::Param(
                    "--skip goes with `export ARCHIVE all DIR`".into(),
                ));
            }
            let bar = crate::progress::spinner("export", q);
            bar.set_message(artifact.clone());
            let files = export::export(&a, &artifact, &out, &ExportOptions { ascii });
            bar.finish_and_clear();
            for f in files? {
                say(q, format!("wrote {}", f.display()));
            }
            Ok(())
        })?,
        Command::Pack { archive, out } => {
            archive::pack(&archive, &out)?;
            say(
                q,
                format!("packed {} into {}", archive.display(), out.display()),
            );
        }
        Command::Unpack { packed, archive } => {
            archive::unpack(&packed, &archive)?;
            say(
                q,
                format!(
                    "unpacked {} into {} and {}/",
                    packed.display(),
                    archive.display(),
                    archive::sidecar::folder(&archive).display()
                ),
            );
        }
        Command::Move { archive, out } => {
            archive::rename(&archive, &out)?;
            say(
                q,
                format!("moved {} to {}", archive.display(), out.display()),
            );
        }
        Command::Copy { archive, out } => {
            archive::copy(&archive, &out)?;
            say(
                q,
                format!("copied {} to {}", archive.display(), out.display()),
            );
        }
        Command::Inspect { archive, json } => {
            let a = Archive::open(&archive)?;
            let mut t = a.tree()?;
            let stale: std::collections::BTreeMap<(String, String), String> = a
                .stale_records()
                .into_iter()
                .map(|(r, why)| ((r.stage, r.output), why))
                .collect();
            if json {
                t["stale"] = stale
                    .iter()
                    .map(|((stage, output), why)| {
                        serde_json::json!({"stage": stage, "output": output, "why": why})
                    })
                    .collect();
                println!("{}", serde_json::to_string_pretty(&t).expect("json"));
            } else {
                print!("{}", render_tree("/", &t, 0));
                print!("{}", render_provenance(&t, &stale));
            }
        }
        Command::Rerun {
            stage,
            archive,
            output,
            force,
            json,
        } => reported(json, &format!("rerun {stage}"), Some(&archive), q, |q| {
            rerun(&stage, &archive, output.as_deref(), force, q).map(|_| ())
        })?,
        Command::Verify {
            archive,
            stage,
            recompute,
            json,
        } => {
            let bar = crate::progress::spinner("verify", q || json);
            let a = Archive::open_to_verify(&archive)?;
            let mut v = a.verify(stage.as_deref())?;
            drop(a);
            bar.finish_and_clear();
            if recompute {
                v.recomputed = Some(recompute_stages(
                    &archive,
                    stage.as_deref(),
                    &mut v,
                    q || json,
                )?);
            }
            if json {
                println!(
                    "{}",
                    serde_json::json!({"file": archive, "verified": v.problems.is_empty(), "records": v.records, "datasets": v.datasets, "recomputed": v.recomputed, "sources": v.sources, "problems": v.problems})
                );
            } else if v.problems.is_empty() {
                say(
                    q,
                    format!(
                        "{}: verified: {} datasets of {} records match their checksums{}{}",
                        archive.display(),
                        v.datasets,
                        v.records,
                        if stage.is_none() {
                            "; every dataset is recorded"
                        } else {
                            ""
                        },
                        match v.recomputed {
                            Some(n) => format!(
                                "; re-running {n} records gave the same bytes{}",
                                if v.sources > 0 {
                                    format!(
                                        " ({} records of imports and simulate are sources, not re-run)",
                                        v.sources
                                    )
                                } else {
                                    String::new()
                                }
                            ),
                            None => String::new(),
                        }
                    ),
                );
            } else {
                for p in &v.problems {
                    let by = if p.stage.is_empty() {
                        String::new()
                    } else {
                        format!(" ({} → {})", p.stage, p.record)
                    };
                    eprintln!(
                        "{}: {} {}{by}: {}",
                        archive.display(),
                        p.kind,
                        p.object,
                        p.detail
                    );
                }
                eprintln!("{}: {} problem(s)", archive.display(), v.problems.len());
            }
            if !v.problems.is_empty() {
                return Ok(ExitCode::from(2));
            }
        }
        Command::Validate { archive, json } => {
            let a = Archive::open(&archive)?;
            let problems = archive::validate(&a);
            if json {
                println!(
                    "{}",
                    serde_json::json!({"file": archive, "valid": problems.is_empty(), "problems": problems})
                );
            } else if problems.is_empty() {
                say(
                    q,
                    format!(
                        "{}: valid ({} schema {})",
                        archive.display(),
                        Schema::get().name,
                        Schema::get().version
                    ),
                );
            } else {
                for p in &problems {
                    eprintln!("{}: {p}", archive.display());
                }
                eprintln!("{}: {} problem(s)", archive.display(), problems.len());
            }
            if !problems.is_empty() {
                return Ok(ExitCode::from(2));
            }
        }
        Command::Schema { markdown } => {
            if markdown {
                print!("{}", Schema::get().markdown());
            } else {
                print!("{}", crate::schema::SCHEMA_JSON);
            }
        }
        Command::Preview {
            archive,
            out_dir,
            json,
        } => preview(&archive, &out_dir, json, q)?,
        Command::Demo { out, data } => demo(&out, data, q)?,
        Command::Template { out, data } => make_template(&out, data, q)?,
        Command::Simulate(a) => {
            reported(a.json, "simulate", Some(&a.archive), q, |q| simulate(&a, q))?
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The stages `run` offers, in the order the pipeline runs them (the order
/// `verify --recompute` re-runs them in).
pub const PIPELINE: [&str; 7] = [
    "calibrate",
    "decode",
    "triangulate",
    "fuse",
    "skin",
    "fit",
    "deform",
];

/// `rangebody rerun`: a stage again from its recorded command lines (each distinct one
/// once, in record order); returns how many ran.
pub fn rerun(
    stage: &str,
    archive: &Path,
    output: Option<&str>,
    force: bool,
    q: bool,
) -> Result<usize> {
    let a = Archive::open(archive)?;
    let records: Vec<archive::Record> = a
        .records()
        .into_iter()
        .filter(|r| {
            r.stage == stage
                && output.is_none_or(|o| r.output.trim_matches('/') == o.trim_matches('/'))
        })
        .collect();
    if records.is_empty() {
        return Err(Error::MissingInput {
            file: archive.to_path_buf(),
            msg: match output {
                Some(o) => format!("no record of stage '{stage}' for {o} to rerun"),
                None => format!(
                    "no records of stage '{stage}' to rerun (stages recorded: {})",
                    a.children("provenance").join(", ")
                ),
            },
        });
    }
    let mut commands: Vec<Vec<String>> = Vec::new();
    for r in &records {
        match &r.command {
            Some(c) if c.len() >= 2 && c[0] == "run" && c[1] == stage => {
                if !commands.contains(c) {
                    commands.push(c.clone());
                }
            }
            Some(c) => {
                return Err(Error::Archive {
                    file: archive.to_path_buf(),
                    object: format!("/provenance/{stage}"),
                    msg: format!(
                        "the record of {} holds the command `{}`, not `run {stage} …`",
                        r.output,
                        c.join(" ")
                    ),
                })
            }
            None => {
                return Err(Error::MissingInput {
                    file: archive.to_path_buf(),
                    msg: format!(
                        "{} has no recorded command: {}",
                        r.output,
                        if PIPELINE.contains(&stage) {
                            "it was written before commands were recorded; run the stage by hand"
                        } else {
                            "imports and simulate bring data from outside and are not re-run; run their command again"
                        }
                    ),
                })
            }
        }
    }
    drop(a);
    for c in &commands {
        let mut argv: Vec<std::ffi::OsString> = vec!["rangebody".into()];
        if q {
            argv.push("--quiet".into());
        }
        argv.extend(c.iter().map(std::ffi::OsString::from));
        argv.push(archive.as_os_str().to_owned());
        if force {
            argv.push("--force".into());
        }
        say(
            q,
            format!("rerun: rangebody {} {}", c.join(" "), archive.display()),
        );
        let cli = <Cli as clap::Parser>::try_parse_from(&argv).map_err(|e| Error::Archive {
            file: archive.to_path_buf(),
            object: format!("/provenance/{stage}"),
            msg: format!(
                "the recorded command `{}` does not parse: {}",
                c.join(" "),
                e.to_string().lines().next().unwrap_or("")
            ),
        })?;
        run(cli)?;
    }
    Ok(commands.len())
}

/// Removes an archive and its sidecars when dropped (the copy `verify --recompute` works on).
struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        archive::remove(&self.0);
    }
}

/// `verify --recompute`: re-runs the recorded stages (or `stage`) on a copy of the archive
/// in pipeline order and adds a `not reproduced` problem for every recorded output whose
/// recomputed bytes differ; returns how many records were re-run.
fn recompute_stages(
    archive: &Path,
    stage: Option<&str>,
    v: &mut archive::Verification,
    q: bool,
) -> Result<usize> {
    if let Some(s) = stage {
        if !PIPELINE.contains(&s) {
            return Err(Error::Param(format!(
                "--recompute --stage {s}: only the stages `run` offers are re-run ({}); imports and simulate are sources",
                PIPELINE.join(", ")
            )));
        }
    }
    let records = Archive::open(archive)?.records();
    let chosen = |r: &archive::Record| stage.is_none_or(|s| s == r.stage);
    v.sources = records
        .iter()
        .filter(|r| chosen(r) && !PIPELINE.contains(&r.stage.as_str()))
        .count();
    let name = archive
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let copy = RemoveOnDrop(
        archive.with_file_name(format!(".{name}.recompute-{}.h5", std::process::id())),
    );
    archive::remove(&copy.0);
    archive::copy(archive, &copy.0)?;
    let mut failed = Vec::new();
    for st in PIPELINE {
        if !records.iter().any(|r| r.stage == st && chosen(r)) {
            continue;
        }
        say(q, format!("recomputing {st} on a copy"));
        if let Err(e) = rerun(st, &copy.0, None, true, true) {
            failed.push(st);
            v.problems.push(archive::VerifyProblem {
                kind: "not reproduced".into(),
                object: format!("/provenance/{st}"),
                stage: st.into(),
                record: String::new(),
                detail: format!("re-running it failed: {e}"),
            });
        }
    }
    let c = Archive::open(&copy.0)?;
    let mut n = 0;
    for r in records
        .iter()
        .filter(|r| chosen(r) && PIPELINE.contains(&r.stage.as_str()))
    {
        if failed.contains(&r.stage.as_str()) {
            continue;
        }
        n += 1;
        for (path, want) in &r.outputs {
            let got = archive::dataset_checksum(&c, path.trim_start_matches('/')).ok();
            if got.as_deref() != Some(want.as_str()) {
                v.problems.push(archive::VerifyProblem {
                    kind: "not reproduced".into(),
                    object: path.clone(),
                    stage: r.stage.clone(),
                    record: r.output.clone(),
                    detail: match got {
                        None => "re-running the stage did not write it".into(),
                        Some(g) => format!(
                            "re-running `{}` gives other bytes ({}… instead of {}…)",
                            r.command.as_deref().unwrap_or_default().join(" "),
                            g.get(..19).unwrap_or("?"),
                            want.get(..19).unwrap_or("?")
                        ),
                    },
                });
            }
        }
    }
    Ok(n)
}

fn file_sha256(path: &Path) -> Result<String> {
    use sha2::Digest;
    let bytes = std::fs::read(path).map_err(Error::io(path))?;
    Ok(sha2::Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

/// `--camera WxH`: between 64x48 and 8192x8192 pixels.
fn parse_camera(s: &str) -> std::result::Result<(u32, u32), String> {
    let (w, h) = parse_size(s).map_err(|e| e.to_string())?;
    if !(64..=8192).contains(&w) || !(48..=8192).contains(&h) {
        return Err(format!(
            "{w}x{h}: expected a camera between 64x48 and 8192x8192 pixels"
        ));
    }
    Ok((w, h))
}

fn parse_size(s: &str) -> Result<(u32, u32)> {
    s.split_once('x')
        .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
        .filter(|&(w, h)| w > 0 && h > 0)
        .ok_or_else(|| Error::Param(format!("size '{s}': expected WIDTHxHEIGHT, e.g. 1024x768")))
}

pub fn import_captures(
    archive: &Path,
    dir: &Path,
    station: &str,
    position: &str,
    layout: Option<&str>,
    q: bool,
) -> Result<()> {
    let a = Archive::open(archive)?;
    let layout = match layout {
        Some(l) if l.ends_with(".json") || Path::new(l).is_file() => {
            import::read_layout_file(Path::new(l))?
        }
        Some(l) => FrameLayout::from_name(l)?,
        None => match a.read_station(station) {
            Ok(s) => FrameLayout::opencv_graycode(s.projector.lens.width, s.projector.lens.height),
            Err(_) => FrameLayout::opencv_graycode(1024, 768),
        },
    };
    drop(a);
    let pb = crate::progress::bar(1, "import", q);
    let (cap, files) = import::read_capture_dir(dir, layout)?;
    let [n, rows, cols] = cap.frames.shape();
    Archive::modify(archive, |a| {
        a.write_capture(station, position, &cap, &dir.display().to_string())?;
        let g = format!("captures/{station}/{position}");
        let names: Vec<serde_json::Value> = files
            .iter()
            .map(|f| {
                let name = f
                    .file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned();
                Ok(serde_json::json!({"name": name, "sha256": file_sha256(f)?}))
            })
            .collect::<Result<_>>()?;
        a.record_provenance(
            "import_captures",
            &g,
            serde_json::json!({"source": dir.display().to_string(), "layout": cap.layout.name, "files": names}),
            &[],
            &[],
        )
    })?;
    pb.finish_and_clear();
    say(
        q,
        format!(
            "imported {n} frames of {cols}×{rows} ({}-bit) into /captures/{station}/{position}",
            cap.frames.bit_depth()
        ),
    );
    Ok(())
}

pub fn import_calibration(
    archive: &Path,
    file: &Path,
    station: &str,
    size: &str,
    coded: &str,
    world: &str,
    q: bool,
) -> Result<()> {
    drop(Archive::open(archive)?);
    let mut c = CodedAxes {
        column: false,
        row: false,
    };
    for part in coded.split(',') {
        match part.trim() {
            "column" => c.column = true,
            "row" => c.row = true,
            other => {
                return Err(Error::Param(format!(
                    "--coded: unknown axis '{other}' (column, row)"
                )))
            }
        }
    }
    let pose = match world {
        "upright" => Pose::upright_camera(),
        "identity" => Pose::identity(),
        other => {
            return Err(Error::Param(format!(
                "--world: '{other}' (upright or identity)"
            )))
        }
    };
    let opt = CalibrationOptions {
        station: station.to_string(),
        projector_size: parse_size(size)?,
        coded: c,
        station_to_world: pose,
    };
    let s = import::read_procam_calibration(file, &opt)?;
    Archive::modify(archive, |a| {
        a.write_station(&s, Some(&file.display().to_string()))?;
        a.record_provenance(
            "import_calibration",
            &format!("rig/stations/{station}"),
            serde_json::json!({"source": file.display().to_string(), "sha256": file_sha256(file)?, "projector_size": size, "coded": coded, "world": world}),
            &[],
            &[],
        )
    })?;
    say(
        q,
        format!(
            "imported calibration {} as /rig/stations/{station}",
            file.display()
        ),
    );
    Ok(())
}

fn select(a: &Archive, top: &str, args: &StageArgs) -> Vec<(String, String)> {
    a.pairs(top)
        .into_iter()
        .filter(|(s, p)| {
            args.station.as_ref().is_none_or(|x| x == s)
                && (args.position.is_empty() || args.position.contains(p))
        })
        .collect()
}

fn split_param(kv: &str) -> Result<(&str, &str)> {
    kv.split_once('=')
        .ok_or_else(|| Error::Param(format!("--param '{kv}': expected KEY=VALUE")))
}

/// `rangebody import range`: a foreign range image into /range/S/P (no station: it
/// fuses as points, without carving).
#[allow(clippy::too_many_arguments)]
/// Stores range data from another tool as /range/STATION/POSITION, naming its file, with
/// the import's record.
fn write_foreign_range(
    archive: &Path,
    station: &str,
    position: &str,
    range: &crate::range::RangeImage,
    file: &Path,
    stage: &str,
    record: serde_json::Value,
) -> Result<()> {
    Archive::modify(archive, |a| {
        a.write_range(
            station,
            position,
            range,
            &crate::range::TriangulateParams::default(),
        )?;
        let gp = format!("range/{station}/{position}");
        a.set_str(&gp, "input", &file.display().to_string())?;
        a.record_provenance(stage, &gp, record, &[], &[])
    })
}

/// `--scale`: millimetres per file unit, positive.
fn check_scale(scale: f64) -> Result<()> {
    if scale > 0.0 && scale.is_finite() {
        Ok(())
    } else {
        Err(Error::Param(format!("--scale {scale}: must be positive")))
    }
}

/// `--pose tx,ty,tz,qx,qy,qz,qw` (identity without one).
fn parse_pose(pose: Option<&str>) -> Result<crate::rig::Pose> {
    let Some(p) = pose else {
        return Ok(crate::rig::Pose::identity());
    };
    let v: Vec<f64> = p.split(',').filter_map(|x| x.trim().parse().ok()).collect();
    if v.len() != 7 || v.iter().any(|c| !c.is_finite()) {
        return Err(Error::Param(format!(
            "--pose {p}: expected tx,ty,tz,qx,qy,qz,qw"
        )));
    }
    Ok(import::stanford_pose(&v))
}

/// `rangebody import mesh`: a foreign mesh or point cloud as /truth/NAME, /range/S/P or
/// /skin/net.
#[allow(clippy::too_many_arguments)]
pub fn import_mesh(
    archive: &Path,
    file: &Path,
    as_: &str,
    model: &str,
    name: Option<&str>,
    scale: f64,
    pose: Option<&str>,
    station: &str,
    position: Option<&str>,
    q: bool,
) -> Result<()> {
    check_scale(scale)?;
    let pose = parse_pose(pose)?;
    let stem = file
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    if !["truth", "range", "skin"].contains(&as_) {
        return Err(Error::Param(format!(
            "--as {as_}: expected truth, range or skin"
        )));
    }
    let model: crate::skin::Model = model.parse().map_err(Error::Param)?;
    let bar = crate::progress::spinner("import", q);
    bar.set_message(file.display().to_string());
    let mut m = import::read_points_or_mesh(file, as_ != "range")?;
    let identity = pose == crate::rig::Pose::identity() && scale == 1.0;
    if !identity {
        for v in &mut m.points.positions {
            let w = pose.apply(&nalgebra::Vector3::new(
                v[0] as f64,
                v[1] as f64,
                v[2] as f64,
            )) * scale;
            *v = [w.x as f32, w.y as f32, w.z as f32];
        }
        if let Some(ns) = &mut m.points.normals {
            for n in ns {
                let w = pose.r * nalgebra::Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
                *n = [w.x as f32, w.y as f32, w.z as f32];
            }
        }
    }
    let sha = file_sha256(file)?;
    let record = serde_json::json!({"source": file.display().to_string(), "sha256": sha, "scale": scale, "pose": {"r": pose.r.as_slice(), "t": pose.t.as_slice()}});
    match as_ {
        "truth" => {
            let name = name.unwrap_or(&stem);
            if name.is_empty()
                || name.contains('/')
                || ["rig", "joints", "landmarks"].contains(&name)
            {
                return Err(Error::Param(format!(
                    "--name '{name}': a truth mesh needs a plain name other than rig, joints, landmarks"
                )));
            }
            Archive::modify(archive, |a| {
                a.write_truth_mesh(name, &m, &file.display().to_string(), "imported")?;
                a.record_provenance("import_mesh", &format!("truth/{name}"), record, &[], &[])
            })?;
            bar.finish_and_clear();
            say(
                q,
                format!(
                    "imported {} ({} vertices, {} triangles) as /truth/{name}",
                    file.display(),
                    m.points.positions.len(),
                    m.triangles.len()
                ),
            );
        }
        "range" => {
            let n = m.points.positions.len();
            let mut points = ndarray::Array3::<f32>::from_elem((1, n, 3), f32::NAN);
            let mut valid = ndarray::Array2::<u8>::zeros((1, n));
            for (i, v) in m.points.positions.iter().enumerate() {
                if v.iter().all(|c| c.is_finite()) {
                    for k in 0..3 {
                        points[(0, i, k)] = v[k];
                    }
                    valid[(0, i)] = 1;
                }
            }
            let normals = m
                .points
                .normals
                .as_ref()
                .map(|ns| ndarray::Array3::from_shape_fn((1, n, 3), |(_, i, k)| ns[i][k]));
            let range = crate::range::RangeImage {
                points,
                valid,
                normals,
                axes_used: vec![],
            };
            let position = position.map(str::to_string).unwrap_or(stem);
            write_foreign_range(
                archive,
                station,
                &position,
                &range,
                file,
                "import_mesh",
                record,
            )?;
            bar.finish_and_clear();
            say(
                q,
                format!(
                    "imported {} ({n} points) to /range/{station}/{position} (a 1 × {n} grid)",
                    file.display()
                ),
            );
        }
        _ => {
            let vertices: Vec<[f64; 3]> = m
                .points
                .positions
                .iter()
                .map(|v| v.map(f64::from))
                .collect();
            let (net, dropped) =
                crate::skin::net_from_mesh(&vertices, m.points.normals.as_deref(), &m.triangles)
                    .map_err(|e| Error::bad_input(file, format!("not usable as a skin: {e}")))?;
            let params = crate::skin::SkinParams {
                spacing: net.spacing,
                model,
                ..Default::default()
            };
            Archive::modify(archive, |a| {
                a.write_skin(&net, &params, &file.display().to_string())?;
                a.record_provenance("import_mesh", "skin/net", record, &[], &[])
            })?;
            let (two, other) = crate::geometry::edge_sharing(&net.faces);
            bar.finish_and_clear();
            say(
                q,
                format!(
                    "imported {} as /skin/net ({:?}): {} nodes{}, {} springs, {} faces ({:.2}% of edges shared by two faces), median edge {:.3} mm",
                    file.display(),
                    model,
                    net.nodes.len(),
                    match dropped {
                        [0, 0] => String::new(),
                        [v, t] => format!(" ({v} vertices on no triangle and {t} triangles repeating a vertex dropped)"),
                    },
                    net.springs.len(),
                    net.faces.len(),
                    100.0 * two as f64 / (two + other).max(1) as f64,
                    net.spacing
                ),
            );
        }
    }
    Ok(())
}

pub fn import_range(
    archive: &Path,
    file: &Path,
    conf: Option<&Path>,
    pose: Option<&str>,
    scale: f64,
    station: &str,
    position: Option<&str>,
    q: bool,
) -> Result<()> {
    check_scale(scale)?;
    let name = file
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let pose = match (conf, pose) {
        (Some(c), None) => import::stanford_conf_pose(c, &name)?,
        (None, p) => parse_pose(p)?,
        (Some(_), Some(_)) => return Err(Error::Param("give --conf or --pose, not both".into())),
    };
    let bar = crate::progress::spinner("import", q);
    bar.set_message(file.display().to_string());
    let g = import::read_range_grid_ply(file)?;
    let mut points = ndarray::Array3::from_elem((g.rows, g.cols, 3), f32::NAN);
    let mut valid = ndarray::Array2::<u8>::zeros((g.rows, g.cols));
    for (i, c) in g.cells.iter().enumerate() {
        if let Some(p) = c {
            let w = pose.apply(&nalgebra::Vector3::new(p[0], p[1], p[2])) * scale;
            let (r, col) = (i / g.cols, i % g.cols);
            for k in 0..3 {
                points[(r, col, k)] = w[k] as f32;
            }
            valid[(r, col)] = 1;
        }
    }
    let n = valid.iter().filter(|&&v| v != 0).count();
    let range = crate::range::RangeImage {
        points,
        valid,
        normals: None,
        axes_used: vec![],
    };
    let position = position.map(str::to_string).unwrap_or_else(|| {
        file.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    });
    let sha = file_sha256(file)?;
    write_foreign_range(
        archive,
        station,
        &position,
        &range,
        file,
        "import_range",
        serde_json::json!({"source": file.display().to_string(), "sha256": sha, "scale": scale, "pose": {"r": pose.r.as_slice(), "t": pose.t.as_slice()}}),
    )?;
    bar.finish_and_clear();
    say(
        q,
        format!(
            "imported {} ({} × {} grid, {n} points) to /range/{station}/{position}",
            file.display(),
            g.rows,
            g.cols
        ),
    );
    Ok(())
}

/// `rangebody run fuse`: every selected range image of the subject (not of calibration
/// captures, unless those are all there is) into `/fusion`.
pub fn run_fuse(args: &FuseArgs, q: bool) -> Result<()> {
    let a = Archive::open(&args.stage.archive)?;
    let all = select(&a, "range", &args.stage);
    let subject: Vec<_> = all
        .iter()
        .filter(|(s, p)| !a.is_calibration_capture(s, p))
        .cloned()
        .collect();
    let pairs = if subject.is_empty() { all } else { subject };
    if pairs.is_empty() {
        return Err(Error::MissingInput {
            file: args.stage.archive.clone(),
            msg: "no range images under /range to fuse (run `rangebody run triangulate` first)"
                .into(),
        });
    }
    let mut params = crate::fuse::FuseParams {
        voxel: args.voxel,
        ..Default::default()
    };
    let mut floor = "auto".to_string();
    let mut empty_level = 3.0f64;
    for kv in &args.stage.params {
        let (k, v) = split_param(kv)?;
        let num = || -> Result<f64> {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x >= 0.0)
                .ok_or_else(|| {
                    Error::Param(format!("fuse parameter {k}={v}: expected a number ≥ 0"))
                })
        };
        match k {
            "band" => params.band = num()?,
            "smooth_iterations" => params.smooth_iterations = num()? as u32,
            "smooth_weight" => params.smooth_weight = num()?,
            "empty_level" => empty_level = num()?,
            "min_occluded" => params.min_occluded = num()? as u32,
            "floor" => floor = v.to_string(),
            _ => {
                return Err(Error::Param(format!(
                    "fuse has no parameter {k} (known: band, floor, smooth_iterations, smooth_weight, empty_level, min_occluded)"
                )))
            }
        }
    }
    if !(params.voxel > 0.0 && params.voxel.is_finite()) {
        return Err(Error::Param(format!(
            "--voxel {}: must be a positive size in mm",
            params.voxel
        )));
    }
    // what fuse_views reads: the range images, their stations, the captures' white and
    // black frames (for the empty pixels)
    let mut ds: Vec<String> = Vec::new();
    for (s, p) in &pairs {
        ds.extend(a.datasets_of(&format!("range/{s}/{p}")));
        if a.stations().contains(s) {
            ds.extend(a.datasets_of(&format!("rig/stations/{s}")));
        }
        if empty_level > 0.0 {
            ds.extend(a.datasets_of(&format!("captures/{s}/{p}")));
        }
    }
    ds.sort();
    ds.dedup();
    a.check_fresh("fuse", &ds, args.stage.force)?;
    let pb = crate::progress::bar(pairs.len() as u64 + 1, "fuse", q);
    let (views, inputs, mut zs) = fuse_views(&a, &pairs, empty_level, &pb)?;
    params.floor = match floor.as_str() {
        "none" => None,
        "auto" => detect_floor(&mut zs),
        z => Some(
            z.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    Error::Param(format!("floor={z}: expected auto, none or a height in mm"))
                })?,
        ),
    };
    drop(zs);
    let fused = crate::fuse::fuse(&views, &params).map_err(Error::Param)?;
    pb.finish_and_clear();
    drop(a);
    drop(views);
    Archive::modify(&args.stage.archive, |a| {
        a.write_fusion(&fused, &params, &inputs)?;
        a.record_provenance(
            "fuse",
            "fusion",
            serde_json::to_value(params).expect("json"),
            &ds,
            &args
                .stage
                .command("fuse", &opts(&[("voxel", Some(args.voxel.to_string()))])),
        )
    })?;
    let (sparse, dense) = fused.label_bytes();
    say(
        q,
        format!(
            "fused {} range images at {} mm: {} surface points, {} split and {} coarse blocks ({:.1}% of a dense grid's bytes){}",
            inputs.len(),
            params.voxel,
            fused.surface.len(),
            fused.leaves.len(),
            fused.coarse.len(),
            100.0 * sparse as f64 / dense as f64,
            params.floor.map_or(String::new(), |f| format!(", floor at z = {f:.1} mm removed"))
        ),
    );
    Ok(())
}

/// The range images `pairs` of an archive as fusion views: their points, their stations
/// posed at the captures' stage positions (none for foreign range data), the pixels whose
/// white and black frames both lie below `empty_level` (DN; 0: none), and the heights of
/// all points (for the floor). Returns the views, their archive paths and the heights.
pub fn fuse_views(
    a: &Archive,
    pairs: &[(String, String)],
    empty_level: f64,
    pb: &indicatif::ProgressBar,
) -> Result<(Vec<crate::fuse::View>, Vec<String>, Vec<f32>)> {
    let mut views = Vec::new();
    let mut inputs = Vec::new();
    let mut zs: Vec<f32> = Vec::new();
    let mut stations_seen: Vec<String> = Vec::new();
    for (s, p) in pairs {
        let r = a.read_range(s, p)?;
        // foreign range data has no station: its points fuse without carving
        let st = if a.stations().contains(s) {
            Some(a.read_station(s)?.at_position(&a.stage_position_of(s, p)))
        } else {
            None
        };
        let empty = if empty_level > 0.0 && a.exists(&format!("captures/{s}/{p}")) {
            let cap = a.read_capture(s, p)?;
            let (wi, bi) = (cap.layout.white, cap.layout.black);
            match (wi, bi, &cap.frames) {
                (Some(wi), Some(bi), crate::capture::Frames::U8(f)) => {
                    let (wf, bf) = (
                        f.index_axis(ndarray::Axis(0), wi),
                        f.index_axis(ndarray::Axis(0), bi),
                    );
                    Some(ndarray::Zip::from(&wf).and(&bf).map_collect(|&x, &y| {
                        ((x as f64) < empty_level && (y as f64) < empty_level) as u8
                    }))
                }
                (Some(wi), Some(bi), crate::capture::Frames::U16(f)) => {
                    let (wf, bf) = (
                        f.index_axis(ndarray::Axis(0), wi),
                        f.index_axis(ndarray::Axis(0), bi),
                    );
                    let l = empty_level * 257.0;
                    Some(
                        ndarray::Zip::from(&wf)
                            .and(&bf)
                            .map_collect(|&x, &y| ((x as f64) < l && (y as f64) < l) as u8),
                    )
                }
                _ => None,
            }
        } else {
            None
        };
        zs.extend(r.points.outer_iter().flat_map(|row| {
            row.outer_iter()
                .filter_map(|v| v[2].is_finite().then_some(v[2]))
                .collect::<Vec<_>>()
        }));
        let group = stations_seen
            .iter()
            .position(|x| x == s)
            .unwrap_or_else(|| {
                stations_seen.push(s.clone());
                stations_seen.len() - 1
            });
        views.push(crate::fuse::View {
            name: format!("/range/{s}/{p}"),
            group,
            camera: st.as_ref().map(|st| {
                let w = st.station_to_world;
                let rt = w.r.transpose();
                (
                    st.camera.clone(),
                    crate::rig::Pose {
                        r: rt,
                        t: -(rt * w.t),
                    },
                )
            }),
            points: r.points,
            empty,
        });
        inputs.push(format!("/range/{s}/{p}"));
        pb.inc(1);
    }
    Ok((views, inputs, zs))
}

/// `rangebody run skin`: the fused surface sampled into the skin net.
pub fn run_skin(args: &SkinArgs, q: bool) -> Result<()> {
    let model: crate::skin::Model = args.model.parse().map_err(Error::Param)?;
    let mut params = crate::skin::SkinParams {
        spacing: args.spacing,
        model,
        ..Default::default()
    };
    for kv in &args.stage.params {
        let (k, v) = split_param(kv)?;
        let num = v
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite() && *x > 0.0)
            .ok_or_else(|| {
                Error::Param(format!("skin parameter {k}={v}: expected a number > 0"))
            })?;
        match k {
            "cloth_step" => params.cloth_step = num,
            "k" => params.k = num,
            _ => {
                return Err(Error::Param(format!(
                    "unknown skin parameter '{k}' (expected cloth_step, k)"
                )))
            }
        }
    }
    if !(params.spacing.is_finite() && params.spacing > 0.0) {
        return Err(Error::Param(format!(
            "--spacing {}: must be a positive size in mm",
            params.spacing
        )));
    }
    let a = Archive::open(&args.stage.archive)?;
    let inputs = a.datasets_of("fusion");
    a.check_fresh("skin", &inputs, args.stage.force)?;
    let fused = a.read_fusion()?;
    drop(a);
    let pb = crate::progress::bar(1, "skin", q);
    let net = crate::skin::net_from_fusion(&fused, params.spacing).map_err(Error::Param)?;
    pb.finish_and_clear();
    let (two, other) = crate::geometry::edge_sharing(&net.faces);
    let edges = two + other;
    Archive::modify(&args.stage.archive, |a| {
        a.write_skin(&net, &params, "/fusion")?;
        a.record_provenance(
            "skin",
            "skin/net",
            serde_json::to_value(params).expect("json"),
            &inputs,
            &args.stage.command(
                "skin",
                &opts(&[
                    ("spacing", Some(args.spacing.to_string())),
                    ("model", Some(args.model.clone())),
                ]),
            ),
        )
    })?;
    say(
        q,
        format!(
            "skin ({:?}) at {} mm: {} nodes, {} springs, {} faces ({:.2}% of edges shared by two faces)",
            params.model,
            params.spacing,
            net.nodes.len(),
            net.springs.len(),
            net.faces.len(),
            100.0 * two as f64 / edges.max(1) as f64
        ),
    );
    Ok(())
}

pub fn run_fit(args: &FitArgs, q: bool) -> Result<()> {
    let mut params = crate::anatomy::FitParams::default();
    for kv in &args.stage.params {
        let (k, v) = split_param(kv)?;
        let num = v
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| Error::Param(format!("fit parameter {k}={v}: expected a number")))?;
        match k {
            "min_fat" if num >= 0.0 => params.min_fat = num,
            "iterations" if num >= 1.0 => params.iterations = num as usize,
            "calf_gain_ml" => params.calf_gain[0] = num,
            "calf_gain_ap" => params.calf_gain[1] = num,
            _ => {
                return Err(Error::Param(format!(
                    "fit parameter '{k}={v}' (expected min_fat ≥ 0, iterations ≥ 1, calf_gain_ml, calf_gain_ap)"
                )))
            }
        }
    }
    let template = crate::anatomy::Template::load(&args.template).map_err(Error::Param)?;
    let a = Archive::open(&args.stage.archive)?;
    let (net, _) = a.read_skin()?;
    // the envelope the bones must stay inside: the fused surface, or, for a skin imported
    // without a fusion (`import mesh --as skin`), the skin's own faces
    let fused = if a.exists("fusion") {
        Some(a.read_fusion()?)
    } else {
        None
    };
    let mut inputs = a.datasets_under("skin/net");
    inputs.extend(a.datasets_of("fusion"));
    a.check_fresh("fit", &inputs, args.stage.force)?;
    drop(a);
    let pb = crate::progress::bar(1, "fit", q);
    let (envelope, source) = match fused {
        Some(fused) => {
            let (ev, et) = crate::fuse::surface_mesh(&fused);
            drop(fused);
            (
                crate::anatomy::SkinQuery::from_f32(&ev, &et),
                "/skin/net, /fusion",
            )
        }
        None => (
            crate::anatomy::SkinQuery::new(&net.nodes, &net.faces),
            "/skin/net",
        ),
    };
    let envelope = envelope.map_err(Error::Param)?;
    let an =
        crate::anatomy::fit(&net.nodes, &envelope, &template, &params).map_err(Error::Param)?;
    pb.finish_and_clear();
    Archive::modify(&args.stage.archive, |a| {
        a.write_anatomy(&an, source)?;
        a.record_provenance(
            "fit",
            "anatomy",
            serde_json::json!({ "template": args.template, "parameters": params }),
            &inputs,
            &args
                .stage
                .command("fit", &opts(&[("template", Some(args.template.clone()))])),
        )
    })?;
    let mut rest = an.fat.rest.clone();
    rest.sort_by(f64::total_cmp);
    say(
        q,
        format!(
            "fit template {}: {} bones, {} joints, calf {}, {} fat springs (median {:.1} mm); missing: {}",
            an.template,
            an.bones.len(),
            an.joints.len(),
            if an.muscle.is_some() { "yes" } else { "no" },
            an.fat.rest.len(),
            rest.get(rest.len() / 2).copied().unwrap_or(0.0),
            if an.missing.is_empty() { "nothing".to_string() } else { an.missing.join("; ") }
        ),
    );
    Ok(())
}

/// `rangebody run deform`: a pose in steps from the rest shape or a stored pose.
pub fn run_deform(args: &DeformArgs, q: bool) -> Result<()> {
    use rayon::prelude::*;
    let mut params = crate::deform::DeformParams {
        steps: args.steps,
        ..Default::default()
    };
    for kv in &args.stage.params {
        let (k, v) = split_param(kv)?;
        if k == "method" {
            params.method = match v {
                "lbfgs" => crate::solver::Method::Lbfgs,
                "relax" => crate::solver::Method::Relax,
                _ => {
                    return Err(Error::Param(format!(
                        "deform parameter method={v}: expected lbfgs or relax"
                    )))
                }
            };
            continue;
        }
        let num = v
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| Error::Param(format!("deform parameter {k}={v}: expected a number")))?;
        match k {
            "fat_stiffness" if num > 0.0 => params.fat_stiffness = num,
            "fat_shear" if num >= 0.0 => params.fat_shear = num,
            "blend" if num >= 0.0 => params.blend = num,
            "regularisation" if num >= 0.0 => params.regularisation = num,
            "tol" if num > 0.0 => params.tol = num,
            "step_tol" if num > 0.0 => params.step_tol = num,
            _ => {
                return Err(Error::Param(format!(
                    "deform parameter '{k}={v}' (expected fat_stiffness > 0, fat_shear ≥ 0, blend ≥ 0 (mm), regularisation ≥ 0, tol > 0, step_tol > 0, method=lbfgs|relax)"
                )))
            }
        }
    }
    if args.steps == 0 {
        return Err(Error::Param("--steps must be at least 1".into()));
    }
    let a = Archive::open(&args.stage.archive)?;
    let (net, skin) = a.read_skin()?;
    let an = a.read_anatomy()?;
    let names: Vec<String> = an.joints.iter().map(|j| j.name.clone()).collect();
    let start = match &args.from {
        Some(f) => {
            let p = a.read_pose(f)?;
            let s = p.last().clone();
            if s.nodes.len() != net.nodes.len() || s.angles.len() != names.len() {
                return Err(Error::Archive {
                    file: args.stage.archive.clone(),
                    object: format!("/poses/{f}"),
                    msg: "made from another skin or anatomy (node or joint count differs)".into(),
                });
            }
            Some(s)
        }
        None => None,
    };
    let mut inputs = a.datasets_under("skin/net");
    inputs.extend(a.datasets_under("anatomy"));
    if let Some(f) = &args.from {
        inputs.extend(a.datasets_under(&format!("poses/{f}")));
    }
    a.check_fresh("deform", &inputs, args.stage.force)?;
    drop(a);
    let mut body = crate::deform::Body::new(&net, &skin, &an, &params).map_err(Error::Param)?;
    let start = start.unwrap_or_else(|| body.rest_step());
    let mut target = start.angles.clone();
    if args.joints.is_empty() {
        return Err(Error::Param(
            "give at least one --joint JOINT:DEGREES".into(),
        ));
    }
    for j in &args.joints {
        let (name, deg) = j.split_once(':').ok_or_else(|| {
            Error::Param(format!(
                "--joint {j}: expected JOINT:DEGREES, e.g. ankle:20"
            ))
        })?;
        let deg: f64 = deg
            .trim()
            .parse()
            .ok()
            .filter(|d: &f64| d.is_finite() && d.abs() <= 90.0)
            .ok_or_else(|| {
                Error::Param(format!("--joint {j}: degrees between −90 and 90 expected"))
            })?;
        let hit: Vec<usize> = names
            .iter()
            .enumerate()
            .filter(|(_, n)| n.as_str() == name || (name == "mtp" && n.starts_with("mtp")))
            .map(|(i, _)| i)
            .collect();
        if hit.is_empty() {
            return Err(Error::Param(format!(
                "--joint {j}: no joint '{name}' in the anatomy (have: {}, mtp)",
                names.join(", ")
            )));
        }
        for i in hit {
            target[i] = deg.to_radians();
        }
    }
    let pb = crate::progress::bar(args.steps as u64, "deform", q);
    let t0 = std::time::Instant::now();
    let pose = body
        .pose(
            &args.pose,
            args.from.as_deref().unwrap_or(""),
            &start,
            &target,
            |k| pb.set_position(k as u64),
        )
        .map_err(Error::Param)?;
    let solve_s = t0.elapsed().as_secs_f64();
    pb.finish_and_clear();
    let muscles: Vec<crate::geometry::Sweep> = if an.muscle.is_some() {
        pose.steps
            .par_iter()
            .map(|s| crate::deform::posed_calf(&an, s).map_err(Error::Param))
            .collect::<Result<Vec<_>>>()?
    } else {
        Vec::new()
    };
    let last = pose.last();
    let rest = body.rest_step();
    let v0 = crate::deform::volume(&rest.nodes, &net.faces);
    let v1 = crate::deform::volume(&last.nodes, &net.faces);
    let inverted = crate::deform::inverted_faces(
        &rest.nodes,
        &last.nodes,
        &net.faces,
        &body.node_rotations(last),
    );
    let its: usize = pose
        .steps
        .iter()
        .filter_map(|s| s.report.map(|r| r.iterations))
        .sum();
    let conv = pose
        .steps
        .iter()
        .all(|s| s.report.map(|r| r.converged).unwrap_or(true));
    Archive::modify(&args.stage.archive, |a| {
        a.write_pose(&pose, &names, &muscles, "/skin/net, /anatomy")?;
        a.record_provenance(
            "deform",
            &format!("poses/{}", args.pose),
            serde_json::json!({
                "pose": args.pose,
                "joints": args.joints,
                "from": args.from,
                "parameters": params,
            }),
            &inputs,
            &args.stage.command("deform", &{
                let mut o = opts(&[
                    ("pose", Some(args.pose.clone())),
                    ("steps", Some(args.steps.to_string())),
                    ("from", args.from.clone()),
                ]);
                for j in &args.joints {
                    o.extend(["--joint".to_string(), j.clone()]);
                }
                o
            }),
        )
    })?;
    say(
        q,
        format!(
            "deform {}: {} steps, {} solver iterations in {:.2} s{}; volume {:+.2} %, {} inverted faces, {} skin nodes held out of a bone",
            args.pose,
            args.steps,
            its,
            solve_s,
            if conv { "" } else { " (some steps NOT converged)" },
            100.0 * (v1 / v0 - 1.0),
            inverted,
            body.contacts
        ),
    );
    Ok(())
}

/// A floor under the subject: the 1 mm slice among the lowest tenth of the points' heights
/// that holds the most points, if it holds at least 5 % of all.
pub fn detect_floor(zs: &mut [f32]) -> Option<f64> {
    if zs.len() < 100 {
        return None;
    }
    zs.sort_by(f32::total_cmp);
    let (lo, hi) = (zs[0] as f64, zs[zs.len() - 1] as f64);
    let top = lo + 0.1 * (hi - lo);
    let mut best = (0usize, lo);
    let mut z = lo;
    while z <= top {
        let a = zs.partition_point(|&v| (v as f64) < z - 0.5);
        let b = zs.partition_point(|&v| (v as f64) < z + 0.5);
        if b - a > best.0 {
            best = (b - a, z);
        }
        z += 0.5;
    }
    (best.0 * 20 >= zs.len()).then_some(best.1)
}

/// `rangebody run calibrate`: every station with calibration captures, from their decodes.
pub fn run_calibrate(args: &CalibrateArgs, q: bool) -> Result<()> {
    use crate::calibrate::reference::ReferenceObject;
    use crate::calibrate::{self, CalibrateParams, CalibrationView, Reference};
    enum Ref {
        Board(Reference),
        Object(ReferenceObject),
    }
    let given_ref = match args.reference.as_deref() {
        Some(r) if r.starts_with("chessboard:") || !r.contains('.') => {
            Some(Ref::Board(Reference::parse(r)?))
        }
        Some(r) => Some(Ref::Object(ReferenceObject::read(Path::new(r))?)),
        None => None,
    };
    let mut params = CalibrateParams::default();
    for kv in &args.stage.params {
        let (k, v) = split_param(kv)?;
        params.set(k, v)?;
    }
    let a = Archive::open(&args.stage.archive)?;
    let pairs: Vec<(String, String)> = select(&a, "captures", &args.stage)
        .into_iter()
        .filter(|(s, p)| a.is_calibration_capture(s, p))
        .collect();
    if pairs.is_empty() {
        return Err(Error::MissingInput {
            file: args.stage.archive.clone(),
            msg: "no calibration captures under /captures (import the reference object's \
                  captures with `rangebody import captures --calibration`)"
                .into(),
        });
    }
    let mut stations: Vec<String> = pairs.iter().map(|p| p.0.clone()).collect();
    stations.dedup();
    let pb = crate::progress::bar(stations.len() as u64, "calibrate", q);
    let mut results = Vec::new();
    for s in &stations {
        let mut views = Vec::new();
        let mut stage_positions = Vec::new();
        let mut stored: Option<String> = None;
        let mut inputs = Vec::new();
        let mut size: (Option<u32>, Option<u32>) = (None, None);
        let mut coded = crate::rig::CodedAxes {
            column: false,
            row: false,
        };
        for (_, p) in pairs.iter().filter(|x| &x.0 == s) {
            let cap = a.read_capture(s, p)?;
            if !a.exists(&format!("decode/{s}/{p}")) {
                return Err(Error::MissingInput {
                    file: args.stage.archive.clone(),
                    msg: format!(
                        "/decode/{s}/{p} does not exist: run `rangebody run decode` before calibrate"
                    ),
                });
            }
            let dec = a.read_decoded(s, p)?;
            let white = white_frame(&cap).map_err(|m| a.err(format!("/captures/{s}/{p}"), m))?;
            for al in &cap.layout.axes {
                match al.axis {
                    crate::capture::Axis::Column => {
                        coded.column = true;
                        size.0 = Some(al.resolution);
                    }
                    crate::capture::Axis::Row => {
                        coded.row = true;
                        size.1 = Some(al.resolution);
                    }
                }
            }
            stage_positions.push(a.stage_position_of(s, p));
            if stored.is_none() {
                stored = a.reference_of(s, p);
            }
            views.push(CalibrationView {
                name: format!("/captures/{s}/{p}"),
                white,
                codes: calibrate::projector_codes(&dec, &cap.layout),
            });
            inputs.extend(a.datasets_of(&format!("captures/{s}/{p}")));
            inputs.extend(a.datasets_of(&format!("decode/{s}/{p}")));
        }
        a.check_fresh("calibrate", &inputs, args.stage.force)?;
        let given = args.projector_size.as_deref().map(parse_size).transpose()?;
        let existing = a
            .read_station(s)
            .ok()
            .map(|st| (st.projector.lens.width, st.projector.lens.height));
        let projector_size = match (given, size, existing) {
            (Some(g), _, _) => g,
            (None, (Some(w), Some(h)), _) => (w, h),
            (None, (Some(w), None), Some((_, h))) => (w, h),
            _ => {
                return Err(Error::Param(format!(
                    "station {s}: the capture layout does not give the projector's height; pass --projector-size WIDTHxHEIGHT"
                )))
            }
        };
        let reference = match (&given_ref, &stored) {
            (Some(Ref::Board(b)), _) => Ref::Board(b.clone()),
            (Some(Ref::Object(o)), _) => Ref::Object(o.clone()),
            (None, Some(json)) => {
                let o: ReferenceObject = serde_json::from_str(json).map_err(|e| {
                    a.err(
                        format!("/captures/{s}"),
                        format!("the stored reference is not valid: {e}"),
                    )
                })?;
                o.check().map_err(|m| a.err(format!("/captures/{s}"), m))?;
                Ref::Object(o)
            }
            (None, None) => {
                return Err(Error::Param(format!(
                    "station {s}: no --reference given and its calibration captures name none \
                     (e.g. --reference chessboard:9x7:75)"
                )))
            }
        };
        let cal = match &reference {
            Ref::Board(b) => {
                calibrate::calibrate_station(s, &views, b, projector_size, coded, &params)?
            }
            Ref::Object(o) => calibrate::rig::calibrate_stage_station(
                s,
                &views,
                &stage_positions,
                o,
                projector_size,
                coded,
                &params,
            )?,
        };
        results.push((cal, inputs));
        pb.inc(1);
    }
    drop(a);
    pb.finish_and_clear();
    Archive::modify(&args.stage.archive, |a| {
        for (cal, inputs) in &results {
            a.write_station(&cal.station, Some("rangebody run calibrate"))?;
            a.record_provenance(
                "calibrate",
                &format!("rig/stations/{}", cal.station.name),
                serde_json::json!({"parameters": params, "result": cal.report}),
                inputs,
                &args.stage.only_station(&cal.station.name).command(
                    "calibrate",
                    &opts(&[
                        ("reference", args.reference.clone()),
                        ("projector-size", args.projector_size.clone()),
                    ]),
                ),
            )?;
        }
        Ok(())
    })?;
    for (cal, _) in &results {
        let r = &cal.report;
        say(
            q,
            format!(
                "calibrated station {} from {} views of {}: camera rms {:.3} px, projector rms {:.3} px",
                cal.station.name,
                r["views"].as_array().map_or(0, |v| v.len()),
                r["reference"].as_str().unwrap_or("the reference"),
                r["camera_rms_px"].as_f64().unwrap_or(f64::NAN),
                r["projector_rms_px"].as_f64().unwrap_or(f64::NAN),
            ),
        );
    }
    Ok(())
}

/// The white frame of a capture as a grey image.
fn white_frame(
    cap: &crate::capture::Capture,
) -> std::result::Result<crate::calibrate::corners::Gray, String> {
    let k = cap
        .layout
        .white
        .ok_or("the layout has no white frame: corner detection needs one")?;
    let [_, h, w] = cap.frames.shape();
    let data: Vec<f32> = match &cap.frames {
        crate::capture::Frames::U8(f) => f
            .index_axis(ndarray::Axis(0), k)
            .iter()
            .map(|&v| v as f32)
            .collect(),
        crate::capture::Frames::U16(f) => f
            .index_axis(ndarray::Axis(0), k)
            .iter()
            .map(|&v| v as f32 / 257.0)
            .collect(),
    };
    Ok(crate::calibrate::corners::Gray::new(w, h, data))
}

pub fn run_decode(args: &StageArgs, q: bool) -> Result<()> {
    let a0 = Archive::open(&args.archive)?;
    let pairs = select(&a0, "captures", args);
    if pairs.is_empty() {
        return Err(Error::MissingInput {
            file: args.archive.clone(),
            msg: "no captures to decode under /captures (run `rangebody import captures` first)"
                .into(),
        });
    }
    drop(a0);
    let pb = crate::progress::bar(pairs.len() as u64, "decode", q);
    let summaries = Archive::modify(&args.archive, |a| {
        let mut out = Vec::new();
        for (s, p) in &pairs {
            let inputs = a.datasets_of(&format!("captures/{s}/{p}"));
            a.check_fresh("decode", &inputs, args.force)?;
            let cap = a.read_capture(s, p)?;
            let depth = cap.frames.bit_depth();
            let mut params = DecodeParams::defaults_for(depth);
            for kv in &args.params {
                match split_param(kv)? {
                    ("preset", "opencv") => params = DecodeParams::opencv_for(depth),
                    ("preset", "default") => params = DecodeParams::defaults_for(depth),
                    ("preset", other) => {
                        return Err(Error::Param(format!(
                            "preset={other}: expected opencv or default"
                        )))
                    }
                    (k, v) => params.set(k, v)?,
                }
            }
            let d = decode::decode(&cap, &params)
                .map_err(|m| a.err(format!("/captures/{s}/{p}"), m))?;
            a.write_decoded(s, p, &d, &params)?;
            let g = format!("decode/{s}/{p}");
            a.record_provenance(
                "decode",
                &g,
                serde_json::to_value(params).expect("json"),
                &inputs,
                &args.only(s, p).command("decode", &[]),
            )?;
            let n = d.valid.iter().filter(|&&v| v != 0).count();
            out.push(format!(
                "decoded /captures/{s}/{p}: {n} valid pixels ({:.1}%)",
                100.0 * n as f64 / d.valid.len() as f64
            ));
            pb.inc(1);
        }
        Ok(out)
    })?;
    pb.finish_and_clear();
    for m in summaries {
        say(q, m);
    }
    Ok(())
}

pub fn run_triangulate(args: &StageArgs, q: bool) -> Result<()> {
    let a0 = Archive::open(&args.archive)?;
    let caps = select(&a0, "captures", args);
    let pairs = select(&a0, "decode", args);
    for (s, p) in &caps {
        if !pairs.contains(&(s.clone(), p.clone())) {
            return Err(Error::MissingInput {
                file: args.archive.clone(),
                msg: format!(
                    "/decode/{s}/{p} does not exist: run `rangebody run decode` before triangulate"
                ),
            });
        }
    }
    if pairs.is_empty() {
        return Err(Error::MissingInput {
            file: args.archive.clone(),
            msg: "nothing decoded under /decode: run `rangebody run decode` before triangulate"
                .into(),
        });
    }
    drop(a0);
    let mut params = TriangulateParams::default();
    for kv in &args.params {
        let (k, v) = split_param(kv)?;
        params.set(k, v)?;
    }
    let pb = crate::progress::bar(pairs.len() as u64, "triangulate", q);
    let summaries = Archive::modify(&args.archive, |a| {
        let mut out = Vec::new();
        for (s, p) in &pairs {
            let mut inputs = a.datasets_of(&format!("decode/{s}/{p}"));
            inputs.extend(a.datasets_of(&format!("rig/stations/{s}")));
            a.check_fresh("triangulate", &inputs, args.force)?;
            let station = a.read_station(s)?.at_position(&a.stage_position_of(s, p));
            let layout = a.read_layout(s, p)?;
            let d = a.read_decoded(s, p)?;
            let r = range::triangulate(&station, &layout, &d, &params)
                .map_err(|m| a.err(format!("/decode/{s}/{p}"), m))?;
            a.write_range(s, p, &r, &params)?;
            a.record_provenance(
                "triangulate",
                &format!("range/{s}/{p}"),
                serde_json::to_value(params).expect("json"),
                &inputs,
                &args.only(s, p).command("triangulate", &[]),
            )?;
            out.push(format!(
                "triangulated /decode/{s}/{p} ({}): {} points",
                r.axes_used
                    .iter()
                    .map(|a| a.name())
                    .collect::<Vec<_>>()
                    .join("+"),
                r.count_valid()
            ));
            pb.inc(1);
        }
        Ok(out)
    })?;
    pb.finish_and_clear();
    for m in summaries {
        say(q, m);
    }
    Ok(())
}

/// A readable summary of `/provenance`: per output, the stage, its parameters and inputs.
/// With each record whose output is stale (`stale`: output group → why) marked STALE.
fn render_provenance(
    t: &serde_json::Value,
    stale: &std::collections::BTreeMap<(String, String), String>,
) -> String {
    let mut s = String::new();
    let Some(stages) = t["children"]["provenance"]["children"].as_object() else {
        return s;
    };
    s.push_str("\nprovenance:\n");
    for (stage, g) in stages {
        let Some(records) = g["attributes"]["records"].as_object() else {
            continue;
        };
        for (output, r) in records {
            let inputs = r["inputs"].as_object().map(|m| m.len()).unwrap_or(0);
            let outputs = r["outputs"].as_object().map(|m| m.len()).unwrap_or(0);
            s.push_str(&format!(
                "  {output}  ← {stage} (rangebody {}, {})  parameters {}  {inputs} input / {outputs} output datasets checksummed\n",
                r["tool_version"].as_str().unwrap_or("?"),
                r["time"].as_str().unwrap_or("?"),
                r["parameters"]
            ));
            if let Some(why) = stale.get(&(stage.clone(), output.clone())) {
                s.push_str(&format!(
                    "    STALE: {why} (`rangebody rerun {stage} ARCHIVE`)\n"
                ));
            }
        }
    }
    s
}

fn render_tree(name: &str, v: &serde_json::Value, depth: usize) -> String {
    let pad = "  ".repeat(depth);
    let mut s = String::new();
    let attrs = v.get("attributes").and_then(|a| a.as_object());
    if v.get("type").and_then(|t| t.as_str()) == Some("dataset") {
        let units = attrs
            .and_then(|a| a.get("units"))
            .and_then(|u| u.as_str())
            .unwrap_or("?");
        s.push_str(&format!(
            "{pad}{name}  {} {}  [{}]  chunks {}  {} bytes stored\n",
            v["dtype"].as_str().unwrap_or(""),
            v["shape"],
            units,
            v["chunks"],
            v["storage_bytes"]
        ));
    } else {
        s.push_str(&format!("{pad}{name}/\n"));
    }
    if let Some(a) = attrs {
        for (k, val) in a {
            if k == "units" {
                continue;
            }
            let text = match val {
                serde_json::Value::String(t) => t.clone(),
                other => other.to_string(),
            };
            let text = if text.len() > 160 {
                format!(
                    "{}…",
                    &text[..text
                        .char_indices()
                        .nth(160)
                        .map(|c| c.0)
                        .unwrap_or(text.len())]
                )
            } else {
                text
            };
            s.push_str(&format!("{pad}  @{k} = {text}\n"));
        }
    }
    if let Some(c) = v.get("children").and_then(|c| c.as_object()) {
        for (k, child) in c {
            s.push_str(&render_tree(k, child, depth + 1));
        }
    }
    s
}

fn make_template(out: &Path, data: Option<PathBuf>, q: bool) -> Result<()> {
    let data = data.or_else(find_data_dir).ok_or_else(|| {
        Error::Param("no data folder: pass --data (holding vhf-lower-limb/)".into())
    })?;
    let bar = crate::progress::spinner("template", q);
    let ph = crate::phantom::vhf(
        &data.join("vhf-lower-limb"),
        &crate::phantom::PhantomParams::default(),
    )?;
    let t = crate::anatomy::template_from_phantom(&ph).map_err(Error::Param)?;
    bar.finish_and_clear();
    let text = serde_json::to_string(&t).expect("json");
    std::fs::write(out, text).map_err(Error::io(out))?;
    say(
        q,
        format!(
            "template {}: {} bones, {} joints, {} skin points -> {}",
            t.name,
            t.bones.len(),
            t.joints.len(),
            t.skin.len(),
            out.display()
        ),
    );
    Ok(())
}

/// Finds `shared/data` beside an ancestor of the working folder or of the source tree.
pub fn find_data_dir() -> Option<PathBuf> {
    if let Some(d) = std::env::var_os("RANGEBODY_DATA") {
        return Some(PathBuf::from(d));
    }
    let starts = [
        std::env::current_dir().ok(),
        Some(PathBuf::from(env!("CARGO_MANIFEST_DIR"))),
    ];
    for s in starts.into_iter().flatten() {
        for anc in s.ancestors() {
            let d = anc.join("shared/data");
            if d.join("procam-chessboard").is_dir() {
                return Some(d);
            }
        }
    }
    None
}

/// The demo's steps and their seconds, printed as a table at the end.
struct Steps {
    rows: Vec<(String, f64)>,
}

impl Steps {
    fn run<T>(&mut self, name: &str, f: impl FnOnce() -> Result<T>) -> Result<T> {
        let t = std::time::Instant::now();
        let out = f()?;
        self.rows
            .push((name.to_string(), t.elapsed().as_secs_f64()));
        Ok(out)
    }

    fn table(&self) -> String {
        let w = self
            .rows
            .iter()
            .map(|r| r.0.len())
            .max()
            .unwrap_or(4)
            .max(4);
        let total: f64 = self.rows.iter().map(|r| r.1).sum();
        let mut s = format!("{:<w$}  {:>8}\n", "step", "seconds");
        for (name, secs) in &self.rows {
            s += &format!("{name:<w$}  {secs:>8.1}\n");
        }
        s += &format!("{:<w$}  {total:>8.1}\n", "total");
        s
    }
}

/// The demo: the real chessboard captures end to end (calibrated from themselves), then
/// the simulated four-station rig around the Visible Human phantom end to end (calibrated
/// from its simulated reference captures). Without the shared data, the same pipeline on
/// the built-in analytic phantom. Ends with a table of each step's seconds.
pub fn demo(out: &Path, data: Option<PathBuf>, q: bool) -> Result<()> {
    std::fs::create_dir_all(out).map_err(Error::io(out))?;
    let t0 = std::time::Instant::now();
    let mut steps = Steps { rows: Vec::new() };
    let data = match data {
        Some(d) if !d.join("procam-chessboard").is_dir() => {
            return Err(Error::bad_input(
                &d,
                "no procam-chessboard/ folder in it (the shared data folder holds procam-chessboard/ and vhf-lower-limb/)",
            ))
        }
        Some(d) => Some(d),
        None => find_data_dir(),
    };
    let archives = match &data {
        Some(data) => {
            let arch = demo_chessboard(out, data, &mut steps, q)?;
            let ph = demo_phantom(out, Some(data), "vhf", &mut steps, q)?;
            vec![arch, ph]
        }
        None => {
            let here = std::env::current_dir().unwrap_or_default();
            say(
                q,
                format!(
                    "demo: the shared data folder (procam-chessboard/, vhf-lower-limb/) is not at ../shared/data from {} or from the source tree; \
                     running the whole pipeline on the built-in analytic phantom instead. \
                     For the real captures and the Visible Human phantom put the folder at ../shared/data, or pass --data DIR (or set RANGEBODY_DATA)",
                    here.display()
                ),
            );
            vec![demo_phantom(out, None, "analytic", &mut steps, q)?]
        }
    };
    say(
        q,
        format!(
            "demo: {} valid, exports in {} ({:.1} s)\n{}",
            archives
                .iter()
                .map(|a| a.display().to_string())
                .collect::<Vec<_>>()
                .join(" and "),
            out.display(),
            t0.elapsed().as_secs_f64(),
            steps.table()
        ),
    );
    Ok(())
}

/// The demo's first subject: the real chessboard captures, calibrated from themselves.
fn demo_chessboard(out: &Path, data: &Path, steps: &mut Steps, q: bool) -> Result<PathBuf> {
    let board = data.join("procam-chessboard");
    // 1. real captures: calibrated from themselves (the board is the reference)
    let arch = out.join("chessboard.h5");
    steps.run("chessboard: import 3 real captures", || {
        Archive::create(&arch, "procam-chessboard", true)?;
        for k in 0..3 {
            import_captures(
                &arch,
                &board.join(format!("capture_{k}")),
                "station0",
                &format!("pos{k}"),
                None,
                q,
            )?;
            Archive::modify(&arch, |a| {
                a.mark_calibration_capture("station0", &format!("pos{k}"))
            })?;
        }
        Ok(())
    })?;
    let args = StageArgs {
        archive: arch.clone(),
        station: None,
        position: vec![],
        params: vec![],
        force: false,
        json: false,
    };
    steps.run("chessboard: decode", || run_decode(&args, q))?;
    steps.run("chessboard: calibrate", || {
        run_calibrate(
            &CalibrateArgs {
                stage: args.clone(),
                reference: Some("chessboard:9x7:75".into()),
                projector_size: None,
            },
            q,
        )
    })?;
    steps.run("chessboard: triangulate", || run_triangulate(&args, q))?;
    steps.run("chessboard: validate, export", || {
        demo_chessboard_exports(out, &arch)
    })?;
    steps.run("chessboard: preview", || {
        preview(&arch, &out.join("preview_chessboard"), false, true)
    })?;
    Ok(arch)
}

/// The chessboard's exports: each range image in every format, the decoded codes as PNG,
/// the first capture as image stacks and a PNG folder.
fn demo_chessboard_exports(out: &Path, arch: &Path) -> Result<()> {
    check_valid(arch)?;
    let a = Archive::open(arch)?;
    for k in 0..3 {
        for ext in ["ply", "vtp", "vtk", "vtu", "vti", "vtkhdf"] {
            let f = out.join(format!("range_pos{k}.{ext}"));
            export::export(
                &a,
                &format!("range/station0/pos{k}"),
                &f,
                &ExportOptions::default(),
            )?;
        }
        export::export(
            &a,
            &format!("decode/station0/pos{k}"),
            &out.join(format!("decode_pos{k}.png")),
            &ExportOptions::default(),
        )?;
    }
    // the first capture as image stacks and back out as a PNG folder
    for f in [
        "capture_pos0.vti",
        "capture_pos0.vtkhdf",
        "capture_pos0_png",
    ] {
        let f = out.join(f);
        if f.is_dir() {
            std::fs::remove_dir_all(&f).map_err(Error::io(&f))?;
        }
        export::export(&a, "captures/station0/pos0", &f, &ExportOptions::default())?;
    }
    Ok(())
}

/// The demo's simulated subject: a four-station rig (two stage positions each) around
/// the phantom `phantom` (`vhf`, from `data`, or the built-in `analytic`), through every
/// stage, its exports and pictures.
fn demo_phantom(
    out: &Path,
    data: Option<&Path>,
    phantom: &str,
    steps: &mut Steps,
    q: bool,
) -> Result<PathBuf> {
    let ph = out.join("phantom.h5");
    archive::remove(&ph);
    steps.run(
        &format!("phantom ({phantom}): simulate 4 stations × 2 positions"),
        || {
            simulate(
                &SimulateArgs {
                    archive: ph.clone(),
                    subject_mesh: None,
                    phantom: Some(phantom.into()),
                    data: data.map(Path::to_path_buf),
                    subject_scale: 1.0,
                    up: "z".into(),
                    keep_position: false,
                    stations: 4,
                    positions: 2,
                    distance: 800.0,
                    step: 20.0,
                    noise: 1.0,
                    seed: 1,
                    no_floor: false,
                    row_code: false,
                    camera: (1280, 1024),
                    calibration_captures: true,
                    json: false,
                },
                q,
            )
        },
    )?;
    let args = StageArgs {
        archive: ph.clone(),
        station: None,
        position: vec![],
        params: vec![],
        force: false,
        json: false,
    };
    steps.run("phantom: decode", || run_decode(&args, q))?;
    // the rig calibrated from its reference captures replaces the true one in /rig (the
    // truth stays in /truth/rig); the subject is measured with the calibrated rig
    steps.run("phantom: calibrate the rig", || {
        run_calibrate(
            &CalibrateArgs {
                stage: args.clone(),
                reference: None,
                projector_size: None,
            },
            q,
        )
    })?;
    steps.run("phantom: triangulate", || {
        run_triangulate(
            &StageArgs {
                position: vec!["pos0".into(), "pos1".into()],
                ..args.clone()
            },
            q,
        )
    })?;
    steps.run("phantom: fuse at 1 mm", || {
        run_fuse(
            &FuseArgs {
                stage: args.clone(),
                voxel: 1.0,
            },
            q,
        )
    })?;
    steps.run("phantom: skin (cloth, 2 mm)", || {
        run_skin(
            &SkinArgs {
                stage: args.clone(),
                spacing: 2.0,
                model: "cloth".into(),
            },
            q,
        )
    })?;
    steps.run("phantom: fit the anatomy", || {
        run_fit(
            &FitArgs {
                stage: args.clone(),
                template: "vhf".into(),
            },
            q,
        )
    })?;
    // the paper's figures 15 (ankle 20°, every toe joint 20°) and 16 (the ankle 20°, the
    // calf swelling)
    for (pose, joints) in [
        ("fig15", vec!["ankle:20".to_string(), "mtp:20".to_string()]),
        ("fig16", vec!["ankle:20".to_string()]),
    ] {
        steps.run(&format!("phantom: deform {pose}"), || {
            run_deform(
                &DeformArgs {
                    stage: args.clone(),
                    pose: pose.into(),
                    joints,
                    steps: 20,
                    from: None,
                },
                q,
            )
        })?;
    }
    steps.run("phantom: validate, export", || {
        demo_phantom_exports(out, &ph)
    })?;
    steps.run("phantom: pictures", || {
        let a = Archive::open(&ph)?;
        write_phantom_picture(&a, &out.join("phantom.png"))?;
        drop(a);
        picture(
            &ph,
            "fig15",
            &out.join("phantom_fig15.png"),
            "surface",
            true,
        )?;
        picture(
            &ph,
            "fig16",
            &out.join("phantom_fig16.png"),
            "anatomy",
            true,
        )
    })?;
    steps.run("phantom: preview", || {
        preview(&ph, &out.join("preview"), false, true)
    })?;
    Ok(ph)
}

/// The phantom's exports: fusion, skin, anatomy, poses, the truth, the rig, each range
/// image.
fn demo_phantom_exports(out: &Path, ph: &Path) -> Result<()> {
    check_valid(ph)?;
    let a = Archive::open(ph)?;
    for (art, file) in [
        ("fusion", "phantom_fused.ply"),
        ("fusion", "phantom_fused.vtp"),
        ("fusion/blocks", "phantom_fused_blocks.vti"),
        ("fusion/labels", "phantom_fused_labels.vtkhdf"),
        ("fusion/labels", "phantom_fused_voxels.vtu"),
        ("fusion/mesh", "phantom_fused_mesh.ply"),
        ("skin", "phantom_skin_net.ply"),
        ("skin", "phantom_skin_net.vtp"),
        ("skin/springs", "phantom_skin_springs.vtp"),
        ("anatomy", "phantom_anatomy.vtp"),
        ("anatomy", "phantom_anatomy.obj"),
        ("anatomy/joints", "phantom_joints.vtp"),
        ("anatomy/fat", "phantom_fat.vtp"),
        ("poses/fig15", "phantom_fig15.vtp"),
        ("poses/fig15", "phantom_fig15.ply"),
        ("poses/fig15/steps", "phantom_fig15_steps.vtkhdf"),
        ("poses/fig15/steps", "phantom_fig15_steps.pvd"),
        ("poses/fig16/anatomy", "phantom_fig16_anatomy.vtp"),
        ("poses/fig16/fat", "phantom_fig16_fat.vtp"),
        ("subject", "phantom_subject.vtkhdf"),
    ] {
        export::export(&a, art, &out.join(file), &ExportOptions::default())?;
    }
    for ext in ["ply", "obj", "vtp"] {
        export::export(
            &a,
            "truth/skin",
            &out.join(format!("phantom_skin.{ext}")),
            &ExportOptions::default(),
        )?;
    }
    export::export(&a, "rig", &out.join("rig.vtp"), &ExportOptions::default())?;
    for (s, p) in a.pairs("range") {
        for ext in ["ply", "vtp"] {
            export::export(
                &a,
                &format!("range/{s}/{p}"),
                &out.join(format!("phantom_range_{s}_{p}.{ext}")),
                &ExportOptions::default(),
            )?;
        }
    }
    Ok(())
}

/// `rangebody preview`: a PNG per artifact and an index.html.
pub fn preview(archive: &Path, out: &Path, json: bool, q: bool) -> Result<()> {
    let a = Archive::open(archive)?;
    let bar = crate::progress::spinner("preview", q || json);
    let p = crate::preview::preview(&a, out, |name| bar.set_message(name.to_string()))?;
    bar.finish_and_clear();
    if json {
        println!("{}", serde_json::to_string_pretty(&p).expect("json"));
    } else {
        say(
            q,
            format!(
                "wrote {} pictures and {} to {}",
                p.pictures.len(),
                p.index,
                out.display()
            ),
        );
    }
    Ok(())
}

/// `rangebody picture`: a pose's start and last step side by side, as a PNG.
pub fn picture(archive: &Path, pose: &str, out: &Path, style: &str, q: bool) -> Result<()> {
    let style = match style {
        "surface" => export::PictureStyle::Surface,
        "anatomy" => export::PictureStyle::Anatomy,
        _ => {
            return Err(Error::Param(format!(
                "--style {style}: expected surface or anatomy"
            )))
        }
    };
    let bar = crate::progress::spinner("picture", q);
    let a = Archive::open(archive)?;
    let (net, skin) = a.read_skin()?;
    let an = a.read_anatomy()?;
    let p = a.read_pose(pose)?;
    if p.last().nodes.len() != net.nodes.len() {
        return Err(Error::Archive {
            file: archive.to_path_buf(),
            object: format!("/poses/{pose}"),
            msg: "made from another skin than the archive now holds".into(),
        });
    }
    let (w, h, rgb) = export::pose_picture(&net, &skin, &an, &p, style).map_err(Error::Param)?;
    bar.finish_and_clear();
    image::RgbImage::from_raw(w as u32, h as u32, rgb)
        .expect("buffer size")
        .save_with_format(out, image::ImageFormat::Png)
        .map_err(|e| Error::bad_input(out, format!("cannot write PNG: {e}")))?;
    say(q, format!("wrote {}", out.display()));
    Ok(())
}

fn check_valid(arch: &Path) -> Result<()> {
    let a = Archive::open(arch)?;
    let problems = archive::validate(&a);
    match problems.first() {
        Some(p) => Err(Error::Archive {
            file: arch.to_path_buf(),
            object: p.object.clone(),
            msg: p.msg.clone(),
        }),
        None => Ok(()),
    }
}

/// A shaded picture of the truth skin from a three-quarter view (our own ray caster).
pub fn write_phantom_picture(a: &Archive, out: &Path) -> Result<()> {
    use crate::rig::{Station, StationDesign};
    let skin = a.read_truth_mesh("skin")?;
    let scene = crate::capture::simulate::Scene::from_mesh(
        &skin.points.positions,
        &skin.triangles,
        Some(-1e-3),
    )
    .map_err(Error::Param)?;
    let zmax = skin
        .points
        .positions
        .iter()
        .map(|p| p[2])
        .fold(f32::MIN, f32::max) as f64;
    let target = nalgebra::Vector3::new(0.0, 0.0, zmax * 0.45);
    let eye = nalgebra::Vector3::new(-650.0, 750.0, zmax * 0.85);
    let design = StationDesign {
        camera_size: (720, 960),
        camera_focal: 1250.0,
        ..StationDesign::default()
    };
    let st = Station::designed("view", eye, target, &design);
    let save = |img: Vec<u8>, (w, h): (u32, u32), out: &Path| {
        image::GrayImage::from_raw(w, h, img)
            .expect("size")
            .save_with_format(out, image::ImageFormat::Png)
            .map_err(|e| Error::bad_input(out, format!("cannot write PNG: {e}")))
    };
    save(
        crate::capture::simulate::shaded_view(&scene, &st),
        (720, 960),
        out,
    )?;
    // a close-up of the toes, when the subject has them
    let tips: Vec<[f64; 3]> = a
        .read_truth_landmarks()?
        .into_iter()
        .filter(|l| l.0.starts_with("toe"))
        .map(|l| l.1)
        .collect();
    if !tips.is_empty() {
        let c = [0, 1, 2].map(|k| tips.iter().map(|t| t[k]).sum::<f64>() / tips.len() as f64);
        let l = c[0].hypot(c[1]).max(1e-9);
        let d = [c[0] / l, c[1] / l];
        let target = nalgebra::Vector3::new(c[0] - 20.0 * d[0], c[1] - 20.0 * d[1], 12.0);
        let eye = nalgebra::Vector3::new(c[0] + 110.0 * d[0], c[1] + 110.0 * d[1], 60.0);
        let design = StationDesign {
            camera_size: (800, 600),
            camera_focal: 900.0,
            ..StationDesign::default()
        };
        let st = Station::designed("toes", eye, target, &design);
        let toes = out.with_file_name(format!(
            "{}_toes.png",
            out.file_stem().unwrap_or_default().to_string_lossy()
        ));
        save(
            crate::capture::simulate::shaded_view(&scene, &st),
            (800, 600),
            &toes,
        )?;
    }
    Ok(())
}

/// `rangebody simulate`: a subject mesh in a ring of stations, rendered.
pub fn simulate(args: &SimulateArgs, q: bool) -> Result<()> {
    use crate::capture::simulate::{render, Scene, SimParams};
    use crate::rig::{ring, RigDesign};
    if args.stations == 0 || args.positions == 0 {
        return Err(Error::Param(
            "--stations and --positions must be at least 1".into(),
        ));
    }
    if !(args.subject_scale.is_finite() && args.subject_scale > 0.0)
        || !(args.distance > 0.0)
        || !(args.noise >= 0.0)
    {
        return Err(Error::Param(
            "--subject-scale and --distance must be positive, --noise ≥ 0".into(),
        ));
    }
    let mut phantom = None;
    let (mut mesh, source, attribution) = match (&args.subject_mesh, args.phantom.as_deref()) {
        (Some(f), _) => (
            import::read_mesh(f)?,
            f.display().to_string(),
            "subject mesh given to rangebody simulate".to_string(),
        ),
        (None, None | Some("vhf")) => {
            let data = args.data.clone().or_else(find_data_dir).ok_or_else(|| {
                Error::Param(
                    "cannot find the shared data (../shared/data/vhf-lower-limb); pass --data DIR"
                        .into(),
                )
            })?;
            let ph = crate::phantom::vhf(
                &data.join("vhf-lower-limb"),
                &crate::phantom::PhantomParams::default(),
            )?;
            let m = ph.skin.clone();
            let (src, att) = (
                format!("vhf phantom from {}", ph.source),
                ph.attribution.clone(),
            );
            phantom = Some(ph);
            (m, src, att)
        }
        (None, Some("analytic")) => {
            let ph = crate::phantom::analytic(10.0);
            let m = ph.skin.clone();
            let (src, att) = (ph.source.clone(), ph.attribution.clone());
            phantom = Some(ph);
            (m, src, att)
        }
        (None, Some(other)) => {
            return Err(Error::Param(format!(
                "--phantom {other}: the phantoms are vhf and analytic"
            )))
        }
    };
    if phantom.is_some() && (args.subject_scale != 1.0 || args.up != "z" || args.keep_position) {
        return Err(Error::Param(
            "--subject-scale, --up and --keep-position apply to --subject-mesh only".into(),
        ));
    }
    let s = args.subject_scale as f32;
    // right-handed turns taking the given up axis to z
    let turn = |p: [f32; 3]| -> Result<[f32; 3]> {
        Ok(match args.up.as_str() {
            "z" => p,
            "y" => [p[0], -p[2], p[1]],
            "x" => [p[1], p[2], p[0]],
            other => return Err(Error::Param(format!("--up {other}: expected x, y or z"))),
        })
    };
    for p in mesh.points.positions.iter_mut() {
        let q = turn(*p)?;
        *p = [q[0] * s, q[1] * s, q[2] * s];
    }
    let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
    for p in &mesh.points.positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if !args.keep_position {
        let shift = [-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0, -lo[2]];
        for p in mesh.points.positions.iter_mut() {
            *p = [p[0] + shift[0], p[1] + shift[1], p[2] + shift[2]];
        }
        // a phantom's anatomy moves with its skin
        if let Some(ph) = phantom.as_mut() {
            for p in ph
                .parts
                .iter_mut()
                .flat_map(|x| x.mesh.points.positions.iter_mut())
            {
                *p = [p[0] + shift[0], p[1] + shift[1], p[2] + shift[2]];
            }
            for j in ph.joints.iter_mut() {
                for k in 0..3 {
                    j.centre[k] += shift[k] as f64;
                }
            }
        }
        for k in 0..3 {
            lo[k] += shift[k];
            hi[k] += shift[k];
        }
    }
    let floor = (!args.no_floor).then_some(lo[2] as f64 - 1e-3);
    let scene =
        Scene::from_mesh(&mesh.points.positions, &mesh.triangles, floor).map_err(Error::Param)?;
    let centre = nalgebra::Vector3::new(
        (lo[0] + hi[0]) as f64 / 2.0,
        (lo[1] + hi[1]) as f64 / 2.0,
        (lo[2] + hi[2]) as f64 / 2.0,
    );
    let mut design = RigDesign {
        stations: args.stations,
        positions: args.positions,
        distance: args.distance,
        step: args.step.to_radians(),
        ..RigDesign::default()
    };
    let default_camera = design.station.camera_size;
    design.station.camera_focal *= args.camera.0 as f64 / default_camera.0 as f64;
    design.station.camera_size = args.camera;
    let mut stations = ring(&design, centre);
    let plan = if args.calibration_captures {
        let p = crate::capture::calibration::plan(&stations, &design, centre, floor)
            .map_err(Error::Param)?;
        for st in stations.iter_mut() {
            if let Some(stage) = st.stage.as_mut() {
                stage.positions.extend(p.extra_positions.iter().cloned());
            }
        }
        Some(p)
    } else {
        None
    };
    let pw = design.station.projector_size;
    let layout = if args.row_code {
        FrameLayout::opencv_graycode(pw.0, pw.1)
    } else {
        FrameLayout::gray_columns(pw.0)
    };
    let params = SimParams {
        noise: args.noise,
        seed: args.seed,
        ..SimParams::default()
    };
    if !args.archive.exists() {
        let subject = match &args.subject_mesh {
            Some(f) => f
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "subject".into()),
            None => "vhf-phantom".into(),
        };
        Archive::create(&args.archive, &subject, false)?;
    }
    let total =
        (stations.len() * args.positions + plan.as_ref().map_or(0, |p| p.shots.len())) as u64;
    let pb = crate::progress::bar(total, "simulate", q);
    Archive::modify(&args.archive, |a| {
        a.write_truth_mesh("skin", &mesh, &source, &attribution)?;
        if let Some(ph) = &phantom {
            for part in &ph.parts {
                a.write_truth_mesh(&part.name, &part.mesh, &ph.source, &ph.attribution)?;
            }
            a.write_truth_joints(&ph.joints)?;
            a.write_truth_landmarks(&ph.landmarks)?;
            a.set_str("/", "attribution", &ph.attribution)?;
        }
        for (si, st) in stations.iter().enumerate() {
            let mut st = st.clone();
            if args.row_code {
                st.projector.coded.row = true;
            }
            a.write_station(&st, Some("rangebody simulate"))?;
            a.write_truth_station(&st)?;
            for pi in 0..args.positions {
                let pos = format!("pos{pi}");
                let cap = render(
                    &scene,
                    &st.at_position(&pos),
                    &layout,
                    &params,
                    (si * 1000 + pi) as u64,
                )
                .map_err(Error::Param)?;
                a.write_capture(&st.name, &pos, &cap, "rangebody simulate")?;
                a.record_provenance(
                    "simulate",
                    &format!("captures/{}/{pos}", st.name),
                    serde_json::json!({"subject": source, "subject_scale": args.subject_scale, "up": args.up, "rig": design, "render": params, "floor": floor}),
                    &[],
                    &[],
                )?;
                pb.inc(1);
            }
        }
        if let Some(plan) = &plan {
            let reference = serde_json::to_string(&plan.reference).expect("json");
            for (k, shot) in plan.shots.iter().enumerate() {
                let mut st = stations[shot.station].clone();
                if args.row_code {
                    st.projector.coded.row = true;
                }
                let cap = render(
                    &plan.scenes[shot.scene],
                    &st.at_position(&shot.stage_position),
                    &layout,
                    &params,
                    (500_000 + k) as u64,
                )
                .map_err(Error::Param)?;
                a.write_capture(&st.name, &shot.name, &cap, "rangebody simulate")?;
                a.mark_calibration_capture(&st.name, &shot.name)?;
                a.set_calibration_info(
                    &st.name,
                    &shot.name,
                    &shot.stage_position,
                    Some(&reference),
                )?;
                a.record_provenance(
                    "simulate",
                    &format!("captures/{}/{}", st.name, shot.name),
                    serde_json::json!({"calibration": plan.reference.name, "stage_position": shot.stage_position, "rig": design, "render": params}),
                    &[],
                    &[],
                )?;
                pb.inc(1);
            }
        }
        // the truth and the designed rig are the simulator's outputs too
        let what = serde_json::json!({"subject": source, "subject_scale": args.subject_scale, "up": args.up, "rig": design, "floor": floor});
        a.record_provenance("simulate", "truth", what.clone(), &[], &[])?;
        for st in &stations {
            a.record_provenance(
                "simulate",
                &format!("rig/stations/{}", st.name),
                what.clone(),
                &[],
                &[],
            )?;
        }
        Ok(())
    })?;
    pb.finish_and_clear();
    say(
        q,
        format!(
            "simulated {total} captures of {} ({} triangles) into {}",
            source,
            mesh.triangles.len(),
            args.archive.display()
        ),
    );
    Ok(())
}
