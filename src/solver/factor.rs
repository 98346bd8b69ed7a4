//! The preconditioner's sparse Cholesky factor `P K Pᵀ = L Lᵀ`, and its solves.
//!
//! The factor is split by nested dissection's first level: a separator `S` (a ring of
//! unknowns around the limb, [`bisect`]) cuts the unknowns into parts `A` and `B` that
//! share no stiffness, ordered `A`, `B`, `S`. Then `L_AA`, `L_SA` come from factoring
//! `K[A∪S, A∪S]` alone (faer: AMD over the part and the separator with the separator
//! moved last, supernodal) and `L_BB`, `L_SB` from `K[B∪S, B∪S]`, the two on two
//! threads; each also gives its update to the separator's block, and
//! `L_SS = chol(K_SS − L_SA L_SAᵀ − L_SB L_SBᵀ)` is dense (double precision). On the
//! solver bench's net (19 660 unknowns) the separator has 104 and the two parts 9 734 and
//! 9 822; the factor takes 31–38 ms against 66–85 ms for AMD and faer over the whole.
//!
//! The parts are factored in single precision, which the solves read anyway (about a
//! fifth off faer's numeric factorization), unless a pivot keeps less than 10⁻⁴ of its
//! diagonal entry (rounding has eaten it: a node held by nearly nothing, or a rigid
//! motion kept only by the solver's small shift), in a part or in the separator's
//! Schur complement, where a nearly singular system shows: then everything is factored
//! again in double precision, as before (tested).
//!
//! The solves are ours, because the preconditioner solves three right-hand sides (x, y, z) at every
//! L-BFGS iteration and faer's, one dense-kernel call per supernode, are slow on skin
//! nets' small supernodes (six columns on average):
//! * the three right-hand sides go together, one row of four lanes (the fourth unused) per
//!   unknown, so one pass over `L` serves all three;
//! * they read `L` in single precision, summing in double: a solve streams the whole factor
//!   twice, and on skin nets it outgrows the cache in double (13 MB for the bench's net,
//!   16 MB of L3 here), so this halves what bounds it. The preconditioner is then `L̃L̃ᵀ`
//!   for the rounded `L̃`: still symmetric positive definite, within f32's precision of
//!   `K`;
//! * the rows below a supernode's diagonal block (most of the factor) are taken four rows
//!   at a time over up to [`GROUP`] of its columns, each right-hand side in an array of
//!   its own (gathered and scattered by 4 × 4 transposes), so each value is converted
//!   once for the three right-hand sides and no lane is idle: half the instructions of
//!   taking them row by row with the three right-hand sides as lanes (10.5 M against
//!   23.5 M a solve of the bench's net under cachegrind). Each column is padded with
//!   zeros to a multiple of four rows. The diagonal blocks are still taken row by row;
//! * the two parts are substituted on two threads (forward), then the separator;
//!   backwards, the separator, then the two parts. The parts' updates to the separator go
//!   to one buffer each and are added in a fixed order, so the result is the same bits on
//!   one thread or two;
//! * AVX2 when the CPU has it, chosen at run time: the sweeps compiled twice, the AVX2
//!   build's row kernels written in intrinsics (left to the compiler, the backward kernel's
//!   accumulators came out scalar and spilled to the stack: half a solve's time), each
//!   lane's products and sums those of the portable kernels in the same order, without
//!   FMA, so the same bits (tested).

use faer::sparse::SparseColMat;
use faer::Side;

/// Columns a row's sums take at once.
const GROUP: usize = 8;

/// A supernode: columns `c0..c0 + w` (the diagonal block), then the rows
/// `pattern[pat..pat + m]` below it. Its values from `val`: the diagonal block
/// column-major (`w` a column), then the rows below column-major, each column padded
/// with zeros to `m4`, a multiple of 4 (the solves take the rows below four at a time).
#[derive(Debug, Clone, Copy)]
struct Supernode {
    c0: usize,
    w: usize,
    pat: usize,
    m: usize,
    m4: usize,
    val: usize,
}

/// One thread's scratch: the rows below a supernode, one array per right-hand side,
/// and its sums into the top.
#[derive(Default)]
struct Scratch {
    tmp: [Vec<f64>; 3],
    sink: Vec<[f64; 4]>,
}

pub(super) struct Factor {
    /// Row `i` of the permuted system is unknown `fwd[i]`.
    fwd: Vec<u32>,
    /// Part A's supernodes, part B's, and the separator's (one dense supernode).
    groups: [Group; 3],
    /// The first column of B and of the separator.
    b_col: usize,
    top_col: usize,
    /// One over each column's diagonal entry.
    inv_diag: Vec<f64>,
    work: Vec<[f64; 4]>,
    scratch: [Scratch; 2],
    /// The substitutions in their AVX2 build (the CPU has it; tests may turn it off).
    avx2: bool,
    /// The parts were factored in single precision (else in double: see [`separator`]).
    #[cfg_attr(not(test), allow(dead_code))]
    single: bool,
}

impl Factor {
    /// Factors `k` (lower triangle, symmetric positive definite).
    pub(super) fn new(k: &SparseColMat<u32, f64>) -> Result<Factor, String> {
        let n = k.nrows();
        let label = bisect(k);
        // each unknown's index among its part's (A, B, separator), in index order
        let mut members: [Vec<u32>; 3] = [Vec::new(), Vec::new(), Vec::new()];
        let mut local = vec![0u32; n];
        for i in 0..n {
            let m = &mut members[label[i] as usize];
            local[i] = m.len() as u32;
            m.push(i as u32);
        }
        let (na, nb, ns) = (members[0].len(), members[1].len(), members[2].len());
        let top_col = na + nb;
        // the separator's block of K, dense (lower triangle)
        let mut kss = faer::Mat::<f64>::zeros(ns, ns);
        for &j in &members[2] {
            let (rows, vals) = (k.row_idx_of_col_raw(j as usize), k.val_of_col(j as usize));
            for (&i, &v) in rows.iter().zip(vals) {
                if label[i as usize] == 2 {
                    let (a, b) = (local[i as usize], local[j as usize]);
                    kss[(a.max(b) as usize, a.min(b) as usize)] += v;
                }
            }
        }
        let ctx = Ctx {
            k,
            label: &label,
            local: &local,
            sep: &members[2],
            kss: &kss,
            top_col,
        };
        // the parts in single precision where they keep their pivots; if the separator
        // then loses its own (its Schur complement is where a nearly singular system
        // shows), all again in double
        let factor_parts = |single: bool| {
            let (pa, pb) = rayon::join(
                || ctx.part(0, &members[0], 0, single),
                || ctx.part(1, &members[1], na, single),
            );
            Ok::<_, String>([pa?, pb?])
        };
        let mut parts = factor_parts(true)?;
        let d = match separator(&kss, &parts) {
            Ok(d) => d,
            Err(_) if parts.iter().any(|p| p.single) => {
                parts = factor_parts(false)?;
                separator(&kss, &parts)?
            }
            Err(e) => return Err(e),
        };
        let single = parts.iter().any(|p| p.single);
        let mut fwd = Vec::with_capacity(n);
        let [pa, pb] = parts;
        fwd.extend_from_slice(&pa.fwd);
        fwd.extend_from_slice(&pb.fwd);
        fwd.extend_from_slice(&members[2]);
        // a permutation, as `solve`'s scatter from two threads needs
        let mut seen = vec![false; n];
        for &f in &fwd {
            assert!(
                !std::mem::replace(&mut seen[f as usize], true),
                "the factor's order repeats an unknown"
            );
        }
        assert_eq!(fwd.len(), n, "the factor's order covers every unknown");
        let mut top = (Vec::new(), Vec::new());
        if ns > 0 {
            top.0.push(Supernode {
                c0: top_col,
                w: ns,
                pat: 0,
                m: 0,
                m4: 0,
                val: 0,
            });
            for j in 0..ns {
                top.1
                    .extend((0..ns).map(|i| if i >= j { d[(i, j)] } else { 0.0 }));
            }
        }
        let top = Group::new(top.0, Vec::new(), &top.1);
        let mut inv_diag = Vec::with_capacity(n);
        for p in [&pa.group, &pb.group, &top] {
            inv_diag.extend_from_slice(&p.1);
        }
        debug_assert_eq!(inv_diag.len(), n, "the groups cover the columns in order");
        let groups = [pa.group.0, pb.group.0, top.0];
        let longest = groups
            .iter()
            .flat_map(|g| g.nodes.iter().map(|s| s.m4))
            .max()
            .unwrap_or(0);
        let scratch = [0, 1].map(|_| Scratch {
            tmp: [0, 1, 2].map(|_| vec![0.0; longest]),
            sink: vec![[0.0; 4]; ns],
        });
        Ok(Factor {
            fwd,
            groups,
            b_col: na,
            top_col,
            inv_diag,
            work: vec![[0.0; 4]; n],
            scratch,
            avx2: has_avx2(),
            single,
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
    ///
    /// Forward then backward substitution, permuted into `work`: the two groups, then the
    /// top; the top, then the two groups. Each runs as [`sweep`], in its AVX2 build when
    /// the CPU has it; each group's rows are gathered from `rhs` and scattered back on its
    /// own thread.
    pub(super) fn solve(&mut self, rhs: &mut [f64]) {
        let n = self.fwd.len();
        assert_eq!(rhs.len(), 3 * n, "three columns of one row per unknown");
        let (b_col, top_col) = (self.b_col, self.top_col);
        let (fa, rest) = self.fwd.split_at(b_col);
        let (fb, ft) = rest.split_at(top_col - b_col);
        let (ya, rest) = self.work.split_at_mut(b_col);
        let (yb, yt) = rest.split_at_mut(top_col - b_col);
        let gather = |y: &mut [[f64; 4]], fwd: &[u32], rhs: &[f64]| {
            for (y, &f) in y.iter_mut().zip(fwd) {
                let f = f as usize;
                *y = [rhs[f], rhs[n + f], rhs[2 * n + f], 0.0];
            }
        };
        let [sa, sb] = &mut self.scratch;
        let inv_diag = &self.inv_diag[..];
        let [la, lb, lt] = self.groups.each_ref().map(|g| Lower {
            nodes: &g.nodes,
            pattern: &g.pattern,
            values: &g.values,
            inv_diag,
            avx2: self.avx2,
        });
        let src = &*rhs;
        rayon::join(
            || {
                gather(ya, fa, src);
                sweep(Pass::down(&la, ya, 0, top_col, sa))
            },
            || {
                gather(yb, fb, src);
                sweep(Pass::down(&lb, yb, b_col, top_col, sb))
            },
        );
        gather(yt, ft, src);
        for ((y, a), b) in yt.iter_mut().zip(&sa.sink).zip(&sb.sink) {
            for k in 0..4 {
                y[k] += a[k];
                y[k] += b[k];
            }
        }
        sweep(Pass::both(&lt, yt, top_col, sa));
        let yt = &*yt;
        let out = Columns(rhs.as_mut_ptr());
        let scatter = |y: &[[f64; 4]], fwd: &[u32], out: &Columns| {
            for (y, &f) in y.iter().zip(fwd) {
                let f = f as usize;
                assert!(f < n);
                // SAFETY: `f < n` and `rhs` has 3 n values; `fwd` is a permutation
                // (checked in `new`), so the top and the groups write disjoint values,
                // and nothing else reads or writes `rhs` until they have.
                unsafe {
                    *out.0.add(f) = y[0];
                    *out.0.add(n + f) = y[1];
                    *out.0.add(2 * n + f) = y[2];
                }
            }
        };
        scatter(yt, ft, &out);
        rayon::join(
            || {
                sweep(Pass::up(&la, ya, 0, (yt, top_col), sa));
                scatter(ya, fa, &out)
            },
            || {
                sweep(Pass::up(&lb, yb, b_col, (yt, top_col), sb));
                scatter(yb, fb, &out)
            },
        );
    }
}

/// The right-hand sides' columns, written by both groups' threads at their own rows.
struct Columns(*mut f64);

// SAFETY: shared only by `Factor::solve`'s two groups, which write disjoint values.
unsafe impl Sync for Columns {}

/// Which substitutions a [`sweep`] does.
#[derive(Clone, Copy, PartialEq)]
enum Sweep {
    /// Forward, the sums into rows from `top` on going to the scratch's sink.
    Down,
    /// Backward, the rows past `y`'s end read from the given top.
    Up,
    /// Forward then backward (the top itself).
    Both,
}

/// One group's substitutions: on `y` (its rows, from `y0`), the sums into rows from `top`
/// on going to the scratch's sink (forward), the rows past `y`'s end read from `above`
/// (backward).
struct Pass<'a> {
    how: Sweep,
    l: &'a Lower<'a>,
    y: &'a mut [[f64; 4]],
    y0: usize,
    top: usize,
    above: (&'a [[f64; 4]], usize),
    s: &'a mut Scratch,
}

impl<'a> Pass<'a> {
    /// Forward.
    fn down(
        l: &'a Lower<'a>,
        y: &'a mut [[f64; 4]],
        y0: usize,
        top: usize,
        s: &'a mut Scratch,
    ) -> Self {
        let (how, above) = (Sweep::Down, (&[][..], top));
        Pass {
            how,
            l,
            y,
            y0,
            top,
            above,
            s,
        }
    }

    /// Backward.
    fn up(
        l: &'a Lower<'a>,
        y: &'a mut [[f64; 4]],
        y0: usize,
        above: (&'a [[f64; 4]], usize),
        s: &'a mut Scratch,
    ) -> Self {
        let (how, top) = (Sweep::Up, above.1);
        Pass {
            how,
            l,
            y,
            y0,
            top,
            above,
            s,
        }
    }

    /// Forward then backward, over the whole of `y` (the top).
    fn both(l: &'a Lower<'a>, y: &'a mut [[f64; 4]], y0: usize, s: &'a mut Scratch) -> Self {
        let (how, top, above) = (Sweep::Both, usize::MAX, (&[][..], y0));
        Pass {
            how,
            l,
            y,
            y0,
            top,
            above,
            s,
        }
    }
}

/// Runs a [`Pass`], in the AVX2 build when the CPU has it: the same code compiled twice,
/// without FMA, so the same bits either way. (A function of its own, not a closure of one
/// with the feature: a closure does not inherit it, and the kernels inlined into it would
/// be built for baseline SSE2.)
fn sweep(p: Pass) {
    #[cfg(target_arch = "x86_64")]
    if p.l.avx2 {
        // SAFETY: set only when the CPU has AVX2 ([`has_avx2`]).
        return unsafe { sweep_avx2(p) };
    }
    sweep_body::<false>(p)
}

/// Whether this CPU runs the substitutions' AVX2 build.
fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx2");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// [`sweep_body`] compiled with AVX2 (and without FMA).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sweep_avx2(p: Pass) {
    sweep_body::<true>(p)
}

/// A [`Pass`]; with `AVX`, its row kernels written with AVX2 intrinsics (the same
/// operations in the same order as the portable ones, so the same bits), for the AVX2
/// build alone: left to the compiler, the backward kernel's `G` accumulators of four lanes
/// came out as scalar code spilled to the stack, half of a solve's time.
#[inline(always)]
fn sweep_body<const AVX: bool>(p: Pass) {
    let Pass {
        how,
        l,
        y,
        y0,
        top,
        above,
        s,
    } = p;
    if how != Sweep::Up {
        if how == Sweep::Down {
            s.sink.fill([0.0; 4]);
        }
        for node in l.nodes {
            forward::<AVX>(node, y, y0, top, s, l);
        }
    }
    if how != Sweep::Down {
        for node in l.nodes.iter().rev() {
            backward::<AVX>(node, y, y0, above, s, l);
        }
    }
}

/// A group's supernodes (in substitution order) and their arrays.
#[derive(Default)]
struct Group {
    nodes: Vec<Supernode>,
    pattern: Vec<u32>,
    /// The values, in single precision: the solves sum in double but read the factor
    /// so, half the memory traffic of a solve, which streams the whole factor twice.
    values: Vec<Val>,
}

impl Group {
    /// The group of `nodes` (its columns contiguous, in order) with its factor's `values`
    /// (each node's from its `val`, column-major, `w + m` a column; `m4` is set here),
    /// and one over each of its columns' diagonal entries, in column order.
    fn new<T: Copy + Into<f64>>(
        mut nodes: Vec<Supernode>,
        pattern: Vec<u32>,
        values: &[T],
    ) -> (Group, Vec<f64>) {
        let inv = nodes
            .iter()
            .flat_map(|s| (0..s.w).map(move |j| 1.0 / values[s.val + j * (s.w + s.m) + j].into()))
            .collect();
        let size: usize = nodes
            .iter()
            .map(|s| s.w * (s.w + s.m.next_multiple_of(4)))
            .sum();
        let mut out: Vec<Val> = Vec::with_capacity(size);
        for s in &mut nodes {
            let (w, m, h) = (s.w, s.m, s.w + s.m);
            let m4 = m.next_multiple_of(4);
            let at = out.len();
            for j in 0..w {
                out.extend(
                    values[s.val + j * h..s.val + j * h + w]
                        .iter()
                        .map(|&v| v.into() as Val),
                );
            }
            for j in 0..w {
                let col = &values[s.val + j * h + w..s.val + (j + 1) * h];
                out.extend(col.iter().map(|&v| v.into() as Val));
                out.extend(std::iter::repeat_n(0.0, m4 - m));
            }
            (s.m4, s.val) = (m4, at);
        }
        (
            Group {
                nodes,
                pattern,
                values: out,
            },
            inv,
        )
    }
}

/// How the solves store the factor's values.
type Val = f32;

/// A group's arrays the substitutions read, and the diagonal's inverses.
struct Lower<'a> {
    nodes: &'a [Supernode],
    pattern: &'a [u32],
    values: &'a [Val],
    inv_diag: &'a [f64],
    /// Only when the CPU has AVX2.
    avx2: bool,
}

impl Lower<'_> {
    /// A supernode's columns, rows below its diagonal block and their padded count, those
    /// rows, its diagonal block's values and those of the rows below, and one over its
    /// columns' diagonal entries.
    #[inline(always)]
    #[allow(clippy::type_complexity)]
    fn parts(&self, node: &Supernode) -> (usize, usize, usize, &[u32], &[Val], &[Val], &[f64]) {
        let (w, m, m4) = (node.w, node.m, node.m4);
        let d = node.val + w * w;
        (
            w,
            m,
            m4,
            &self.pattern[node.pat..node.pat + m],
            &self.values[node.val..d],
            &self.values[d..d + w * m4],
            &self.inv_diag[node.c0..node.c0 + w],
        )
    }
}

/// The forward substitution of one supernode on `y` (the rows from `y0`): its diagonal
/// block, then `y_r −= Σ_j L_rj y_j` for the rows below, those from `top` on into the
/// scratch's sink instead (`y_r += sink_r` later).
#[inline(always)]
fn forward<const AVX: bool>(
    node: &Supernode,
    y: &mut [[f64; 4]],
    y0: usize,
    top: usize,
    s: &mut Scratch,
    lower: &Lower,
) {
    let (w, m, m4, rows, block, below_block, inv) = lower.parts(node);
    let c0 = node.c0 - y0;
    // the diagonal block, GROUP columns at a time: their own triangle, then the rows after
    // them, summed in registers
    let yb = &mut y[c0..c0 + w];
    for g0 in (0..w).step_by(GROUP) {
        let g = (w - g0).min(GROUP);
        for j in g0..g0 + g {
            let col = &block[j * w..j * w + g0 + g];
            let d = inv[j];
            let yj = scale::<AVX>(yb[j], d);
            yb[j] = yj;
            for (yi, &l) in yb[j + 1..g0 + g].iter_mut().zip(&col[j + 1..]) {
                sub_scaled::<AVX>(yi, l as f64, &yj);
            }
        }
        let (done, rest) = yb.split_at_mut(g0 + g);
        if !rest.is_empty() {
            by_width!(
                g,
                AVX,
                below_into,
                &block[g0 * w + g0 + g..],
                w,
                &done[g0..],
                rest
            );
        }
    }
    if m == 0 {
        return;
    }
    let [t0, t1, t2] = &mut s.tmp;
    let mut t = [&mut t0[..m4], &mut t1[..m4], &mut t2[..m4]];
    let diag = &y[c0..c0 + w];
    for g0 in (0..w).step_by(GROUP) {
        let g = (w - g0).min(GROUP);
        let cols = &below_block[g0 * m4..];
        let d = &diag[g0..g0 + g];
        by_width!(g, AVX, below, cols, m4, d, &mut t, g0 == 0);
    }
    let t = t.map(|tk| &*tk);
    let mut i = 0;
    #[cfg(target_arch = "x86_64")]
    if AVX {
        // four rows at a time, transposed in registers
        while i + 4 <= m {
            let mut dst: [*mut [f64; 4]; 4] = [std::ptr::null_mut(); 4];
            for (d, &r) in dst.iter_mut().zip(&rows[i..i + 4]) {
                let r = r as usize;
                *d = if r < top {
                    &mut y[r - y0]
                } else {
                    &mut s.sink[r - top]
                };
            }
            // SAFETY: AVX2 build; the rows are distinct, so are the pointers
            unsafe { avx2::scatter4(t, i, dst) };
            i += 4;
        }
    }
    for (i, &r) in rows.iter().enumerate().skip(i) {
        let r = r as usize;
        let yr = if r < top {
            &mut y[r - y0]
        } else {
            &mut s.sink[r - top]
        };
        for k in 0..3 {
            yr[k] -= t[k][i];
        }
    }
}

/// The backward substitution of one supernode on `y` (the rows from `y0`), the rows
/// below it read from `y` or, past its end, from `top` (the rows from `top0`).
#[inline(always)]
fn backward<const AVX: bool>(
    node: &Supernode,
    y: &mut [[f64; 4]],
    y0: usize,
    (top, top0): (&[[f64; 4]], usize),
    s: &mut Scratch,
    lower: &Lower,
) {
    let (w, m, m4, rows, block, below_block, inv) = lower.parts(node);
    let c0 = node.c0 - y0;
    let end = y.len();
    let [t0, t1, t2] = &mut s.tmp;
    let mut t = [&mut t0[..m4], &mut t1[..m4], &mut t2[..m4]];
    let mut i = 0;
    #[cfg(target_arch = "x86_64")]
    if AVX {
        // four rows at a time, transposed in registers
        while i + 4 <= m {
            let mut src: [&[f64; 4]; 4] = [&[0.0; 4]; 4];
            for (v, &r) in src.iter_mut().zip(&rows[i..i + 4]) {
                let r = r as usize;
                *v = if r < y0 + end {
                    &y[r - y0]
                } else {
                    &top[r - top0]
                };
            }
            // SAFETY: AVX2 build
            unsafe { avx2::gather4(src, &mut t, i) };
            i += 4;
        }
    }
    for (i, &r) in rows.iter().enumerate().skip(i) {
        let r = r as usize;
        let v = if r < y0 + end {
            y[r - y0]
        } else {
            top[r - top0]
        };
        for k in 0..3 {
            t[k][i] = v[k];
        }
    }
    for tk in &mut t {
        tk[m..].fill(0.0);
    }
    let t = t.map(|tk| &*tk);
    // GROUP columns at a time from the last: the rows below, the diagonal block's rows
    // after them (final already), then their own triangle
    let yb = &mut y[c0..c0 + w];
    for g0 in (0..w).step_by(GROUP).rev() {
        let g = (w - g0).min(GROUP);
        if m > 0 {
            by_width!(
                g,
                AVX,
                above_rows,
                &below_block[g0 * m4..],
                m4,
                t,
                &mut yb[g0..g0 + g]
            );
        }
        let (head, rest) = yb.split_at_mut(g0 + g);
        if !rest.is_empty() {
            by_width!(
                g,
                AVX,
                above,
                &block[g0 * w + g0 + g..],
                w,
                rest,
                &mut head[g0..]
            );
        }
        for j in (g0..g0 + g).rev() {
            let col = &block[j * w..j * w + g0 + g];
            let mut xj = yb[j];
            for (xi, &l) in yb[j + 1..g0 + g].iter().zip(&col[j + 1..]) {
                sub_scaled::<AVX>(&mut xj, l as f64, xi);
            }
            yb[j] = scale::<AVX>(xj, inv[j]);
        }
    }
}

/// `y −= l x`, lane by lane (with `l` = 1, `y −= x`: the product is exact).
#[inline(always)]
fn sub_scaled<const AVX: bool>(y: &mut [f64; 4], l: f64, x: &[f64; 4]) {
    #[cfg(target_arch = "x86_64")]
    if AVX {
        // SAFETY: as in `below_into`.
        return unsafe { avx2::sub_scaled(y, l, x) };
    }
    for k in 0..4 {
        y[k] -= l * x[k];
    }
}

/// `x d`, lane by lane.
#[inline(always)]
fn scale<const AVX: bool>(x: [f64; 4], d: f64) -> [f64; 4] {
    #[cfg(target_arch = "x86_64")]
    if AVX {
        // SAFETY: as in `below_into`.
        return unsafe { avx2::scale(x, d) };
    }
    x.map(|v| v * d)
}

/// `f::<g, avx>(args)` for a group of `g` ≤ [`GROUP`] columns: the sums' loop bodies
/// are specialised by width, so they stay in registers.
macro_rules! by_width {
    ($g:expr, $avx:ident, $f:ident, $($a:expr),*) => {
        match $g {
            1 => $f::<1, $avx>($($a),*),
            2 => $f::<2, $avx>($($a),*),
            3 => $f::<3, $avx>($($a),*),
            4 => $f::<4, $avx>($($a),*),
            5 => $f::<5, $avx>($($a),*),
            6 => $f::<6, $avx>($($a),*),
            7 => $f::<7, $avx>($($a),*),
            _ => $f::<GROUP, $avx>($($a),*),
        }
    };
}
use by_width;

/// The rows of a diagonal block after a group of `G` of its columns, in the forward
/// substitution: `y_r −= Σ_j L_rj y_j`, the sum in column order; `cols` as [`below`]'s.
#[inline(always)]
fn below_into<const G: usize, const AVX: bool>(
    cols: &[Val],
    h: usize,
    top: &[[f64; 4]],
    y: &mut [[f64; 4]],
) {
    #[cfg(target_arch = "x86_64")]
    if AVX {
        // SAFETY: AVX is set only in the AVX2 build, run when the CPU has it.
        return unsafe { avx2::below_into::<G>(cols, h, top, y) };
    }
    let x: [[f64; 4]; G] = std::array::from_fn(|j| top[j]);
    let cols: [&[Val]; G] = std::array::from_fn(|j| &cols[j * h..j * h + y.len()]);
    for (r, yr) in y.iter_mut().enumerate() {
        let mut acc = [0.0; 4];
        for j in 0..G {
            let l = cols[j][r] as f64;
            for k in 0..4 {
                acc[k] += l * x[j][k];
            }
        }
        for k in 0..4 {
            yr[k] -= acc[k];
        }
    }
}

/// The rows below a supernode's diagonal block in the forward substitution, for `G` of
/// its columns: `t_kr = (t_kr or 0) + Σ_j L_rj y_jk` for each right-hand side `k`, the
/// sum in column order; `cols` starts at the first column's first row below the block,
/// each column `h` long (a multiple of 4, as `t`'s). Vectorised over the rows: each
/// value is read once for the three right-hand sides.
#[inline(always)]
fn below<const G: usize, const AVX: bool>(
    cols: &[Val],
    h: usize,
    top: &[[f64; 4]],
    t: &mut [&mut [f64]; 3],
    first: bool,
) {
    #[cfg(target_arch = "x86_64")]
    if AVX {
        // SAFETY: as in `below_into`.
        return unsafe { avx2::below::<G>(cols, h, top, t, first) };
    }
    let cols: [&[Val]; G] = std::array::from_fn(|j| &cols[j * h..j * h + t[0].len()]);
    for (k, tk) in t.iter_mut().enumerate() {
        let y: [f64; G] = std::array::from_fn(|j| top[j][k]);
        for (r, tr) in tk.iter_mut().enumerate() {
            let mut acc = if first { 0.0 } else { *tr };
            for j in 0..G {
                acc += cols[j][r] as f64 * y[j];
            }
            *tr = acc;
        }
    }
}

/// The rows below a supernode's diagonal block in the backward substitution, for `G` of
/// its columns: `x_jk −= Σ_r L_rj t_kr`, each sum in four partial sums (the rows `r`
/// mod 4, in row order) added as `(s₀ + s₁) + (s₂ + s₃)`; `cols` and `t` as [`below`]'s.
#[inline(always)]
fn above_rows<const G: usize, const AVX: bool>(
    cols: &[Val],
    h: usize,
    t: [&[f64]; 3],
    top: &mut [[f64; 4]],
) {
    #[cfg(target_arch = "x86_64")]
    if AVX {
        // SAFETY: as in `below_into`.
        return unsafe { avx2::above_rows::<G>(cols, h, t, top) };
    }
    let m4 = t[0].len();
    for (j, x) in top.iter_mut().enumerate().take(G) {
        let col = &cols[j * h..j * h + m4];
        for k in 0..3 {
            let mut acc = [0.0; 4];
            for (l, tk) in col.chunks_exact(4).zip(t[k].chunks_exact(4)) {
                for lane in 0..4 {
                    acc[lane] += l[lane] as f64 * tk[lane];
                }
            }
            x[k] -= (acc[0] + acc[1]) + (acc[2] + acc[3]);
        }
    }
}

/// The same in the backward substitution: `x_j −= Σ_r L_rj x_r`, each sum in row order.
#[inline(always)]
fn above<const G: usize, const AVX: bool>(
    cols: &[Val],
    h: usize,
    t: &[[f64; 4]],
    top: &mut [[f64; 4]],
) {
    #[cfg(target_arch = "x86_64")]
    if AVX {
        // SAFETY: as in `below_into`.
        return unsafe { avx2::above::<G>(cols, h, t, top) };
    }
    let cols: [&[Val]; G] = std::array::from_fn(|j| &cols[j * h..j * h + t.len()]);
    let mut acc = [[0.0f64; 4]; G];
    for (r, tr) in t.iter().enumerate() {
        for j in 0..G {
            let l = cols[j][r] as f64;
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

/// The row kernels in AVX2 intrinsics: each lane's operations those of the portable
/// kernels above, in the same order (a product, then a sum; no FMA), so the same bits.
/// The reads are bounds-checked once per call, by the asserts.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Val;
    use std::arch::x86_64::*;

    /// `G` columns' values in row `r` of `cols` (each `h` long), each as four lanes.
    #[inline(always)]
    unsafe fn lanes<const G: usize>(c: *const Val, h: usize, r: usize) -> [__m256d; G] {
        std::array::from_fn(|j| _mm256_set1_pd(*c.add(j * h + r) as f64))
    }

    #[inline(always)]
    unsafe fn load(v: &[f64; 4]) -> __m256d {
        _mm256_loadu_pd(v.as_ptr())
    }

    #[inline(always)]
    unsafe fn store(v: &mut [f64; 4], x: __m256d) {
        _mm256_storeu_pd(v.as_mut_ptr(), x)
    }

    /// [`super::sub_scaled`].
    #[target_feature(enable = "avx2")]
    #[inline]
    pub(super) unsafe fn sub_scaled(y: &mut [f64; 4], l: f64, x: &[f64; 4]) {
        store(
            y,
            _mm256_sub_pd(load(y), _mm256_mul_pd(_mm256_set1_pd(l), load(x))),
        );
    }

    /// [`super::scale`].
    #[target_feature(enable = "avx2")]
    #[inline]
    pub(super) unsafe fn scale(x: [f64; 4], d: f64) -> [f64; 4] {
        let mut out = [0.0; 4];
        store(&mut out, _mm256_mul_pd(load(&x), _mm256_set1_pd(d)));
        out
    }

    /// The columns' reach: `G` columns `h` apart, `m` rows each, within `cols`.
    #[inline(always)]
    fn check<const G: usize>(cols: &[Val], h: usize, m: usize) {
        assert!(m == 0 || G == 0 || (G - 1) * h + m <= cols.len());
    }

    /// [`super::below_into`].
    #[target_feature(enable = "avx2")]
    #[inline]
    pub(super) unsafe fn below_into<const G: usize>(
        cols: &[Val],
        h: usize,
        top: &[[f64; 4]],
        y: &mut [[f64; 4]],
    ) {
        check::<G>(cols, h, y.len());
        let x: [__m256d; G] = std::array::from_fn(|j| load(&top[j]));
        let c = cols.as_ptr();
        for (r, yr) in y.iter_mut().enumerate() {
            let l = lanes::<G>(c, h, r);
            let mut acc = _mm256_setzero_pd();
            for j in 0..G {
                acc = _mm256_add_pd(acc, _mm256_mul_pd(l[j], x[j]));
            }
            store(yr, _mm256_sub_pd(load(yr), acc));
        }
    }

    /// Four rows of column `j` (`h` long) from row `r`.
    #[inline(always)]
    unsafe fn rows4(c: *const Val, h: usize, j: usize, r: usize) -> __m256d {
        _mm256_cvtps_pd(_mm_loadu_ps(c.add(j * h + r)))
    }

    /// [`super::below`].
    #[target_feature(enable = "avx2")]
    #[inline]
    pub(super) unsafe fn below<const G: usize>(
        cols: &[Val],
        h: usize,
        top: &[[f64; 4]],
        t: &mut [&mut [f64]; 3],
        first: bool,
    ) {
        let m4 = t[0].len();
        assert!(m4 % 4 == 0 && t[1].len() == m4 && t[2].len() == m4 && top.len() >= G);
        check::<G>(cols, h, m4);
        let c = cols.as_ptr();
        // (loops, not closures: a closure does not inherit the AVX2 feature)
        let mut y = [[_mm256_setzero_pd(); G]; 3];
        for k in 0..3 {
            for j in 0..G {
                y[k][j] = _mm256_set1_pd(top[j][k]);
            }
        }
        let [t0, t1, t2] = t;
        let tp = [t0.as_mut_ptr(), t1.as_mut_ptr(), t2.as_mut_ptr()];
        for r4 in 0..m4 / 4 {
            let r = 4 * r4;
            let mut l = [_mm256_setzero_pd(); G];
            for j in 0..G {
                l[j] = rows4(c, h, j, r);
            }
            for k in 0..3 {
                let mut acc = if first {
                    _mm256_setzero_pd()
                } else {
                    _mm256_loadu_pd(tp[k].add(r))
                };
                for j in 0..G {
                    acc = _mm256_add_pd(acc, _mm256_mul_pd(l[j], y[k][j]));
                }
                _mm256_storeu_pd(tp[k].add(r), acc);
            }
        }
    }

    /// [`super::above_rows`]: four columns at a time, so the sums stay in registers.
    #[target_feature(enable = "avx2")]
    #[inline]
    pub(super) unsafe fn above_rows<const G: usize>(
        cols: &[Val],
        h: usize,
        t: [&[f64]; 3],
        top: &mut [[f64; 4]],
    ) {
        let m4 = t[0].len();
        assert!(m4 % 4 == 0 && t[1].len() == m4 && t[2].len() == m4 && top.len() >= G);
        check::<G>(cols, h, m4);
        let c = cols.as_ptr();
        let mut j0 = 0;
        while j0 < G {
            match G - j0 {
                1 => above4::<1>(c, h, j0, t, top),
                2 => above4::<2>(c, h, j0, t, top),
                3 => above4::<3>(c, h, j0, t, top),
                _ => above4::<4>(c, h, j0, t, top),
            }
            j0 += 4;
        }
    }

    /// [`above_rows`] for the `W` ≤ 4 columns from `j0`.
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn above4<const W: usize>(
        c: *const Val,
        h: usize,
        j0: usize,
        t: [&[f64]; 3],
        top: &mut [[f64; 4]],
    ) {
        let m4 = t[0].len();
        let mut acc = [[_mm256_setzero_pd(); 3]; W];
        let tp = [t[0].as_ptr(), t[1].as_ptr(), t[2].as_ptr()];
        for r4 in 0..m4 / 4 {
            let r = 4 * r4;
            let v = [
                _mm256_loadu_pd(tp[0].add(r)),
                _mm256_loadu_pd(tp[1].add(r)),
                _mm256_loadu_pd(tp[2].add(r)),
            ];
            for j in 0..W {
                let l = rows4(c, h, j0 + j, r);
                for k in 0..3 {
                    acc[j][k] = _mm256_add_pd(acc[j][k], _mm256_mul_pd(l, v[k]));
                }
            }
        }
        for j in 0..W {
            // (a₀ + a₁) + (a₂ + a₃) for the three sums at once, the fourth lane zero
            let p = _mm256_hadd_pd(acc[j][0], acc[j][1]);
            let q = _mm256_hadd_pd(acc[j][2], _mm256_setzero_pd());
            let lo = _mm256_permute2f128_pd::<0x20>(p, q);
            let hi = _mm256_permute2f128_pd::<0x31>(p, q);
            let x = &mut top[j0 + j];
            store(x, _mm256_sub_pd(load(x), _mm256_add_pd(lo, hi)));
        }
    }

    /// `*dst[i] −= (t₀, t₁, t₂, 0)` of row `at + i`, for four rows.
    #[target_feature(enable = "avx2")]
    #[inline]
    pub(super) unsafe fn scatter4(t: [&[f64]; 3], at: usize, dst: [*mut [f64; 4]; 4]) {
        assert!(at + 4 <= t[0].len() && at + 4 <= t[1].len() && at + 4 <= t[2].len());
        let a = _mm256_loadu_pd(t[0].as_ptr().add(at));
        let b = _mm256_loadu_pd(t[1].as_ptr().add(at));
        let c = _mm256_loadu_pd(t[2].as_ptr().add(at));
        let z = _mm256_setzero_pd();
        let (u0, u1) = (_mm256_unpacklo_pd(a, b), _mm256_unpackhi_pd(a, b));
        let (v0, v1) = (_mm256_unpacklo_pd(c, z), _mm256_unpackhi_pd(c, z));
        let r = [
            _mm256_permute2f128_pd::<0x20>(u0, v0),
            _mm256_permute2f128_pd::<0x20>(u1, v1),
            _mm256_permute2f128_pd::<0x31>(u0, v0),
            _mm256_permute2f128_pd::<0x31>(u1, v1),
        ];
        for i in 0..4 {
            let y = &mut *dst[i];
            store(y, _mm256_sub_pd(load(y), r[i]));
        }
    }

    /// Rows `at..at + 4` of `t` (its three arrays) from the first three lanes of `src`.
    #[target_feature(enable = "avx2")]
    #[inline]
    pub(super) unsafe fn gather4(src: [&[f64; 4]; 4], t: &mut [&mut [f64]; 3], at: usize) {
        assert!(at + 4 <= t[0].len() && at + 4 <= t[1].len() && at + 4 <= t[2].len());
        let y = [load(src[0]), load(src[1]), load(src[2]), load(src[3])];
        let (u0, u1) = (
            _mm256_unpacklo_pd(y[0], y[1]),
            _mm256_unpackhi_pd(y[0], y[1]),
        );
        let (u2, u3) = (
            _mm256_unpacklo_pd(y[2], y[3]),
            _mm256_unpackhi_pd(y[2], y[3]),
        );
        _mm256_storeu_pd(
            t[0].as_mut_ptr().add(at),
            _mm256_permute2f128_pd::<0x20>(u0, u2),
        );
        _mm256_storeu_pd(
            t[1].as_mut_ptr().add(at),
            _mm256_permute2f128_pd::<0x20>(u1, u3),
        );
        _mm256_storeu_pd(
            t[2].as_mut_ptr().add(at),
            _mm256_permute2f128_pd::<0x31>(u0, u2),
        );
    }

    /// [`super::above`].
    #[target_feature(enable = "avx2")]
    #[inline]
    pub(super) unsafe fn above<const G: usize>(
        cols: &[Val],
        h: usize,
        t: &[[f64; 4]],
        top: &mut [[f64; 4]],
    ) {
        check::<G>(cols, h, t.len());
        assert!(top.len() >= G);
        let c = cols.as_ptr();
        let mut acc = [_mm256_setzero_pd(); G];
        for (r, tr) in t.iter().enumerate() {
            let l = lanes::<G>(c, h, r);
            let v = load(tr);
            for j in 0..G {
                acc[j] = _mm256_add_pd(acc[j], _mm256_mul_pd(l[j], v));
            }
        }
        for (x, a) in top.iter_mut().zip(acc) {
            store(x, _mm256_sub_pd(load(x), a));
        }
    }
}

/// Unknowns fewer than this are factored whole, on one thread.
const SPLIT_MIN: usize = 1000;

/// Nested dissection's first level: labels each unknown of `k`'s graph 0 (part A), 1
/// (part B) or 2 (the separator, which alone touches both). The largest connected
/// component is cut along one level of a breadth-first search from a pseudo-peripheral
/// unknown (on a skin net, a ring around the limb), the level that best balances the two
/// sides' work against the separator's dense block; the other components go whole to the
/// lighter side. Everything is A when the system is small or no level cuts it well.
fn bisect(k: &SparseColMat<u32, f64>) -> Vec<u8> {
    let n = k.nrows();
    let mut label = vec![0u8; n];
    if n < SPLIT_MIN {
        return label;
    }
    // the graph, both directions
    let mut off = vec![0usize; n + 1];
    for j in 0..n {
        for &i in k.row_idx_of_col_raw(j) {
            if i as usize != j {
                off[i as usize + 1] += 1;
                off[j + 1] += 1;
            }
        }
    }
    for i in 0..n {
        off[i + 1] += off[i];
    }
    let mut adj = vec![0u32; off[n]];
    let mut fill = off.clone();
    for j in 0..n {
        for &i in k.row_idx_of_col_raw(j) {
            let i = i as usize;
            if i != j {
                adj[fill[i]] = j as u32;
                fill[i] += 1;
                adj[fill[j]] = i as u32;
                fill[j] += 1;
            }
        }
    }
    let nbrs = |v: usize| &adj[off[v]..off[v + 1]];
    // breadth-first levels from `root` over its component: (the unknowns in visiting
    // order, where each level starts)
    let mut level = vec![u32::MAX; n];
    let bfs = |root: usize, level: &mut [u32]| -> (Vec<u32>, Vec<usize>) {
        let (mut order, mut starts) = (vec![root as u32], vec![0]);
        level[root] = 0;
        let mut head = 0;
        while head < order.len() {
            let v = order[head] as usize;
            head += 1;
            for &u in nbrs(v) {
                if level[u as usize] == u32::MAX {
                    level[u as usize] = level[v] + 1;
                    if level[u as usize] as usize == starts.len() {
                        starts.push(order.len());
                    }
                    order.push(u);
                }
            }
        }
        starts.push(order.len());
        (order, starts)
    };
    // the components, each with the last level of a search from its first unknown
    let mut comps: Vec<(Vec<u32>, usize)> = Vec::new();
    for v in 0..n {
        if level[v] == u32::MAX {
            let (order, starts) = bfs(v, &mut level);
            comps.push((order, starts[starts.len() - 2]));
        }
    }
    comps.sort_by_key(|c| (std::cmp::Reverse(c.0.len()), c.0[0]));
    // the largest from a pseudo-peripheral root: that last level's least connected unknown
    // (a double sweep)
    let (big, last) = (&comps[0].0, comps[0].1);
    let root = big[last..]
        .iter()
        .map(|&v| (nbrs(v as usize).len(), v as usize))
        .min()
        .expect("a level is never empty")
        .1;
    for &v in big {
        level[v as usize] = u32::MAX;
    }
    let (order, starts) = bfs(root, &mut level);
    let comps: Vec<&Vec<u32>> = comps.iter().map(|c| &c.0).collect();
    // the level that minimises the larger side's work (about the factor's mean column
    // length a column) plus the separator's dense block
    let levels = starts.len() - 1;
    let column = (k.compute_nnz() / n).max(1) * 8;
    // the other components, largest first, each to the lighter side
    let sides = |before: usize, after: usize| -> [usize; 2] {
        let mut side = [before, after];
        for c in &comps[1..] {
            let g = usize::from(side[0] > side[1]);
            side[g] += c.len();
        }
        side
    };
    let mut best = None;
    for l in 1..levels.saturating_sub(1) {
        let sep = starts[l + 1] - starts[l];
        let [a, b] = sides(starts[l], order.len() - starts[l + 1]);
        let cost = column * a.max(b) + sep * sep / 2;
        if best.is_none_or(|(c, _)| cost < c) {
            best = Some((cost, l));
        }
    }
    let Some((cost, l)) = best else {
        return label;
    };
    // no better than not splitting
    if cost >= column * n {
        return label;
    }
    let mut side = [starts[l], order.len() - starts[l + 1]];
    for (at, &v) in order.iter().enumerate() {
        label[v as usize] = if at < starts[l] {
            0
        } else if at < starts[l + 1] {
            2
        } else {
            1
        };
    }
    for c in &comps[1..] {
        let g = usize::from(side[0] > side[1]);
        side[g] += c.len();
        for &v in c.iter() {
            label[v as usize] = g as u8;
        }
    }
    label
}

/// What the two parts' factorizations share.
struct Ctx<'a> {
    k: &'a SparseColMat<u32, f64>,
    label: &'a [u8],
    local: &'a [u32],
    sep: &'a [u32],
    /// The separator's block of `k`.
    kss: &'a faer::Mat<f64>,
    /// The first column of the separator in the whole factor.
    top_col: usize,
}

/// One part's share of the factor: its supernodes (columns and rows numbered as in the
/// whole factor), the unknown of each of its columns, and its update to the separator's
/// block, `L_SP L_SPᵀ`.
struct Part {
    /// Its group and one over its columns' diagonal entries.
    group: (Group, Vec<f64>),
    fwd: Vec<u32>,
    update: Option<faer::Mat<f64>>,
    /// Factored in single precision.
    single: bool,
}

impl Ctx<'_> {
    /// Factors the principal submatrix of part `p` (`own`, its columns from `base` in the
    /// whole factor) and the separator, `K[P∪S, P∪S]`, the part's unknowns first in AMD
    /// order and the separator last: its columns of `P` are the whole factor's, and its
    /// separator block `C` gives `L_SP L_SPᵀ = K_SS − C Cᵀ`.
    fn part(&self, p: u8, own: &[u32], base: usize, single: bool) -> Result<Part, String> {
        use faer::sparse::linalg::cholesky as ch;
        let (np, ns) = (own.len(), self.sep.len());
        if np == 0 {
            return Ok(Part {
                group: (Group::default(), Vec::new()),
                fwd: Vec::new(),
                update: None,
                single: false,
            });
        }
        let at = |i: u32| -> Option<u32> {
            match self.label[i as usize] {
                2 => Some(np as u32 + self.local[i as usize]),
                q if q == p => Some(self.local[i as usize]),
                _ => None,
            }
        };
        // K[P∪S, P∪S], lower triangle, each column's rows unsorted (a counting sort)
        let dim = np + ns;
        let entries = || {
            own.iter().chain(self.sep).flat_map(move |&j| {
                let lj = at(j).expect("a member");
                let (rows, vals) = (
                    self.k.row_idx_of_col_raw(j as usize),
                    self.k.val_of_col(j as usize),
                );
                rows.iter()
                    .zip(vals)
                    .filter_map(move |(&i, &v)| at(i).map(|li| (li.max(lj), li.min(lj), v)))
            })
        };
        let mut col_ptr = vec![0u32; dim + 1];
        for (_, c, _) in entries() {
            col_ptr[c as usize + 1] += 1;
        }
        for c in 0..dim {
            col_ptr[c + 1] += col_ptr[c];
        }
        let nnz = col_ptr[dim] as usize;
        let (mut row_idx, mut val) = (vec![0u32; nnz], vec![0.0; nnz]);
        let mut next = col_ptr.clone();
        for (r, c, v) in entries() {
            let at = &mut next[c as usize];
            (row_idx[*at as usize], val[*at as usize]) = (r, v);
            *at += 1;
        }
        let m = SparseColMat::new(
            faer::sparse::SymbolicSparseColMat::new_unsorted_checked(
                dim, dim, col_ptr, None, row_idx,
            ),
            val,
        );
        // AMD over the part and the separator, then the separator moved last: the part's
        // order sees the fill the separator will bring (a constrained minimum degree)
        let (mut fwd, mut inv) = (vec![0u32; dim], vec![0u32; dim]);
        {
            let mut buf = dyn_stack::MemBuffer::new(
                faer::sparse::linalg::amd::order_maybe_unsorted_scratch::<u32>(
                    dim,
                    m.compute_nnz(),
                ),
            );
            faer::sparse::linalg::amd::order_maybe_unsorted(
                &mut fwd,
                &mut inv,
                m.symbolic(),
                Default::default(),
                dyn_stack::MemStack::new(&mut buf),
            )
            .map_err(|e| format!("stiffness: AMD ordering failed: {e:?}"))?;
        }
        let mut own_first: Vec<u32> = fwd.iter().copied().filter(|&f| (f as usize) < np).collect();
        own_first.extend(np as u32..dim as u32);
        fwd = own_first;
        for (c, &f) in fwd.iter().enumerate() {
            inv[f as usize] = c as u32;
        }
        let params = ch::CholeskySymbolicParams {
            supernodal_flop_ratio_threshold:
                faer::sparse::linalg::SupernodalThreshold::FORCE_SUPERNODAL,
            ..Default::default()
        };
        let symbolic = ch::factorize_symbolic_cholesky(
            m.symbolic(),
            Side::Lower,
            ch::SymmetricOrdering::Custom(faer::perm::PermRef::new_checked(&fwd, &inv, dim)),
            params,
        )
        .map_err(|e| format!("stiffness: symbolic Cholesky failed: {e:?}"))?;
        // faer's supernodes (columns c0..c0 + w, the rows below, the values' start); small
        // systems come simplicial: one column a supernode, its diagonal entry first
        let mut raw: Vec<(usize, usize, &[u32], usize)> = Vec::new();
        match symbolic.raw() {
            ch::SymbolicCholeskyRaw::Supernodal(sn) => {
                for s in 0..sn.n_supernodes() {
                    let c0 = sn.supernode_begin()[s] as usize;
                    let w = sn.supernode_end()[s] as usize - c0;
                    raw.push((
                        c0,
                        w,
                        sn.supernode(s).pattern(),
                        sn.col_ptr_for_val()[s] as usize,
                    ));
                }
            }
            ch::SymbolicCholeskyRaw::Simplicial(sp) => {
                let (cp, ri) = (sp.col_ptr(), sp.row_idx());
                for j in 0..dim {
                    let (a, b) = (cp[j] as usize, cp[j + 1] as usize);
                    raw.push((j, 1, &ri[a + 1..b], a));
                }
            }
        }
        // the numeric factorization in single precision (the solves read it so), unless a
        // pivot is lost to rounding (below 10⁻⁴ of its diagonal entry: a node held by
        // nearly nothing, a rigid motion kept only by the shift), then in double
        let single = if single {
            let m32 = SparseColMat::<u32, f32>::new(
                m.symbolic()
                    .to_owned()
                    .map_err(|e| format!("stiffness: {e:?}"))?,
                m.val().iter().map(|&v| v as f32).collect(),
            );
            factor_numeric(&symbolic, m32.as_ref())
                .ok()
                .filter(|v| pivots_kept(&raw, v, &m, &fwd))
        } else {
            None
        };
        let values = match single {
            Some(v) => Values::Single(v),
            None => Values::Double(
                factor_numeric(&symbolic, m.as_ref())
                    .map_err(|e| format!("stiffness: not positive definite: {e:?}"))?,
            ),
        };
        // the part's columns keep their supernodes (a supernode reaching into the
        // separator keeps its part's columns, the separator's diagonal rows joining the
        // rows below); the separator's columns go to C
        let global = |r: usize| -> u32 {
            if r < np {
                (base + r) as u32
            } else {
                (self.top_col + r - np) as u32
            }
        };
        let (mut nodes, mut pattern) = (Vec::new(), Vec::new());
        let mut c = faer::Mat::<f64>::zeros(ns, ns);
        for &(c0, w, rows, val) in &raw {
            let h = w + rows.len();
            let w1 = np.saturating_sub(c0).min(w);
            if w1 > 0 {
                let pat = pattern.len();
                pattern.extend((c0 + w1..c0 + w).map(global));
                pattern.extend(rows.iter().map(|&r| global(r as usize)));
                nodes.push(Supernode {
                    c0: base + c0,
                    w: w1,
                    pat,
                    m: h - w1,
                    m4: 0,
                    val,
                });
            }
            for j in w1..w {
                let at = val + j * h;
                let s = c0 + j - np;
                for i in j..w {
                    c[(c0 + i - np, s)] = values.get(at + i);
                }
                for (i, &r) in rows.iter().enumerate() {
                    c[(r as usize - np, s)] = values.get(at + w + i);
                }
            }
        }
        // L_SP L_SPᵀ = K_SS − C Cᵀ
        let mut update = faer::Mat::<f64>::zeros(ns, ns);
        faer::linalg::matmul::matmul(
            update.as_mut(),
            faer::Accum::Replace,
            c.as_ref(),
            c.transpose(),
            -1.0,
            faer::Par::Seq,
        );
        for j in 0..ns {
            for i in j..ns {
                update[(i, j)] += self.kss[(i, j)];
            }
        }
        Ok(Part {
            group: match &values {
                Values::Single(v) => Group::new(nodes, pattern, v),
                Values::Double(v) => Group::new(nodes, pattern, v),
            },
            fwd: fwd[..np].iter().map(|&f| own[f as usize]).collect(),
            update: Some(update),
            single: matches!(values, Values::Single(_)),
        })
    }
}

/// The least share of its diagonal entry a pivot squared keeps in a single-precision
/// factor; below it, rounding has eaten the pivot and the factor is redone in double.
const PIVOT_KEPT: f64 = 1e-4;

/// The separator's factor `chol(K_SS − L_SA L_SAᵀ − L_SB L_SBᵀ)`, dense, from its block
/// of `K` and the parts' updates; an error if not positive definite or, when a part was
/// factored in single precision, if a pivot keeps less than 10⁻⁴ of its diagonal entry.
fn separator(kss: &faer::Mat<f64>, parts: &[Part; 2]) -> Result<faer::Mat<f64>, String> {
    let ns = kss.nrows();
    let mut d = kss.clone();
    for p in parts {
        if let Some(w) = &p.update {
            for j in 0..ns {
                for i in j..ns {
                    d[(i, j)] -= w[(i, j)];
                }
            }
        }
    }
    if ns > 0 {
        let par = faer::Par::Seq;
        let mut buf = dyn_stack::MemBuffer::new(
            faer::linalg::cholesky::llt::factor::cholesky_in_place_scratch::<f64>(
                ns,
                par,
                Default::default(),
            ),
        );
        faer::linalg::cholesky::llt::factor::cholesky_in_place(
            d.as_mut(),
            Default::default(),
            par,
            dyn_stack::MemStack::new(&mut buf),
            Default::default(),
        )
        .map_err(|e| format!("stiffness: not positive definite (separator): {e:?}"))?;
        if parts.iter().any(|p| p.single)
            && (0..ns).any(|j| !(d[(j, j)] * d[(j, j)] >= PIVOT_KEPT * kss[(j, j)]))
        {
            return Err("stiffness: a separator pivot lost in single precision".into());
        }
    }
    Ok(d)
}

/// A part's factor values, in the precision it was factored in.
enum Values {
    Single(Vec<f32>),
    Double(Vec<f64>),
}

impl Values {
    fn get(&self, i: usize) -> f64 {
        match self {
            Values::Single(v) => v[i] as f64,
            Values::Double(v) => v[i],
        }
    }
}

/// faer's numeric supernodal (or simplicial) Cholesky factorization of `m` with
/// `symbolic`'s structure, on this thread.
fn factor_numeric<T: faer::traits::RealField>(
    symbolic: &faer::sparse::linalg::cholesky::SymbolicCholesky<u32>,
    m: faer::sparse::SparseColMatRef<u32, T>,
) -> Result<Vec<T>, faer::linalg::cholesky::llt::factor::LltError> {
    let mut values = vec![T::zero_impl(); symbolic.len_val()];
    let mut buf = dyn_stack::MemBuffer::new(
        symbolic.factorize_numeric_llt_scratch::<T>(faer::Par::Seq, Default::default()),
    );
    symbolic.factorize_numeric_llt(
        &mut values,
        m,
        Side::Lower,
        Default::default(),
        faer::Par::Seq,
        dyn_stack::MemStack::new(&mut buf),
        Default::default(),
    )?;
    Ok(values)
}

/// Whether every pivot of a factor (`raw`'s supernodes over `values`) keeps at least
/// 10⁻⁴ of its column's diagonal entry in `m` (columns in `fwd`'s order): a smaller one
/// is mostly rounding in single precision.
fn pivots_kept(
    raw: &[(usize, usize, &[u32], usize)],
    values: &[f32],
    m: &SparseColMat<u32, f64>,
    fwd: &[u32],
) -> bool {
    raw.iter().all(|&(c0, w, rows, val)| {
        let h = w + rows.len();
        (0..w).all(|j| {
            let col = fwd[c0 + j] as usize;
            let d = m
                .row_idx_of_col_raw(col)
                .iter()
                .zip(m.val_of_col(col))
                .filter(|(&i, _)| i as usize == col)
                .map(|(_, &v)| v)
                .sum::<f64>();
            let l = values[val + j * h + j] as f64;
            l.is_finite() && l * l >= PIVOT_KEPT * d
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grid Laplacian with uneven weights plus a small diagonal (lower triangle),
    /// `side²` unknowns.
    fn grid(side: usize) -> SparseColMat<u32, f64> {
        grid_shifted(side, |a| 0.01 + (a % 7) as f64 * 0.01)
    }

    /// The grid Laplacian plus `shift` of each unknown on the diagonal.
    fn grid_shifted(side: usize, shift: impl Fn(usize) -> f64) -> SparseColMat<u32, f64> {
        let n = side * side;
        let mut trip = Vec::new();
        let mut diag: Vec<f64> = (0..n).map(shift).collect();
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

    /// The residual `max |K x − b|` over `‖K‖∞ max |x|`: the solves read the factor in
    /// single precision, so this is of the order of f32's epsilon (6e-8), not f64's.
    fn relative_residual(k: &SparseColMat<u32, f64>, x: &[f64], b: &[f64]) -> f64 {
        let n = k.nrows();
        let mut row = vec![0.0; n];
        for c in 0..n {
            for (r, v) in k.row_idx_of_col(c).zip(k.val_of_col(c)) {
                row[r] += v.abs();
                if r != c {
                    row[c] += v.abs();
                }
            }
        }
        let norm = row.iter().fold(0.0, |a: f64, &b| a.max(b));
        let err = apply(k, x)
            .iter()
            .zip(b)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f64::max);
        err / (norm * x.iter().fold(0.0, |a: f64, &b| a.max(b.abs())))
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
        let err = relative_residual(&k, &x, &b);
        assert!(err < 1e-7, "residual {err}");
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mut y = b.clone();
            pool.install(|| f.solve(&mut y));
            assert!(y == x, "{threads} threads");
        }
        // the portable build gives the same bits as the AVX2 one
        if f.avx2 {
            f.avx2 = false;
            let mut y = b.clone();
            f.solve(&mut y);
            assert!(y == x, "portable build");
        }
    }

    #[test]
    fn separate_pieces_solve_too() {
        // two grids that share no stiffness, and one unknown held by none: the larger grid
        // is cut, the others join the lighter side
        let (g1, g2) = (grid(45), grid(30));
        let (n1, n2) = (g1.nrows(), g2.nrows());
        let n = n1 + n2 + 1;
        let mut trip = Vec::new();
        for (g, off) in [(&g1, 0), (&g2, n1)] {
            for c in 0..g.nrows() {
                for (r, &v) in g.row_idx_of_col(c).zip(g.val_of_col(c)) {
                    trip.push(faer::sparse::Triplet::new(
                        (r + off) as u32,
                        (c + off) as u32,
                        v,
                    ));
                }
            }
        }
        trip.push(faer::sparse::Triplet::new(
            (n - 1) as u32,
            (n - 1) as u32,
            2.0,
        ));
        let k = SparseColMat::try_new_from_triplets(n, n, &trip).unwrap();
        let label = bisect(&k);
        let count = |l: u8| label.iter().filter(|&&x| x == l).count();
        assert!(
            count(2) > 0 && count(2) < 100,
            "a small separator: {}",
            count(2)
        );
        assert!(
            count(0).abs_diff(count(1)) < n / 4,
            "balanced: {} {}",
            count(0),
            count(1)
        );
        assert!(
            label[n1..n1 + n2].iter().all(|&l| l == label[n1]),
            "the smaller grid kept whole"
        );
        let b: Vec<f64> = (0..3 * n).map(|i| ((i * 31) % 17) as f64 - 8.0).collect();
        let mut f = Factor::new(&k).unwrap();
        let mut x = b.clone();
        f.solve(&mut x);
        let err = relative_residual(&k, &x, &b);
        assert!(err < 1e-7, "residual {err}");
    }

    #[test]
    fn a_nearly_singular_system_is_factored_in_double() {
        // the grid's Laplacian alone is singular (its rigid motion); kept definite by a
        // shift of 10⁻⁹, as the solver's, it loses its last pivots in single precision
        let k = grid_shifted(45, |_| 1e-9);
        let n = k.nrows();
        let b: Vec<f64> = (0..3 * n)
            .map(|i| ((i * 7919) % 1000) as f64 - 500.0)
            .collect();
        let mut f = Factor::new(&k).unwrap();
        assert!(!f.single, "factored in double");
        let mut x = b.clone();
        f.solve(&mut x);
        let err = relative_residual(&k, &x, &b);
        assert!(err < 1e-6, "residual {err}");
        // a definite one is factored in single precision
        assert!(Factor::new(&grid(45)).unwrap().single);
    }

    #[test]
    fn a_tiny_system_solves_too() {
        let k = grid(2);
        let n = k.nrows();
        let b: Vec<f64> = (0..3 * n).map(|i| i as f64).collect();
        let mut f = Factor::new(&k).unwrap();
        let mut x = b.clone();
        f.solve(&mut x);
        let err = relative_residual(&k, &x, &b);
        assert!(err < 1e-7, "residual {err}");
    }
}
