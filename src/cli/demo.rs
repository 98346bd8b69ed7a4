//! `demo`: everything end to end into demo/, through the same pipeline calls as the
//! commands, with a table of each step's seconds.

use super::{say, say_all};
use rangebody::archive::{self, Archive};
use rangebody::error::{Error, Result};
use rangebody::export::{self, ExportOptions};
use rangebody::pipeline::simulate::{simulate, Request};
use rangebody::pipeline::{self, import, Invocation, RunOptions};
use std::path::{Path, PathBuf};

/// Runs `run ARGS` on the archive, as the command line would.
fn stage(archive: &Path, args: &str, q: bool) -> Result<()> {
    let words: Vec<String> = ["run"]
        .into_iter()
        .chain(args.split_whitespace())
        .map(String::from)
        .collect();
    let inv = Invocation::from_command(&words).map_err(Error::Param)?;
    let ro = RunOptions {
        force: false,
        quiet: q,
        max_memory: None,
    };
    say_all(q, &pipeline::run(archive, &inv, ro)?);
    Ok(())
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
        None => rangebody::phantom::find_data_dir(),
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
            let line = import::import_captures(
                &arch,
                &board.join(format!("capture_{k}")),
                "station0",
                &format!("pos{k}"),
                None,
                true,
                q,
            )?;
            say(q, line);
        }
        Ok(())
    })?;
    steps.run("chessboard: decode", || stage(&arch, "decode", q))?;
    steps.run("chessboard: calibrate", || {
        stage(&arch, "calibrate --reference chessboard:9x7:75", q)
    })?;
    steps.run("chessboard: triangulate", || stage(&arch, "triangulate", q))?;
    steps.run("chessboard: validate, export", || {
        demo_chessboard_exports(out, &arch)
    })?;
    steps.run("chessboard: preview", || {
        super::show::preview(&arch, &out.join("preview_chessboard"), false, true)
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
            let line = simulate(
                &Request {
                    archive: ph.clone(),
                    subject_mesh: None,
                    phantom: Some(phantom.into()),
                    data: data.map(Path::to_path_buf),
                    subject_scale: 1.0,
                    up: "z".into(),
                    keep_position: false,
                    crop: None,
                    warp: None,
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
                },
                q,
            )?;
            say(q, line);
            Ok(())
        },
    )?;
    steps.run("phantom: decode", || stage(&ph, "decode", q))?;
    // the rig calibrated from its reference captures replaces the true one in /rig (the
    // truth stays in /truth/rig); the subject is measured with the calibrated rig
    steps.run("phantom: calibrate the rig", || stage(&ph, "calibrate", q))?;
    steps.run("phantom: triangulate", || {
        stage(&ph, "triangulate --position pos0 --position pos1", q)
    })?;
    steps.run("phantom: fuse at 1 mm", || stage(&ph, "fuse --voxel 1", q))?;
    steps.run("phantom: skin (cloth, 2 mm)", || {
        stage(&ph, "skin --spacing 2 --model cloth", q)
    })?;
    steps.run("phantom: fit the anatomy", || {
        stage(&ph, "fit --template vhf", q)
    })?;
    // the paper's figures 15 (ankle 20°, every toe joint 20°) and 16 (the ankle 20°, the
    // calf swelling)
    // (figures 15 and 16; and the toes alone, for the measurements in motion)
    for (pose, joints) in [
        ("fig15", "--joint ankle:20 --joint mtp:20"),
        ("fig16", "--joint ankle:20"),
        ("toes", "--joint mtp:20"),
    ] {
        steps.run(&format!("phantom: deform {pose}"), || {
            stage(&ph, &format!("deform --pose {pose} {joints} --steps 20"), q)
        })?;
    }
    steps.run("phantom: measure the foot", || {
        stage(&ph, "measure --pose toes --pose fig15", q)
    })?;
    steps.run("phantom: validate, export", || {
        demo_phantom_exports(out, &ph)
    })?;
    steps.run("phantom: pictures", || {
        let a = Archive::open(&ph)?;
        rangebody::preview::write_phantom_picture(&a, &out.join("phantom.png"))?;
        drop(a);
        rangebody::preview::picture(
            &ph,
            "fig15",
            &out.join("phantom_fig15.png"),
            "surface",
            true,
        )?;
        rangebody::preview::picture(
            &ph,
            "fig16",
            &out.join("phantom_fig16.png"),
            "anatomy",
            true,
        )?;
        rangebody::preview::picture(
            &ph,
            "rest",
            &out.join("phantom_measurements.png"),
            "measurements",
            true,
        )
    })?;
    steps.run("phantom: preview", || {
        super::show::preview(&ph, &out.join("preview"), false, true)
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
        ("poses/toes/steps", "phantom_toes_steps.pvd"),
        ("measurements", "phantom_measurements.json"),
        ("measurements", "phantom_measurements.csv"),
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
