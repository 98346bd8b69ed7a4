//! The preconditioner's sparse Cholesky factor `P K Pᵀ = L Lᵀ`, and its solves.
//!
//! faer computes the factor (AMD ordering, supernodal, in double precision). The solves
//! are ours, because the preconditioner solves three right-hand sides (x, y, z) at every
//! L-BFGS iteration and faer's, one dense-kernel call per supernode, are slow on skin
//! nets' small supernodes (six columns on average):
//! * the three right-hand sides go together, one row of four lanes (the fourth unused) per
//!   unknown, so one pass over `L` serves all three;
//! * the rows below a supernode's diagonal block are taken row by row over up to
//!   [`GROUP`] of its columns, so the sums stay in registers;
//! * the elimination tree is split into two groups of disjoint subtrees of about equal
//!   work and the top that joins them: the two groups are substituted on two threads
//!   (forward), then the top; backwards, the top, then the two groups. The groups' updates
//!   to the top go to one buffer each and are added in a fixed order, so the result is
//!   the same bits on one thread or two;
//! * AVX2 when the CPU has it, chosen at run time: the same code compiled twice, without
//!   FMA, so the same bits as without.

use faer::sparse::SparseColMat;
use faer::Side;
use std::ops::Range;

/// Columns a row's sums take at once.
const GROUP: usize = 8;

/// A supernode: columns `c0..c0 + w` (the diagonal block), then the rows
/// `pattern[pat..pat + m]` below it; its values column-major from `val`, `w + m` a column.
#[derive(Debug, Clone, Copy)]
struct Supernode {
    c0: usize,
    w: usize,
    pat: usize,
    m: usize,
    val: usize,
}

/// One thread's scratch: the rows below a supernode, and its sums into the top.
#[derive(Default)]
struct Scratch {
    tmp: Vec<[f64; 4]>,
    sink: Vec<[f64; 4]>,
}

pub(super) struct Factor {
    /// Row `i` of the permuted system is unknown `fwd[i]`.
    fwd: Vec<u32>,
    /// In substitution order: group A's subtrees, group B's, then the top.
    nodes: Vec<Supernode>,
    /// Supernodes of A, B and the top, and the first column of B and of the top.
    parts: [Range<usize>; 3],
    b_col: usize,
    top_col: usize,
    pattern: Vec<u32>,
    values: Vec<f64>,
    /// One over each column's diagonal entry.
    inv_diag: Vec<f64>,
    work: Vec<[f64; 4]>,
    scratch: [Scratch; 2],
}

impl Factor {
    /// Factors `k` (lower triangle, symmetric positive definite).
    pub(super) fn new(k: &SparseColMat<u32, f64>) -> Result<Factor, String> {
        use faer::sparse::linalg::cholesky as ch;
        let params = ch::CholeskySymbolicParams {
            supernodal_flop_ratio_threshold:
                faer::sparse::linalg::SupernodalThreshold::FORCE_SUPERNODAL,
            ..Default::default()
        };
        let symbolic = ch::factorize_symbolic_cholesky(
            k.symbolic(),
            Side::Lower,
            ch::SymmetricOrdering::Amd,
            params,
        )
        .map_err(|e| format!("stiffness: symbolic Cholesky failed: {e:?}"))?;
        let mut values = vec![0.0; symbolic.len_val()];
        let mut buf = dyn_stack::MemBuffer::new(
            symbolic.factorize_numeric_llt_scratch::<f64>(faer::Par::Seq, Default::default()),
        );
        symbolic
            .factorize_numeric_llt(
                &mut values,
                k.as_ref(),
                Side::Lower,
                Default::default(),
                faer::Par::Seq,
                dyn_stack::MemStack::new(&mut buf),
                Default::default(),
            )
            .map_err(|e| format!("stiffness: not positive definite: {e:?}"))?;
        let n = k.nrows();
        let fwd: Vec<u32> = match symbolic.perm() {
            Some(p) => p.arrays().0.to_vec(),
            None => (0..n as u32).collect(),
        };
        // the supernodes in faer's order (a postorder of the elimination tree)
        let mut nodes = Vec::new();
        let mut pattern = Vec::new();
        match symbolic.raw() {
            ch::SymbolicCholeskyRaw::Supernodal(sn) => {
                for s in 0..sn.n_supernodes() {
                    let (c0, c1) = (
                        sn.supernode_begin()[s] as usize,
                        sn.supernode_end()[s] as usize,
                    );
                    let rows = sn.supernode(s).pattern();
                    nodes.push(Supernode {
                        c0,
                        w: c1 - c0,
                        pat: pattern.len(),
                        m: rows.len(),
                        val: sn.col_ptr_for_val()[s] as usize,
                    });
                    pattern.extend_from_slice(rows);
                }
            }
            // small systems: one column a supernode, its diagonal entry stored first
            ch::SymbolicCholeskyRaw::Simplicial(sp) => {
                let (cp, ri) = (sp.col_ptr(), sp.row_idx());
                for j in 0..n {
                    let (a, b) = (cp[j] as usize, cp[j + 1] as usize);
                    nodes.push(Supernode {
                        c0: j,
                        w: 1,
                        pat: pattern.len(),
                        m: b - a - 1,
                        val: a,
                    });
                    pattern.extend_from_slice(&ri[a + 1..b]);
                }
            }
        }
        let groups = split(n, &nodes, &pattern);
        // renumber: group A's supernodes, group B's, the top, each in faer's order (a
        // topological order still: no supernode of one group is an ancestor of the other's)
        let mut order: Vec<usize> = Vec::with_capacity(nodes.len());
        for g in &groups {
            order.extend(g.iter().cloned());
        }
        let mut col_map = vec![0u32; n];
        let mut new_nodes = Vec::with_capacity(nodes.len());
        let mut next = 0;
        for &s in &order {
            let node = nodes[s];
            for j in 0..node.w {
                col_map[node.c0 + j] = (next + j) as u32;
            }
            new_nodes.push(Supernode { c0: next, ..node });
            next += node.w;
        }
        for r in &mut pattern {
            *r = col_map[*r as usize];
        }
        let mut new_fwd = vec![0u32; n];
        for c in 0..n {
            new_fwd[col_map[c] as usize] = fwd[c];
        }
        let mut inv_diag = vec![0.0; n];
        for s in &new_nodes {
            for j in 0..s.w {
                inv_diag[s.c0 + j] = 1.0 / values[s.val + j * (s.w + s.m) + j];
            }
        }
        let (na, nb) = (groups[0].len(), groups[1].len());
        let cols = |r: Range<usize>| -> usize { new_nodes[r].iter().map(|s| s.w).sum() };
        let b_col = cols(0..na);
        let top_col = b_col + cols(na..na + nb);
        let longest = new_nodes.iter().map(|s| s.m).max().unwrap_or(0);
        let scratch = [0, 1].map(|_| Scratch {
            tmp: vec![[0.0; 4]; longest],
            sink: vec![[0.0; 4]; n - top_col],
        });
        Ok(Factor {
            fwd: new_fwd,
            nodes: new_nodes,
            parts: [0..na, na..na + nb, na + nb..order.len()],
            b_col,
            top_col,
            pattern,
            values,
            inv_diag,
            work: vec![[0.0; 4]; n],
            scratch,
        })
    }

    /// The columns of the two groups and of the top (for tests).
    #[cfg(test)]
    fn split_columns(&self) -> [usize; 3] {
        [
            self.b_col,
            self.top_col - self.b_col,
            self.fwd.len() - self.top_col,
        ]
    }

    /// Solves `K v = rhs` in place for three right-hand sides, the columns of `rhs`
    /// (`n` rows each). The same bits for any thread count.
    pub(super) fn solve(&mut self, rhs: &mut [f64]) {
        let n = self.fwd.len();
        for (y, &f) in self.work.iter_mut().zip(&self.fwd) {
            let f = f as usize;
            *y = [rhs[f], rhs[n + f], rhs[2 * n + f], 0.0];
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            unsafe { self.substitute_avx2() };
        } else {
            self.substitute();
        }
        #[cfg(not(target_arch = "x86_64"))]
        self.substitute();
        for (y, &f) in self.work.iter().zip(&self.fwd) {
            let f = f as usize;
            (rhs[f], rhs[n + f], rhs[2 * n + f]) = (y[0], y[1], y[2]);
        }
    }

    /// [`substitute`](Self::substitute) compiled with AVX2 (and without FMA).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn substitute_avx2(&mut self) {
        self.substitute();
    }

    /// Forward then backward substitution of `work`: the two groups, then the top; the
    /// top, then the two groups.
    #[inline(always)]
    fn substitute(&mut self) {
        let (b_col, top_col) = (self.b_col, self.top_col);
        let (ya, rest) = self.work.split_at_mut(b_col);
        let (yb, yt) = rest.split_at_mut(top_col - b_col);
        let [sa, sb] = &mut self.scratch;
        let nodes = &self.nodes[..];
        let l = &Lower {
            pattern: &self.pattern,
            values: &self.values,
            inv_diag: &self.inv_diag,
        };
        let [pa, pb, pt] = self.parts.clone();
        let down = |part: Range<usize>, y: &mut [[f64; 4]], y0: usize, s: &mut Scratch| {
            s.sink.fill([0.0; 4]);
            for node in &nodes[part] {
                forward(node, y, y0, top_col, s, l);
            }
        };
        rayon::join(
            || down(pa.clone(), ya, 0, sa),
            || down(pb.clone(), yb, b_col, sb),
        );
        for ((y, a), b) in yt.iter_mut().zip(&sa.sink).zip(&sb.sink) {
            for k in 0..4 {
                y[k] += a[k];
                y[k] += b[k];
            }
        }
        for node in &nodes[pt.clone()] {
            forward(node, yt, top_col, usize::MAX, sa, l);
        }
        for node in nodes[pt].iter().rev() {
            backward(node, yt, top_col, (&[], top_col), sa, l);
        }
        let up = |part: Range<usize>, y: &mut [[f64; 4]], y0: usize, s: &mut Scratch| {
            for node in nodes[part].iter().rev() {
                backward(node, y, y0, (yt, top_col), s, l);
            }
        };
        rayon::join(|| up(pa, ya, 0, sa), || up(pb, yb, b_col, sb));
    }
}

/// The factor's arrays the substitutions read.
struct Lower<'a> {
    pattern: &'a [u32],
    values: &'a [f64],
    inv_diag: &'a [f64],
}

impl Lower<'_> {
    /// A supernode's columns, rows below its diagonal block, column length, those rows,
    /// its values, and one over its columns' diagonal entries.
    #[inline(always)]
    #[allow(clippy::type_complexity)]
    fn parts(&self, node: &Supernode) -> (usize, usize, usize, &[u32], &[f64], &[f64]) {
        let (w, m) = (node.w, node.m);
        let h = w + m;
        (
            w,
            m,
            h,
            &self.pattern[node.pat..node.pat + m],
            &self.values[node.val..node.val + h * w],
            &self.inv_diag[node.c0..node.c0 + w],
        )
    }
}

/// The forward substitution of one supernode on `y` (the rows from `y0`): its diagonal
/// block, then `y_r −= Σ_j L_rj y_j` for the rows below, those from `top` on into the
/// scratch's sink instead (`y_r += sink_r` later).
#[inline(always)]
fn forward(
    node: &Supernode,
    y: &mut [[f64; 4]],
    y0: usize,
    top: usize,
    s: &mut Scratch,
    lower: &Lower,
) {
    let (w, m, h, rows, block, inv) = lower.parts(node);
    let c0 = node.c0 - y0;
    for j in 0..w {
        let col = &block[j * h..j * h + w];
        let d = inv[j];
        let yj = y[c0 + j].map(|v| v * d);
        y[c0 + j] = yj;
        for (yi, &l) in y[c0 + j + 1..c0 + w].iter_mut().zip(&col[j + 1..]) {
            for k in 0..4 {
                yi[k] -= l * yj[k];
            }
        }
    }
    let t = &mut s.tmp[..m];
    let diag = &y[c0..c0 + w];
    for g0 in (0..w).step_by(GROUP) {
        let g = (w - g0).min(GROUP);
        let cols = &block[g0 * h + w..];
        let d = &diag[g0..g0 + g];
        match g {
            1 => below::<1>(cols, h, d, t, g0 == 0),
            2 => below::<2>(cols, h, d, t, g0 == 0),
            3 => below::<3>(cols, h, d, t, g0 == 0),
            4 => below::<4>(cols, h, d, t, g0 == 0),
            5 => below::<5>(cols, h, d, t, g0 == 0),
            6 => below::<6>(cols, h, d, t, g0 == 0),
            7 => below::<7>(cols, h, d, t, g0 == 0),
            _ => below::<GROUP>(cols, h, d, t, g0 == 0),
        }
    }
    for (tr, &r) in t.iter().zip(rows) {
        let r = r as usize;
        let yr = if r < top {
            &mut y[r - y0]
        } else {
            &mut s.sink[r - top]
        };
        for k in 0..4 {
            yr[k] -= tr[k];
        }
    }
}

/// The backward substitution of one supernode on `y` (the rows from `y0`), the rows
/// below it read from `y` or, past its end, from `top` (the rows from `top0`).
#[inline(always)]
fn backward(
    node: &Supernode,
    y: &mut [[f64; 4]],
    y0: usize,
    (top, top0): (&[[f64; 4]], usize),
    s: &mut Scratch,
    lower: &Lower,
) {
    let (w, m, h, rows, block, inv) = lower.parts(node);
    let c0 = node.c0 - y0;
    let end = y.len();
    let t = &mut s.tmp[..m];
    for (tr, &r) in t.iter_mut().zip(rows) {
        let r = r as usize;
        *tr = if r < y0 + end {
            y[r - y0]
        } else {
            top[r - top0]
        };
    }
    let diag = &mut y[c0..c0 + w];
    for g0 in (0..w).step_by(GROUP) {
        let g = (w - g0).min(GROUP);
        let cols = &block[g0 * h + w..];
        let d = &mut diag[g0..g0 + g];
        match g {
            1 => above::<1>(cols, h, t, d),
            2 => above::<2>(cols, h, t, d),
            3 => above::<3>(cols, h, t, d),
            4 => above::<4>(cols, h, t, d),
            5 => above::<5>(cols, h, t, d),
            6 => above::<6>(cols, h, t, d),
            7 => above::<7>(cols, h, t, d),
            _ => above::<GROUP>(cols, h, t, d),
        }
    }
    for j in (0..w).rev() {
        let col = &block[j * h..j * h + w];
        let mut xj = y[c0 + j];
        for (xi, &l) in y[c0 + j + 1..c0 + w].iter().zip(&col[j + 1..]) {
            for k in 0..4 {
                xj[k] -= l * xi[k];
            }
        }
        let d = inv[j];
        y[c0 + j] = xj.map(|v| v * d);
    }
}

/// The rows below a supernode's diagonal block in the forward substitution, for `G` of
/// its columns: `t_r = (t_r or 0) + Σ_j L_rj y_j`, the sum in column order; `cols` starts
/// at the first column's first row below the block, each column `h` long.
#[inline(always)]
fn below<const G: usize>(
    cols: &[f64],
    h: usize,
    top: &[[f64; 4]],
    t: &mut [[f64; 4]],
    first: bool,
) {
    let y: [[f64; 4]; G] = std::array::from_fn(|j| top[j]);
    let cols: [&[f64]; G] = std::array::from_fn(|j| &cols[j * h..j * h + t.len()]);
    for (r, tr) in t.iter_mut().enumerate() {
        let mut acc = if first { [0.0; 4] } else { *tr };
        for j in 0..G {
            let l = cols[j][r];
            for k in 0..4 {
                acc[k] += l * y[j][k];
            }
        }
        *tr = acc;
    }
}

/// The same in the backward substitution: `x_j −= Σ_r L_rj x_r`, each sum in row order.
#[inline(always)]
fn above<const G: usize>(cols: &[f64], h: usize, t: &[[f64; 4]], top: &mut [[f64; 4]]) {
    let cols: [&[f64]; G] = std::array::from_fn(|j| &cols[j * h..j * h + t.len()]);
    let mut acc = [[0.0f64; 4]; G];
    for (r, tr) in t.iter().enumerate() {
        for j in 0..G {
            let l = cols[j][r];
            for k in 0..4 {
                acc[j][k] += l * tr[k];
            }
        }
    }
    for (x, a) in top.iter_mut().zip(&acc) {
        for k in 0..4 {
            x[k] -= a[k];
        }
    }
}

/// Splits the elimination tree of `nodes` (a postorder) into two groups of disjoint
/// subtrees of about equal work and the top that joins them (every supernode not in a
/// group): the supernodes of each, in order. Descends from the roots, moving the heaviest
/// subtree's root into the top, while that makes the two groups better balanced and the
/// top stays under a tenth of the work.
fn split(n: usize, nodes: &[Supernode], pattern: &[u32]) -> [Vec<usize>; 3] {
    let ns = nodes.len();
    let mut of_col = vec![0usize; n];
    for (s, node) in nodes.iter().enumerate() {
        of_col[node.c0..node.c0 + node.w].fill(s);
    }
    // the parent: the supernode of the first row below; work: the values to visit
    let mut parent = vec![usize::MAX; ns];
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); ns];
    let mut roots = Vec::new();
    let mut work = vec![0usize; ns];
    let mut first = (0..ns).collect::<Vec<_>>();
    for (s, node) in nodes.iter().enumerate() {
        work[s] += node.w * (node.w + node.m);
        match pattern[node.pat..node.pat + node.m].iter().min() {
            Some(&r) => {
                let p = of_col[r as usize];
                parent[s] = p;
                children[p].push(s);
            }
            None => roots.push(s),
        }
    }
    let mut size = vec![1usize; ns];
    for s in 0..ns {
        let p = parent[s];
        if p != usize::MAX {
            if p <= s {
                return [Vec::new(), Vec::new(), (0..ns).collect()]; // not a postorder
            }
            work[p] += work[s];
            size[p] += size[s];
            first[p] = first[p].min(first[s]);
        }
    }
    // each subtree must be the contiguous range first..=s
    if (0..ns).any(|s| s + 1 - first[s] != size[s]) {
        return [Vec::new(), Vec::new(), (0..ns).collect()];
    }
    let total: usize = roots.iter().map(|&r| work[r]).sum();
    let own = |s: usize| nodes[s].w * (nodes[s].w + nodes[s].m);
    // balance the candidates into two groups, heaviest first into the lighter one
    let partition = |cands: &[usize]| -> (Vec<usize>, Vec<usize>, usize) {
        let mut sorted = cands.to_vec();
        sorted.sort_by_key(|&c| (std::cmp::Reverse(work[c]), c));
        let (mut a, mut b, mut wa, mut wb) = (Vec::new(), Vec::new(), 0, 0);
        for c in sorted {
            if wa <= wb {
                a.push(c);
                wa += work[c];
            } else {
                b.push(c);
                wb += work[c];
            }
        }
        (a, b, wa.max(wb))
    };
    let mut cands = roots.clone();
    let mut top: Vec<usize> = Vec::new();
    let mut top_work = 0;
    let (mut best_top, mut best_cands) = (top.clone(), cands.clone());
    let mut best = total;
    for _ in 0..256 {
        let (_, _, longest) = partition(&cands);
        if longest + top_work < best {
            best = longest + top_work;
            best_top = top.clone();
            best_cands = cands.clone();
        }
        let Some(h) = cands.iter().copied().max_by_key(|&c| (work[c], c)) else {
            break;
        };
        if children[h].is_empty() || 10 * (top_work + own(h)) > total {
            break;
        }
        cands.retain(|&c| c != h);
        cands.extend(children[h].iter().copied());
        top.push(h);
        top_work += own(h);
    }
    let (a, b, _) = partition(&best_cands);
    let expand = |roots: &[usize]| -> Vec<usize> {
        let mut v: Vec<usize> = roots.iter().flat_map(|&r| first[r]..=r).collect();
        v.sort_unstable();
        v
    };
    let mut t = best_top;
    t.sort_unstable();
    [expand(&a), expand(&b), t]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grid Laplacian with uneven weights plus a small diagonal (lower triangle),
    /// `side²` unknowns.
    fn grid(side: usize) -> SparseColMat<u32, f64> {
        let n = side * side;
        let mut trip = Vec::new();
        let mut diag: Vec<f64> = (0..n).map(|a| 0.01 + (a % 7) as f64 * 0.01).collect();
        for i in 0..side {
            for j in 0..side {
                let a = i * side + j;
                for (di, dj) in [(0, 1), (1, 0), (1, 1)] {
                    if i + di < side && j + dj < side {
                        let b = (i + di) * side + j + dj;
                        let k = 1.0 + (b % 5) as f64 * 0.1;
                        trip.push(faer::sparse::Triplet::new(b as u32, a as u32, -k));
                        diag[a] += k;
                        diag[b] += k;
                    }
                }
            }
        }
        for (a, &d) in diag.iter().enumerate() {
            trip.push(faer::sparse::Triplet::new(a as u32, a as u32, d));
        }
        SparseColMat::try_new_from_triplets(n, n, &trip).unwrap()
    }

    fn apply(k: &SparseColMat<u32, f64>, x: &[f64]) -> Vec<f64> {
        let n = k.nrows();
        let mut y = vec![0.0; x.len()];
        for c in 0..n {
            for (r, v) in k.row_idx_of_col(c).zip(k.val_of_col(c)) {
                for l in 0..3 {
                    y[l * n + r] += v * x[l * n + c];
                    if r != c {
                        y[l * n + c] += v * x[l * n + r];
                    }
                }
            }
        }
        y
    }

    #[test]
    fn solves_three_right_hand_sides_the_same_on_one_thread_or_two() {
        let k = grid(60);
        let n = k.nrows();
        let b: Vec<f64> = (0..3 * n)
            .map(|i| ((i * 7919) % 1000) as f64 - 500.0)
            .collect();
        let mut f = Factor::new(&k).unwrap();
        let [a, bb, t] = f.split_columns();
        assert!(a > 0 && bb > 0, "the tree was split: {a} {bb} {t}");
        assert!(a.abs_diff(bb) < (a + bb) / 4, "balanced: {a} {bb} {t}");
        let mut x = b.clone();
        f.solve(&mut x);
        let r = apply(&k, &x);
        let err = r
            .iter()
            .zip(&b)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f64::max);
        let scale = b.iter().map(|v| v.abs()).fold(0.0, f64::max);
        assert!(err < 1e-9 * scale, "residual {err}");
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mut y = b.clone();
            pool.install(|| f.solve(&mut y));
            assert!(y == x, "{threads} threads");
        }
    }

    #[test]
    fn a_tiny_system_solves_too() {
        let k = grid(2);
        let n = k.nrows();
        let b: Vec<f64> = (0..3 * n).map(|i| i as f64).collect();
        let mut f = Factor::new(&k).unwrap();
        let mut x = b.clone();
        f.solve(&mut x);
        let r = apply(&k, &x);
        assert!(r.iter().zip(&b).all(|(p, q)| (p - q).abs() < 1e-9));
    }
}
