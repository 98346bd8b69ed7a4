//! Ray-casting benchmark (run by bench/run): simulate's geometry kernel, `Scene::hits_from`
//! (a pencil of rays binned in its image plane, `geometry::pencil`), beside `Scene::hit` (one
//! ray at a time through parry3d's BVH, the kernel before), on the VHF phantom's skin and the
//! primary rays of the default rig's 8 stacks (4 stations × 2 stage positions, every other
//! pixel of 1280×1024 along both axes: 2.6 M rays), 2 threads, median of BENCH_REPS runs.
//! Writes the mesh, the rays and our hit distances for the peers (bench/peers_raycast.py:
//! Open3D's RaycastingScene, trimesh with Embree), which cast the same rays on the same
//! mesh. Prints one JSON object per line.
//!
//! Usage: cargo bench --bench raycast -- OUT_DIR

mod common;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use rangebody::capture::simulate::Scene;
use rangebody::phantom::{vhf, PhantomParams};
use rangebody::rig::{ring, RigDesign};
use rayon::prelude::*;
use std::io::Write;
use std::time::Instant;

fn write_f32(path: &std::path::Path, v: impl Iterator<Item = f32>) {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    for x in v {
        f.write_all(&x.to_le_bytes()).unwrap();
    }
}

fn main() {
    let args = common::positional(1, "cargo bench --bench raycast -- OUT_DIR");
    let out = args[0].clone();
    std::fs::create_dir_all(&out).unwrap();
    let reps = common::reps(3);
    let data = rangebody::phantom::find_data_dir().expect("shared data");
    let pool = common::two_threads();
    pool.install(|| {
        let ph = vhf(&data.join("vhf-lower-limb"), &PhantomParams::default()).unwrap();
        let s = &ph.skin;
        let t = Instant::now();
        let scene = Scene::from_mesh(&s.points.positions, &s.triangles, None).unwrap();
        // parry's BVH is built on first use: here, inside the build time
        scene.mesh();
        let build_s = t.elapsed().as_secs_f64();
        let zmax = s.points.positions.iter().map(|p| p[2]).fold(f32::MIN, f32::max) as f64;
        let stations = ring(&RigDesign::default(), nalgebra::Vector3::new(0.0, 0.0, zmax / 2.0));
        // the primary rays: each stack's camera centre through every other pixel centre
        // (world rays for the BVH and the peers; per stack, the pencil in the camera's frame)
        let mut rays: Vec<[f64; 6]> = Vec::new();
        let mut pencils = Vec::new();
        for st in &stations {
            for p in ["pos0", "pos1"] {
                let st = st.at_position(p);
                let (cam, w) = (&st.camera, st.station_to_world);
                let mut dirs = Vec::new();
                for y in (0..cam.height).step_by(2) {
                    for x in (0..cam.width).step_by(2) {
                        let q = cam.normalize(x as f64, y as f64);
                        let d = (w.r * nalgebra::Vector3::new(q.x, q.y, 1.0)).normalize();
                        rays.push([w.t.x, w.t.y, w.t.z, d.x, d.y, d.z]);
                        dirs.push([q.x, q.y, 1.0]);
                    }
                }
                pencils.push((w, dirs));
            }
        }
        let cast_pencils = || -> Vec<f32> {
            let mut out = Vec::new();
            for (w, dirs) in &pencils {
                let max = vec![1e6; dirs.len()];
                let h = scene.hits_from(&w.t, &w.r.transpose(), dirs, &max, false);
                out.extend(h.iter().map(|h| h.map_or(f32::INFINITY, |(t, _, _)| t as f32)));
            }
            out
        };
        let cast = || -> Vec<f32> {
            rays.par_iter()
                .map(|r| {
                    let o = nalgebra::Vector3::new(r[0], r[1], r[2]);
                    let d = nalgebra::Vector3::new(r[3], r[4], r[5]);
                    scene
                        .hit(&o, &d, 1e6)
                        .map_or(f32::INFINITY, |(t, _, _)| t as f32)
                })
                .collect()
        };
        let (cast_s, hits) = common::median_time(reps, cast);
        let (pencil_s, phits) = common::median_time(reps, cast_pencils);
        // the two kernels' agreement (hit or miss, and |Δt| of the rays both hit)
        let both = hits.iter().zip(&phits).filter(|(a, b)| a.is_finite() && b.is_finite());
        let mut dt: Vec<f64> = both.map(|(a, b)| (a - b).abs() as f64).collect();
        dt.sort_by(f64::total_cmp);
        let same = hits
            .iter()
            .zip(&phits)
            .filter(|(a, b)| a.is_finite() == b.is_finite())
            .count();
        write_f32(
            &out.join("vertices.f32"),
            s.points.positions.iter().flatten().copied(),
        );
        let mut f = std::io::BufWriter::new(std::fs::File::create(out.join("triangles.u32")).unwrap());
        for t in s.triangles.iter().flatten() {
            f.write_all(&t.to_le_bytes()).unwrap();
        }
        drop(f);
        write_f32(&out.join("rays.f32"), rays.iter().flatten().map(|&c| c as f32));
        write_f32(&out.join("hits.f32"), hits.iter().copied());
        let n_hit = hits.iter().filter(|t| t.is_finite()).count();
        println!(
            "{{\"bench\":\"raycast\",\"impl\":\"rangebody (parry3d BVH, Scene::hit)\",\"threads\":2,\"rays\":{},\"hits\":{n_hit},\"triangles\":{},\"build_seconds\":{build_s:.3},\"cast_seconds\":{cast_s:.3},\"rays_per_second\":{:.0}}}",
            rays.len(),
            s.triangles.len(),
            rays.len() as f64 / cast_s
        );
        println!(
            "{{\"bench\":\"raycast\",\"impl\":\"rangebody (pencil binning, Scene::hits_from)\",\"threads\":2,\"rays\":{},\"hits\":{},\"triangles\":{},\"build_seconds\":0,\"cast_seconds\":{pencil_s:.3},\"rays_per_second\":{:.0},\"agree\":{:.6},\"diff_p99_mm\":{:.6},\"diff_max_mm\":{:.6}}}",
            rays.len(),
            phits.iter().filter(|t| t.is_finite()).count(),
            s.triangles.len(),
            rays.len() as f64 / pencil_s,
            same as f64 / rays.len() as f64,
            dt.get(dt.len() * 99 / 100).copied().unwrap_or(0.0),
            dt.last().copied().unwrap_or(0.0),
        );
    });
}
