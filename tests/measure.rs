//! `run measure` (docs/measurements.md) as a user runs it: a foot-only scan imported
//! (`import mesh --as skin`), measured, exported and drawn; what cannot be measured
//! refused. The known answers of the measuring itself are the unit tests in
//! src/measure; the phantom through the whole pipeline, its noise seeds and its bent
//! toes are the heavy case here (and tests/python/check_measure.py on the demo).

mod common;

use common::{fails, ok};
use rangebody::archive::Archive;
use std::path::{Path, PathBuf};

/// An ellipsoid "foot" of half-axes a (x), b (y), c (z) standing on z = 0, tilted `tilt`
/// degrees nose down about y, as an STL in `dir`.
fn ellipsoid_stl(dir: &Path, name: &str, (a, b, c): (f64, f64, f64), tilt: f64) -> PathBuf {
    let mut m = rangebody::geometry::crop::Mesh::icosphere([0.0; 3], 1.0, 6);
    let (s, co) = tilt.to_radians().sin_cos();
    for v in &mut m.vertices {
        let p = [a * v[0], b * v[1], c * v[2] + c];
        *v = [co * p[0] + s * p[2], p[1], -s * p[0] + co * p[2]];
    }
    let p = dir.join(name);
    common::write_stl(&p, &m);
    p
}

fn imported(dir: &Path, name: &str, stl: &Path) -> PathBuf {
    let a = dir.join(name);
    ok(&[&"new", &a, &"--subject", &"shape"]);
    ok(&[&"import", &"mesh", &a, &stl, &"--as", &"skin"]);
    a
}

/// The CSV export as (header, rows).
fn csv(p: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(p).unwrap();
    let mut lines = text
        .lines()
        .map(|l| l.split(',').map(String::from).collect());
    (lines.next().unwrap(), lines.collect())
}

/// An ellipsoid imported as a foot-only scan (remeshed to 2 mm), measured, exported to
/// CSV and JSON (the same numbers as the archive, exactly), drawn, and re-run bit for bit.
#[test]
fn an_imported_foot_shape_measured_exported_and_drawn() {
    let d = tempfile::tempdir().unwrap();
    let (a, b, c) = (120.0, 45.0, 28.0);
    let stl = ellipsoid_stl(d.path(), "foot.stl", (a, b, c), 0.0);
    let arch = imported(d.path(), "foot.h5", &stl);
    ok(&[&"run", &"measure", &arch]);
    let t = Archive::open(&arch)
        .unwrap()
        .read_measurements("rest")
        .unwrap();
    let v = |n: &str| t.column(n).unwrap_or_else(|| panic!("no {n}"))[0];
    let near = |n: &str, want: f64, tol: f64| {
        assert!(
            (v(n) - want).abs() <= tol,
            "{n}: {:.3}, want {want:.3}",
            v(n)
        );
    };
    // the known answers survive the import's 2 mm remesh
    near("foot_length_mm", 2.0 * a, 0.5);
    near("instep_height_mm", 2.0 * c, 0.5);
    let h = ((b - c) / (b + c)).powi(2);
    near(
        "instep_girth_mm",
        std::f64::consts::PI * (b + c) * (1.0 + 3.0 * h / (10.0 + (4.0 - 3.0 * h).sqrt())),
        0.5,
    );
    near("heel_width_mm", 2.0 * b * 0.75f64.sqrt(), 0.5);
    let vol = 4.0 / 3.0 * std::f64::consts::PI * a * b * c / 1000.0;
    near("volume_ml", vol, 0.005 * vol);
    // no anatomy: no joint measurements, no angles
    assert!(t.column("ankle_height_mm").is_none() && t.joints.is_empty());
    assert_eq!(t.values.len(), 1);
    // every landmark a measurement names is stored
    for (m, lms) in &t.uses {
        for l in lms {
            assert!(t.landmark(l).is_some(), "{m}: {l}");
        }
    }

    // the exports: one row (rest), the archive's numbers exactly
    let c_out = d.path().join("m.csv");
    let j_out = d.path().join("m.json");
    ok(&[&"export", &arch, &"measurements", &c_out]);
    ok(&[&"export", &arch, &"measurements", &j_out]);
    let (head, rows) = csv(&c_out);
    assert_eq!(rows.len(), 1);
    assert_eq!(&head[..2], &["state", "step"]);
    assert_eq!(&rows[0][..2], &["rest", "0"]);
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&j_out).unwrap()).unwrap();
    let row = &j["rows"][0];
    for (i, n) in t.names.iter().enumerate() {
        let k = head.iter().position(|h| h == n).unwrap();
        assert_eq!(rows[0][k].parse::<f64>().unwrap(), t.values[0][i], "{n}");
        // (serde_json parses floats to within an ulp without its float_roundtrip feature)
        let jv = row[n].as_f64().unwrap();
        assert!((jv - t.values[0][i]).abs() <= 1e-14 * jv.abs(), "{n}: {jv}");
        assert!(j["definitions"][n]["definition"].is_string(), "{n}");
    }
    assert_eq!(j["parameters"]["foot_band"], 60.0);
    let p = row["landmarks"]["pternion"].as_array().unwrap();
    assert_eq!(p.len(), 3);
    fails(
        &[&"export", &arch, &"measurements", &d.path().join("m.ply")],
        &[".json or .csv"],
    );

    // the picture: the top view left, the side view and legend right
    let png = d.path().join("m.png");
    ok(&[
        &"picture",
        &arch,
        &"rest",
        &png,
        &"--style",
        &"measurements",
    ]);
    let img = image::open(&png).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (1060, 640));
    let skin = |x0: u32, x1: u32, y0: u32, y1: u32| {
        (x0..x1)
            .flat_map(|x| (y0..y1).map(move |y| (x, y)))
            .filter(|&(x, y)| {
                let p = img.get_pixel(x, y).0;
                p[0] > 150 && p[0] > p[2] + 30 && p != [255, 255, 255]
            })
            .count()
    };
    assert!(skin(0, 420, 0, 640) > 20_000, "the top view shows the foot");
    assert!(
        skin(420, 1060, 0, 400) > 20_000,
        "the side view shows the foot"
    );
    // the ball girth's orange loop is drawn
    let orange = img.pixels().filter(|p| p.0 == [255, 127, 14]).count();
    assert!(orange > 100, "{orange} orange pixels");

    // re-run from its record: the same bytes
    ok(&[&"verify", &arch, &"--recompute", &"--stage", &"measure"]);
}

/// What cannot be measured is refused in one line naming the archive and the dataset,
/// and nothing is written.
#[test]
fn what_cannot_be_measured_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let empty = d.path().join("empty.h5");
    ok(&[&"new", &empty, &"--subject", &"none"]);
    fails(&[&"run", &"measure", &empty], &["empty.h5", "no skin"]);
    // a foot tilted 20° nose down stands on no floor
    let stl = ellipsoid_stl(d.path(), "tilted.stl", (120.0, 45.0, 28.0), 20.0);
    let tilted = imported(d.path(), "tilted.h5", &stl);
    fails(
        &[&"run", &"measure", &tilted],
        &["tilted.h5", "/skin/net", "no floor plane"],
    );
    assert!(!Archive::open(&tilted).unwrap().exists("measurements"));
    let stl = ellipsoid_stl(d.path(), "flat.stl", (120.0, 45.0, 28.0), 0.0);
    let flat = imported(d.path(), "flat.h5", &stl);
    fails(
        &[&"run", &"measure", &flat, &"--pose", &"bend"],
        &["flat.h5", "/poses/bend", "no /anatomy"],
    );
    fails(&[&"run", &"measure", &flat, &"--pose", &"rest"], &["rest"]);
    fails(
        &[&"run", &"measure", &flat, &"--param", &"foot_band=0"],
        &["foot_band"],
    );
    fails(
        &[
            &"picture",
            &flat,
            &"rest",
            &d.path().join("x.png"),
            &"--style",
            &"measurements",
        ],
        &["flat.h5", "no measurements"],
    );
    assert!(!Archive::open(&flat).unwrap().exists("measurements"));
}

/// One state's measurements as name → value.
fn values(t: &rangebody::measure::Table, step: usize) -> Vec<(String, f64)> {
    t.names
        .iter()
        .cloned()
        .zip(t.values[step].iter().copied())
        .collect()
}

fn measured(a: &Path) -> rangebody::measure::Table {
    ok(&[&"run", &"measure", &a]);
    Archive::open(a).unwrap().read_measurements("rest").unwrap()
}

/// The VHF phantom cut as a foot scanner cuts it (120 mm), through the simulated capture
/// (three noise seeds) and as its true skin imported; the true skin also measured as it
/// is (its 220 000 triangles, no remesh). Then fitted, its toes bent 20° and measured at
/// every step. Table: target/measure/phantom.txt.
#[test]
#[ignore = "heavy: three simulated captures of the phantom's foot, a fit and a bend (about 3 min)"]
fn the_phantom_through_the_pipeline_and_bent() {
    let d = tempfile::tempdir().unwrap();
    let mut seeds = Vec::new();
    for seed in [1, 2, 3] {
        let a = d.path().join(format!("seed{seed}.h5"));
        ok(&[
            &"simulate",
            &a,
            &"--phantom",
            &"vhf",
            &"--crop",
            &"120",
            &"--seed",
            &format!("{seed}"),
            &"--data",
            &common::data(),
        ]);
        for st in ["decode", "triangulate"] {
            ok(&[&"run", &st, &a]);
        }
        ok(&[&"run", &"fuse", &a, &"--voxel", &"1"]);
        ok(&[&"run", &"skin", &a]);
        seeds.push((a.clone(), measured(&a)));
    }
    let stl = d.path().join("truth.stl");
    ok(&[&"export", &seeds[0].0, &"truth/skin", &stl]);
    let truth_a = imported(d.path(), "truth.h5", &stl);
    let truth = measured(&truth_a);
    // the same skin mirrored (x → −x): a left foot, measured without a fitted anatomy
    let mut left = rangebody::geometry::crop::Mesh::from(&converters::stl::read(&stl).unwrap());
    for p in &mut left.vertices {
        p[0] = -p[0];
    }
    for t in &mut left.triangles {
        t.swap(1, 2);
    }
    let left_stl = d.path().join("left.stl");
    common::write_stl(&left_stl, &left);
    let left = measured(&imported(d.path(), "left.h5", &left_stl));
    let mut mirrored = Vec::new();
    for (name, t) in values(&truth, 0) {
        let l = left.column(&name).unwrap()[0];
        if (l - t).abs() > 0.5 {
            mirrored.push(format!(
                "{name}: {l:.2} on the left foot, {t:.2} on the right"
            ));
        }
    }
    assert!(mirrored.is_empty(), "{}", mirrored.join("\n"));
    // the true skin as it is, through the library
    let raw = converters::stl::read(&stl).unwrap();
    let raw = rangebody::geometry::crop::Mesh::from(&raw);
    let (_, direct) =
        rangebody::measure::measure(&raw, &rangebody::measure::Inputs::default()).unwrap();
    let mut rows = vec![format!(
        "{:24} {:>9} {:>9} {:>8} {:>8} {:>8} {:>8}",
        "measurement", "true raw", "true 2mm", "seed 1", "seed 2", "seed 3", "spread"
    )];
    let mut bad = Vec::new();
    for (name, t) in values(&truth, 0) {
        let units = rangebody::measure::DEFINITIONS
            .iter()
            .find(|x| x.0 == name)
            .unwrap()
            .1;
        let raw_v = direct.iter().find(|m| m.name == name).unwrap().value;
        let s: Vec<f64> = seeds
            .iter()
            .map(|(_, x)| x.column(&name).unwrap()[0])
            .collect();
        let spread =
            s.iter().fold(f64::MIN, |a, &b| a.max(b)) - s.iter().fold(f64::MAX, |a, &b| a.min(b));
        rows.push(format!(
            "{name:24} {raw_v:9.2} {t:9.2} {:8.2} {:8.2} {:8.2} {spread:8.2}",
            s[0], s[1], s[2]
        ));
        let (tol_truth, tol_seeds, tol_raw) = match units {
            "mm" | "degree" => (1.5, 0.5, 0.5),
            // the volume: the fused surface's offset over the foot's area (a 0.2 mm offset
            // is 1.6 %); the remesh's chords
            "ml" => (0.02 * t, 0.005 * t, 0.005 * t),
            _ => (0.0, 0.0, 0.0),
        };
        if (raw_v - t).abs() > tol_raw {
            bad.push(format!(
                "{name}: the true skin {raw_v:.2} as is, {t:.2} remeshed"
            ));
        }
        if (s[0] - t).abs() > tol_truth {
            bad.push(format!(
                "{name}: {:.2} through the pipeline, {t:.2} on the true skin",
                s[0]
            ));
        }
        if spread > tol_seeds {
            bad.push(format!("{name}: the seeds spread {spread:.2}"));
        }
    }

    // fitted, the toes bent 20°: a row per step; step 0 is the rest shape
    let a = &seeds[0].0;
    ok(&[&"run", &"fit", a]);
    ok(&[
        &"run", &"deform", a, &"--pose", &"toes", &"--joint", &"mtp:20", &"--steps", &"10",
    ]);
    ok(&[&"run", &"measure", a, &"--pose", &"toes"]);
    let arch = Archive::open(a).unwrap();
    let rest = arch.read_measurements("rest").unwrap();
    let toes = arch.read_measurements("toes").unwrap();
    assert_eq!(toes.values.len(), 11);
    assert_eq!(toes.joints.len(), toes.angles[0].len());
    assert!(rest.column("mtp1_joint_from_heel_mm").is_some());
    for (n, v) in values(&rest, 0) {
        let w = toes.column(&n).unwrap()[0];
        if (v - w).abs() > 1e-9 {
            bad.push(format!(
                "{n}: step 0 of the bend {w} is not the rest shape's {v}"
            ));
        }
    }
    rows.push(String::new());
    rows.push("toes bent 20° at the MTPs, per step: foot length, ball girth (mm)".into());
    let (fl, bg) = (
        toes.column("foot_length_mm").unwrap(),
        toes.column("ball_girth_mm").unwrap(),
    );
    for k in 0..fl.len() {
        rows.push(format!(
            "step {k:2}: {:7.2} ({:+.2})  {:7.2} ({:+.2})",
            fl[k],
            fl[k] - fl[0],
            bg[k],
            bg[k] - bg[0]
        ));
    }
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/measure");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("phantom.txt"), rows.join("\n") + "\n").unwrap();
    eprintln!("{}", rows.join("\n"));
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}
