//! Solver benchmark (run by bench/run): the skin net of an archive (bench/run makes one:
//! the VHF phantom fused at 1 mm, sampled at 3.5 mm, about 20k nodes) with a 20 mm
//! prescribed push of a calf patch, solved to equilibrium by our fast solver (net and
//! cloth) and by the paper's `relax` (net), 2 threads. Writes, for the peer script
//! (bench/peers_solver.py, scipy), the case (fixed nodes, prescribed positions, weight,
//! tolerance) as JSON and our equilibria as raw f64, so both are solved and compared on
//! the same net read from the archive. Prints one JSON object per line.
//!
//! The case: the knee rows (top 4 mm) and the sole (bottom 2 mm) fixed; the nodes within
//! 10 mm of the back of the calf (60 % of the way from the ankle to the knee, the node
//! farthest from the toes) moved 20 mm towards the toes; Laplacian regularisation
//! weight `solver::DEFAULT_REGULARISATION` k; stop when the largest force ≤ 10⁻³ k̄ h̄.
//! Then the choice of that weight: for each of 0.1, 0.3, 1 and 3, the net solved from
//! that start and from a start jittered by up to 0.5 mm (tolerance 10⁻⁶), and how far
//! apart the two equilibria are (a unique equilibrium gives the same answer from both).
//!
//! Usage: cargo bench --bench solver -- ARCHIVE OUT_DIR

mod common;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use rangebody::archive::Archive;
use rangebody::skin::{adjacency, spring_system, Model};
use rangebody::solver::{Method, SolveParams, SpringSystem, DEFAULT_REGULARISATION};
use std::io::Write;
use std::time::Instant;

const TOL: f64 = 1e-3;
const PUSH: f64 = 20.0;

fn main() {
    let args = common::positional(2, "cargo bench --bench solver -- ARCHIVE OUT_DIR");
    let (archive, out) = (args[0].clone(), args[1].clone());
    let reps = common::reps(3);
    let relax_too = std::env::var("BENCH_RELAX")
        .map(|v| v != "0")
        .unwrap_or(true);
    std::fs::create_dir_all(&out).unwrap();
    let a = Archive::open(&archive).unwrap();
    let (net, skin_params) = a.read_skin().unwrap();
    let joints = a.read_truth_joints().unwrap();
    let toes = a.read_truth_landmarks().unwrap();
    drop(a);
    let joint = |n: &str| joints.iter().find(|j| j.name == n).expect(n).centre;
    let (ankle, knee) = (joint("ankle"), joint("knee"));
    let mut toe = [0.0; 3];
    for (_, p) in &toes {
        for k in 0..3 {
            toe[k] += p[k] / toes.len() as f64;
        }
    }
    let mut fwd = [toe[0] - ankle[0], toe[1] - ankle[1], 0.0];
    let l = (fwd[0] * fwd[0] + fwd[1] * fwd[1]).sqrt();
    fwd = fwd.map(|v| v / l);

    // the case
    let n = net.nodes.len();
    let zs: Vec<f64> = net.nodes.iter().map(|p| p[2]).collect();
    let (zmin, zmax) = zs
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &z| (a.min(z), b.max(z)));
    let hz = ankle[2] + 0.6 * (knee[2].min(zmax) - ankle[2]);
    let calf = net
        .nodes
        .iter()
        .filter(|p| (p[2] - hz).abs() < 3.0)
        .min_by(|p, q| {
            let d = |v: &&[f64; 3]| v[0] * fwd[0] + v[1] * fwd[1];
            d(p).total_cmp(&d(q))
        })
        .copied()
        .expect("a node at calf height");
    let mut fixed = vec![false; n];
    let mut start = net.nodes.clone();
    let mut pushed = 0;
    for i in 0..n {
        let p = net.nodes[i];
        let d =
            ((p[0] - calf[0]).powi(2) + (p[1] - calf[1]).powi(2) + (p[2] - calf[2]).powi(2)).sqrt();
        if d <= 10.0 {
            fixed[i] = true;
            for k in 0..3 {
                start[i][k] += PUSH * fwd[k];
            }
            pushed += 1;
        } else if p[2] > zmax - 4.0 || p[2] < zmin + 2.0 {
            fixed[i] = true;
        }
    }
    let (off, nb) = adjacency(n, &net.springs);
    let system = |model: Model, weight: f64| -> (SpringSystem, f64) {
        let t = Instant::now();
        let mut s = spring_system(
            &net.nodes,
            &net.springs,
            &net.faces,
            model,
            skin_params.k,
            skin_params.cloth_step,
        );
        s.set_bending(weight * skin_params.k, off.clone(), nb.clone());
        s.positions = start.clone();
        s.fixed = fixed.clone();
        (s, t.elapsed().as_secs_f64())
    };
    let fixed_idx: Vec<usize> = (0..n).filter(|&i| fixed[i]).collect();
    std::fs::write(
        out.join("case.json"),
        serde_json::to_string(&serde_json::json!({
            "archive": archive.canonicalize().unwrap_or(archive.clone()),
            "weight": DEFAULT_REGULARISATION * skin_params.k,
            "tol": TOL,
            "push_mm": PUSH,
            "pushed": pushed,
            "fixed": fixed_idx,
            "fixed_positions": fixed_idx.iter().map(|&i| start[i]).collect::<Vec<_>>(),
        }))
        .unwrap(),
    )
    .unwrap();

    let pool = common::two_threads();
    // the reference: each model's equilibrium at a tolerance of 10⁻⁶, for the peers too
    let apart = |x: &[[f64; 3]], r: &[[f64; 3]]| -> (f64, f64) {
        let mut d: Vec<f64> = x
            .iter()
            .zip(r)
            .map(|(a, b)| {
                ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
            })
            .collect();
        d.sort_by(f64::total_cmp);
        (d[d.len() - 1], d[d.len() / 2])
    };
    let mut reference = std::collections::HashMap::new();
    for model in [Model::Net, Model::Cloth] {
        let (s, _) = system(model, DEFAULT_REGULARISATION);
        let tight = SolveParams {
            tol: 1e-6,
            ..Default::default()
        };
        let (x, _) = pool.install(|| s.solve(&tight)).unwrap();
        let name = format!("reference_{model:?}.f64").to_lowercase();
        write_positions(&out.join(&name), &x);
        reference.insert(model, x);
    }
    // (model, method, repetitions, the free nodes carried along by the push before the
    // solve: `SpringSystem::reference`, L-BFGS only)
    let mut runs: Vec<(Model, Method, usize, bool)> = vec![
        (Model::Net, Method::Lbfgs, reps, true),
        (Model::Net, Method::Lbfgs, reps, false),
        (Model::Cloth, Method::Lbfgs, reps, true),
    ];
    if relax_too {
        runs.push((Model::Net, Method::Relax, 1, false));
    }
    for (model, method, reps, carried) in runs {
        let mut times = Vec::new();
        let mut result = None;
        for _ in 0..reps {
            let t = Instant::now();
            let (mut s, setup) = pool.install(|| system(model, DEFAULT_REGULARISATION));
            if carried {
                s.reference = Some(net.nodes.clone());
            }
            let params = SolveParams {
                method,
                tol: TOL,
                max_iterations: 2_000_000,
                ..Default::default()
            };
            let (x, report) = pool.install(|| s.solve(&params)).unwrap();
            times.push((t.elapsed().as_secs_f64(), setup));
            result = Some((x, report, s.springs.len()));
        }
        times.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (secs, setup) = times[times.len() / 2];
        let (x, report, springs) = result.unwrap();
        let model_name = format!("{model:?}").to_lowercase();
        let method_name = format!("{method:?}").to_lowercase();
        let start = if carried { "carried" } else { "pushed" };
        let file = format!("rangebody_{model_name}_{method_name}_{start}.f64");
        write_positions(&out.join(&file), &x);
        let (amax, amed) = apart(&x, &reference[&model]);
        println!(
            "{{\"bench\":\"solver\",\"impl\":\"rangebody\",\"method\":\"{method_name}\",\"model\":\"{model_name}\",\"start\":\"{start}\",\"threads\":2,\"nodes\":{n},\"springs\":{springs},\"pushed\":{pushed},\"seconds\":{secs:.4},\"setup_seconds\":{setup:.4},\"iterations\":{},\"residual\":{:.3e},\"energy\":{:.6e},\"converged\":{},\"apart_from_reference_max_mm\":{amax:.4},\"apart_from_reference_median_mm\":{amed:.5},\"positions_file\":\"{file}\",\"reference_file\":\"reference_{model_name}.f64\"}}",
            report.iterations, report.residual, report.energy, report.converged
        );
    }

    // the regularisation weight: uniqueness from two starts, and the iterations
    let mut first: Option<Vec<[f64; 3]>> = None;
    for weight in [0.1, 0.3, 1.0, 3.0] {
        // a tight tolerance, so what differs is the equilibrium, not the stopping point
        let params = SolveParams {
            tol: 1e-6,
            max_iterations: 100_000,
            ..Default::default()
        };
        let (s, _) = system(Model::Net, weight);
        let (xa, ra) = pool.install(|| s.solve(&params)).unwrap();
        let at_tol = SolveParams { tol: TOL, ..params };
        let (_, rt) = pool.install(|| s.solve(&at_tol)).unwrap();
        let mut s2 = s.clone();
        // a deterministic jitter of the free nodes, up to 0.5 mm per coordinate
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        for (p, &f) in s2.positions.iter_mut().zip(&s2.fixed) {
            for v in p.iter_mut() {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                if !f {
                    *v += ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 1.0;
                }
            }
        }
        let (xb, rb) = pool.install(|| s2.solve(&params)).unwrap();
        let mut d: Vec<f64> = xa
            .iter()
            .zip(&xb)
            .map(|(a, b)| {
                ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
            })
            .collect();
        d.sort_by(f64::total_cmp);
        // how much the weight changes the answer, against the weakest weight's
        let reference = first.get_or_insert_with(|| xa.clone());
        let mut c: Vec<f64> = xa
            .iter()
            .zip(reference.iter())
            .map(|(a, b)| {
                ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
            })
            .collect();
        c.sort_by(f64::total_cmp);
        println!(
            "{{\"bench\":\"solver_weight\",\"weight\":{weight},\"iterations_at_tol\":{},\"iterations\":[{},{}],\"energy\":[{:.6e},{:.6e}],\"apart_max_mm\":{:.4},\"apart_median_mm\":{:.5},\"from_weakest_max_mm\":{:.3},\"from_weakest_p95_mm\":{:.3}}}",
            rt.iterations,
            ra.iterations, rb.iterations, ra.energy, rb.energy, d[d.len() - 1], d[d.len() / 2], c[c.len() - 1], c[c.len() * 95 / 100]
        );
    }
}

fn write_positions(path: &std::path::Path, x: &[[f64; 3]]) {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    for p in x {
        for v in p {
            f.write_all(&v.to_le_bytes()).unwrap();
        }
    }
}
