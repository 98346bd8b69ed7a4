//! Spline axes and generalized cylinders.
//!
//! A [`Spline`] is a centripetal Catmull–Rom curve through its control points (C¹, no
//! cusps or self-intersections within a segment, Yuksel et al. 2011), tabulated by arc
//! length so that `point(s)` takes `s` in millimetres along the curve. A
//! [`GeneralizedCylinder`] sweeps an elliptic section along such an axis: the section's
//! semi-axes and twist are interpolated linearly between keyed [`Section`]s, and the
//! section is carried by a rotation-minimising frame (double reflection, Wang et al. 2008),
//! so a straight axis gives an untwisted tube and a bent one does not spin.

use super::vec3::{add, cross, dot, norm, scale, sub, unit_recip as unit};
use crate::error::{Error, Result};

/// Samples per control-point segment in the arc-length table.
const PER_SEGMENT: usize = 64;

/// A centripetal Catmull–Rom spline through ≥ 2 points, parameterised by arc length.
#[derive(Debug, Clone, PartialEq)]
pub struct Spline {
    /// Arc-length table: positions and cumulative lengths (mm).
    pub(crate) samples: Vec<[f64; 3]>,
    lengths: Vec<f64>,
}

impl Spline {
    /// The spline through `points` (mm). The end tangents mirror the neighbouring chord.
    pub fn new(points: &[[f64; 3]]) -> Result<Spline> {
        check_control(points)?;
        let n = points.len();
        // phantom end points by reflection
        let p = |i: isize| -> [f64; 3] {
            if i < 0 {
                sub(scale(points[0], 2.0), points[1])
            } else if i as usize >= n {
                sub(scale(points[n - 1], 2.0), points[n - 2])
            } else {
                points[i as usize]
            }
        };
        let mut samples = Vec::with_capacity((n - 1) * PER_SEGMENT + 1);
        for seg in 0..n - 1 {
            let (p0, p1, p2, p3) = (
                p(seg as isize - 1),
                p(seg as isize),
                p(seg as isize + 1),
                p(seg as isize + 2),
            );
            // centripetal knots (α = ½)
            let t1 = norm(sub(p1, p0)).sqrt().max(1e-9);
            let t2 = t1 + norm(sub(p2, p1)).sqrt().max(1e-9);
            let t3 = t2 + norm(sub(p3, p2)).sqrt().max(1e-9);
            let lerp = |a: [f64; 3], b: [f64; 3], ta: f64, tb: f64, t: f64| {
                add(
                    scale(a, (tb - t) / (tb - ta)),
                    scale(b, (t - ta) / (tb - ta)),
                )
            };
            let last = if seg == n - 2 {
                PER_SEGMENT + 1
            } else {
                PER_SEGMENT
            };
            for k in 0..last {
                let t = t1 + (t2 - t1) * k as f64 / PER_SEGMENT as f64;
                let a1 = lerp(p0, p1, 0.0, t1, t);
                let a2 = lerp(p1, p2, t1, t2, t);
                let a3 = lerp(p2, p3, t2, t3, t);
                let b1 = lerp(a1, a2, 0.0, t2, t);
                let b2 = lerp(a2, a3, t1, t3, t);
                samples.push(lerp(b1, b2, t1, t2, t));
            }
        }
        Ok(Spline::tabulated(samples))
    }

    /// The natural cubic spline through `points` (C², zero curvature at both ends),
    /// parameterised by chord length, then tabulated by arc length like [`Spline::new`].
    pub fn natural(points: &[[f64; 3]]) -> Result<Spline> {
        check_control(points)?;
        let n = points.len();
        let mut t = vec![0.0];
        for w in points.windows(2) {
            t.push(t[t.len() - 1] + norm(sub(w[1], w[0])));
        }
        let m = natural_second_derivatives(&t, points);
        let mut samples = Vec::with_capacity((n - 1) * PER_SEGMENT + 1);
        for seg in 0..n - 1 {
            let last = if seg == n - 2 {
                PER_SEGMENT + 1
            } else {
                PER_SEGMENT
            };
            for k in 0..last {
                let u = t[seg] + (t[seg + 1] - t[seg]) * k as f64 / PER_SEGMENT as f64;
                samples.push(natural_eval(&t, points, &m, seg, u));
            }
        }
        Ok(Spline::tabulated(samples))
    }

    /// The arc-length table of a sampled curve.
    fn tabulated(samples: Vec<[f64; 3]>) -> Spline {
        let mut lengths = vec![0.0];
        for w in samples.windows(2) {
            let l = lengths.last().copied().unwrap_or(0.0) + norm(sub(w[1], w[0]));
            lengths.push(l);
        }
        Spline { samples, lengths }
    }

    /// Total arc length (mm).
    pub fn length(&self) -> f64 {
        self.lengths.last().copied().unwrap_or(0.0)
    }

    pub(crate) fn locate(&self, s: f64) -> (usize, f64) {
        let s = s.clamp(0.0, self.length());
        let i = match self.lengths.binary_search_by(|l| l.total_cmp(&s)) {
            Ok(i) => i.min(self.samples.len() - 2),
            Err(i) => i.saturating_sub(1).min(self.samples.len() - 2),
        };
        let span = (self.lengths[i + 1] - self.lengths[i]).max(1e-300);
        (i, ((s - self.lengths[i]) / span).clamp(0.0, 1.0))
    }

    /// The point `s` mm along the curve (clamped to its ends).
    pub fn point(&self, s: f64) -> [f64; 3] {
        let (i, f) = self.locate(s);
        add(
            scale(self.samples[i], 1.0 - f),
            scale(self.samples[i + 1], f),
        )
    }

    /// The unit tangent at `s`.
    pub fn tangent(&self, s: f64) -> [f64; 3] {
        let (i, _) = self.locate(s);
        unit(sub(self.samples[i + 1], self.samples[i]))
    }

    /// The arc length of the curve point nearest `q`, and its distance (mm).
    pub fn nearest(&self, q: [f64; 3]) -> (f64, f64) {
        let mut best = (0.0, f64::INFINITY);
        for (i, w) in self.samples.windows(2).enumerate() {
            let d = sub(w[1], w[0]);
            let l2 = dot(d, d).max(1e-300);
            let f = (dot(sub(q, w[0]), d) / l2).clamp(0.0, 1.0);
            let dist = norm(sub(q, add(w[0], scale(d, f))));
            if dist < best.1 {
                best = (
                    self.lengths[i] + f * (self.lengths[i + 1] - self.lengths[i]),
                    dist,
                );
            }
        }
        best
    }
}

/// Control points a spline can pass through: at least two, finite, consecutive ones apart.
fn check_control(points: &[[f64; 3]]) -> Result<()> {
    if points.len() < 2 || points.iter().flatten().any(|v| !v.is_finite()) {
        return Err(Error::Param(format!(
            "a spline needs at least two finite control points, got {}",
            points.len()
        )));
    }
    if points.windows(2).any(|w| norm(sub(w[1], w[0])) < 1e-9) {
        return Err(Error::Param(
            "a spline's consecutive control points must differ".into(),
        ));
    }
    Ok(())
}

/// Second derivatives of the natural cubic spline through `y` at knots `t` (tridiagonal
/// solve; zero at both ends), per coordinate.
pub(crate) fn natural_second_derivatives<const D: usize>(
    t: &[f64],
    y: &[[f64; D]],
) -> Vec<[f64; D]> {
    let n = t.len();
    let mut m = vec![[0.0; D]; n];
    if n < 3 {
        return m;
    }
    // Thomas algorithm on the interior knots
    let mut c = vec![0.0; n];
    let mut d = vec![[0.0; D]; n];
    for i in 1..n - 1 {
        let (h0, h1) = (t[i] - t[i - 1], t[i + 1] - t[i]);
        let (a, b, cc) = (h0, 2.0 * (h0 + h1), h1);
        let mut r = [0.0; D];
        for k in 0..D {
            r[k] = 6.0 * ((y[i + 1][k] - y[i][k]) / h1 - (y[i][k] - y[i - 1][k]) / h0);
        }
        let den = b - a * c[i - 1];
        c[i] = cc / den;
        for k in 0..D {
            d[i][k] = (r[k] - a * d[i - 1][k]) / den;
        }
    }
    for i in (1..n - 1).rev() {
        for k in 0..D {
            m[i][k] = d[i][k] - c[i] * m[i + 1][k];
        }
    }
    m
}

/// The natural spline's value on segment `seg` at parameter `u`.
pub(crate) fn natural_eval<const D: usize>(
    t: &[f64],
    y: &[[f64; D]],
    m: &[[f64; D]],
    seg: usize,
    u: f64,
) -> [f64; D] {
    let h = (t[seg + 1] - t[seg]).max(1e-300);
    let (a, b) = ((t[seg + 1] - u) / h, (u - t[seg]) / h);
    let mut out = [0.0; D];
    for k in 0..D {
        out[k] = a * y[seg][k]
            + b * y[seg + 1][k]
            + ((a * a * a - a) * m[seg][k] + (b * b * b - b) * m[seg + 1][k]) * h * h / 6.0;
    }
    out
}

/// Rotation-minimising first normals along a tabulated axis (double reflection, Wang et
/// al. 2008), starting from `up` made perpendicular to the start tangent.
pub(crate) fn rotation_minimising_normals(axis: &Spline, up: [f64; 3]) -> Vec<[f64; 3]> {
    let t0 = unit(sub(axis.samples[1], axis.samples[0]));
    let mut r = sub(up, scale(t0, dot(up, t0)));
    if norm(r) < 1e-6 {
        r = cross(
            t0,
            if t0[0].abs() < 0.9 {
                [1.0, 0.0, 0.0]
            } else {
                [0.0, 1.0, 0.0]
            },
        );
    }
    let mut r = unit(r);
    let ns = axis.samples.len();
    let tangent = |i: usize| {
        let (a, b) = if i + 1 < ns { (i, i + 1) } else { (i - 1, i) };
        unit(sub(axis.samples[b], axis.samples[a]))
    };
    let mut normals = Vec::with_capacity(ns);
    normals.push(r);
    for i in 0..ns - 1 {
        let (xi, xj) = (axis.samples[i], axis.samples[i + 1]);
        let (ti, tj) = (tangent(i), tangent(i + 1));
        let v1 = sub(xj, xi);
        let c1 = dot(v1, v1).max(1e-300);
        let rl = sub(r, scale(v1, 2.0 * dot(v1, r) / c1));
        let tl = sub(ti, scale(v1, 2.0 * dot(v1, ti) / c1));
        let v2 = sub(tj, tl);
        let c2 = dot(v2, v2);
        r = if c2 > 1e-300 {
            sub(rl, scale(v2, 2.0 * dot(v2, rl) / c2))
        } else {
            rl
        };
        r = unit(sub(r, scale(tj, dot(r, tj))));
        normals.push(r);
    }
    normals
}

/// The frame of a tabulated axis at arc length `s`: (origin, tangent, normal, binormal).
pub(crate) fn frame_at(
    axis: &Spline,
    normals: &[[f64; 3]],
    s: f64,
) -> ([f64; 3], [f64; 3], [f64; 3], [f64; 3]) {
    let (i, f) = axis.locate(s);
    let t = axis.tangent(s);
    let n = add(scale(normals[i], 1.0 - f), scale(normals[i + 1], f));
    let n = unit(sub(n, scale(t, dot(n, t))));
    (axis.point(s), t, n, cross(t, n))
}

/// An elliptic section of a generalized cylinder, keyed at `at` ∈ [0, 1] of the axis.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Section {
    pub at: f64,
    /// Semi-axis along the frame's first normal (mm).
    pub a: f64,
    /// Semi-axis along the second normal (mm).
    pub b: f64,
    /// Rotation of the ellipse about the axis from the frame (radians).
    pub twist: f64,
}

/// An elliptic section swept along a spline axis.
#[derive(Debug, Clone, PartialEq)]
pub struct GeneralizedCylinder {
    pub axis: Spline,
    sections: Vec<Section>,
    /// Rotation-minimising frame (first normal) at each arc-length sample.
    normals: Vec<[f64; 3]>,
}

impl GeneralizedCylinder {
    /// Sweeps `sections` (sorted by `at`, semi-axes > 0) along `axis`; the frame's first
    /// normal starts as `up` made perpendicular to the start tangent.
    pub fn new(
        axis: Spline,
        mut sections: Vec<Section>,
        up: [f64; 3],
    ) -> Result<GeneralizedCylinder> {
        if sections.is_empty()
            || sections
                .iter()
                .any(|s| !(s.a > 0.0 && s.b > 0.0 && s.at.is_finite() && s.twist.is_finite()))
        {
            return Err(Error::Param(
                "a generalized cylinder needs sections with positive semi-axes".into(),
            ));
        }
        sections.sort_by(|x, y| x.at.total_cmp(&y.at));
        let normals = rotation_minimising_normals(&axis, up);
        Ok(GeneralizedCylinder {
            axis,
            sections,
            normals,
        })
    }

    /// A straight cylinder from `from` to `to` with semi-axes varying linearly.
    pub fn straight(
        from: [f64; 3],
        to: [f64; 3],
        up: [f64; 3],
        a: (f64, f64),
        b: (f64, f64),
    ) -> Result<GeneralizedCylinder> {
        GeneralizedCylinder::new(
            Spline::new(&[from, to])?,
            vec![
                Section {
                    at: 0.0,
                    a: a.0,
                    b: b.0,
                    twist: 0.0,
                },
                Section {
                    at: 1.0,
                    a: a.1,
                    b: b.1,
                    twist: 0.0,
                },
            ],
            up,
        )
    }

    /// The section (a, b, twist) at fraction `f` of the axis.
    pub fn section(&self, f: f64) -> (f64, f64, f64) {
        let s = &self.sections;
        if f <= s[0].at {
            return (s[0].a, s[0].b, s[0].twist);
        }
        for w in s.windows(2) {
            if f <= w[1].at {
                let g = (f - w[0].at) / (w[1].at - w[0].at).max(1e-300);
                let l = |x: f64, y: f64| x + g * (y - x);
                return (
                    l(w[0].a, w[1].a),
                    l(w[0].b, w[1].b),
                    l(w[0].twist, w[1].twist),
                );
            }
        }
        let e = s[s.len() - 1];
        (e.a, e.b, e.twist)
    }

    /// Frame at arc length `s`: (origin, tangent, first normal, second normal).
    pub fn frame(&self, s: f64) -> ([f64; 3], [f64; 3], [f64; 3], [f64; 3]) {
        frame_at(&self.axis, &self.normals, s)
    }

    /// The surface point at arc length `s` and angle `phi` about the axis.
    pub fn surface_point(&self, s: f64, phi: f64) -> [f64; 3] {
        let (o, _, n, b) = self.frame(s);
        let (ra, rb, tw) = self.section(s / self.axis.length().max(1e-300));
        let (c, sn) = (phi.cos(), phi.sin());
        let (x, y) = (ra * c, rb * sn);
        let (ct, st) = (tw.cos(), tw.sin());
        let (x, y) = (ct * x - st * y, st * x + ct * y);
        add(o, add(scale(n, x), scale(b, y)))
    }

    /// Approximate signed distance (mm, negative inside) with flat caps: the section's
    /// normalised radius at the nearest axis point, scaled by its smaller semi-axis. Exact
    /// for a straight circular tube; a smooth, monotone field otherwise.
    pub fn sdf(&self, q: [f64; 3]) -> f64 {
        let len = self.axis.length();
        let (s, _) = self.axis.nearest(q);
        let (o, t, n, b) = self.frame(s);
        let d = sub(q, o);
        let along = dot(d, t);
        let (ra, rb, tw) = self.section(s / len.max(1e-300));
        let (x, y) = (dot(d, n), dot(d, b));
        let (ct, st) = (tw.cos(), tw.sin());
        let (x, y) = (ct * x + st * y, -st * x + ct * y);
        let r = ((x / ra).powi(2) + (y / rb).powi(2)).sqrt();
        let radial = (r - 1.0) * ra.min(rb);
        // along the axis: beyond a cap (> 0), or minus the distance to the nearer cap
        let da = if s <= 1e-9 && along < 0.0 {
            -along
        } else if s >= len - 1e-9 && along > 0.0 {
            along
        } else {
            -s.min(len - s)
        };
        radial.max(da).min(0.0) + (radial.max(0.0).powi(2) + da.max(0.0).powi(2)).sqrt()
    }

    /// A closed, outward-oriented triangle mesh: `rings` sections of `around` vertices
    /// and a centre vertex capping each end.
    pub fn mesh(&self, rings: usize, around: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let (rings, around) = (rings.max(2), around.max(3));
        let len = self.axis.length();
        let mut v: Vec<[f32; 3]> = Vec::with_capacity(rings * around + 2);
        for i in 0..rings {
            let s = len * i as f64 / (rings - 1) as f64;
            for j in 0..around {
                let phi = std::f64::consts::TAU * j as f64 / around as f64;
                v.push(self.surface_point(s, phi).map(|c| c as f32));
            }
        }
        let start = v.len() as u32;
        v.push(self.axis.point(0.0).map(|c| c as f32));
        v.push(self.axis.point(len).map(|c| c as f32));
        let id = |i: usize, j: usize| (i * around + j % around) as u32;
        let mut t = Vec::with_capacity(2 * rings * around);
        // (n, b, t) is right-handed, so increasing phi turns counter-clockwise seen from +t
        for i in 0..rings - 1 {
            for j in 0..around {
                t.push([id(i, j), id(i, j + 1), id(i + 1, j + 1)]);
                t.push([id(i, j), id(i + 1, j + 1), id(i + 1, j)]);
            }
        }
        for j in 0..around {
            t.push([start, id(0, j + 1), id(0, j)]);
            t.push([start + 1, id(rings - 1, j), id(rings - 1, j + 1)]);
        }
        (v, t)
    }

    /// Length of the axis (mm).
    pub fn length(&self) -> f64 {
        self.axis.length()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spline_interpolates_its_points_and_measures_arc_length() {
        let pts = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [20.0, 0.0, 0.0]];
        let s = Spline::new(&pts).unwrap();
        assert!((s.length() - 20.0).abs() < 1e-9);
        assert!(norm(sub(s.point(10.0), pts[1])) < 1e-9);
        // a quarter circle of radius 50 through 9 points: length π/2·50 within 0.1 %
        let q: Vec<[f64; 3]> = (0..9)
            .map(|i| {
                let a = std::f64::consts::FRAC_PI_2 * i as f64 / 8.0;
                [50.0 * a.cos(), 50.0 * a.sin(), 0.0]
            })
            .collect();
        let s = Spline::new(&q).unwrap();
        let l = std::f64::consts::FRAC_PI_2 * 50.0;
        assert!((s.length() - l).abs() / l < 1e-3, "{}", s.length());
        // (the first and last segments bend less: their end tangents are mirrored chords)
        for i in 0..=20 {
            let p = s.point(s.length() * i as f64 / 20.0);
            let tol = if (2..=18).contains(&i) { 0.05 } else { 0.4 };
            assert!((norm(p) - 50.0).abs() < tol, "{:?}", p);
        }
        let (at, d) = s.nearest([0.0, 60.0, 0.0]);
        assert!((at - l).abs() < 0.1 && (d - 10.0).abs() < 0.05);
        assert!(Spline::new(&[[0.0; 3]]).is_err());
        assert!(Spline::new(&[[0.0; 3], [0.0; 3]]).is_err());
    }

    #[test]
    fn cylinder_mesh_is_closed_outward_and_matches_the_ellipse() {
        let axis = Spline::new(&[[0.0, 0.0, 0.0], [0.0, 20.0, 50.0], [0.0, 0.0, 100.0]]).unwrap();
        let gc = GeneralizedCylinder::new(
            axis,
            vec![
                Section {
                    at: 0.0,
                    a: 10.0,
                    b: 6.0,
                    twist: 0.0,
                },
                Section {
                    at: 1.0,
                    a: 14.0,
                    b: 8.0,
                    twist: 0.5,
                },
            ],
            [1.0, 0.0, 0.0],
        )
        .unwrap();
        let (v, t) = gc.mesh(40, 32);
        assert!(crate::geometry::is_closed_manifold(&t));
        assert!(crate::geometry::volume(&v, &t) > 0.0, "outward");
        // every surface vertex is on the zero level of the field
        for p in v.iter().take(40 * 32) {
            let d = gc.sdf(p.map(|c| c as f64));
            assert!(d.abs() < 0.05, "sdf {d} at {p:?}");
        }
        // straight circular tube: exact distance
        let tube = GeneralizedCylinder::straight(
            [0.0; 3],
            [0.0, 0.0, 10.0],
            [1.0, 0.0, 0.0],
            (2.0, 2.0),
            (2.0, 2.0),
        )
        .unwrap();
        assert!((tube.sdf([5.0, 0.0, 5.0]) - 3.0).abs() < 1e-9);
        assert!((tube.sdf([0.0, 0.0, 13.0]) - 3.0).abs() < 1e-9);
        assert!((tube.sdf([1.0, 0.0, 5.0]) + 1.0).abs() < 1e-9);
        // volume of the straight tube vs π r² h (polygon discretisation, 64 sides)
        let (v, t) = tube.mesh(2, 64);
        let vol = crate::geometry::volume(&v, &t);
        let exact = std::f64::consts::PI * 4.0 * 10.0;
        assert!((vol - exact).abs() / exact < 0.005, "{vol} vs {exact}");
    }

    #[test]
    fn the_frame_does_not_spin_on_a_planar_bend() {
        let q: Vec<[f64; 3]> = (0..7)
            .map(|i| {
                let a = std::f64::consts::PI * i as f64 / 6.0;
                [80.0 * a.cos(), 80.0 * a.sin(), 0.0]
            })
            .collect();
        let gc = GeneralizedCylinder::new(
            Spline::new(&q).unwrap(),
            vec![Section {
                at: 0.0,
                a: 5.0,
                b: 5.0,
                twist: 0.0,
            }],
            [0.0, 0.0, 1.0],
        )
        .unwrap();
        // the binormal of a planar curve is constant: the RMF's normal stays along z
        for i in 0..=10 {
            let (_, _, n, _) = gc.frame(gc.length() * i as f64 / 10.0);
            assert!((n[2] - 1.0).abs() < 1e-6, "{n:?}");
        }
    }
}
