//! Edge readers: capture folders (PNG, JPEG, TIFF frames) and OpenCV FileStorage calibrations.
//! These open files; the stages never do.

use crate::capture::{Capture, FrameLayout, Frames};
use crate::error::{Error, Result};
use crate::rig::{Camera, CodedAxes, Distortion, Pose, Projector, Station};
use nalgebra::{Matrix3, Vector3};
use ndarray::Array3;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Natural sort key: runs of digits compare as numbers.
fn natural_key(s: &str) -> Vec<(u8, u128, String)> {
    let mut out = Vec::new();
    let mut chars = s.chars().peekable();
    while let Some(&c) = chars.peek() {
        let mut run = String::new();
        let digit = c.is_ascii_digit();
        while let Some(&c) = chars.peek() {
            if c.is_ascii_digit() != digit {
                break;
            }
            run.push(c);
            chars.next();
        }
        if digit {
            out.push((0, run.parse().unwrap_or(u128::MAX), run));
        } else {
            out.push((1, 0, run));
        }
    }
    out
}

/// The image formats a capture folder may hold, as cameras write them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameFormat {
    /// PNG, 8- or 16-bit.
    Png,
    /// JPEG (baseline or progressive), 8-bit.
    Jpeg,
    /// TIFF, 8- or 16-bit integer samples.
    Tiff,
}

impl FrameFormat {
    /// The format a file's extension names, if it is a frame format.
    pub fn of(path: &Path) -> Option<Self> {
        let e = path.extension()?.to_str()?.to_ascii_lowercase();
        match e.as_str() {
            "png" => Some(Self::Png),
            "jpg" | "jpeg" => Some(Self::Jpeg),
            "tif" | "tiff" => Some(Self::Tiff),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Png => "PNG",
            Self::Jpeg => "JPEG",
            Self::Tiff => "TIFF",
        }
    }

    fn image_format(self) -> image::ImageFormat {
        match self {
            Self::Png => image::ImageFormat::Png,
            Self::Jpeg => image::ImageFormat::Jpeg,
            Self::Tiff => image::ImageFormat::Tiff,
        }
    }
}

/// The frames of a capture folder (PNG, JPEG or TIFF) in natural order (`frame_2.png`
/// before `frame_10.png`), and their one format. A folder mixing formats is refused,
/// naming a file of each: a capture is one camera's frames.
pub fn list_frames(dir: &Path) -> Result<(Vec<PathBuf>, FrameFormat)> {
    let md = std::fs::metadata(dir)
        .map_err(|e| Error::bad_input(dir, format!("capture folder cannot be read: {e}")))?;
    if !md.is_dir() {
        return Err(Error::bad_input(
            dir,
            "not a folder (expected a folder of PNG, JPEG or TIFF frames)",
        ));
    }
    let mut files: Vec<(PathBuf, FrameFormat)> = std::fs::read_dir(dir)
        .map_err(Error::io(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .filter_map(|p| FrameFormat::of(&p).map(|f| (p, f)))
        .collect();
    files.sort_by_key(|(p, _)| natural_key(&p.file_name().unwrap_or_default().to_string_lossy()));
    let Some((first, format)) = files.first().cloned() else {
        return Err(Error::bad_input(
            dir,
            "no PNG, JPEG or TIFF frames in the folder (.png, .jpg, .jpeg, .tif, .tiff)",
        ));
    };
    if let Some((other, f)) = files.iter().find(|(_, f)| *f != format) {
        let name = |p: &Path| {
            p.file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned()
        };
        return Err(Error::bad_input(
            dir,
            format!(
                "mixed frame formats: {} is {}, {} is {}; a capture folder holds one format",
                name(&first),
                format.name(),
                name(other),
                f.name()
            ),
        ));
    }
    Ok((files.into_iter().map(|(p, _)| p).collect(), format))
}

enum Frame {
    L8(u32, u32, Vec<u8>),
    L16(u32, u32, Vec<u16>),
}

fn read_frame(path: &Path, format: FrameFormat) -> Result<Frame> {
    let bytes = std::fs::read(path).map_err(Error::io(path))?;
    let img = image::load_from_memory_with_format(&bytes, format.image_format())
        .map_err(|e| Error::bad_input(path, format!("cannot decode {}: {e}", format.name())))?;
    let (w, h) = (img.width(), img.height());
    use image::DynamicImage as D;
    Ok(match img {
        D::ImageLuma8(b) => Frame::L8(w, h, b.into_raw()),
        D::ImageLuma16(b) => Frame::L16(w, h, b.into_raw()),
        D::ImageRgb16(_) | D::ImageRgba16(_) | D::ImageLumaA16(_) => {
            Frame::L16(w, h, img.to_luma16().into_raw())
        }
        D::ImageRgb32F(_) | D::ImageRgba32F(_) => {
            return Err(Error::bad_input(
                path,
                format!(
                    "{} with floating-point samples: frames are 8- or 16-bit integers",
                    format.name()
                ),
            ))
        }
        other => Frame::L8(w, h, other.to_luma8().into_raw()),
    })
}

/// Reads a folder of 8- or 16-bit frames, PNG, JPEG or TIFF (colour frames are converted
/// to luma), into a capture with the given layout. Checks count, one format, sizes and
/// bit depths.
pub fn read_capture_dir(dir: &Path, layout: FrameLayout) -> Result<(Capture, Vec<PathBuf>)> {
    layout
        .check()
        .map_err(|m| Error::Param(format!("layout '{}': {m}", layout.name)))?;
    let (files, format) = list_frames(dir)?;
    if files.len() != layout.frames {
        return Err(Error::bad_input(
            dir,
            format!(
                "{} {} frames, the layout '{}' needs {}",
                files.len(),
                format.name(),
                layout.name,
                layout.frames
            ),
        ));
    }
    let frames_read: Vec<Frame> = files
        .par_iter()
        .map(|f| read_frame(f, format))
        .collect::<Result<_>>()?;
    let dims = |p: &Frame| match p {
        Frame::L8(w, h, _) => (*w, *h, 8),
        Frame::L16(w, h, _) => (*w, *h, 16),
    };
    let (w0, h0, b0) = dims(&frames_read[0]);
    let first = files[0].file_name().unwrap_or_default().to_string_lossy();
    for (p, f) in frames_read.iter().zip(&files) {
        let (w, h, b) = dims(p);
        if (w, h) != (w0, h0) {
            return Err(Error::bad_input(
                f,
                format!("frame is {w}×{h}, the first frame ({first}) is {w0}×{h0}: all frames must have one size"),
            ));
        }
        if b != b0 {
            return Err(Error::bad_input(
                f,
                format!("frame has {b} bits, the first frame ({first}) has {b0}: all frames must have one depth"),
            ));
        }
    }
    let (n, rows, cols) = (frames_read.len(), h0 as usize, w0 as usize);
    let frames = if b0 == 8 {
        let mut v = Vec::with_capacity(n * rows * cols);
        for p in frames_read {
            if let Frame::L8(_, _, d) = p {
                v.extend_from_slice(&d);
            }
        }
        Frames::U8(Array3::from_shape_vec((n, rows, cols), v).expect("sizes checked"))
    } else {
        let mut v = Vec::with_capacity(n * rows * cols);
        for p in frames_read {
            if let Frame::L16(_, _, d) = p {
                v.extend_from_slice(&d);
            }
        }
        Frames::U16(Array3::from_shape_vec((n, rows, cols), v).expect("sizes checked"))
    };
    let cap = Capture { frames, layout };
    cap.check().map_err(|m| Error::bad_input(dir, m))?;
    Ok((cap, files))
}

/// Reads a layout described in a JSON file (the `FrameLayout` fields).
pub fn read_layout_file(path: &Path) -> Result<FrameLayout> {
    let s = std::fs::read_to_string(path).map_err(Error::io(path))?;
    let l: FrameLayout = serde_json::from_str(&s)
        .map_err(|e| Error::bad_input(path, format!("not a frame layout: {e}")))?;
    l.check().map_err(|m| Error::bad_input(path, m))?;
    Ok(l)
}

/// A value of an OpenCV FileStorage file.
#[derive(Debug, Clone, PartialEq)]
pub enum CvValue {
    Matrix {
        rows: usize,
        cols: usize,
        data: Vec<f64>,
    },
    Number(f64),
    Text(String),
}

fn parse_numbers(path: &Path, key: &str, s: &str) -> Result<Vec<f64>> {
    s.split(|c: char| c.is_whitespace() || c == ',' || c == '[' || c == ']')
        .filter(|t| !t.is_empty())
        .map(|t| {
            let t = t.trim_end_matches('.');
            let t = if t.is_empty() || t == "-" { "0" } else { t };
            match t.to_ascii_lowercase().as_str() {
                ".nan" | "nan" => Ok(f64::NAN),
                ".inf" | "inf" => Ok(f64::INFINITY),
                "-.inf" | "-inf" => Ok(f64::NEG_INFINITY),
                _ => t
                    .parse::<f64>()
                    .map_err(|_| Error::bad_input(path, format!("{key}: '{t}' is not a number"))),
            }
        })
        .collect()
}

fn matrix(path: &Path, key: &str, fields: &BTreeMap<String, String>) -> Result<CvValue> {
    let get = |f: &str| {
        fields
            .get(f)
            .ok_or_else(|| Error::bad_input(path, format!("{key}: matrix without '{f}'")))
    };
    let rows: usize = get("rows")?
        .trim()
        .parse()
        .map_err(|_| Error::bad_input(path, format!("{key}: bad rows")))?;
    let cols: usize = get("cols")?
        .trim()
        .parse()
        .map_err(|_| Error::bad_input(path, format!("{key}: bad cols")))?;
    let data = parse_numbers(path, key, get("data")?)?;
    if data.len() != rows * cols {
        return Err(Error::bad_input(
            path,
            format!("{key}: {rows}×{cols} matrix with {} values", data.len()),
        ));
    }
    Ok(CvValue::Matrix { rows, cols, data })
}

/// Parses an OpenCV FileStorage file (XML or YAML, top-level entries only).
pub fn read_opencv_storage(path: &Path) -> Result<BTreeMap<String, CvValue>> {
    let text = std::fs::read_to_string(path).map_err(Error::io(path))?;
    let t = text.trim_start();
    if t.starts_with("<?xml") || t.starts_with("<opencv_storage") {
        parse_cv_xml(path, &text)
    } else if t.starts_with("%YAML") || t.contains(": ") {
        parse_cv_yaml(path, &text)
    } else {
        Err(Error::bad_input(
            path,
            "not an OpenCV FileStorage file (XML or YAML)",
        ))
    }
}

fn parse_cv_xml(path: &Path, text: &str) -> Result<BTreeMap<String, CvValue>> {
    use quick_xml::events::Event;
    let mut r = quick_xml::Reader::from_str(text);
    let mut out = BTreeMap::new();
    let mut stack: Vec<String> = Vec::new();
    let mut is_matrix = false;
    let mut fields: BTreeMap<String, String> = BTreeMap::new();
    let mut text_buf = String::new();
    let bad = |e: String| Error::bad_input(path, format!("malformed XML: {e}"));
    loop {
        match r.read_event().map_err(|e| bad(e.to_string()))? {
            Event::Start(e) => {
                let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
                if stack.len() == 1 {
                    is_matrix = e
                        .try_get_attribute("type_id")
                        .ok()
                        .flatten()
                        .is_some_and(|a| a.value.as_ref() == b"opencv-matrix");
                    fields.clear();
                }
                stack.push(name);
                text_buf.clear();
            }
            Event::Text(t) => text_buf.push_str(&t.decode().map_err(|e| bad(e.to_string()))?),
            Event::End(_) => {
                let name = stack.pop().unwrap_or_default();
                match stack.len() {
                    2 => {
                        fields.insert(name, std::mem::take(&mut text_buf));
                    }
                    1 => {
                        let v = if is_matrix {
                            matrix(path, &name, &fields)?
                        } else {
                            let s = text_buf.trim().to_string();
                            match s.parse::<f64>() {
                                Ok(x) => CvValue::Number(x),
                                Err(_) => CvValue::Text(s),
                            }
                        };
                        out.insert(name, v);
                        text_buf.clear();
                    }
                    _ => {}
                }
            }
            Event::Eof => break,
            _ => {}
        }
    }
    if !stack.is_empty() {
        return Err(bad(format!("unclosed element <{}>", stack.last().unwrap())));
    }
    Ok(out)
}

fn parse_cv_yaml(path: &Path, text: &str) -> Result<BTreeMap<String, CvValue>> {
    let mut out = BTreeMap::new();
    let mut lines = text.lines().peekable();
    while let Some(line) = lines.next() {
        if line.starts_with('%')
            || line.starts_with("---")
            || line.trim().is_empty()
            || line.starts_with('#')
        {
            continue;
        }
        if line.starts_with(' ') {
            continue;
        }
        let Some((key, rest)) = line.split_once(':') else {
            return Err(Error::bad_input(
                path,
                format!("malformed YAML line '{line}'"),
            ));
        };
        let key = key.trim().to_string();
        let rest = rest.trim();
        if rest.starts_with("!!opencv-matrix") || rest.is_empty() {
            let mut fields = BTreeMap::new();
            while let Some(l) = lines.peek() {
                if !l.starts_with(' ') || l.trim().is_empty() {
                    break;
                }
                let l = lines.next().unwrap();
                if let Some((k, v)) = l.split_once(':') {
                    let mut v = v.trim().to_string();
                    if k.trim() == "data" {
                        while !v.contains(']') {
                            match lines.next() {
                                Some(more) => {
                                    v.push(' ');
                                    v.push_str(more.trim());
                                }
                                None => {
                                    return Err(Error::bad_input(
                                        path,
                                        format!("{key}: data without ']'"),
                                    ))
                                }
                            }
                        }
                    }
                    fields.insert(k.trim().to_string(), v);
                }
            }
            out.insert(key.clone(), matrix(path, &key, &fields)?);
        } else {
            let s = rest.trim_matches('"').to_string();
            out.insert(
                key,
                match s.parse::<f64>() {
                    Ok(x) => CvValue::Number(x),
                    Err(_) => CvValue::Text(s),
                },
            );
        }
    }
    Ok(out)
}

/// Options for reading a procam-calibration style file.
#[derive(Debug, Clone)]
pub struct CalibrationOptions {
    pub station: String,
    /// Projector resolution (not recorded in the file).
    pub projector_size: (u32, u32),
    pub coded: CodedAxes,
    pub station_to_world: Pose,
}

/// Reads a procam-calibration result (cam_int, cam_dist, proj_int, proj_dist, R under
/// `roration` (sic) or `rotation`, T under `translation`, img_shape) into a station.
pub fn read_procam_calibration(path: &Path, opt: &CalibrationOptions) -> Result<Station> {
    let m = read_opencv_storage(path)?;
    let get = |keys: &[&str], rows: usize, cols: usize| -> Result<Vec<f64>> {
        for k in keys {
            if let Some(v) = m.get(*k) {
                return match v {
                    CvValue::Matrix {
                        rows: r,
                        cols: c,
                        data,
                    } if r * c == rows * cols => Ok(data.clone()),
                    CvValue::Matrix {
                        rows: r, cols: c, ..
                    } => Err(Error::bad_input(
                        path,
                        format!("'{k}' is {r}×{c}, expected {rows}×{cols}"),
                    )),
                    _ => Err(Error::bad_input(path, format!("'{k}' is not a matrix"))),
                };
            }
        }
        Err(Error::bad_input(
            path,
            format!("no '{}' entry (expected a {rows}×{cols} matrix)", keys[0]),
        ))
    };
    let k3 = |v: Vec<f64>| Matrix3::from_row_slice(&v);
    let dist = |v: Vec<f64>| -> Result<Distortion> {
        let mut d = [0.0; 5];
        for (i, x) in v.iter().take(5).enumerate() {
            d[i] = *x;
        }
        Ok(Distortion(d))
    };
    let dist_of = |key: &str| -> Result<Vec<f64>> {
        match m.get(key) {
            Some(CvValue::Matrix { data, .. }) if (4..=5).contains(&data.len()) => Ok(data.clone()),
            Some(CvValue::Matrix { data, .. }) => Err(Error::bad_input(
                path,
                format!(
                    "'{key}' has {} coefficients, expected 4 or 5 (k1 k2 p1 p2 [k3])",
                    data.len()
                ),
            )),
            _ => Err(Error::bad_input(
                path,
                format!("no '{key}' entry (distortion k1 k2 p1 p2 k3)"),
            )),
        }
    };
    let shape = get(&["img_shape"], 2, 1)?;
    let (h, w) = (shape[0], shape[1]);
    if !(h.is_finite() && w.is_finite() && h >= 1.0 && w >= 1.0) {
        return Err(Error::bad_input(
            path,
            format!("img_shape {h} {w} is not an image size"),
        ));
    }
    let station = Station {
        name: opt.station.clone(),
        camera: Camera {
            k: k3(get(&["cam_int"], 3, 3)?),
            distortion: dist(dist_of("cam_dist")?)?,
            width: w as u32,
            height: h as u32,
        },
        projector: Projector {
            lens: Camera {
                k: k3(get(&["proj_int"], 3, 3)?),
                distortion: dist(dist_of("proj_dist")?)?,
                width: opt.projector_size.0,
                height: opt.projector_size.1,
            },
            coded: opt.coded,
        },
        cam_to_proj: Pose {
            r: k3(get(&["roration", "rotation", "R"], 3, 3)?),
            t: Vector3::from_column_slice(&get(&["translation", "T"], 3, 1)?),
        },
        station_to_world: opt.station_to_world,
        stage: None,
    };
    station.checked(path)
}

/// Reads a mesh from PLY, OBJ or STL (by extension); with `need_triangles` false a PLY
/// may be a bare point cloud (its normals kept).
pub fn read_points_or_mesh(path: &Path, need_triangles: bool) -> Result<converters::TriMesh> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if need_triangles || ext != "ply" {
        return read_mesh(path);
    }
    let m = converters::ply::read(path)?.to_trimesh();
    if m.points.positions.is_empty() {
        return Err(Error::bad_input(path, "the file has no vertices"));
    }
    Ok(m)
}

/// Reads a triangle mesh from PLY, OBJ or STL (by extension).
pub fn read_mesh(path: &Path) -> Result<converters::TriMesh> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let m = match ext.as_str() {
        "ply" => converters::ply::read(path)?.to_trimesh(),
        "obj" => converters::obj::read(path)?,
        "stl" => converters::stl::read(path)?,
        _ => return Err(Error::bad_input(path, "mesh files are .ply, .obj or .stl")),
    };
    if m.triangles.is_empty() {
        return Err(Error::bad_input(path, "the mesh has no triangles"));
    }
    if m.points.positions.iter().flatten().any(|c| !c.is_finite()) {
        return Err(Error::bad_input(path, "a vertex is NaN or infinite"));
    }
    Ok(m)
}

/// A range image from another scanner: its grid of points (the file's own frame and
/// units) with the pose and scale that place it in the world.
#[derive(Debug, Clone, PartialEq)]
pub struct ForeignRange {
    pub rows: usize,
    pub cols: usize,
    /// `rows × cols` entries: the point of each grid cell, if measured.
    pub cells: Vec<Option<[f64; 3]>>,
}

/// Reads a `range_grid` PLY (the Stanford 3D Scanning Repository's range images: ASCII,
/// `obj_info num_cols / num_rows`, `element vertex` x y z, `element range_grid` with a
/// list of 0 or 1 vertex indices per cell, row-major).
pub fn read_range_grid_ply(path: &Path) -> Result<ForeignRange> {
    let text = std::fs::read_to_string(path).map_err(Error::io(path))?;
    let bad = |m: String| Error::bad_input(path, m);
    let mut lines = text.lines();
    if lines.next().map(str::trim) != Some("ply") {
        return Err(bad("not a PLY file (no 'ply' magic)".into()));
    }
    let (mut cols, mut rows, mut nv, mut ng) = (None, None, None, None);
    let mut ascii = false;
    let mut in_vertex = false;
    let mut vertex_props = 0usize;
    for line in lines.by_ref() {
        let w: Vec<&str> = line.split_whitespace().collect();
        match w.as_slice() {
            ["format", "ascii", ..] => ascii = true,
            ["format", f, ..] => {
                return Err(bad(format!(
                    "format {f}: only ASCII range-grid PLYs are read"
                )))
            }
            ["obj_info", "num_cols", v] => cols = v.parse::<usize>().ok(),
            ["obj_info", "num_rows", v] => rows = v.parse::<usize>().ok(),
            ["element", "vertex", n] => {
                nv = n.parse::<usize>().ok();
                in_vertex = true;
            }
            ["element", "range_grid", n] => {
                ng = n.parse::<usize>().ok();
                in_vertex = false;
            }
            ["element", ..] => in_vertex = false,
            ["property", _, _] if in_vertex => vertex_props += 1,
            ["end_header"] => break,
            _ => {}
        }
    }
    let (Some(cols), Some(rows), Some(nv), Some(ng)) = (cols, rows, nv, ng) else {
        return Err(bad(
            "not a range-grid PLY: needs obj_info num_cols and num_rows, element vertex and element range_grid".into(),
        ));
    };
    if !ascii {
        return Err(bad("no format line".into()));
    }
    if rows.checked_mul(cols) != Some(ng) {
        return Err(bad(format!(
            "range_grid has {ng} cells, num_rows × num_cols = {rows} × {cols}"
        )));
    }
    // each vertex line takes at least 6 bytes ("0 0 0\n"), each cell 2 ("0\n"): a header
    // claiming more than the file can hold fails here, before anything is allocated
    let body = text.len() as u64;
    let need = (nv as u64)
        .saturating_mul(6)
        .saturating_add((ng as u64).saturating_mul(2));
    if need > body {
        return Err(bad(format!(
            "the header declares {nv} vertices and {ng} range_grid cells, needing at least {need} bytes; the file has {body}"
        )));
    }
    if vertex_props < 3 {
        return Err(bad("vertices need x y z".into()));
    }
    let mut verts = Vec::with_capacity(nv);
    for k in 0..nv {
        let line = lines
            .next()
            .ok_or_else(|| bad(format!("truncated: {k} of {nv} vertices")))?;
        let v: Vec<f64> = line
            .split_whitespace()
            .take(3)
            .filter_map(|x| x.parse().ok())
            .collect();
        if v.len() < 3 || v.iter().any(|c| !c.is_finite()) {
            return Err(bad(format!("vertex {k}: '{line}' is not three numbers")));
        }
        verts.push([v[0], v[1], v[2]]);
    }
    let mut cells = Vec::with_capacity(ng);
    for k in 0..ng {
        let line = lines
            .next()
            .ok_or_else(|| bad(format!("truncated: {k} of {ng} range_grid cells")))?;
        let v: Vec<usize> = line
            .split_whitespace()
            .filter_map(|x| x.parse().ok())
            .collect();
        match v.as_slice() {
            [0] => cells.push(None),
            [n, i, ..] if *n >= 1 => {
                let p = verts
                    .get(*i)
                    .ok_or_else(|| bad(format!("cell {k} names vertex {i} of {nv}")))?;
                cells.push(Some(*p));
            }
            _ => return Err(bad(format!("range_grid cell {k}: '{line}'"))),
        }
    }
    Ok(ForeignRange { rows, cols, cells })
}

/// A Stanford pose `tx ty tz qx qy qz qw` as the transform to the world: R(q)ᵀ·v + t.
pub fn stanford_pose(v: &[f64]) -> crate::rig::Pose {
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        v[6], v[3], v[4], v[5],
    ));
    crate::rig::Pose {
        r: q.to_rotation_matrix().matrix().transpose(),
        t: nalgebra::Vector3::new(v[0], v[1], v[2]),
    }
}

/// The pose of `file` in a Stanford `.conf` (`bmesh FILE tx ty tz qx qy qz qw`): world =
/// R(q)ᵀ·v + t (the quaternion's rotation inverted: measured to put every bunny scan on
/// bun_zipper.ply, see ../shared/data/README.md).
pub fn stanford_conf_pose(conf: &Path, file: &str) -> Result<crate::rig::Pose> {
    let text = std::fs::read_to_string(conf).map_err(Error::io(conf))?;
    for line in text.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        if w.len() == 9 && w[0] == "bmesh" && w[1] == file {
            let v: Vec<f64> = w[2..].iter().filter_map(|x| x.parse().ok()).collect();
            if v.len() != 7 || v.iter().any(|c| !c.is_finite()) {
                return Err(Error::bad_input(
                    conf,
                    format!("bmesh {file}: expected 7 numbers"),
                ));
            }
            return Ok(stanford_pose(&v));
        }
    }
    Err(Error::bad_input(conf, format!("no 'bmesh {file} …' line")))
}
