//! Generalized cylinders with discrete sweep sections, as the paper builds bones and
//! muscles: an axis that is a natural cubic spline through control points, and sections
//! keyed along it, each a closed contour in the axis's rotation-minimising frame (a
//! circle, an ellipse, or a sampled star-shaped contour). A section is stored as its
//! radius at `M` equally spaced angles about the axis; between sections each angle's
//! radius follows a natural cubic spline in arc length, and between angles a periodic
//! Catmull–Rom spline (so the surface is smooth about the axis too).
//! The ends are closed by flat caps.
//!
//! Nearest points, two ways: [`Sweep::nearest`] finds the nearest point of a dense mesh
//! (a BVH query) and refines it on the parametric surface by Gauss–Newton, so it lies on
//! the surface; [`Sweep::nearest_paper`] is the paper's: the nearest point on each discrete
//! section, a cubic spline through those points, and the nearest point on that curve.

use super::cylinder::{
    natural_eval, natural_second_derivatives, rotation_minimising_normals, Spline,
};
use super::vec3::{add, cross, dot, norm, scale, sub, unit_recip as unit};
use crate::error::{Error, Result};
use parry3d::query::PointQuery;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// A section's shape in its plane (mm), before it is sampled.
#[derive(Debug, Clone, PartialEq)]
pub enum Profile {
    Circle(f64),
    /// Semi-axes along the frame's normal and binormal, turned by `angle` (radians).
    Ellipse {
        a: f64,
        b: f64,
        angle: f64,
    },
    /// A closed polygon in (normal, binormal) coordinates about the axis point, star-shaped
    /// from it.
    Contour(Vec<[f64; 2]>),
}

impl Profile {
    /// The radius at `m` angles 2πj/m.
    pub fn radii(&self, m: usize) -> Vec<f64> {
        (0..m)
            .map(|j| {
                let phi = 2.0 * PI * j as f64 / m as f64;
                match self {
                    Profile::Circle(r) => *r,
                    Profile::Ellipse { a, b, angle } => {
                        let p = phi - angle;
                        a * b / ((b * p.cos()).powi(2) + (a * p.sin()).powi(2)).sqrt()
                    }
                    Profile::Contour(c) => ray_polygon(c, phi),
                }
            })
            .collect()
    }
}

/// The farthest crossing of the ray from the origin at angle `phi` with a polygon.
fn ray_polygon(c: &[[f64; 2]], phi: f64) -> f64 {
    let d = [phi.cos(), phi.sin()];
    let mut best: f64 = 0.0;
    for i in 0..c.len() {
        let (a, b) = (c[i], c[(i + 1) % c.len()]);
        let e = [b[0] - a[0], b[1] - a[1]];
        let den = d[0] * e[1] - d[1] * e[0];
        if den.abs() < 1e-15 {
            continue;
        }
        let t = (a[0] * e[1] - a[1] * e[0]) / den;
        let u = (a[0] * d[1] - a[1] * d[0]) / den;
        if t > 0.0 && (-1e-12..=1.0 + 1e-12).contains(&u) {
            best = best.max(t);
        }
    }
    best
}

/// One keyed section: its arc length along the axis and its radii at the sweep's angles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepSection {
    pub s: f64,
    pub radii: Vec<f64>,
}

/// The rays [`Sweep::contains`] confirms an "inside" by: unit, off every axis and diagonal
/// (so that a ray seldom grazes a ring's edge).
const RAY_DIRECTIONS: [[f64; 3]; 3] = [
    [0.816_496_6, 0.408_248_3, 0.408_248_3],
    [-0.267_261_2, 0.534_522_5, 0.801_783_7],
    [0.301_511_3, -0.904_534_0, 0.301_511_3],
];

/// A sweep's cross-section at one arc length ([`Sweep::cross_section`]).
#[derive(Debug, Clone, PartialEq)]
pub struct CrossSection {
    o: [f64; 3],
    n: [f64; 3],
    b: [f64; 3],
    radii: Vec<f64>,
}

impl CrossSection {
    /// The surface point at angle `phi`: [`Sweep::surface_point`] at this arc length.
    pub fn point(&self, phi: f64) -> [f64; 3] {
        let r = around(self.radii.len(), phi, |j| self.radii[j]);
        let (o, n, b) = (self.o, self.n, self.b);
        add(o, add(scale(n, r * phi.cos()), scale(b, r * phi.sin())))
    }
}

/// The radius at angle `phi` from the radii `r(j)` at the `m` angles 2πj/m: a periodic
/// Catmull–Rom across the angles (C¹ about the axis), at least 1 µm.
fn around(m: usize, phi: f64, r: impl Fn(usize) -> f64) -> f64 {
    let x = phi.rem_euclid(2.0 * PI) / (2.0 * PI) * m as f64;
    let j = (x.floor() as usize) % m;
    let f = x - x.floor();
    let r = |k: isize| r((j as isize + k).rem_euclid(m as isize) as usize);
    let (p0, p1, p2, p3) = (r(-1), r(0), r(1), r(2));
    let (f2, f3) = (f * f, f * f * f);
    (0.5 * (2.0 * p1
        + (p2 - p0) * f
        + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * f2
        + (3.0 * p1 - p0 - 3.0 * p2 + p3) * f3))
        .max(1e-3)
}

/// A generalized cylinder with discrete sections (see the module docs).
#[derive(Debug, Clone)]
pub struct Sweep {
    pub control: Vec<[f64; 3]>,
    pub axis: Spline,
    pub sections: Vec<SweepSection>,
    pub up: [f64; 3],
    normals: Vec<[f64; 3]>,
    tangents: Vec<[f64; 3]>,
    /// Second derivatives in s of each angle's radius, per section.
    m2: Vec<Vec<f64>>,
    /// The dense mesh for nearest-point queries, with each vertex's (s, φ): built at the
    /// first query ([`Sweep::query`]; most sweeps a fit tries are never queried).
    query: std::sync::OnceLock<QueryMesh>,
}

/// A sweep's dense query mesh (parry's BVH over its triangles) and each vertex's (s, φ).
#[derive(Debug, Clone)]
struct QueryMesh {
    bvh: parry3d::shape::TriMesh,
    params: Vec<(f64, f64)>,
}

/// Ring spacing of the dense query mesh (mm); it has four times the sweep's angles.
const QUERY_RING_MM: f64 = 1.0;

/// [`Sweep::nearest`] stops at a surface point no farther than the dense mesh's nearest
/// point plus this (mm): float noise where the mesh touches the surface.
const NEAR_ENOUGH: f64 = 1e-6;

impl Sweep {
    /// Sweeps `sections` (by arc length `s`, all with the same number of radii ≥ 8, each
    /// radius positive) along the natural spline through `control`; the frame's first normal starts
    /// as `up` made perpendicular to the start tangent.
    pub fn new(
        control: Vec<[f64; 3]>,
        mut sections: Vec<SweepSection>,
        up: [f64; 3],
    ) -> Result<Sweep> {
        let axis = Spline::natural(&control)?;
        let m = sections.first().map(|s| s.radii.len()).unwrap_or(0);
        if sections.is_empty()
            || m < 8
            || sections.iter().any(|s| {
                s.radii.len() != m
                    || !s.s.is_finite()
                    || s.radii.iter().any(|r| !(r.is_finite() && *r > 0.0))
            })
        {
            return Err(Error::Param(
                "a sweep needs sections with the same number (≥ 8) of positive radii".into(),
            ));
        }
        sections.sort_by(|a, b| a.s.total_cmp(&b.s));
        if sections.windows(2).any(|w| w[1].s - w[0].s < 1e-6) {
            return Err(Error::Param(
                "a sweep's sections must be at distinct places".into(),
            ));
        }
        let normals = rotation_minimising_normals(&axis, up);
        let x = &axis.samples;
        let tangents: Vec<[f64; 3]> = (0..x.len())
            .map(|i| unit(sub(x[(i + 1).min(x.len() - 1)], x[i.saturating_sub(1)])))
            .collect();
        let t: Vec<f64> = sections.iter().map(|s| s.s).collect();
        let m2 = (0..m)
            .map(|j| {
                let y: Vec<[f64; 1]> = sections.iter().map(|s| [s.radii[j]]).collect();
                natural_second_derivatives(&t, &y)
                    .into_iter()
                    .map(|v| v[0])
                    .collect()
            })
            .collect::<Vec<Vec<f64>>>();
        Ok(Sweep {
            control,
            axis,
            sections,
            up,
            normals,
            tangents,
            m2,
            query: std::sync::OnceLock::new(),
        })
    }

    /// The dense query mesh: rings every [`QUERY_RING_MM`] at four times the sweep's
    /// angles, built once.
    fn query(&self) -> &QueryMesh {
        self.query.get_or_init(|| {
            let m = self.sections[0].radii.len();
            let rings = ((self.length() / QUERY_RING_MM).ceil() as usize).max(2) + 1;
            let (v, t, params) = self.mesh_with_params(rings, 4 * m);
            let bvh = parry3d::shape::TriMesh::with_flags(
                v.iter()
                    .map(|p| parry3d::math::Vector::new(p[0], p[1], p[2]))
                    .collect(),
                t,
                parry3d::shape::TriMeshFlags::ORIENTED,
            )
            .expect("a sweep's mesh has triangles and finite vertices");
            QueryMesh { bvh, params }
        })
    }

    /// A sweep of `profiles` keyed at fractions `at` ∈ [0, 1] of the axis, sampled at `m`
    /// angles.
    pub fn from_profiles(
        control: Vec<[f64; 3]>,
        profiles: &[(f64, Profile)],
        m: usize,
        up: [f64; 3],
    ) -> Result<Sweep> {
        let len = Spline::natural(&control)?.length();
        let sections = profiles
            .iter()
            .map(|(at, p)| SweepSection {
                s: at * len,
                radii: p.radii(m),
            })
            .collect();
        Sweep::new(control, sections, up)
    }

    pub fn length(&self) -> f64 {
        self.axis.length()
    }

    pub fn angles(&self) -> usize {
        self.sections[0].radii.len()
    }

    /// Frame at arc length `s`: (origin, tangent, normal, binormal).
    /// Tangent and normal are interpolated between the axis samples' (tangents by
    /// central differences), so the frame, and the surface, are continuous in `s`.
    pub fn frame(&self, s: f64) -> ([f64; 3], [f64; 3], [f64; 3], [f64; 3]) {
        let (i, f) = self.axis.locate(s);
        let lerp = |a: [f64; 3], b: [f64; 3]| add(scale(a, 1.0 - f), scale(b, f));
        let t = unit(lerp(self.tangents[i], self.tangents[i + 1]));
        let n = lerp(self.normals[i], self.normals[i + 1]);
        let n = unit(sub(n, scale(t, dot(n, t))));
        // the axis point at s (Spline::point, without locating s again)
        let o = lerp(self.axis.samples[i], self.axis.samples[i + 1]);
        (o, t, n, cross(t, n))
    }

    /// Where arc length `s` falls among the sections: before the first (`None`, 0), past
    /// the last (`None`, last), or in segment `Some(k)` between sections k and k + 1.
    fn section_of(&self, s: f64) -> (Option<usize>, usize) {
        let sec = &self.sections;
        if sec.len() == 1 || s <= sec[0].s {
            return (None, 0);
        }
        let last = sec.len() - 1;
        if s >= sec[last].s {
            return (None, last);
        }
        let seg = sec
            .partition_point(|x| x.s <= s)
            .saturating_sub(1)
            .min(last - 1);
        (Some(seg), seg)
    }

    /// The radius at angle index `j` and arc length `s` (clamped to the end sections), `at`
    /// being [`Sweep::section_of`]`(s)`.
    fn radius_j(&self, at: (Option<usize>, usize), j: usize, s: f64) -> f64 {
        let sec = &self.sections;
        let Some(seg) = at.0 else {
            return sec[at.1].radii[j];
        };
        let t = [sec[seg].s, sec[seg + 1].s];
        let y = [[sec[seg].radii[j]], [sec[seg + 1].radii[j]]];
        let m = [[self.m2[j][seg]], [self.m2[j][seg + 1]]];
        natural_eval(&t, &y, &m, 0, s)[0].max(1e-3)
    }

    /// The radius at arc length `s` and angle `phi`.
    pub fn radius(&self, s: f64, phi: f64) -> f64 {
        let at = self.section_of(s);
        around(self.angles(), phi, |j| self.radius_j(at, j, s))
    }

    /// The surface point at arc length `s` and angle `phi`.
    pub fn surface_point(&self, s: f64, phi: f64) -> [f64; 3] {
        let s = s.clamp(0.0, self.length());
        let (o, _, n, b) = self.frame(s);
        let r = self.radius(s, phi);
        add(o, add(scale(n, r * phi.cos()), scale(b, r * phi.sin())))
    }

    /// The surface's cross-section at arc length `s` (clamped to the axis): its frame and
    /// the radius at each of the sweep's angles there, computed once, so that
    /// [`CrossSection::point`] gives [`Sweep::surface_point`]`(s, φ)`, bit for bit, at any
    /// φ without the axis' and the sections' splines again (a grid of 128 angles at one
    /// arc length costs one frame and [`Sweep::angles`] radii instead of 128 and 512).
    pub fn cross_section(&self, s: f64) -> CrossSection {
        let s = s.clamp(0.0, self.length());
        let (o, _, n, b) = self.frame(s);
        let at = self.section_of(s);
        CrossSection {
            o,
            n,
            b,
            radii: (0..self.angles())
                .map(|j| self.radius_j(at, j, s))
                .collect(),
        }
    }

    /// Whether `q` is inside: by the dense query mesh (closed, outward; parry's
    /// pseudo-normal test, [`Sweep::probe`]), an "inside" confirmed by casting rays: an
    /// odd [`Sweep::crossings`] count along one fixed direction, or, when it is even,
    /// along both of two others (a majority of the four tests, a tie counted outside).
    /// The pseudo-normal test is wrong next to a notch whose rings pass through the axis
    /// (degenerate triangles there: it called a skin node 13.9 mm outside a tarsal block
    /// the fit had carved inside it, and the bend's contact step pulled that node into the
    /// foot). Rays are cast only for an "inside"; a true one costs one ray.
    pub fn contains(&self, q: [f64; 3]) -> bool {
        let odd = |d: [f64; 3]| self.crossings(q, d) % 2 == 1;
        let [d1, d2, d3] = RAY_DIRECTIONS;
        self.probe(q).1 && (odd(d1) || (odd(d2) && odd(d3)))
    }

    /// [`Sweep::coarse_distance`] and the pseudo-normal inside test from one projection
    /// (fast, and wrong beside a carved notch: see [`Sweep::contains`]).
    pub fn probe(&self, q: [f64; 3]) -> (f64, bool) {
        let qp = parry3d::math::Vector::new(q[0] as f32, q[1] as f32, q[2] as f32);
        let pr = self.query().bvh.project_local_point(qp, false);
        let p = pr.point;
        (
            norm(sub(q, [p.x as f64, p.y as f64, p.z as f64])),
            pr.is_inside,
        )
    }

    /// How many times the ray from `q` along `d` crosses the query mesh (each hit
    /// stepped past by 1 µm; at most 256).
    pub fn crossings(&self, q: [f64; 3], d: [f64; 3]) -> usize {
        use parry3d::query::{Ray, RayCast};
        let dir = parry3d::math::Vector::new(d[0] as f32, d[1] as f32, d[2] as f32);
        let mut o = parry3d::math::Vector::new(q[0] as f32, q[1] as f32, q[2] as f32);
        let mut n = 0;
        while n < 256 {
            match self
                .query()
                .bvh
                .cast_local_ray(&Ray::new(o, dir), f32::MAX, false)
            {
                Some(t) => {
                    o += dir * (t + 1e-3);
                    n += 1;
                }
                None => break,
            }
        }
        n
    }

    /// A closed, outward-oriented mesh: `rings` rings of `around` vertices, capped.
    pub fn mesh(&self, rings: usize, around: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let (v, t, _) = self.mesh_with_params(rings, around);
        (v, t)
    }

    fn mesh_with_params(
        &self,
        rings: usize,
        around: usize,
    ) -> (Vec<[f32; 3]>, Vec<[u32; 3]>, Vec<(f64, f64)>) {
        let (rings, around) = (rings.max(2), around.max(3));
        let len = self.length();
        let mut v = Vec::with_capacity(rings * around + 2);
        let mut params = Vec::with_capacity(rings * around + 2);
        for i in 0..rings {
            let s = len * i as f64 / (rings - 1) as f64;
            let section = self.cross_section(s);
            for j in 0..around {
                let phi = 2.0 * PI * j as f64 / around as f64;
                v.push(section.point(phi).map(|c| c as f32));
                params.push((s, phi));
            }
        }
        let c0 = v.len() as u32;
        v.push(self.axis.point(0.0).map(|c| c as f32));
        params.push((0.0, f64::NAN));
        let c1 = v.len() as u32;
        v.push(self.axis.point(len).map(|c| c as f32));
        params.push((len, f64::NAN));
        let id = |i: usize, j: usize| (i * around + j % around) as u32;
        let mut t = Vec::with_capacity(2 * rings * around);
        for i in 0..rings - 1 {
            for j in 0..around {
                // (n, b, t) is right-handed, so increasing φ turns anticlockwise about t
                t.push([id(i, j), id(i, j + 1), id(i + 1, j + 1)]);
                t.push([id(i, j), id(i + 1, j + 1), id(i + 1, j)]);
            }
        }
        for j in 0..around {
            t.push([c0, id(0, j + 1), id(0, j)]);
            t.push([c1, id(rings - 1, j), id(rings - 1, j + 1)]);
        }
        (v, t, params)
    }

    /// The distance from `q` to the query mesh's bounding box: a lower bound of
    /// [`Sweep::coarse_distance`] (0 inside the box).
    pub fn box_distance(&self, q: [f64; 3]) -> f64 {
        let b = self.query().bvh.local_aabb();
        let (lo, hi) = (
            [b.mins.x, b.mins.y, b.mins.z],
            [b.maxs.x, b.maxs.y, b.maxs.z],
        );
        let mut d2 = 0.0;
        for k in 0..3 {
            let e = (lo[k] as f64 - q[k]).max(q[k] - hi[k] as f64).max(0.0);
            d2 += e * e;
        }
        d2.sqrt()
    }

    /// The distance from `q` to the dense query mesh: within a few µm of the surface's.
    pub fn coarse_distance(&self, q: [f64; 3]) -> f64 {
        let qp = parry3d::math::Vector::new(q[0] as f32, q[1] as f32, q[2] as f32);
        let p = self.query().bvh.project_local_point(qp, false).point;
        norm(sub(q, [p.x as f64, p.y as f64, p.z as f64]))
    }

    /// The sweep through closed rings of 3-D points (one per section, in angular order,
    /// each star-shaped about its centroid): the axis through the centroids, each ring's
    /// radii in the frame there.
    pub fn from_rings(rings: &[Vec<[f64; 3]>], up: [f64; 3], m: usize) -> Result<Sweep> {
        let control: Vec<[f64; 3]> = rings
            .iter()
            .map(|r| {
                scale(
                    r.iter().fold([0.0; 3], |a, p| add(a, *p)),
                    1.0 / r.len().max(1) as f64,
                )
            })
            .collect();
        let probe = Sweep::new(
            control.clone(),
            vec![
                SweepSection {
                    s: 0.0,
                    radii: vec![1.0; m],
                },
                SweepSection {
                    s: 1e3,
                    radii: vec![1.0; m],
                },
            ],
            up,
        )?;
        let sections = rings
            .iter()
            .zip(&control)
            .map(|(r, c)| {
                let (s, _) = probe.axis.nearest(*c);
                let (o, _, n, b) = probe.frame(s);
                let poly: Vec<[f64; 2]> = r
                    .iter()
                    .map(|p| {
                        let d = sub(*p, o);
                        [dot(d, n), dot(d, b)]
                    })
                    .collect();
                SweepSection {
                    s,
                    radii: Profile::Contour(poly)
                        .radii(m)
                        .into_iter()
                        .map(|v| v.max(0.3))
                        .collect(),
                }
            })
            .collect();
        Sweep::new(control, sections, up)
    }

    /// Each section's contour as 3-D points at the sweep's angles.
    pub fn rings(&self) -> Vec<Vec<[f64; 3]>> {
        let m = self.angles();
        self.sections
            .iter()
            .map(|sec| {
                let section = self.cross_section(sec.s);
                (0..m)
                    .map(|j| section.point(2.0 * PI * j as f64 / m as f64))
                    .collect()
            })
            .collect()
    }

    /// The nearest point of the surface (caps included) to `q`, and its distance: the
    /// dense mesh's nearest point refined on the parametric surface.
    pub fn nearest(&self, q: [f64; 3]) -> ([f64; 3], f64) {
        let qp = parry3d::math::Vector::new(q[0] as f32, q[1] as f32, q[2] as f32);
        let (proj, feature) = self.query().bvh.project_local_point_and_get_feature(qp);
        let coarse = [
            proj.point.x as f64,
            proj.point.y as f64,
            proj.point.z as f64,
        ];
        // the coarse point put on the surface (its radius at its own s and φ): what is
        // returned if no refinement does better, so the answer always lies on the surface
        let mut best = {
            let (s0, _) = self.axis.nearest(coarse);
            let (o, _, n, b) = self.frame(s0);
            let r = sub(coarse, o);
            let p = self.surface_point(s0, dot(r, b).atan2(dot(r, n)));
            let (dc, dp) = (norm(sub(q, coarse)), norm(sub(q, p)));
            // off the ends the coarse point is on a cap, which the caps below handle
            if (dp - dc).abs() < 0.2 {
                (p, dp)
            } else {
                (coarse, dc)
            }
        };
        let mut raw = best.0 == coarse;
        // the mesh is within its chord error ε of the surface, so no surface point is nearer
        // than dc − ε: a point of the surface no farther than dc (a cap's, or a start's once
        // refined) is within ε of the nearest, and the search stops there (the caps first: on
        // one, no start on the side converges, and the searches below are long)
        let dc = norm(sub(q, coarse));
        let on_caps = self.nearer_on_caps(q, (coarse, f64::INFINITY));
        if on_caps.1 <= dc + NEAR_ENOUGH {
            return on_caps;
        }
        // starts (s, φ): the coarse point's axis arc length and angle in its frame, and
        // 0.7 mm either side (near an end the nearest axis point can mislead)
        let (s0, _) = self.axis.nearest(coarse);
        let mut starts: Vec<(f64, f64)> = [s0, s0 - 0.7, s0 + 0.7]
            .iter()
            .map(|&sv| {
                let sv = sv.clamp(0.0, self.length());
                let (o, _, n, b) = self.frame(sv);
                let r = sub(coarse, o);
                (sv, dot(r, b).atan2(dot(r, n)))
            })
            .collect();
        // and the generating parameters of the mesh triangle's corners: where the surface
        // folds (a bent bone's inner side) the nearest axis point is not the section's
        if let parry3d::shape::FeatureId::Face(f) = feature {
            let n = self.query().bvh.indices().len() as u32;
            let t = self.query().bvh.indices()[(f % n) as usize];
            for &v in &t {
                let (sv, phi) = self.query().params[v as usize];
                if phi.is_finite() {
                    starts.push((sv, phi));
                }
            }
        }
        for (mut s, mut phi) in starts {
            // Gauss–Newton on |S(s, φ) − q|², numeric Jacobian, halving a step until the
            // distance decreases (where the surface curves towards q, the full step overshoots)
            let len = self.length();
            let mut dist = norm(sub(self.surface_point(s, phi), q));
            for _ in 0..30 {
                let p = self.surface_point(s, phi);
                let (hs, hp) = (1e-4, 1e-5);
                let ds = scale(
                    sub(
                        self.surface_point((s + hs).min(len), phi),
                        self.surface_point((s - hs).max(0.0), phi),
                    ),
                    1.0 / ((s + hs).min(len) - (s - hs).max(0.0)),
                );
                let dp = scale(
                    sub(
                        self.surface_point(s, phi + hp),
                        self.surface_point(s, phi - hp),
                    ),
                    1.0 / (2.0 * hp),
                );
                let r = sub(p, q);
                let (a, b, c) = (dot(ds, ds), dot(ds, dp), dot(dp, dp));
                let (g0, g1) = (dot(ds, r), dot(dp, r));
                let det = a * c - b * b;
                if det.abs() < 1e-18 {
                    break;
                }
                let (d0, d1) = ((c * g0 - b * g1) / det, (a * g1 - b * g0) / det);
                let mut step = 1.0;
                let mut moved = false;
                let before = dist;
                while step > 1e-4 {
                    let (s2, p2) = ((s - step * d0).clamp(0.0, len), phi - step * d1);
                    let d2 = norm(sub(self.surface_point(s2, p2), q));
                    if d2 < dist {
                        (s, phi, dist, moved) = (s2, p2, d2, true);
                        break;
                    }
                    step *= 0.5;
                }
                // converged: no step, a negligible one, or one gaining under a nanometre
                if !moved || (d0.abs() < 1e-9 && d1.abs() < 1e-10) || before - dist < 1e-6 * 1e-3 {
                    break;
                }
            }
            let p = self.surface_point(s, phi);
            let d = norm(sub(q, p));
            // a refined point lies on the surface; the raw mesh point is off it by up to
            // the mesh's chord error, so it yields to one nearly as near
            if d < best.1 + if raw { 0.02 } else { 1e-9 } {
                best = (p, d);
                raw = false;
            }
            if !raw && best.1 <= dc + NEAR_ENOUGH {
                return self.nearer_on_caps(q, best);
            }
        }
        if raw {
            // rare: no start converged near the mesh point; search the surface about it
            let (s0, _) = self.axis.nearest(coarse);
            let (d, sv, phi) = self.grid_search(q, s0 - 3.0, s0 + 3.0);
            if d < best.1 + 0.05 {
                best = (self.surface_point(sv, phi), d);
                raw = false;
            }
        }
        if raw && !matches!(feature, parry3d::shape::FeatureId::Face(_)) {
            // the mesh point is on an edge or a vertex (no triangle to take parameters
            // from): search the whole surface
            let (d, sv, phi) = self.grid_search(q, 0.0, self.length());
            best = (self.surface_point(sv, phi), d);
            raw = false;
        }
        if raw {
            // last resort: the mesh point's own parameters, interpolated from its
            // triangle's corners, on the surface (farther by at most the chord error)
            if let parry3d::shape::FeatureId::Face(f) = feature {
                let n = self.query().bvh.indices().len() as u32;
                let t = self.query().bvh.indices()[(f % n) as usize];
                let pv = |i: u32| {
                    let v = self.query().bvh.vertices()[i as usize];
                    [v.x as f64, v.y as f64, v.z as f64]
                };
                let (a, b, c) = (pv(t[0]), pv(t[1]), pv(t[2]));
                let (e0, e1, e2) = (sub(b, a), sub(c, a), sub(coarse, a));
                let (d00, d01, d11) = (dot(e0, e0), dot(e0, e1), dot(e1, e1));
                let (d20, d21) = (dot(e2, e0), dot(e2, e1));
                let den = (d00 * d11 - d01 * d01).max(1e-300);
                let (wb, wc) = ((d11 * d20 - d01 * d21) / den, (d00 * d21 - d01 * d20) / den);
                let w = [1.0 - wb - wc, wb, wc];
                let ps: Vec<(f64, f64)> =
                    t.iter().map(|&i| self.query().params[i as usize]).collect();
                if ps.iter().all(|p| p.1.is_finite()) {
                    // unwrap the angles about the first corner's
                    let base = ps[0].1;
                    let mut sv = 0.0;
                    let mut phi = 0.0;
                    for (k, &(si, fi)) in ps.iter().enumerate() {
                        let fi = base + (fi - base + PI).rem_euclid(2.0 * PI) - PI;
                        sv += w[k] * si;
                        phi += w[k] * fi;
                    }
                    let p = self.surface_point(sv, phi);
                    best = (p, norm(sub(q, p)));
                }
            }
        }
        self.nearer_on_caps(q, best)
    }

    /// The nearest point to `q` of the side between arc lengths `lo` and `hi` (clamped to
    /// the axis), by a grid (0.25 mm × 128 angles) polished by a pattern search that halves
    /// its steps: (distance, s, φ).
    fn grid_search(&self, q: [f64; 3], lo: f64, hi: f64) -> (f64, f64, f64) {
        let len = self.length();
        let (lo, hi) = (lo.max(0.0), hi.min(len));
        let m = 128;
        let mut found = (f64::INFINITY, lo, 0.0);
        let mut sv = lo;
        while sv <= hi {
            let section = self.cross_section(sv);
            for j in 0..m {
                let phi = 2.0 * PI * j as f64 / m as f64;
                let d = norm(sub(q, section.point(phi)));
                if d < found.0 {
                    found = (d, sv, phi);
                }
            }
            sv += 0.25;
        }
        let (mut d0, mut sv, mut phi) = found;
        let mut step = (0.25, 2.0 * PI / m as f64);
        for _ in 0..40 {
            let mut moved = false;
            for (ds, dp) in [(step.0, 0.0), (-step.0, 0.0), (0.0, step.1), (0.0, -step.1)] {
                let (s2, p2) = ((sv + ds).clamp(lo, hi), phi + dp);
                let d = norm(sub(q, self.surface_point(s2, p2)));
                if d < d0 {
                    (d0, sv, phi, moved) = (d, s2, p2, true);
                }
            }
            if !moved {
                step = (step.0 * 0.5, step.1 * 0.5);
            }
        }
        (d0, sv, phi)
    }

    /// `best`, or the nearest point of the flat end caps when nearer: the point's foot on
    /// each cap plane, kept within the end section's contour.
    fn nearer_on_caps(&self, q: [f64; 3], mut best: ([f64; 3], f64)) -> ([f64; 3], f64) {
        let len = self.length();
        for se in [0.0, len] {
            let (o, t, n, b) = self.frame(se);
            let d = sub(q, o);
            let foot = sub(d, scale(t, dot(d, t)));
            let (x, y) = (dot(foot, n), dot(foot, b));
            let rho = (x * x + y * y).sqrt();
            let phi = y.atan2(x);
            let r = self.radius(se, phi);
            let c = if rho <= r {
                add(o, foot)
            } else {
                add(o, add(scale(n, r * phi.cos()), scale(b, r * phi.sin())))
            };
            let dc = norm(sub(q, c));
            if dc < best.1 {
                best = (c, dc);
            }
        }
        best
    }

    /// The paper's nearest point: the nearest point of each discrete section's contour,
    /// those points joined by a natural cubic spline, the nearest point on that curve.
    pub fn nearest_paper(&self, q: [f64; 3]) -> ([f64; 3], f64) {
        let m = 8 * self.angles();
        let pts: Vec<[f64; 3]> = self
            .sections
            .iter()
            .map(|sec| {
                let section = self.cross_section(sec.s);
                (0..m)
                    .map(|j| section.point(2.0 * PI * j as f64 / m as f64))
                    .min_by(|a, b| norm(sub(q, *a)).total_cmp(&norm(sub(q, *b))))
                    .expect("points")
            })
            .collect();
        let mut dedup: Vec<[f64; 3]> = Vec::with_capacity(pts.len());
        for p in pts {
            if dedup.last().is_none_or(|l| norm(sub(*l, p)) > 1e-6) {
                dedup.push(p);
            }
        }
        if dedup.len() < 2 {
            return (dedup[0], norm(sub(q, dedup[0])));
        }
        let curve = Spline::natural(&dedup).expect("distinct points");
        let (s, d) = curve.nearest(q);
        (curve.point(s), d)
    }
}

/// A sweep as stored: control points, up vector and sections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepSpec {
    pub control: Vec<[f64; 3]>,
    pub up: [f64; 3],
    pub sections: Vec<SweepSection>,
}

impl SweepSpec {
    pub fn build(&self) -> Result<Sweep> {
        Sweep::new(self.control.clone(), self.sections.clone(), self.up)
    }
}

impl From<&Sweep> for SweepSpec {
    fn from(s: &Sweep) -> SweepSpec {
        SweepSpec {
            control: s.control.clone(),
            up: s.up,
            sections: s.sections.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tarsal block a fit carved (the VHF phantom warped by hallux 8° + splay 3°, cut
    /// at 150 mm, before `probe` checked by rays): notches of 0.5 mm radius at three
    /// angles of two sections. Parry's pseudo-normal test called a skin node 13.9 mm
    /// outside it inside, and the bend pulled that node and four beside it into the foot;
    /// rays cast from it cross the surface an even number of times.
    #[test]
    #[allow(clippy::approx_constant)] // a radius of 6.28 mm, not 2π
    fn a_point_beside_a_carved_notch_is_outside() {
        let control = vec![
            [-50.9, -88.04, 38.12],
            [-41.79, -77.04, 40.05],
            [-34.84, -63.7, 51.92],
            [-29.67, -52.16, 59.26],
            [-23.9, -40.62, 61.49],
            [-16.46, -30.67, 56.15],
            [-10.07, -19.77, 56.12],
            [-6.08, -8.8, 52.21],
            [-3.86, 3.06, 50.17],
            [-6.44, 16.02, 47.32],
        ];
        #[rustfmt::skip]
        let radii: [(f64, [f64; 32]); 10] = [
            (0.0, [1.98, 13.1, 15.3, 13.63, 11.7, 10.59, 10.76, 11.56, 12.37, 13.15, 14.22, 15.33, 16.24, 16.84, 16.94, 16.5, 15.89, 15.4, 14.65, 13.97, 13.78, 13.76, 13.7, 13.6, 13.39, 13.11, 13.2, 14.04, 15.23, 15.26, 4.85, 1.42]),
            (14.51, [9.73, 15.34, 13.61, 14.73, 14.32, 13.36, 12.66, 13.12, 13.23, 13.61, 14.75, 19.47, 0.5, 0.5, 0.5, 6.63, 5.28, 4.75, 4.37, 16.74, 14.03, 12.86, 13.55, 15.93, 18.46, 18.72, 16.59, 12.01, 8.74, 10.13, 9.18, 10.1]),
            (33.78, [11.87, 16.54, 16.23, 15.71, 15.88, 15.51, 13.88, 13.34, 14.65, 17.49, 18.09, 18.93, 0.5, 0.5, 0.5, 12.74, 9.03, 3.83, 0.5, 13.37, 17.42, 17.37, 16.13, 16.37, 16.05, 15.82, 14.89, 15.64, 17.04, 16.24, 16.65, 10.84]),
            (48.46, [24.03, 22.64, 23.19, 24.23, 22.2, 20.37, 19.34, 18.48, 14.18, 14.35, 17.21, 22.06, 8.99, 9.73, 12.77, 31.92, 31.86, 26.3, 22.1, 17.62, 13.56, 11.73, 11.95, 15.85, 19.77, 22.97, 24.62, 23.27, 22.35, 21.99, 23.55, 23.35]),
            (61.77, [26.44, 25.34, 24.85, 23.19, 19.64, 17.05, 16.76, 17.57, 17.81, 18.0, 20.32, 7.8, 10.26, 12.3, 14.61, 27.82, 23.9, 13.44, 11.29, 9.54, 15.1, 17.69, 18.81, 20.36, 21.75, 22.08, 9.82, 9.01, 3.43, 1.77, 3.16, 20.69]),
            (75.34, [18.72, 22.65, 15.79, 8.73, 9.25, 13.34, 14.51, 15.93, 17.4, 18.48, 21.28, 8.29, 9.43, 9.3, 9.97, 17.5, 14.91, 10.17, 14.07, 12.81, 13.5, 13.31, 13.5, 15.68, 19.15, 20.86, 9.78, 10.47, 6.28, 5.4, 6.0, 8.1]),
            (88.03, [12.41, 18.12, 16.16, 14.34, 13.13, 12.52, 13.08, 14.13, 16.46, 19.8, 24.17, 29.3, 31.93, 22.57, 21.72, 13.9, 6.82, 5.62, 12.97, 13.67, 12.06, 8.33, 10.37, 19.99, 26.55, 26.43, 10.97, 9.12, 7.77, 7.08, 3.75, 1.89]),
            (100.38, [17.72, 17.14, 16.23, 15.01, 15.66, 16.21, 16.72, 18.15, 20.11, 23.5, 26.17, 28.72, 30.46, 19.37, 14.41, 9.94, 7.8, 12.0, 9.8, 11.65, 14.94, 17.98, 20.89, 24.39, 26.72, 26.22, 24.19, 22.13, 20.51, 19.28, 18.61, 18.22]),
            (112.68, [12.57, 13.66, 14.58, 14.64, 15.1, 15.62, 17.49, 19.24, 21.28, 21.45, 20.69, 17.53, 15.48, 14.68, 11.2, 7.79, 8.15, 13.54, 16.58, 17.49, 18.82, 19.59, 20.28, 19.8, 19.18, 17.79, 16.37, 16.11, 16.22, 15.36, 13.29, 12.51]),
            (126.25, [11.56, 12.33, 12.6, 13.12, 13.62, 13.95, 11.71, 8.37, 6.81, 5.81, 5.97, 6.35, 6.88, 8.38, 12.8, 14.17, 16.48, 16.5, 14.17, 13.4, 14.03, 13.86, 12.42, 10.83, 8.99, 7.76, 7.29, 7.33, 7.78, 8.55, 9.69, 10.89]),
        ];
        let sections = radii
            .iter()
            .map(|(s, r)| SweepSection {
                s: *s,
                radii: r.to_vec(),
            })
            .collect();
        let sw = Sweep::new(control, sections, [-0.0015, 0.003, 1.0]).unwrap();
        let q = [-12.14, -61.51, 32.11];
        let (d, fooled) = sw.probe(q);
        assert!(d > 13.0, "{d}");
        // the pseudo-normal test alone is fooled; the rays are not
        assert!(fooled && !sw.contains(q));
        // it is outside by parity along every direction
        for dir in RAY_DIRECTIONS {
            assert_eq!(sw.crossings(q, dir) % 2, 0);
        }
        // and a point on its axis is inside
        let c = sw.axis.point(60.0);
        assert!(sw.contains(c) && sw.crossings(c, RAY_DIRECTIONS[0]) % 2 == 1);
    }

    /// A bent tube whose sections change from a circle to an ellipse to a sampled
    /// square-ish contour.
    fn tube() -> Sweep {
        let control = vec![
            [0.0, 0.0, 0.0],
            [0.0, 5.0, 40.0],
            [0.0, 15.0, 80.0],
            [0.0, 30.0, 110.0],
        ];
        let square: Vec<[f64; 2]> = (0..64)
            .map(|j| {
                let a = 2.0 * PI * j as f64 / 64.0;
                let r = 9.0 / (a.cos().abs().powi(4) + a.sin().abs().powi(4)).powf(0.25);
                [r * a.cos(), r * a.sin()]
            })
            .collect();
        Sweep::from_profiles(
            control,
            &[
                (0.0, Profile::Circle(10.0)),
                (
                    0.3,
                    Profile::Ellipse {
                        a: 14.0,
                        b: 8.0,
                        angle: 0.3,
                    },
                ),
                (0.7, Profile::Circle(12.0)),
                (1.0, Profile::Contour(square)),
            ],
            32,
            [1.0, 0.0, 0.0],
        )
        .unwrap()
    }

    #[test]
    fn sections_are_interpolated_through_their_keys() {
        let t = tube();
        let len = t.length();
        // at a key the radius is the profile's
        assert!((t.radius(0.0, 1.0) - 10.0).abs() < 1e-9);
        let e = Profile::Ellipse {
            a: 14.0,
            b: 8.0,
            angle: 0.3,
        }
        .radii(32);
        for (j, r) in e.iter().enumerate() {
            let phi = 2.0 * PI * j as f64 / 32.0;
            assert!((t.radius(0.3 * len, phi) - r).abs() < 1e-9);
        }
        // the surface point is at that radius from the axis, in the section's plane
        let (o, tan, _, _) = t.frame(0.5 * len);
        let p = t.surface_point(0.5 * len, 2.0);
        assert!(dot(sub(p, o), tan).abs() < 1e-9);
        assert!((norm(sub(p, o)) - t.radius(0.5 * len, 2.0)).abs() < 1e-9);
    }

    #[test]
    fn mesh_is_closed_and_inside_agrees_with_it() {
        let t = tube();
        let (v, f) = t.mesh(120, 128);
        assert!(crate::geometry::is_closed_manifold(&f));
        let vol = crate::geometry::volume(&v, &f);
        assert!(vol > 0.0, "outward: {vol}");
        // Monte-Carlo volume from the inside test agrees with the mesh's
        let (mut hit, mut n) = (0usize, 0usize);
        let mut state = 12345u64;
        let mut rnd = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let (lo, hi) = ([-20.0, -20.0, -5.0], [20.0, 50.0, 120.0]);
        for _ in 0..40000 {
            let q = [0, 1, 2].map(|k| lo[k] + rnd() * (hi[k] - lo[k]));
            n += 1;
            hit += t.contains(q) as usize;
        }
        let box_v = (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2]);
        let mc = box_v * hit as f64 / n as f64;
        assert!((mc - vol).abs() / vol < 0.03, "inside {mc} vs mesh {vol}");
    }

    #[test]
    fn nearest_lies_on_the_surface_and_the_papers_method_is_close() {
        let t = tube();
        let len = t.length();
        let mut worst_paper: f64 = 0.0;
        for i in 0..200 {
            let s = len * (0.05 + 0.9 * (i as f64 * 0.618).fract());
            let phi = 2.0 * PI * (i as f64 * 0.377).fract();
            let (o, _, n, b) = t.frame(s);
            // a point 6 mm outside the surface, off its normal a little
            let p = t.surface_point(s, phi);
            let out = sub(p, o);
            let q = add(p, scale(out, 6.0 / norm(out)));
            let (a, d) = t.nearest(q);
            // on the surface: its own section radius at its own parameters
            let (sa, _) = t.axis.nearest(a);
            let (oa, _, na, ba) = t.frame(sa);
            let r = sub(a, oa);
            let ra = t.radius(sa, dot(r, ba).atan2(dot(r, na)));
            assert!(
                (norm(r) - ra).abs() < 0.05,
                "anchor off the surface by {}",
                norm(r) - ra
            );
            assert!(
                d <= 6.0 + 1e-6,
                "{d}: farther than the point it was made from"
            );
            // no mesh vertex nearer than the refined answer (dense check)
            let (v, _) = t.mesh(400, 256);
            let brute = v
                .iter()
                .map(|w| norm(sub(q, w.map(|c| c as f64))))
                .fold(f64::INFINITY, f64::min);
            assert!(d <= brute + 1e-3, "nearest {d} vs dense {brute}");
            let (_, dp) = t.nearest_paper(q);
            worst_paper = worst_paper.max((dp - d).abs());
            let _ = (n, b);
            if i > 20 {
                break;
            }
        }
        eprintln!("paper's nearest point differs by up to {worst_paper:.3} mm");
        assert!(worst_paper < 1.0);
    }
}
