//! Fusion of the real Stanford bunny range images (10 scans, Cyberware 3030MS, with their
//! poses) against Stanford's own reconstruction, bun_zipper.ply.

mod common;
use common::*;
use parry3d::query::PointQuery;

fn bunny_archive(dir: &std::path::Path) -> std::path::PathBuf {
    let scans = data().join("stanford-bunny/scans");
    let a = dir.join("bunny.h5");
    ok(&[&"new", &a, &"--subject", &"stanford-bunny"]);
    let mut files: Vec<_> = std::fs::read_dir(&scans)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "ply"))
        .collect();
    files.sort();
    assert_eq!(files.len(), 10);
    for f in &files {
        ok(&[
            &"import",
            &"range",
            &a,
            f,
            &"--conf",
            &scans.join("bun.conf"),
            &"--scale",
            &"1000",
            &"--station",
            &"stanford",
        ]);
    }
    a
}

#[test]
fn bunny_scans_fuse_onto_the_reference_surface() {
    let d = tempfile::tempdir().unwrap();
    let a = bunny_archive(d.path());
    let mut reference =
        rangebody::import::read_mesh(&data().join("stanford-bunny/bun_zipper.ply")).unwrap();
    for p in reference.points.positions.iter_mut() {
        *p = p.map(|c| c * 1000.0);
    }
    let scene = rangebody::capture::simulate::Scene::from_mesh(
        &reference.points.positions,
        &reference.triangles,
        None,
    )
    .unwrap();
    for voxel in ["1", "0.5"] {
        let f = d.path().join(format!("bunny_{voxel}.h5"));
        rangebody::archive::copy(&a, &f).unwrap();
        ok(&[
            &"run",
            &"fuse",
            &f,
            &"--voxel",
            &voxel,
            &"--param",
            &"floor=none",
        ]);
        ok(&[&"validate", &f]);
        let ar = rangebody::archive::Archive::open(&f).unwrap();
        let fused = ar.read_fusion().unwrap();
        // the closed surface `run fuse` stored is the one computed from its labels and
        // points, closed and manifold, its observed part on bun_zipper
        let stored = ar.read_fusion_mesh(None).unwrap();
        assert!(ar.exists("fusion/mesh"));
        drop(ar);
        assert!(
            stored == rangebody::fuse::SurfaceMesh::of(&fused),
            "/fusion/mesh is not the fusion's surface"
        );
        assert!(rangebody::geometry::is_closed_manifold(&stored.triangles));
        let mut mesh_err: Vec<f64> = stored
            .vertices
            .iter()
            .zip(&stored.observed)
            .filter(|(_, &o)| o)
            .map(|(q, _)| {
                let v = parry3d::math::Vector::new(q[0], q[1], q[2]);
                (scene.mesh().project_local_point(v, false).point - v).length() as f64
            })
            .collect();
        let mesh_med = percentile(&mut mesh_err, 0.5);
        assert!(mesh_med <= 0.6, "stored mesh's observed median {mesh_med}");
        let pts: Vec<[f32; 3]> = fused.surface.iter().map(|s| s.point).collect();
        let mut err: Vec<f64> = pts
            .iter()
            .map(|q| {
                let v = parry3d::math::Vector::new(q[0], q[1], q[2]);
                (scene.mesh().project_local_point(v, false).point - v).length() as f64
            })
            .collect();
        let (med, p95) = (percentile(&mut err, 0.5), percentile(&mut err, 0.95));
        // completeness: reference vertices with a fused point within 1.5 mm
        let cell = |q: [f32; 3]| q.map(|c| (c / 1.5).floor() as i32);
        let mut grid: std::collections::HashMap<[i32; 3], Vec<[f32; 3]>> = Default::default();
        for q in &pts {
            grid.entry(cell(*q)).or_default().push(*q);
        }
        let near = |v: &[f32; 3]| {
            let c = cell(*v);
            (-1..=1).any(|dx| {
                (-1..=1).any(|dy| {
                    (-1..=1).any(|dz| {
                        grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz])
                            .is_some_and(|b| {
                                b.iter().any(|q| {
                                    (0..3).map(|k| (q[k] - v[k]).powi(2)).sum::<f32>() <= 2.25
                                })
                            })
                    })
                })
            })
        };
        let covered = reference
            .points
            .positions
            .iter()
            .filter(|v| near(v))
            .count();
        let complete = covered as f64 / reference.points.positions.len() as f64;
        eprintln!(
            "bunny at {voxel} mm: {} surface points, median {med:.3} mm, p95 {p95:.3} mm from bun_zipper; {:.2}% of its vertices within 1.5 mm",
            pts.len(),
            100.0 * complete
        );
        assert!(med <= 0.6, "median {med}");
        assert!(complete >= 0.97, "completeness {complete}");
    }
}

#[test]
fn bad_range_files_are_refused_with_the_file_named() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("x.h5");
    ok(&[&"new", &a, &"--subject", &"x"]);
    let bad = d.path().join("bad.ply");
    std::fs::write(
        &bad,
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n0\n",
    )
    .unwrap();
    fails(&[&"import", &"range", &a, &bad], &["bad.ply", "range-grid"]);
    let scans = data().join("stanford-bunny/scans");
    fails(
        &[
            &"import",
            &"range",
            &a,
            &scans.join("bun000.ply"),
            &"--conf",
            &bad,
        ],
        &["bad.ply", "bmesh bun000.ply"],
    );
    // fusing before anything is triangulated or imported
    fails(&[&"run", &"fuse", &a], &["/range", "triangulate"]);
}
