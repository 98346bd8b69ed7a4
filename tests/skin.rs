//! The skin models: the paper's figure 7 effect (a net's response depends on how its
//! springs are laid) and its cure by the elastic cloth.

use rangebody::skin::{spring_system, Model};
use rangebody::solver::SolveParams;

/// A 40 × 40 mm sheet of 21 × 21 nodes: `irregular` jitters the interior nodes (±0.7 mm)
/// and lays every diagonal the same way; the regular sheet alternates its diagonals.
fn sheet(irregular: bool) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let n = 21;
    let h = 2.0;
    let mut seed = 12345u64;
    let mut rnd = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((seed >> 33) as f64 / (1u64 << 31) as f64) - 0.5
    };
    let mut pts = Vec::new();
    for j in 0..n {
        for i in 0..n {
            let mut p = [i as f64 * h, j as f64 * h, 0.0];
            let border = i == 0 || j == 0 || i == n - 1 || j == n - 1;
            if irregular && !border && !(i == n / 2 && j == n / 2) {
                p[0] += 1.4 * rnd();
                p[1] += 1.4 * rnd();
            }
            pts.push(p);
        }
    }
    let id = |i: usize, j: usize| (j * n + i) as u32;
    let mut faces = Vec::new();
    for j in 0..n - 1 {
        for i in 0..n - 1 {
            let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            if irregular || (i + j) % 2 == 0 {
                faces.push([a, b, c]);
                faces.push([a, c, d]);
            } else {
                faces.push([a, b, d]);
                faces.push([b, c, d]);
            }
        }
    }
    (pts, faces)
}

fn edges(faces: &[[u32; 3]]) -> Vec<[u32; 2]> {
    rangebody::skin::face_edges(faces)
}

/// Displacement of the sheet when its centre node is pulled 2 mm along (1, 1)/√2, the
/// border fixed, sampled at the regular grid's points (barycentric interpolation in the
/// rest triangles).
fn response(irregular: bool, model: Model) -> Vec<[f64; 2]> {
    let (pts, faces) = sheet(irregular);
    let mut s = spring_system(&pts, &edges(&faces), &faces, model, 1.0, 0.25);
    let n = 21;
    for j in 0..n {
        for i in 0..n {
            if i == 0 || j == 0 || i == n - 1 || j == n - 1 {
                s.fixed[j * n + i] = true;
            }
        }
    }
    let c = (n / 2) * n + n / 2;
    s.fixed[c] = true;
    let d = 2.0 / 2f64.sqrt();
    s.positions[c][0] += d;
    s.positions[c][1] += d;
    let (x, r) = s
        .solve(&SolveParams {
            tol: 1e-6,
            ..Default::default()
        })
        .unwrap();
    assert!(r.converged, "{r:?}");
    let u: Vec<[f64; 2]> = x
        .iter()
        .zip(&pts)
        .map(|(a, b)| [a[0] - b[0], a[1] - b[1]])
        .collect();
    let (grid, _) = sheet(false);
    grid.iter()
        .map(|q| {
            for t in &faces {
                let [a, b, cc] = t.map(|v| pts[v as usize]);
                let det = (b[0] - a[0]) * (cc[1] - a[1]) - (cc[0] - a[0]) * (b[1] - a[1]);
                let l1 = ((q[0] - a[0]) * (cc[1] - a[1]) - (cc[0] - a[0]) * (q[1] - a[1])) / det;
                let l2 = ((b[0] - a[0]) * (q[1] - a[1]) - (q[0] - a[0]) * (b[1] - a[1])) / det;
                let l0 = 1.0 - l1 - l2;
                if l0 >= -1e-9 && l1 >= -1e-9 && l2 >= -1e-9 {
                    let [ua, ub, uc] = t.map(|v| u[v as usize]);
                    return [0, 1].map(|k| l0 * ua[k] + l1 * ub[k] + l2 * uc[k]);
                }
            }
            panic!("point outside the sheet")
        })
        .collect()
}

/// Relative L2 difference over the grid points farther than `r` mm from the pulled node
/// (nearer, the two meshes' own discretisation of the point load dominates).
fn relative_l2(a: &[[f64; 2]], b: &[[f64; 2]], r: f64) -> f64 {
    let (grid, _) = sheet(false);
    let far = |i: usize| {
        let q = grid[i];
        ((q[0] - 20.0).powi(2) + (q[1] - 20.0).powi(2)).sqrt() > r
    };
    let num: f64 = (0..a.len())
        .filter(|&i| far(i))
        .map(|i| (a[i][0] - b[i][0]).powi(2) + (a[i][1] - b[i][1]).powi(2))
        .sum();
    let den: f64 = (0..a.len())
        .filter(|&i| far(i))
        .map(|i| a[i][0] * a[i][0] + a[i][1] * a[i][1])
        .sum();
    (num / den).sqrt()
}

#[test]
fn the_cloth_does_not_depend_on_how_the_net_is_laid() {
    let (nr, ni) = (response(false, Model::Net), response(true, Model::Net));
    let (cr, ci) = (response(false, Model::Cloth), response(true, Model::Cloth));
    eprintln!(
        "beyond 5 mm of the pulled node: net {:.4}, cloth {:.4}",
        relative_l2(&nr, &ni, 5.0),
        relative_l2(&cr, &ci, 5.0)
    );
    let net = relative_l2(&nr, &ni, 0.0);
    let cloth = relative_l2(&cr, &ci, 0.0);
    eprintln!(
        "regular vs irregular sheet, relative L2 of the displacement: net {net:.4}, cloth {cloth:.4} ({:.1}× smaller)",
        net / cloth
    );
    assert!(net > 0.02, "the net should depend on its layout ({net})");
    assert!(cloth * 3.0 <= net, "cloth {cloth} vs net {net}");
}
