//! Same inputs and parameters give identical outputs whatever the thread count: every
//! stage of a small pipeline run on two threads, then re-run on one by `verify --recompute`
//! (calibrate is checked the same way in tests/calibrate.rs).

mod common;
use common::*;
use rangebody::archive::{dataset_checksum, Archive};
use std::process::Command;

#[test]
fn one_and_two_threads_give_identical_outputs() {
    let d = tempfile::tempdir().unwrap();
    let a = archive_with_calibration(d.path());
    import_board(&a, "capture_2", "pos0");
    let mut sums = Vec::new();
    for threads in ["1", "2"] {
        for stage in ["decode", "triangulate"] {
            let o = Command::new(bin())
                .args(["--quiet", "run", stage])
                .arg(&a)
                .env("RAYON_NUM_THREADS", threads)
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        }
        let ar = Archive::open(&a).unwrap();
        let mut s = Vec::new();
        for g in ["decode/station0/pos0", "range/station0/pos0"] {
            for ds in ar.datasets_of(g) {
                s.push((ds.clone(), dataset_checksum(&ar, &ds).unwrap()));
            }
        }
        sums.push(s);
    }
    assert!(sums[0].len() >= 9);
    assert_eq!(sums[0], sums[1]);
}

#[test]
fn simulate_is_identical_with_one_and_two_threads() {
    let d = tempfile::tempdir().unwrap();
    let mut sums = Vec::new();
    for threads in ["1", "2"] {
        let a = d.path().join(format!("s{threads}.h5"));
        let o = Command::new(bin())
            .args(["--quiet", "simulate"])
            .arg(&a)
            .args([
                "--phantom",
                "analytic",
                "--stations",
                "2",
                "--positions",
                "1",
                "--seed",
                "3",
            ])
            .env("RAYON_NUM_THREADS", threads)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let ar = Archive::open(&a).unwrap();
        let mut s = Vec::new();
        for (st, p) in ar.pairs("captures") {
            s.push(dataset_checksum(&ar, &format!("captures/{st}/{p}/frames")).unwrap());
        }
        s.push(dataset_checksum(&ar, "truth/skin/vertices").unwrap());
        sums.push(s);
    }
    assert_eq!(sums[0].len(), 3);
    assert_eq!(sums[0], sums[1]);
}

#[test]
fn every_stage_recomputed_on_one_thread_gives_the_bytes_of_two() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("p.h5");
    let two = |args: &[&dyn AsRef<std::ffi::OsStr>]| {
        let mut c = Command::new(bin());
        c.arg("--quiet").env("RAYON_NUM_THREADS", "2");
        for x in args {
            c.arg(x);
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    two(&[
        &"simulate",
        &a,
        &"--phantom",
        &"analytic",
        &"--stations",
        &"2",
        &"--positions",
        &"1",
    ]);
    two(&[&"run", &"decode", &a]);
    two(&[&"run", &"triangulate", &a]);
    two(&[&"run", &"fuse", &a, &"--voxel", &"2"]);
    two(&[
        &"run",
        &"skin",
        &a,
        &"--spacing",
        &"4",
        &"--model",
        &"cloth",
    ]);
    two(&[&"run", &"fit", &a]);
    two(&[
        &"run",
        &"deform",
        &a,
        &"--pose",
        &"bend",
        &"--joint",
        &"ankle:10",
        &"--steps",
        &"2",
    ]);
    // 2 decodes, 2 triangulations, fuse, skin, fit, deform
    assert_eq!(recomputes_on_one_thread(&a), 8);
}
