//! `run STAGE` and `rerun`: the arguments as an invocation of the pipeline.

use super::choices::Model;
use super::{reported, say_all};
use clap::{Args, Subcommand};
use rangebody::error::Result;
use rangebody::pipeline::{self, params, Invocation, RunOptions};
use std::path::{Path, PathBuf};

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
    /// The memory (GB) the stage may estimate it needs; default: what the machine has
    /// available. A stage whose estimate is larger refuses before it starts.
    #[arg(long, value_name = "GB", value_parser = rangebody::pipeline::memory::parse_gb)]
    pub max_memory: Option<u64>,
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
    /// Measure the foot (lengths, widths, girths, heights; docs/measurements.md) at rest
    /// and at every step of the poses named: /measurements/rest, /measurements/<pose>
    Measure(MeasureArgs),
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
    /// Spring model.
    #[arg(long, value_enum, default_value_t = Model::Cloth)]
    pub model: Model,
}

#[derive(Args, Debug, Clone)]
pub struct FitArgs {
    #[command(flatten)]
    pub stage: StageArgs,
    /// The template: vhf (shipped, fitted to the Visible Human bones) or a template JSON.
    #[arg(long, default_value = "vhf")]
    pub template: String,
    /// A landmark replacing the one found on the skin, NAME:x,y,z in mm: heel (the heel's
    /// rearmost point) or toe (the longest toe's tip); repeatable.
    #[arg(long = "landmark", value_name = "NAME:X,Y,Z")]
    pub landmarks: Vec<String>,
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
pub struct MeasureArgs {
    #[command(flatten)]
    pub stage: StageArgs,
    /// A stored pose to measure at every step besides the rest shape (/poses/NAME;
    /// repeatable).
    #[arg(long = "pose", value_name = "NAME")]
    pub poses: Vec<String>,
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
            RunCmd::Measure(a) => ("measure", &a.stage),
            RunCmd::Calibrate(a) => ("calibrate", &a.stage),
        }
    }

    /// The invocation these arguments ask for: the selection, the options, and the
    /// parameters set by flags (`--voxel`) and then by `--param` (which wins).
    pub fn invocation(&self) -> Result<Invocation> {
        let (stage, common) = self.stage();
        let mut flags: Vec<(&str, String)> = Vec::new();
        let mut options = serde_json::Map::new();
        let mut opt = |k: &str, v: serde_json::Value| {
            if !v.is_null() {
                options.insert(k.to_string(), v);
            }
        };
        match self {
            RunCmd::Decode(_) | RunCmd::Triangulate(_) => {}
            RunCmd::Fuse(a) => flags.push(("voxel", a.voxel.to_string())),
            RunCmd::Skin(a) => {
                flags.push(("spacing", a.spacing.to_string()));
                flags.push(("model", a.model.name().to_string()));
            }
            RunCmd::Fit(a) => {
                opt("template", a.template.clone().into());
                if !a.landmarks.is_empty() {
                    opt("landmarks", a.landmarks.clone().into());
                }
            }
            RunCmd::Deform(a) => {
                flags.push(("steps", a.steps.to_string()));
                opt("pose", a.pose.clone().into());
                opt("joints", a.joints.clone().into());
                opt("from", a.from.clone().into());
            }
            RunCmd::Measure(a) => {
                if !a.poses.is_empty() {
                    opt("poses", a.poses.clone().into());
                }
            }
            RunCmd::Calibrate(a) => {
                opt("reference", a.reference.clone().into());
                opt("projector_size", a.projector_size.clone().into());
            }
        }
        let mut settings: Vec<_> = flags
            .into_iter()
            .map(|(k, v)| (k.to_string(), v, params::From::Flag))
            .collect();
        settings.extend(params::settings(&common.params)?);
        let spec = pipeline::spec_of(stage).expect("a stage of the pipeline");
        Ok(Invocation {
            stage: stage.to_string(),
            station: common.station.clone(),
            positions: common.position.clone(),
            options,
            params: params::parse(stage, spec, &settings)?,
        })
    }
}

/// `rangebody run STAGE`.
pub fn run(cmd: RunCmd, q: bool) -> Result<()> {
    let (name, common) = cmd.stage();
    reported(
        common.json,
        &format!("run {name}"),
        Some(&common.archive),
        q,
        |q| {
            let inv = cmd.invocation()?;
            let ro = RunOptions {
                force: common.force,
                quiet: q,
                max_memory: common.max_memory,
            };
            say_all(q, &pipeline::run(&common.archive, &inv, ro)?);
            Ok(())
        },
    )
}

/// `rangebody rerun STAGE ARCHIVE`.
pub fn rerun(
    stage: &str,
    archive: &Path,
    output: Option<&str>,
    force: bool,
    json: bool,
    q: bool,
) -> Result<()> {
    reported(json, &format!("rerun {stage}"), Some(archive), q, |q| {
        let ro = RunOptions {
            force,
            quiet: q,
            max_memory: None,
        };
        say_all(q, &pipeline::rerun(stage, archive, output, ro)?.0);
        Ok(())
    })
}
