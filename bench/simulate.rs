//! Simulator benchmark (run by bench/run): the VHF phantom's skin, then 8 stacks at
//! 1280×1024 (4 stations × 2 stage positions; 10 column bits + inverses + white + black =
//! 22 frames each), 2 threads. Prints one JSON object per line.

mod common;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use rangebody::capture::simulate::{render, Scene, SimParams};
use rangebody::capture::FrameLayout;
use rangebody::phantom::{vhf, PhantomParams};
use rangebody::rig::{ring, RigDesign};
use std::time::Instant;

fn main() {
    let data = rangebody::phantom::find_data_dir().expect("shared data");
    let pool = common::two_threads();
    pool.install(|| {
        let t = Instant::now();
        let ph = vhf(&data.join("vhf-lower-limb"), &PhantomParams::default()).unwrap();
        let phantom_s = t.elapsed().as_secs_f64();
        let s = &ph.skin;
        let scene = Scene::from_mesh(&s.points.positions, &s.triangles, Some(-1e-3)).unwrap();
        let zmax = s.points.positions.iter().map(|p| p[2]).fold(f32::MIN, f32::max) as f64;
        let stations = ring(&RigDesign::default(), nalgebra::Vector3::new(0.0, 0.0, zmax / 2.0));
        let layout = FrameLayout::gray_columns(1024);
        let t = Instant::now();
        let mut n = 0;
        for (i, st) in stations.iter().enumerate() {
            for p in ["pos0", "pos1"] {
                let cap = render(&scene, &st.at_position(p), &layout, &SimParams::default(), i as u64).unwrap();
                std::hint::black_box(&cap);
                n += 1;
            }
        }
        let render_s = t.elapsed().as_secs_f64();
        println!(
            "{{\"bench\":\"simulate\",\"impl\":\"rangebody\",\"threads\":2,\"stacks\":{n},\"frames_per_stack\":{},\"skin_triangles\":{},\"phantom_seconds\":{phantom_s:.2},\"render_seconds\":{render_s:.2}}}",
            layout.frames,
            s.triangles.len()
        );
    });
}
