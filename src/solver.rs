//! The shared spring solver: the equilibrium of a spring system (skin net, elastic cloth,
//! fat springs) with fixed or prescribed nodes.
//!
//! A spring joins node `a` to a point that is a fixed linear combination of nodes,
//! `Σ w·x` (one node with weight 1 for a plain spring; points sampled on a spline through
//! a ring of nodes for the elastic cloth). Its energy is `k/2 (l − d)²` (l its length, d
//! its rest length), so the force on `a` is the paper's equation 1,
//! `F = Σ k (|P_i − P| − d) (P_i − P)/|P_i − P|`. An optional regularisation keeps each
//! node's Laplacian coordinate (the node minus the mean of its neighbours) near its rest
//! value, `w/2 Σ |L x − L x₀|²`: surface springs alone have no bending stiffness, and
//! without it a bent skin buckles and its equilibrium is not unique.
//!
//! Two methods reach the same equilibrium:
//! * [`Method::Relax`], the paper's: compute all forces, move each free node by its force
//!   (scaled by the inverse of its stiffness, a Jacobi step), repeat;
//! * [`Method::Lbfgs`] (default, chosen by measurement, docs/pipeline.md): L-BFGS on the
//!   energy with the rest-state stiffness matrix `Σ k AᵀA + w LᵀL` as its initial inverse
//!   Hessian (prefactored once by a sparse Cholesky, faer; Liu et al. 2017), and a
//!   backtracking line search.
//!
//! Both stop when the largest force on a free node is below `tol · k̄ · h̄` (mean spring
//! constant times mean rest length), and report iterations and that residual.

use faer::linalg::solvers::Solve;
use faer::sparse::{SparseColMat, Triplet};
use faer::Side;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// A spring from node `a` to `Σ w·x` over `terms[b.0..b.1]` of its system.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spring {
    pub a: u32,
    pub b: (u32, u32),
    pub k: f64,
    pub rest: f64,
}

/// The Laplacian regularisation: each node's neighbours (CSR) and its weight.
#[derive(Debug, Clone, PartialEq)]
pub struct Bending {
    pub weight: f64,
    pub offsets: Vec<u32>,
    pub neighbours: Vec<u32>,
    /// Rest Laplacian coordinates, one per node.
    pub rest: Vec<[f64; 3]>,
}

/// A spring system.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SpringSystem {
    /// Node positions: the start of the solve and, for fixed nodes, where they are held.
    pub positions: Vec<[f64; 3]>,
    pub fixed: Vec<bool>,
    pub springs: Vec<Spring>,
    pub terms: Vec<(u32, f64)>,
    pub bending: Option<Bending>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    Relax,
    Lbfgs,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SolveParams {
    pub method: Method,
    /// Stop when the largest force ≤ tol · k̄ · h̄.
    pub tol: f64,
    pub max_iterations: usize,
    /// L-BFGS history length.
    pub memory: usize,
}

impl Default for SolveParams {
    fn default() -> Self {
        SolveParams {
            method: Method::Lbfgs,
            tol: 1e-5,
            max_iterations: 100_000,
            memory: 8,
        }
    }
}

/// What a solve did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub method: Method,
    pub iterations: usize,
    /// Largest force on a free node, relative to k̄ · h̄.
    pub residual: f64,
    pub energy: f64,
    pub converged: bool,
}

impl SpringSystem {
    /// Adds a plain spring between nodes `a` and `b` at their current distance.
    pub fn link(&mut self, a: u32, b: u32, k: f64) {
        let (p, q) = (self.positions[a as usize], self.positions[b as usize]);
        let rest = dist(p, q);
        self.add_spring(a, &[(b, 1.0)], k, rest);
    }

    /// Adds a spring from node `a` to the point `Σ w·x` of `b`.
    pub fn add_spring(&mut self, a: u32, b: &[(u32, f64)], k: f64, rest: f64) {
        let s = self.terms.len() as u32;
        self.terms.extend_from_slice(b);
        self.springs.push(Spring {
            a,
            b: (s, self.terms.len() as u32),
            k,
            rest,
        });
    }

    /// The point a spring's far end is at, for positions `x`.
    pub fn far_end(&self, s: &Spring, x: &[[f64; 3]]) -> [f64; 3] {
        let mut p = [0.0; 3];
        for &(m, w) in &self.terms[s.b.0 as usize..s.b.1 as usize] {
            let q = x[m as usize];
            for k in 0..3 {
                p[k] += w * q[k];
            }
        }
        p
    }

    /// Sets the Laplacian regularisation over `neighbours` (CSR) with weight `w`, its
    /// rest coordinates from the current positions.
    pub fn set_bending(&mut self, weight: f64, offsets: Vec<u32>, neighbours: Vec<u32>) {
        let mut b = Bending {
            weight,
            offsets,
            neighbours,
            rest: Vec::new(),
        };
        b.rest = laplacian(&b, &self.positions);
        self.bending = Some(b);
    }

    /// Mean spring constant times mean rest length: the force scale.
    pub fn force_scale(&self) -> f64 {
        let n = self.springs.len().max(1) as f64;
        let k = self.springs.iter().map(|s| s.k).sum::<f64>() / n;
        let h = self.springs.iter().map(|s| s.rest).sum::<f64>() / n;
        (k * h).max(1e-300)
    }

    /// Energy and its gradient at `x` (gradient zero on fixed nodes).
    pub fn energy_gradient(&self, x: &[[f64; 3]], grad: &mut [[f64; 3]]) -> f64 {
        for g in grad.iter_mut() {
            *g = [0.0; 3];
        }
        // springs in fixed chunks, each into its own gradient, summed in chunk order: the
        // same sums for any thread count
        const CHUNK: usize = 1 << 16;
        let n = x.len();
        let parts: Vec<(f64, Vec<[f64; 3]>)> = self
            .springs
            .par_chunks(CHUNK)
            .map(|chunk| {
                let mut gr = vec![[0.0; 3]; n];
                let mut e = 0.0;
                for s in chunk {
                    let pa = x[s.a as usize];
                    let pb = self.far_end(s, x);
                    let d = [pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]];
                    let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    e += 0.5 * s.k * (l - s.rest).powi(2);
                    if l < 1e-12 {
                        continue;
                    }
                    let f = s.k * (l - s.rest) / l;
                    let g = d.map(|c| f * c);
                    for k in 0..3 {
                        gr[s.a as usize][k] -= g[k];
                    }
                    for &(m, w) in &self.terms[s.b.0 as usize..s.b.1 as usize] {
                        for k in 0..3 {
                            gr[m as usize][k] += w * g[k];
                        }
                    }
                }
                (e, gr)
            })
            .collect();
        let mut e = 0.0;
        for (pe, pg) in &parts {
            e += pe;
            for (g, p) in grad.iter_mut().zip(pg) {
                for k in 0..3 {
                    g[k] += p[k];
                }
            }
        }
        if let Some(b) = &self.bending {
            let lap = laplacian(b, x);
            for i in 0..x.len() {
                let nb = &b.neighbours[b.offsets[i] as usize..b.offsets[i + 1] as usize];
                if nb.is_empty() {
                    continue;
                }
                let r = [0, 1, 2].map(|k| lap[i][k] - b.rest[i][k]);
                e += 0.5 * b.weight * (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]);
                let inv = 1.0 / nb.len() as f64;
                for k in 0..3 {
                    grad[i][k] += b.weight * r[k];
                }
                for &j in nb {
                    for k in 0..3 {
                        grad[j as usize][k] -= b.weight * r[k] * inv;
                    }
                }
            }
        }
        for (g, &f) in grad.iter_mut().zip(&self.fixed) {
            if f {
                *g = [0.0; 3];
            }
        }
        e
    }

    /// Largest force on a free node (the gradient's largest node norm).
    fn max_force(grad: &[[f64; 3]]) -> f64 {
        grad.iter()
            .map(|g| (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt())
            .fold(0.0, f64::max)
    }

    /// Drives the system to equilibrium from its positions; returns the positions.
    pub fn solve(&self, p: &SolveParams) -> Result<(Vec<[f64; 3]>, Report), String> {
        if self.fixed.len() != self.positions.len() {
            return Err("spring system: one fixed flag per node expected".into());
        }
        for s in &self.springs {
            let ok = (s.a as usize) < self.positions.len()
                && self.terms[s.b.0 as usize..s.b.1 as usize]
                    .iter()
                    .all(|&(m, w)| (m as usize) < self.positions.len() && w.is_finite())
                && s.k.is_finite()
                && s.k >= 0.0
                && s.rest.is_finite();
            if !ok {
                return Err("spring system: a spring names a missing node or is not finite".into());
            }
        }
        match p.method {
            Method::Relax => Ok(self.relax(p)),
            Method::Lbfgs => self.lbfgs(p),
        }
    }

    /// The diagonal of the rest stiffness per node (for the Jacobi step of `relax`).
    fn diagonal(&self) -> Vec<f64> {
        let mut d = vec![0.0; self.positions.len()];
        for s in &self.springs {
            d[s.a as usize] += s.k;
            for &(m, w) in &self.terms[s.b.0 as usize..s.b.1 as usize] {
                d[m as usize] += s.k * w * w;
            }
        }
        if let Some(b) = &self.bending {
            for i in 0..self.positions.len() {
                let nb = &b.neighbours[b.offsets[i] as usize..b.offsets[i + 1] as usize];
                if nb.is_empty() {
                    continue;
                }
                d[i] += b.weight;
                let inv = 1.0 / nb.len() as f64;
                for &j in nb {
                    d[j as usize] += b.weight * inv * inv;
                }
            }
        }
        d
    }

    /// The paper's relaxation: every free node moves by its force over its stiffness.
    fn relax(&self, p: &SolveParams) -> (Vec<[f64; 3]>, Report) {
        let scale = self.force_scale();
        let diag = self.diagonal();
        let mut x = self.positions.clone();
        let mut g = vec![[0.0; 3]; x.len()];
        let omega = 0.8;
        let mut it = 0;
        let mut e = self.energy_gradient(&x, &mut g);
        let mut res = Self::max_force(&g) / scale;
        while res > p.tol && it < p.max_iterations {
            x.par_iter_mut()
                .zip(&g)
                .zip(&diag)
                .zip(&self.fixed)
                .for_each(|(((xi, gi), &di), &f)| {
                    if !f && di > 0.0 {
                        for k in 0..3 {
                            xi[k] -= omega * gi[k] / di;
                        }
                    }
                });
            e = self.energy_gradient(&x, &mut g);
            res = Self::max_force(&g) / scale;
            it += 1;
        }
        (
            x,
            Report {
                method: Method::Relax,
                iterations: it,
                residual: res,
                energy: e,
                converged: res <= p.tol,
            },
        )
    }

    /// The rest stiffness matrix over the free nodes (index map `free`), lower triangle.
    fn stiffness(&self, free: &[u32]) -> Result<SparseColMat<u32, f64>, String> {
        let nf = free.iter().filter(|&&f| f != u32::MAX).count();
        // springs grouped by their node `a`: each group's entries are summed locally (a
        // cloth node's many samples touch the same few nodes), in parallel
        let n = self.positions.len();
        let mut start = vec![0u32; n + 1];
        for s in &self.springs {
            start[s.a as usize + 1] += 1;
        }
        for i in 0..n {
            start[i + 1] += start[i];
        }
        let mut fill = start.clone();
        let mut by_a = vec![0u32; self.springs.len()];
        for (i, s) in self.springs.iter().enumerate() {
            by_a[fill[s.a as usize] as usize] = i as u32;
            fill[s.a as usize] += 1;
        }
        let mut trip: Vec<Triplet<u32, u32, f64>> = (0..n)
            .into_par_iter()
            .flat_map_iter(|a| {
                let mut local: rustc_hash::FxHashMap<(u32, u32), f64> = Default::default();
                for &si in &by_a[start[a] as usize..start[a + 1] as usize] {
                    let s = &self.springs[si as usize];
                    // A row: −1 at a, +w at the far end's nodes
                    let mut row: Vec<(u32, f64)> = vec![(s.a, -1.0)];
                    row.extend_from_slice(&self.terms[s.b.0 as usize..s.b.1 as usize]);
                    for &(i, wi) in &row {
                        for &(j, wj) in &row {
                            let (fi, fj) = (free[i as usize], free[j as usize]);
                            if fi != u32::MAX && fj != u32::MAX && fi >= fj {
                                *local.entry((fi, fj)).or_default() += s.k * wi * wj;
                            }
                        }
                    }
                }
                let mut v: Vec<_> = local.into_iter().collect();
                v.sort_unstable_by_key(|e| e.0);
                v.into_iter().map(|((i, j), x)| Triplet::new(i, j, x))
            })
            .collect();
        let mut push = |i: u32, j: u32, v: f64| {
            let (fi, fj) = (free[i as usize], free[j as usize]);
            if fi != u32::MAX && fj != u32::MAX && fi >= fj {
                trip.push(Triplet::new(fi, fj, v));
            }
        };
        if let Some(b) = &self.bending {
            for i in 0..self.positions.len() {
                let nb = &b.neighbours[b.offsets[i] as usize..b.offsets[i + 1] as usize];
                if nb.is_empty() {
                    continue;
                }
                let inv = 1.0 / nb.len() as f64;
                let mut row: Vec<(u32, f64)> = vec![(i as u32, 1.0)];
                row.extend(nb.iter().map(|&j| (j, -inv)));
                for &(r, wr) in &row {
                    for &(c, wc) in &row {
                        push(r, c, b.weight * wr * wc);
                    }
                }
            }
        }
        // a small shift keeps nodes held by no spring (or a free rigid motion) solvable
        let eps = 1e-9 * self.springs.iter().map(|s| s.k).fold(1e-12, f64::max);
        for i in 0..nf as u32 {
            trip.push(Triplet::new(i, i, eps));
        }
        SparseColMat::try_new_from_triplets(nf, nf, &trip)
            .map_err(|e| format!("stiffness matrix: {e:?}"))
    }

    /// L-BFGS with the rest stiffness as the initial inverse Hessian.
    fn lbfgs(&self, p: &SolveParams) -> Result<(Vec<[f64; 3]>, Report), String> {
        let n = self.positions.len();
        let mut free = vec![u32::MAX; n];
        let mut nf = 0u32;
        for i in 0..n {
            if !self.fixed[i] {
                free[i] = nf;
                nf += 1;
            }
        }
        let scale = self.force_scale();
        let h_mean =
            self.springs.iter().map(|s| s.rest).sum::<f64>() / self.springs.len().max(1) as f64;
        let mut x = self.positions.clone();
        let mut g = vec![[0.0; 3]; n];
        let mut e = self.energy_gradient(&x, &mut g);
        let mut res = Self::max_force(&g) / scale;
        if nf == 0 || res <= p.tol {
            return Ok((
                x,
                Report {
                    method: Method::Lbfgs,
                    iterations: 0,
                    residual: res,
                    energy: e,
                    converged: res <= p.tol,
                },
            ));
        }
        let k = self.stiffness(&free)?;
        let symbolic =
            faer::sparse::linalg::solvers::SymbolicLlt::try_new(k.symbolic(), Side::Lower)
                .map_err(|e| format!("stiffness: symbolic Cholesky failed: {e:?}"))?;
        let llt = faer::sparse::linalg::solvers::Llt::try_new_with_symbolic(
            symbolic,
            k.as_ref(),
            Side::Lower,
        )
        .map_err(|e| format!("stiffness: not positive definite: {e:?}"))?;
        let nf = nf as usize;
        // vectors over the free coordinates: [node][xyz] flattened, node-major
        let pack = |v: &[[f64; 3]]| -> Vec<f64> {
            let mut out = vec![0.0; 3 * nf];
            for i in 0..n {
                if free[i] != u32::MAX {
                    let f = free[i] as usize;
                    out[3 * f..3 * f + 3].copy_from_slice(&v[i]);
                }
            }
            out
        };
        let precondition = |q: &mut [f64]| {
            let mut m = faer::Mat::<f64>::from_fn(nf, 3, |i, c| q[3 * i + c]);
            llt.solve_in_place(m.as_mut());
            for i in 0..nf {
                for c in 0..3 {
                    q[3 * i + c] = m[(i, c)];
                }
            }
        };
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let mut hist: std::collections::VecDeque<(Vec<f64>, Vec<f64>, f64)> =
            std::collections::VecDeque::new();
        let mut gv = pack(&g);
        let mut it = 0;
        let mut g_new = vec![[0.0; 3]; n];
        let mut stalls = 0;
        while res > p.tol && it < p.max_iterations {
            // two-loop recursion
            let mut q = gv.clone();
            let mut alphas = Vec::with_capacity(hist.len());
            for (s, y, rho) in hist.iter().rev() {
                let a = rho * dot(s, &q);
                for (qi, yi) in q.iter_mut().zip(y) {
                    *qi -= a * yi;
                }
                alphas.push(a);
            }
            precondition(&mut q);
            for ((s, y, rho), a) in hist.iter().zip(alphas.iter().rev()) {
                let b = rho * dot(y, &q);
                for (qi, si) in q.iter_mut().zip(s) {
                    *qi += (a - b) * si;
                }
            }
            // descent direction d = −q; fall back to the preconditioned gradient
            let mut slope = -dot(&gv, &q);
            if slope >= 0.0 {
                hist.clear();
                q = gv.clone();
                precondition(&mut q);
                slope = -dot(&gv, &q);
            }
            // backtracking line search (Armijo), from a step that moves no node by more
            // than half the mean rest length: the equilibrium reached is the one next to
            // the start, as the relaxation's, not one across a buckle
            let longest = q
                .chunks_exact(3)
                .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
                .fold(0.0, f64::max);
            let mut t = (0.5 * h_mean / longest.max(1e-300)).min(1.0);
            let mut x_new;
            let mut e_new;
            loop {
                x_new = x.clone();
                for i in 0..n {
                    if free[i] != u32::MAX {
                        let f = free[i] as usize;
                        for c in 0..3 {
                            x_new[i][c] -= t * q[3 * f + c];
                        }
                    }
                }
                e_new = self.energy_gradient(&x_new, &mut g_new);
                if e_new <= e + 1e-4 * t * slope || t < 1e-10 {
                    break;
                }
                t *= 0.5;
            }
            let gv_new = pack(&g_new);
            let s: Vec<f64> = q.iter().map(|v| -t * v).collect();
            let y: Vec<f64> = gv_new.iter().zip(&gv).map(|(a, b)| a - b).collect();
            let sy = dot(&s, &y);
            if sy > 1e-300 {
                hist.push_back((s, y, 1.0 / sy));
                if hist.len() > p.memory.max(1) {
                    hist.pop_front();
                }
            }
            // stalled: the energy no longer decreases at this precision
            if e - e_new <= 1e-15 * e.abs().max(1e-300) {
                stalls += 1;
            } else {
                stalls = 0;
            }
            x = x_new;
            e = e_new;
            std::mem::swap(&mut g, &mut g_new);
            gv = gv_new;
            res = Self::max_force(&g) / scale;
            it += 1;
            if t < 1e-10 || stalls >= 20 {
                break; // no progress possible at this precision
            }
        }
        Ok((
            x,
            Report {
                method: Method::Lbfgs,
                iterations: it,
                residual: res,
                energy: e,
                converged: res <= p.tol,
            },
        ))
    }
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Laplacian coordinates: each node minus the mean of its neighbours (zero without any).
fn laplacian(b: &Bending, x: &[[f64; 3]]) -> Vec<[f64; 3]> {
    (0..x.len())
        .map(|i| {
            let nb = &b.neighbours[b.offsets[i] as usize..b.offsets[i + 1] as usize];
            if nb.is_empty() {
                return [0.0; 3];
            }
            let inv = 1.0 / nb.len() as f64;
            let mut m = [0.0; 3];
            for &j in nb {
                for k in 0..3 {
                    m[k] += x[j as usize][k] * inv;
                }
            }
            [0, 1, 2].map(|k| x[i][k] - m[k])
        })
        .collect()
}
