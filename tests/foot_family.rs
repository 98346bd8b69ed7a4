//! The anatomy fit on subjects unlike the template: the VHF phantom reshaped by smooth
//! non-affine warps (`phantom::warp`) and cut as foot scanners cut (`geometry::crop`),
//! its truth carried by the same map. The fit sees only the cut skin.

mod common;

use rangebody::anatomy::SkinQuery;
use rangebody::geometry::crop::{crop_above, Mesh};
use rangebody::phantom::warp::{warp_phantom, Warp};
use rangebody::phantom::Phantom;

/// The family's warps (see `phantom::warp` for what each key does).
pub const WARPS: [&str; 6] = [
    "length=1.1",
    "length=0.9,width=1.1",
    "width=0.9,arch=6",
    "arch=-2,splay=6",
    "hallux=8,splay=3",
    "length=1.05,width=1.05,arch=4,splay=3,hallux=5",
];
/// The family's cuts above the floor (mm); `None` uncut.
pub const CROPS: [Option<f64>; 4] = [Some(100.0), Some(150.0), Some(250.0), None];

fn vhf() -> Phantom {
    rangebody::phantom::vhf(
        &common::data().join("vhf-lower-limb"),
        // a scanner's resolution: the skin's edges about 2 mm
        &rangebody::phantom::PhantomParams {
            voxel: 3.0,
            ..Default::default()
        },
    )
    .unwrap()
}

/// The warped phantom's skin cut at `crop` (capped, as a scanner's STL) and the truth.
fn case(base: &Phantom, warp: &str, crop: Option<f64>) -> (Mesh, Phantom) {
    let mut ph = base.clone();
    warp_phantom(&mut ph, &warp.parse::<Warp>().unwrap()).unwrap();
    let whole = Mesh::from(&ph.skin);
    let skin = match crop {
        Some(h) => crop_above(&whole, h, true),
        None => whole,
    };
    (skin, ph)
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Where a case's picture goes (kept after the test).
fn out_dir() -> std::path::PathBuf {
    let d = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/foot-family");
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The largest shortfall of a bone's surface below its region's minimum tissue (mm; ≤ 0
/// when every sampled point has its minimum), measured on the skin `env`, and where: the
/// distance to the nearest skin point, inside or outside by [`inside_by_rays`]. (By the
/// nearest face's side alone, a bone point whose nearest face is a crumpled one, where a
/// net crosses an unseen toe web, or was a folded sliver of the surface-nets net, 0.09 mm²
/// with its normal into the foot, counted as outside a skin 5–17 mm away; an area-weighted
/// normal over 2 mm instead mistook the sides of two touching toes for each other.)
fn tissue_shortfall(
    an: &rangebody::anatomy::Anatomy,
    env: &SkinQuery,
    skin: &[[f64; 3]],
) -> (f64, String) {
    use rangebody::anatomy::register::FootLandmarks;
    use rangebody::anatomy::tissue::Regions;
    let top = skin.iter().map(|p| p[2]).fold(f64::MIN, f64::max);
    let lm = FootLandmarks::find(skin, top).unwrap();
    let regions = Regions::new(
        &lm,
        [1, 2, 3, 4, 5].map(|k| an.joint(&format!("mtp{k}")).map(|j| j.centre)),
    );
    let mut worst = f64::NEG_INFINITY;
    let mut at = String::new();
    for b in &an.bones {
        let (v, _) = b.sweep.mesh(40, 64);
        for p in v {
            let p = p.map(f64::from);
            let (q, _) = env.project(p);
            let d = dist(p, q) * if inside_by_rays(env, p) { 1.0 } else { -1.0 };
            let min = if an.params.tissue_priors {
                regions.minimum(&b.name, p, q, an.params.min_fat)
            } else {
                an.params.min_fat
            };
            if min - d > worst {
                worst = min - d;
                at = format!("{} at ({:.0}, {:.0}, {:.0})", b.name, p[0], p[1], p[2]);
            }
        }
    }
    (worst, at)
}

/// Whether `p` is inside the closed skin `env`: the parity of the skin's crossings along a
/// ray, by the majority of three rays (along +x, +y, +z turned a little off the axes, so
/// none runs along the grid the faces come from).
fn inside_by_rays(env: &SkinQuery, p: [f64; 3]) -> bool {
    let dirs = [[1.0, 0.13, 0.07], [0.11, 1.0, -0.09], [-0.08, 0.12, 1.0]];
    let odd = dirs
        .iter()
        .filter(|d| {
            let d = rangebody::geometry::unit(**d);
            let (mut o, mut crossings) = (p, 0);
            while let Some(t) = env.ray(o, d, 2000.0) {
                crossings += 1;
                o = [0, 1, 2].map(|k| o[k] + (t + 1e-3) * d[k]);
                if crossings > 200 {
                    break;
                }
            }
            crossings % 2 == 1
        })
        .count();
    odd >= 2
}

/// The cases `RB_FAMILY` picks (ids "warp index, crop index", e.g. `00,40`; all without it),
/// of the warps `warps` (indices into [`WARPS`]) and `crops` (indices into [`CROPS`]).
fn cases(
    warps: std::ops::Range<usize>,
    crops: &[usize],
) -> Vec<(String, &'static str, Option<f64>)> {
    let only = std::env::var("RB_FAMILY").ok();
    let mut out = Vec::new();
    for (i, w) in WARPS.iter().enumerate().filter(|(i, _)| warps.contains(i)) {
        for &k in crops {
            let id = format!("{i}{k}");
            if only.as_ref().is_none_or(|o| o.split(',').any(|x| x == id)) {
                out.push((id, *w, CROPS[k]));
            }
        }
    }
    out
}

/// A case's archive: kept beside its picture with `RB_FAMILY_KEEP=1`, else in `tmp`.
fn archive(tmp: &std::path::Path, name: &str) -> std::path::PathBuf {
    if std::env::var_os("RB_FAMILY_KEEP").is_some() {
        let a = out_dir().join(format!("{name}.h5"));
        let _ = std::fs::remove_file(&a);
        a
    } else {
        tmp.join("a.h5")
    }
}

/// Checks a case's fitted archive `a` against its truth's joints: its skin net
/// edge-manifold, every joint fitted
/// within its limit and inside its bones, nothing above the cut, no calf on a cut; then
/// bends it 20° at the ankle and the MTPs and back: volume within ±3 %, no
/// skin node inside a bone, back within 0.1 mm, no inverted face, and every bone its
/// region's minimum tissue inside the skin net to within 0.25 mm (the sampling's own
/// error); a picture `png`. Pushes what fails to `bad` and returns the table's row.
fn check(
    label: &str,
    a: &std::path::Path,
    truth: &[rangebody::phantom::Joint],
    cut: Option<f64>,
    fit_s: f64,
    png: &std::path::Path,
    bad: &mut Vec<String>,
) -> String {
    use common::ok;
    let ar = rangebody::archive::Archive::open(a).unwrap();
    let (net, _) = ar.read_skin().unwrap();
    let an = ar.read_anatomy().unwrap();
    drop(ar);
    let env = SkinQuery::new(&net.nodes, &net.faces).unwrap();
    // the net a bend moves is edge-manifold: every edge shared by exactly two faces
    let (_, odd) = rangebody::geometry::edge_sharing(&net.faces);
    if odd > 0 {
        bad.push(format!(
            "{label}: skin net has {odd} edges not shared by exactly two faces"
        ));
    }
    let cut_at = cut.unwrap_or(f64::INFINITY);
    // where the measured skin ends (a fused skin's cap lies up to 3 mm above the cut)
    let top = if cut.is_some() {
        net.nodes.iter().map(|p| p[2]).fold(f64::MIN, f64::max)
    } else {
        f64::INFINITY
    };
    let mut errs = Vec::new();
    for j in &an.joints {
        let tj = truth.iter().find(|x| x.name == j.name).unwrap();
        let e = dist(j.centre, tj.centre);
        errs.push(format!("{} {e:.1}", j.name));
        let limit = match j.name.as_str() {
            "ankle" => 4.0,
            "mtp1" | "mtp5" => 6.0,
            "knee" => f64::INFINITY,
            _ => 8.0,
        };
        if e > limit {
            bad.push(format!(
                "{label}: {} {e:.1} mm from the truth (limit {limit})",
                j.name
            ));
        }
        if tj.centre[2] > cut_at {
            bad.push(format!(
                "{label}: {} reported; its truth is above the cut",
                j.name
            ));
        }
        // inside its bones: the ankle in the tarsals or the tibia, an MTP in its ray (the
        // knee's femur is not in the template)
        let gap = an
            .bones
            .iter()
            .filter(|b| rangebody::anatomy::is_home(&j.name, &b.name))
            .map(|b| {
                if b.sweep.contains(j.centre) {
                    0.0
                } else {
                    b.sweep.coarse_distance(j.centre)
                }
            })
            .fold(f64::INFINITY, f64::min);
        if gap > 0.0 && gap.is_finite() {
            bad.push(format!("{label}: {} {gap:.2} mm outside its bones", j.name));
        }
    }
    for n in ["ankle", "mtp1", "mtp2", "mtp3", "mtp4", "mtp5"] {
        if an.joint(n).is_none() {
            bad.push(format!("{label}: {n} not fitted"));
        }
    }
    for b in &an.bones {
        let z = b
            .sweep
            .mesh(20, 32)
            .0
            .iter()
            .map(|p| p[2] as f64)
            .fold(f64::MIN, f64::max);
        if z > top {
            bad.push(format!(
                "{label}: bone {} reaches z {z:.0}, above the scan's top ({top:.0})",
                b.name
            ));
        }
    }
    if an.muscle.is_some() && cut.is_some() {
        bad.push(format!(
            "{label}: a calf muscle on a scan that ends below the knee"
        ));
    }
    let (short, at) = tissue_shortfall(&an, &env, &net.nodes);
    if short > 0.25 {
        bad.push(format!(
            "{label}: {at} {short:.2} mm short of its region's minimum tissue"
        ));
    }
    let head = format!(
        "{label:<60} {} nodes, fit {fit_s:.1} s; {}; tissue shortfall {short:.2} mm ({at})",
        net.nodes.len(),
        errs.join(" ")
    );
    let clock = std::time::Instant::now();
    common::bend_fig15(a, "bend");
    let bend_s = clock.elapsed().as_secs_f64();
    let pc = common::deform::check_pose(a, "bend");
    ok(&[
        &"run", &"deform", &a, &"--pose", &"back", &"--from", &"bend", &"--joint", &"ankle:0",
        &"--joint", &"mtp:0",
    ]);
    let back = common::deform::distance_from_rest(a, "back");
    if pc.volume_change.abs() > 0.03 || pc.inverted > 0 || pc.inside > 0 || back > 0.1 {
        bad.push(format!(
            "{label}: bent: volume {:+.2} %, {} inverted faces, {} skin nodes inside a bone; back {back:.3} mm",
            100.0 * pc.volume_change,
            pc.inverted,
            pc.inside
        ));
    }
    ok(&[&"picture", &a, &"bend", &png, &"--style", &"xray"]);
    format!(
        "{head}; bend {bend_s:.1} s: volume {:+.2} %, inverted {}, inside {}; back {back:.4} mm; {} missing",
        100.0 * pc.volume_change,
        pc.inverted,
        pc.inside,
        an.missing.len()
    )
}

/// The family through the command line, as a user with a scanner's STL would go: `import
/// mesh --as skin` (remeshed to 2 mm), `run fit`, `run deform` 20° at the ankle and the MTPs
/// and back, a picture; every case of the warps `warps` checked against its truth
/// ([`check`]). Table: target/foot-family/`table`, pictures `caseNN.png`.
fn through_the_command_line(warps: std::ops::Range<usize>, table: &str) {
    use common::ok;
    let base = vhf();
    let mut bad = Vec::new();
    let mut rows = Vec::new();
    for (id, w, c) in cases(warps, &[0, 1, 2, 3]) {
        let label = format!("{w} crop {}", c.map_or("none".into(), |c| format!("{c}")));
        let (skin, truth) = case(&base, w, c);
        let d = tempfile::tempdir().unwrap();
        let stl = d.path().join("scan.stl");
        common::write_stl(&stl, &skin);
        let a = archive(d.path(), &format!("case{id}"));
        ok(&[&"new", &a, &"--subject", &"warped"]);
        ok(&[&"import", &"mesh", &a, &stl, &"--as", &"skin"]);
        let clock = std::time::Instant::now();
        ok(&[&"run", &"fit", &a]);
        let fit_s = clock.elapsed().as_secs_f64();
        let png = out_dir().join(format!("case{id}.png"));
        let row = check(&label, &a, &truth.joints, c, fit_s, &png, &mut bad);
        eprintln!("{row}");
        rows.push(row);
    }
    std::fs::write(out_dir().join(table), rows.join("\n") + "\n").unwrap();
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

// The family's halves, each in two tests of three warps (the heavy cases run two tests at a
// time: .ci/heavy.py)
#[test]
#[ignore = "heavy: the warp × crop family through import, fit and deform (warps 0–2, 12 cases)"]
fn family_through_the_command_line_warps_0_to_2() {
    through_the_command_line(0..3, "family-0-2.txt");
}

#[test]
#[ignore = "heavy: the warp × crop family through import, fit and deform (warps 3–5, 12 cases)"]
fn family_through_the_command_line_warps_3_to_5() {
    through_the_command_line(3..6, "family-3-5.txt");
}

/// The family through the simulated capture, as the rig measures it: `simulate --phantom
/// vhf --warp W [--crop MM]` (the default rig, Gray-code stacks with noise),
/// decode, triangulate, `run fuse --voxel 1`, `run skin` (2 mm cloth), `run fit`, the bend
/// and back, for every case of the warps `warps`; the truth from the archive's
/// `/truth/joints` ([`check`]). Table: target/foot-family/`table`, pictures `simNN.png`.
fn through_the_simulated_capture(warps: std::ops::Range<usize>, table: &str) {
    use common::ok;
    let mut bad = Vec::new();
    let mut rows = Vec::new();
    for (id, w, c) in cases(warps, &[0, 1, 2, 3]) {
        let label = format!(
            "{w} crop {} (simulated capture)",
            c.map_or("none".into(), |c| format!("{c}"))
        );
        let d = tempfile::tempdir().unwrap();
        let a = archive(d.path(), &format!("sim{id}"));
        common::simulated_foot(&a, w, c);
        let clock = std::time::Instant::now();
        ok(&[&"run", &"fit", &a]);
        let fit_s = clock.elapsed().as_secs_f64();
        let truth = rangebody::archive::Archive::open(&a)
            .unwrap()
            .read_truth_joints()
            .unwrap();
        let png = out_dir().join(format!("sim{id}.png"));
        let row = check(&label, &a, &truth, c, fit_s, &png, &mut bad);
        eprintln!("{row}");
        rows.push(row);
    }
    std::fs::write(out_dir().join(table), rows.join("\n") + "\n").unwrap();
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

#[test]
#[ignore = "heavy: the warp × crop family through the simulated capture (warps 0–2, 12 cases)"]
fn family_through_the_simulated_capture_warps_0_to_2() {
    through_the_simulated_capture(0..3, "simulated-0-2.txt");
}

#[test]
#[ignore = "heavy: the warp × crop family through the simulated capture (warps 3–5, 12 cases)"]
fn family_through_the_simulated_capture_warps_3_to_5() {
    through_the_simulated_capture(3..6, "simulated-3-5.txt");
}

/// The VHF phantom's own tissue at the priors' places, beside the literature's ranges
/// (anatomy::tissue); written to target/foot-family/tissue.txt.
#[test]
#[ignore = "heavy: builds the VHF phantom"]
fn phantom_tissue_at_the_priors_places() {
    use rangebody::anatomy::register::FootLandmarks;
    let ph = vhf();
    let skin = SkinQuery::from_f32(&ph.skin.points.positions, &ph.skin.triangles).unwrap();
    let (pts, bones) = common::skin_and_bone_points(&ph);
    let top = pts.iter().map(|p| p[2]).fold(f64::MIN, f64::max);
    let lm = FootLandmarks::find(&pts, top).unwrap();
    let joint = |n: &str| ph.joints.iter().find(|j| j.name == n).map(|j| j.centre);
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let t = rangebody::anatomy::tissue::at_landmarks(
        &skin,
        &bones,
        joint("ankle"),
        &[1, 2, 3, 4, 5].map(|k| joint(&format!("mtp{k}"))),
        lm.fwd,
        dot(lm.heel, lm.fwd),
        dot(lm.toe, lm.fwd),
    );
    let range = |n: &str| match n {
        "heel pad" => "14–26",
        "MTH1" => "≈ 8.5",
        "MTH2" => "≈ 15",
        "MTH5" => "≈ 5.5",
        "MTH3" | "MTH4" => "(between MTH2 and MTH5)",
        _ => "2–5",
    };
    let mut rows = Vec::new();
    for (n, v) in &t {
        rows.push(format!("{n:<24} {v:6.1} mm   literature {}", range(n)));
    }
    eprintln!("{}", rows.join("\n"));
    std::fs::write(out_dir().join("tissue.txt"), rows.join("\n") + "\n").unwrap();
    assert!(
        t.iter().any(|(n, _)| n == "heel pad") && t.len() >= 7,
        "{t:?}"
    );
    for (_, v) in &t {
        assert!(*v > 0.0 && *v < 40.0, "{t:?}");
    }
}
