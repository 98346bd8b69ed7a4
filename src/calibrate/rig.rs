//! A station on a rotation stage, calibrated against a reference object with boards at
//! known poses (whose frame is the world):
//!
//! 1. every board found in any view (handheld or on the object) is one planar view for
//!    the camera + projector calibration ([`super::projector::calibrate_procam`]);
//! 2. at each stage position, the camera's pose in the world from the object's boards;
//! 3. the stage axis from those poses: the direction from the relative rotations, the
//!    point from `(I − R)·c = t`, the angle of every position; at least three positions
//!    with the object in view, at distinct angles;
//! 4. one Levenberg–Marquardt over both lenses, the camera→projector transform, the pose at
//!    the first position, the axis (direction, point), every other position's angle and
//!    every handheld board's pose, on the reprojection errors of all corners.

use super::lm;
use super::projector::{self, ProcamView};
use super::reference::ReferenceObject;
use super::zhang::{self, PlanarView};
use super::{CalibrateParams, CalibrationView, StationCalibration};
use crate::error::{Error, Result};
use crate::rig::{CodedAxes, Pose, Projector, Stage, Station};
use nalgebra::{Matrix3, Rotation3, Unit, Vector3};

/// One board found in one view.
struct Found {
    view: usize,
    /// Index into the object's boards, or None for a handheld board.
    board: Option<usize>,
    planar: ProcamView,
}

fn rotation(d: &Vector3<f64>, a: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Unit::new_normalize(*d), a).matrix()
}

/// The stage turn of angle `a` about the axis (direction `d` through `c`) applied to the
/// camera → world pose `w0`.
fn turned(w0: &Pose, d: &Vector3<f64>, c: &Vector3<f64>, a: f64) -> Pose {
    let r = rotation(d, a);
    Pose {
        r: r * w0.r,
        t: r * (w0.t - c) + c,
    }
}

fn inverse(p: &Pose) -> Pose {
    let rt = p.r.transpose();
    Pose {
        r: rt,
        t: -(rt * p.t),
    }
}

fn compose(a: &Pose, b: &Pose) -> Pose {
    Pose {
        r: a.r * b.r,
        t: a.r * b.t + a.t,
    }
}

/// A unit vector from two angles about a reference direction's orthonormal frame.
fn direction(base: &Vector3<f64>, p: &[f64]) -> Vector3<f64> {
    let e1 = base
        .cross(&if base.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        })
        .normalize();
    let e2 = base.cross(&e1);
    (base + e1 * p[0] + e2 * p[1]).normalize()
}

/// Calibrates one station from views of `reference` (handheld boards and the object at
/// several stage positions). `views[k]` was taken at stage position `positions[k]`.
pub fn calibrate_stage_station(
    name: &str,
    views: &[CalibrationView],
    positions: &[String],
    reference: &ReferenceObject,
    projector_size: (u32, u32),
    coded: CodedAxes,
    params: &CalibrateParams,
) -> Result<StationCalibration> {
    let mut sizes: Vec<(usize, usize)> =
        reference.boards.iter().map(|b| (b.cols, b.rows)).collect();
    let nb = sizes.len();
    sizes.extend(reference.handheld.iter().map(|b| (b.cols, b.rows)));
    let mut found = Vec::new();
    for (vi, v) in views.iter().enumerate() {
        let boards = super::corners::find_chessboards(&v.white, &sizes, &params.corners)
            .map_err(|e| Error::Param(format!("{}: {e}", v.name)))?;
        for (si, c) in boards {
            let (square, board) = if si < nb {
                (reference.boards[si].square, Some(si))
            } else {
                (reference.handheld[si - nb].square, None)
            };
            let object: Vec<[f64; 2]> = (0..c.rows)
                .flat_map(|j| (0..c.cols).map(move |i| [i as f64 * square, j as f64 * square]))
                .collect();
            let proj = projector::corners_in_projector(&v.codes, &c.points, params.window);
            found.push(Found {
                view: vi,
                board,
                planar: ProcamView {
                    board: PlanarView {
                        object,
                        image: c.points,
                    },
                    projector: proj,
                },
            });
        }
    }
    let err = |m: String| Error::Param(format!("station {name}: {m}"));
    if found.len() < 3 {
        return Err(err(format!(
            "only {} boards found in its {} calibration captures; at least 3 views of boards are needed",
            found.len(),
            views.len()
        )));
    }
    // 1. lenses and transform from all planar views
    let planars: Vec<ProcamView> = found.iter().map(|f| f.planar.clone()).collect();
    let pc = projector::calibrate_procam(
        &planars,
        projector_size,
        coded,
        params.camera_distortion,
        params.projector_distortion,
    )
    .map_err(err)?;
    // 2. camera → world per stage position, from the object's boards (first board seen)
    let mut pos_names: Vec<String> = Vec::new();
    for f in found.iter().filter(|f| f.board.is_some()) {
        let p = &positions[f.view];
        if !pos_names.contains(p) {
            pos_names.push(p.clone());
        }
    }
    pos_names.sort();
    if pos_names.len() < 3 {
        return Err(err(format!(
            "the reference object is found at {} stage position(s) ({}): the stage axis needs at least 3",
            pos_names.len(),
            pos_names.join(", ")
        )));
    }
    let mut w_at: Vec<Pose> = Vec::new();
    for p in &pos_names {
        let (k, f) = found
            .iter()
            .enumerate()
            .find(|(_, f)| f.board.is_some() && &positions[f.view] == p)
            .expect("listed");
        let b = &reference.boards[f.board.expect("object board")];
        // camera → world = board → world ∘ camera → board
        w_at.push(compose(&b.to_object(), &inverse(&pc.poses[k])));
    }
    // 3. stage axis from the relative motions M = W_p ∘ W_0⁻¹
    let w0 = w_at[0];
    let motions: Vec<Pose> = w_at.iter().map(|w| compose(w, &inverse(&w0))).collect();
    let mut axis = Vector3::zeros();
    for m in motions.iter().skip(1) {
        let aa = Rotation3::from_matrix_unchecked(m.r).scaled_axis();
        if aa.norm() < 0.5f64.to_radians() {
            return Err(err(format!(
                "stage positions {} and {} are less than 0.5° apart: they do not constrain the axis",
                pos_names[0],
                pos_names[motions.iter().position(|x| std::ptr::eq(x, m)).unwrap_or(0)]
            )));
        }
        let a = aa.normalize();
        axis += if a.dot(&axis) < 0.0 { -a } else { a };
    }
    let axis = axis.normalize();
    let angles0: Vec<f64> = motions
        .iter()
        .map(|m| {
            let aa = Rotation3::from_matrix_unchecked(m.r).scaled_axis();
            aa.dot(&axis)
        })
        .collect();
    // point: Σ (I − R)ᵀ(I − R) c = Σ (I − R)ᵀ t, plus the gauge c·d = C₀·d (nearest the camera)
    let mut ata = (axis * axis.transpose()) * 1.0;
    let mut atb = axis * axis.dot(&w0.t);
    for m in motions.iter().skip(1) {
        let a = Matrix3::identity() - m.r;
        ata += a.transpose() * a;
        atb += a.transpose() * m.t;
    }
    let c0 = ata
        .try_inverse()
        .map(|inv| inv * atb)
        .ok_or_else(|| err("the stage positions do not determine the axis point".into()))?;
    // 4. joint refinement
    // params: cam 9 | proj 9 | c2p 6 | w0 6 | axis dir 2 | axis point 2 | angles (n−1) | handheld poses 6 each
    let e1 = axis
        .cross(&if axis.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        })
        .normalize();
    let e2 = axis.cross(&e1);
    let handheld: Vec<usize> = (0..found.len())
        .filter(|&k| found[k].board.is_none())
        .collect();
    let mut p0: Vec<f64> = pc.camera.to_vec();
    p0.extend_from_slice(&pc.projector);
    p0.extend_from_slice(&zhang::pose_params(&pc.cam_to_proj));
    p0.extend_from_slice(&zhang::pose_params(&w0));
    p0.extend_from_slice(&[0.0, 0.0, 0.0, 0.0]);
    p0.extend(angles0.iter().skip(1));
    let na = pos_names.len() - 1;
    for &k in &handheld {
        p0.extend_from_slice(&zhang::pose_params(&pc.poses[k]));
    }
    let pos_index: Vec<Option<usize>> = found
        .iter()
        .map(|f| pos_names.iter().position(|p| p == &positions[f.view]))
        .collect();
    let unpack = |p: &[f64]| {
        let w0 = zhang::pose_from(&p[24..30]);
        let d = direction(&axis, &p[30..32]);
        let c = c0 + e1 * p[32] + e2 * p[33];
        (w0, d, c)
    };
    let f = |p: &[f64]| -> Vec<f64> {
        let (w0, d, c) = unpack(p);
        let (cl, pl) = (&p[0..9], &p[9..18]);
        let c2p = zhang::pose_from(&p[18..24]);
        let mut r = Vec::new();
        let mut hh = 0;
        for (k, fd) in found.iter().enumerate() {
            // board → camera
            let pose = match fd.board {
                Some(b) => {
                    let Some(pi) = pos_index[k] else { continue };
                    let a = if pi == 0 { 0.0 } else { p[34 + pi - 1] };
                    let w = turned(&w0, &d, &c, a);
                    compose(&inverse(&w), &reference.boards[b].to_object())
                }
                None => {
                    let o = 34 + na + 6 * hh;
                    hh += 1;
                    zhang::pose_from(&p[o..o + 6])
                }
            };
            for ((o, i), pj) in fd
                .planar
                .board
                .object
                .iter()
                .zip(&fd.planar.board.image)
                .zip(&fd.planar.projector)
            {
                let x = pose.apply(&Vector3::new(o[0], o[1], 0.0));
                let q = zhang::project(cl, &x);
                r.push(q.x - i[0]);
                r.push(q.y - i[1]);
                let qp = zhang::project(pl, &c2p.apply(&x));
                if let Some(u) = pj[0].filter(|_| coded.column) {
                    r.push(qp.x - u);
                }
                if let Some(v) = pj[1].filter(|_| coded.row) {
                    r.push(qp.y - v);
                }
            }
        }
        r
    };
    let mut free = vec![true; p0.len()];
    let dc = params.camera_distortion.free();
    free[4..9].copy_from_slice(&dc);
    free[13..18].copy_from_slice(&params.projector_distortion.free());
    if !coded.row {
        free[10] = false;
        free[12] = false;
        free[15] = false;
        free[16] = false;
    }
    let fit = lm::minimise(&p0, &free, 200, f);
    let p = &fit.params;
    let (w0, d, c) = unpack(p);
    let mut lens = [0.0; 9];
    lens.copy_from_slice(&p[0..9]);
    let mut plens = [0.0; 9];
    plens.copy_from_slice(&p[9..18]);
    let (w, h) = (views[0].white.width as u32, views[0].white.height as u32);
    let stage_positions: Vec<(String, f64)> = pos_names
        .iter()
        .enumerate()
        .map(|(i, n)| (n.clone(), if i == 0 { 0.0 } else { p[34 + i - 1] }))
        .collect();
    let station = Station {
        name: name.to_string(),
        camera: zhang::camera_of(&lens, w, h),
        projector: Projector {
            lens: zhang::camera_of(&plens, projector_size.0, projector_size.1),
            coded,
        },
        cam_to_proj: zhang::pose_from(&p[18..24]),
        station_to_world: w0,
        stage: Some(Stage {
            point: c,
            direction: d,
            positions: stage_positions.clone(),
        }),
    };
    station
        .check()
        .map_err(|e| err(format!("calibration gave an invalid station: {e}")))?;
    // residuals at the solution, overall and per view (camera px per corner, projector
    // px per coordinate)
    let res = f(p);
    let rms = (res.iter().map(|v| v * v).sum::<f64>() / res.len().max(1) as f64).sqrt();
    let mut per_view = vec![(0.0f64, 0usize, 0.0f64, 0usize); views.len()];
    {
        let mut at = 0;
        for fd in &found {
            for pj in &fd.planar.projector {
                let (dx, dy) = (res[at], res[at + 1]);
                at += 2;
                let e = &mut per_view[fd.view];
                e.0 += dx * dx + dy * dy;
                e.1 += 1;
                for present in [
                    pj[0].is_some() && coded.column,
                    pj[1].is_some() && coded.row,
                ] {
                    if present {
                        e.2 += res[at] * res[at];
                        e.3 += 1;
                        at += 1;
                    }
                }
            }
        }
    }
    let rms_of = |s: f64, n: usize| {
        if n == 0 {
            f64::NAN
        } else {
            (s / n as f64).sqrt()
        }
    };
    let report = serde_json::json!({
        "reference": reference.name,
        "boards_found": found.len(),
        "views": views.iter().enumerate().map(|(vi, v)| serde_json::json!({
            "capture": v.name,
            "stage_position": positions[vi],
            "boards": found.iter().filter(|f| f.view == vi).map(|f| match f.board {
                Some(b) => reference.boards[b].name.clone(),
                None => "handheld".to_string(),
            }).collect::<Vec<_>>(),
            "camera_rms_px": rms_of(per_view[vi].0, per_view[vi].1),
            "projector_rms_px": rms_of(per_view[vi].2, per_view[vi].3),
        })).collect::<Vec<_>>(),
        "rms_px": rms,
        "camera_rms_px": rms_of(per_view.iter().map(|v| v.0).sum(), per_view.iter().map(|v| v.1).sum()),
        "projector_rms_px": rms_of(per_view.iter().map(|v| v.2).sum(), per_view.iter().map(|v| v.3).sum()),
        "lens_only_camera_rms_px": pc.camera_rms,
        "lens_only_projector_rms_px": pc.projector_rms,
        "stage": {
            "direction": [d.x, d.y, d.z],
            "point": [c.x, c.y, c.z],
            "angles_deg": stage_positions.iter().map(|(n, a)| (n.clone(), a.to_degrees())).collect::<std::collections::BTreeMap<_, _>>(),
        },
    });
    Ok(StationCalibration { station, report })
}
