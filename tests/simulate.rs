//! The simulator against its own ground truth: render → decode → triangulate with the
//! true station, points compared with the true surface.

use nalgebra::Vector3;
use parry3d::query::PointQuery;
use rangebody::capture::simulate::{render, Scene, SimParams};
use rangebody::capture::FrameLayout;
use rangebody::decode::{decode, DecodeParams};
use rangebody::range::{triangulate, TriangulateParams};
use rangebody::rig::{Station, StationDesign};

/// An icosphere of radius `r` centred at `c`, `n` subdivisions (the library's, in f32).
fn icosphere(c: [f32; 3], r: f32, n: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let m = rangebody::geometry::crop::Mesh::icosphere(c.map(f64::from), r as f64, n);
    let v = m.vertices.iter().map(|p| p.map(|x| x as f32)).collect();
    (v, m.triangles)
}

use common::percentile;

#[test]
fn sphere_points_lie_on_the_true_surface() {
    let (pos, tri) = icosphere([0.0, 0.0, 120.0], 80.0, 5);
    let scene = Scene::from_mesh(&pos, &tri, Some(0.0)).unwrap();
    let st = Station::designed(
        "s0",
        Vector3::new(0.0, -800.0, 160.0),
        Vector3::new(0.0, 0.0, 120.0),
        &StationDesign::default(),
    );
    let layout = FrameLayout::gray_columns(1024);
    let p = SimParams::default();
    let cap = render(&scene, &st, &layout, &p, 0).unwrap();
    assert_eq!(cap.frames.shape(), [22, 1024, 1280]);
    // deterministic for a seed
    let again = render(&scene, &st, &layout, &p, 0).unwrap();
    assert!(cap == again);
    let d = decode(&cap, &DecodeParams::defaults_for(8)).unwrap();
    let r = triangulate(&st, &layout, &d, &TriangulateParams::default()).unwrap();
    let (pts, _) = r.valid_points();
    let mut err: Vec<f64> = pts
        .iter()
        .filter(|p| p[2] > 1.0) // the sphere, not the floor
        .map(|p| {
            let q = parry3d::math::Vector::new(p[0], p[1], p[2]);
            let proj = scene.mesh().project_local_point(q, false);
            (proj.point - q).length() as f64
        })
        .collect();
    let n = err.len();
    let (med, p95) = (percentile(&mut err, 0.5), percentile(&mut err, 0.95));
    eprintln!("sphere: {n} points, median |error| {med:.3} mm, p95 {p95:.3} mm");
    assert!(n > 100_000, "{n}");
    assert!(med <= 0.3 && p95 <= 1.0, "median {med} p95 {p95}");
}

mod common;

#[test]
fn foreign_mesh_stanford_bunny_through_simulate_decode_triangulate() {
    use common::*;
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("bunny.h5");
    let bunny = data().join("stanford-bunny/bun_zipper.ply");
    ok(&[
        &"simulate",
        &a,
        &"--subject-mesh",
        &bunny,
        &"--subject-scale",
        &"1600",
        &"--up",
        &"y",
    ]);
    ok(&[&"run", &"decode", &a]);
    ok(&[&"run", &"triangulate", &a]);
    ok(&[&"validate", &a]);
    let (med, p95, cov, n) = compare_to_truth(&a);
    eprintln!("bunny ×1.6 (≈250 mm): {n} points, median |error| {med:.3} mm, p95 {p95:.3} mm, coverage {:.1}%", 100.0 * cov);
    assert!(med <= 0.3 && p95 <= 1.0, "median {med} p95 {p95}");
    assert!(cov >= 0.85, "coverage {cov}");
}

#[test]
#[ignore = "full suite (cargo test --release -- --include-ignored): the VHF phantom through every stage, 300 s"]
fn vhf_phantom_eight_range_images_against_the_true_skin() {
    use common::*;
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("vhf.h5");
    ok(&[&"simulate", &a, &"--phantom", &"vhf"]);
    ok(&[&"run", &"decode", &a]);
    ok(&[&"run", &"triangulate", &a]);
    ok(&[&"validate", &a]);
    let ar = rangebody::archive::Archive::open(&a).unwrap();
    assert_eq!(ar.pairs("range").len(), 8);
    assert!(
        ar.read_truth_mesh("bone_tibia").is_ok() && ar.read_truth_mesh("muscle_soleus").is_ok()
    );
    drop(ar);
    let (med, p95, cov, n) = compare_to_truth(&a);
    eprintln!(
        "vhf phantom: {n} points, median |error| {med:.3} mm, p95 {p95:.3} mm, coverage {:.1}%",
        100.0 * cov
    );
    assert!(med <= 0.3 && p95 <= 1.0, "median {med} p95 {p95}");
    assert!(cov >= 0.85, "coverage {cov}");
    fused_against_truth(&a);
    // the anatomy fitted to the skin net at 2 mm, read back from the archive
    ok(&[&"run", &"skin", &a, &"--spacing", &"2"]);
    common::surface::assert_smooth_skin(&a, "vhf phantom");
    common::surface::picture_side_by_side(&a, "phantom");
    ok(&[&"run", &"fit", &a]);
    ok(&[&"validate", &a]);
    common::anatomy::anatomy_against_truth(&a);
    // bent as the paper's figure 15 (ankle 20°, the five toe joints 20°) on the ~16k-node
    // skin (the solver benchmark's: the net at 3.5 mm, refitted), and bent back
    ok(&[
        &"run",
        &"skin",
        &a,
        &"--spacing",
        &"3.5",
        &"--model",
        &"net",
    ]);
    ok(&[&"run", &"fit", &a]);
    ok(&[
        &"run",
        &"deform",
        &a,
        &"--pose",
        &"fig15",
        &"--joint",
        &"ankle:20",
        &"--joint",
        &"mtp:20",
        &"--steps",
        &"20",
    ]);
    ok(&[&"validate", &a]);
    let c = common::deform::check_pose(&a, "fig15");
    common::deform::assert_pose_properties(&c);
    ok(&[
        &"run", &"deform", &a, &"--pose", &"back", &"--from", &"fig15", &"--joint", &"ankle:0",
        &"--joint", &"mtp:0",
    ]);
    // the same pose on one thread: bit for bit the same
    let o = std::process::Command::new(bin())
        .args(["--quiet", "run", "deform"])
        .arg(&a)
        .args([
            "--pose", "fig15_1", "--joint", "ankle:20", "--joint", "mtp:20",
        ])
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    {
        let ar = rangebody::archive::Archive::open(&a).unwrap();
        for ds in ["nodes", "bones", "calf", "muscle_radii", "iterations"] {
            let one = rangebody::archive::dataset_checksum(&ar, &format!("poses/fig15_1/{ds}"));
            let two = rangebody::archive::dataset_checksum(&ar, &format!("poses/fig15/{ds}"));
            assert_eq!(one.unwrap(), two.unwrap(), "/poses/*/{ds}: 1 vs 2 threads");
        }
    }
    let back = common::deform::distance_from_rest(&a, "back");
    eprintln!("+20° then −20°: {back:.5} mm from the rest skin at most");
    assert!(back <= 0.1, "{back} mm");
    // bad input: a joint the anatomy lacks, a pose to start from that is not there
    fails(
        &[
            &"run", &"deform", &a, &"--pose", &"x", &"--joint", &"hip:10",
        ],
        &["no joint 'hip'"],
    );
    fails(
        &[
            &"run", &"deform", &a, &"--pose", &"x", &"--from", &"nope", &"--joint", &"ankle:5",
        ],
        &["/poses/nope"],
    );
    preview_shows_every_artifact(&a);
}

/// A foot-shaped subject (the phantom reshaped and cut 150 mm above the floor, as a foot
/// scanner delivers it) through the simulated capture, `run fuse --voxel 1` and the 2 mm
/// cloth: the fused mesh and the net against the true skin (issue 30's targets), and the
/// model fitted and bent 20° at the ankle and the MTPs on that net.
#[test]
#[ignore = "heavy: a reshaped, cut foot through the simulated capture, 2 minutes"]
fn foot_shaped_subject_gets_a_smooth_skin() {
    use common::ok;
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("foot.h5");
    common::simulated_foot(
        &a,
        "length=1.05,width=1.05,arch=4,splay=3,hallux=5",
        Some(150.0),
    );
    common::surface::assert_smooth_skin(&a, "foot-shaped subject");
    common::surface::picture_side_by_side(&a, "foot");
    ok(&[&"run", &"fit", &a]);
    common::bend_fig15(&a, "bend");
    let c = common::deform::check_pose(&a, "bend");
    common::deform::assert_pose_properties(&c);
}

/// `rangebody preview`: a PNG per capture, decode map, range image, the fused surface,
/// skin, anatomy and each pose, each of the size it reports and not blank, all linked
/// from index.html; the archive untouched.
fn preview_shows_every_artifact(a: &std::path::Path) {
    let before = common::sha(a);
    let dir = a.with_file_name("preview");
    let out = common::ok(&[&"preview", &a, &dir, &"--json"]);
    assert_eq!(before, common::sha(a), "preview changed the archive");
    let p: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let pics = p["pictures"].as_array().unwrap();
    let ar = rangebody::archive::Archive::open(a).unwrap();
    let names: Vec<&str> = pics.iter().map(|q| q["file"].as_str().unwrap()).collect();
    let count = |prefix: &str| names.iter().filter(|n| n.starts_with(prefix)).count();
    assert_eq!(count("capture_"), ar.pairs("captures").len());
    assert_eq!(count("range_"), ar.pairs("range").len());
    assert!(
        count("decode_") >= 2 * ar.pairs("decode").len(),
        "{names:?}"
    );
    for one in [
        "fusion.png",
        "skin.png",
        "anatomy.png",
        "pose_fig15.png",
        "pose_back.png",
    ] {
        assert!(names.contains(&one), "{one} missing from {names:?}");
    }
    let html = std::fs::read_to_string(dir.join("index.html")).unwrap();
    // the first screen: each stage's key figures, then a picture per stage; the contents
    // collapsed after the sections
    let glance: Vec<(String, String)> = serde_json::from_value(p["glance"].clone()).unwrap();
    let stages: Vec<&str> = glance.iter().map(|(s, _)| s.as_str()).collect();
    for want in [
        "captures",
        "range images",
        "fusion",
        "skin",
        "anatomy",
        "pose fig15",
    ] {
        assert!(stages.contains(&want), "{want} missing from {glance:?}");
    }
    let fig15 = &glance.iter().find(|(s, _)| s == "pose fig15").unwrap().1;
    assert!(fig15.contains("volume") && fig15.contains('%'), "{fig15}");
    let (strip, details) = (
        html.find("class=\"strip\"").unwrap(),
        html.find("<details>").unwrap(),
    );
    assert!(html.find("class=\"glance\"").unwrap() < strip && strip < html.find("<h2>").unwrap());
    assert!(html.find("<h2>").unwrap() < details && !html.contains("<details open"));
    for q in pics {
        let file = q["file"].as_str().unwrap();
        assert!(
            html.contains(&format!("src=\"{file}\"")),
            "{file} not in index.html"
        );
        let img = image::open(dir.join(file)).unwrap().to_rgb8();
        assert_eq!(
            (img.width() as u64, img.height() as u64),
            (q["width"].as_u64().unwrap(), q["height"].as_u64().unwrap()),
            "{file}"
        );
        // not blank: a tenth of a percent of the pixels differ from the corner's colour
        let corner = *img.get_pixel(0, 0);
        let differ = img.pixels().filter(|&&px| px != corner).count();
        assert!(
            differ * 1000 > (img.width() * img.height()) as usize,
            "{file}: only {differ} pixels drawn"
        );
    }
    eprintln!(
        "preview: {} pictures, index.html {} bytes",
        pics.len(),
        html.len()
    );
}

/// Fusion of the eight range images at 1 mm: the fused surface points against the true
/// skin, the object voxels against the true solid (IoU over the seen voxels, sampled on a
/// 3 mm lattice), and the octree's bytes against a dense grid's.
fn fused_against_truth(a: &std::path::Path) {
    use common::*;
    use parry3d::query::PointQuery;
    ok(&[&"run", &"fuse", &a, &"--voxel", &"1"]);
    ok(&[&"validate", &a]);
    let ar = rangebody::archive::Archive::open(a).unwrap();
    let f = ar.read_fusion().unwrap();
    let truth = ar.read_truth_mesh("skin").unwrap();
    let scene = rangebody::capture::simulate::Scene::from_mesh(
        &truth.points.positions,
        &truth.triangles,
        None,
    )
    .unwrap();
    let mut err: Vec<f64> = f
        .surface
        .iter()
        .map(|s| {
            let v = parry3d::math::Vector::new(s.point[0], s.point[1], s.point[2]);
            (scene.mesh().project_local_point(v, false).point - v).length() as f64
        })
        .collect();
    let n = err.len();
    let (med, p95) = (percentile(&mut err, 0.5), percentile(&mut err, 0.95));
    // IoU over the seen voxels (labels other than unseen), sampled every 3 voxels
    let idx = f.index();
    // a surface voxel is solid where its centre lies behind its measured point (the
    // point and normal the extended octree keeps give sub-voxel occupancy)
    let surf: std::collections::HashMap<[i32; 3], ([f32; 3], [f32; 3])> = f
        .surface
        .iter()
        .map(|s| (s.voxel, (s.point, s.normal)))
        .collect();
    let (mut inter, mut union) = (0usize, 0usize);
    let dims = f.blocks.map(|b| (b * rangebody::fuse::B) as i32);
    for z in (0..dims[2]).step_by(3) {
        for y in (0..dims[1]).step_by(3) {
            for x in (0..dims[0]).step_by(3) {
                let l = idx.label([x, y, z]);
                if l == rangebody::fuse::Label::Unseen {
                    continue;
                }
                let c = f.centre([x, y, z]);
                if c[2] < 1.0 {
                    continue; // the floor slab
                }
                let solid = match l {
                    rangebody::fuse::Label::Object => true,
                    rangebody::fuse::Label::Surface => {
                        let (p, n) = surf[&[x, y, z]];
                        (0..3)
                            .map(|k| (c[k] - p[k] as f64) * n[k] as f64)
                            .sum::<f64>()
                            < 0.0
                    }
                    _ => false,
                };
                let q = parry3d::math::Vector::new(c[0] as f32, c[1] as f32, c[2] as f32);
                let inside = scene.mesh().contains_local_point(q);
                inter += (solid && inside) as usize;
                union += (solid || inside) as usize;
            }
        }
    }
    let iou = inter as f64 / union as f64;
    let (sparse, dense) = f.label_bytes();
    eprintln!(
        "fused at 1 mm: {n} surface points, median {med:.3} mm, p95 {p95:.3} mm from the true skin; IoU {iou:.4} ({inter} / {union} sampled voxels); labels {sparse} bytes = {:.1}% of a dense grid",
        100.0 * sparse as f64 / dense as f64
    );
    assert!(med <= 0.3 && p95 <= 1.0, "fused median {med} p95 {p95}");
    assert!(iou >= 0.97, "IoU {iou}");
    // the fused surface as a mesh: closed, manifold, through the measured points
    let (mv, mt) = rangebody::fuse::surface_mesh(&f);
    assert!(
        rangebody::geometry::is_closed_manifold(&mt),
        "fused mesh not closed"
    );
    let mut merr: Vec<f64> = mv
        .iter()
        .step_by(5)
        .map(|q| {
            let v = parry3d::math::Vector::new(q[0], q[1], q[2]);
            (scene.mesh().project_local_point(v, false).point - v).length() as f64
        })
        .collect();
    let mmed = percentile(&mut merr, 0.5);
    eprintln!("fused mesh: {} triangles, closed and manifold, vertices median {mmed:.3} mm from the true skin", mt.len());
    assert!(mmed <= 0.3, "mesh median {mmed}");
    assert!(
        sparse * 8 <= dense,
        "octree {sparse} bytes vs dense {dense}"
    );
    // the skin net sampled at 2 mm: on the true skin, 3 to 32 springs per node (twice a
    // node's valence: its edges and the diagonals across them), a manifold triangulation
    let net =
        rangebody::skin::net_from_fusion(&f, &rangebody::fuse::SurfaceMesh::of(&f), 2.0).unwrap();
    let mut nerr: Vec<f64> = net
        .nodes
        .iter()
        .map(|q| {
            let v = parry3d::math::Vector::new(q[0] as f32, q[1] as f32, q[2] as f32);
            (scene.mesh().project_local_point(v, false).point - v).length() as f64
        })
        .collect();
    let nmed = percentile(&mut nerr, 0.5);
    let deg = net.degrees();
    let (two, other) = rangebody::geometry::edge_sharing(&net.faces);
    let edges = two + other;
    eprintln!(
        "skin net at 2 mm: {} nodes, {} springs, {} faces; nodes median {nmed:.3} mm from the true skin; degree {}..{}; {:.3}% of edges shared by two faces",
        net.nodes.len(),
        net.springs.len(),
        net.faces.len(),
        deg.iter().min().unwrap(),
        deg.iter().max().unwrap(),
        100.0 * two as f64 / edges as f64
    );
    assert!(nmed <= 0.3, "skin nodes median {nmed} mm");
    assert!(deg.iter().all(|&d| (3..=32).contains(&d)));
    assert!(two as f64 >= 0.995 * edges as f64);
    // the solid as octree hexahedra: the same voxels as the dense labels, each an
    // axis-aligned cube of its stated size
    let hexes = rangebody::export::fusion_hexahedra(&f, false);
    let dense_labels = rangebody::export::fusion_labels(&f, false);
    let converters::Values::U8(dl) = &dense_labels.cell_data[0].values else {
        panic!("u8 labels")
    };
    let solid = dl.iter().filter(|&&l| l == 2 || l == 3).count();
    let converters::Values::F32(sizes) = &hexes.cell_data[1].values else {
        panic!("f32 sizes")
    };
    let voxels: f64 = sizes.iter().map(|&s| (s as f64 / f.voxel).powi(3)).sum();
    eprintln!(
        "hexahedra: {} cells for {solid} solid voxels ({:.1} voxels per cell)",
        hexes.cells.len(),
        solid as f64 / hexes.cells.len() as f64
    );
    assert!((voxels - solid as f64).abs() < 0.5, "{voxels} vs {solid}");
    for i in (0..hexes.cells.len()).step_by(97) {
        let c = hexes.cells.cell(i);
        let (p0, p6) = (hexes.points[c[0] as usize], hexes.points[c[6] as usize]);
        for a in 0..3 {
            assert!(
                (p6[a] - p0[a] - sizes[i]).abs() < 1e-3,
                "cell {i} not a cube"
            );
        }
    }
}

#[test]
fn analytic_phantom_through_the_pipeline_with_one_station() {
    use common::*;
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("an.h5");
    ok(&[
        &"simulate",
        &a,
        &"--phantom",
        &"analytic",
        &"--stations",
        &"1",
        &"--positions",
        &"1",
        &"--seed",
        &"7",
    ]);
    ok(&[&"run", &"decode", &a]);
    ok(&[&"run", &"triangulate", &a]);
    // the anatomy is stored where the skin is: every bone inside the stored skin
    let ar = rangebody::archive::Archive::open(&a).unwrap();
    let skin = ar.read_truth_mesh("skin").unwrap();
    let scene = rangebody::capture::simulate::Scene::from_mesh(
        &skin.points.positions,
        &skin.triangles,
        None,
    )
    .unwrap();
    for name in ["bone_tibia", "bone_metatarsal1", "bone_toe5", "calf"] {
        let m = ar.read_truth_mesh(name).unwrap();
        for v in &m.points.positions {
            let q = parry3d::math::Vector::new(v[0], v[1], v[2]);
            assert!(
                parry3d::query::PointQuery::contains_local_point(scene.mesh(), q),
                "{name} vertex {v:?} outside the stored skin"
            );
        }
    }
    drop(ar);
    let (med, p95, _, n) = compare_to_truth(&a);
    eprintln!("analytic, one view: {n} points, median {med:.3} mm, p95 {p95:.3} mm");
    assert!(n > 100_000 && med <= 0.3 && p95 <= 1.0);
}
