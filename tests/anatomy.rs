//! The anatomy fit: the template's bones, joints, calf and fat on a measured skin, checked
//! against the phantom's truth (which the fit never sees). The full simulated pipeline's
//! fit is checked in tests/simulate.rs; here a subject that is not the template.

mod common;

use rangebody::anatomy::{fit, FitParams, SkinQuery, Template};

/// The VHF phantom scaled 0.85× in length (along the foot) and 1.1× in width: the fit
/// keeps every joint inside the skin and in anatomical order.
#[test]
#[ignore = "full suite (cargo test --release -- --include-ignored): the VHF phantom's fit, 50 s"]
fn a_subject_that_is_not_the_template() {
    let ph = rangebody::phantom::vhf(
        &common::data().join("vhf-lower-limb"),
        &rangebody::phantom::PhantomParams::default(),
    )
    .unwrap();
    let joint = |n: &str| ph.joints.iter().find(|j| j.name == n).unwrap().centre;
    let (ankle, mtp1) = (joint("ankle"), joint("mtp1"));
    let f = [mtp1[0] - ankle[0], mtp1[1] - ankle[1], 0.0];
    let l = (f[0] * f[0] + f[1] * f[1]).sqrt();
    let fwd = [f[0] / l, f[1] / l, 0.0];
    let lat = [-fwd[1], fwd[0], 0.0];
    let scale = |p: [f64; 3]| -> [f64; 3] {
        let d = [p[0] - ankle[0], p[1] - ankle[1], p[2]];
        let (a, b) = (d[0] * fwd[0] + d[1] * fwd[1], d[0] * lat[0] + d[1] * lat[1]);
        let (a, b) = (0.85 * a, 1.1 * b);
        [
            ankle[0] + a * fwd[0] + b * lat[0],
            ankle[1] + a * fwd[1] + b * lat[1],
            d[2],
        ]
    };
    let v: Vec<[f64; 3]> = ph
        .skin
        .points
        .positions
        .iter()
        .map(|p| scale(p.map(|c| c as f64)))
        .collect();
    let envelope = SkinQuery::new(&v, &ph.skin.triangles).unwrap();
    let nodes: Vec<[f64; 3]> = v.iter().step_by(9).copied().collect();
    let an = fit(
        &nodes,
        &envelope,
        &Template::load("vhf").unwrap(),
        &FitParams::default(),
    )
    .unwrap();
    let t = an.transform;
    eprintln!("scaled subject: affine rows {:?}", t);
    for j in &an.joints {
        let d = envelope.depth(j.centre);
        eprintln!("joint {}: {d:.1} mm inside the skin", j.name);
        assert!(d > 0.0, "{} outside the skin", j.name);
    }
    let c = |n: &str| an.joint(n).unwrap().centre;
    let along = |p: [f64; 3]| p[0] * fwd[0] + p[1] * fwd[1];
    let across = |p: [f64; 3]| p[0] * lat[0] + p[1] * lat[1];
    // toes → ankle → knee: the MTP joints ahead of the ankle, the knee above it
    for i in 1..=5 {
        assert!(along(c(&format!("mtp{i}"))) > along(c("ankle")) + 20.0);
        assert!(c(&format!("mtp{i}"))[2] < c("ankle")[2]);
    }
    assert!(c("knee")[2] > c("ankle")[2] + 200.0);
    // medial → lateral: mtp1 … mtp5 in order across the foot
    let xs: Vec<f64> = (1..=5).map(|i| across(c(&format!("mtp{i}")))).collect();
    assert!(
        xs.windows(2).all(|w| w[0] > w[1]) || xs.windows(2).all(|w| w[0] < w[1]),
        "{xs:?}"
    );
    // the fitted foot is shorter and wider: the map's gains along and across the foot
    let g = |d: [f64; 3]| {
        let m = [0, 1, 2].map(|r| t[r][0] * d[0] + t[r][1] * d[1] + t[r][2] * d[2]);
        (m[0] * d[0] + m[1] * d[1] + m[2] * d[2]).abs()
    };
    let (ga, gb) = (g(fwd), g(lat));
    eprintln!("gains: along the foot {ga:.3}, across {gb:.3}");
    assert!(
        (ga - 0.85).abs() < 0.08 && (gb - 1.1).abs() < 0.08,
        "{ga} {gb}"
    );
    assert!(an.bones.len() == 12 && an.missing.iter().any(|m| m.starts_with("femur")));
}

/// A development check, compiled with `--features dev-checks`: RB_FIT_ARCHIVE names an
/// archive with /skin/net and /truth.
#[cfg(feature = "dev-checks")]
#[test]
fn fit_on_an_archive() {
    let a = std::env::var("RB_FIT_ARCHIVE").expect("RB_FIT_ARCHIVE");
    common::anatomy::anatomy_against_truth(std::path::Path::new(&a));
}
