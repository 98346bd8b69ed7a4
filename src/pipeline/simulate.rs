//! `simulate`: the captures a ring of stations on tilting stages would record of a
//! subject (a phantom, or any mesh stood on the floor), with its truth and the designed
//! rig. A source: recorded, not re-run.

use crate::archive::Archive;
use crate::capture::FrameLayout;
use crate::error::{Error, Result};
use crate::import;
use std::path::PathBuf;

/// What to simulate (the options of `rangebody simulate`).
#[derive(Debug, Clone)]
pub struct Request {
    /// The archive (created when missing).
    pub archive: PathBuf,
    /// Any triangle mesh (.stl, .ply, .obj), in millimetres after scaling.
    pub subject_mesh: Option<PathBuf>,
    /// `vhf` (the default without a mesh) or `analytic`.
    pub phantom: Option<String>,
    /// The folder holding vhf-lower-limb/.
    pub data: Option<PathBuf>,
    pub subject_scale: f64,
    /// The mesh's up axis (x, y or z), turned to world z.
    pub up: String,
    /// Keep the mesh where it is instead of standing it on the floor at the origin.
    pub keep_position: bool,
    /// Cut the subject flat this far above its lowest point and close it by a cap, as a
    /// foot scanner delivers a scan (mm); the truth's anatomy stays whole.
    pub crop: Option<f64>,
    /// Reshape the phantom and its truth by one smooth map.
    pub warp: Option<crate::phantom::warp::Warp>,
    pub stations: usize,
    pub positions: usize,
    /// Camera distance from the subject's axis (mm).
    pub distance: f64,
    /// Degrees between stage positions.
    pub step: f64,
    /// Sensor noise σ (grey levels).
    pub noise: f64,
    pub seed: u64,
    pub no_floor: bool,
    pub calibration_captures: bool,
    pub row_code: bool,
    /// The cameras' image size (pixels).
    pub camera: (u32, u32),
}

/// `rangebody simulate`: a subject mesh in a ring of stations, rendered.
pub fn simulate(args: &Request, q: bool) -> Result<String> {
    use crate::capture::simulate::{render_with, PixelRays, Scene, SimParams};
    use crate::rig::{ring, RigDesign};
    if args.stations == 0 || args.positions == 0 {
        return Err(Error::Param(
            "--stations and --positions must be at least 1".into(),
        ));
    }
    let positive = |x: f64| x.is_finite() && x > 0.0;
    if !(positive(args.subject_scale) && args.distance > 0.0 && args.noise >= 0.0) {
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
            let data = args
                .data
                .clone()
                .or_else(crate::phantom::find_data_dir)
                .ok_or_else(|| {
                    Error::Param(
                    "cannot find the shared data (../shared/data/vhf-lower-limb); pass --data DIR"
                        .into(),
                )
                })?;
            let ph = crate::phantom::cache::vhf(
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
    if let Some(w) = &args.warp {
        let ph = phantom.as_mut().ok_or_else(|| {
            Error::Param(
                "--warp reshapes a phantom (its truth moves with it), not --subject-mesh".into(),
            )
        })?;
        crate::phantom::warp::warp_phantom(ph, w).map_err(Error::Param)?;
        mesh = ph.skin.clone();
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
    if let Some(c) = args.crop {
        if !(c > 0.0 && c.is_finite()) {
            return Err(Error::Param(format!(
                "--crop {c}: expected a height above the subject's lowest point, > 0 mm"
            )));
        }
        let whole = crate::geometry::crop::Mesh::from(&mesh);
        let cut = crate::geometry::crop::crop_above(&whole, lo[2] as f64 + c, true);
        mesh.points.positions = cut.vertices.iter().map(|p| p.map(|x| x as f32)).collect();
        mesh.points.normals = None;
        mesh.triangles = cut.triangles;
        hi[2] = hi[2].min(lo[2] + c as f32);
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
        let station = |si: usize| {
            let mut st = stations[si].clone();
            if args.row_code {
                st.projector.coded.row = true;
            }
            st
        };
        for si in 0..stations.len() {
            let st = station(si);
            a.write_station(&st, Some("rangebody simulate"))?;
            a.write_truth_station(&st)?;
        }
        // every capture in order: (station, capture name, stage position, scene, noise key,
        // calibration shot)
        let mut jobs: Vec<(usize, String, String, &Scene, u64, bool)> = Vec::new();
        for si in 0..stations.len() {
            for pi in 0..args.positions {
                let pos = format!("pos{pi}");
                jobs.push((si, pos.clone(), pos, &scene, (si * 1000 + pi) as u64, false));
            }
        }
        if let Some(plan) = &plan {
            for (k, shot) in plan.shots.iter().enumerate() {
                jobs.push((
                    shot.station,
                    shot.name.clone(),
                    shot.stage_position.clone(),
                    &plan.scenes[shot.scene],
                    (500_000 + k) as u64,
                    true,
                ));
            }
        }
        // a station's captures together: its pixel rays are computed once for them all
        jobs.sort_by_key(|j| j.0);
        let reference = plan
            .as_ref()
            .map(|p| serde_json::to_string(&p.reference).expect("json"));
        // one thread renders (on the pool) while this one writes the capture before
        // (HDF5 writes on one thread): a capture is rendered while its predecessor is stored
        std::thread::scope(|scope| -> Result<()> {
            let (tx, rx) = std::sync::mpsc::sync_channel(1);
            let jobs = &jobs;
            let renderer = scope.spawn(move || {
                let mut rays: Option<(usize, PixelRays)> = None;
                for (si, _, stage_position, scene, key, _) in jobs {
                    let st = station(*si).at_position(stage_position);
                    if rays.as_ref().is_none_or(|r| r.0 != *si) {
                        let fine = jobs.iter().any(|j| j.0 == *si && !j.3.boards.is_empty());
                        let clock = std::time::Instant::now();
                        rays = Some((*si, PixelRays::new(&st.camera, fine)));
                        log::debug!(
                            "simulate: {}'s pixel rays{} in {:.2} s",
                            st.name,
                            if fine {
                                " (with a 3 × 3 sub-pixel grid)"
                            } else {
                                ""
                            },
                            clock.elapsed().as_secs_f64()
                        );
                    }
                    let r = &rays.as_ref().expect("set above").1;
                    let cap = render_with(scene, &st, r, &layout, &params, *key);
                    let failed = cap.is_err();
                    if tx.send(cap).is_err() || failed {
                        break;
                    }
                }
            });
            for (si, name, stage_position, _, _, calibration) in jobs {
                let Ok(cap) = rx.recv() else { break };
                let cap = cap.map_err(Error::Param)?;
                let st = &stations[*si];
                let clock = std::time::Instant::now();
                a.write_capture(&st.name, name, &cap, "rangebody simulate")?;
                drop(cap);
                let group = format!("captures/{}/{name}", st.name);
                let what = if *calibration {
                    a.mark_calibration_capture(&st.name, name)?;
                    a.set_calibration_info(&st.name, name, stage_position, reference.as_deref())?;
                    let plan = plan.as_ref().expect("calibration shots come from the plan");
                    serde_json::json!({"calibration": plan.reference.name, "stage_position": stage_position, "rig": design, "render": params})
                } else {
                    serde_json::json!({"subject": source, "subject_scale": args.subject_scale, "up": args.up, "crop": args.crop, "warp": args.warp.map(|w| w.to_string()), "rig": design, "render": params, "floor": floor})
                };
                a.record_provenance("simulate", &group, what, &[], None)?;
                log::debug!(
                    "simulate: {group} written in {:.2} s",
                    clock.elapsed().as_secs_f64()
                );
                pb.inc(1);
            }
            drop(rx);
            renderer.join().expect("the renderer does not panic");
            Ok(())
        })?;
        // the truth and the designed rig are the simulator's outputs too
        let what = serde_json::json!({"subject": source, "subject_scale": args.subject_scale, "up": args.up, "crop": args.crop, "warp": args.warp.map(|w| w.to_string()), "rig": design, "floor": floor});
        a.record_provenance("simulate", "truth", what.clone(), &[], None)?;
        for st in &stations {
            a.record_provenance(
                "simulate",
                &format!("rig/stations/{}", st.name),
                what.clone(),
                &[],
                None,
            )?;
        }
        Ok(())
    })?;
    pb.finish_and_clear();
    Ok(format!(
        "simulated {total} captures of {} ({} triangles) into {}",
        source,
        mesh.triangles.len(),
        args.archive.display()
    ))
}
