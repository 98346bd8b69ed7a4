//! The Visible Human phantom: a closed, manifold skin enclosing every bone and muscle.

mod common;
use parry3d::query::PointQuery;
use rangebody::geometry::{edge_sharing, is_closed_manifold, volume};
use rangebody::phantom::{vhf, PhantomParams};

#[test]
fn vhf_skin_is_closed_manifold_and_encloses_the_anatomy() {
    let t = std::time::Instant::now();
    let ph = vhf(
        &common::data().join("vhf-lower-limb"),
        &PhantomParams::default(),
    )
    .unwrap();
    let skin = &ph.skin;
    let (two, other) = edge_sharing(&skin.triangles);
    eprintln!(
        "skin: {} vertices, {} triangles, volume {:.0} cm³, built in {:.1} s; edges: {two} shared by 2, {other} otherwise",
        skin.points.positions.len(),
        skin.triangles.len(),
        volume(&skin.points.positions, &skin.triangles) / 1000.0,
        t.elapsed().as_secs_f64()
    );
    assert_eq!(other, 0);
    assert!(is_closed_manifold(&skin.triangles));
    let nc = rangebody::geometry::components(skin.points.positions.len(), &skin.triangles);
    eprintln!("components: {nc}");
    assert_eq!(nc, 1, "one skin");
    assert!(
        volume(&skin.points.positions, &skin.triangles) > 0.0,
        "outward orientation"
    );
    let min_depth = thinnest_tissue(&ph);
    eprintln!("thinnest tissue over any bone or muscle vertex: {min_depth:.2} mm");
    assert!(min_depth >= 1.0, "tissue only {min_depth} mm thick");
    let zmin = skin
        .points
        .positions
        .iter()
        .map(|p| p[2])
        .fold(f32::MAX, f32::min);
    assert!(zmin.abs() < 1e-3, "stands on the floor");
    assert_eq!(
        ph.joints
            .iter()
            .map(|j| j.name.as_str())
            .collect::<Vec<_>>(),
        ["knee", "ankle", "mtp1", "mtp2", "mtp3", "mtp4", "mtp5"]
    );
    mtp_joints_sit_in_the_metatarsal_heads(&ph);
    toes_are_separated(&ph);
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Each MTP centre lies inside the bone, in its metatarsal head: in medio-lateral order
/// along the ankle axis, 8–25 mm apart, 20–80 mm behind its toe's tip, with a
/// horizontal axis perpendicular to its ray.
fn mtp_joints_sit_in_the_metatarsal_heads(ph: &rangebody::phantom::Phantom) {
    let joint = |n: &str| ph.joints.iter().find(|j| j.name == n).unwrap();
    let bone = &ph
        .parts
        .iter()
        .find(|p| p.name == "bone_phalanges")
        .unwrap()
        .mesh;
    let scene = scene_of(bone);
    let ankle = joint("ankle");
    let mut last = f64::MIN;
    for k in 1..=5 {
        let j = joint(&format!("mtp{k}"));
        let tip = ph
            .landmarks
            .iter()
            .find(|l| l.0 == format!("toe{k}"))
            .unwrap()
            .1;
        let q =
            parry3d::math::Vector::new(j.centre[0] as f32, j.centre[1] as f32, j.centre[2] as f32);
        let proj = scene.mesh().project_local_point(q, true);
        let depth = (proj.point - q).length();
        let ml = dot(sub(j.centre, ankle.centre), ankle.axis);
        let toe = dot(sub(tip, j.centre), sub(tip, j.centre)).sqrt();
        let ray = sub(tip, j.centre);
        let perp = dot(ray, j.axis) / toe;
        eprintln!(
            "mtp{k}: {:.1?} depth in bone {depth:.1} mm, medio-lateral {ml:.1} mm, toe {toe:.1} mm, axis·z {:.3}, axis·toe {perp:.2}",
            j.centre, j.axis[2]
        );
        assert!(proj.is_inside && depth > 3.0, "mtp{k} not inside its head");
        if k > 1 {
            assert!(
                ml - last > 8.0 && ml - last < 25.0,
                "mtp{k} spacing {}",
                ml - last
            );
        }
        last = ml;
        assert!(toe > 20.0 && toe < 80.0, "toe{k} {toe} mm long");
        assert!(j.axis[2].abs() < 1e-9 && perp.abs() < 0.5);
    }
}

/// Neighbouring toes have a cleft between them: along each toe (from 50 to 90 % of the
/// way from its MTP centre to its tip), the segment to the same point of the next toe
/// leaves the skin. Asserts at least 60 % of the positions for every pair and 85 % on
/// average.
fn toes_are_separated(ph: &rangebody::phantom::Phantom) {
    let skin = &ph.skin;
    let scene = scene_of(skin);
    let along = |k: usize, t: f64| {
        let j = ph
            .joints
            .iter()
            .find(|j| j.name == format!("mtp{k}"))
            .unwrap()
            .centre;
        let tip = ph
            .landmarks
            .iter()
            .find(|l| l.0 == format!("toe{k}"))
            .unwrap()
            .1;
        [0, 1, 2].map(|a| j[a] + t * (tip[a] - j[a]))
    };
    let mut total = 0.0;
    for k in 1..5 {
        let ts: Vec<f64> = (0..=20).map(|i| 0.5 + 0.4 * i as f64 / 20.0).collect();
        let open = ts
            .iter()
            .filter(|&&t| {
                let (a, b) = (along(k, t), along(k + 1, t));
                (1..100).any(|s| {
                    let u = s as f64 / 100.0;
                    let q = [0, 1, 2].map(|c| (a[c] + u * (b[c] - a[c])) as f32);
                    !scene
                        .mesh()
                        .project_local_point(parry3d::math::Vector::new(q[0], q[1], q[2]), true)
                        .is_inside
                })
            })
            .count() as f64
            / ts.len() as f64;
        eprintln!(
            "toes {k}–{}: cleft at {:.0} % of the positions",
            k + 1,
            100.0 * open
        );
        assert!(open >= 0.6, "toes {k} and {} joined", k + 1);
        total += open / 4.0;
    }
    assert!(
        total >= 0.85,
        "toes separated at {:.0} % only",
        100.0 * total
    );
}

#[test]
fn analytic_phantom_is_small_closed_and_manifold() {
    let ph = rangebody::phantom::analytic(10.0);
    let s = &ph.skin;
    eprintln!(
        "analytic: {} triangles, volume {:.0} cm³",
        s.triangles.len(),
        volume(&s.points.positions, &s.triangles) / 1000.0
    );
    assert!(is_closed_manifold(&s.triangles));
    assert_eq!(
        rangebody::geometry::components(s.points.positions.len(), &s.triangles),
        1
    );
    assert!(s.triangles.len() < 20_000);
    let v = volume(&s.points.positions, &s.triangles);
    assert!(v > 1.0e6 && v < 5.0e6, "volume {v} mm³");
    // built from generalized cylinders: 14 bones and the calf, each a closed tube
    assert_eq!(ph.parts.len(), 15);
    for p in &ph.parts {
        assert!(is_closed_manifold(&p.mesh.triangles), "{}", p.name);
        assert!(volume(&p.mesh.points.positions, &p.mesh.triangles) > 0.0);
    }
    let min_depth = thinnest_tissue(&ph);
    eprintln!("analytic: thinnest tissue {min_depth:.2} mm");
    assert!(min_depth >= 1.0, "tissue only {min_depth} mm thick");
    let names: Vec<&str> = ph.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(
        names,
        ["knee", "ankle", "mtp1", "mtp2", "mtp3", "mtp4", "mtp5"]
    );
    // each MTP joint sits at the head of its metatarsal
    for i in 1..=5 {
        let j = &ph.joints[1 + i];
        let mt = &ph
            .parts
            .iter()
            .find(|p| p.name == format!("bone_metatarsal{i}"))
            .unwrap()
            .mesh;
        let near = mt
            .points
            .positions
            .iter()
            .map(|v| {
                (0..3)
                    .map(|k| (v[k] as f64 - j.centre[k]).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .fold(f64::MAX, f64::min);
        assert!(near < 10.0, "mtp{i} {near} mm from its metatarsal");
    }
}

/// The stood foot rests on its heel and its ball, and the tissue under them is what the
/// fit's priors ask for (anatomy::tissue): the heel pad and the pads under the metatarsal
/// heads at least their minima, the dorsum and the malleoli in 2–5 mm.
#[test]
fn vhf_foot_stands_on_heel_and_ball_on_its_pads() {
    use rangebody::anatomy::tissue::{at_landmarks, Priors};
    let ph = vhf(
        &common::data().join("vhf-lower-limb"),
        &PhantomParams::default(),
    )
    .unwrap();
    let joint = |n: &str| ph.joints.iter().find(|j| j.name == n).map(|j| j.centre);
    let mtp = [1, 2, 3, 4, 5].map(|k| joint(&format!("mtp{k}")));
    let (skin, bones) = common::skin_and_bone_points(&ph);
    // the foot's axis: from the calcaneus's lowest point to the MTP joints' mean
    let calc = ph
        .parts
        .iter()
        .find(|p| p.name == "bone_calcaneus")
        .unwrap();
    let heel_bone = calc
        .mesh
        .points
        .positions
        .iter()
        .min_by(|a, b| a[2].total_cmp(&b[2]))
        .unwrap()
        .map(f64::from);
    let ball = [0, 1, 2].map(|a| mtp.iter().map(|m| m.unwrap()[a]).sum::<f64>() / 5.0);
    let horiz = |p: [f64; 3], q: [f64; 3]| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
    let lowest = |c: [f64; 3], r: f64| {
        skin.iter()
            .filter(|p| horiz(**p, c) < r)
            .map(|p| p[2])
            .fold(f64::MAX, f64::min)
    };
    let (under_heel, under_ball) = (lowest(heel_bone, 20.0), lowest(ball, 30.0));
    eprintln!(
        "dorsiflexion {:.1}°; lowest skin under the heel {under_heel:.2} mm, under the ball {under_ball:.2} mm",
        ph.dorsiflexion.to_degrees()
    );
    assert!(
        under_heel < 1.0 && under_ball < 1.0,
        "stands on heel and ball"
    );
    assert!(
        ph.dorsiflexion.abs() > 10f64.to_radians() && ph.dorsiflexion.abs() < 45f64.to_radians()
    );
    let fwd = {
        let d = [ball[0] - heel_bone[0], ball[1] - heel_bone[1], 0.0];
        let l = (d[0] * d[0] + d[1] * d[1]).sqrt();
        d.map(|v| v / l)
    };
    let along = |p: &[f64; 3]| p[0] * fwd[0] + p[1] * fwd[1];
    let heel = skin.iter().map(along).fold(f64::MAX, f64::min);
    let toe = skin
        .iter()
        .filter(|p| p[2] < 40.0)
        .map(along)
        .fold(f64::MIN, f64::max);
    let query =
        rangebody::anatomy::SkinQuery::from_f32(&ph.skin.points.positions, &ph.skin.triangles)
            .unwrap();
    let t = at_landmarks(&query, &bones, joint("ankle"), &mtp, fwd, heel, toe);
    eprintln!("{t:?}");
    let pri = Priors::default();
    let get = |n: &str| t.iter().find(|(m, _)| m == n).map(|x| x.1).unwrap();
    assert!((pri.heel..=26.0).contains(&get("heel pad")), "{t:?}");
    for k in 0..5 {
        assert!(get(&format!("MTH{}", k + 1)) >= pri.mth[k], "{t:?}");
    }
    for (n, v) in &t {
        if n.starts_with("dorsum") || n.starts_with("malleolus") {
            assert!((2.0..=5.0).contains(v), "{n}: {v:.1} mm; {t:?}");
        }
    }
}

/// The thinnest tissue (mm) over any part vertex; panics if a vertex is outside the skin.
fn thinnest_tissue(ph: &rangebody::phantom::Phantom) -> f64 {
    let skin = &ph.skin;
    let scene = scene_of(skin);
    let mut min_depth = f64::MAX;
    let mut outside = Vec::new();
    for part in &ph.parts {
        let mut thinnest = f64::MAX;
        for v in part.mesh.points.positions.iter().step_by(7) {
            let q = parry3d::math::Vector::new(v[0], v[1], v[2]);
            let proj = scene.mesh().project_local_point(q, true);
            let d = (proj.point - q).length() as f64;
            if !proj.is_inside {
                outside.push((part.name.clone(), d));
            }
            min_depth = min_depth.min(d);
            thinnest = thinnest.min(d);
        }
        eprintln!("  {}: tissue ≥ {thinnest:.2} mm", part.name);
    }
    for (n, d) in outside.iter().take(10) {
        eprintln!("outside: {n} by {d:.3} mm");
    }
    assert!(
        outside.is_empty(),
        "{} vertices outside the skin",
        outside.len()
    );
    min_depth
}

/// A point-query scene of a mesh (inside tests and distances).
fn scene_of(m: &converters::TriMesh) -> rangebody::capture::simulate::Scene {
    rangebody::capture::simulate::Scene::from_mesh(&m.points.positions, &m.triangles, None).unwrap()
}
