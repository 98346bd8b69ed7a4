//! The template's skin carried onto a measured skin that may be partial and shaped unlike
//! it: landmarks, then an affine ICP on the covered part, then a thin-plate spline.
//!
//! 1. **Landmarks** ([`FootLandmarks::find`]): the sole plane is the lowest point's level;
//!    the foot's axis is the principal horizontal axis of the sole band (the skin within
//!    `min(40, 0.4 H)` mm of the floor, `H` the measured height up to 120 mm), pointing
//!    away from the leg (the band above `0.7 H`, which stands over the heel); the heel and
//!    the toe tip are the sole band's extremes along it. The same on the template skin.
//!    A user's `heel` and `toe` landmarks replace the found ones.
//! 2. **A similarity** from the template's landmarks to the measured ones (heel on heel,
//!    axis on axis, floor on floor, scale = the feet's length ratio) starts
//! 3. **a trimmed affine ICP** (point to surface) of the template's skin samples *that the
//!    scan covers*: samples mapped above the scan's top (less 3 mm) take no part, and no
//!    sample may match a point on the scan's cap.
//! 4. **A thin-plate spline** `f(x) = a₀ + A x − Σₖ wₖ |x − cₖ|` (the 3-D biharmonic
//!    kernel, with the sign that makes it conditionally positive definite) on control points `cₖ` (the covered samples, thinned to at most
//!    [`CONTROL_POINTS`]) then carries the residual: each of [`SCHEDULE`]'s rounds matches
//!    every control point both ways (its nearest measured point, and the mean of the
//!    measured samples nearest to it) and solves the smoothing spline
//!    `[K + λI  P; Pᵀ 0][w; a] = [y; 0]` with the round's stiffness `λ`, from nearly
//!    affine to nearly interpolating (a stiffness schedule, as non-rigid ICP has). The
//!    spline is defined in the whole volume, so it carries the interior: joints and bones.

use super::{centroid, SkinQuery};
use crate::geometry::vec3::{add, cross, dot, norm, scale, sub, unit};
use rayon::prelude::*;

/// At most this many thin-plate control points.
pub const CONTROL_POINTS: usize = 700;

/// The spline's stiffness per round (mm): nearly affine to nearly interpolating.
pub const SCHEDULE: [f64; 8] = [3000.0, 1500.0, 800.0, 400.0, 200.0, 100.0, 60.0, 40.0];

/// Where a foot is: see the module docs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootLandmarks {
    pub floor: f64,
    /// Horizontal unit vector, heel to toes.
    pub fwd: [f64; 3],
    pub heel: [f64; 3],
    pub toe: [f64; 3],
}

impl FootLandmarks {
    /// The landmarks of skin points `p` that reach up to `top` (mm).
    pub fn find(p: &[[f64; 3]], top: f64) -> Result<FootLandmarks, String> {
        let floor = p.iter().map(|q| q[2]).fold(f64::INFINITY, f64::min);
        let h = (top.min(floor + 120.0) - floor).max(1.0);
        let sole: Vec<[f64; 3]> = p
            .iter()
            .filter(|q| q[2] < floor + (0.4 * h).min(40.0))
            .copied()
            .collect();
        let leg: Vec<[f64; 3]> = p
            .iter()
            .filter(|q| q[2] > floor + 0.7 * h && q[2] < floor + h)
            .copied()
            .collect();
        if sole.len() < 20 || leg.len() < 5 {
            return Err(format!(
                "the skin has {} points within {:.0} mm of its lowest and {} above {:.0} mm: too little to find the foot's axis",
                sole.len(),
                (0.4 * h).min(40.0),
                leg.len(),
                0.7 * h
            ));
        }
        let c = centroid(&sole);
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        for q in &sole {
            let (x, y) = (q[0] - c[0], q[1] - c[1]);
            sxx += x * x;
            sxy += x * y;
            syy += y * y;
        }
        let th = 0.5 * (2.0 * sxy).atan2(sxx - syy);
        let mut fwd = [th.cos(), th.sin(), 0.0];
        let l = centroid(&leg);
        if dot(sub(c, l), fwd) < 0.0 {
            fwd = scale(fwd, -1.0);
        }
        let along = |q: &[f64; 3]| dot(*q, fwd);
        let heel = *sole
            .iter()
            .min_by(|a, b| along(a).total_cmp(&along(b)))
            .expect("sole");
        let toe = *sole
            .iter()
            .max_by(|a, b| along(a).total_cmp(&along(b)))
            .expect("sole");
        Ok(FootLandmarks {
            floor,
            fwd,
            heel,
            toe,
        })
    }

    /// With a user's `heel` and `toe` (either, both or none).
    pub fn with(mut self, heel: Option<[f64; 3]>, toe: Option<[f64; 3]>) -> FootLandmarks {
        if let Some(h) = heel {
            self.heel = h;
        }
        if let Some(t) = toe {
            self.toe = t;
        }
        if heel.is_some() || toe.is_some() {
            let d = sub(self.toe, self.heel);
            self.fwd = unit([d[0], d[1], 0.0]);
        }
        self
    }

    fn length(&self) -> f64 {
        dot(sub(self.toe, self.heel), self.fwd)
    }
}

/// An affine map: rows of [A | t].
pub type Affine = [[f64; 4]; 3];

pub fn apply(t: &Affine, p: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|r| t[r][0] * p[0] + t[r][1] * p[1] + t[r][2] * p[2] + t[r][3])
}

/// The similarity taking the template's landmarks onto the measured ones.
pub fn similarity(from: &FootLandmarks, to: &FootLandmarks) -> Affine {
    let s = to.length() / from.length().max(1.0);
    let (c, d) = (from.fwd, to.fwd);
    let ang = (c[0] * d[1] - c[1] * d[0]).atan2(c[0] * d[0] + c[1] * d[1]);
    let (co, si) = (ang.cos(), ang.sin());
    let r = [[co, -si, 0.0], [si, co, 0.0], [0.0, 0.0, 1.0]];
    // heel on heel in the plane, floor on floor
    let o_from = [from.heel[0], from.heel[1], from.floor];
    let o_to = [to.heel[0], to.heel[1], to.floor];
    let mut t = [[0.0; 4]; 3];
    for i in 0..3 {
        for j in 0..3 {
            t[i][j] = s * r[i][j];
        }
        t[i][3] = o_to[i] - (0..3).map(|j| s * r[i][j] * o_from[j]).sum::<f64>();
    }
    t
}

/// Least-squares affine map of `p` onto `q`.
pub fn affine(p: &[[f64; 3]], q: &[[f64; 3]]) -> Option<Affine> {
    let mut m = nalgebra::Matrix4::<f64>::zeros();
    let mut r = nalgebra::Matrix4x3::<f64>::zeros();
    for (a, b) in p.iter().zip(q) {
        let h = nalgebra::Vector4::new(a[0], a[1], a[2], 1.0);
        m += h * h.transpose();
        for c in 0..3 {
            for k in 0..4 {
                r[(k, c)] += h[k] * b[c];
            }
        }
    }
    let x = m.try_inverse()? * r;
    Some([0, 1, 2].map(|c| [x[(0, c)], x[(1, c)], x[(2, c)], x[(3, c)]]))
}

/// What the scan covers, for matching: below `top` and not on its cap.
#[derive(Debug, Clone, Copy)]
pub struct Covered {
    /// The scan's top (mm; infinite when the skin closes over its top).
    pub top: f64,
}

impl Covered {
    fn sample(&self, p: [f64; 3]) -> bool {
        p[2] < self.top - 3.0
    }
    fn target(&self, q: [f64; 3]) -> bool {
        q[2] < self.top - 1.0
    }
}

/// One round of matching: the template samples `p` (mapped to `x`) each to its nearest
/// measured point, trimmed at three times the median distance (at least 2 mm); returns
/// the kept pairs' indices and targets.
fn matches(x: &[[f64; 3]], skin: &SkinQuery, cov: &Covered) -> Vec<(usize, [f64; 3])> {
    let near: Vec<Option<([f64; 3], f64)>> = x
        .par_iter()
        .map(|p| {
            if !cov.sample(*p) {
                return None;
            }
            let (q, _) = skin.project(*p);
            cov.target(q).then(|| (q, norm(sub(q, *p))))
        })
        .collect();
    let mut d: Vec<f64> = near.iter().flatten().map(|x| x.1).collect();
    if d.is_empty() {
        return Vec::new();
    }
    d.sort_by(f64::total_cmp);
    let cut = (3.0 * d[d.len() / 2]).max(2.0);
    near.iter()
        .enumerate()
        .filter_map(|(i, n)| n.filter(|(_, dist)| *dist <= cut).map(|(q, _)| (i, q)))
        .collect()
}

/// Trimmed affine ICP from `t`, over the covered samples only.
pub fn affine_icp(
    template: &[[f64; 3]],
    skin: &SkinQuery,
    cov: &Covered,
    mut t: Affine,
    iterations: usize,
) -> Affine {
    for _ in 0..iterations {
        let moved: Vec<[f64; 3]> = template.iter().map(|p| apply(&t, *p)).collect();
        let m = matches(&moved, skin, cov);
        if m.len() < 20 {
            break;
        }
        let a: Vec<[f64; 3]> = m.iter().map(|(i, _)| template[*i]).collect();
        let b: Vec<[f64; 3]> = m.iter().map(|(_, q)| *q).collect();
        let Some(next) = affine(&a, &b) else { break };
        let change = (0..3)
            .map(|r| {
                (0..4)
                    .map(|c| (next[r][c] - t[r][c]).abs())
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        t = next;
        if change < 1e-6 {
            break;
        }
    }
    t
}

/// A thin-plate spline of space: `f(x) = a₀ + A x − Σₖ wₖ |x − cₖ|`.
#[derive(Debug, Clone, PartialEq)]
pub struct ThinPlate {
    pub centres: Vec<[f64; 3]>,
    pub weights: Vec<[f64; 3]>,
    /// Rows of [A | a₀].
    pub affine: Affine,
}

impl ThinPlate {
    /// The spline that is the affine map `t`.
    pub fn from_affine(t: Affine) -> ThinPlate {
        ThinPlate {
            centres: Vec::new(),
            weights: Vec::new(),
            affine: t,
        }
    }

    pub fn apply(&self, x: [f64; 3]) -> [f64; 3] {
        let mut y = apply(&self.affine, x);
        for (c, w) in self.centres.iter().zip(&self.weights) {
            let r = norm(sub(x, *c));
            for k in 0..3 {
                y[k] -= w[k] * r;
            }
        }
        y
    }

    /// A direction at `x` through the spline's Jacobian (unit).
    pub fn apply_dir(&self, x: [f64; 3], d: [f64; 3]) -> [f64; 3] {
        let h = 0.5;
        unit(sub(
            self.apply(add(x, scale(d, h))),
            self.apply(sub(x, scale(d, h))),
        ))
    }

    /// The smoothing spline through `c → y` with stiffness `lambda` (see the module docs).
    pub fn fit(c: &[[f64; 3]], y: &[[f64; 3]], lambda: f64) -> Option<ThinPlate> {
        let n = c.len();
        let m = n + 4;
        let mut a = nalgebra::DMatrix::<f64>::zeros(m, m);
        let mut b = nalgebra::DMatrix::<f64>::zeros(m, 3);
        for i in 0..n {
            for j in 0..n {
                a[(i, j)] = if i == j {
                    lambda
                } else {
                    -norm(sub(c[i], c[j]))
                };
            }
            let row = [1.0, c[i][0], c[i][1], c[i][2]];
            for k in 0..4 {
                a[(i, n + k)] = row[k];
                a[(n + k, i)] = row[k];
            }
            for k in 0..3 {
                b[(i, k)] = y[i][k];
            }
        }
        let x = a.lu().solve(&b)?;
        let weights = (0..n).map(|i| [x[(i, 0)], x[(i, 1)], x[(i, 2)]]).collect();
        let affine = [0, 1, 2].map(|k| [x[(n + 1, k)], x[(n + 2, k)], x[(n + 3, k)], x[(n, k)]]);
        Some(ThinPlate {
            centres: c.to_vec(),
            weights,
            affine,
        })
    }
}

/// The first of `p` in each cubic cell, the cell grown until at most `max` are left.
pub fn thin(p: &[[f64; 3]], mut cell: f64, max: usize) -> Vec<[f64; 3]> {
    loop {
        let mut seen = std::collections::HashSet::new();
        let v: Vec<[f64; 3]> = p
            .iter()
            .filter(|q| seen.insert(q.map(|c| (c / cell).floor() as i64)))
            .copied()
            .collect();
        if v.len() <= max {
            return v;
        }
        cell *= 1.15;
    }
}

/// The non-rigid stage (module docs, 4): from affine `t`, the template's covered control
/// points matched both ways to `measured` (the skin's samples, off its cap) under the
/// schedule's stiffnesses.
pub fn thin_plate(
    template: &[[f64; 3]],
    measured: &[[f64; 3]],
    skin: &SkinQuery,
    cov: &Covered,
    t: Affine,
) -> ThinPlate {
    let covered: Vec<[f64; 3]> = template
        .iter()
        .filter(|p| cov.sample(apply(&t, **p)))
        .copied()
        .collect();
    let c = thin(&covered, 8.0, CONTROL_POINTS);
    let measured: Vec<[f64; 3]> = measured
        .iter()
        .filter(|q| cov.target(**q))
        .copied()
        .collect();
    let mut f = ThinPlate::from_affine(t);
    if c.len() < 20 {
        return f;
    }
    for &lambda in &SCHEDULE {
        let x: Vec<[f64; 3]> = c.iter().map(|p| f.apply(*p)).collect();
        let fwd = matches(&x, skin, cov);
        // the reverse matches: each measured sample to its nearest control point
        let grid = crate::geometry::quality::Bins::new(x.iter().copied(), 20.0);
        let mut sum = vec![([0.0; 3], 0usize); x.len()];
        let nearest: Vec<Option<usize>> = measured
            .par_iter()
            .map(|q| grid.nearest(*q).map(|n| n.0))
            .collect();
        for (q, n) in measured.iter().zip(&nearest) {
            if let Some(i) = n {
                if norm(sub(*q, x[*i])) < 15.0 {
                    sum[*i].0 = add(sum[*i].0, *q);
                    sum[*i].1 += 1;
                }
            }
        }
        let mut y = x.clone();
        let mut have = vec![false; x.len()];
        for (i, q) in &fwd {
            y[*i] = *q;
            have[*i] = true;
        }
        for i in 0..x.len() {
            if sum[i].1 > 0 {
                let back = scale(sum[i].0, 1.0 / sum[i].1 as f64);
                y[i] = if have[i] {
                    scale(add(y[i], back), 0.5)
                } else {
                    back
                };
            }
        }
        match ThinPlate::fit(&c, &y, lambda) {
            Some(next) => f = next,
            None => break,
        }
    }
    f
}

/// Least-squares similarity (Umeyama): `y ≈ s R x + t`; returns it as an affine map.
pub fn similarity_fit(x: &[[f64; 3]], y: &[[f64; 3]]) -> Option<Affine> {
    if x.len() < 4 {
        return None;
    }
    let (cx, cy) = (centroid(x), centroid(y));
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    let mut vx = 0.0;
    for (a, b) in x.iter().zip(y) {
        let (da, db) = (sub(*a, cx), sub(*b, cy));
        vx += dot(da, da);
        m += nalgebra::Vector3::from(db) * nalgebra::Vector3::from(da).transpose();
    }
    let n = x.len() as f64;
    m /= n;
    vx /= n;
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut d = nalgebra::Matrix3::<f64>::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = u * d * vt;
    let s = (svd.singular_values.component_mul(&d.diagonal())).sum() / vx.max(1e-12);
    let t = nalgebra::Vector3::from(cy) - s * r * nalgebra::Vector3::from(cx);
    let _ = cross;
    Some([0, 1, 2].map(|i| [s * r[(i, 0)], s * r[(i, 1)], s * r[(i, 2)], t[i]]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thin_plate_interpolates_and_similarity_recovers() {
        // a bent grid: the spline at small stiffness passes near its targets
        let c: Vec<[f64; 3]> = (0..60)
            .map(|i| {
                let (a, b, k) = ((i % 5) as f64, ((i / 5) % 4) as f64, (i / 20) as f64);
                [a * 20.0, b * 20.0, k * 20.0]
            })
            .collect();
        let y: Vec<[f64; 3]> = c
            .iter()
            .map(|p| [p[0], p[1], p[2] + 0.002 * p[0] * p[0]])
            .collect();
        let f = ThinPlate::fit(&c, &y, 1e-6).unwrap();
        for (p, q) in c.iter().zip(&y) {
            assert!(norm(sub(f.apply(*p), *q)) < 1e-6);
        }
        // stiff: nearly the least-squares affine map
        let stiff = ThinPlate::fit(&c, &y, 1e9).unwrap();
        let a = affine(&c, &y).unwrap();
        for p in &c {
            assert!(norm(sub(stiff.apply(*p), apply(&a, *p))) < 0.05);
        }
        // a similarity: rotation about a tilted axis, scale 1.2, shift
        let (co, si) = (0.6f64, 0.8f64);
        let g = |p: [f64; 3]| {
            [
                1.2 * (co * p[0] - si * p[1]) + 5.0,
                1.2 * (si * p[0] + co * p[1]) - 3.0,
                1.2 * p[2] + 7.0,
            ]
        };
        let yy: Vec<[f64; 3]> = c.iter().map(|p| g(*p)).collect();
        let s = similarity_fit(&c, &yy).unwrap();
        for p in &c {
            assert!(norm(sub(apply(&s, *p), g(*p))) < 1e-9);
        }
    }
}
