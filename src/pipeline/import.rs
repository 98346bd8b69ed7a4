//! The sources: data brought in from outside (captures, calibrations, range images,
//! meshes), each recorded with the file it came from and its checksum. Not re-run.

use crate::archive::Archive;
use crate::capture::FrameLayout;
use crate::error::{Error, Result};
use crate::import::{self, CalibrationOptions};
use crate::range::{RangeImage, TriangulateParams};
use crate::rig::{CodedAxes, Pose};
use std::path::Path;

/// Where imported range data or a mesh goes and how it is placed in the world.
#[derive(Debug, Clone, Copy)]
pub struct Placement<'a> {
    /// Millimetres per file unit.
    pub scale: f64,
    /// `tx,ty,tz,qx,qy,qz,qw` (world = scale·(R(q)ᵀ·v + t)); none: identity.
    pub pose: Option<&'a str>,
    /// Range data: the station and position it is filed under (default position: the
    /// file's stem).
    pub station: &'a str,
    pub position: Option<&'a str>,
}

impl Placement<'_> {
    /// The scale (positive) and the pose (identity without one).
    fn checked(&self) -> Result<(f64, Pose)> {
        check_scale(self.scale)?;
        Ok((self.scale, parse_pose(self.pose)?))
    }
}

fn file_sha256(path: &Path) -> Result<String> {
    use sha2::Digest;
    let bytes = std::fs::read(path).map_err(Error::io(path))?;
    Ok(sha2::Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

pub fn import_captures(
    archive: &Path,
    dir: &Path,
    station: &str,
    position: &str,
    layout: Option<&str>,
    calibration: bool,
    q: bool,
) -> Result<String> {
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
    let format = import::FrameFormat::of(&files[0]).map_or("?", |f| f.name());
    Archive::modify(archive, |a| {
        a.write_capture(station, position, &cap, &dir.display().to_string())?;
        if calibration {
            a.mark_calibration_capture(station, position)?;
        }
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
            serde_json::json!({"source": dir.display().to_string(), "format": format, "layout": cap.layout.name, "files": names}),
            &[],
            None,
        )
    })?;
    pb.finish_and_clear();
    Ok(format!(
        "imported {n} {format} frames of {cols}×{rows} ({}-bit) into /captures/{station}/{position}",
        cap.frames.bit_depth()
    ))
}

pub fn import_calibration(
    archive: &Path,
    file: &Path,
    station: &str,
    size: &str,
    coded: &str,
    world: &str,
) -> Result<String> {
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
            None,
        )
    })?;
    Ok(format!(
        "imported calibration {} as /rig/stations/{station}",
        file.display()
    ))
}

pub fn parse_size(s: &str) -> Result<(u32, u32)> {
    s.split_once('x')
        .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
        .filter(|&(w, h)| w > 0 && h > 0)
        .ok_or_else(|| Error::Param(format!("size '{s}': expected WIDTHxHEIGHT, e.g. 1024x768")))
}

/// `rangebody import range`: a foreign range image into /range/S/P (no station: it
/// fuses as points, without carving).
/// Stores range data from another tool as /range/STATION/POSITION, naming its file, with
/// the import's record.
fn write_foreign_range(
    archive: &Path,
    (station, position): (&str, &str),
    range: &RangeImage,
    file: &Path,
    stage: &str,
    record: serde_json::Value,
) -> Result<()> {
    Archive::modify(archive, |a| {
        a.write_range(station, position, range, &TriangulateParams::default())?;
        let gp = format!("range/{station}/{position}");
        a.set_str(&gp, "input", &file.display().to_string())?;
        a.record_provenance(stage, &gp, record, &[], None)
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
fn parse_pose(pose: Option<&str>) -> Result<Pose> {
    let Some(p) = pose else {
        return Ok(Pose::identity());
    };
    let v: Vec<f64> = p.split(',').filter_map(|x| x.trim().parse().ok()).collect();
    if v.len() != 7 || v.iter().any(|c| !c.is_finite()) {
        return Err(Error::Param(format!(
            "--pose {p}: expected tx,ty,tz,qx,qy,qz,qw"
        )));
    }
    Ok(import::stanford_pose(&v))
}

/// What `import mesh` makes of a file: `as_` truth, range or skin; for a skin its spring
/// `model` (net or cloth) and `spacing` (mm to remesh to, or `keep`); for a truth mesh its
/// `name` (default: the file's stem).
#[derive(Debug, Clone, Copy)]
pub struct MeshAs<'a> {
    pub as_: &'a str,
    pub model: &'a str,
    pub spacing: &'a str,
    pub name: Option<&'a str>,
}

/// `rangebody import mesh`: a foreign mesh or point cloud as /truth/NAME, /range/S/P or
/// /skin/net.
pub fn import_mesh(
    archive: &Path,
    file: &Path,
    what: &MeshAs,
    place: &Placement,
    q: bool,
) -> Result<String> {
    let MeshAs {
        as_,
        model,
        spacing,
        name,
    } = *what;
    let (scale, pose) = place.checked()?;
    let (station, position) = (place.station, place.position);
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
    let spacing: Option<f64> = match spacing {
        "keep" => None,
        s => Some(
            s.parse::<f64>()
                .ok()
                .filter(|x| *x > 0.0 && x.is_finite())
                .ok_or_else(|| {
                    Error::Param(format!(
                        "--spacing {s}: expected a positive length in mm, or keep"
                    ))
                })?,
        ),
    };
    let bar = crate::progress::spinner("import", q);
    bar.set_message(file.display().to_string());
    let mut m = import::read_points_or_mesh(file, as_ != "range")?;
    let identity = pose == Pose::identity() && scale == 1.0;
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
    let mut record = serde_json::json!({"source": file.display().to_string(), "sha256": sha, "scale": scale, "pose": {"r": pose.r.as_slice(), "t": pose.t.as_slice()}});
    if as_ == "skin" {
        record["spacing"] = spacing.map_or("keep".into(), serde_json::Value::from);
    }
    Ok(match as_ {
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
                a.record_provenance("import_mesh", &format!("truth/{name}"), record, &[], None)
            })?;
            bar.finish_and_clear();
            format!(
                "imported {} ({} vertices, {} triangles) as /truth/{name}",
                file.display(),
                m.points.positions.len(),
                m.triangles.len()
            )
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
            let range = RangeImage {
                points,
                valid,
                normals,
                axes_used: vec![],
            };
            let position = position.map(str::to_string).unwrap_or(stem);
            write_foreign_range(
                archive,
                (station, &position),
                &range,
                file,
                "import_mesh",
                record,
            )?;
            bar.finish_and_clear();
            format!(
                "imported {} ({n} points) to /range/{station}/{position} (a 1 × {n} grid)",
                file.display()
            )
        }
        _ => {
            let read = crate::geometry::crop::Mesh::from(&m);
            // remeshed, the file's normals no longer belong to its vertices
            let (mesh, normals, remeshed) = match spacing {
                None => (read, m.points.normals.as_deref(), String::new()),
                Some(h) => {
                    let sliver = |x: &crate::geometry::crop::Mesh| {
                        100.0 * crate::geometry::remesh::share_below(x, 20.0)
                    };
                    let before = sliver(&read);
                    let r = crate::geometry::remesh::isotropic(&read, h).map_err(|e| {
                        Error::bad_input(
                            file,
                            format!("not usable as a skin: {e} (--spacing keep takes its triangles as they are)"),
                        )
                    })?;
                    let note = format!(
                        "; remeshed to {h} mm from {} vertices and {} triangles ({before:.1}% of them with an angle under 20°, now {:.2}%)",
                        read.vertices.len(),
                        read.triangles.len(),
                        sliver(&r)
                    );
                    (r, None, note)
                }
            };
            let (net, dropped) =
                crate::skin::net_from_mesh(&mesh.vertices, normals, &mesh.triangles)
                    .map_err(|e| Error::bad_input(file, format!("not usable as a skin: {e}")))?;
            let params = crate::skin::SkinParams {
                spacing: net.spacing,
                model,
                ..Default::default()
            };
            Archive::modify(archive, |a| {
                a.write_skin(&net, &params, &file.display().to_string())?;
                a.record_provenance("import_mesh", "skin/net", record, &[], None)
            })?;
            let (two, other) = crate::geometry::edge_sharing(&net.faces);
            let cov = crate::geometry::crop::coverage(&crate::geometry::crop::Mesh {
                vertices: net.nodes.clone(),
                triangles: net.faces.clone(),
            });
            bar.finish_and_clear();
            format!(
                    "imported {} as /skin/net ({:?}): {} nodes{}, {} springs, {} faces ({:.2}% of edges shared by two faces), median edge {:.3} mm{remeshed}; it covers z {:.1} to {:.1} mm and ends {}",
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
                    net.spacing,
                    cov.bottom,
                    cov.top,
                    match cov.ends {
                        crate::geometry::crop::Top::Cap => "in a flat cap (cut there)",
                        crate::geometry::crop::Top::OpenRim => "in an open rim (cut there)",
                        crate::geometry::crop::Top::Closed => "where its surface closes",
                    }
                )
        }
    })
}

/// `conf`: a Stanford .conf naming the file's pose, instead of the placement's.
pub fn import_range(
    archive: &Path,
    file: &Path,
    place: &Placement,
    conf: Option<&Path>,
    q: bool,
) -> Result<String> {
    let name = file
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let (scale, given) = place.checked()?;
    let pose = match (conf, place.pose) {
        (Some(c), None) => import::stanford_conf_pose(c, &name)?,
        (None, _) => given,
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
    let range = RangeImage {
        points,
        valid,
        normals: None,
        axes_used: vec![],
    };
    let station = place.station;
    let position = place.position.map(str::to_string).unwrap_or_else(|| {
        file.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    });
    let sha = file_sha256(file)?;
    write_foreign_range(
        archive,
        (station, &position),
        &range,
        file,
        "import_range",
        serde_json::json!({"source": file.display().to_string(), "sha256": sha, "scale": scale, "pose": {"r": pose.r.as_slice(), "t": pose.t.as_slice()}}),
    )?;
    bar.finish_and_clear();
    Ok(format!(
        "imported {} ({} × {} grid, {n} points) to /range/{station}/{position}",
        file.display(),
        g.rows,
        g.cols
    ))
}
