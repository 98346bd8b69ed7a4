//! Checks of a fitted anatomy against a phantom's truth (which the fit never sees).
#![allow(dead_code)]

use parry3d::query::PointQuery;
use rangebody::anatomy::{fit, FitParams, Template};

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The principal axis of a point set (unit).
fn principal_axis(p: &[[f64; 3]]) -> [f64; 3] {
    let n = p.len() as f64;
    let c = [0, 1, 2].map(|k| p.iter().map(|q| q[k]).sum::<f64>() / n);
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    for q in p {
        let d = nalgebra::Vector3::new(q[0] - c[0], q[1] - c[1], q[2] - c[2]);
        m += d * d.transpose();
    }
    let e = m.symmetric_eigen();
    let i = e.eigenvalues.imax();
    let v = e.eigenvectors.column(i);
    [v[0], v[1], v[2]]
}

fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    let d = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]).abs()
        / ((a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
            * (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt());
    d.min(1.0).acos().to_degrees()
}

/// Fits the template to the archive's skin net and checks it against its truth; returns
/// the anatomy.
pub fn anatomy_against_truth(a: &std::path::Path) -> rangebody::anatomy::Anatomy {
    let ar = rangebody::archive::Archive::open(a).unwrap();
    let (net, _) = ar.read_skin().unwrap();
    let fused = ar.read_fusion().unwrap();
    let (ev, et) = rangebody::fuse::surface_mesh(&fused);
    let envelope = rangebody::anatomy::SkinQuery::from_f32(&ev, &et).unwrap();
    let truth_joints = ar.read_truth_joints().unwrap();
    let skin = ar.read_truth_mesh("skin").unwrap();
    let tibia = ar.read_truth_mesh("bone_tibia").unwrap();
    let calf_truth: f64 = [
        "muscle_gastrocnemiusmedial",
        "muscle_gastrocnemiuslateral",
        "muscle_soleus",
    ]
    .iter()
    .map(|n| {
        let m = ar.read_truth_mesh(n).unwrap();
        rangebody::geometry::volume(&m.points.positions, &m.triangles).abs()
    })
    .sum();
    let stored = ar.read_anatomy().ok();
    drop(ar);
    let t = Template::load("vhf").unwrap();
    let clock = std::time::Instant::now();
    // the archive's fit (`run fit`), read back; else fitted here
    let an =
        stored.unwrap_or_else(|| fit(&net.nodes, &envelope, &t, &FitParams::default()).unwrap());
    eprintln!(
        "fit: {:.2} s for {} skin nodes",
        clock.elapsed().as_secs_f64(),
        net.nodes.len()
    );
    // joints against the truth
    for (name, limit) in [
        ("ankle", 4.0),
        ("knee", 8.0),
        ("mtp1", 6.0),
        ("mtp2", 6.0),
        ("mtp3", 6.0),
        ("mtp4", 6.0),
        ("mtp5", 6.0),
    ] {
        let tj = truth_joints.iter().find(|j| j.name == name).unwrap();
        let fj = an.joint(name).unwrap();
        let e = dist(tj.centre, fj.centre);
        eprintln!("joint {name}: {e:.2} mm from the truth (limit {limit})");
        assert!(e <= limit, "{name} {e} mm");
    }
    // the tibia's axis against the true tibia's principal axis
    let tb = &an.bones.iter().find(|b| b.name == "tibia").unwrap().sweep;
    let len = tb.length();
    let fitted_axis = {
        let (p, q) = (tb.axis.point(0.0), tb.axis.point(len));
        [q[0] - p[0], q[1] - p[1], q[2] - p[2]]
    };
    let tv: Vec<[f64; 3]> = tibia
        .points
        .positions
        .iter()
        .map(|p| p.map(|c| c as f64))
        .collect();
    let ang = angle_deg(fitted_axis, principal_axis(&tv));
    eprintln!("tibia axis: {ang:.2}° from the true tibia's");
    assert!(ang <= 3.0, "tibia axis {ang}°");
    // every bone inside the true skin
    let scene = rangebody::capture::simulate::Scene::from_mesh(
        &skin.points.positions,
        &skin.triangles,
        None,
    )
    .unwrap();
    // the measured surface points, by 2 mm cell: a true skin point with none within 2 mm
    // was not seen (a toe cleft or the valley between two toes, which the fusion bridges)
    let cell = |p: [f32; 3]| p.map(|c| (c / 2.0).floor() as i32);
    let mut seen: std::collections::HashMap<[i32; 3], Vec<[f32; 3]>> = Default::default();
    for sp in &fused.surface {
        seen.entry(cell(sp.point)).or_default().push(sp.point);
    }
    let observed = |p: [f32; 3]| {
        let c = cell(p);
        (-1..=1).any(|dx| {
            (-1..=1).any(|dy| {
                (-1..=1).any(|dz| {
                    seen.get(&[c[0] + dx, c[1] + dy, c[2] + dz])
                        .is_some_and(|v| {
                            v.iter()
                                .any(|q| (0..3).map(|k| (q[k] - p[k]).powi(2)).sum::<f32>() < 4.0)
                        })
                })
            })
        })
    };
    let (mut outside, mut unseen, mut unseen_worst) = (0, 0, 0f32);
    let mut total = 0;
    for b in &an.bones {
        let (v, _) = b.sweep.mesh(60, 64);
        let mut out_b = 0;
        let mut worst: f32 = 0.0;
        for p in &v {
            let q = parry3d::math::Vector::new(p[0], p[1], p[2]);
            total += 1;
            let pr = scene.mesh().project_local_point(q, false);
            if !pr.is_inside {
                let d = (pr.point - q).length();
                if observed([pr.point.x, pr.point.y, pr.point.z]) {
                    outside += 1;
                    out_b += 1;
                    worst = worst.max(d);
                } else {
                    unseen += 1;
                    unseen_worst = unseen_worst.max(d);
                }
            }
        }
        if out_b > 0 {
            eprintln!(
                "  {}: {out_b} vertices outside, up to {worst:.2} mm",
                b.name
            );
        }
    }
    eprintln!(
        "bones: {outside} of {total} mesh vertices outside the true skin where it was measured; \
         {unseen} outside where no camera saw it (a toe cleft the fusion bridged), up to {unseen_worst:.2} mm"
    );
    assert_eq!(outside, 0);
    assert!(
        unseen_worst <= 2.0,
        "{unseen_worst} mm outside an unseen cleft"
    );
    // the calf's volume against the true gastrocnemius + soleus
    let m = an.muscle.as_ref().expect("a calf");
    let (mv, mt) = m.part.sweep.mesh(120, 64);
    let vol = rangebody::geometry::volume(&mv, &mt);
    eprintln!(
        "calf: {vol:.0} mm³ against the true gastrocnemius + soleus {calf_truth:.0} mm³ ({:+.1} %)",
        100.0 * (vol / calf_truth - 1.0)
    );
    assert!(
        (vol / calf_truth - 1.0).abs() <= 0.25,
        "calf volume {vol} vs {calf_truth}"
    );
    check_fat(&an, &net.nodes);
    an
}

/// One fat spring per skin node, anchored on its surface, as long as the true nearest
/// distance to the union of bones, muscle and groove (brute force over dense meshes of
/// them, points buried in another solid left out) on a sample of nodes.
fn check_fat(an: &rangebody::anatomy::Anatomy, nodes: &[[f64; 3]]) {
    let fat = &an.fat;
    assert_eq!(fat.node.len(), nodes.len());
    assert!(fat.node.iter().enumerate().all(|(i, &n)| n as usize == i));
    let surf = an.surfaces();
    // each anchor against a dense mesh of its surface (0.25 mm rings, 256 angles: chord
    // error < 0.01 mm), by point-to-triangle projection
    let meshes: Vec<parry3d::shape::TriMesh> = surf
        .iter()
        .map(|(_, s)| {
            let (v, t) = s.mesh((s.length() / 0.25).ceil() as usize + 2, 256);
            parry3d::shape::TriMesh::new(
                v.iter()
                    .map(|p| parry3d::math::Vector::new(p[0], p[1], p[2]))
                    .collect(),
                t,
            )
            .unwrap()
        })
        .collect();
    let mut worst_anchor: f64 = 0.0;
    let mut fine: std::collections::HashMap<usize, parry3d::shape::TriMesh> = Default::default();
    for i in (0..nodes.len()).step_by(7) {
        let a = fat.anchor[i];
        let q = parry3d::math::Vector::new(a[0] as f32, a[1] as f32, a[2] as f32);
        let pr = meshes[fat.part[i] as usize].project_local_point(q, false);
        let mut off = (pr.point - q).length() as f64;
        if off > 0.02 {
            // a finer mesh of that surface (0.1 mm rings, 1024 angles), by triangles
            let m = fine.entry(fat.part[i] as usize).or_insert_with(|| {
                let (_, sw) = surf[fat.part[i] as usize];
                let (v, t) = sw.mesh((sw.length() / 0.1).ceil() as usize + 2, 1024);
                parry3d::shape::TriMesh::new(
                    v.iter()
                        .map(|p| parry3d::math::Vector::new(p[0], p[1], p[2]))
                        .collect(),
                    t,
                )
                .unwrap()
            });
            off = off.min((m.project_local_point(q, false).point - q).length() as f64);
        }
        worst_anchor = worst_anchor.max(off);
    }
    eprintln!("fat: anchors at most {worst_anchor:.4} mm off their surfaces");
    assert!(
        worst_anchor <= 0.05,
        "fat anchor {worst_anchor} mm off its surface"
    );
    // the dense union surface
    let mut dense: Vec<[f64; 3]> = Vec::new();
    for (i, (_, s)) in surf.iter().enumerate() {
        let rings = (s.length() / 0.5).ceil() as usize + 2;
        let (v, _) = s.mesh(rings, 128);
        let mut pts: Vec<[f64; 3]> = v.iter().map(|p| p.map(|c| c as f64)).collect();
        // the flat end caps' interiors too (the mesh has only their rims and centres)
        for se in [0.0, s.length()] {
            let (o, _, n, b) = s.frame(se);
            for j in 0..128 {
                let phi = 2.0 * std::f64::consts::PI * j as f64 / 128.0;
                let r = s.radius(se, phi);
                for f in 1..24 {
                    let rr = r * f as f64 / 24.0;
                    pts.push([0, 1, 2].map(|k| o[k] + rr * (phi.cos() * n[k] + phi.sin() * b[k])));
                }
            }
        }
        // left out: points strictly inside another solid (not on its boundary)
        for q in pts {
            let buried = surf
                .iter()
                .enumerate()
                .any(|(k, (_, o))| k != i && o.coarse_distance(q) > 0.05 && o.contains(q));
            if !buried {
                dense.push(q);
            }
        }
    }
    let mut worst_len: f64 = 0.0;
    let step = (nodes.len() / 150).max(1);
    for i in (0..nodes.len()).step_by(step) {
        let q = nodes[i];
        let brute = dense
            .iter()
            .map(|p| dist(*p, q))
            .fold(f64::INFINITY, f64::min);
        if (brute - fat.rest[i]).abs() > 0.5 {
            eprintln!(
                "  node {i} {q:?}: spring {:.2} mm to {} at {:?}, brute {brute:.2}",
                fat.rest[i], surf[fat.part[i] as usize].0, fat.anchor[i]
            );
        }
        worst_len = worst_len.max((brute - fat.rest[i]).abs());
    }
    let mut rest = fat.rest.clone();
    rest.sort_by(f64::total_cmp);
    eprintln!(
        "fat: {} springs, length median {:.1} mm (range {:.1}..{:.1}); against brute force at most {worst_len:.3} mm apart",
        fat.rest.len(),
        rest[rest.len() / 2],
        rest[0],
        rest[rest.len() - 1]
    );
    assert!(
        worst_len <= 0.5,
        "fat length {worst_len} mm from the brute-force nearest"
    );
}
