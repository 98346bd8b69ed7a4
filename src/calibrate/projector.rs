//! Stripe-projector calibration (Moreno & Taubin 2012): the projector is a second,
//! inverse camera. Around each chessboard corner the decoded codes are a smooth function
//! of the camera pixel; a local fit of them, evaluated at the sub-pixel corner, gives the
//! corner's projector coordinate without ever decoding the corner itself (which lies on
//! a black/white edge). The projector is then a distorted pinhole; with a column-only
//! code only its first coordinate is observed, and the fit uses only that (the row
//! intrinsics are then not observable and are kept at their nominal values).
//!
//! Start: the camera calibration gives every corner in camera coordinates; a DLT of the
//! projector as a line camera (`u ~ P₁·X / P₃·X`) gives its pose and fx, cx (and, with
//! rows, fy, cy by linear least squares). Then one Levenberg–Marquardt over both
//! lenses, the board poses and the camera→projector transform, in pixels of each device.

use super::lm;
use super::zhang::{self, DistortionTerms, Lens, PlanarView};
use crate::rig::{CodedAxes, Pose};
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

/// Decoded projector coordinates per camera pixel of one view (`NaN` where not decoded).
#[derive(Debug, Clone, PartialEq)]
pub struct ProjectorCodes {
    pub width: usize,
    pub height: usize,
    /// Projector column (x) coordinate, pixels.
    pub column: Option<Vec<f32>>,
    /// Projector row (y) coordinate, pixels.
    pub row: Option<Vec<f32>>,
}

/// The local fit `u = (h₁x + h₂y + h₃) / (h₄x + h₅y + 1)` of one coordinate over the
/// valid pixels within `half` px of `c`, evaluated at `c` (a projective map of the plane
/// restricted to one coordinate; exact for a planar target without lens distortion).
/// Two passes: the second drops samples more than 3σ (≥ ½ px) off the first fit.
fn local_fit(codes: &[f32], w: usize, h: usize, c: [f64; 2], half: usize) -> Option<f64> {
    let (cx, cy) = (c[0].round() as isize, c[1].round() as isize);
    let hw = half as isize;
    let mut s = Vec::new();
    for y in (cy - hw).max(0)..=(cy + hw).min(h as isize - 1) {
        for x in (cx - hw).max(0)..=(cx + hw).min(w as isize - 1) {
            let u = codes[y as usize * w + x as usize];
            if u.is_finite() {
                // centred and scaled: conditioning, and the value at c is h₃
                s.push((
                    (x as f64 - c[0]) / half as f64,
                    (y as f64 - c[1]) / half as f64,
                    u as f64,
                ));
            }
        }
    }
    let area = (2 * half + 1).pow(2);
    if s.len() < area / 4 || s.len() < 20 {
        return None;
    }
    let solve = |s: &[(f64, f64, f64)]| -> Option<[f64; 5]> {
        let mut a = DMatrix::<f64>::zeros(s.len(), 5);
        let mut b = DVector::<f64>::zeros(s.len());
        for (k, &(x, y, u)) in s.iter().enumerate() {
            // u·(h₄x + h₅y + 1) = h₁x + h₂y + h₃
            a[(k, 0)] = x;
            a[(k, 1)] = y;
            a[(k, 2)] = 1.0;
            a[(k, 3)] = -u * x;
            a[(k, 4)] = -u * y;
            b[k] = u;
        }
        let sol = a.svd(true, true).solve(&b, 1e-12).ok()?;
        Some([sol[0], sol[1], sol[2], sol[3], sol[4]])
    };
    let eval =
        |p: &[f64; 5], x: f64, y: f64| (p[0] * x + p[1] * y + p[2]) / (p[3] * x + p[4] * y + 1.0);
    let p = solve(&s)?;
    let res: Vec<f64> = s
        .iter()
        .map(|&(x, y, u)| (eval(&p, x, y) - u).abs())
        .collect();
    let sigma = (res.iter().map(|r| r * r).sum::<f64>() / res.len() as f64).sqrt();
    let keep: Vec<(f64, f64, f64)> = s
        .iter()
        .zip(&res)
        .filter(|(_, &r)| r <= (3.0 * sigma).max(0.5))
        .map(|(q, _)| *q)
        .collect();
    if keep.len() < s.len() / 2 {
        return None;
    }
    let p = solve(&keep)?;
    let v = p[2];
    v.is_finite().then_some(v)
}

/// Each corner's projector coordinates `[column, row]` (None where the codes around it
/// do not allow a fit).
pub fn corners_in_projector(
    codes: &ProjectorCodes,
    corners: &[[f64; 2]],
    half_window: usize,
) -> Vec<[Option<f64>; 2]> {
    corners
        .iter()
        .map(|&c| {
            let f = |a: &Option<Vec<f32>>| {
                a.as_ref()
                    .and_then(|v| local_fit(v, codes.width, codes.height, c, half_window))
            };
            [f(&codes.column), f(&codes.row)]
        })
        .collect()
}

/// One view of the board by camera and projector.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcamView {
    pub board: PlanarView,
    /// Projector coordinates of each corner.
    pub projector: Vec<[Option<f64>; 2]>,
}

/// A calibrated camera + projector pair.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcamCalibration {
    pub camera: Lens,
    pub projector: Lens,
    /// Camera → projector (`Xp = R·Xc + T`).
    pub cam_to_proj: Pose,
    /// Board → camera, per view.
    pub poses: Vec<Pose>,
    /// RMS reprojection errors (px): camera, projector; and per view.
    pub camera_rms: f64,
    pub projector_rms: f64,
    pub view_rms: Vec<[f64; 2]>,
    /// Corners with a projector coordinate, per view.
    pub projector_corners: Vec<usize>,
}

/// Line-camera DLT: `u ~ (P₁·X) / (P₃·X)` from camera-frame points; returns
/// (fx, cx, cam→proj pose with its second row completing the rotation).
fn line_camera(points: &[Vector3<f64>], u: &[f64]) -> Option<(f64, f64, Pose)> {
    if points.len() < 8 {
        return None;
    }
    // normalise the points and u for conditioning
    let n = points.len() as f64;
    let mean = points.iter().sum::<Vector3<f64>>() / n;
    let scale = points.iter().map(|p| (p - mean).norm()).sum::<f64>() / n;
    let um = u.iter().sum::<f64>() / n;
    let us = u.iter().map(|v| (v - um).abs()).sum::<f64>() / n;
    let mut a = DMatrix::<f64>::zeros(points.len(), 8);
    for (k, (p, &uk)) in points.iter().zip(u).enumerate() {
        let q = (p - mean) / scale;
        let x = [q.x, q.y, q.z, 1.0];
        let un = (uk - um) / us.max(1e-12);
        for c in 0..4 {
            a[(k, c)] = x[c];
            a[(k, 4 + c)] = -un * x[c];
        }
    }
    let e = (a.transpose() * &a).symmetric_eigen();
    let v = e.eigenvectors.column(e.eigenvalues.imin()).into_owned();
    // undo the normalisations: u = um + us·(p1·X̃)/(p3·X̃), X̃ = ((X − mean)/scale, 1)
    let to_world = |r: [f64; 4]| -> [f64; 4] {
        let l = Vector3::new(r[0], r[1], r[2]) / scale;
        [l.x, l.y, l.z, r[3] - l.dot(&mean)]
    };
    let p1n = to_world([v[0], v[1], v[2], v[3]]);
    let p3 = to_world([v[4], v[5], v[6], v[7]]);
    let p1: Vec<f64> = (0..4).map(|c| us * p1n[c] + um * p3[c]).collect();
    let m3 = Vector3::new(p3[0], p3[1], p3[2]);
    let mut s = 1.0 / m3.norm();
    // points in front of the projector
    if points
        .iter()
        .filter(|p| (m3.dot(p) + p3[3]) * s > 0.0)
        .count()
        < points.len() / 2
    {
        s = -s;
    }
    let r3 = m3 * s;
    let t3 = p3[3] * s;
    let m1 = Vector3::new(p1[0], p1[1], p1[2]) * s;
    let cx = m1.dot(&r3);
    let f1 = m1 - r3 * cx;
    let fx = f1.norm();
    let r1 = f1 / fx;
    let t1 = (p1[3] * s - cx * t3) / fx;
    let r2 = r3.cross(&r1);
    let m = Matrix3::from_rows(&[r1.transpose(), r2.transpose(), r3.transpose()]);
    let svd = m.svd(true, true);
    let mut r = svd.u? * svd.v_t?;
    if r.determinant() < 0.0 {
        r = -r;
    }
    // t2 from the second row: unknown for a line camera; 0 until the row fit (if any)
    Some((
        fx,
        cx,
        Pose {
            r,
            t: Vector3::new(t1, 0.0, t3),
        },
    ))
}

/// Camera and projector reprojection residuals (px) of `views` for the parameters
/// `shared` = camera lens 9 | projector lens 9 | camera→projector 6 and one board pose
/// (6) per view in `poses`.
fn residuals(
    shared: &[f64],
    poses: &[f64],
    views: &[ProcamView],
    coded: CodedAxes,
) -> (Vec<f64>, Vec<f64>) {
    let (cl, pl) = (&shared[0..9], &shared[9..18]);
    let c2p = zhang::pose_from(&shared[18..24]);
    let (mut rc, mut rp) = (Vec::new(), Vec::new());
    for (v, view) in views.iter().enumerate() {
        let pose = zhang::pose_from(&poses[6 * v..6 * v + 6]);
        for ((o, i), pj) in view
            .board
            .object
            .iter()
            .zip(&view.board.image)
            .zip(&view.projector)
        {
            let x = pose.apply(&Vector3::new(o[0], o[1], 0.0));
            let q = zhang::project(cl, &x);
            rc.push(q.x - i[0]);
            rc.push(q.y - i[1]);
            let qp = zhang::project(pl, &c2p.apply(&x));
            if let Some(u) = pj[0].filter(|_| coded.column) {
                rp.push(qp.x - u);
            }
            if let Some(vv) = pj[1].filter(|_| coded.row) {
                rp.push(qp.y - vv);
            }
        }
    }
    (rc, rp)
}

/// Calibrates camera and projector together. `proj_size` is the projector's resolution;
/// `coded` which of its axes the views observe.
pub fn calibrate_procam(
    views: &[ProcamView],
    proj_size: (u32, u32),
    coded: CodedAxes,
    terms: DistortionTerms,
    projector_terms: DistortionTerms,
) -> Result<ProcamCalibration, String> {
    let boards: Vec<PlanarView> = views.iter().map(|v| v.board.clone()).collect();
    let cam = zhang::calibrate_camera(&boards, terms)?;
    // corners in camera coordinates with their projector coordinates
    let (mut xs, mut us, mut vs) = (Vec::new(), Vec::new(), Vec::new());
    for (view, pose) in views.iter().zip(&cam.poses) {
        for (o, pj) in view.board.object.iter().zip(&view.projector) {
            if let Some(u) = pj[0].filter(|_| coded.column) {
                let x = pose.apply(&Vector3::new(o[0], o[1], 0.0));
                xs.push(x);
                us.push(u);
                vs.push(pj[1].filter(|_| coded.row));
            }
        }
    }
    if !coded.column {
        return Err("projector calibration needs the column code".into());
    }
    let (fx, cx, mut pose) = line_camera(&xs, &us).ok_or(format!(
        "only {} corners have projector codes: the projector needs at least 8 over ≥ 2 board poses",
        xs.len()
    ))?;
    let (mut fy, mut cy) = (fx, proj_size.1 as f64 / 2.0);
    if coded.row {
        // v = fy·(r₂·X + t₂)/(r₃·X + t₃) + cy: linear in (fy, fy·t₂, cy)
        let rows: Vec<(Vector3<f64>, f64)> = xs
            .iter()
            .zip(&vs)
            .filter_map(|(x, v)| v.map(|v| (*x, v)))
            .collect();
        if rows.len() >= 8 {
            let mut a = DMatrix::<f64>::zeros(rows.len(), 3);
            let mut b = DVector::<f64>::zeros(rows.len());
            for (k, (x, v)) in rows.iter().enumerate() {
                let z = pose.r.row(2).dot(&x.transpose()) + pose.t.z;
                a[(k, 0)] = pose.r.row(1).dot(&x.transpose()) / z;
                a[(k, 1)] = 1.0 / z;
                a[(k, 2)] = 1.0;
                b[k] = *v;
            }
            if let Ok(s) = a.svd(true, true).solve(&b, 1e-12) {
                if s[0] > 1e-6 {
                    fy = s[0];
                    pose.t.y = s[1] / s[0];
                    cy = s[2];
                }
            }
        }
    }
    let proj0: Lens = [fx, fy, cx, cy, 0.0, 0.0, 0.0, 0.0, 0.0];
    // parameters: camera lens 9 | projector lens 9 | cam→proj 6 | board poses 6 each
    let mut p0 = cam.lens.to_vec();
    p0.extend_from_slice(&proj0);
    p0.extend_from_slice(&zhang::pose_params(&pose));
    for q in &cam.poses {
        p0.extend_from_slice(&zhang::pose_params(q));
    }
    let nv = views.len();
    let f = |p: &[f64]| {
        let (mut a, b) = residuals(&p[..24], &p[24..], views, coded);
        a.extend(b);
        a
    };
    let mut free = vec![true; p0.len()];
    free[4..9].copy_from_slice(&terms.free());
    // first the projector without distortion, its row intrinsics only when rows are coded
    free[13..18].fill(false);
    if !coded.row {
        free[10] = false; // fy
        free[12] = false; // cy
    }
    let fit = lm::minimise(&p0, &free, 100, f);
    free[13..18].copy_from_slice(&projector_terms.free());
    if !coded.row {
        // a column code sees x distortion only: radial terms, no tangential
        free[15] = false;
        free[16] = false;
    }
    let fit = lm::minimise(&fit.params, &free, 300, f);
    let p = fit.params;
    let per = if coded.row { 2.0 } else { 1.0 };
    let rms = |r: &[f64], per: f64| {
        (r.iter().map(|v| v * v).sum::<f64>() / (r.len() as f64 / per).max(1.0)).sqrt()
    };
    let (rc, rp) = residuals(&p[..24], &p[24..], views, coded);
    let view_rms = (0..nv)
        .map(|v| {
            let (a, b) = residuals(
                &p[..24],
                &p[24 + 6 * v..30 + 6 * v],
                &views[v..v + 1],
                coded,
            );
            [rms(&a, 2.0), rms(&b, per)]
        })
        .collect();
    let projector_corners = views
        .iter()
        .map(|v| v.projector.iter().filter(|q| q[0].is_some()).count())
        .collect();
    let mut camera: Lens = [0.0; 9];
    camera.copy_from_slice(&p[0..9]);
    let mut projector: Lens = [0.0; 9];
    projector.copy_from_slice(&p[9..18]);
    Ok(ProcamCalibration {
        camera,
        projector,
        cam_to_proj: zhang::pose_from(&p[18..24]),
        poses: (0..nv)
            .map(|v| zhang::pose_from(&p[24 + 6 * v..30 + 6 * v]))
            .collect(),
        camera_rms: rms(&rc, 2.0),
        projector_rms: rms(&rp, per),
        view_rms,
        projector_corners,
    })
}
