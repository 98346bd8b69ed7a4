//! `simulate`: the arguments as the pipeline's simulation request.

use super::choices::{Phantom, Up};
use super::{reported, say};
use clap::Args;
use rangebody::error::Result;
use rangebody::pipeline::simulate::{self, Request};
use std::path::PathBuf;

#[derive(Args, Debug, Clone)]
pub struct SimulateArgs {
    /// The archive (created when missing).
    pub archive: PathBuf,
    /// The subject: any triangle mesh (.stl, .ply, .obj), in millimetres after scaling.
    #[arg(long, conflicts_with = "phantom")]
    pub subject_mesh: Option<PathBuf>,
    /// A built-in phantom (the default without --subject-mesh: vhf).
    #[arg(long, value_enum)]
    pub phantom: Option<Phantom>,
    /// Folder holding vhf-lower-limb/ (default: found as ../shared/data).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Scale applied to the mesh (e.g. 1000 for metres).
    #[arg(long, default_value_t = 1.0)]
    pub subject_scale: f64,
    /// The mesh's up axis (the Stanford scans are y-up); turned to world z.
    #[arg(long, value_enum, default_value_t = Up::Z)]
    pub up: Up,
    /// Keep the mesh where it is instead of standing it on the floor at the origin.
    #[arg(long)]
    pub keep_position: bool,
    /// Cut the subject flat this far above its lowest point (mm) and close it by a cap, as a
    /// foot scanner delivers a scan (e.g. 100); the truth's bones and joints stay whole.
    #[arg(long, value_name = "MM")]
    pub crop: Option<f64>,
    /// Reshape the phantom (skin, bones, joints alike) by a smooth non-affine map:
    /// `length=F,width=F,arch=MM,splay=DEG,hallux=DEG` (any subset; see `phantom::warp`).
    #[arg(long, value_name = "SPEC", value_parser = parse_warp)]
    pub warp: Option<rangebody::phantom::warp::Warp>,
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

impl SimulateArgs {
    pub fn request(&self) -> Request {
        Request {
            archive: self.archive.clone(),
            subject_mesh: self.subject_mesh.clone(),
            phantom: self.phantom.map(|p| p.name().to_string()),
            data: self.data.clone(),
            subject_scale: self.subject_scale,
            up: self.up.name().to_string(),
            keep_position: self.keep_position,
            crop: self.crop,
            warp: self.warp,
            stations: self.stations,
            positions: self.positions,
            distance: self.distance,
            step: self.step,
            noise: self.noise,
            seed: self.seed,
            no_floor: self.no_floor,
            calibration_captures: self.calibration_captures,
            row_code: self.row_code,
            camera: self.camera,
        }
    }
}

/// `--camera WxH`: between 64x48 and 8192x8192 pixels.
fn parse_camera(s: &str) -> std::result::Result<(u32, u32), String> {
    let (w, h) = rangebody::pipeline::import::parse_size(s).map_err(|e| e.to_string())?;
    if !(64..=8192).contains(&w) || !(48..=8192).contains(&h) {
        return Err(format!(
            "{w}x{h}: expected a camera between 64x48 and 8192x8192 pixels"
        ));
    }
    Ok((w, h))
}

fn parse_warp(s: &str) -> std::result::Result<rangebody::phantom::warp::Warp, String> {
    s.parse()
}

/// `rangebody simulate`.
pub fn run(a: &SimulateArgs, q: bool) -> Result<()> {
    reported(a.json, "simulate", Some(&a.archive), q, |q| {
        let line = simulate::simulate(&a.request(), q)?;
        say(q, line);
        Ok(())
    })
}
