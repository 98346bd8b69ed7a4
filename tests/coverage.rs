//! Scans cut as scanners cut them (issue 29's truth family, first part): `simulate --crop`
//! stands the subject on the floor and cuts it flat above, closed by a cap, and the skin
//! imported from it says where it ends.

mod common;
use common::*;

#[test]
fn a_cropped_subject_is_cut_flat_and_its_skin_says_where_it_ends() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("c.h5");
    ok(&[
        &"simulate",
        &a,
        &"--phantom",
        &"analytic",
        &"--crop",
        &"120",
        &"--stations",
        &"3",
        &"--positions",
        &"1",
        &"--camera",
        &"320x256",
    ]);
    let skin = rangebody::archive::Archive::open(&a)
        .unwrap()
        .read_truth_mesh("skin")
        .unwrap();
    let zs: Vec<f32> = skin.points.positions.iter().map(|p| p[2]).collect();
    let (lo, hi) = zs
        .iter()
        .fold((f32::MAX, f32::MIN), |(l, h), &z| (l.min(z), h.max(z)));
    assert!(lo.abs() < 1e-3 && (hi - 120.0).abs() < 1e-3, "{lo} {hi}");
    assert!(rangebody::geometry::is_closed_manifold(&skin.triangles));
    // the cut skin as a scanner's STL, imported as the skin
    let stl = d.path().join("cut.stl");
    ok(&[&"export", &a, &"truth/skin", &stl]);
    let b = d.path().join("b.h5");
    ok(&[&"new", &b, &"--subject", &"cut"]);
    let o = ok(&[&"import", &"mesh", &b, &stl, &"--as", &"skin"]);
    let line = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(line.is_empty(), "quiet: {line}");
    let o = std::process::Command::new(bin())
        .args(["import", "mesh"])
        .arg(&b)
        .arg(&stl)
        .args(["--as", "skin"])
        .output()
        .unwrap();
    let line = String::from_utf8_lossy(&o.stdout);
    assert!(
        line.contains("covers z 0.0 to 120.0 mm and ends in a flat cap"),
        "{line}"
    );
    // imported at the default spacing: remeshed, its triangles near-equilateral (the cut
    // iso-surface's slivers gone) and on the same surface
    assert!(line.contains("remeshed to 2 mm"), "{line}");
    let (net, _) = rangebody::archive::Archive::open(&b)
        .unwrap()
        .read_skin()
        .unwrap();
    let sliver =
        |m: &rangebody::geometry::crop::Mesh| rangebody::geometry::remesh::share_below(m, 20.0);
    let remeshed = rangebody::geometry::crop::Mesh {
        vertices: net.nodes.clone(),
        triangles: net.faces.clone(),
    };
    let read = rangebody::geometry::crop::Mesh::from(&skin);
    assert!(sliver(&remeshed) < 0.01, "{}", sliver(&remeshed));
    assert!(
        sliver(&read) > sliver(&remeshed),
        "the input had more slivers"
    );
    let q =
        rangebody::anatomy::SkinQuery::from_f32(&skin.points.positions, &skin.triangles).unwrap();
    let off = net
        .nodes
        .iter()
        .map(|&p| rangebody::geometry::dist(q.project(p).0, p))
        .fold(0.0, f64::max);
    assert!(off < 1e-3, "a node {off} mm off the cut skin");
    assert!(rangebody::geometry::is_closed_manifold(&net.faces));
    // a crop must be a height
    fails(
        &[
            &"simulate",
            &d.path().join("x.h5"),
            &"--phantom",
            &"analytic",
            &"--crop=-5",
        ],
        &["--crop -5", "> 0 mm"],
    );
}
