//! Deformation benchmark (run by bench/run): the paper's loop on an archive's skin and
//! anatomy (bench/run makes one: the VHF phantom fused at 1 mm, the net at 3.5 mm, about
//! 20k nodes, the template fitted): the ankle bent 20° in 20 steps, by our solver
//! (L-BFGS, the factor shared by the steps) and by the paper's `relax`, 2 threads, same
//! parameters otherwise. Prints one JSON object per line: seconds (median of BENCH_REPS
//! for ours, one run of relax), solver iterations, and how far relax's last step ends
//! from ours.
//!
//! Usage: cargo bench --bench deform -- ARCHIVE

mod common;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use rangebody::archive::Archive;
use rangebody::deform::{Body, DeformParams};
use rangebody::solver::Method;
use std::time::Instant;

fn main() {
    let args = common::positional(1, "cargo bench --bench deform -- ARCHIVE");
    let archive = &args[0];
    let reps = common::reps(3);
    let a = Archive::open(std::path::Path::new(archive)).unwrap();
    let (net, skin) = a.read_skin().unwrap();
    let an = a.read_anatomy().unwrap();
    drop(a);
    let ankle = an.joints.iter().position(|j| j.name == "ankle").unwrap();
    let pool = common::two_threads();
    let run = |method: Method| {
        pool.install(|| {
            let params = DeformParams {
                method,
                ..DeformParams::default()
            };
            let t = Instant::now();
            let mut body = Body::new(&net, &skin, &an, &params).unwrap();
            let start = body.rest_step();
            let mut target = start.angles.clone();
            target[ankle] = 20f64.to_radians();
            let pose = body.pose("bench", "", &start, &target, |_| {}).unwrap();
            let secs = t.elapsed().as_secs_f64();
            let its: usize = pose
                .steps
                .iter()
                .filter_map(|s| s.report.map(|r| r.iterations))
                .sum();
            (secs, its, pose)
        })
    };
    let mut times = Vec::new();
    let mut ours = None;
    for _ in 0..reps {
        let (s, its, pose) = run(Method::Lbfgs);
        times.push(s);
        ours = Some((its, pose));
    }
    times.sort_by(f64::total_cmp);
    let (its, pose) = ours.unwrap();
    let median = times[times.len() / 2];
    println!(
        "{}",
        serde_json::json!({"bench": "deform", "impl": "rangebody L-BFGS", "nodes": net.nodes.len(),
            "steps": pose.params.steps, "seconds": (median * 1000.0).round() / 1000.0, "iterations": its})
    );
    let (rs, rits, rpose) = run(Method::Relax);
    let gap = rpose
        .last()
        .nodes
        .iter()
        .zip(&pose.last().nodes)
        .map(|(a, b)| {
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
        })
        .fold(0.0, f64::max);
    let converged = rpose
        .steps
        .iter()
        .all(|s| s.report.map(|r| r.converged).unwrap_or(true));
    println!(
        "{}",
        serde_json::json!({"bench": "deform", "impl": "rangebody relax (the paper's)", "nodes": net.nodes.len(),
            "steps": rpose.params.steps, "seconds": (rs * 1000.0).round() / 1000.0, "iterations": rits,
            "max_mm_from_lbfgs": (gap * 1e4).round() / 1e4, "converged": converged})
    );
}
