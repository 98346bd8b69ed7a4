//! Plain geometry on grids and meshes: solid voxelisation of closed meshes, Euclidean
//! distance transforms, iso-surfaces by marching tetrahedra, and mesh checks; spline axes
//! and generalized cylinders in [`cylinder`] (elliptic sections, the phantom's) and
//! [`sweep`] (discrete sections of any star-shaped contour, the anatomy's).

pub mod crop;
pub mod cylinder;
pub mod pencil;
pub mod plane;
pub mod quality;
pub mod remesh;
pub mod sweep;
pub mod vec3;
pub use cylinder::{GeneralizedCylinder, Section, Spline};
pub use sweep::{Profile, Sweep, SweepSection, SweepSpec};
pub use vec3::{add, axpy, cross, dist, dot, norm, scale, sub, unit, unit_recip};

use rayon::prelude::*;
use std::collections::HashMap;

/// A regular grid of `dims` points from `origin` with spacing `h` (mm); index
/// `x + nx·(y + ny·z)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    pub origin: [f64; 3],
    pub h: f64,
    pub dims: [usize; 3],
}

impl Grid {
    pub fn len(&self) -> usize {
        self.dims.iter().product()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn point(&self, i: usize, j: usize, k: usize) -> [f64; 3] {
        [
            self.origin[0] + i as f64 * self.h,
            self.origin[1] + j as f64 * self.h,
            self.origin[2] + k as f64 * self.h,
        ]
    }
    /// A grid covering `lo..hi` with a margin.
    pub fn covering(lo: [f64; 3], hi: [f64; 3], h: f64, margin: f64) -> Grid {
        let origin = [lo[0] - margin, lo[1] - margin, lo[2] - margin];
        let dims = [0, 1, 2].map(|a| ((hi[a] - lo[a] + 2.0 * margin) / h).ceil() as usize + 1);
        Grid { origin, h, dims }
    }
}

/// Marks the grid points inside a closed triangle mesh (parity of crossings along +x,
/// per row of points), OR-ing into `inside`.
pub fn voxelize_into(
    grid: &Grid,
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    inside: &mut [bool],
) {
    let [nx, ny, nz] = grid.dims;
    let h = grid.h;
    // crossings (row, x) of every row ray with every triangle
    let mut cross: Vec<(u32, f64)> = triangles
        .par_iter()
        .flat_map_iter(|t| {
            let p = t.map(|i| positions[i as usize].map(|c| c as f64));
            let (ymin, ymax) = (
                p.iter().map(|v| v[1]).fold(f64::MAX, f64::min),
                p.iter().map(|v| v[1]).fold(f64::MIN, f64::max),
            );
            let (zmin, zmax) = (
                p.iter().map(|v| v[2]).fold(f64::MAX, f64::min),
                p.iter().map(|v| v[2]).fold(f64::MIN, f64::max),
            );
            let j0 = ((ymin - grid.origin[1]) / h).ceil().max(0.0) as usize;
            let j1 = (((ymax - grid.origin[1]) / h).floor() as isize).min(ny as isize - 1);
            let k0 = ((zmin - grid.origin[2]) / h).ceil().max(0.0) as usize;
            let k1 = (((zmax - grid.origin[2]) / h).floor() as isize).min(nz as isize - 1);
            let mut out = Vec::new();
            if j1 < j0 as isize || k1 < k0 as isize {
                return out.into_iter();
            }
            for k in k0..=k1 as usize {
                for j in j0..=j1 as usize {
                    // rows are nudged off the lattice so no ray passes exactly through an edge
                    let y = grid.origin[1] + j as f64 * h + 1.234_567e-7 * h;
                    let z = grid.origin[2] + k as f64 * h + 2.345_678e-7 * h;
                    let e = |a: [f64; 3], b: [f64; 3]| {
                        (b[1] - a[1]) * (z - a[2]) - (b[2] - a[2]) * (y - a[1])
                    };
                    let (w0, w1, w2) = (e(p[1], p[2]), e(p[2], p[0]), e(p[0], p[1]));
                    if (w0 > 0.0 && w1 > 0.0 && w2 > 0.0) || (w0 < 0.0 && w1 < 0.0 && w2 < 0.0) {
                        let s = w0 + w1 + w2;
                        let x = (w0 * p[0][0] + w1 * p[1][0] + w2 * p[2][0]) / s;
                        out.push(((j + ny * k) as u32, x));
                    }
                }
            }
            out.into_iter()
        })
        .collect();
    cross.par_sort_unstable_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let mut i = 0;
    while i < cross.len() {
        let row = cross[i].0;
        let mut end = i;
        while end < cross.len() && cross[end].0 == row {
            end += 1;
        }
        let base = row as usize * nx;
        let mut k = i;
        while k + 1 < end {
            let (a, b) = (cross[k].1, cross[k + 1].1);
            let ia = ((a - grid.origin[0]) / h).ceil().max(0.0) as usize;
            let ib = (((b - grid.origin[0]) / h).floor() as isize).min(nx as isize - 1);
            if ib >= ia as isize {
                for v in &mut inside[base + ia..=base + ib as usize] {
                    *v = true;
                }
            }
            k += 2;
        }
        i = end;
    }
}

/// One thread's buffers for the 1-D transforms of lines of `n` values.
struct DtScratch {
    f: Vec<f64>,
    d: Vec<f64>,
    v: Vec<usize>,
    z: Vec<f64>,
}

impl DtScratch {
    fn new(n: usize) -> Self {
        DtScratch {
            f: vec![0.0; n],
            d: vec![0.0; n],
            v: vec![0; n],
            z: vec![0.0; n + 1],
        }
    }

    /// Transforms column `x` of the `n` rows of `width` in `tile` (read whole, then
    /// written).
    fn column(&mut self, tile: &mut [f64], n: usize, width: usize, x: usize) {
        for t in 0..n {
            self.f[t] = tile[t * width + x];
        }
        dt1(&self.f, &mut self.d, &mut self.v, &mut self.z);
        for t in 0..n {
            tile[t * width + x] = self.d[t];
        }
    }
}

/// 1-D squared distance transform (Felzenszwalb & Huttenlocher) of `f` into `d`.
fn dt1(f: &[f64], d: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        if !f[q].is_finite() {
            continue;
        }
        loop {
            let p = v[k];
            if !f[p].is_finite() {
                // replace an infinite parabola
                v[k] = q;
                z[k + 1] = f64::INFINITY;
                break;
            }
            let s =
                ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64)) / (2.0 * (q as f64 - p as f64));
            if s <= z[k] && k > 0 {
                k -= 1;
                continue;
            }
            if s <= z[k] {
                v[k] = q;
                z[k + 1] = f64::INFINITY;
                break;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = f64::INFINITY;
            break;
        }
    }
    k = 0;
    for (q, dq) in d.iter_mut().enumerate() {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        *dq = if f[p].is_finite() {
            (q as f64 - p as f64).powi(2) + f[p]
        } else {
            f64::INFINITY
        };
    }
}

/// Euclidean distance (mm) from every grid point to the nearest point marked in `sites`.
pub fn distance_transform(grid: &Grid, sites: &[bool]) -> Vec<f32> {
    let [nx, ny, nz] = grid.dims;
    let mut g: Vec<f64> = sites
        .iter()
        .map(|&s| if s { 0.0 } else { f64::INFINITY })
        .collect();
    // along x: contiguous rows
    g.par_chunks_mut(nx).for_each(|row| {
        let f = row.to_vec();
        let (mut v, mut z) = (vec![0usize; nx], vec![0f64; nx + 1]);
        dt1(&f, row, &mut v, &mut z);
    });
    // along y: each z-slab alone, its lines (one per x) its columns
    g.par_chunks_mut(nx * ny).for_each_init(
        || DtScratch::new(ny),
        |w, slab| {
            for x in 0..nx {
                w.column(slab, ny, nx, x);
            }
        },
    );
    // along z: per y, the tile of its nz rows of nx (each row contiguous in g), its lines
    // (one per x) transformed in the tile, the rows copied back
    let tiles: Vec<Vec<f64>> = (0..ny)
        .into_par_iter()
        .map_init(
            || DtScratch::new(nz),
            |w, y| {
                let mut tile = Vec::with_capacity(nz * nx);
                for t in 0..nz {
                    let at = t * nx * ny + y * nx;
                    tile.extend_from_slice(&g[at..at + nx]);
                }
                for x in 0..nx {
                    w.column(&mut tile, nz, nx, x);
                }
                tile
            },
        )
        .collect();
    for (y, tile) in tiles.iter().enumerate() {
        for t in 0..nz {
            let at = t * nx * ny + y * nx;
            g[at..at + nx].copy_from_slice(&tile[t * nx..(t + 1) * nx]);
        }
    }
    g.into_iter().map(|v| (v.sqrt() * grid.h) as f32).collect()
}

/// The normalised weights k_{−r..=r} of a Gaussian of σ = `s` cells, r = ⌈3s⌉.
pub(crate) fn gaussian_kernel(s: f64) -> (isize, Vec<f32>) {
    let r = (3.0 * s).ceil() as isize;
    let k: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * s * s)).exp() as f32)
        .collect();
    let sum: f32 = k.iter().sum();
    (r, k.iter().map(|v| v / sum).collect())
}

/// Separable Gaussian blur of a grid field, σ in mm (borders clamped).
///
/// Each output is Σ_j k_j · f(t + j − r) with j ascending, clamped at the borders. Along
/// x the lines are contiguous; along y and z a whole run of `stride` outputs takes the
/// same weighted rows, so the inner loop runs over contiguous memory (same sums in the
/// same order as a per-element loop, so bit for bit the same field).
pub fn gaussian_blur(grid: &Grid, field: &mut [f32], sigma: f64) {
    if sigma <= 0.0 {
        return;
    }
    let (r, k) = gaussian_kernel(sigma / grid.h);
    let [nx, ny, nz] = grid.dims;
    let clamp = |t: usize, j: usize, n: usize| {
        (t as isize + j as isize - r).clamp(0, n as isize - 1) as usize
    };
    let mut src = vec![0.0f32; field.len()];
    if nx > 1 {
        src.copy_from_slice(field);
        let inner = (r as usize).min(nx)..nx.saturating_sub(r as usize);
        field
            .par_chunks_mut(nx)
            .zip(src.par_chunks(nx))
            .for_each(|(out, line)| {
                // away from the borders the taps run over contiguous memory, one weight at
                // a time over the whole run (each output's sum in the same order as at the
                // borders: j ascending from 0)
                if !inner.is_empty() {
                    let run = &mut out[inner.clone()];
                    let len = run.len();
                    run.fill(0.0);
                    for (j, w) in k.iter().enumerate() {
                        let from = inner.start + j - r as usize;
                        for (o, v) in run.iter_mut().zip(&line[from..from + len]) {
                            *o += w * v;
                        }
                    }
                }
                for t in (0..nx).filter(|t| !inner.contains(t)) {
                    let mut acc = 0.0f32;
                    for (j, w) in k.iter().enumerate() {
                        acc += w * line[clamp(t, j, nx)];
                    }
                    out[t] = acc;
                }
            });
    }
    for (n, stride) in [(ny, nx), (nz, nx * ny)] {
        if n == 1 {
            continue; // a flat axis (an image): nothing to blur
        }
        src.copy_from_slice(field);
        field
            .par_chunks_mut(stride)
            .enumerate()
            .for_each(|(c, out)| {
                let (block, t) = (c / n, c % n);
                let base = block * n * stride;
                out.fill(0.0);
                for (j, w) in k.iter().enumerate() {
                    let at = base + clamp(t, j, n) * stride;
                    for (o, v) in out.iter_mut().zip(&src[at..at + stride]) {
                        *o += w * v;
                    }
                }
            });
    }
}

/// The component root of every vertex (union–find over the triangles' vertices).
fn vertex_roots(n_vertices: usize, triangles: &[[u32; 3]]) -> Vec<u32> {
    let mut parent: Vec<u32> = (0..n_vertices as u32).collect();
    fn find(p: &mut [u32], mut x: u32) -> u32 {
        while p[x as usize] != x {
            p[x as usize] = p[p[x as usize] as usize];
            x = p[x as usize];
        }
        x
    }
    for t in triangles {
        let a = find(&mut parent, t[0]);
        for &v in &t[1..] {
            let b = find(&mut parent, v);
            parent[b as usize] = a;
        }
    }
    (0..n_vertices as u32)
        .map(|v| find(&mut parent, v))
        .collect()
}

/// Number of connected components of a triangle mesh (through shared vertices).
pub fn components(n_vertices: usize, triangles: &[[u32; 3]]) -> usize {
    let roots = vertex_roots(n_vertices, triangles);
    let set: std::collections::HashSet<u32> =
        triangles.iter().map(|t| roots[t[0] as usize]).collect();
    set.len()
}

/// The triangles of the largest connected component (by triangle count), with their
/// vertices renumbered.
pub fn largest_component(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let n = positions.len();
    let vroots = vertex_roots(n, triangles);
    let roots: Vec<u32> = triangles.iter().map(|t| vroots[t[0] as usize]).collect();
    let mut count: HashMap<u32, usize> = HashMap::new();
    for &r in &roots {
        *count.entry(r).or_insert(0) += 1;
    }
    let Some((&best, _)) = count
        .iter()
        .max_by_key(|(&r, &c)| (c, std::cmp::Reverse(r)))
    else {
        return (Vec::new(), Vec::new());
    };
    let mut map = vec![u32::MAX; n];
    let mut verts = Vec::new();
    let mut tris = Vec::new();
    for (t, &r) in triangles.iter().zip(&roots) {
        if r != best {
            continue;
        }
        tris.push(t.map(|v| {
            if map[v as usize] == u32::MAX {
                map[v as usize] = verts.len() as u32;
                verts.push(positions[v as usize]);
            }
            map[v as usize]
        }));
    }
    (verts, tris)
}

/// The closed iso-surface `field = 0` (negative inside) by marching tetrahedra over the
/// Freudenthal split of every cell, so neighbouring cells agree and the surface is
/// watertight and manifold; triangles face the positive side.
pub fn iso_surface(grid: &Grid, field: &[f32]) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    iso_surface_at(grid, [0; 3], field)
}

/// [`iso_surface`] of a box of a larger grid: `field` holds the `grid.dims` points from
/// the grid's point `offset` on (positions `grid.point` of the offset indices, the same
/// as over the whole grid).
pub fn iso_surface_at(
    grid: &Grid,
    offset: [usize; 3],
    field: &[f32],
) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let [nx, ny, nz] = grid.dims;
    let idx = |i: usize, j: usize, k: usize| i + nx * (j + ny * k);
    let pos_of = |v: usize| {
        let (i, j, k) = (v % nx, (v / nx) % ny, v / (nx * ny));
        grid.point(i + offset[0], j + offset[1], k + offset[2])
    };
    // the six tetrahedra of the Freudenthal split: paths along permuted axes
    const PERMS: [[usize; 3]; 6] = [
        [0, 1, 2],
        [0, 2, 1],
        [1, 0, 2],
        [1, 2, 0],
        [2, 0, 1],
        [2, 1, 0],
    ];
    let cells: Vec<(Vec<([usize; 2], [usize; 2], [usize; 2])>, ())> = (0..nz - 1)
        .into_par_iter()
        .map(|k| {
            let mut tris = Vec::new();
            for j in 0..ny - 1 {
                for i in 0..nx - 1 {
                    let c = [i, j, k];
                    let corners = [0usize, 1, 2, 3, 4, 5, 6, 7]
                        .map(|b| idx(i + (b & 1), j + ((b >> 1) & 1), k + ((b >> 2) & 1)));
                    let neg = corners.iter().filter(|&&v| field[v] < 0.0).count();
                    if neg == 0 || neg == 8 {
                        continue;
                    }
                    for perm in PERMS {
                        let mut p = c;
                        let mut t = [idx(p[0], p[1], p[2]); 4];
                        for (s, &a) in perm.iter().enumerate() {
                            p[a] += 1;
                            t[s + 1] = idx(p[0], p[1], p[2]);
                        }
                        let (ins, outs): (Vec<usize>, Vec<usize>) =
                            t.iter().partition(|&&v| field[v] < 0.0);
                        let e = |a: usize, b: usize| [a.min(b), a.max(b)];
                        // orientation from the tetrahedron's corners (exact lattice points):
                        // the surface cuts the edges monotonically, so the cycle's sense
                        // relative to inside/outside is that of the corner configuration
                        let gp = |v: usize| pos_of(v);
                        let faces_out = |q: [[f64; 3]; 3], out_dir: [f64; 3]| {
                            let u = sub(q[1], q[0]);
                            let w = sub(q[2], q[0]);
                            dot(cross(u, w), out_dir) > 0.0
                        };
                        match ins.len() {
                            1 | 3 => {
                                let (apex, base): (usize, &Vec<usize>) = if ins.len() == 1 {
                                    (ins[0], &outs)
                                } else {
                                    (outs[0], &ins)
                                };
                                let q = [gp(base[0]), gp(base[1]), gp(base[2])];
                                let ap = gp(apex);
                                // outward: away from an inside apex, towards an outside apex
                                let dir = if ins.len() == 1 {
                                    sub(q[0], ap)
                                } else {
                                    sub(ap, q[0])
                                };
                                let (x, y, z) =
                                    (e(apex, base[0]), e(apex, base[1]), e(apex, base[2]));
                                tris.push(if faces_out(q, dir) {
                                    (x, y, z)
                                } else {
                                    (x, z, y)
                                });
                            }
                            2 => {
                                let (a, b, c2, d) = (
                                    e(ins[0], outs[0]),
                                    e(ins[0], outs[1]),
                                    e(ins[1], outs[1]),
                                    e(ins[1], outs[0]),
                                );
                                let mid = |x: usize, y: usize| {
                                    let (p, q) = (gp(x), gp(y));
                                    [
                                        (p[0] + q[0]) / 2.0,
                                        (p[1] + q[1]) / 2.0,
                                        (p[2] + q[2]) / 2.0,
                                    ]
                                };
                                let (ma, mb, md) = (
                                    mid(ins[0], outs[0]),
                                    mid(ins[0], outs[1]),
                                    mid(ins[1], outs[0]),
                                );
                                let (pi, po) = (mid(ins[0], ins[1]), mid(outs[0], outs[1]));
                                if faces_out([ma, mb, md], sub(po, pi)) {
                                    tris.push((a, b, c2));
                                    tris.push((a, c2, d));
                                } else {
                                    tris.push((a, c2, b));
                                    tris.push((a, d, c2));
                                }
                            }
                            _ => {}
                        }
                    }
                }
            }
            (tris, ())
        })
        .collect();
    let mut vid: HashMap<[usize; 2], u32> = HashMap::new();
    let mut verts: Vec<[f32; 3]> = Vec::new();
    let mut vertex = |e: [usize; 2]| -> u32 {
        *vid.entry(e).or_insert_with(|| {
            let (fa, fb) = (field[e[0]] as f64, field[e[1]] as f64);
            let t = (fa / (fa - fb)).clamp(0.0, 1.0);
            let (pa, pb) = (pos_of(e[0]), pos_of(e[1]));
            verts.push([0, 1, 2].map(|a| (pa[a] + t * (pb[a] - pa[a])) as f32));
            (verts.len() - 1) as u32
        })
    };
    let mut raw = Vec::new();
    for (tris, _) in cells {
        for (a, b, c) in tris {
            raw.push((vertex(a), vertex(b), vertex(c), a));
        }
    }
    let out: Vec<[u32; 3]> = raw.into_iter().map(|(a, b, c, _)| [a, b, c]).collect();
    (verts, out)
}

/// Counts edges by how many triangles share them: (edges shared by exactly two, others).
pub fn edge_sharing(triangles: &[[u32; 3]]) -> (usize, usize) {
    let mut m: HashMap<(u32, u32), u32> = HashMap::new();
    for t in triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *m.entry((a.min(b), a.max(b))).or_insert(0) += 1;
        }
    }
    let two = m.values().filter(|&&c| c == 2).count();
    (two, m.len() - two)
}

/// True when every edge is shared by two triangles with opposite directions (a closed,
/// consistently oriented surface) and every vertex's triangles form one fan.
pub fn is_closed_manifold(triangles: &[[u32; 3]]) -> bool {
    let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
    for t in triangles {
        for k in 0..3 {
            *directed.entry((t[k], t[(k + 1) % 3])).or_insert(0) += 1;
        }
    }
    if directed
        .iter()
        .any(|(&(a, b), &c)| c != 1 || directed.get(&(b, a)) != Some(&1))
    {
        return false;
    }
    // vertex links: the opposite edges around each vertex form a single cycle
    let mut link: HashMap<u32, Vec<(u32, u32)>> = HashMap::new();
    for t in triangles {
        for k in 0..3 {
            link.entry(t[k])
                .or_default()
                .push((t[(k + 1) % 3], t[(k + 2) % 3]));
        }
    }
    link.values().all(|edges| {
        let next: HashMap<u32, u32> = edges.iter().copied().collect();
        let start = edges[0].0;
        let (mut cur, mut n) = (start, 0);
        loop {
            match next.get(&cur) {
                Some(&nx) => {
                    cur = nx;
                    n += 1;
                    if cur == start {
                        break;
                    }
                    if n > edges.len() {
                        return false;
                    }
                }
                None => return false,
            }
        }
        n == edges.len()
    })
}

/// Enclosed volume of a closed, outward-oriented mesh (mm³).
pub fn volume(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> f64 {
    triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| positions[i as usize].map(|v| v as f64));
            (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                + a[2] * (b[0] * c[1] - b[1] * c[0]))
                / 6.0
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The per-element separable blur the line-wise one replaced.
    fn blur_per_element(grid: &Grid, field: &mut [f32], sigma: f64) {
        let (r, k) = gaussian_kernel(sigma / grid.h);
        let [nx, ny, nz] = grid.dims;
        for (n, stride) in [(nx, 1usize), (ny, nx), (nz, nx * ny)] {
            if n == 1 {
                continue;
            }
            let src = field.to_vec();
            for (i, out) in field.iter_mut().enumerate() {
                let t = (i / stride) % n;
                let base = i - t * stride;
                let mut acc = 0.0f32;
                for (j, w) in k.iter().enumerate() {
                    let tt = (t as isize + j as isize - r).clamp(0, n as isize - 1) as usize;
                    acc += w * src[base + tt * stride];
                }
                *out = acc;
            }
        }
    }

    #[test]
    fn line_wise_blur_equals_the_per_element_sums_bit_for_bit() {
        for (dims, sigma) in [
            ([17, 9, 6], 1.3),
            ([40, 31, 1], 0.5),
            ([1, 5, 12], 2.0),
            ([3, 1, 1], 0.7),
        ] {
            let grid = Grid {
                origin: [0.0; 3],
                h: 0.8,
                dims,
            };
            let n = grid.len();
            let mut x = 0x2545_f491_4f6c_dd1du64;
            let f: Vec<f32> = (0..n)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    (x >> 40) as f32 / 65536.0 - 64.0
                })
                .collect();
            let (mut a, mut b) = (f.clone(), f);
            gaussian_blur(&grid, &mut a, sigma);
            blur_per_element(&grid, &mut b, sigma);
            assert_eq!(a, b, "{dims:?} σ {sigma}");
        }
    }
}
