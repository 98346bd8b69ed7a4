//! Triangulate: decoded space codes → 3-D points → range images.
//!
//! Each valid camera pixel gives an undistorted viewing ray; the decoded code gives the
//! projector coordinate of a stripe, whose surface (a plane bent by the projector's lens
//! distortion) is intersected with the ray by Newton's method on the ray parameter,
//! starting from the undistorted stripe plane. With both axes decoded, `axis=both` finds
//! the ray point whose projection into the projector best matches both codes (least
//! squares in projector pixels); `auto` uses the axis across the baseline, whose stripes
//! carry the depth (the other is ill conditioned).

use crate::capture::{Axis, FrameLayout};
use crate::decode::Decoded;
use crate::rig::{Camera, Station};
use nalgebra::{Vector2, Vector3};
use ndarray::{Array2, Array3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Which decoded axes triangulation uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AxisChoice {
    /// The axis across the baseline (largest component of the camera centre in projector
    /// coordinates), if decoded; otherwise the one decoded.
    Auto,
    Column,
    Row,
    /// Least squares over both axes.
    Both,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TriangulateParams {
    pub axis: AxisChoice,
    /// Points nearer the camera than this (mm, along its z axis) are rejected.
    pub min_depth: f64,
    /// Points farther than this (mm) are rejected.
    pub max_depth: f64,
    /// Normals from differences this many pixels apart; 0: no normals.
    #[serde(default = "default_normal_step")]
    pub normal_step: u32,
    /// Depth jumps: a difference longer than this (mm per pixel of step) gives no normal.
    #[serde(default = "default_normal_max_edge")]
    pub normal_max_edge: f64,
}

fn default_normal_step() -> u32 {
    2
}
fn default_normal_max_edge() -> f64 {
    5.0
}

impl Default for TriangulateParams {
    fn default() -> Self {
        TriangulateParams {
            axis: AxisChoice::Auto,
            min_depth: 1.0,
            max_depth: 1.0e5,
            normal_step: default_normal_step(),
            normal_max_edge: default_normal_max_edge(),
        }
    }
}

impl TriangulateParams {}

/// A range image: one 3-D point (world mm) per camera pixel, NaN where not valid.
#[derive(Debug, Clone, PartialEq)]
pub struct RangeImage {
    /// `[rows, cols, 3]`, world millimetres.
    pub points: Array3<f32>,
    /// `[rows, cols]`, 1 where a point was measured.
    pub valid: Array2<u8>,
    /// `[rows, cols, 3]`, unit normals facing the camera, NaN where not computable.
    pub normals: Option<Array3<f32>>,
    /// The axes used, for the record.
    pub axes_used: Vec<Axis>,
}

impl RangeImage {
    pub fn shape(&self) -> (usize, usize) {
        self.valid.dim()
    }
    pub fn count_valid(&self) -> usize {
        self.valid.iter().filter(|&&v| v != 0).count()
    }
    /// The valid points as a flat list, with their pixel (row, col).
    pub fn valid_points(&self) -> (Vec<[f32; 3]>, Vec<[u32; 2]>) {
        let (rows, cols) = self.shape();
        let mut pts = Vec::new();
        let mut px = Vec::new();
        for r in 0..rows {
            for c in 0..cols {
                if self.valid[(r, c)] != 0 {
                    pts.push([
                        self.points[(r, c, 0)],
                        self.points[(r, c, 1)],
                        self.points[(r, c, 2)],
                    ]);
                    px.push([r as u32, c as u32]);
                }
            }
        }
        (pts, px)
    }
}

/// Pixel coordinate along `axis` of a point in projector coordinates.
fn proj_coord(lens: &Camera, p: &Vector3<f64>) -> Vector2<f64> {
    lens.project(p)
}

/// Resolves `auto` for this station and decode.
pub fn resolve_axes(
    station: &Station,
    decoded: &Decoded,
    choice: AxisChoice,
) -> std::result::Result<Vec<Axis>, String> {
    let have = |a: Axis| decoded.axis(a).is_some();
    let want = match choice {
        AxisChoice::Column => vec![Axis::Column],
        AxisChoice::Row => vec![Axis::Row],
        AxisChoice::Both => vec![Axis::Column, Axis::Row],
        AxisChoice::Auto => {
            let t = station.cam_to_proj.t;
            let across = if t.y.abs() > t.x.abs() {
                Axis::Row
            } else {
                Axis::Column
            };
            if have(across) {
                vec![across]
            } else {
                let other = if across == Axis::Row {
                    Axis::Column
                } else {
                    Axis::Row
                };
                vec![other]
            }
        }
    };
    for &a in &want {
        if !have(a) {
            return Err(format!(
                "axis '{}' was not decoded for this capture",
                a.name()
            ));
        }
        let coded = if a == Axis::Column {
            station.projector.coded.column
        } else {
            station.projector.coded.row
        };
        if !coded {
            return Err(format!(
                "the projector of station {} does not code the {} axis",
                station.name,
                a.name()
            ));
        }
    }
    Ok(want)
}

/// Intersects the ray `t·d` (camera frame) with the stripe surfaces of the given
/// projector coordinates. Returns t.
fn solve_ray(station: &Station, d: &Vector3<f64>, targets: &[(Axis, f64)]) -> Option<f64> {
    let r = &station.cam_to_proj.r;
    let tr = &station.cam_to_proj.t;
    let lens = &station.projector.lens;
    let rd = r * d;
    // Start: the undistorted plane of the first (best conditioned) target.
    let (a0, s0) = targets[0];
    let k = &lens.k;
    let mut t = match a0 {
        Axis::Row => {
            let yn = (s0 - k[(1, 2)]) / k[(1, 1)];
            (yn * tr.z - tr.y) / (rd.y - yn * rd.z)
        }
        Axis::Column => {
            let xn = (s0 - k[(0, 2)]) / k[(0, 0)];
            (xn * tr.z - tr.x) / (rd.x - xn * rd.z)
        }
    };
    if !t.is_finite() || t <= 0.0 {
        return None;
    }
    let residuals = |t: f64| -> Option<[f64; 2]> {
        let p = rd * t + tr;
        if p.z <= 0.0 {
            return None;
        }
        let q = proj_coord(lens, &p);
        let mut out = [0.0; 2];
        for (i, &(a, s)) in targets.iter().enumerate() {
            out[i] = match a {
                Axis::Column => q.x - s,
                Axis::Row => q.y - s,
            };
        }
        Some(out)
    };
    let n = targets.len();
    for _ in 0..30 {
        let f = residuals(t)?;
        let h = (t * 1e-6).max(1e-9);
        let fp = residuals(t + h)?;
        let fm = residuals(t - h)?;
        let (mut jtj, mut jtr) = (0.0, 0.0);
        for i in 0..n {
            let j = (fp[i] - fm[i]) / (2.0 * h);
            jtj += j * j;
            jtr += j * f[i];
        }
        if jtj <= 0.0 || !jtj.is_finite() {
            return None;
        }
        let step = jtr / jtj;
        t -= step;
        if !t.is_finite() || t <= 0.0 {
            return None;
        }
        if step.abs() < 1e-9 * t.max(1.0) {
            break;
        }
    }
    // Accept only a true intersection (single axis) or a consistent fit (both).
    let f = residuals(t)?;
    let tol = if n == 1 { 1e-3 } else { 2.0 };
    if f[..n].iter().all(|v| v.abs() < tol) {
        Some(t)
    } else {
        None
    }
}

/// Triangulates one decoded capture.
pub fn triangulate(
    station: &Station,
    layout: &FrameLayout,
    decoded: &Decoded,
    params: &TriangulateParams,
) -> std::result::Result<RangeImage, String> {
    station.check()?;
    let axes = resolve_axes(station, decoded, params.axis)?;
    let (rows, cols) = decoded.shape();
    if (cols as u32, rows as u32) != (station.camera.width, station.camera.height) {
        return Err(format!(
            "decoded image is {cols}×{rows} pixels, station {}'s camera is {}×{}",
            station.name, station.camera.width, station.camera.height
        ));
    }
    let mut codes = Vec::new();
    for &a in &axes {
        let l = layout
            .axis(a)
            .ok_or_else(|| format!("layout has no {} axis", a.name()))?;
        codes.push((a, l, decoded.axis(a).expect("resolved")));
    }
    let world = station.station_to_world;
    let mut pts = vec![f32::NAN; rows * cols * 3];
    let mut valid = vec![0u8; rows * cols];
    pts.par_chunks_mut(cols * 3)
        .zip(valid.par_chunks_mut(cols))
        .enumerate()
        .for_each(|(r, (prow, vrow))| {
            let mut targets = Vec::with_capacity(2);
            for c in 0..cols {
                if codes.iter().any(|(_, _, ac)| ac.valid[(r, c)] == 0) {
                    continue;
                }
                targets.clear();
                for (a, l, ac) in &codes {
                    let code = match &ac.fine {
                        Some(f) => f[(r, c)] as f64,
                        None => ac.code[(r, c)] as f64,
                    };
                    targets.push((*a, l.projector_coordinate(code)));
                }
                let n = station.camera.normalize(c as f64, r as f64);
                let d = Vector3::new(n.x, n.y, 1.0);
                if let Some(t) = solve_ray(station, &d, &targets) {
                    if t >= params.min_depth && t <= params.max_depth {
                        let w = world.apply(&(d * t));
                        prow[3 * c] = w.x as f32;
                        prow[3 * c + 1] = w.y as f32;
                        prow[3 * c + 2] = w.z as f32;
                        vrow[c] = 1;
                    }
                }
            }
        });
    let mut r = RangeImage {
        points: Array3::from_shape_vec((rows, cols, 3), pts).expect("sizes"),
        valid: Array2::from_shape_vec((rows, cols), valid).expect("sizes"),
        normals: None,
        axes_used: axes,
    };
    if params.normal_step > 0 {
        let eye = world.t;
        r.normals = Some(normals(
            &r,
            params.normal_step as usize,
            params.normal_max_edge,
            [eye.x, eye.y, eye.z],
        ));
    }
    Ok(r)
}

/// Normals from the range image grid: the cross product of the central differences
/// `step` pixels apart along the columns and the rows (one-sided at holes and borders),
/// rejected across depth jumps (a difference longer than `max_edge` mm per pixel of step),
/// oriented towards `eye` (the camera centre).
pub fn normals(r: &RangeImage, step: usize, max_edge: f64, eye: [f64; 3]) -> Array3<f32> {
    let (rows, cols) = r.shape();
    let pts = r.points.as_slice().expect("standard layout");
    let valid = r.valid.as_slice().expect("standard layout");
    let at = |y: usize, x: usize| -> Option<Vector3<f64>> {
        let i = y * cols + x;
        (valid[i] != 0).then(|| {
            Vector3::new(
                pts[3 * i] as f64,
                pts[3 * i + 1] as f64,
                pts[3 * i + 2] as f64,
            )
        })
    };
    let mut out = vec![f32::NAN; rows * cols * 3];
    out.par_chunks_mut(cols * 3)
        .enumerate()
        .for_each(|(y, orow)| {
            for x in 0..cols {
                let Some(p) = at(y, x) else { continue };
                // difference along one axis: both sides if possible, else one side
                let diff = |a: Option<Vector3<f64>>,
                            b: Option<Vector3<f64>>,
                            span: f64|
                 -> Option<Vector3<f64>> {
                    let d = match (a, b) {
                        (Some(a), Some(b)) => (a - b, 2.0 * span),
                        (Some(a), None) => (a - p, span),
                        (None, Some(b)) => (p - b, span),
                        _ => return None,
                    };
                    (d.0.norm() <= max_edge * d.1).then_some(d.0)
                };
                let s = step as f64;
                let u = diff(
                    (x + step < cols).then(|| at(y, x + step)).flatten(),
                    (x >= step).then(|| at(y, x - step)).flatten(),
                    s,
                );
                let v = diff(
                    (y + step < rows).then(|| at(y + step, x)).flatten(),
                    (y >= step).then(|| at(y - step, x)).flatten(),
                    s,
                );
                let (Some(u), Some(v)) = (u, v) else { continue };
                let mut n = u.cross(&v);
                let len = n.norm();
                if len < 1e-12 {
                    continue;
                }
                n /= len;
                if n.dot(&(Vector3::new(eye[0], eye[1], eye[2]) - p)) < 0.0 {
                    n = -n;
                }
                orow[3 * x] = n.x as f32;
                orow[3 * x + 1] = n.y as f32;
                orow[3 * x + 2] = n.z as f32;
            }
        });
    Array3::from_shape_vec((rows, cols, 3), out).expect("sizes")
}
