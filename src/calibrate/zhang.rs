//! Camera calibration from views of a planar target (Zhang 2000): homographies by
//! normalised DLT, the closed-form intrinsics (zero skew), the poses from the
//! homographies, then Levenberg–Marquardt over K, the distortion k1 k2 p1 p2 k3 and the
//! poses. Also the pose of a known target seen by a calibrated camera (homography
//! initialisation + refinement) and the line-camera DLT used to start the projector.

use super::lm;
use crate::rig::{Camera, Distortion, Pose};
use nalgebra::{DMatrix, Matrix3, Rotation3, Vector2, Vector3};

/// Lens parameters in the order `fx fy cx cy k1 k2 p1 p2 k3`.
pub type Lens = [f64; 9];

pub fn lens_of(c: &Camera) -> Lens {
    let d = c.distortion.0;
    [
        c.k[(0, 0)],
        c.k[(1, 1)],
        c.k[(0, 2)],
        c.k[(1, 2)],
        d[0],
        d[1],
        d[2],
        d[3],
        d[4],
    ]
}

pub fn camera_of(l: &Lens, width: u32, height: u32) -> Camera {
    Camera {
        k: Matrix3::new(l[0], 0.0, l[2], 0.0, l[1], l[3], 0.0, 0.0, 1.0),
        distortion: Distortion([l[4], l[5], l[6], l[7], l[8]]),
        width,
        height,
    }
}

/// Projects a point given in the device frame (with distortion).
pub fn project(l: &[f64], p: &Vector3<f64>) -> Vector2<f64> {
    let d = Distortion([l[4], l[5], l[6], l[7], l[8]]).apply(Vector2::new(p.x / p.z, p.y / p.z));
    Vector2::new(l[0] * d.x + l[2], l[1] * d.y + l[3])
}

/// A pose as `[rx ry rz tx ty tz]` (rotation vector, radians; mm).
pub fn pose_params(p: &Pose) -> [f64; 6] {
    let r = Rotation3::from_matrix_unchecked(p.r).scaled_axis();
    [r.x, r.y, r.z, p.t.x, p.t.y, p.t.z]
}

pub fn pose_from(v: &[f64]) -> Pose {
    Pose {
        r: Rotation3::from_scaled_axis(Vector3::new(v[0], v[1], v[2])).into_inner(),
        t: Vector3::new(v[3], v[4], v[5]),
    }
}

/// Homography `H` with `image ~ H · (X, Y, 1)` by DLT on Hartley-normalised points.
pub fn homography(object: &[[f64; 2]], image: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    let n = object.len();
    if n < 4 || image.len() != n {
        return None;
    }
    let norm = |p: &[[f64; 2]]| {
        let (mx, my) = p.iter().fold((0.0, 0.0), |a, q| {
            (a.0 + q[0] / n as f64, a.1 + q[1] / n as f64)
        });
        let d = p
            .iter()
            .map(|q| ((q[0] - mx).powi(2) + (q[1] - my).powi(2)).sqrt())
            .sum::<f64>()
            / n as f64;
        let s = std::f64::consts::SQRT_2 / d.max(1e-12);
        Matrix3::new(s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0)
    };
    let (to, ti) = (norm(object), norm(image));
    let mut a = DMatrix::<f64>::zeros(2 * n, 9);
    for k in 0..n {
        let o = to * Vector3::new(object[k][0], object[k][1], 1.0);
        let i = ti * Vector3::new(image[k][0], image[k][1], 1.0);
        let (x, y, u, v) = (o.x, o.y, i.x, i.y);
        let r1 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r2 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for c in 0..9 {
            a[(2 * k, c)] = r1[c];
            a[(2 * k + 1, c)] = r2[c];
        }
    }
    let h = smallest_right_singular(&a)?;
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let h = ti.try_inverse()? * hn * to;
    Some(h / h[(2, 2)])
}

fn smallest_right_singular(a: &DMatrix<f64>) -> Option<Vec<f64>> {
    // eigenvector of AᵀA with the smallest eigenvalue (A has ≥ as many rows as columns)
    let ata = a.transpose() * a;
    let e = ata.symmetric_eigen();
    let (k, _) = e
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))?;
    Some(e.eigenvectors.column(k).iter().copied().collect())
}

/// Zhang's closed-form intrinsics (zero skew) from ≥ 2 homographies.
pub fn closed_form_k(hs: &[Matrix3<f64>]) -> Option<Matrix3<f64>> {
    let v = |h: &Matrix3<f64>, i: usize, j: usize| {
        let (hi, hj) = (h.column(i), h.column(j));
        [
            hi[0] * hj[0],
            hi[0] * hj[1] + hi[1] * hj[0],
            hi[1] * hj[1],
            hi[2] * hj[0] + hi[0] * hj[2],
            hi[2] * hj[1] + hi[1] * hj[2],
            hi[2] * hj[2],
        ]
    };
    let mut a = DMatrix::<f64>::zeros(2 * hs.len() + 1, 6);
    for (k, h) in hs.iter().enumerate() {
        let h = &(h / h.norm());
        let (v12, v11, v22) = (v(h, 0, 1), v(h, 0, 0), v(h, 1, 1));
        for c in 0..6 {
            a[(2 * k, c)] = v12[c];
            a[(2 * k + 1, c)] = v11[c] - v22[c];
        }
    }
    // zero skew, weighted like the other rows
    a[(2 * hs.len(), 1)] = a.rows(0, 2 * hs.len()).norm() / (2 * hs.len()) as f64;
    // a second (near-)null direction means the views do not fix B
    let e = (a.transpose() * &a).symmetric_eigen();
    let mut ev: Vec<f64> = e.eigenvalues.iter().copied().collect();
    ev.sort_by(|x, y| x.total_cmp(y));
    if ev[1] < 1e-9 * ev[5] {
        return None;
    }
    let b = smallest_right_singular(&a)?;
    let (b11, b12, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4], b[5]);
    let den = b11 * b22 - b12 * b12;
    let v0 = (b12 * b13 - b11 * b23) / den;
    let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    let alpha = (lambda / b11).sqrt();
    let beta = (lambda * b11 / den).sqrt();
    let u0 = -b13 * alpha * alpha / lambda;
    let k = Matrix3::new(alpha, 0.0, u0, 0.0, beta, v0, 0.0, 0.0, 1.0);
    k.iter()
        .all(|x| x.is_finite())
        .then_some(k)
        .filter(|k| k[(0, 0)] > 0.0 && k[(1, 1)] > 0.0)
}

/// The target's pose in the camera frame from its homography and K.
pub fn pose_from_homography(k: &Matrix3<f64>, h: &Matrix3<f64>) -> Option<Pose> {
    let a = k.try_inverse()? * h;
    let l = 1.0 / a.column(0).norm();
    let (mut r1, mut r2, mut t) = (a.column(0) * l, a.column(1) * l, a.column(2) * l);
    if t.z < 0.0 {
        r1 = -r1;
        r2 = -r2;
        t = -t;
    }
    let r3 = r1.cross(&r2);
    let m = Matrix3::from_columns(&[r1, r2, r3]);
    let svd = m.svd(true, true);
    let mut r = svd.u? * svd.v_t?;
    if r.determinant() < 0.0 {
        r = -r;
    }
    Some(Pose { r, t })
}

/// Which lens distortion terms are estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum DistortionTerms {
    None,
    K1,
    K1K2,
    K1K2P1P2,
    Full,
}

impl DistortionTerms {
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "none" => DistortionTerms::None,
            "k1" => DistortionTerms::K1,
            "k1k2" => DistortionTerms::K1K2,
            "k1k2p1p2" => DistortionTerms::K1K2P1P2,
            "full" | "k1k2p1p2k3" => DistortionTerms::Full,
            _ => return None,
        })
    }
    /// Free flags for `k1 k2 p1 p2 k3`.
    pub fn free(self) -> [bool; 5] {
        match self {
            DistortionTerms::None => [false; 5],
            DistortionTerms::K1 => [true, false, false, false, false],
            DistortionTerms::K1K2 => [true, true, false, false, false],
            DistortionTerms::K1K2P1P2 => [true, true, true, true, false],
            DistortionTerms::Full => [true; 5],
        }
    }
}

/// One view of a planar target: object points (target frame, z = 0, mm) and their pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanarView {
    pub object: Vec<[f64; 2]>,
    pub image: Vec<[f64; 2]>,
}

/// A calibrated camera and the target's pose in each view.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraCalibration {
    pub lens: Lens,
    pub poses: Vec<Pose>,
    /// RMS reprojection error over all views (px) and per view.
    pub rms: f64,
    pub view_rms: Vec<f64>,
}

/// Residuals of projecting each view's target points.
fn reprojection(lens: &[f64], poses: &[f64], views: &[PlanarView], out: &mut Vec<f64>) {
    for (v, view) in views.iter().enumerate() {
        let pose = pose_from(&poses[6 * v..6 * v + 6]);
        for (o, i) in view.object.iter().zip(&view.image) {
            let p = pose.apply(&Vector3::new(o[0], o[1], 0.0));
            let q = project(lens, &p);
            out.push(q.x - i[0]);
            out.push(q.y - i[1]);
        }
    }
}

pub(crate) fn view_rms(lens: &[f64], pose: &Pose, view: &PlanarView) -> f64 {
    let mut r = Vec::new();
    reprojection(lens, &pose_params(pose), std::slice::from_ref(view), &mut r);
    (r.iter().map(|v| v * v).sum::<f64>() / (r.len() / 2).max(1) as f64).sqrt()
}

/// Calibrates a camera from ≥ 2 views of a planar target (≥ 3 recommended).
pub fn calibrate_camera(
    views: &[PlanarView],
    terms: DistortionTerms,
) -> Result<CameraCalibration, String> {
    if views.len() < 2 {
        return Err(format!(
            "{} view(s) of the target: camera calibration needs at least 2 (3 or more recommended)",
            views.len()
        ));
    }
    let hs: Vec<Matrix3<f64>> = views
        .iter()
        .enumerate()
        .map(|(i, v)| homography(&v.object, &v.image).ok_or(format!("view {i}: no homography")))
        .collect::<Result<_, _>>()?;
    let k = closed_form_k(&hs).ok_or(
        "the views do not constrain the intrinsics (degenerate poses: the target must be seen \
         at different tilts, not only shifted or turned in its plane)",
    )?;
    let mut lens: Lens = [
        k[(0, 0)],
        k[(1, 1)],
        k[(0, 2)],
        k[(1, 2)],
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    ];
    let mut poses = Vec::new();
    for (i, h) in hs.iter().enumerate() {
        poses.extend(pose_params(
            &pose_from_homography(&k, h).ok_or(format!("view {i}: no pose from the homography"))?,
        ));
    }
    let np = 9 + poses.len();
    let pack = |l: &Lens, p: &[f64]| {
        let mut v = l.to_vec();
        v.extend_from_slice(p);
        v
    };
    let f = |p: &[f64]| {
        let mut r = Vec::new();
        reprojection(&p[..9], &p[9..], views, &mut r);
        r
    };
    // first without distortion, then radial, then the full model
    let mut free = vec![true; np];
    free[4..9].fill(false);
    let fit = lm::minimise(&pack(&lens, &poses), &free, 50, f);
    let d = terms.free();
    free[4] = d[0];
    free[5] = d[1];
    let fit = lm::minimise(&fit.params, &free, 50, f);
    free[4..9].copy_from_slice(&d);
    let fit = lm::minimise(&fit.params, &free, 200, f);
    lens.copy_from_slice(&fit.params[..9]);
    poses.copy_from_slice(&fit.params[9..]);
    if !(lens[0] > 0.0 && lens[1] > 0.0) || lens.iter().any(|v| !v.is_finite()) {
        return Err("camera calibration diverged".into());
    }
    let poses: Vec<Pose> = poses.chunks(6).map(pose_from).collect();
    let view_rms = views
        .iter()
        .zip(&poses)
        .map(|(v, p)| view_rms(&lens, p, v))
        .collect();
    Ok(CameraCalibration {
        lens,
        rms: fit.rms * std::f64::consts::SQRT_2,
        poses,
        view_rms,
    })
}

/// The pose of a planar target seen by a calibrated camera (target → camera).
pub fn target_pose(lens: &Lens, view: &PlanarView) -> Option<(Pose, f64)> {
    let cam = camera_of(lens, 1, 1);
    let undist: Vec<[f64; 2]> = view
        .image
        .iter()
        .map(|p| {
            let n = cam.normalize(p[0], p[1]);
            [n.x, n.y]
        })
        .collect();
    let h = homography(&view.object, &undist)?;
    let pose = pose_from_homography(&Matrix3::identity(), &h)?;
    let mut free = vec![true; 6];
    free.truncate(6);
    let fit = lm::minimise(&pose_params(&pose), &free, 100, |p| {
        let mut r = Vec::new();
        reprojection(lens, p, std::slice::from_ref(view), &mut r);
        r
    });
    let pose = pose_from(&fit.params);
    Some((pose, view_rms(lens, &pose, view)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn board() -> Vec<[f64; 2]> {
        (0..7)
            .flat_map(|j| (0..9).map(move |i| [i as f64 * 30.0, j as f64 * 30.0]))
            .collect()
    }

    /// The board as `lens` sees it at `pose` (rotation vector, translation).
    fn seen(lens: &Lens, pose: &[f64]) -> PlanarView {
        let pose = pose_from(pose);
        let object = board();
        let image = object
            .iter()
            .map(|o| {
                let q = project(lens, &pose.apply(&Vector3::new(o[0], o[1], 0.0)));
                [q.x, q.y]
            })
            .collect();
        PlanarView { object, image }
    }

    #[test]
    fn recovers_a_known_camera_from_synthetic_views() {
        let truth: Lens = [
            1400.0, 1390.0, 630.0, 500.0, -0.12, 0.08, 0.001, -0.0005, 0.0,
        ];
        let poses = [
            [0.3, -0.2, 0.05, -120.0, -90.0, 900.0],
            [-0.25, 0.3, -0.1, -100.0, -80.0, 1000.0],
            [0.1, 0.4, 0.2, -150.0, -60.0, 850.0],
            [-0.35, -0.25, 0.0, -90.0, -100.0, 950.0],
        ];
        let views: Vec<PlanarView> = poses.iter().map(|p| seen(&truth, p)).collect();
        let c = calibrate_camera(&views, DistortionTerms::K1K2P1P2).unwrap();
        assert!(c.rms < 1e-6, "rms {}", c.rms);
        for k in 0..4 {
            assert!((c.lens[k] - truth[k]).abs() < 1e-3, "{:?}", c.lens);
        }
        assert!((c.lens[4] - truth[4]).abs() < 1e-5);
        let e = calibrate_camera(&views[..1], DistortionTerms::K1K2P1P2).unwrap_err();
        assert!(e.contains("at least 2"), "{e}");
        // shifted copies of one pose do not constrain K
        let flat: Vec<PlanarView> = (0..3)
            .map(|k| {
                seen(
                    &truth,
                    &[0.0, 0.0, 0.0, -100.0 + 10.0 * k as f64, -80.0, 900.0],
                )
            })
            .collect();
        let e = calibrate_camera(&flat, DistortionTerms::K1K2P1P2).unwrap_err();
        assert!(e.contains("degenerate"), "{e}");
    }
}
