//! Chessboard inner-corner detection with sub-pixel refinement.
//!
//! 1. **Candidates**: saddle points of the smoothed image: the Hessian's determinant is
//!    strongly negative at an X-junction of a chessboard and near zero on edges, so
//!    `−det H` (σ = 2 px) is the response; local maxima above a fraction of the strongest.
//! 2. **X-test**: around each candidate, a ring of samples at two radii must split into
//!    exactly four alternating dark/bright arcs that are point-symmetric (as an
//!    X-junction's are, whatever the perspective); the arcs' boundaries give the
//!    junction's two edge directions. Illumination only needs to be locally monotone.
//! 3. **Lattice growth**: from a seed, neighbours are the nearest candidates along the
//!    edge directions; the lattice grows breadth-first, each new corner predicted by
//!    extrapolating its neighbours (so perspective and lens distortion are followed) and
//!    accepted within 35 % of the local spacing. The board is found when a full
//!    `cols × rows` lattice grows.
//! 4. **Sub-pixel**: each corner is refined like OpenCV's `cornerSubPix`: the point where
//!    every image gradient in a Gaussian window is orthogonal to the line joining it to
//!    the corner, iterated to 0.005 px.

/// A grey image, row-major `f32`.
#[derive(Debug, Clone, PartialEq)]
pub struct Gray {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Gray {
    pub fn new(width: usize, height: usize, data: Vec<f32>) -> Gray {
        assert_eq!(data.len(), width * height, "image size");
        Gray {
            width,
            height,
            data,
        }
    }
    fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }
    /// Bilinear sample (clamped to the image).
    pub fn sample(&self, x: f64, y: f64) -> f64 {
        let x = x.clamp(0.0, (self.width - 1) as f64);
        let y = y.clamp(0.0, (self.height - 1) as f64);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let a = self.at(x0, y0) as f64 * (1.0 - fx) + self.at(x1, y0) as f64 * fx;
        let b = self.at(x0, y1) as f64 * (1.0 - fx) + self.at(x1, y1) as f64 * fx;
        a * (1.0 - fy) + b * fy
    }
    /// Separable Gaussian blur.
    pub fn blurred(&self, sigma: f64) -> Gray {
        let r = (3.0 * sigma).ceil() as isize;
        let k: Vec<f64> = (-r..=r)
            .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())
            .collect();
        let s: f64 = k.iter().sum();
        let k: Vec<f32> = k.iter().map(|v| (v / s) as f32).collect();
        let (w, h) = (self.width as isize, self.height as isize);
        let mut tmp = vec![0f32; self.data.len()];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0f32;
                for (i, kv) in k.iter().enumerate() {
                    let xx = (x + i as isize - r).clamp(0, w - 1);
                    acc += kv * self.data[(y * w + xx) as usize];
                }
                tmp[(y * w + x) as usize] = acc;
            }
        }
        let mut out = vec![0f32; self.data.len()];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0f32;
                for (i, kv) in k.iter().enumerate() {
                    let yy = (y + i as isize - r).clamp(0, h - 1);
                    acc += kv * tmp[(yy * w + x) as usize];
                }
                out[(y * w + x) as usize] = acc;
            }
        }
        Gray::new(self.width, self.height, out)
    }
}

/// Detection parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CornerParams {
    /// Scale of the saddle response (px).
    pub sigma: f64,
    /// Candidates need this fraction of the strongest response.
    pub min_response: f64,
    /// Half-size of the sub-pixel window (px).
    pub window: usize,
}

impl Default for CornerParams {
    fn default() -> Self {
        CornerParams {
            sigma: 2.0,
            min_response: 0.02,
            window: 5,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Candidate {
    x: f64,
    y: f64,
    response: f64,
    /// The two edge directions (unit vectors in the image).
    dirs: [[f64; 2]; 2],
}

fn saddle_candidates(img: &Gray, p: &CornerParams) -> Vec<(usize, usize, f64)> {
    let g = img.blurred(p.sigma);
    let (w, h) = (g.width, g.height);
    let mut resp = vec![0f32; w * h];
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let c = g.at(x, y);
            let ixx = g.at(x + 1, y) + g.at(x - 1, y) - 2.0 * c;
            let iyy = g.at(x, y + 1) + g.at(x, y - 1) - 2.0 * c;
            let ixy = 0.25
                * (g.at(x + 1, y + 1) + g.at(x - 1, y - 1)
                    - g.at(x + 1, y - 1)
                    - g.at(x - 1, y + 1));
            resp[y * w + x] = (ixy * ixy - ixx * iyy).max(0.0);
        }
    }
    let max = resp.iter().copied().fold(0f32, f32::max) as f64;
    let thr = (p.min_response * max) as f32;
    let r = 4usize;
    let mut out = Vec::new();
    for y in r..h.saturating_sub(r) {
        for x in r..w.saturating_sub(r) {
            let v = resp[y * w + x];
            if v <= thr {
                continue;
            }
            let mut is_max = true;
            'n: for yy in y - r..=y + r {
                for xx in x - r..=x + r {
                    let o = resp[yy * w + xx];
                    if o > v || (o == v && (yy, xx) < (y, x)) {
                        is_max = false;
                        break 'n;
                    }
                }
            }
            if is_max {
                out.push((x, y, v as f64));
            }
        }
    }
    out
}

/// The X-test at one radius: Some(edge angles) when the ring splits into four
/// alternating, point-symmetric arcs.
fn x_test(img: &Gray, x: f64, y: f64, radius: f64) -> Option<[f64; 4]> {
    const N: usize = 48;
    let v: Vec<f64> = (0..N)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / N as f64;
            img.sample(x + radius * a.cos(), y + radius * a.sin())
        })
        .collect();
    let (lo, hi) = v
        .iter()
        .fold((f64::MAX, f64::MIN), |(l, h), &s| (l.min(s), h.max(s)));
    if hi - lo < 1e-6 {
        return None;
    }
    let mid = 0.5 * (lo + hi);
    let b: Vec<bool> = v.iter().map(|&s| s > mid).collect();
    // point symmetry
    let agree = (0..N / 2).filter(|&i| b[i] == b[i + N / 2]).count();
    // (the candidate is a whole pixel off the junction at worst: allow for it)
    if agree < N / 2 - N / 8 {
        return None;
    }
    let mut edges = Vec::new();
    for i in 0..N {
        let j = (i + 1) % N;
        if b[i] != b[j] {
            // sub-sample crossing angle
            let t = (mid - v[i]) / (v[j] - v[i]);
            edges.push(std::f64::consts::TAU * (i as f64 + t.clamp(0.0, 1.0)) / N as f64);
        }
    }
    if edges.len() != 4 {
        return None;
    }
    // each arc at least 3 samples
    for k in 0..4 {
        let d = (edges[(k + 1) % 4] - edges[k]).rem_euclid(std::f64::consts::TAU);
        if d < 3.0 * std::f64::consts::TAU / N as f64 {
            return None;
        }
    }
    Some([edges[0], edges[1], edges[2], edges[3]])
}

fn candidates(img: &Gray, p: &CornerParams) -> Vec<Candidate> {
    let blur = img.blurred(1.0);
    let mut out = Vec::new();
    for (x, y, response) in saddle_candidates(img, p) {
        let (xf, yf) = (x as f64, y as f64);
        let mut dirs = None;
        for r in [4.0 * p.sigma, 2.5 * p.sigma] {
            match x_test(&blur, xf, yf, r) {
                Some(e) => {
                    if dirs.is_none() {
                        // edges k and k+2 are one line through the junction
                        let d = |a: f64, b: f64| {
                            let (c, s) = (a.cos() - b.cos(), a.sin() - b.sin());
                            let l = (c * c + s * s).sqrt().max(1e-12);
                            [c / l, s / l]
                        };
                        dirs = Some([d(e[0], e[2]), d(e[1], e[3])]);
                    }
                }
                None => {
                    dirs = None;
                    break;
                }
            }
        }
        if let Some(dirs) = dirs {
            out.push(Candidate {
                x: xf,
                y: yf,
                response,
                dirs,
            });
        }
    }
    out
}

/// A grid of found corners: `points[j * cols + i]` is inner corner (i, j), in pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardCorners {
    pub cols: usize,
    pub rows: usize,
    pub points: Vec<[f64; 2]>,
}

fn grow(cands: &[Candidate], seed: usize) -> std::collections::HashMap<(i32, i32), usize> {
    use std::collections::{HashMap, HashSet, VecDeque};
    let nearest = |p: [f64; 2], tol: f64, used: &HashSet<usize>| -> Option<usize> {
        let mut best = None;
        let mut bd = tol;
        for (k, c) in cands.iter().enumerate() {
            let d = ((c.x - p[0]).powi(2) + (c.y - p[1]).powi(2)).sqrt();
            if d < bd && !used.contains(&k) {
                bd = d;
                best = Some(k);
            }
        }
        best
    };
    let s = cands[seed];
    // nearest candidate roughly along ±dir
    let along = |dir: [f64; 2], sign: f64| -> Option<(usize, f64)> {
        let mut best: Option<(usize, f64)> = None;
        for (k, c) in cands.iter().enumerate() {
            if k == seed {
                continue;
            }
            let (dx, dy) = (c.x - s.x, c.y - s.y);
            let d = (dx * dx + dy * dy).sqrt();
            if d < 3.0 {
                continue;
            }
            let cos = sign * (dx * dir[0] + dy * dir[1]) / d;
            if cos > 0.94 && best.is_none_or(|b| d < b.1) {
                best = Some((k, d));
            }
        }
        best
    };
    let mut grid: HashMap<(i32, i32), usize> = HashMap::new();
    let mut pos: HashMap<(i32, i32), [f64; 2]> = HashMap::new();
    let mut used = HashSet::new();
    grid.insert((0, 0), seed);
    pos.insert((0, 0), [s.x, s.y]);
    used.insert(seed);
    let steps = [
        (along(s.dirs[0], 1.0), (1, 0)),
        (along(s.dirs[0], -1.0), (-1, 0)),
        (along(s.dirs[1], 1.0), (0, 1)),
        (along(s.dirs[1], -1.0), (0, -1)),
    ];
    let mut queue = VecDeque::new();
    queue.push_back((0, 0));
    for (found, ij) in steps {
        let Some((k, _)) = found else {
            return grid;
        };
        if used.insert(k) {
            grid.insert(ij, k);
            pos.insert(ij, [cands[k].x, cands[k].y]);
            queue.push_back(ij);
        }
    }
    while let Some((i, j)) = queue.pop_front() {
        let p = pos[&(i, j)];
        for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            let n = (i + di, j + dj);
            if grid.contains_key(&n) {
                continue;
            }
            // predict: continue the line through (i−di, j−dj), else use a parallel step
            let back = (i - di, j - dj);
            let step = if let Some(b) = pos.get(&back) {
                [p[0] - b[0], p[1] - b[1]]
            } else {
                let par = [(i + dj, j + di), (i - dj, j - di)]
                    .into_iter()
                    .find_map(|q| {
                        let a = pos.get(&q)?;
                        let b = pos.get(&(q.0 + di, q.1 + dj))?;
                        Some([b[0] - a[0], b[1] - a[1]])
                    });
                match par {
                    Some(s) => s,
                    None => continue,
                }
            };
            let pred = [p[0] + step[0], p[1] + step[1]];
            let len = (step[0] * step[0] + step[1] * step[1]).sqrt();
            if let Some(k) = nearest(pred, 0.35 * len, &used) {
                used.insert(k);
                grid.insert(n, k);
                pos.insert(n, [cands[k].x, cands[k].y]);
                queue.push_back(n);
            }
        }
    }
    grid
}

/// Refines a corner to sub-pixel precision (gradient-orthogonality, Gaussian window).
pub fn refine(img: &Gray, p: [f64; 2], window: usize) -> Option<[f64; 2]> {
    let w = window as isize;
    let sigma = window as f64 / 2.0;
    let mut q = p;
    for _ in 0..40 {
        let (mut a00, mut a01, mut a11, mut b0, mut b1) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for dy in -w..=w {
            for dx in -w..=w {
                let (x, y) = (q[0] + dx as f64, q[1] + dy as f64);
                if x < 1.0 || y < 1.0 || x > (img.width - 2) as f64 || y > (img.height - 2) as f64 {
                    return None;
                }
                let gx = 0.5 * (img.sample(x + 1.0, y) - img.sample(x - 1.0, y));
                let gy = 0.5 * (img.sample(x, y + 1.0) - img.sample(x, y - 1.0));
                let wt = (-((dx * dx + dy * dy) as f64) / (2.0 * sigma * sigma)).exp();
                let (gxx, gxy, gyy) = (gx * gx * wt, gx * gy * wt, gy * gy * wt);
                a00 += gxx;
                a01 += gxy;
                a11 += gyy;
                b0 += gxx * x + gxy * y;
                b1 += gxy * x + gyy * y;
            }
        }
        let det = a00 * a11 - a01 * a01;
        if det.abs() < 1e-12 {
            return None;
        }
        let n = [(a11 * b0 - a01 * b1) / det, (a00 * b1 - a01 * b0) / det];
        let moved = ((n[0] - q[0]).powi(2) + (n[1] - q[1]).powi(2)).sqrt();
        q = n;
        if moved < 0.005 {
            break;
        }
    }
    let d = ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2)).sqrt();
    (d <= window as f64).then_some(q)
}

/// Finds the `cols × rows` inner corners of a chessboard. `i` runs along the side with
/// `cols` corners; the labelling is right-handed in the image (the board's x × y points
/// away from the camera), and of the two such, corner (0, 0) is the one nearer the image
/// origin.
pub fn find_chessboard(
    img: &Gray,
    cols: usize,
    rows: usize,
    p: &CornerParams,
) -> Result<BoardCorners, String> {
    let found = find_chessboards(img, &[(cols, rows)], p)?;
    found.into_iter().next().map(|(_, b)| b).ok_or_else(|| {
        let n = candidates(img, p).len();
        format!("no {cols}×{rows} chessboard found ({n} corner-like points)")
    })
}

/// Finds every board of the listed sizes that the image shows whole (each size at most
/// once): returns (index into `sizes`, corners). Candidates are computed once; lattices
/// grow from the strongest seeds, and a lattice of a listed size is accepted unless it
/// shares corners with one already found.
pub fn find_chessboards(
    img: &Gray,
    sizes: &[(usize, usize)],
    p: &CornerParams,
) -> Result<Vec<(usize, BoardCorners)>, String> {
    let cands = candidates(img, p);
    let smallest = sizes.iter().map(|s| s.0 * s.1).min().unwrap_or(0);
    if cands.len() < smallest {
        return Err(format!(
            "only {} corner-like points in the image, the smallest board has {smallest} inner corners",
            cands.len()
        ));
    }
    let mut order: Vec<usize> = (0..cands.len()).collect();
    order.sort_by(|&a, &b| cands[b].response.total_cmp(&cands[a].response));
    let blur = img.blurred(0.7);
    let mut used = vec![false; cands.len()];
    let mut out: Vec<(usize, BoardCorners)> = Vec::new();
    for &seed in order.iter().take(60 * sizes.len().max(1)) {
        if used[seed] || out.len() == sizes.len() {
            continue;
        }
        let g = grow(&cands, seed);
        let (imin, imax) = g
            .keys()
            .fold((i32::MAX, i32::MIN), |(l, h), k| (l.min(k.0), h.max(k.0)));
        let (jmin, jmax) = g
            .keys()
            .fold((i32::MAX, i32::MIN), |(l, h), k| (l.min(k.1), h.max(k.1)));
        let (ni, nj) = ((imax - imin + 1) as usize, (jmax - jmin + 1) as usize);
        let Some(si) = sizes
            .iter()
            .position(|&(c, r)| g.len() == c * r && ((ni == c && nj == r) || (ni == r && nj == c)))
        else {
            continue;
        };
        if out.iter().any(|o| o.0 == si) || g.values().any(|&k| used[k]) {
            continue;
        }
        let (cols, rows) = sizes[si];
        let swap = ni != cols;
        let at = |i: usize, j: usize| -> [f64; 2] {
            let key = if swap {
                (imin + j as i32, jmin + i as i32)
            } else {
                (imin + i as i32, jmin + j as i32)
            };
            let c = cands[g[&key]];
            [c.x, c.y]
        };
        // of the four labellings (i, j), (cols−1−i, j), … that keep the lattice cols × rows,
        // the two with the board's x × y pointing away from the camera (right-handed in the
        // image, whose y runs down); of those, the one whose (0, 0) is nearest the origin
        let flips = [(false, false), (true, false), (false, true), (true, true)];
        let label = |f: (bool, bool), i: usize, j: usize| {
            at(
                if f.0 { cols - 1 - i } else { i },
                if f.1 { rows - 1 - j } else { j },
            )
        };
        let (fi, fj) = flips
            .into_iter()
            .filter(|&f| {
                let (o, a, b) = (label(f, 0, 0), label(f, 1, 0), label(f, 0, 1));
                (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]) > 0.0
            })
            .min_by(|&a, &b| {
                let c = |f| {
                    let q = label(f, 0, 0);
                    q[0] + q[1]
                };
                c(a).total_cmp(&c(b))
            })
            .unwrap_or((false, false));
        let mut points = Vec::with_capacity(cols * rows);
        let mut ok = true;
        for j in 0..rows {
            for i in 0..cols {
                let (ii, jj) = (
                    if fi { cols - 1 - i } else { i },
                    if fj { rows - 1 - j } else { j },
                );
                match refine(&blur, at(ii, jj), p.window) {
                    Some(q) => points.push(q),
                    None => ok = false,
                }
            }
        }
        if !ok {
            continue;
        }
        for &k in g.values() {
            used[k] = true;
        }
        out.push((si, BoardCorners { cols, rows, points }));
    }
    Ok(out)
}

/// The X-junction candidates (pixels) before lattice growth: for diagnostics.
pub fn corner_candidates(img: &Gray, p: &CornerParams) -> Vec<[f64; 2]> {
    candidates(img, p).iter().map(|c| [c.x, c.y]).collect()
}
