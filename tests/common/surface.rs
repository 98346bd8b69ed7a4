//! Issue 30's check: how faithfully and smoothly the fused mesh and the skin net follow the
//! true skin over the part the cameras saw ([`rangebody::geometry::quality`]).

use rangebody::geometry::quality::{measure, Near, Quality, Reference};
use std::path::Path;

/// The fused mesh's and the stored skin net's measures against `/truth/skin`. A vertex
/// counts where its nearest true-skin point is more than 3 mm above the subject's lowest
/// point (the floor contact) and 3 mm below its highest (a cut top), a measured point lies
/// within 1.5 mm of that true point (the cameras saw it) and the vertex itself is observed
/// (`fuse::observed`: within a voxel and a half of a measured point; what closes unseen
/// clefts is not a measurement). Also returns the share of the fused mesh's vertices over
/// seen true skin that are not observed (a pit deeper than the 1.5 voxels would hide there,
/// so it is reported beside).
pub fn surface_quality(a: &Path) -> (Quality, Quality, f64) {
    let ar = rangebody::archive::Archive::open(a).unwrap();
    let (tv, tt) = truth_skin(&ar);
    let r = Reference::new(&tv, &tt).unwrap();
    let f = ar.read_fusion().unwrap();
    let seen = Near::new(f.surface.iter().map(|s| s.point.map(f64::from)), 1.5);
    let (lo, hi) = tv
        .iter()
        .fold((f64::MAX, f64::MIN), |(l, h), p| (l.min(p[2]), h.max(p[2])));
    let keep = |q: [f64; 3]| q[2] > lo + 3.0 && q[2] < hi - 3.0 && seen.any(q);
    let (mv, mt) = rangebody::fuse::surface_mesh(&f);
    let obs = rangebody::fuse::observed(&f, &mv);
    let mv: Vec<[f64; 3]> = mv.iter().map(|p| p.map(f64::from)).collect();
    let over_seen = std::sync::atomic::AtomicUsize::new(0);
    let fused = measure(&mv, &mt, &r, |i, q| {
        let k = keep(q);
        if k {
            over_seen.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        k && obs[i]
    });
    let unobserved = 1.0 - fused.vertices as f64 / over_seen.into_inner().max(1) as f64;
    let (net, _) = ar.read_skin().unwrap();
    // the net's own flags, as stored in /skin/net/observed
    let nobs = &net.observed;
    assert_eq!(nobs.len(), net.nodes.len(), "/skin/net/observed");
    let skin = measure(&net.nodes, &net.faces, &r, |i, q| keep(q) && nobs[i]);
    (fused, skin, unobserved)
}

/// `/truth/skin`'s vertices (f64) and triangles.
fn truth_skin(ar: &rangebody::archive::Archive) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let truth = ar.read_truth_mesh("skin").unwrap();
    let v = truth
        .points
        .positions
        .iter()
        .map(|p| p.map(f64::from))
        .collect();
    (v, truth.triangles)
}

/// Issue 30's targets, asserted; `what` names the subject in the messages.
pub fn assert_smooth_skin(a: &Path, what: &str) {
    let (fused, skin, unobserved) = surface_quality(a);
    eprintln!(
        "{what}: fused mesh {fused}; {:.2} % of its vertices over seen skin unobserved",
        100.0 * unobserved
    );
    eprintln!("{what}: skin net {skin}");
    for (name, q) in [("fused mesh", fused), ("skin net", skin)] {
        assert!(
            q.nodes_p50 <= 0.1 && q.nodes_p99 <= 1.0,
            "{what} {name}: {q}"
        );
        assert!(
            q.normal_p50 <= 3.0 && q.normal_p95 <= 15.0,
            "{what} {name}: {q}"
        );
        assert!(q.dihedral_p95 <= 25.0, "{what} {name}: {q}");
        assert!(q.normal_over_30 <= 0.01, "{what} {name}: {q}");
    }
    assert!(skin.min_angle_20 >= 0.99, "{what} skin net: {skin}");
    assert!(
        unobserved <= 0.05,
        "{what}: {:.2} % unobserved",
        100.0 * unobserved
    );
    let ar = rangebody::archive::Archive::open(a).unwrap();
    let (net, _) = ar.read_skin().unwrap();
    let (two, other) = rangebody::geometry::edge_sharing(&net.faces);
    assert_eq!(other, 0, "{what}: {other} edges not shared by two faces");
    assert!(two > 0);
    assert_eq!(
        rangebody::geometry::components(net.nodes.len(), &net.faces),
        1,
        "{what}"
    );
}

/// The true skin, the fused mesh and the skin net side by side, flat-shaded (every
/// triangle drawn with its own normal, so a pit or a pyramid shows as it is), the forefoot
/// seen from above and the side; written as target/skin-surfaces/NAME.png.
pub fn picture_side_by_side(a: &Path, name: &str) {
    use rangebody::render::{Canvas, View};
    let ar = rangebody::archive::Archive::open(a).unwrap();
    let (tv, tt) = truth_skin(&ar);
    let f = ar.read_fusion().unwrap();
    let (mv, mt) = rangebody::fuse::surface_mesh(&f);
    let mv: Vec<[f64; 3]> = mv.iter().map(|p| p.map(f64::from)).collect();
    let (net, _) = ar.read_skin().unwrap();
    let (lo, hi) = tv.iter().fold(([f64::MAX; 3], [f64::MIN; 3]), |(l, h), p| {
        (
            [0, 1, 2].map(|k| l[k].min(p[k])),
            [0, 1, 2].map(|k| h[k].max(p[k])),
        )
    });
    // the forefoot: the front 40 % along the foot's longer horizontal axis
    let ax = if hi[0] - lo[0] > hi[1] - lo[1] { 0 } else { 1 };
    let mut target = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2] + 25.0];
    target[ax] = lo[ax] + 0.75 * (hi[ax] - lo[ax]);
    let side = 1 - ax;
    let mut eye = target;
    eye[side] += 170.0;
    eye[ax] -= 60.0;
    eye[2] += 150.0;
    let view = View {
        eye,
        target,
        up: [0.0, 0.0, 1.0],
        fov: 0.75,
    };
    let flat = |v: &[[f64; 3]], t: &[[u32; 3]]| {
        let pts: Vec<[f64; 3]> = t.iter().flat_map(|t| t.map(|i| v[i as usize])).collect();
        let tris: Vec<[u32; 3]> = (0..t.len() as u32)
            .map(|i| [3 * i, 3 * i + 1, 3 * i + 2])
            .collect();
        (pts, tris)
    };
    let draw = |v: &[[f64; 3]], t: &[[u32; 3]]| {
        let mut c = Canvas::new(520, 440, &view, [255, 255, 255]);
        let (p, q) = flat(v, t);
        c.mesh(&p, &q, [0.86, 0.72, 0.60]);
        c
    };
    let a = draw(&tv, &tt);
    let b = draw(&mv, &mt);
    let c = draw(&net.nodes, &net.faces);
    let (w, h, out) = Canvas::row(&[&a, &b, &c]);
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/skin-surfaces");
    std::fs::create_dir_all(&dir).unwrap();
    image::RgbImage::from_raw(w as u32, h as u32, out)
        .unwrap()
        .save(dir.join(format!("{name}.png")))
        .unwrap();
}
