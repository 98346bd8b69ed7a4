//! Provenance: `verify` checks every dataset against the checksums its stage recorded.
//! A small simulated pipeline verifies; one flipped bit in any dataset fails it, naming
//! that dataset; changing a stage's input marks the later records stale, which `run`
//! refuses and `rerun` cures; recomputing every stage gives the stored bytes, and catches a
//! forgery the checksums cannot.

mod common;
use common::*;
use hdf5_metno as hdf5;
use std::path::Path;

/// simulate (analytic phantom, two stations) → decode → triangulate → fuse → skin.
fn pipeline(dir: &Path) -> std::path::PathBuf {
    let a = dir.join("p.h5");
    analytic_ranges(&a, 2);
    ok(&[&"run", &"fuse", &a, &"--voxel", &"2"]);
    ok(&[&"run", &"skin", &a, &"--spacing", &"4", &"--model", &"net"]);
    a
}

fn verify(a: &Path) -> (bool, serde_json::Value) {
    let o = run(&[&"verify", &a, &"--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&o.stderr)));
    assert_eq!(o.status.success(), v["verified"].as_bool().unwrap());
    (o.status.success(), v)
}

/// Flips the lowest bit of the dataset's first element, through the HDF5 library (as a
/// user editing the file with h5py would); false for an empty dataset.
#[allow(clippy::redundant_closure_call)] // the macro names each type's flip as a closure
fn flip(a: &Path, path: &str) -> bool {
    let f = open_unlocked(a);
    let ds = f.dataset(path).unwrap();
    macro_rules! flip_as {
        ($t:ty, $x:expr) => {{
            let mut v = ds.read_raw::<$t>().unwrap();
            if v.is_empty() {
                return false;
            }
            let op: fn($t) -> $t = $x;
            v[0] = op(v[0]);
            ds.write_raw(&v).unwrap();
        }};
    }
    use hdf5::types::{FloatSize, IntSize, TypeDescriptor as T};
    match ds.dtype().unwrap().to_descriptor().unwrap() {
        T::Unsigned(IntSize::U1) => flip_as!(u8, |x| x ^ 1),
        T::Unsigned(IntSize::U2) => flip_as!(u16, |x| x ^ 1),
        T::Unsigned(IntSize::U4) => flip_as!(u32, |x| x ^ 1),
        T::Unsigned(IntSize::U8) => flip_as!(u64, |x| x ^ 1),
        T::Integer(IntSize::U1) => flip_as!(i8, |x| x ^ 1),
        T::Integer(IntSize::U2) => flip_as!(i16, |x| x ^ 1),
        T::Integer(IntSize::U4) => flip_as!(i32, |x| x ^ 1),
        T::Integer(IntSize::U8) => flip_as!(i64, |x| x ^ 1),
        T::Float(FloatSize::U4) => flip_as!(f32, |x| f32::from_bits(x.to_bits() ^ 1)),
        T::Float(FloatSize::U8) => flip_as!(f64, |x| f64::from_bits(x.to_bits() ^ 1)),
        other => panic!("{path}: unexpected dtype {other:?}"),
    }
    true
}

#[test]
fn verify_names_any_tampered_dataset() {
    let d = tempfile::tempdir().unwrap();
    let a = pipeline(d.path());
    let (ok_, v) = verify(&a);
    assert!(ok_, "{v}");
    let datasets = rangebody::archive::Archive::open(&a)
        .unwrap()
        .datasets_under("/");
    assert!(datasets.len() > 50, "{}", datasets.len());
    assert_eq!(v["datasets"].as_u64().unwrap() as usize, datasets.len());
    let pristine = Snapshot::of(&a);
    // one dataset of every group (each verify reads the whole archive)
    let mut seen = std::collections::BTreeSet::new();
    let sample: Vec<&String> = datasets
        .iter()
        .filter(|p| seen.insert(p.rsplit_once('/').map(|x| x.0).unwrap_or("").to_string()))
        .collect();
    assert!(sample.len() >= 10, "{sample:?}");
    for p in sample {
        if !flip(&a, p) {
            continue;
        }
        let (passed, v) = verify(&a);
        assert!(!passed, "{p} flipped, verify passed");
        let problems = v["problems"].as_array().unwrap();
        let tampered: Vec<&str> = problems
            .iter()
            .filter(|q| q["kind"] == "tampered")
            .map(|q| q["object"].as_str().unwrap())
            .collect();
        // a dataset in a sidecar: its file's checksum tells first, then the dataset's
        let mut expected: Vec<String> = rangebody::archive::sidecar::unit_of(p)
            .map(|u| format!("/{u}"))
            .into_iter()
            .collect();
        expected.push(format!("/{p}"));
        assert_eq!(tampered, expected, "{p}: {v}");
        // the later stages that read it are now stale
        assert!(problems
            .iter()
            .all(|q| q["kind"] == "tampered" || q["kind"] == "stale"));
        pristine.restore();
    }
    // a stage's text output names the dataset too, and exits with 2
    assert!(flip(&a, "skin/net/nodes"));
    let o = run(&[&"verify", &a]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("tampered /skin/net/nodes"), "{err}");
}

#[test]
fn rerunning_a_stage_marks_the_later_ones_stale() {
    let d = tempfile::tempdir().unwrap();
    let a = pipeline(d.path());
    let stations = rangebody::archive::Archive::open(&a).unwrap().stations();
    let st = &stations[0];
    // decode one capture again with other parameters: its range image was made from the
    // old codes (stale), the fusion from that range image (stale through it), the skin
    // from the fusion (stale through that)
    ok(&[
        &"run",
        &"decode",
        &a,
        &"--station",
        st,
        &"--position",
        &"pos0",
        &"--param",
        &"stripe_smooth=1",
    ]);
    let (passed, v) = verify(&a);
    assert!(!passed);
    let stale: std::collections::BTreeMap<String, String> = v["problems"]
        .as_array()
        .unwrap()
        .iter()
        .map(|q| {
            assert_eq!(q["kind"], "stale", "{q}");
            (
                q["object"].as_str().unwrap().to_string(),
                q["detail"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let range = format!("/range/{st}/pos0");
    assert_eq!(
        stale.keys().cloned().collect::<Vec<_>>(),
        ["/fusion".to_string(), range.clone(), "/skin/net".into()],
        "{v}"
    );
    assert!(stale[&range].contains(&format!("made from /decode/{st}/pos0/")));
    assert!(stale[&range].ends_with("which changed since"), "{stale:?}");
    assert!(stale["/fusion"].contains(&format!("written by triangulate → {range}, which is stale")));
    assert!(stale["/skin/net"].contains("written by fuse → /fusion, which is stale"));
    // inspect shows the same, in text and JSON
    let o = ok(&[&"inspect", &a]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(text.matches("    STALE: ").count(), 3, "{text}");
    assert!(text.contains("`rangebody rerun fuse ARCHIVE`"), "{text}");
    let o = ok(&[&"inspect", &a, &"--json"]);
    let t: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let listed: Vec<&str> = t["stale"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x["output"].as_str().unwrap())
        .collect();
    assert_eq!(listed.len(), 3, "{listed:?}");
    // a stage refuses to read a stale record's outputs, says why, and leaves the archive be
    let before = std::fs::read(&a).unwrap();
    let err = fails(
        &[&"run", &"skin", &a, &"--spacing", &"4", &"--model", &"net"],
        &[
            "skin would read /fusion/",
            "written by fuse → /fusion, which is stale",
            "rangebody rerun fuse",
            "--force",
        ],
    );
    assert!(err.contains(&format!("{}", a.display())), "{err}");
    assert_eq!(
        std::fs::read(&a).unwrap(),
        before,
        "a refused run changed the archive"
    );
    // rerun repeats the recorded commands in order; the decode keeps its new parameter
    let o = ok(&[
        &"rerun",
        &"decode",
        &a,
        &"--output",
        &format!("/decode/{st}/pos0"),
    ]);
    drop(o);
    let rec = rangebody::archive::Archive::open(&a)
        .unwrap()
        .records()
        .into_iter()
        .find(|r| r.output == format!("/decode/{st}/pos0"))
        .unwrap();
    assert_eq!(
        rec.command.unwrap().join(" "),
        format!("run decode --station {st} --position pos0 --param stripe_smooth=1")
    );
    fails(
        &[&"run", &"fuse", &a, &"--voxel", &"2"],
        &["fuse would read /range/", "stale"],
    );
    for stage in ["triangulate", "fuse", "skin"] {
        ok(&[&"rerun", &stage, &a]);
    }
    let (passed, v) = verify(&a);
    assert!(passed, "{v}");
    // --force runs on a stale input, and the new record stays stale through it
    ok(&[
        &"run",
        &"triangulate",
        &a,
        &"--station",
        st,
        &"--position",
        &"pos0",
        &"--param",
        &"normal_step=3",
    ]);
    fails(&[&"rerun", &"skin", &a], &["stale"]);
    ok(&[&"rerun", &"skin", &a, &"--force"]);
    let (passed, v) = verify(&a);
    assert!(!passed);
    assert!(
        v["problems"]
            .as_array()
            .unwrap()
            .iter()
            .any(|q| q["object"] == "/skin/net"
                && q["detail"]
                    .as_str()
                    .unwrap()
                    .contains("written by fuse → /fusion, which is stale")),
        "{v}"
    );
    // a stage re-run on fresh inputs is not stale, whatever ran after it
    ok(&[&"rerun", &"fuse", &a]);
    ok(&[&"rerun", &"skin", &a]);
    let (passed, v) = verify(&a);
    assert!(passed, "{v}");
    // a stage that never ran is an error, not a pass; sources are not re-run
    fails(
        &[&"verify", &a, &"--stage", &"deform"],
        &["no records of stage 'deform'"],
    );
    fails(
        &[&"rerun", &"deform", &a],
        &["no records of stage 'deform'"],
    );
    fails(
        &[&"rerun", &"simulate", &a],
        &["no recorded command", "not re-run"],
    );
    let o = ok(&[&"verify", &a, &"--stage", &"fuse", &"--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["records"], 1);
}

/// Rewrites a dataset's first element and the checksum its stage recorded, as a careful
/// forger would: the checksums then agree and only recomputing tells.
fn forge(a: &Path, stage: &str, path: &str) {
    assert!(flip(a, path));
    let sum = {
        let ar = rangebody::archive::Archive::open(a).unwrap();
        rangebody::archive::dataset_checksum(&ar, path).unwrap()
    };
    let f = open_unlocked(a);
    let g = f.group(&format!("provenance/{stage}")).unwrap();
    let text: hdf5::types::VarLenUnicode = g.attr("records").unwrap().read_scalar().unwrap();
    let mut records: serde_json::Value = serde_json::from_str(text.as_str()).unwrap();
    let mut n = 0;
    for rec in records.as_object_mut().unwrap().values_mut() {
        if let Some(v) = rec["outputs"].get_mut(format!("/{path}")) {
            *v = serde_json::Value::String(sum.clone());
            n += 1;
        }
    }
    assert_eq!(n, 1, "{path} in no record of {stage}");
    g.delete_attr("records").unwrap();
    let text: hdf5::types::VarLenUnicode = records.to_string().parse().unwrap();
    g.new_attr::<hdf5::types::VarLenUnicode>()
        .create("records")
        .unwrap()
        .write_scalar(&text)
        .unwrap();
}

#[test]
fn recomputing_every_stage_gives_the_stored_bytes() {
    let d = tempfile::tempdir().unwrap();
    let a = pipeline(d.path());
    let o = ok(&[&"verify", &a, &"--recompute", &"--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["verified"], true, "{v}");
    // two decodes, two triangulations, the fusion, the skin; the simulated captures, rig
    // and truth are sources
    assert_eq!(v["recomputed"], 6, "{v}");
    assert!(v["sources"].as_u64().unwrap() >= 3, "{v}");
    // no copy is left beside the archive
    let left: Vec<_> = std::fs::read_dir(d.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    // (the archive, its sidecar folder and its lock file)
    assert_eq!(left.len(), 3, "{left:?}");
    // a forged dataset whose recorded checksum was forged to match passes the checksums
    // but not the recomputation, which names it
    forge(&a, "skin", "skin/net/nodes");
    let (passed, v) = verify(&a);
    assert!(passed, "the checksums were forged to agree: {v}");
    let o = run(&[
        &"verify",
        &a,
        &"--recompute",
        &"--stage",
        &"skin",
        &"--json",
    ]);
    assert_eq!(o.status.code(), Some(2));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let problems = v["problems"].as_array().unwrap();
    assert_eq!(problems.len(), 1, "{v}");
    assert_eq!(problems[0]["kind"], "not reproduced");
    assert_eq!(problems[0]["object"], "/skin/net/nodes");
    assert!(problems[0]["detail"]
        .as_str()
        .unwrap()
        .contains("run skin --spacing 4 --model net"));
    // sources cannot be recomputed
    fails(
        &[&"verify", &a, &"--recompute", &"--stage", &"simulate"],
        &["only the stages `run` offers"],
    );
}

/// The `--json` object of a command (stdout), with its exit status.
fn json_of(args: &[&dyn AsRef<std::ffi::OsStr>]) -> (bool, serde_json::Value) {
    let o = run(args);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: stdout {} stderr {}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        )
    });
    assert_eq!(o.status.success(), v["ok"].as_bool().unwrap(), "{v}");
    (o.status.success(), v)
}

#[test]
fn json_summaries_name_the_records_a_command_wrote() {
    let d = tempfile::tempdir().unwrap();
    let a = pipeline(d.path());
    let records = || rangebody::archive::Archive::open(&a).unwrap().records();
    // the same skin again: its record is rewritten identically and still reported
    let (ok_, v) = json_of(&[
        &"run",
        &"skin",
        &a,
        &"--spacing",
        &"4",
        &"--model",
        &"net",
        &"--json",
    ]);
    assert!(ok_, "{v}");
    assert_eq!(v["command"], "run skin");
    assert!(v["seconds"].as_f64().unwrap() > 0.0, "{v}");
    let summary = v["summary"].as_array().unwrap();
    assert_eq!(summary.len(), 1, "{v}");
    assert!(
        summary[0]
            .as_str()
            .unwrap()
            .starts_with("skin (Net) at 4 mm: "),
        "{v}"
    );
    let skin = records()
        .into_iter()
        .find(|r| r.output == "/skin/net")
        .unwrap();
    assert_eq!(
        v["records"],
        serde_json::json!([skin]),
        "the record as stored"
    );
    // a stage over several outputs lists each record it wrote, and only those
    let (ok_, v) = json_of(&[&"run", &"triangulate", &a, &"--json"]);
    assert!(ok_, "{v}");
    let mut outputs: Vec<&str> = v["records"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["output"].as_str().unwrap())
        .collect();
    outputs.sort();
    let mut ranges: Vec<String> = records()
        .into_iter()
        .filter(|r| r.stage == "triangulate")
        .map(|r| r.output)
        .collect();
    ranges.sort();
    assert_eq!(ranges.len(), 2);
    assert_eq!(outputs, ranges);
    assert_eq!(v["summary"].as_array().unwrap().len(), 2, "{v}");
    // a failing stage still prints its object: not ok, the error, no records, exit 1
    let before = std::fs::read(&a).unwrap();
    let (ok_, v) = json_of(&[&"run", &"skin", &a, &"--spacing", &"0", &"--json"]);
    assert!(!ok_);
    assert!(v["error"].as_str().unwrap().contains("--spacing 0"), "{v}");
    assert_eq!(v["records"], serde_json::json!([]));
    assert_eq!(std::fs::read(&a).unwrap(), before);
    // export names the files it wrote
    let out = d.path().join("skin.vtp");
    let (ok_, v) = json_of(&[&"export", &a, &"skin", &out, &"--json"]);
    assert!(ok_, "{v}");
    assert_eq!(
        v["summary"],
        serde_json::json!([format!("wrote {}", out.display())])
    );
    assert!(out.is_file());
}
