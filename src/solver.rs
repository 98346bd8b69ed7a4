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
//!   energy with the springs' rest-state stiffness matrix `Σ k AᵀA` as its initial
//!   inverse Hessian (prefactored once by a sparse Cholesky: faer's factor, our solves,
//!   [`factor`]; Liu et al. 2017), scaled at each iteration by the last step's ratio of
//!   rest to actual curvature `sᵀK₀s / sᵀy` (Oren–Luenberger, in the preconditioner's
//!   metric) times a factor learnt from the line search (`∏ t/t₀` over the cut steps,
//!   regrown by 1.25 per uncut one, at most 1), and a backtracking line search that steps
//!   back to the minimum of the cubic through the energy and its slope at both ends.
//!
//! Both stop when the largest force on a free node is below `tol · k̄ · h̄` (mean spring
//! constant times mean rest length), and report iterations and that residual.

mod factor;

use crate::geometry::vec3::dist;
use factor::Factor;
use faer::sparse::SparseColMat;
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
    /// Where the nodes were before the fixed ones were moved to their positions, if known:
    /// L-BFGS then starts the free nodes carried along, by the displacement field that
    /// extends the fixed nodes' moves with the least rest-stiffness energy
    /// (`K_ff u_f = −K_fc u_c`, solved with the preconditioner's factor and refined once), instead of
    /// where they are. A prescribed patch then drags its surroundings with it from the
    /// first iteration (30 instead of 48 iterations for the solver bench's 20 mm push).
    pub reference: Option<Vec<[f64; 3]>>,
}

/// The default weight of the Laplacian regularisation, relative to the mean spring
/// constant: chosen on the phantom skin, where it makes the equilibrium of a 20 mm push
/// unique to 0.01 mm from different starts and L-BFGS three times faster than 0.1
/// (docs/pipeline.md).
pub const DEFAULT_REGULARISATION: f64 = 1.0;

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
        let plan = self.plan();
        let mut work = Work::default();
        self.eval(&plan, x, grad, &mut work, None)
    }

    /// The incidence lists the gradient gathers over (see [`Plan`]).
    fn plan(&self) -> Plan {
        // plain springs (one far-end term of weight 1, as every spring of a skin net):
        // the compact copy the gradient reads, half the bytes of springs, terms and
        // incidence lists (the evaluations stream them from memory)
        let plain = self.springs.len() < NODE_END as usize
            && self
                .springs
                .par_iter()
                .all(|s| s.b.1 == s.b.0 + 1 && self.terms[s.b.0 as usize].1 == 1.0);
        // the three pieces on their own threads
        let ((off, inc), ((bt_off, bt), copies)) = rayon::join(
            || self.incidence(),
            || {
                rayon::join(
                    || self.bending_transpose(),
                    || {
                        plain.then(|| {
                            let ends = self
                                .springs
                                .par_iter()
                                .map(|s| [s.a, self.terms[s.b.0 as usize].0])
                                .collect();
                            let kr = self.springs.par_iter().map(|s| [s.k, s.rest]).collect();
                            (ends, kr)
                        })
                    },
                )
            },
        );
        let plain = copies.map(|(ends, kr)| Plain {
            ends,
            kr,
            inc: inc
                .par_iter()
                .map(|&(si, w)| if w < 0.0 { si | NODE_END } else { si })
                .collect(),
        });
        Plan {
            off,
            inc,
            bt_off,
            bt,
            plain,
        }
    }

    /// Each node's incidences (see [`Plan`]), CSR, in spring order.
    fn incidence(&self) -> (Vec<u32>, Vec<(u32, f64)>) {
        let n = self.positions.len();
        let mut off = vec![0u32; n + 1];
        for s in &self.springs {
            off[s.a as usize + 1] += 1;
            for &(m, _) in &self.terms[s.b.0 as usize..s.b.1 as usize] {
                off[m as usize + 1] += 1;
            }
        }
        for i in 0..n {
            off[i + 1] += off[i];
        }
        let mut fill = off.clone();
        let mut inc = vec![(0u32, 0.0); off[n] as usize];
        for (si, s) in self.springs.iter().enumerate() {
            inc[fill[s.a as usize] as usize] = (si as u32, -1.0);
            fill[s.a as usize] += 1;
            for &(m, w) in &self.terms[s.b.0 as usize..s.b.1 as usize] {
                inc[fill[m as usize] as usize] = (si as u32, w);
                fill[m as usize] += 1;
            }
        }
        (off, inc)
    }

    /// The transpose of the regularisation's neighbour lists (CSR), empty when there is
    /// none or they are their own.
    fn bending_transpose(&self) -> (Vec<u32>, Vec<u32>) {
        let n = self.positions.len();
        let Some(b) = &self.bending else {
            return (vec![0u32; n + 1], Vec::new());
        };
        let mut bt_off = vec![0u32; n + 1];
        for &j in &b.neighbours {
            bt_off[j as usize + 1] += 1;
        }
        for i in 0..n {
            bt_off[i + 1] += bt_off[i];
        }
        let mut fill = bt_off.clone();
        let mut bt = vec![0u32; bt_off[n] as usize];
        for i in 0..n {
            let nb = &b.neighbours[b.offsets[i] as usize..b.offsets[i + 1] as usize];
            for &j in nb {
                bt[fill[j as usize] as usize] = i as u32;
                fill[j as usize] += 1;
            }
        }
        // symmetric, sorted neighbour lists (a skin net's) are their own transpose:
        // the gradient then reads them, as the Laplacian pass just did, in the same order
        if bt == b.neighbours && bt_off == b.offsets {
            return (Vec::new(), Vec::new());
        }
        (bt_off, bt)
    }

    /// Energy and gradient: each spring's force computed on its own, then gathered per
    /// node in a fixed order; sums over fixed blocks. The same bits for any thread count.
    /// With `from`, also the rest stiffness's curvature along the step from there,
    /// `Σ k (a·(x − from))²` over the springs (`a` a spring's weights: −1 at its node, `w`
    /// at its terms; for γ), into `w.curvature`: the spring pass reads the ends anyway.
    fn eval(
        &self,
        plan: &Plan,
        x: &[[f64; 3]],
        grad: &mut [[f64; 3]],
        w: &mut Work,
        from: Option<&[[f64; 3]]>,
    ) -> f64 {
        const BLOCK: usize = 4096;
        let ns = self.springs.len();
        w.force.resize(ns, [0.0; 3]);
        w.energy.resize(ns.div_ceil(BLOCK), [0.0; 2]);
        let curvature = |k: f64, pa: [f64; 3], pb: [f64; 3], qa: [f64; 3], qb: [f64; 3]| {
            let d = [0, 1, 2].map(|i| (pb[i] - pa[i]) - (qb[i] - qa[i]));
            k * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        };
        // a spring's energy and force (on its far end) from its ends, constant and rest length
        // (the force kept in single precision: the gathers read it back, half the bytes,
        // and the sums per node are in double; its rounding, 10⁻⁷ of a spring's force,
        // is far below any tolerance)
        let spring = |pa: [f64; 3], pb: [f64; 3], k: f64, rest: f64, f: &mut [f32; 3]| -> f64 {
            let d = [pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]];
            let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let c = if l < 1e-12 { 0.0 } else { k * (l - rest) / l };
            *f = [(c * d[0]) as f32, (c * d[1]) as f32, (c * d[2]) as f32];
            0.5 * k * (l - rest) * (l - rest)
        };
        let forces = w.force.par_chunks_mut(BLOCK).zip(w.energy.par_iter_mut());
        match &plan.plain {
            Some(p) => forces
                .zip(p.ends.par_chunks(BLOCK).zip(p.kr.par_chunks(BLOCK)))
                .for_each(|((f, e), (ends, kr))| {
                    let (mut sum, mut curv) = (0.0, 0.0);
                    for ((f, &[a, b]), &[k, rest]) in f.iter_mut().zip(ends).zip(kr) {
                        let (pa, pb) = (x[a as usize], x[b as usize]);
                        sum += spring(pa, pb, k, rest, f);
                        if let Some(o) = from {
                            curv += curvature(k, pa, pb, o[a as usize], o[b as usize]);
                        }
                    }
                    *e = [sum, curv];
                }),
            None => forces
                .zip(self.springs.par_chunks(BLOCK))
                .for_each(|((f, e), sp)| {
                    let (mut sum, mut curv) = (0.0, 0.0);
                    for (f, s) in f.iter_mut().zip(sp) {
                        let (pa, pb) = (x[s.a as usize], self.far_end(s, x));
                        sum += spring(pa, pb, s.k, s.rest, f);
                        if let Some(o) = from {
                            curv += curvature(s.k, pa, pb, o[s.a as usize], self.far_end(s, o));
                        }
                    }
                    *e = [sum, curv];
                }),
        }
        let mut e: f64 = w.energy.iter().map(|b| b[0]).sum();
        w.curvature = w.energy.iter().map(|b| b[1]).sum();
        if let Some(b) = &self.bending {
            // residual Laplacian coordinates r = L x − L x₀, kept as w r (the node's own
            // term of the gradient) and w r / deg (its share to each neighbour), with the
            // energy's sum over fixed blocks in the same pass
            const NODES: usize = 1024;
            w.lap.resize(x.len(), [[0.0; 3]; 2]);
            w.lap_energy.resize(x.len().div_ceil(NODES), 0.0);
            w.lap
                .par_chunks_mut(NODES)
                .zip(w.lap_energy.par_iter_mut())
                .enumerate()
                .for_each(|(c, (chunk, sum))| {
                    *sum = 0.0;
                    for (i, out) in (c * NODES..).zip(chunk.iter_mut()) {
                        let nb = &b.neighbours[b.offsets[i] as usize..b.offsets[i + 1] as usize];
                        if nb.is_empty() {
                            *out = [[0.0; 3]; 2];
                            continue;
                        }
                        let inv = 1.0 / nb.len() as f64;
                        let mut m = [0.0; 3];
                        for &j in nb {
                            for k in 0..3 {
                                m[k] += x[j as usize][k];
                            }
                        }
                        let r = [0, 1, 2].map(|k| x[i][k] - m[k] * inv - b.rest[i][k]);
                        *sum += r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
                        let share = b.weight * inv;
                        *out = [r.map(|v| b.weight * v), r.map(|v| share * v)];
                    }
                });
            e += 0.5 * b.weight * w.lap_energy.iter().sum::<f64>();
        }
        let (force, lap) = (&w.force, &w.lap);
        grad.par_iter_mut()
            .enumerate()
            .with_min_len(1024)
            .for_each(|(i, g)| {
                if self.fixed[i] {
                    *g = [0.0; 3];
                    return;
                }
                let mut acc = [0.0; 3];
                let (a, b) = (plan.off[i] as usize, plan.off[i + 1] as usize);
                match &plan.plain {
                    Some(p) => {
                        for &e in &p.inc[a..b] {
                            let f = force[(e & !NODE_END) as usize];
                            let wt = if e & NODE_END != 0 { -1.0 } else { 1.0 };
                            for k in 0..3 {
                                acc[k] += wt * f[k] as f64;
                            }
                        }
                    }
                    None => {
                        for &(si, wt) in &plan.inc[a..b] {
                            let f = force[si as usize];
                            for k in 0..3 {
                                acc[k] += wt * f[k] as f64;
                            }
                        }
                    }
                }
                if let Some(b) = &self.bending {
                    // zero for a node without neighbours of its own
                    for k in 0..3 {
                        acc[k] += lap[i][0][k];
                    }
                    let (off, bt) = if plan.bt_off.is_empty() {
                        (&b.offsets, &b.neighbours)
                    } else {
                        (&plan.bt_off, &plan.bt)
                    };
                    for &j in &bt[off[i] as usize..off[i + 1] as usize] {
                        for k in 0..3 {
                            acc[k] -= lap[j as usize][1][k];
                        }
                    }
                }
                *g = acc;
            });
        e
    }

    /// Largest force on a free node (the gradient's largest node norm).
    fn max_force(grad: &[[f64; 3]]) -> f64 {
        grad.par_iter()
            .with_min_len(4096)
            .map(|g| (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt())
            .reduce(|| 0.0, f64::max)
    }

    /// Drives the system to equilibrium from its positions; returns the positions.
    pub fn solve(&self, p: &SolveParams) -> Result<(Vec<[f64; 3]>, Report), String> {
        let mut prep = self.prepare()?;
        self.solve_prepared(&mut prep, p)
    }

    /// Checks the system and computes what a sequence of solves can share: the incidence
    /// lists and, once needed, the factored rest stiffness. Valid while the springs (ends,
    /// terms, constants), the fixed flags and the regularisation's neighbours stay the
    /// same; positions, fixed nodes' targets, rest lengths and the regularisation's rest
    /// coordinates may change between solves (the deformation's steps).
    pub fn prepare(&self) -> Result<Prepared, String> {
        if self.fixed.len() != self.positions.len() {
            return Err("spring system: one fixed flag per node expected".into());
        }
        for (i, s) in self.springs.iter().enumerate() {
            let ok = (s.a as usize) < self.positions.len()
                && self.terms[s.b.0 as usize..s.b.1 as usize]
                    .iter()
                    .all(|&(m, w)| (m as usize) < self.positions.len() && w.is_finite())
                && s.k.is_finite()
                && s.k >= 0.0
                && s.rest.is_finite();
            if !ok {
                return Err(format!(
                    "spring system: spring {i} of {} names a missing node or is not finite (node {}, k {}, rest {}, terms {:?})",
                    self.springs.len(),
                    s.a,
                    s.k,
                    s.rest,
                    self.terms.get(s.b.0 as usize..s.b.1 as usize)
                ));
            }
        }
        let n = self.positions.len();
        let mut free = vec![u32::MAX; n];
        let mut order = Vec::new();
        for i in 0..n {
            if !self.fixed[i] {
                free[i] = order.len() as u32;
                order.push(i as u32);
            }
        }
        Ok(Prepared {
            plan: self.plan(),
            free,
            order,
            factor: None,
            diagonal: None,
            work: Work::default(),
            shape: (n, self.springs.len(), self.terms.len()),
        })
    }

    /// Solves with what [`prepare`](Self::prepare) computed for this system.
    pub fn solve_prepared(
        &self,
        prep: &mut Prepared,
        p: &SolveParams,
    ) -> Result<(Vec<[f64; 3]>, Report), String> {
        if prep.shape != (self.positions.len(), self.springs.len(), self.terms.len())
            || self.fixed.len() != self.positions.len()
        {
            return Err("spring system: changed since it was prepared".into());
        }
        match p.method {
            Method::Relax => Ok(self.relax(prep, p)),
            Method::Lbfgs => self.lbfgs(prep, p),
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
    fn relax(&self, prep: &mut Prepared, p: &SolveParams) -> (Vec<[f64; 3]>, Report) {
        let scale = self.force_scale();
        if prep.diagonal.is_none() {
            prep.diagonal = Some(self.diagonal());
        }
        let Prepared {
            plan,
            diagonal,
            work,
            ..
        } = prep;
        let diag = diagonal.as_ref().expect("set above");
        let mut x = self.positions.clone();
        let mut g = vec![[0.0; 3]; x.len()];
        let omega = 0.8;
        let mut it = 0;
        let mut e = self.eval(plan, &x, &mut g, work, None);
        let mut res = Self::max_force(&g) / scale;
        while res > p.tol && it < p.max_iterations {
            x.par_iter_mut()
                .zip(&g)
                .zip(diag)
                .zip(&self.fixed)
                .for_each(|(((xi, gi), &di), &f)| {
                    if !f && di > 0.0 {
                        for k in 0..3 {
                            xi[k] -= omega * gi[k] / di;
                        }
                    }
                });
            e = self.eval(plan, &x, &mut g, work, None);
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

    /// The preconditioner: the rest stiffness `Σ k AᵀA` of the springs over the free
    /// nodes (index map `free`), lower triangle. The regularisation's `w LᵀL` is left out:
    /// reaching two rings, it triples the factor's fill for no fewer iterations, and its
    /// diagonal alone stiffens the smooth modes and takes five times as many (measured,
    /// docs/pipeline.md). Assembled column by column from the incidence lists, in
    /// parallel, the same for any thread count.
    fn stiffness(
        &self,
        plan: &Plan,
        free: &[u32],
        nf: usize,
    ) -> Result<SparseColMat<u32, f64>, String> {
        let n = self.positions.len();
        let mut order = vec![0u32; nf];
        for i in 0..n {
            if free[i] != u32::MAX {
                order[free[i] as usize] = i as u32;
            }
        }
        let eps = self.shift();
        // column c (node j): Σ over springs s at j of k_s w_j w_i for every node i of s
        // with free index ≥ c
        let columns: Vec<Vec<(u32, f64)>> = order
            .par_iter()
            .with_min_len(256)
            .map_init(
                || (vec![0.0f64; nf], vec![u32::MAX; nf], Vec::<u32>::new()),
                |(acc, seen, rows), &j| {
                    let c = free[j as usize];
                    rows.clear();
                    let mut add = |r: u32, v: f64| {
                        if seen[r as usize] != c {
                            seen[r as usize] = c;
                            acc[r as usize] = 0.0;
                            rows.push(r);
                        }
                        acc[r as usize] += v;
                    };
                    add(c, eps);
                    let incident =
                        &plan.inc[plan.off[j as usize] as usize..plan.off[j as usize + 1] as usize];
                    for &(si, wj) in incident {
                        let s = &self.springs[si as usize];
                        let far = &self.terms[s.b.0 as usize..s.b.1 as usize];
                        for (i, wi) in std::iter::once((s.a, -1.0)).chain(far.iter().copied()) {
                            let r = free[i as usize];
                            if r != u32::MAX && r >= c {
                                add(r, s.k * wi * wj);
                            }
                        }
                    }
                    rows.sort_unstable();
                    rows.iter()
                        .map(|&r| (r, acc[r as usize]))
                        .collect::<Vec<(u32, f64)>>()
                },
            )
            .collect();
        let mut col_ptr = Vec::with_capacity(nf + 1);
        col_ptr.push(0u32);
        let total: usize = columns.iter().map(|c| c.len()).sum();
        let mut row_idx = Vec::with_capacity(total);
        let mut val = Vec::with_capacity(total);
        for c in &columns {
            for &(r, v) in c {
                row_idx.push(r);
                val.push(v);
            }
            col_ptr.push(row_idx.len() as u32);
        }
        let sym = faer::sparse::SymbolicSparseColMat::new_checked(nf, nf, col_ptr, None, row_idx);
        Ok(SparseColMat::new(sym, val))
    }

    /// The rest stiffness's shift on its diagonal: it keeps nodes held by no spring (or a
    /// free rigid motion) solvable.
    fn shift(&self) -> f64 {
        1e-9 * self.springs.iter().map(|s| s.k).fold(1e-12, f64::max)
    }

    /// Moves the free nodes of `x` by the least-rest-energy extension of the fixed nodes'
    /// displacement from `reference`: `u_f = −K_ff⁻¹ K_fc u_c`.
    fn carry(
        &self,
        plan: &Plan,
        order: &[u32],
        factor: &mut Factor,
        reference: &[[f64; 3]],
        x: &mut [[f64; 3]],
    ) {
        let nf = order.len();
        let n = self.positions.len();
        // the displacement: the fixed nodes' move, the free nodes' so far
        let mut u: Vec<[f64; 3]> = (0..n)
            .map(|i| {
                if self.fixed[i] {
                    let (p, r) = (self.positions[i], reference[i]);
                    [p[0] - r[0], p[1] - r[1], p[2] - r[2]]
                } else {
                    [0.0; 3]
                }
            })
            .collect();
        let eps = self.shift();
        let mut rhs = vec![0.0; 3 * nf];
        // u_f from K_ff u_f = −K_fc u_c, then one step of iterative refinement: the
        // factor is single precision, and a rigid move should carry rigidly
        for _ in 0..2 {
            // the residual −K u over the free nodes: each spring's k a·u, then per free
            // node −Σ k a_i (a·u) gathered in order, less the shift's eps u_i
            let c: Vec<[f64; 3]> = self
                .springs
                .par_iter()
                .with_min_len(4096)
                .map(|s| {
                    let mut d = u[s.a as usize].map(|v| -v);
                    for &(m, w) in &self.terms[s.b.0 as usize..s.b.1 as usize] {
                        let q = u[m as usize];
                        for k in 0..3 {
                            d[k] += w * q[k];
                        }
                    }
                    d.map(|v| s.k * v)
                })
                .collect();
            fill_columns(&mut rhs, order, |i| {
                let ui = u[i as usize];
                let mut acc = [-eps * ui[0], -eps * ui[1], -eps * ui[2]];
                for &(si, wt) in
                    &plan.inc[plan.off[i as usize] as usize..plan.off[i as usize + 1] as usize]
                {
                    for k in 0..3 {
                        acc[k] -= wt * c[si as usize][k];
                    }
                }
                acc
            });
            factor.solve(&mut rhs);
            for (f, &i) in order.iter().enumerate() {
                let ui = &mut u[i as usize];
                ui[0] += rhs[f];
                ui[1] += rhs[nf + f];
                ui[2] += rhs[2 * nf + f];
            }
        }
        for &i in order {
            let (xi, ui) = (&mut x[i as usize], u[i as usize]);
            for k in 0..3 {
                xi[k] += ui[k];
            }
        }
    }

    /// L-BFGS with the rest stiffness as the initial inverse Hessian.
    fn lbfgs(
        &self,
        prep: &mut Prepared,
        p: &SolveParams,
    ) -> Result<(Vec<[f64; 3]>, Report), String> {
        let n = self.positions.len();
        let Prepared {
            plan,
            free,
            order,
            factor,
            work,
            ..
        } = prep;
        let (plan, free, order) = (&*plan, &*free, &*order);
        let nf = order.len();
        let scale = self.force_scale();
        let h_mean =
            self.springs.iter().map(|s| s.rest).sum::<f64>() / self.springs.len().max(1) as f64;
        let mut x = self.positions.clone();
        let mut g = vec![[0.0; 3]; n];
        let report = |it, res: f64, e| Report {
            method: Method::Lbfgs,
            iterations: it,
            residual: res,
            energy: e,
            converged: res <= p.tol,
        };
        if let Some(r) = &self.reference {
            if r.len() != n {
                return Err("spring system: one reference position per node expected".into());
            }
        }
        let moved = self
            .reference
            .as_ref()
            .is_some_and(|r| (0..n).any(|i| self.fixed[i] && r[i] != self.positions[i]));
        // (a start carried along is evaluated once carried, not before)
        let (mut e, mut res) = (0.0, f64::INFINITY);
        if nf == 0 || !moved {
            e = self.eval(plan, &x, &mut g, work, None);
            res = Self::max_force(&g) / scale;
            if nf == 0 || res <= p.tol {
                return Ok((x, report(0, res, e)));
            }
        }
        if factor.is_none() {
            let k = self.stiffness(plan, free, nf)?;
            *factor = Some(Factor::new(&k)?);
        }
        let factor = factor.as_mut().expect("set above");
        if let (true, Some(r)) = (moved, &self.reference) {
            self.carry(plan, order, factor, r, &mut x);
            e = self.eval(plan, &x, &mut g, work, None);
            res = Self::max_force(&g) / scale;
            if res <= p.tol {
                return Ok((x, report(0, res, e)));
            }
        }
        // vectors over the unknowns: three columns (x, y, z) of nf rows each, so the
        // preconditioner solves them in place
        let pack = |v: &[[f64; 3]], out: &mut [f64]| fill_columns(out, order, |i| v[i as usize]);
        let mut gv = vec![0.0; 3 * nf];
        pack(&g, &mut gv);
        let mut gv_new = vec![0.0; 3 * nf];
        let mut q = vec![0.0; 3 * nf];
        // the pairs kept in single precision (the recursion streams them all twice an
        // iteration; ρ from the rounded pair, so the recursion stays positive definite)
        let mut hist: std::collections::VecDeque<Pair> = std::collections::VecDeque::new();
        let mut x_new = x.clone();
        let mut g_new = vec![[0.0; 3]; n];
        let mut it = 0;
        let mut stalls = 0;
        // the initial inverse Hessian is gamma K0⁻¹
        let mut gamma = 1.0;
        let mut learnt = 1.0f64;
        while res > p.tol && it < p.max_iterations {
            // descent direction d = −q; fall back to the preconditioned gradient
            let mut slope = -two_loop(&hist, &gv, gamma, &mut q, |v| factor.solve(v));
            if slope >= 0.0 {
                hist.clear();
                gamma = 1.0;
                slope = -two_loop(&hist, &gv, gamma, &mut q, |v| factor.solve(v));
            }
            // backtracking line search (Armijo), from a step that moves no node by more
            // than half the mean rest length: the equilibrium reached is the one next to
            // the start, as the relaxation's, not one across a buckle. A rejected step is
            // cut to the cubic's minimum, kept within a tenth and a half of it (30
            // iterations and 40 evaluations for the bench's push, against 32 and 54 halving)
            let longest = (0..nf)
                .into_par_iter()
                .with_min_len(4096)
                .map(|f| {
                    (q[f] * q[f] + q[nf + f] * q[nf + f] + q[2 * nf + f] * q[2 * nf + f]).sqrt()
                })
                .reduce(|| 0.0, f64::max);
            let mut t = (0.5 * h_mean / longest.max(1e-300)).min(1.0);
            let t_first = t;
            let mut e_new;
            loop {
                x_new
                    .par_iter_mut()
                    .zip(x.par_iter().zip(free.par_iter()))
                    .with_min_len(4096)
                    .for_each(|(xn, (xi, &f))| {
                        if f != u32::MAX {
                            let f = f as usize;
                            *xn = [
                                xi[0] - t * q[f],
                                xi[1] - t * q[nf + f],
                                xi[2] - t * q[2 * nf + f],
                            ];
                        }
                    });
                e_new = self.eval(plan, &x_new, &mut g_new, work, Some(&x));
                if e_new <= e + 1e-4 * t * slope || t < 1e-10 {
                    break;
                }
                // the minimum of the cubic through the energy and its slope along the
                // step at 0 and t
                pack(&g_new, &mut gv_new);
                let slope_t = -pdot(&gv_new, &q);
                let d1 = slope + slope_t - 3.0 * (e_new - e) / t;
                let disc = d1 * d1 - slope * slope_t;
                let next = if disc >= 0.0 {
                    let d2 = disc.sqrt();
                    t - t * (slope_t + d2 - d1) / (slope_t - slope + 2.0 * d2)
                } else {
                    0.5 * t
                };
                t = if next.is_finite() {
                    next.clamp(0.1 * t, 0.5 * t)
                } else {
                    0.5 * t
                };
            }
            pack(&g_new, &mut gv_new);
            // the new pair (s, y), reusing the oldest pair's storage once the memory is full
            let (mut sv, mut yv) = if hist.len() >= p.memory.max(1) {
                let old = hist.pop_front().expect("non-empty");
                for h in hist.iter_mut() {
                    h.sy_older.remove(0);
                }
                (old.s, old.y)
            } else {
                (vec![0.0; 3 * nf], vec![0.0; 3 * nf])
            };
            let ss: Vec<&[f32]> = hist.iter().map(|h| &h.s[..]).collect();
            let (sy, sy_older) = new_pair(&mut sv, &mut yv, t, &q, &gv_new, &gv, &ss);
            drop(ss);
            // what the line search learnt: a step cut to t of its first trial says the
            // scale overshoots in directions the last step did not probe
            learnt = if t < t_first {
                learnt * (t / t_first).max(0.1)
            } else {
                (learnt * 1.25).min(1.0)
            };
            if sy > 1e-300 {
                // the rest stiffness's curvature along the step against the actual one
                // (the former from the accepted point's evaluation), times what the
                // line search learnt
                gamma = learnt * work.curvature / sy;
                hist.push_back(Pair {
                    s: sv,
                    y: yv,
                    rho: 1.0 / sy,
                    sy_older,
                });
            }
            // stalled: the energy no longer decreases at this precision
            if e - e_new <= 1e-15 * e.abs().max(1e-300) {
                stalls += 1;
            } else {
                stalls = 0;
            }
            std::mem::swap(&mut x, &mut x_new);
            e = e_new;
            std::mem::swap(&mut g, &mut g_new);
            std::mem::swap(&mut gv, &mut gv_new);
            res = Self::max_force(&g) / scale;
            it += 1;
            if t < 1e-10 || stalls >= 20 {
                break; // no progress possible at this precision
            }
        }
        Ok((x, report(it, res, e)))
    }
}

/// Fills three columns (x, y, z) of `order.len()` rows each with `f` of each unknown's node.
fn fill_columns(out: &mut [f64], order: &[u32], f: impl Fn(u32) -> [f64; 3] + Sync) {
    let (cx, rest) = out.split_at_mut(order.len());
    let (cy, cz) = rest.split_at_mut(order.len());
    cx.par_iter_mut()
        .zip(cy.par_iter_mut())
        .zip(cz.par_iter_mut())
        .zip(order.par_iter())
        .with_min_len(4096)
        .for_each(|(((a, b), c), &i)| {
            let q = f(i);
            (*a, *b, *c) = (q[0], q[1], q[2]);
        });
}

/// Dot product over fixed blocks summed in order: the same bits for any thread count.
fn pdot(a: &[f64], b: &[f64]) -> f64 {
    let parts: Vec<f64> = a
        .par_chunks(BLOCK)
        .zip(b.par_chunks(BLOCK))
        .map(|(a, b)| dot_block(a, b))
        .collect();
    parts.iter().sum()
}

/// `Σ a·b` over one block in eight interleaved partial sums, added pairwise at the end:
/// independent chains the compiler vectorises, where one running sum would wait on
/// every add (the dot products were latency-bound, not bandwidth-bound).
fn dot_block<A: Copy + Into<f64>, B: Copy + Into<f64>>(a: &[A], b: &[B]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k].into() * y[k].into();
        }
    }
    for (k, (&x, &y)) in ra.iter().zip(rb).enumerate() {
        acc[k] += x.into() * y.into();
    }
    let q = [
        acc[0] + acc[4],
        acc[1] + acc[5],
        acc[2] + acc[6],
        acc[3] + acc[7],
    ];
    (q[0] + q[2]) + (q[1] + q[3])
}

/// One L-BFGS pair in single precision: the step `s`, the gradient's change `y`, `ρ` =
/// 1 / `sᵀy` (of the rounded pair), and `s_jᵀ y` for each older pair `j`, oldest first.
struct Pair {
    s: Vec<f32>,
    y: Vec<f32>,
    rho: f64,
    sy_older: Vec<f64>,
}

/// The two-loop recursion, `q ← H g` for the pairs `hist` (oldest first) and the initial
/// inverse Hessian `γ K₀⁻¹` (`solve` applies `K₀⁻¹` in place); returns `gᵀ q`. Its dot
/// products against the running vector are taken from those against its start and the
/// pairs' own `s_jᵀ y_i`: four passes over the vectors, not two a pair.
fn two_loop(
    hist: &std::collections::VecDeque<Pair>,
    g: &[f64],
    gamma: f64,
    q: &mut [f64],
    solve: impl FnOnce(&mut [f64]),
) -> f64 {
    let k = hist.len();
    let ss: Vec<&[f32]> = hist.iter().map(|h| &h.s[..]).collect();
    let ys: Vec<&[f32]> = hist.iter().map(|h| &h.y[..]).collect();
    // α_i = ρ_i s_iᵀ (g − Σ_{j>i} α_j y_j), newest first
    let dots = multi_dot(g, &ss);
    let mut alphas = vec![0.0; k];
    for i in (0..k).rev() {
        let mut v = dots[i];
        for j in i + 1..k {
            v -= alphas[j] * hist[j].sy_older[i];
        }
        alphas[i] = hist[i].rho * v;
    }
    let terms: Vec<(f64, &[f32])> = ys.iter().zip(&alphas).map(|(y, a)| (-a, *y)).collect();
    combine(q, Some(g), 1.0, &terms, None);
    solve(q);
    // β_i = ρ_i y_iᵀ (γ K₀⁻¹ q + Σ_{j<i} (α_j − β_j) s_j), oldest first
    let dots = multi_dot(q, &ys);
    let mut coef: Vec<f64> = Vec::with_capacity(k);
    for i in 0..k {
        let mut v = gamma * dots[i];
        for (j, c) in coef.iter().enumerate() {
            v += c * hist[i].sy_older[j];
        }
        coef.push(alphas[i] - hist[i].rho * v);
    }
    let terms: Vec<(f64, &[f32])> = ss.iter().zip(&coef).map(|(s, c)| (*c, *s)).collect();
    combine(q, None, gamma, &terms, Some(g))
}

/// Blocks of the parallel passes over the unknowns ([`pdot`], the recursion's): each a
/// task, its partial sums added in order.
const BLOCK: usize = 8192;

/// `x·v` for each of `vs`, in one pass over fixed blocks summed in order (as
/// [`pdot`]'s): the same bits for any thread count.
fn multi_dot(x: &[f64], vs: &[&[f32]]) -> Vec<f64> {
    let parts: Vec<Vec<f64>> = x
        .par_chunks(BLOCK)
        .enumerate()
        .map(|(b, xb)| {
            let r = b * BLOCK..b * BLOCK + xb.len();
            vs.iter().map(|v| dot_block(xb, &v[r.clone()])).collect()
        })
        .collect();
    sum_blocks(&parts, vs.len())
}

/// The sums of `k` values over blocks, each block's added in block order.
fn sum_blocks(parts: &[Vec<f64>], k: usize) -> Vec<f64> {
    let mut sum = vec![0.0; k];
    for p in parts {
        for (o, v) in sum.iter_mut().zip(p) {
            *o += v;
        }
    }
    sum
}

/// `q ← c·q₀ + Σ aⱼ vⱼ`, `q₀` = `from` if given, else `q` itself (the terms added in their
/// order), then `Σ q·d` (0 without `d`), in one pass over fixed blocks summed in order.
fn combine(
    q: &mut [f64],
    from: Option<&[f64]>,
    c: f64,
    terms: &[(f64, &[f32])],
    d: Option<&[f64]>,
) -> f64 {
    let parts: Vec<f64> = q
        .par_chunks_mut(BLOCK)
        .enumerate()
        .map(|(b, q)| {
            let r = b * BLOCK..b * BLOCK + q.len();
            if let Some(f) = from {
                q.copy_from_slice(&f[r.clone()]);
            }
            if c != 1.0 {
                q.iter_mut().for_each(|v| *v *= c);
            }
            for &(a, x) in terms {
                for (qi, &xi) in q.iter_mut().zip(&x[r.clone()]) {
                    *qi += a * xi as f64;
                }
            }
            d.map_or(0.0, |d| dot_block(q, &d[r]))
        })
        .collect();
    parts.iter().sum()
}

/// A new pair from the step `−t q` and the gradients before and after, into `s` and `y`;
/// returns `sᵀy` and `s_jᵀ y` for each of `older`, in one pass over fixed blocks summed
/// in order.
fn new_pair(
    s: &mut [f32],
    y: &mut [f32],
    t: f64,
    q: &[f64],
    g_new: &[f64],
    g_old: &[f64],
    older: &[&[f32]],
) -> (f64, Vec<f64>) {
    let parts: Vec<Vec<f64>> = s
        .par_chunks_mut(BLOCK)
        .zip(y.par_chunks_mut(BLOCK))
        .enumerate()
        .map(|(b, (sb, yb))| {
            let r = b * BLOCK..b * BLOCK + sb.len();
            for (((si, yi), qi), (gn, go)) in sb
                .iter_mut()
                .zip(yb.iter_mut())
                .zip(&q[r.clone()])
                .zip(g_new[r.clone()].iter().zip(&g_old[r.clone()]))
            {
                *si = (-t * qi) as f32;
                *yi = (gn - go) as f32;
            }
            let mut d = vec![dot_block(sb, yb)];
            d.extend(older.iter().map(|o| dot_block(&o[r.clone()], yb)));
            d
        })
        .collect();
    let mut sum = sum_blocks(&parts, older.len() + 1);
    let sy = sum.remove(0);
    (sy, sum)
}

/// For every node, the springs it is an end or a far-end term of, with the weight its
/// gradient takes of the spring's force (−1 at the node end, +w at a term), and the nodes
/// whose Laplacian it enters.
struct Plan {
    off: Vec<u32>,
    inc: Vec<(u32, f64)>,
    /// The transpose of the regularisation's neighbour lists (CSR), empty when they are
    /// their own.
    bt_off: Vec<u32>,
    bt: Vec<u32>,
    plain: Option<Plain>,
}

/// Marks an incidence of [`Plain`] as the spring's node end (weight −1), not its far end.
const NODE_END: u32 = 1 << 31;

/// A system of plain springs only, compactly: each spring's two nodes, its constant and
/// rest length, and the incidence lists as spring indices ([`NODE_END`] set at the node end).
struct Plain {
    ends: Vec<[u32; 2]>,
    kr: Vec<[f64; 2]>,
    inc: Vec<u32>,
}

/// What a sequence of solves of one system shares (see [`SpringSystem::prepare`]).
pub struct Prepared {
    plan: Plan,
    /// Each node's index among the unknowns (`u32::MAX` if fixed), and the inverse.
    free: Vec<u32>,
    order: Vec<u32>,
    factor: Option<Factor>,
    diagonal: Option<Vec<f64>>,
    work: Work,
    /// Nodes, springs, terms: a cheap check that the system is the one prepared.
    shape: (usize, usize, usize),
}

/// Scratch of [`SpringSystem::eval`].
#[derive(Default)]
struct Work {
    /// Each spring's force on its far end, in single precision.
    force: Vec<[f32; 3]>,
    /// Per block of springs: energy, and the curvature along a step (see `eval`).
    energy: Vec<[f64; 2]>,
    curvature: f64,
    /// Per node `w r` and `w r / deg`, `r` its residual Laplacian coordinates.
    lap: Vec<[[f64; 3]; 2]>,
    lap_energy: Vec<f64>,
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic values in [−1, 1).
    fn noise(seed: u64, n: usize) -> Vec<f64> {
        let mut x = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (x >> 11) as f64 / (1u64 << 52) as f64 - 1.0
            })
            .collect()
    }

    /// The four-pass recursion against the textbook two-loop recursion (Nocedal and
    /// Wright, algorithm 7.4) on the same single-precision pairs, over several blocks,
    /// with a diagonal initial inverse Hessian; and each pair's kept `s_jᵀ y` against a
    /// plain dot product.
    #[test]
    fn the_four_pass_recursion_is_the_two_loop_recursion() {
        let n = 3 * 7000; // three blocks of the passes
        let diag: Vec<f64> = noise(1, n).iter().map(|v| 2.0 + v).collect();
        let mut hist = std::collections::VecDeque::new();
        for p in 0..6u64 {
            let (q, g_old) = (noise(10 + p, n), noise(20 + p, n));
            let t = 0.5 + 0.1 * p as f64;
            // a curvature along the step: y = D s, D positive
            let g_new: Vec<f64> = (0..n).map(|i| g_old[i] - t * q[i] * diag[i]).collect();
            let (mut s, mut y) = (vec![0.0f32; n], vec![0.0f32; n]);
            let older: Vec<&[f32]> = hist.iter().map(|h: &Pair| &h.s[..]).collect();
            let (sy, sy_older) = new_pair(&mut s, &mut y, t, &q, &g_new, &g_old, &older);
            let plain = |a: &[f32], b: &[f32]| -> f64 {
                a.iter().zip(b).map(|(&u, &v)| u as f64 * v as f64).sum()
            };
            assert!((sy - plain(&s, &y)).abs() <= 1e-12 * sy.abs());
            for (j, h) in hist.iter().enumerate() {
                let d = plain(&h.s, &y);
                assert!((sy_older[j] - d).abs() <= 1e-12 * (d.abs() + sy.abs()));
            }
            assert!(sy > 0.0);
            hist.push_back(Pair {
                s,
                y,
                rho: 1.0 / sy,
                sy_older,
            });
        }
        let g = noise(99, n);
        let gamma = 0.7;
        let solve = |v: &mut [f64]| {
            for (x, d) in v.iter_mut().zip(&diag) {
                *x /= d;
            }
        };
        let mut q = vec![0.0; n];
        let gq = two_loop(&hist, &g, gamma, &mut q, solve);
        // the textbook recursion, in double from the same pairs
        let dot =
            |a: &[f64], b: &[f32]| -> f64 { a.iter().zip(b).map(|(&u, &v)| u * v as f64).sum() };
        let mut r = g.clone();
        let mut alpha = vec![0.0; hist.len()];
        for (i, h) in hist.iter().enumerate().rev() {
            alpha[i] = h.rho * dot(&r, &h.s);
            for (x, &y) in r.iter_mut().zip(&h.y) {
                *x -= alpha[i] * y as f64;
            }
        }
        solve(&mut r);
        r.iter_mut().for_each(|x| *x *= gamma);
        for (i, h) in hist.iter().enumerate() {
            let beta = h.rho * dot(&r, &h.y);
            for (x, &s) in r.iter_mut().zip(&h.s) {
                *x += (alpha[i] - beta) * s as f64;
            }
        }
        let norm = r.iter().map(|x| x * x).sum::<f64>().sqrt();
        let diff = q
            .iter()
            .zip(&r)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(
            diff <= 1e-10 * norm,
            "four-pass against two-loop: {diff:e} of {norm:e}"
        );
        let gr: f64 = g.iter().zip(&r).map(|(a, b)| a * b).sum();
        assert!((gq - gr).abs() <= 1e-10 * gr.abs(), "gᵀq {gq} against {gr}");
        // the empty history: γ K₀⁻¹ g
        let mut q0 = vec![0.0; n];
        two_loop(
            &std::collections::VecDeque::new(),
            &g,
            gamma,
            &mut q0,
            solve,
        );
        for i in 0..n {
            assert!(
                (q0[i] - gamma * g[i] / diag[i]).abs()
                    <= 1e-15 * (g[i] / diag[i]).abs().max(1e-300)
            );
        }
    }
}
