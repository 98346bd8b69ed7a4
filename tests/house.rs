//! The pipeline layer under the command line: parameters parsed once (whole numbers,
//! unknown keys), stages that refuse what would exhaust the machine, distinct exit codes,
//! and records that replay as invocations — also those written before invocations, which
//! held only a command line.

mod common;
use common::*;
use std::path::Path;

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn parameters_are_refused_with_the_known_keys() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("a.h5");
    ok(&[&"new", &a, &"--subject", &"t"]);
    // whole numbers given with a fraction: refused, not truncated
    fails(
        &[&"run", &"fit", &a, &"--param", &"iterations=40.5"],
        &[
            "iterations=40.5",
            "a whole number",
            "known: min_fat, iterations, calf_gain_ml, calf_gain_ap",
        ],
    );
    for kv in ["smooth_iterations=1.9", "min_occluded=2.5"] {
        fails(
            &[&"run", &"fuse", &a, &"--param", &kv],
            &[kv, "a whole number", "known: voxel, band, floor"],
        );
    }
    // an unknown key, in every stage, in one wording
    for stage in ["decode", "triangulate", "calibrate", "fuse", "skin", "fit"] {
        fails(
            &[&"run", &stage, &a, &"--param", &"nope=1"],
            &[&format!("unknown {stage} parameter 'nope' (known: ")],
        );
    }
    fails(
        &[
            &"run", &"deform", &a, &"--pose", &"p", &"--joint", &"ankle:5", &"--param", &"nope=1",
        ],
        &["unknown deform parameter 'nope' (known: steps, "],
    );
    // calibrate takes the corners' window it always set
    fails(
        &[&"run", &"calibrate", &a, &"--param", &"corner_window=1"],
        &["corner_window=1", "a whole number 2 to 30"],
    );
    // a flag that sets a parameter is named as the flag
    fails(
        &[&"run", &"fuse", &a, &"--voxel=-1"],
        &["--voxel -1: expected a number > 0"],
    );
    // --help lists each stage's parameters with their defaults
    let o = ok(&[&"run", &"fit", &"--help"]);
    let help = String::from_utf8_lossy(&o.stdout);
    assert!(
        help.contains("iterations: ICP iterations (default 40); a whole number"),
        "{help}"
    );
    let o = ok(&[&"run", &"calibrate", &"--help"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("corner_window:"));
}

#[test]
fn usage_errors_and_findings_have_their_own_exit_codes() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("a.h5");
    ok(&[&"new", &a, &"--subject", &"t"]);
    // a typo on the command line: EX_USAGE
    for args in [
        vec!["run", "fuse", "--bogus"],
        vec!["run", "fuse"],
        vec!["simulate", "x.h5", "--camera", "10x10"],
        vec!["frobnicate"],
    ] {
        let o = run(&args
            .iter()
            .map(|s| s as &dyn AsRef<std::ffi::OsStr>)
            .collect::<Vec<_>>());
        assert_eq!(o.status.code(), Some(64), "{args:?}: {}", stderr(&o));
    }
    // a fixed choice misspelt is refused while parsing, naming the values it takes
    for (args, values) in [
        (vec!["run", "skin", "a.h5", "--model", "clth"], "net, cloth"),
        (vec!["simulate", "x.h5", "--up", "w"], "x, y, z"),
        (
            vec!["simulate", "x.h5", "--phantom", "vhv"],
            "vhf, analytic",
        ),
        (
            vec!["import", "mesh", "a.h5", "m.stl", "--as", "skn"],
            "truth, range, skin",
        ),
        (
            vec![
                "import",
                "calibration",
                "a.h5",
                "c.xml",
                "--station",
                "s",
                "--coded",
                "column,rwo",
            ],
            "column, row",
        ),
        (
            vec![
                "import",
                "calibration",
                "a.h5",
                "c.xml",
                "--station",
                "s",
                "--world",
                "up",
            ],
            "upright, identity",
        ),
        (
            vec!["picture", "a.h5", "bend", "o.png", "--style", "x-ray"],
            "surface, anatomy, xray, measurements",
        ),
    ] {
        let o = run(&args
            .iter()
            .map(|s| s as &dyn AsRef<std::ffi::OsStr>)
            .collect::<Vec<_>>());
        assert_eq!(o.status.code(), Some(64), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(values), "{args:?}: {}", stderr(&o));
    }
    // and --help lists them
    let help = String::from_utf8_lossy(&ok(&[&"simulate", &"--help"]).stdout).into_owned();
    assert!(help.contains("vhf") && help.contains("analytic"), "{help}");
    // help is not an error
    assert_eq!(run(&[&"run", &"--help"]).status.code(), Some(0));
    // a bad value of a known parameter is an error (1), as is a missing file
    assert_eq!(
        run(&[&"run", &"fuse", &a, &"--voxel", &"0"]).status.code(),
        Some(1)
    );
    assert_eq!(
        run(&[&"inspect", &d.path().join("none.h5")]).status.code(),
        Some(1)
    );
    // what verify finds: 2
    analytic_ranges(&a, 2);
    let range = rangebody::archive::Archive::open(&a)
        .unwrap()
        .pairs("range")[0]
        .clone();
    let path = format!("range/{}/{}/valid", range.0, range.1);
    flip_first(&a, &path);
    let o = run(&[&"verify", &a]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains(&format!("tampered /{path}")),
        "{}",
        stderr(&o)
    );
}

/// Flips the lowest bit of a u8 dataset's first element, as an h5py user would.
fn flip_first(a: &Path, path: &str) {
    let f = open_unlocked(a);
    let ds = f.dataset(path).unwrap();
    let mut v = ds.read_raw::<u8>().unwrap();
    v[0] ^= 1;
    ds.write_raw(&v).unwrap();
    drop(ds);
    f.flush().unwrap();
}

/// A foot-sized cloud of points (an ellipsoid 260 × 100 × 80 mm) as a points-only PLY.
fn foot_cloud(path: &Path) {
    let mut s = String::new();
    let n = 20_000;
    s += &format!("ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nend_header\n");
    for i in 0..n {
        // a spiral over the ellipsoid
        let t = (i as f64 + 0.5) / n as f64;
        let (z, phi) = (1.0 - 2.0 * t, i as f64 * 2.399_963);
        let r = (1.0 - z * z).sqrt();
        s += &format!(
            "{} {} {}\n",
            130.0 * r * phi.cos(),
            50.0 * r * phi.sin(),
            40.0 + 40.0 * z
        );
    }
    std::fs::write(path, s).unwrap();
}

#[test]
fn a_fusion_that_would_exhaust_the_machine_refuses_with_its_estimate() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("foot.h5");
    let ply = d.path().join("foot.ply");
    foot_cloud(&ply);
    ok(&[&"new", &a, &"--subject", &"foot"]);
    ok(&[&"import", &"mesh", &a, &ply, &"--as", &"range"]);
    let before = subject_files(&a);
    let err = fails(
        &[&"run", &"fuse", &a, &"--voxel", &"0.01"],
        &[
            "fuse would need about",
            "GB of memory",
            "20000 points over 260 × 100 × 80 mm",
            "--max-memory",
        ],
    );
    // the estimate: 4.1·10⁹ blocks of 64 bytes' votes, far above the 24 GB of the machine
    // the tests run on (and of any machine these scans are made on)
    let gb: f64 = err
        .split("about ")
        .nth(1)
        .unwrap()
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(gb > 200.0, "{err}");
    assert_kept(&before, &a, "a refused fusion");
    // --max-memory lowers the bound: a fusion that fits this machine refuses under it ...
    fails(
        &[
            &"run",
            &"fuse",
            &a,
            &"--voxel",
            &"2",
            &"--max-memory",
            &"0.001",
        ],
        &["fuse would need about", "more than --max-memory's 1 MB"],
    );
    // ... and runs without it
    ok(&[&"run", &"fuse", &a, &"--voxel", &"2"]);
}

#[test]
fn records_replay_as_invocations_and_old_command_lines_still_rerun() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("p.h5");
    analytic_ranges(&a, 2);
    // the parameter before the flag: the record orders them its own way
    let args = ["--param", "smooth_iterations=2", "--voxel", "2"];
    ok(&[&"run", &"fuse", &a, &args[0], &args[1], &args[2], &args[3]]);
    let rec = |a: &Path| {
        rangebody::archive::Archive::open(a)
            .unwrap()
            .records()
            .into_iter()
            .find(|r| r.stage == "fuse")
            .unwrap()
    };
    let r = rec(&a);
    assert_eq!(
        r.invocation.clone().unwrap(),
        serde_json::json!({"stage": "fuse", "params": {"voxel": 2.0, "smooth_iterations": 2}})
    );
    assert_eq!(
        r.command.clone().unwrap().join(" "),
        "run fuse --param smooth_iterations=2 --voxel 2"
    );
    // a record as written before invocations: the command line only
    let f = open_unlocked(&a);
    let g = f.group("provenance/fuse").unwrap();
    let text: hdf5_metno::types::VarLenUnicode = g.attr("records").unwrap().read_scalar().unwrap();
    let mut records: serde_json::Value = serde_json::from_str(text.as_str()).unwrap();
    let fusion = records["/fusion"].as_object_mut().unwrap();
    fusion.remove("invocation");
    fusion.insert(
        "command".into(),
        serde_json::json!([
            "run",
            "fuse",
            "--param",
            "smooth_iterations=2",
            "--voxel",
            "2"
        ]),
    );
    g.delete_attr("records").unwrap();
    let v: hdf5_metno::types::VarLenUnicode = records.to_string().parse().unwrap();
    g.new_attr::<hdf5_metno::types::VarLenUnicode>()
        .create("records")
        .unwrap()
        .write_scalar(&v)
        .unwrap();
    drop(g);
    f.flush().unwrap();
    drop(f);
    assert!(rec(&a).invocation.is_none());
    // verify --recompute re-runs it from its command line, bit for bit
    let o = ok(&[
        &"verify",
        &a,
        &"--recompute",
        &"--stage",
        &"fuse",
        &"--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["verified"], true, "{v}");
    assert_eq!(v["recomputed"], 1, "{v}");
    // rerun replays it, and the new record holds the invocation
    ok(&[&"rerun", &"fuse", &a]);
    assert_eq!(rec(&a).invocation, r.invocation);
    assert_eq!(rec(&a).outputs, r.outputs, "the same fusion");
}
