//! Checks of a stored pose: the properties, measured from the archive.
#![allow(dead_code)]

use rangebody::archive::Archive;
use rangebody::deform::{isometry, posed_anatomy, Pose};

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[derive(Debug, Clone, Default)]
pub struct PoseChecks {
    /// Nodes on a moved bone with short fat, away from other parts: their largest distance
    /// from the rigid motion of their rest position, and how many.
    pub follow_max: f64,
    pub follow_n: usize,
    /// Nodes far from every moved part: their largest displacement, and how many.
    pub far_max: f64,
    pub far_n: usize,
    pub volume_change: f64,
    pub inverted: usize,
    /// Skin nodes inside a posed bone (and how many were at rest).
    pub inside: usize,
    pub inside_rest: usize,
}

/// Measures pose `name` of archive `a` (see [`PoseChecks`]); prints what it measured.
pub fn check_pose(a: &std::path::Path, name: &str) -> PoseChecks {
    let ar = Archive::open(a).unwrap();
    let (net, skin) = ar.read_skin().unwrap();
    let an = ar.read_anatomy().unwrap();
    let pose: Pose = ar.read_pose(name).unwrap();
    let body = rangebody::deform::Body::new(&net, &skin, &an, &pose.params).unwrap();
    let rest = &net.nodes;
    let last = pose.last();
    let n = rest.len();
    // each node's part: the bone (or muscle) its fat holds to
    let nb = an.bones.len();
    let mut part = vec![usize::MAX; n];
    let mut fat_len = vec![f64::INFINITY; n];
    for (f, &node) in an.fat.node.iter().enumerate() {
        part[node as usize] = an.fat.part[f] as usize;
        fat_len[node as usize] = an.fat.rest[f];
    }
    let moved: Vec<bool> = last
        .bones
        .iter()
        .map(|t| {
            let iso = isometry(t);
            iso.rotation.angle() > 1e-9 || iso.translation.vector.norm() > 1e-9
        })
        .collect();
    // each node's motion group: the joint its part turns with (calf and groove: the knee)
    let group: Vec<String> = part
        .iter()
        .map(|&p| {
            if p < nb {
                an.bones[p].joint.clone().unwrap_or_default()
            } else {
                "knee".into()
            }
        })
        .collect();
    let moved_group: Vec<bool> = (0..n)
        .map(|i| part[i] < nb && moved[part[i]] || part[i] >= nb && last.calf != [1.0; 3])
        .collect();
    // distance (at rest) from each node to the nearest node that moves with another joint
    let boundary: Vec<f64> = {
        use rayon::prelude::*;
        (0..n)
            .into_par_iter()
            .map(|i| {
                (0..n)
                    .filter(|&j| group[j] != group[i])
                    .map(|j| dist(rest[i], rest[j]))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect()
    };
    // and from each node to the nearest node whose part moved
    let to_moved: Vec<f64> = {
        use rayon::prelude::*;
        (0..n)
            .into_par_iter()
            .map(|i| {
                (0..n)
                    .filter(|&j| moved_group[j])
                    .map(|j| dist(rest[i], rest[j]))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect()
    };
    let mut out = PoseChecks::default();
    let mut rows: Vec<(f64, f64, f64)> = Vec::new();
    for i in 0..n {
        let p = part[i];
        if p < nb && moved[p] {
            let t = isometry(&last.bones[p]);
            let q = t * nalgebra::Point3::from(rest[i]);
            let d = dist([q.x, q.y, q.z], last.nodes[i]);
            rows.push((fat_len[i], boundary[i], d));
        }
    }
    for (lmax, bmin) in [
        (3.0, 0.0),
        (3.0, 5.0),
        (3.0, 10.0),
        (4.0, 10.0),
        (5.0, 10.0),
        (3.0, 20.0),
    ] {
        let sel: Vec<f64> = rows
            .iter()
            .filter(|r| r.0 <= lmax && r.1 >= bmin)
            .map(|r| r.2)
            .collect();
        let mx = sel.iter().copied().fold(0.0, f64::max);
        eprintln!("follow: fat ≤ {lmax} mm, ≥ {bmin} mm from another joint's nodes: {} nodes, max {mx:.3} mm", sel.len());
    }
    for dmin in [10.0, 20.0, 30.0, 50.0] {
        let sel: Vec<f64> = (0..n)
            .filter(|&i| !moved_group[i] && to_moved[i] >= dmin)
            .map(|i| dist(rest[i], last.nodes[i]))
            .collect();
        let mx = sel.iter().copied().fold(0.0, f64::max);
        eprintln!(
            "far: ≥ {dmin} mm from a moved part's nodes: {} nodes, max {mx:.3} mm",
            sel.len()
        );
    }
    let v0 = rangebody::deform::volume(rest, &net.faces);
    let v1 = rangebody::deform::volume(&last.nodes, &net.faces);
    out.volume_change = v1 / v0 - 1.0;
    let rot = body.node_rotations(last);
    out.inverted = rangebody::deform::inverted_faces(rest, &last.nodes, &net.faces, &rot);
    // where the inverted faces are: their nearest joint
    let posed = posed_anatomy(&an, last).unwrap();
    let mut near: std::collections::BTreeMap<String, usize> = Default::default();
    for f in &net.faces {
        let nrm = |x: &[[f64; 3]]| {
            let (a, b, c) = (x[f[0] as usize], x[f[1] as usize], x[f[2] as usize]);
            let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            nalgebra::Vector3::new(
                u[1] * v[2] - u[2] * v[1],
                u[2] * v[0] - u[0] * v[2],
                u[0] * v[1] - u[1] * v[0],
            )
        };
        let r = rot[f[0] as usize] * nrm(rest);
        if r.dot(&nrm(&last.nodes)) < 0.0 {
            let c = last.nodes[f[0] as usize];
            let j = posed
                .joints
                .iter()
                .min_by(|a, b| dist(a.centre, c).total_cmp(&dist(b.centre, c)))
                .unwrap();
            *near
                .entry(format!("{} ({})", j.name, group[f[0] as usize]))
                .or_default() += 1;
        }
    }
    eprintln!("inverted faces by nearest joint: {near:?}");
    let inside = |x: &[[f64; 3]], bones: &[rangebody::anatomy::Part]| -> usize {
        use rayon::prelude::*;
        x.par_iter()
            .filter(|&&q| {
                bones
                    .iter()
                    .any(|b| b.sweep.coarse_distance(q) < 5.0 && b.sweep.contains(q))
            })
            .count()
    };
    out.inside = inside(&last.nodes, &posed.bones);
    for (i, &q) in last.nodes.iter().enumerate() {
        for b in &posed.bones {
            if b.sweep.coarse_distance(q) < 5.0 && b.sweep.contains(q) {
                eprintln!(
                    "inside {}: node {i} {:.2} mm deep, fat {:.2} mm on {}, moved {:.2} mm",
                    b.name,
                    b.sweep.coarse_distance(q),
                    fat_len[i],
                    if part[i] < nb {
                        an.bones[part[i]].name.as_str()
                    } else {
                        "muscle"
                    },
                    dist(rest[i], q)
                );
            }
        }
    }
    out.inside_rest = inside(rest, &an.bones);
    eprintln!("{out:?}");
    out
}
