//! Ray casting for a pencil of rays (rays through one common centre) against a triangle
//! mesh, by binning the rays instead of descending a BVH per ray.
//!
//! In a frame whose origin is the centre and whose z axis looks along the pencil, ray `i`
//! is the half line `t·dᵢ` (t > 0) with `dᵢ.z > 0`; its *plane point* is
//! `(dᵢ.x / dᵢ.z, dᵢ.y / dᵢ.z)`, where it crosses the plane z = 1. A central projection
//! maps straight lines to straight lines, so a triangle in front of the centre meets
//! exactly the rays whose plane points lie inside its projected triangle. The rays are
//! sorted into a uniform grid of bins over their plane points (about two a bin); each
//! triangle visits the bins its projection's bounding box overlaps and tests their rays
//! exactly (Möller–Trumbore in f64, edges inclusive, so a ray through a shared edge meets
//! one of its two triangles). The work is the triangles' footprints in rays, not a tree
//! descent per ray: a camera's primary rays (through its centre) and a projector's shadow
//! rays (through the projector's) are both pencils, and the simulator casts both this way
//! (bench/raycast.rs times it beside parry3d's BVH, Open3D's and Embree's).
//!
//! A triangle partly behind the centre is clipped to z ≥ ε before its footprint is taken;
//! one wholly behind (or the part behind) cannot meet a ray, whose points all have z > 0.
//!
//! Each ray keeps the least `t` over the triangles in index order, replacing only on a
//! strictly smaller one: the first triangle (by index) at the least `t` wins, and the
//! result does not depend on the thread count or on how the bins are shared out.

use rayon::prelude::*;

/// The nearest hit of one ray: `t` along its direction `dᵢ` as given (not unit), and the
/// triangle's index.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    pub t: f64,
    pub triangle: u32,
}

/// A triangle that may meet rays of the grid: its index, the bins its projection's
/// bounding box overlaps (inclusive), and whether part of it lies behind the centre (its
/// corners then do not all project, and its rays take the 3-D test).
#[derive(Clone, Copy)]
struct Footprint {
    triangle: u32,
    x0: u32,
    x1: u32,
    y0: u32,
    y1: u32,
    straddles: bool,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// The uniform grid of bins over the rays' plane points, with the rays in bin order
/// (counting sort, ray index ascending within a bin).
struct Bins {
    lo: [f64; 2],
    inv_h: f64,
    nx: usize,
    ny: usize,
    /// `start[b]..start[b + 1]` are bin b's entries in `order`.
    start: Vec<u32>,
    order: Vec<u32>,
}

impl Bins {
    fn new(plane: &[[f64; 2]]) -> Bins {
        let n = plane.len();
        let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
        for p in plane {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let (w, hgt) = ((hi[0] - lo[0]).max(0.0), (hi[1] - lo[1]).max(0.0));
        // about two rays a bin (a camera's pixel grid: a bin per two pixels)
        let target = (n as f64 / 2.0).max(1.0);
        let h = if w * hgt > 0.0 {
            (w * hgt / target).sqrt()
        } else {
            (w.max(hgt) / target).max(1e-300)
        };
        let nx = ((w / h).floor() as usize + 1).min(4 * n + 1);
        let ny = ((hgt / h).floor() as usize + 1).min(4 * n + 1);
        let inv_h = 1.0 / h;
        let mut bins = Bins {
            lo,
            inv_h,
            nx,
            ny,
            start: Vec::new(),
            order: Vec::new(),
        };
        let of: Vec<u32> = plane.par_iter().map(|p| bins.bin_of(p) as u32).collect();
        let mut count = vec![0u32; nx * ny + 1];
        for &b in &of {
            count[b as usize + 1] += 1;
        }
        for b in 0..nx * ny {
            count[b + 1] += count[b];
        }
        let mut next = count.clone();
        let mut order = vec![0u32; n];
        for (i, &b) in of.iter().enumerate() {
            order[next[b as usize] as usize] = i as u32;
            next[b as usize] += 1;
        }
        bins.start = count;
        bins.order = order;
        bins
    }

    /// The bin column (or row, `k = 1`) of plane coordinate `x`, clamped to the grid.
    fn cell(&self, x: f64, k: usize) -> usize {
        let n = if k == 0 { self.nx } else { self.ny };
        // (truncation is the floor of a positive number; NaN and below the grid give 0)
        let c = (x - self.lo[k]) * self.inv_h;
        if c > 0.0 {
            (c as usize).min(n - 1)
        } else {
            0
        }
    }

    fn bin_of(&self, p: &[f64; 2]) -> usize {
        self.cell(p[1], 1) * self.nx + self.cell(p[0], 0)
    }
}

/// The nearest hit of every ray `t·dirs[i]` (0 < t < `max_t[i]`) with the mesh
/// (`vertices`, `triangles`), the rays given in the pencil's frame and `to_frame(p)` taking
/// a world point into it (the centre to the origin). Every `dirs[i].z` must be positive; a
/// ray with `dirs[i].z ≤ 0` or a non-finite direction gets `None` and is the caller's to
/// cast another way. With `any`, a ray stops at the first triangle it meets within
/// `max_t` (a shadow test): its `Hit` is then some hit, not the nearest.
///
/// A triangle wholly in front of the centre is tested in the plane z = 1: the ray's plane
/// point against the three edge functions of its projected corners (inside or on an edge:
/// all ≥ 0 with the projected triangle's orientation), then `t = (n·v₀) / (n·dᵢ)` on its
/// plane. One straddling the plane z = 0 takes Möller–Trumbore in 3-D.
pub fn cast(
    vertices: &[[f64; 3]],
    triangles: &[[u32; 3]],
    to_frame: impl Fn([f64; 3]) -> [f64; 3] + Sync,
    dirs: &[[f64; 3]],
    max_t: &[f64],
    any: bool,
) -> Vec<Option<Hit>> {
    assert_eq!(dirs.len(), max_t.len(), "one limit a ray");
    let usable = |d: &[f64; 3]| d[2] > 0.0 && d.iter().all(|c| c.is_finite());
    // the rays that can be binned, by their plane points
    let keep: Vec<u32> = (0..dirs.len() as u32)
        .filter(|&i| usable(&dirs[i as usize]))
        .collect();
    let mut out = vec![None; dirs.len()];
    if keep.is_empty() || triangles.is_empty() {
        return out;
    }
    let plane: Vec<[f64; 2]> = keep
        .par_iter()
        .map(|&i| {
            let d = dirs[i as usize];
            [d[0] / d[2], d[1] / d[2]]
        })
        .collect();
    let bins = Bins::new(&plane);
    // per slot (the rays in bin order): plane point, dᵢ.z and limit
    let ray = |slot: usize| keep[bins.order[slot] as usize] as usize;
    let slots: Vec<([f64; 2], f64)> = (0..keep.len())
        .into_par_iter()
        .map(|s| (plane[bins.order[s] as usize], dirs[ray(s)][2]))
        .collect();
    drop(plane);
    let framed: Vec<[f64; 3]> = vertices.par_iter().map(|&v| to_frame(v)).collect();
    let feet = footprints(&framed, triangles, &bins);
    // bands of bin rows, each with its rays (contiguous slots) and the footprints that
    // overlap it, in triangle order
    let rows_per_band = bins.ny.div_ceil(64).max(1);
    let nb = bins.ny.div_ceil(rows_per_band);
    let mut band_feet: Vec<Vec<Footprint>> = vec![Vec::new(); nb];
    for f in &feet {
        for b in f.y0 as usize / rows_per_band..=f.y1 as usize / rows_per_band {
            band_feet[b].push(*f);
        }
    }
    drop(feet);
    let results: Vec<(usize, Vec<(f64, u32)>)> = band_feet
        .par_iter()
        .enumerate()
        .map(|(b, fs)| {
            let (r0, r1) = (b * rows_per_band, ((b + 1) * rows_per_band).min(bins.ny));
            let s0 = bins.start[r0 * bins.nx] as usize;
            let s1 = bins.start[r1 * bins.nx] as usize;
            let rays = &slots[s0..s1];
            let mut best: Vec<(f64, u32)> = (s0..s1).map(|s| (max_t[ray(s)], u32::MAX)).collect();
            for f in fs {
                let v = triangles[f.triangle as usize].map(|i| framed[i as usize]);
                let (e1, e2) = (sub(v[1], v[0]), sub(v[2], v[0]));
                let n = cross(e1, e2);
                let nv0 = dot(n, v[0]);
                let spans = (f.y0 as usize).max(r0)..=(f.y1 as usize).min(r1 - 1);
                let slots_of = |y: usize| {
                    let row = y * bins.nx;
                    bins.start[row + f.x0 as usize] as usize - s0
                        ..bins.start[row + f.x1 as usize + 1] as usize - s0
                };
                if f.straddles {
                    // Möller–Trumbore, the centre at the origin
                    let minus_v0 = [-v[0][0], -v[0][1], -v[0][2]];
                    let q = cross(minus_v0, e1);
                    let area2 = dot(n, n).sqrt();
                    for y in spans {
                        for j in slots_of(y) {
                            if any && best[j].1 != u32::MAX {
                                continue;
                            }
                            let ([a, bb], dz) = rays[j];
                            let d = [a * dz, bb * dz, dz];
                            let p = cross(d, e2);
                            let det = dot(e1, p);
                            if det.abs() <= f64::EPSILON * area2 * dot(d, d).sqrt() {
                                continue;
                            }
                            let u = dot(minus_v0, p) / det;
                            let w = dot(d, q) / det;
                            let t = dot(e2, q) / det;
                            if (0.0..=1.0).contains(&u)
                                && w >= 0.0
                                && u + w <= 1.0
                                && t > 0.0
                                && t < best[j].0
                            {
                                best[j] = (t, f.triangle);
                            }
                        }
                    }
                    continue;
                }
                // in the plane z = 1: edge functions of the projected corners
                let c = v.map(|p| [p[0] / p[2], p[1] / p[2]]);
                let area = (c[1][0] - c[0][0]) * (c[2][1] - c[0][1])
                    - (c[1][1] - c[0][1]) * (c[2][0] - c[0][0]);
                if area == 0.0 || !area.is_finite() {
                    continue; // seen edge on
                }
                let sign = area.signum();
                let edge = |k: usize| {
                    let (p, q) = (c[k], c[(k + 1) % 3]);
                    (p, [sign * (q[0] - p[0]), sign * (q[1] - p[1])])
                };
                let (ed0, ed1, ed2) = (edge(0), edge(1), edge(2));
                let inside = |x: [f64; 2], (p, e): ([f64; 2], [f64; 2])| {
                    e[0] * (x[1] - p[1]) - e[1] * (x[0] - p[0]) >= 0.0
                };
                for y in spans {
                    for j in slots_of(y) {
                        let (x, dz) = rays[j];
                        if !(inside(x, ed0) && inside(x, ed1) && inside(x, ed2)) {
                            continue;
                        }
                        if any && best[j].1 != u32::MAX {
                            continue;
                        }
                        let den = dz * (n[0] * x[0] + n[1] * x[1] + n[2]);
                        if den == 0.0 {
                            continue;
                        }
                        let t = nv0 / den;
                        if t > 0.0 && t < best[j].0 {
                            best[j] = (t, f.triangle);
                        }
                    }
                }
            }
            (s0, best)
        })
        .collect();
    for (s0, best) in results {
        for (j, (t, tri)) in best.into_iter().enumerate() {
            if tri != u32::MAX {
                out[ray(s0 + j)] = Some(Hit { t, triangle: tri });
            }
        }
    }
    out
}

/// The footprint of every triangle that can meet a ray of the grid (partly in front of the
/// centre, its projection overlapping the bins), in triangle order.
fn footprints(framed: &[[f64; 3]], triangles: &[[u32; 3]], bins: &Bins) -> Vec<Footprint> {
    /// z below which a point is taken as behind the centre (the rays' points have z > 0)
    const NEAR: f64 = 1e-9;
    let grid_hi = [
        bins.lo[0] + bins.nx as f64 / bins.inv_h,
        bins.lo[1] + bins.ny as f64 / bins.inv_h,
    ];
    triangles
        .par_iter()
        .enumerate()
        .filter_map(|(ti, t)| {
            let v = t.map(|i| framed[i as usize]);
            if v.iter().all(|p| p[2] <= NEAR) {
                return None;
            }
            // the projected bounding box of the part at z ≥ NEAR (Sutherland–Hodgman
            // against one plane: the corners in front and the edges' crossings)
            let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
            let mut take = |p: [f64; 3]| {
                let q = [p[0] / p[2], p[1] / p[2]];
                for k in 0..2 {
                    lo[k] = lo[k].min(q[k]);
                    hi[k] = hi[k].max(q[k]);
                }
            };
            for k in 0..3 {
                let (a, b) = (v[k], v[(k + 1) % 3]);
                if a[2] > NEAR {
                    take(a);
                }
                if (a[2] > NEAR) != (b[2] > NEAR) {
                    let s = (NEAR - a[2]) / (b[2] - a[2]);
                    take([a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), NEAR]);
                }
            }
            // padded a little, so that a ray on the projected edge (rounded the other way)
            // is still among the candidates
            for k in 0..2 {
                let pad = 1e-12 * (1.0 + lo[k].abs().max(hi[k].abs()));
                lo[k] -= pad;
                hi[k] += pad;
            }
            let overlaps = (0..2).all(|k| lo[k] <= grid_hi[k] && hi[k] >= bins.lo[k]);
            if !overlaps {
                return None;
            }
            Some(Footprint {
                triangle: ti as u32,
                x0: bins.cell(lo[0], 0) as u32,
                x1: bins.cell(hi[0], 0) as u32,
                y0: bins.cell(lo[1], 1) as u32,
                y1: bins.cell(hi[1], 1) as u32,
                straddles: v.iter().any(|p| p[2] <= NEAR),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force: every triangle against every ray (the same test, edges inclusive).
    fn brute(v: &[[f64; 3]], tris: &[[u32; 3]], d: [f64; 3], max: f64) -> Option<(f64, u32)> {
        let mut best: Option<(f64, u32)> = None;
        for (k, t) in tris.iter().enumerate() {
            let p = t.map(|i| v[i as usize]);
            let (e1, e2) = (sub(p[1], p[0]), sub(p[2], p[0]));
            let pv = cross(d, e2);
            let det = dot(e1, pv);
            if det.abs() < 1e-12 {
                continue;
            }
            let tv = [-p[0][0], -p[0][1], -p[0][2]];
            let u = dot(tv, pv) / det;
            let q = cross(tv, e1);
            let w = dot(d, q) / det;
            let t = dot(e2, q) / det;
            if (0.0..=1.0).contains(&u)
                && w >= 0.0
                && u + w <= 1.0
                && t > 0.0
                && t < max
                && best.is_none_or(|b| t < b.0)
            {
                best = Some((t, k as u32));
            }
        }
        best
    }

    /// A unit sphere's 2 000-odd triangles (and a few behind the centre and straddling it)
    /// against a fan of 40 000 rays: every ray's hit (triangle and t) as brute force finds
    /// it, and the shadow mode's answer (hit or not) the same.
    #[test]
    fn binned_hits_equal_brute_force() {
        let mut v = Vec::new();
        let mut tris = Vec::new();
        let (nu, nv) = (48usize, 24usize);
        let c = [0.3, -0.2, 5.0];
        for j in 0..=nv {
            for i in 0..nu {
                let (th, ph) = (
                    std::f64::consts::PI * j as f64 / nv as f64,
                    std::f64::consts::TAU * i as f64 / nu as f64,
                );
                v.push([
                    c[0] + th.sin() * ph.cos(),
                    c[1] + th.sin() * ph.sin(),
                    c[2] + 1.3 * th.cos(),
                ]);
            }
        }
        for j in 0..nv as u32 {
            for i in 0..nu as u32 {
                let (a, b) = (j * nu as u32 + i, j * nu as u32 + (i + 1) % nu as u32);
                tris.push([a, b, a + nu as u32]);
                tris.push([b, b + nu as u32, a + nu as u32]);
            }
        }
        // a big triangle straddling z = 0 and one wholly behind
        let k = v.len() as u32;
        v.extend([[-3.0, -3.0, -2.0], [3.0, -3.0, 8.0], [0.0, 4.0, 8.0]]);
        v.extend([[-1.0, -1.0, -1.0], [1.0, -1.0, -1.0], [0.0, 1.0, -1.0]]);
        tris.push([k, k + 1, k + 2]);
        tris.push([k + 3, k + 4, k + 5]);
        let n = 200usize;
        let dirs: Vec<[f64; 3]> = (0..n * n)
            .map(|i| {
                let (x, y) = ((i % n) as f64 / n as f64, (i / n) as f64 / n as f64);
                [0.5 * x - 0.2 + 0.01 * y, 0.5 * y - 0.3, 1.0 + 0.1 * x]
            })
            .collect();
        let max: Vec<f64> = (0..n * n)
            .map(|i| if i % 7 == 0 { 4.5 } else { 1e6 })
            .collect();
        let got = cast(&v, &tris, |p| p, &dirs, &max, false);
        let shadow = cast(&v, &tris, |p| p, &dirs, &max, true);
        let mut hits = 0;
        for i in 0..n * n {
            let want = brute(&v, &tris, dirs[i], max[i]);
            match (got[i], want) {
                (None, None) => {}
                (Some(h), Some((t, k))) => {
                    hits += 1;
                    assert!((h.t - t).abs() < 1e-9 * t, "ray {i}: t {} against {t}", h.t);
                    assert!(
                        h.triangle == k,
                        "ray {i}: triangle {} against {k}",
                        h.triangle
                    );
                }
                (g, w) => panic!("ray {i}: {g:?} against brute force {w:?}"),
            }
            assert_eq!(shadow[i].is_some(), want.is_some(), "shadow ray {i}");
        }
        assert!(hits > n * n / 4, "{hits} hits");
        // a translated frame gives the same hits
        let moved: Vec<[f64; 3]> = v.iter().map(|p| [p[0] + 10.0, p[1], p[2] - 2.0]).collect();
        let again = cast(
            &moved,
            &tris,
            |p| [p[0] - 10.0, p[1], p[2] + 2.0],
            &dirs,
            &max,
            false,
        );
        for i in 0..n * n {
            assert_eq!(
                again[i].map(|h| h.triangle),
                got[i].map(|h| h.triangle),
                "{i}"
            );
        }
        // rays the caller must cast another way
        let odd = cast(
            &v,
            &tris,
            |p| p,
            &[[0.0, 0.0, -1.0], [f64::NAN, 0.0, 1.0]],
            &[9.0; 2],
            false,
        );
        assert_eq!(odd, vec![None, None]);
    }
}
