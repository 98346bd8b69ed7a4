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
    // distance (at rest) from each node to the nearest node that moves with another
    // joint, and to the nearest node whose part moved (capped at 60 mm)
    let boundary = nearest_within(rest, 60.0, |i, j| group[i] != group[j]);
    let to_moved = nearest_within(rest, 60.0, |_, j| moved_group[j]);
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
    // the criteria: short fat = at most min_fat + 1 mm; away from other parts = outside
    // the blend band; far = twice the band from any moved node
    let short = an.params.min_fat + 1.0;
    let band = pose.params.blend;
    let mut worst: Vec<&(f64, f64, f64)> = rows
        .iter()
        .filter(|r| r.0 <= short && r.1 >= band)
        .collect();
    worst.sort_by(|a, b| b.2.total_cmp(&a.2));
    for r in worst.iter().take(3) {
        eprintln!(
            "follow: {:.3} mm off the rigid motion (fat {:.1} mm, {:.1} mm from another part)",
            r.2, r.0, r.1
        );
    }
    let sel: Vec<f64> = rows
        .iter()
        .filter(|r| r.0 <= short && r.1 >= band)
        .map(|r| r.2)
        .collect();
    out.follow_n = sel.len();
    out.follow_max = sel.iter().copied().fold(0.0, f64::max);
    let far: Vec<f64> = (0..n)
        .filter(|&i| !moved_group[i] && to_moved[i] >= 2.0 * band)
        .map(|i| dist(rest[i], last.nodes[i]))
        .collect();
    out.far_n = far.len();
    out.far_max = far.iter().copied().fold(0.0, f64::max);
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
    if !near.is_empty() {
        eprintln!("inverted faces by nearest joint (group): {near:?}");
    }
    // skin nodes inside a bone
    out.inside = {
        use rayon::prelude::*;
        last.nodes
            .par_iter()
            .filter(|&&q| {
                posed
                    .bones
                    .iter()
                    .any(|b| b.sweep.coarse_distance(q) < 5.0 && b.sweep.contains(q))
            })
            .count()
    };
    eprintln!("{out:?}");
    out
}

/// For each point, the distance to the nearest other point `j` with `keep(i, j)`, if
/// within `r` (else infinity): a grid of `r`-sized cells.
fn nearest_within(x: &[[f64; 3]], r: f64, keep: impl Fn(usize, usize) -> bool + Sync) -> Vec<f64> {
    use rayon::prelude::*;
    let key = |p: [f64; 3]| p.map(|c| (c / r).floor() as i64);
    let mut cells: std::collections::HashMap<[i64; 3], Vec<usize>> = Default::default();
    for (i, &p) in x.iter().enumerate() {
        cells.entry(key(p)).or_default().push(i);
    }
    (0..x.len())
        .into_par_iter()
        .map(|i| {
            let k = key(x[i]);
            let mut best = f64::INFINITY;
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        if let Some(c) = cells.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                            for &j in c {
                                if j != i && keep(i, j) {
                                    best = best.min(dist(x[i], x[j]));
                                }
                            }
                        }
                    }
                }
            }
            if best <= r {
                best
            } else {
                f64::INFINITY
            }
        })
        .collect()
}

/// The properties of a bent pose (see [`PoseChecks`]).
pub fn assert_pose_properties(c: &PoseChecks) {
    assert!(
        c.follow_n >= 100 && c.follow_max <= 0.5,
        "rigid follow: {c:?}"
    );
    assert!(c.far_n >= 100 && c.far_max <= 0.1, "far nodes: {c:?}");
    assert!(c.volume_change.abs() <= 0.03, "volume: {c:?}");
    assert_eq!(c.inverted, 0, "inverted faces: {c:?}");
    assert_eq!(c.inside, 0, "skin nodes inside a bone: {c:?}");
    assert_eq!(c.inside_rest, 0, "skin nodes inside a bone at rest: {c:?}");
}

/// The largest distance between a pose's last step and the rest skin.
pub fn distance_from_rest(a: &std::path::Path, name: &str) -> f64 {
    let ar = Archive::open(a).unwrap();
    let (net, _) = ar.read_skin().unwrap();
    let p = ar.read_pose(name).unwrap();
    p.last()
        .nodes
        .iter()
        .zip(&net.nodes)
        .map(|(x, y)| dist(*x, *y))
        .fold(0.0, f64::max)
}
