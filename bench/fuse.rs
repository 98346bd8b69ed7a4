//! Fusion benchmark (run by bench/run): the eight range images of an archive (bench/run
//! makes one: the VHF phantom simulated, decoded and triangulated with the true rig) fused
//! at 2 mm and 1 mm, 2 threads, median of BENCH_REPS runs. Writes, for the peer script
//! (bench/peers_fuse.py, Open3D's VoxelBlockGrid), each view as a pinhole depth map (f32,
//! mm; the points reprojected with K and no distortion) with its intrinsic and extrinsic
//! matrices, our fused surface points at each voxel size, and the true skin, so both are
//! scored against the truth by the same code. Prints one JSON object per line.
//!
//! Usage: cargo bench --bench fuse -- ARCHIVE OUT_DIR

mod common;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use rangebody::archive::Archive;
use rangebody::fuse::{fuse, FuseParams};
use std::io::Write;
use std::time::Instant;

fn main() {
    let args = common::positional(2, "cargo bench --bench fuse -- ARCHIVE OUT_DIR");
    let (archive, out) = (args[0].clone(), args[1].clone());
    let reps = common::reps(3);
    std::fs::create_dir_all(&out).unwrap();
    let a = Archive::open(&archive).unwrap();
    let pairs: Vec<(String, String)> = a
        .pairs("range")
        .into_iter()
        .filter(|(s, p)| !a.is_calibration_capture(s, p))
        .collect();
    let (views, names, mut zs) =
        rangebody::pipeline::fuse::views(&a, &pairs, 3.0, &indicatif::ProgressBar::hidden())
            .unwrap();
    let floor = rangebody::pipeline::fuse::detect_floor(&mut zs);
    drop(zs);

    // the views for the peer
    let mut meta = Vec::new();
    for (i, v) in views.iter().enumerate() {
        let (cam, pose) = v.camera.as_ref().expect("simulated views have cameras");
        let (w, h) = (cam.width as usize, cam.height as usize);
        let mut depth = vec![0f32; w * h];
        let k = cam.k;
        let pts = v.points.as_slice().expect("standard layout");
        for p in pts.chunks_exact(3) {
            if !p[0].is_finite() {
                continue;
            }
            let q = pose.r * nalgebra::Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) + pose.t;
            if q.z <= 0.0 {
                continue;
            }
            let u = (k[(0, 0)] * q.x / q.z + k[(0, 1)] * q.y / q.z + k[(0, 2)]).round();
            let vv = (k[(1, 1)] * q.y / q.z + k[(1, 2)]).round();
            if u < 0.0 || vv < 0.0 || u >= w as f64 || vv >= h as f64 {
                continue;
            }
            let d = &mut depth[vv as usize * w + u as usize];
            if *d == 0.0 || (q.z as f32) < *d {
                *d = q.z as f32;
            }
        }
        let file = format!("view{i}.f32");
        let mut f = std::fs::File::create(out.join(&file)).unwrap();
        for d in &depth {
            f.write_all(&d.to_le_bytes()).unwrap();
        }
        let e = nalgebra::Matrix4::from_fn(|r, c| match (r, c) {
            (3, 3) => 1.0,
            (3, _) => 0.0,
            (_, 3) => pose.t[r],
            _ => pose.r[(r, c)],
        });
        meta.push(serde_json::json!({
            "name": names[i],
            "depth": file,
            "width": w,
            "height": h,
            "intrinsic": (0..3).map(|r| (0..3).map(|c| k[(r, c)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
            "extrinsic": (0..4).map(|r| (0..4).map(|c| e[(r, c)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
        }));
    }
    std::fs::write(
        out.join("views.json"),
        serde_json::to_string_pretty(&serde_json::json!({ "views": meta, "floor": floor }))
            .unwrap(),
    )
    .unwrap();
    let skin = a.read_truth_mesh("skin").unwrap();
    converters::ply::write_mesh(
        &out.join("truth_skin.ply"),
        &skin,
        converters::ply::PlyEncoding::BinaryLittleEndian,
    )
    .unwrap();

    let pool = common::two_threads();
    for voxel in [2.0, 1.0] {
        let params = FuseParams {
            voxel,
            floor,
            ..Default::default()
        };
        let mut times = Vec::new();
        let mut fused = None;
        for _ in 0..reps {
            let t = Instant::now();
            let f = pool.install(|| fuse(&views, &params)).unwrap();
            times.push(t.elapsed().as_secs_f64());
            fused = Some(f);
        }
        times.sort_by(f64::total_cmp);
        let s = times[times.len() / 2];
        let f = fused.unwrap();
        let cloud = converters::PointCloud {
            positions: f.surface.iter().map(|p| p.point).collect(),
            ..Default::default()
        };
        let file = format!("rangebody_{voxel}.ply");
        converters::ply::write(
            &out.join(&file),
            &cloud,
            &[],
            converters::ply::PlyEncoding::BinaryLittleEndian,
            &[],
        )
        .unwrap();
        let (sparse, dense) = f.label_bytes();
        println!(
            "{{\"bench\":\"fuse\",\"impl\":\"rangebody\",\"threads\":2,\"voxel\":{voxel},\"views\":{},\"seconds\":{s:.3},\"ms_per_image\":{:.1},\"points\":{},\"points_file\":\"{file}\",\"label_bytes\":{sparse},\"dense_bytes\":{dense}}}",
            views.len(),
            1000.0 * s / views.len() as f64,
            f.surface.len()
        );
    }
}
