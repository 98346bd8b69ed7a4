//! The five rays of the foot (metatarsal + phalanges of each toe) in the Visible Human
//! `Phalanges` surface, which holds all of them as one connected mesh: the metatarsal
//! heads of rays 2–5 touch and their smoothed surfaces are fused over ~8 mm.
//!
//! Method (documented in docs/pipeline.md):
//! 1. A foot frame: `axial` the principal axis of the surface, pointing to the toes;
//!    `ml` medio-lateral (from the spread of the five shafts, medial → lateral).
//! 2. The solid is voxelised (0.5 mm) and cut into 2 mm slabs across `axial`. The toe
//!    tips are the five most persistent maxima of the axial coordinate (0-dimensional
//!    persistence of its superlevel sets; the two toes nearest one another join first).
//! 3. In every slab where the connected components are exactly the rays still present
//!    (those whose tip lies further on), the components are the rays in medio-lateral
//!    order and give each ray's centre line there. Across slabs where rays touch the
//!    centre lines are interpolated, and a component containing one interpolated centre
//!    line is that ray's (three passes). A component holding several rays is split at
//!    the midpoints between their centre lines.
//! 4. The metatarsal head of a ray is the place of the largest inscribed ball (the
//!    inside distance transform) along the ray from the shafts to 60 % of the way to its
//!    tip: the head is wider than the shaft before it and the phalanges after it. Its
//!    centre is the MTP joint centre, and the joint's axis is medio-lateral,
//!    perpendicular to the ray.

use crate::error::{Error, Result};
use crate::geometry::vec3::{cross, dot, sub, unit};
use crate::geometry::{distance_transform, voxelize_into, Grid};
use converters::TriMesh;

/// Voxel size of the segmentation (mm).
const H: f64 = 0.5;
/// Slab thickness across the foot axis (mm).
const SLAB: f64 = 2.0;
/// Components smaller than this are crumbs (mm³).
const CRUMB: f64 = 4.0;
/// Minimum persistence of a toe tip (mm).
const TIP_PERSISTENCE: f64 = 5.0;
/// Share of the way from the shafts to a ray's tip where its metatarsal head is sought.
const HEAD_SPAN: f64 = 0.6;
/// How much wider than the ray's narrowest place after it the head must be (mm).
const HEAD_PROMINENCE: f64 = 0.4;

/// A labelled segmentation of the rays.
#[derive(Debug, Clone)]
pub struct Rays {
    /// The segmentation grid.
    pub grid: Grid,
    /// Per grid point: 0 outside the bone, `k + 1` inside ray `k` (0 = big toe).
    pub labels: Vec<u8>,
    /// Foot frame: origin (centroid), axial (to the toes), medio-lateral (medial →
    /// lateral), dorsal-or-plantar (`axial × ml`).
    pub origin: [f64; 3],
    pub axial: [f64; 3],
    pub ml: [f64; 3],
    /// Each toe's tip (world mm).
    pub tips: [[f64; 3]; 5],
    /// Centre of each metatarsal head (the MTP joint centre) and the radius of its
    /// largest inscribed ball (mm).
    pub heads: [[f64; 3]; 5],
    pub head_radius: [f64; 5],
    /// Each ray's shaft centre in the slab where the five shafts are apart.
    pub shafts: [[f64; 3]; 5],
}

/// Principal axis (largest variance) of a point set, by power iteration.
fn principal_axis(points: &[[f64; 3]], c: [f64; 3]) -> [f64; 3] {
    let mut m = [[0.0; 3]; 3];
    for p in points {
        let d = sub(*p, c);
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] += d[i] * d[j];
            }
        }
    }
    let mat = nalgebra::Matrix3::from_fn(|i, j| m[i][j]);
    let eig = nalgebra::SymmetricEigen::new(mat);
    let i = (0..3)
        .max_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]))
        .expect("three eigenvalues");
    let v = eig.eigenvectors.column(i);
    [v[0], v[1], v[2]]
}

struct UnionFind {
    parent: Vec<u32>,
}
impl UnionFind {
    fn find(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let p = self.parent[self.parent[x as usize] as usize];
            self.parent[x as usize] = p;
            x = p;
        }
        x
    }
}

/// The 26 neighbour offsets of a grid point.
fn neighbours(grid: &Grid, i: usize) -> impl Iterator<Item = usize> + '_ {
    let [nx, ny, nz] = grid.dims;
    let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
    (0..27).filter_map(move |t| {
        if t == 13 {
            return None;
        }
        let (dx, dy, dz) = (t % 3, (t / 3) % 3, t / 9);
        let (xx, yy, zz) = (x + dx, y + dy, z + dz);
        if xx == 0 || yy == 0 || zz == 0 || xx > nx || yy > ny || zz > nz {
            return None;
        }
        Some((xx - 1) + nx * ((yy - 1) + ny * (zz - 1)))
    })
}

/// Segments the rays of `mesh` (the closed `Phalanges` surface). `towards_toes` is any
/// direction pointing from the heel to the toes, `lateral` any direction from medial to
/// lateral (the ankle axis, medial → lateral malleolus).
pub fn segment(mesh: &TriMesh, towards_toes: [f64; 3], lateral: [f64; 3]) -> Result<Rays> {
    let pts: Vec<[f64; 3]> = mesh
        .points
        .positions
        .iter()
        .map(|p| p.map(|c| c as f64))
        .collect();
    let fail = |msg: String| Error::Param(format!("phantom: toe rays: {msg}"));
    if pts.is_empty() {
        return Err(fail("empty Phalanges surface".into()));
    }
    let c = pts
        .iter()
        .fold([0.0; 3], |a, p| [a[0] + p[0], a[1] + p[1], a[2] + p[2]])
        .map(|s| s / pts.len() as f64);
    let mut axial = unit(principal_axis(&pts, c));
    if dot(axial, towards_toes) < 0.0 {
        axial = axial.map(|v| -v);
    }
    let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
    for p in &pts {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let grid = Grid::covering(lo, hi, H, 2.0 * H);
    let n = grid.len();
    let mut inside = vec![false; n];
    voxelize_into(&grid, &mesh.points.positions, &mesh.triangles, &mut inside);
    let outside: Vec<bool> = inside.iter().map(|&b| !b).collect();
    let radius = distance_transform(&grid, &outside);
    let [nx, ny, _] = grid.dims;
    let point = |i: usize| grid.point(i % nx, (i / nx) % ny, i / (nx * ny));
    let s_of: Vec<f64> = (0..n).map(|i| dot(sub(point(i), c), axial)).collect();
    let cells: Vec<usize> = (0..n).filter(|&i| inside[i]).collect();
    if cells.is_empty() {
        return Err(fail("the surface encloses no volume".into()));
    }

    // toe tips: persistence of superlevel sets of the axial coordinate
    let mut order = cells.clone();
    order.sort_by(|&a, &b| s_of[b].total_cmp(&s_of[a]));
    let mut uf = UnionFind {
        parent: (0..n as u32).collect(),
    };
    let mut added = vec![false; n];
    let mut top = vec![0u32; n];
    let mut tips: Vec<(usize, f64)> = Vec::new();
    for &v in &order {
        added[v] = true;
        top[v] = v as u32;
        for w in neighbours(&grid, v) {
            if !added[w] {
                continue;
            }
            let (rv, rw) = (uf.find(v as u32), uf.find(w as u32));
            if rv == rw {
                continue;
            }
            let (tv, tw) = (top[rv as usize] as usize, top[rw as usize] as usize);
            let (young, old) = if s_of[tv] < s_of[tw] {
                (rv, rw)
            } else {
                (rw, rv)
            };
            let t = top[young as usize] as usize;
            let persistence = s_of[t] - s_of[v];
            if persistence > TIP_PERSISTENCE {
                tips.push((t, persistence));
            }
            uf.parent[young as usize] = old;
        }
    }
    tips.push((order[0], f64::INFINITY));
    tips.sort_by(|a, b| b.1.total_cmp(&a.1));
    if tips.len() < 5 {
        return Err(fail(format!(
            "found {} toe tips (superlevel maxima persisting over {TIP_PERSISTENCE} mm), expected 5",
            tips.len()
        )));
    }
    tips.truncate(5);

    // slabs and their connected components
    let s_min = cells.iter().map(|&i| s_of[i]).fold(f64::MAX, f64::min);
    let s_max = cells.iter().map(|&i| s_of[i]).fold(f64::MIN, f64::max);
    let n_slabs = ((s_max - s_min) / SLAB).floor() as usize + 1;
    let slab_of = |i: usize| (((s_of[i] - s_min) / SLAB).floor() as usize).min(n_slabs - 1);
    let mut comp = vec![u32::MAX; n];
    // per slab: components as (voxel list)
    let mut slabs: Vec<Vec<Vec<usize>>> = vec![Vec::new(); n_slabs];
    let min_cells = (CRUMB / H.powi(3)).ceil() as usize;
    let mut next = 0u32;
    for &start in &cells {
        if comp[start] != u32::MAX {
            continue;
        }
        let sl = slab_of(start);
        let mut members = vec![start];
        comp[start] = next;
        let mut head = 0;
        while head < members.len() {
            let v = members[head];
            head += 1;
            for w in neighbours(&grid, v) {
                if inside[w] && comp[w] == u32::MAX && slab_of(w) == sl {
                    comp[w] = next;
                    members.push(w);
                }
            }
        }
        next += 1;
        if members.len() >= min_cells {
            slabs[sl].push(members);
        }
    }
    // a first medio-lateral direction: from the most medial to the most lateral tip,
    // refined below from the shafts
    let lateral_unit = {
        let l = sub(lateral, axial.map(|a| a * dot(lateral, axial)));
        unit(l)
    };
    let m_of = |i: usize, ml: [f64; 3]| dot(sub(point(i), c), ml);
    let mean_of = |members: &[usize]| {
        members
            .iter()
            .fold([0.0; 3], |a, &i| {
                let p = point(i);
                [a[0] + p[0], a[1] + p[1], a[2] + p[2]]
            })
            .map(|s| s / members.len() as f64)
    };
    // the shafts: the first (most proximal) slab with exactly five components
    let shaft_slab = (0..n_slabs)
        .find(|&s| slabs[s].len() == 5)
        .ok_or_else(|| fail("no slab across the foot shows five separate metatarsals".into()))?;
    let mut shafts: Vec<[f64; 3]> = slabs[shaft_slab].iter().map(|m| mean_of(m)).collect();
    shafts.sort_by(|a, b| dot(*a, lateral_unit).total_cmp(&dot(*b, lateral_unit)));
    let ml = unit({
        let d = sub(shafts[4], shafts[0]);
        sub(d, axial.map(|a| a * dot(d, axial)))
    });
    let mut tips: Vec<usize> = tips.iter().map(|t| t.0).collect();
    tips.sort_by(|&a, &b| m_of(a, ml).total_cmp(&m_of(b, ml)));
    let tip_s: Vec<f64> = tips.iter().map(|&t| s_of[t]).collect();

    // centre lines
    let mid = |s: usize| s_min + (s as f64 + 0.5) * SLAB;
    let present = |s: usize| -> Vec<usize> { (0..5).filter(|&k| tip_s[k] > mid(s)).collect() };
    // per slab and component: (mean m, min m, max m)
    let stats: Vec<Vec<(f64, f64, f64)>> = slabs
        .iter()
        .map(|cs| {
            cs.iter()
                .map(|m| {
                    let ms: Vec<f64> = m.iter().map(|&i| m_of(i, ml)).collect();
                    (
                        ms.iter().sum::<f64>() / ms.len() as f64,
                        ms.iter().copied().fold(f64::MAX, f64::min),
                        ms.iter().copied().fold(f64::MIN, f64::max),
                    )
                })
                .collect()
        })
        .collect();
    let mut centre: Vec<[Option<f64>; 5]> = vec![[None; 5]; n_slabs];
    for s in 0..n_slabs {
        let pr = present(s);
        if !pr.is_empty() && stats[s].len() == pr.len() {
            let mut idx: Vec<usize> = (0..stats[s].len()).collect();
            idx.sort_by(|&a, &b| stats[s][a].0.total_cmp(&stats[s][b].0));
            for (j, &k) in idx.iter().zip(&pr) {
                centre[s][k] = Some(stats[s][*j].0);
            }
        }
    }
    let interpolate = |centre: &[[Option<f64>; 5]]| -> Result<Vec<[f64; 5]>> {
        let mut out = vec![[0.0; 5]; n_slabs];
        for k in 0..5 {
            let known: Vec<(usize, f64)> = (0..n_slabs)
                .filter_map(|s| centre[s][k].map(|m| (s, m)))
                .collect();
            if known.is_empty() {
                return Err(fail(format!(
                    "ray {} is never apart from its neighbours",
                    k + 1
                )));
            }
            for (s, o) in out.iter_mut().enumerate() {
                let after = known.partition_point(|&(t, _)| t < s);
                o[k] = if after == 0 {
                    known[0].1
                } else if after == known.len() {
                    known[known.len() - 1].1
                } else {
                    let (s0, m0) = known[after - 1];
                    let (s1, m1) = known[after];
                    m0 + (m1 - m0) * (s - s0) as f64 / (s1 - s0).max(1) as f64
                };
            }
        }
        Ok(out)
    };
    for _ in 0..3 {
        let line = interpolate(&centre)?;
        for s in 0..n_slabs {
            for &(mean, a, b) in &stats[s] {
                let within: Vec<usize> = present(s)
                    .into_iter()
                    .filter(|&k| line[s][k] >= a && line[s][k] <= b)
                    .collect();
                if within.len() == 1 && centre[s][within[0]].is_none() {
                    centre[s][within[0]] = Some(mean);
                }
            }
        }
    }
    let line = interpolate(&centre)?;

    // labels
    let mut labels = vec![0u8; n];
    let longest = (0..5)
        .max_by(|&a, &b| tip_s[a].total_cmp(&tip_s[b]))
        .expect("five");
    for s in 0..n_slabs {
        let pr = present(s);
        for (members, &(_, a, b)) in slabs[s].iter().zip(&stats[s]) {
            let mut ks: Vec<usize> = pr
                .iter()
                .copied()
                .filter(|&k| line[s][k] >= a && line[s][k] <= b)
                .collect();
            if ks.is_empty() {
                ks = if pr.is_empty() {
                    vec![longest]
                } else {
                    pr.clone()
                };
            }
            for &i in members {
                let m = m_of(i, ml);
                let k = *ks
                    .iter()
                    .min_by(|&&x, &&y| (m - line[s][x]).abs().total_cmp(&(m - line[s][y]).abs()))
                    .expect("a ray");
                labels[i] = k as u8 + 1;
            }
        }
    }
    // crumbs take the label of a labelled neighbour (repeat until none changes)
    loop {
        let mut changed = false;
        for &i in &cells {
            if labels[i] == 0 {
                if let Some(w) = neighbours(&grid, i).find(|&w| labels[w] != 0) {
                    labels[i] = labels[w];
                    changed = true;
                }
            }
        }
        if !changed {
            break;
        }
    }

    // metatarsal heads: first prominent peak of the inscribed radius along each ray
    let s_start = mid(shaft_slab);
    let mut heads = [[0.0; 3]; 5];
    let mut head_radius = [0.0; 5];
    for k in 0..5 {
        let bins = ((tip_s[k] - s_start) / 1.0).ceil().max(1.0) as usize;
        let mut best: Vec<(f64, usize)> = vec![(0.0, usize::MAX); bins];
        for &i in &cells {
            if labels[i] as usize != k + 1 || s_of[i] < s_start || s_of[i] >= tip_s[k] {
                continue;
            }
            let b = (((s_of[i] - s_start) / 1.0) as usize).min(bins - 1);
            let r = radius[i] as f64;
            if r > best[b].0 {
                best[b] = (r, i);
            }
        }
        let v: Vec<f64> = best.iter().map(|b| b.0).collect();
        // the widest place of the ray's first HEAD_SPAN (a head is wider than the shaft
        // before it and the phalanges after it; the first prominent peak was not robust:
        // the fifth ray's shaft slab can already be at its head, whose rise then lies
        // before the profile, and the base of its proximal phalanx was taken)
        let span = ((HEAD_SPAN * bins as f64).ceil() as usize).clamp(1, bins);
        let p = (0..span).fold(0, |m, i| if v[i] > v[m] { i } else { m });
        if p + 1 >= span || v[p] - v[p..].iter().copied().fold(f64::MAX, f64::min) < HEAD_PROMINENCE
        {
            return Err(fail(format!(
                "no metatarsal head (a widest place of the inscribed radius before {:.0} % of the way to the tip) along ray {}",
                100.0 * HEAD_SPAN,
                k + 1
            )));
        }
        heads[k] = point(best[p].1);
        head_radius[k] = best[p].0;
    }
    let arr = |v: &[[f64; 3]]| -> [[f64; 3]; 5] { [v[0], v[1], v[2], v[3], v[4]] };
    Ok(Rays {
        tips: arr(&tips.iter().map(|&t| point(t)).collect::<Vec<_>>()),
        heads,
        head_radius,
        shafts: arr(&shafts),
        grid,
        labels,
        origin: c,
        axial,
        ml,
    })
}

impl Rays {
    /// The label (0 = none, `k + 1` = ray `k`) at a world point (nearest grid point).
    pub fn label_at(&self, p: [f64; 3]) -> u8 {
        let g = &self.grid;
        let mut idx = 0usize;
        let mut stride = 1usize;
        for a in 0..3 {
            let t = ((p[a] - g.origin[a]) / g.h).round();
            if t < 0.0 || t >= g.dims[a] as f64 {
                return 0;
            }
            idx += t as usize * stride;
            stride *= g.dims[a];
        }
        self.labels[idx]
    }

    /// The MTP joints: centre of each metatarsal head; axis perpendicular to the ray
    /// (shaft → head) and to `up` (the floor's normal), pointing medial → lateral.
    pub fn mtp_joints(&self, up: [f64; 3]) -> Vec<super::Joint> {
        (0..5)
            .map(|k| {
                let dir = unit(sub(self.heads[k], self.shafts[k]));
                let mut axis = unit(cross(dir, up));
                if dot(axis, self.ml) < 0.0 {
                    axis = axis.map(|a| -a);
                }
                super::Joint {
                    name: format!("mtp{}", k + 1),
                    centre: self.heads[k],
                    axis,
                }
            })
            .collect()
    }

    /// The dorsal-or-plantar direction of the foot frame (`axial × ml`).
    pub fn normal(&self) -> [f64; 3] {
        cross(self.axial, self.ml)
    }
}
