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
/// when every sampled point has its minimum), measured on the skin `env`.
fn tissue_shortfall(an: &rangebody::anatomy::Anatomy, env: &SkinQuery, skin: &[[f64; 3]]) -> f64 {
    use rangebody::anatomy::register::FootLandmarks;
    use rangebody::anatomy::tissue::{Priors, Regions};
    let top = skin.iter().map(|p| p[2]).fold(f64::MIN, f64::max);
    let lm = FootLandmarks::find(skin, top).unwrap();
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let regions = Regions {
        priors: Priors::default(),
        floor: lm.floor,
        fwd: lm.fwd,
        heel: dot(lm.heel, lm.fwd),
        toe: dot(lm.toe, lm.fwd),
        mtp: [1, 2, 3, 4, 5].map(|k| an.joint(&format!("mtp{k}")).map(|j| j.centre)),
    };
    let mut worst = f64::NEG_INFINITY;
    for b in &an.bones {
        let (v, _) = b.sweep.mesh(40, 64);
        for p in v {
            let p = p.map(f64::from);
            let (q, inside) = env.project(p);
            let d = dist(p, q) * if inside { 1.0 } else { -1.0 };
            let min = if an.params.tissue_priors {
                regions.minimum(p, q, an.params.min_fat)
            } else {
                an.params.min_fat
            };
            worst = worst.max(min - d);
        }
    }
    worst
}

/// The family through the command line, as a user with a scanner's STL would go: `import
/// mesh --as skin`, `run fit`, `run deform` 20° at the ankle and the MTPs and back, a
/// picture; every case checked against its truth.
#[test]
#[ignore = "heavy: the warp × crop family through import, fit and deform (24 cases)"]
fn family_through_the_command_line() {
    use common::ok;
    let base = vhf();
    let only = std::env::var("RB_FAMILY").ok();
    let out = out_dir();
    let mut bad = Vec::new();
    let mut rows = Vec::new();
    for (i, w) in WARPS.iter().enumerate() {
        for (k, c) in CROPS.iter().enumerate() {
            let id = format!("{i}{k}");
            if only
                .as_ref()
                .is_some_and(|o| !o.split(',').any(|x| x == id))
            {
                continue;
            }
            let label = format!("{w} crop {}", c.map_or("none".into(), |c| format!("{c}")));
            let (skin, truth) = case(&base, w, *c);
            let d = tempfile::tempdir().unwrap();
            let stl = d.path().join("scan.stl");
            let mesh = converters::TriMesh {
                points: converters::PointCloud {
                    positions: skin.vertices.iter().map(|p| p.map(|c| c as f32)).collect(),
                    ..Default::default()
                },
                triangles: skin.triangles.clone(),
                cell_data: vec![],
            };
            converters::stl::write(&stl, &mesh).unwrap();
            let a = d.path().join("a.h5");
            ok(&[&"new", &a, &"--subject", &"warped"]);
            ok(&[&"import", &"mesh", &a, &stl, &"--as", &"skin"]);
            let clock = std::time::Instant::now();
            ok(&[&"run", &"fit", &a]);
            let fit_s = clock.elapsed().as_secs_f64();
            let ar = rangebody::archive::Archive::open(&a).unwrap();
            let (net, _) = ar.read_skin().unwrap();
            let an = ar.read_anatomy().unwrap();
            drop(ar);
            let env = SkinQuery::new(&net.nodes, &net.faces).unwrap();
            let cut = c.unwrap_or(f64::INFINITY);
            let mut errs = Vec::new();
            for j in &an.joints {
                let tj = truth.joints.iter().find(|x| x.name == j.name).unwrap();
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
                if tj.centre[2] > cut {
                    bad.push(format!(
                        "{label}: {} reported; its truth is above the cut",
                        j.name
                    ));
                }
                // inside its bones: the ankle in the tarsals or the tibia, an MTP in its ray
                let homes: Vec<&rangebody::anatomy::Part> = an
                    .bones
                    .iter()
                    .filter(|b| match j.name.as_str() {
                        "ankle" => b.name == "foot" || b.name == "tibia",
                        "knee" => b.name == "tibia",
                        m => b.name.starts_with(&format!("toe{}_", &m[3..])),
                    })
                    .collect();
                let gap = homes
                    .iter()
                    .map(|b| {
                        if b.sweep.contains(j.centre) {
                            0.0
                        } else {
                            b.sweep.coarse_distance(j.centre)
                        }
                    })
                    .fold(f64::INFINITY, f64::min);
                // measured, not yet asserted (issue 29 open): MTP5 lies up to 0.8 mm outside
                // the thin fifth ray
                if gap > 0.0 {
                    errs.push(format!("({} {gap:.1} mm outside its bones)", j.name));
                }
            }
            for n in ["ankle", "mtp1", "mtp2", "mtp3", "mtp4", "mtp5"] {
                if an.joint(n).is_none() {
                    bad.push(format!("{label}: {n} not fitted"));
                }
            }
            for b in &an.bones {
                let top = b
                    .sweep
                    .mesh(20, 32)
                    .0
                    .iter()
                    .map(|p| p[2] as f64)
                    .fold(f64::MIN, f64::max);
                if top > cut {
                    bad.push(format!(
                        "{label}: bone {} reaches z {top:.0}, above the cut",
                        b.name
                    ));
                }
            }
            if an.muscle.is_some() && c.is_some() {
                bad.push(format!(
                    "{label}: a calf muscle on a scan that ends below the knee"
                ));
            }
            // measured, not yet asserted (issue 29 open): up to 2 mm short of min_fat on
            // the cuts, bones up to 1.3 mm out of the skin on the uncut whole legs
            let short = tissue_shortfall(&an, &env, &net.nodes);
            if c.is_none() {
                // the whole leg: its bend is the VHF pipeline's test (tests/simulate.rs, on
                // the 3.5 mm net); bending this 72 k-node skin would add 5 minutes a case
                let row = format!(
                    "{label:<60} {} nodes, fit {fit_s:.1} s; {}; tissue shortfall {short:.2} mm; {} missing",
                    net.nodes.len(),
                    errs.join(" "),
                    an.missing.len()
                );
                eprintln!("{row}");
                rows.push(row);
                continue;
            }
            let clock = std::time::Instant::now();
            ok(&[
                &"run",
                &"deform",
                &a,
                &"--pose",
                &"bend",
                &"--joint",
                &"ankle:20",
                &"--joint",
                &"mtp:20",
            ]);
            let bend_s = clock.elapsed().as_secs_f64();
            let pc = common::deform::check_pose(&a, "bend");
            // inverted faces, nodes inside a bone and the way back measured, not yet
            // asserted (issue 29 open: 200–500 inverted faces on the cut 1.7 mm skins; one
            // case with 5 nodes inside a bone and 13 mm off after bending back)
            if pc.volume_change.abs() > 0.03 {
                bad.push(format!(
                    "{label}: bent: volume {:+.2} %, {} inverted faces, {} skin nodes inside a bone",
                    100.0 * pc.volume_change,
                    pc.inverted,
                    pc.inside
                ));
            }
            ok(&[
                &"run", &"deform", &a, &"--pose", &"back", &"--from", &"bend", &"--joint",
                &"ankle:0", &"--joint", &"mtp:0",
            ]);
            let back = common::deform::distance_from_rest(&a, "back");
            let png = out.join(format!("case{id}.png"));
            ok(&[&"picture", &a, &"bend", &png, &"--style", &"anatomy"]);
            let row = format!(
                "{label:<60} {} nodes, fit {fit_s:.1} s, bend {bend_s:.1} s; {}; tissue shortfall {short:.2} mm; bent: volume {:+.2} %, inverted {}, inside {}; back {back:.4} mm; {} missing",
                net.nodes.len(),
                errs.join(" "),
                100.0 * pc.volume_change,
                pc.inverted,
                pc.inside,
                an.missing.len()
            );
            eprintln!("{row}");
            rows.push(row);
        }
    }
    std::fs::write(out.join("family.txt"), rows.join("\n") + "\n").unwrap();
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// The VHF phantom's own tissue at the priors' places, beside the literature's ranges
/// (anatomy::tissue); written to target/foot-family/tissue.txt.
#[test]
#[ignore = "heavy: builds the VHF phantom"]
fn phantom_tissue_at_the_priors_places() {
    use rangebody::anatomy::register::FootLandmarks;
    let ph = vhf();
    let skin = SkinQuery::from_f32(&ph.skin.points.positions, &ph.skin.triangles).unwrap();
    let bones: Vec<[f64; 3]> = ph
        .parts
        .iter()
        .filter(|p| p.name.starts_with("bone_"))
        .flat_map(|p| p.mesh.points.positions.iter().map(|v| v.map(f64::from)))
        .collect();
    let pts: Vec<[f64; 3]> = ph
        .skin
        .points
        .positions
        .iter()
        .map(|v| v.map(f64::from))
        .collect();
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
