//! Provenance: `verify` checks every dataset against the checksums its stage recorded.
//! A small simulated pipeline verifies; one flipped bit in any dataset fails it, naming
//! that dataset; changing a stage's input marks the later records stale.

mod common;
use common::*;
use hdf5_metno as hdf5;
use std::path::Path;

/// simulate (analytic phantom, two stations) → decode → triangulate → fuse → skin.
fn pipeline(dir: &Path) -> std::path::PathBuf {
    let a = dir.join("p.h5");
    ok(&[
        &"simulate",
        &a,
        &"--phantom",
        &"analytic",
        &"--stations",
        &"2",
        &"--positions",
        &"1",
    ]);
    ok(&[&"run", &"decode", &a]);
    ok(&[&"run", &"triangulate", &a]);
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
fn flip(a: &Path, path: &str) -> bool {
    let f = hdf5::File::open_rw(a).unwrap();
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
    let pristine = std::fs::read(&a).unwrap();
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
        assert_eq!(tampered, [format!("/{p}")], "{p}: {v}");
        // the later stages that read it are now stale
        assert!(problems
            .iter()
            .all(|q| q["kind"] == "tampered" || q["kind"] == "stale"));
        std::fs::write(&a, &pristine).unwrap();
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
    // fuse again at another voxel size: the skin was made from the old fusion
    ok(&[&"run", &"fuse", &a, &"--voxel", &"3"]);
    let (passed, v) = verify(&a);
    assert!(!passed);
    let problems = v["problems"].as_array().unwrap();
    assert!(!problems.is_empty());
    for q in problems {
        assert_eq!(q["kind"], "stale", "{q}");
        assert_eq!(q["object"], "/skin/net", "{q}");
    }
    // running the skin again brings the archive back to verified
    ok(&[&"run", &"skin", &a, &"--spacing", &"4", &"--model", &"net"]);
    let (passed, v) = verify(&a);
    assert!(passed, "{v}");
    // a stage that never ran is an error, not a pass
    fails(
        &[&"verify", &a, &"--stage", &"deform"],
        &["no records of stage 'deform'"],
    );
    let o = ok(&[&"verify", &a, &"--stage", &"fuse", &"--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["records"], 1);
}
