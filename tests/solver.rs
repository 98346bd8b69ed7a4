//! The shared spring solver: the paper's relaxation and the fast method reach the same
//! equilibrium.

use rangebody::solver::{Method, SolveParams, SpringSystem};

/// A curved sheet of `n × n` nodes 2 mm apart (a cylinder of radius 80 mm), each linked
/// to its 8 grid neighbours, the border fixed and the 3 × 3 centre pushed 3 mm inwards.
fn sheet(n: usize, bending: f64) -> SpringSystem {
    let h = 2.0;
    let r = 80.0;
    let mut s = SpringSystem::default();
    for j in 0..n {
        for i in 0..n {
            let a = (i as f64 - n as f64 / 2.0) * h / r;
            s.positions.push([r * a.sin(), j as f64 * h, r * a.cos()]);
            s.fixed.push(i == 0 || j == 0 || i == n - 1 || j == n - 1);
        }
    }
    let id = |i: usize, j: usize| (j * n + i) as u32;
    for j in 0..n {
        for i in 0..n {
            for (di, dj) in [(1i64, 0i64), (0, 1), (1, 1), (1, -1)] {
                let (ii, jj) = (i as i64 + di, j as i64 + dj);
                if ii >= 0 && jj >= 0 && (ii as usize) < n && (jj as usize) < n {
                    s.link(id(i, j), id(ii as usize, jj as usize), 1.0);
                }
            }
        }
    }
    if bending > 0.0 {
        let (mut off, mut nb) = (vec![0u32], Vec::new());
        for j in 0..n {
            for i in 0..n {
                for (di, dj) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                    let (ii, jj) = (i as i64 + di, j as i64 + dj);
                    if ii >= 0 && jj >= 0 && (ii as usize) < n && (jj as usize) < n {
                        nb.push(id(ii as usize, jj as usize));
                    }
                }
                off.push(nb.len() as u32);
            }
        }
        s.set_bending(bending, off, nb);
    }
    let c = n / 2;
    for j in c - 1..=c + 1 {
        for i in c - 1..=c + 1 {
            let k = id(i, j) as usize;
            s.fixed[k] = true;
            let p = s.positions[k];
            let l = (p[0] * p[0] + p[2] * p[2]).sqrt();
            s.positions[k] = [p[0] * (1.0 - 3.0 / l), p[1], p[2] * (1.0 - 3.0 / l)];
        }
    }
    s
}

fn max_diff(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| {
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
        })
        .fold(0.0, f64::max)
}

/// A block of `n³` nodes 2 mm apart linked to their 26 neighbours (springs of k = 1),
/// with the Laplacian regularisation over the 6 face neighbours; the bottom face fixed
/// and a 5 × 5 patch of the top face moved 2 mm sideways and 1 mm down.
fn block(n: usize, bending: f64) -> SpringSystem {
    let h = 2.0;
    let mut s = SpringSystem::default();
    let id = |i: usize, j: usize, k: usize| ((k * n + j) * n + i) as u32;
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                s.positions.push([i as f64 * h, j as f64 * h, k as f64 * h]);
                s.fixed.push(k == 0);
            }
        }
    }
    let (mut off, mut nb) = (vec![0u32], Vec::new());
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                for t in 0..27 {
                    let d = [t % 3, (t / 3) % 3, t / 9].map(|c| c as i64 - 1);
                    let q = [i as i64 + d[0], j as i64 + d[1], k as i64 + d[2]];
                    if q.iter().any(|&c| c < 0 || c >= n as i64) || t == 13 {
                        continue;
                    }
                    let o = id(q[0] as usize, q[1] as usize, q[2] as usize);
                    if o > id(i, j, k) {
                        s.link(id(i, j, k), o, 1.0);
                    }
                    if d.iter().map(|c| c.abs()).sum::<i64>() == 1 {
                        nb.push(o);
                    }
                }
                off.push(nb.len() as u32);
            }
        }
    }
    s.set_bending(bending, off, nb);
    let c = n / 2;
    for j in c - 2..=c + 2 {
        for i in c - 2..=c + 2 {
            let v = id(i, j, n - 1) as usize;
            s.fixed[v] = true;
            s.positions[v][0] += 2.0;
            s.positions[v][2] -= 1.0;
        }
    }
    s
}

#[test]
fn relax_and_lbfgs_reach_the_same_equilibrium_on_5k_nodes() {
    let s = block(17, 0.1);
    assert_eq!(s.positions.len(), 4913);
    let p = SolveParams {
        tol: 1e-6,
        ..Default::default()
    };
    let t = std::time::Instant::now();
    let (fast, rf) = s.solve(&p).unwrap();
    let tf = t.elapsed().as_secs_f64();
    let t = std::time::Instant::now();
    let (slow, rr) = s
        .solve(&SolveParams {
            method: Method::Relax,
            ..p
        })
        .unwrap();
    let tr = t.elapsed().as_secs_f64();
    let d = max_diff(&fast, &slow);
    let moved = max_diff(&fast, &s.positions);
    eprintln!(
        "lbfgs: {} iterations, residual {:.1e}, energy {:.6}, {tf:.2} s; relax: {} iterations, residual {:.1e}, energy {:.6}, {tr:.2} s; apart by {d:.4} mm (nodes moved up to {moved:.2} mm)",
        rf.iterations, rf.residual, rf.energy, rr.iterations, rr.residual, rr.energy
    );
    assert!(rf.converged && rr.converged);
    assert!(moved > 1.0, "the push moved the sheet");
    assert!(d <= 0.01, "solvers {d} mm apart");
}

/// The membrane case, where the relaxation crawls: a 31 × 31 curved sheet.
#[test]
fn relax_and_lbfgs_agree_on_a_pushed_sheet() {
    let s = sheet(31, 1.0);
    let p = SolveParams {
        tol: 1e-6,
        ..Default::default()
    };
    let (fast, rf) = s.solve(&p).unwrap();
    let (slow, rr) = s
        .solve(&SolveParams {
            method: Method::Relax,
            ..p
        })
        .unwrap();
    let d = max_diff(&fast, &slow);
    eprintln!(
        "sheet 31²: lbfgs {} iterations energy {:.6}, relax {} iterations energy {:.6}, apart by {d:.4} mm",
        rf.iterations, rf.energy, rr.iterations, rr.energy
    );
    assert!(rf.converged && rr.converged);
    assert!(d <= 0.01, "solvers {d} mm apart");
}

#[test]
fn a_stretched_spring_pulls_and_fixed_nodes_stay() {
    // two nodes, one fixed: the free one ends at rest length from it, along the line
    let mut s = SpringSystem {
        positions: vec![[0.0; 3], [3.0, 4.0, 0.0]],
        fixed: vec![true, false],
        ..Default::default()
    };
    s.add_spring(0, &[(1, 1.0)], 2.0, 10.0);
    for method in [Method::Relax, Method::Lbfgs] {
        let (x, r) = s
            .solve(&SolveParams {
                method,
                tol: 1e-10,
                ..Default::default()
            })
            .unwrap();
        assert!(r.converged);
        assert_eq!(x[0], [0.0; 3]);
        assert!(
            (x[1][0] - 6.0).abs() < 1e-6 && (x[1][1] - 8.0).abs() < 1e-6,
            "{:?}",
            x[1]
        );
    }
}

#[test]
fn the_same_equilibrium_bit_for_bit_with_one_or_two_threads() {
    let s = sheet(31, 1.0);
    let solve = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| s.solve(&SolveParams::default()).unwrap())
    };
    let (a, ra) = solve(1);
    let (b, rb) = solve(2);
    assert_eq!(ra, rb);
    assert_eq!(a, b);
}

/// `reference`: the free nodes start carried along by the fixed nodes' move. A rigid
/// translation of every fixed node carries the whole block rigidly, which is already the
/// equilibrium (no iteration); the pushed patch reaches the equilibrium of the uncarried
/// solve.
#[test]
fn a_reference_carries_the_free_nodes_along_with_the_fixed_ones() {
    let rest = block(9, 0.1);
    let mut s = rest.clone();
    let reference: Vec<[f64; 3]> = (0..s.positions.len())
        .map(|i| {
            let p = s.positions[i];
            if s.fixed[i] && p[2] > 0.0 {
                [p[0] - 2.0, p[1], p[2] + 1.0] // the patch before its push
            } else {
                p
            }
        })
        .collect();
    // every fixed node moved 5 mm along x (the patch from where it was before its push)
    for i in 0..s.positions.len() {
        if s.fixed[i] {
            s.positions[i] = reference[i];
            s.positions[i][0] += 5.0;
        }
    }
    s.reference = Some(reference.clone());
    let p = SolveParams {
        tol: 1e-6,
        ..Default::default()
    };
    let (x, r) = s.solve(&p).unwrap();
    assert_eq!(r.iterations, 0, "{r:?}");
    for (q, o) in x.iter().zip(&reference) {
        let d = [q[0] - o[0] - 5.0, q[1] - o[1], q[2] - o[2]];
        assert!(d.iter().all(|v| v.abs() < 1e-6), "{q:?} from {o:?}");
    }
    // the pushed patch, carried or not: one equilibrium
    let mut carried = rest.clone();
    carried.reference = Some(reference);
    let (a, ra) = carried.solve(&p).unwrap();
    let (b, rb) = rest.solve(&p).unwrap();
    let d = max_diff(&a, &b);
    eprintln!(
        "carried: {} iterations, pushed: {} iterations, apart by {d:.5} mm",
        ra.iterations, rb.iterations
    );
    assert!(ra.converged && rb.converged);
    assert!(d <= 0.01, "carried and pushed starts {d} mm apart");
    assert!(
        max_diff(&a, &rest.positions) > 0.5,
        "the push moved the block"
    );
    // a reference of the wrong length is an error, not a panic
    let mut bad = rest.clone();
    bad.reference = Some(vec![[0.0; 3]; 3]);
    assert!(bad.solve(&p).unwrap_err().contains("reference"));
}
