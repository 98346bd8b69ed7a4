//! Bad input: each case gets a clear one-line error, exit code 1, no panic, and the
//! archive stays byte-for-byte unchanged.

mod common;
use common::*;
use hdf5_metno as hdf5;
use std::path::Path;

fn setup() -> (tempfile::TempDir, std::path::PathBuf) {
    let d = tempfile::tempdir().unwrap();
    let a = archive_with_calibration(d.path());
    (d, a)
}

/// `import captures` of a synthetic 64×48 capture must fail naming `needles`.
fn fails_import(a: &Path, cap: &Path, needles: &[&str]) {
    fails(
        &[
            &"import",
            &"captures",
            &a,
            &cap,
            &"--station",
            &"station0",
            &"--layout",
            &"opencv-graycode:64x48",
        ],
        needles,
    );
}

fn unchanged(a: &Path, f: impl FnOnce()) {
    let before = sha(a);
    f();
    assert_eq!(before, sha(a), "archive changed");
    ok(&[&"validate", &a]);
}

#[test]
fn missing_folder() {
    let (d, a) = setup();
    let missing = d.path().join("nope");
    unchanged(&a, || {
        fails(
            &[
                &"import",
                &"captures",
                &a,
                &missing,
                &"--station",
                &"station0",
            ],
            &["nope", "cannot be read"],
        );
    });
}

#[test]
fn wrong_frame_count() {
    let (d, a) = setup();
    let cap = d.path().join("cap");
    let n = synthetic_capture(&cap, 64, 48);
    std::fs::remove_file(cap.join(format!("frame_{:02}.png", n - 1))).unwrap();
    unchanged(&a, || {
        fails_import(
            &a,
            &cap,
            &[
                "cap",
                &format!("{} PNG frames", n - 1),
                &format!("needs {n}"),
            ],
        );
    });
}

#[test]
fn mixed_sizes() {
    let (d, a) = setup();
    let cap = d.path().join("cap");
    synthetic_capture(&cap, 64, 48);
    image::GrayImage::new(32, 48)
        .save(cap.join("frame_05.png"))
        .unwrap();
    unchanged(&a, || {
        fails_import(&a, &cap, &["frame_05.png", "32×48", "64×48"]);
    });
}

#[test]
fn truncated_png() {
    let (d, a) = setup();
    let cap = d.path().join("cap");
    synthetic_capture(&cap, 64, 48);
    let f = cap.join("frame_07.png");
    let bytes = std::fs::read(&f).unwrap();
    std::fs::write(&f, &bytes[..bytes.len() / 2]).unwrap();
    unchanged(&a, || {
        fails_import(&a, &cap, &["frame_07.png", "cannot decode PNG"]);
    });
}

fn patched_calibration(d: &Path, from: &str, to: &str) -> std::path::PathBuf {
    let xml = std::fs::read_to_string(board().join("calibration_result.xml")).unwrap();
    assert!(xml.contains(from));
    let p = d.join("calib.xml");
    std::fs::write(&p, xml.replacen(from, to, 1)).unwrap();
    p
}

#[test]
fn calibration_with_nan() {
    let (d, a) = setup();
    let c = patched_calibration(d.path(), "3.4523929068729908e+03", "nan");
    unchanged(&a, || {
        fails(
            &[&"import", &"calibration", &a, &c, &"--station", &"station1"],
            &["calib.xml", "NaN"],
        );
    });
}

#[test]
fn calibration_with_singular_k() {
    let (d, a) = setup();
    // fx = 0 makes K singular
    let c = patched_calibration(d.path(), "3.9536715586677710e+03", "0.");
    unchanged(&a, || {
        fails(
            &[&"import", &"calibration", &a, &c, &"--station", &"station1"],
            &["calib.xml", "projector", "singular"],
        );
    });
}

#[test]
fn calibration_missing_key() {
    let (d, a) = setup();
    let c = patched_calibration(d.path(), "<roration", "<rotashun");
    let c2 = d.path().join("c2.xml");
    std::fs::write(
        &c2,
        std::fs::read_to_string(&c)
            .unwrap()
            .replace("</roration>", "</rotashun>"),
    )
    .unwrap();
    unchanged(&a, || {
        fails(
            &[
                &"import",
                &"calibration",
                &a,
                &c2,
                &"--station",
                &"station1",
            ],
            &["c2.xml", "roration"],
        );
    });
}

#[test]
fn archive_not_hdf5() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("fake.h5");
    std::fs::write(&p, b"this is not an archive at all, just text").unwrap();
    let before = sha(&p);
    fails(&[&"inspect", &p], &["fake.h5", "not an HDF5 file"]);
    fails(&[&"run", &"decode", &p], &["fake.h5", "not an HDF5 file"]);
    assert_eq!(before, sha(&p));
    // a truncated HDF5 file
    let (_d2, a) = setup();
    let bytes = std::fs::read(&a).unwrap();
    let t = d.path().join("trunc.h5");
    std::fs::write(&t, &bytes[..bytes.len() / 3]).unwrap();
    fails(&[&"validate", &t], &["trunc.h5"]);
}

#[test]
fn wrong_dtype_and_shape_named_by_validate() {
    let (d, a) = setup();
    import_synthetic(d.path(), &a);
    ok(&[&"run", &"decode", &a]);
    // edited through HDF5 as another tool would, in one file (in a sidecar, any edit is
    // refused as tampering first: tests/sidecars.rs)
    pack_in_place(&a);
    // replace a dataset by one of the wrong dtype
    {
        let f = open_unlocked(&a);
        f.unlink("decode/station0/pos0/valid").unwrap();
        let arr = ndarray::Array2::<f64>::zeros((48, 64));
        let ds = f
            .new_dataset_builder()
            .with_data(&arr)
            .create("decode/station0/pos0/valid")
            .unwrap();
        ds.new_attr::<hdf5::types::VarLenUnicode>()
            .create("units")
            .unwrap()
            .write_scalar(&"1".parse::<hdf5::types::VarLenUnicode>().unwrap())
            .unwrap();
        // and a camera matrix of the wrong shape
        f.unlink("rig/stations/station0/camera_matrix").unwrap();
        let k = ndarray::Array2::<f64>::eye(2);
        f.new_dataset_builder()
            .with_data(&k)
            .create("rig/stations/station0/camera_matrix")
            .unwrap();
    }
    let o = run(&[&"validate", &a]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("/decode/station0/pos0/valid: dtype is float64, expected uint8"),
        "{err}"
    );
    assert!(
        err.contains("/rig/stations/station0/camera_matrix: shape is [2, 2]"),
        "{err}"
    );
    assert!(err.contains("camera_matrix@units"), "{err}");
    // and a stage refuses the bad input with a clear error
    unchanged_after_failure(
        &a,
        &[&"run", &"triangulate", &a],
        &["camera_matrix", "shape"],
    );
}

fn unchanged_after_failure(a: &Path, args: &[&dyn AsRef<std::ffi::OsStr>], needles: &[&str]) {
    let before = sha(a);
    fails(args, needles);
    assert_eq!(before, sha(a));
}

#[test]
fn triangulate_before_decode() {
    let (d, a) = setup();
    import_synthetic(d.path(), &a);
    unchanged(&a, || {
        fails(
            &[&"run", &"triangulate", &a],
            &["/decode/station0/pos0", "run decode"],
        );
    });
    // and decode before any capture
    let (_d2, b) = setup();
    unchanged(&b, || {
        fails(&[&"run", &"decode", &b], &["no captures"]);
    });
}

#[test]
fn unknown_parameter() {
    let (d, a) = setup();
    import_synthetic(d.path(), &a);
    unchanged(&a, || {
        fails(
            &[&"run", &"decode", &a, &"--param", &"shadow=3"],
            &["unknown decode parameter 'shadow'", "shadow_threshold"],
        );
    });
}

/// A header claiming 10¹² vertices fails at once with a message, without allocating.
#[test]
fn range_ply_header_claiming_huge_counts() {
    let (dir, a) = setup();
    let ply = dir.path().join("huge.ply");
    std::fs::write(
        &ply,
        "ply\nformat ascii 1.0\nobj_info num_cols 1000000\nobj_info num_rows 1000000\n\
         element vertex 1000000000000\nproperty float x\nproperty float y\nproperty float z\n\
         element range_grid 1000000000000\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n",
    )
    .unwrap();
    unchanged(&a, || {
        fails(
            &[&"import", &"range", &a, &ply],
            &["huge.ply", "1000000000000 vertices"],
        );
    });
    // num_rows × num_cols overflowing is an error too, not a wrap-around
    std::fs::write(
        &ply,
        "ply\nformat ascii 1.0\nobj_info num_cols 18446744073709551615\nobj_info num_rows 2\n\
         element vertex 1\nproperty float x\nproperty float y\nproperty float z\n\
         element range_grid 2\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0\n0\n",
    )
    .unwrap();
    fails(&[&"import", &"range", &a, &ply], &["num_rows × num_cols"]);
}

#[test]
fn a_dataset_claiming_more_than_the_file_holds_fails_at_once() {
    let (d, a) = setup();
    import_synthetic(d.path(), &a);
    ok(&[&"run", &"decode", &a]);
    // in one file (in a sidecar, any edit is refused as tampering first: tests/sidecars.rs)
    pack_in_place(&a);
    // a header claiming 2·10^12 bytes (the first map a decode read takes): chunked, no chunk written, so the file stays small;
    // reading it as it claims would allocate a terabyte
    {
        let f = open_unlocked(&a);
        f.unlink("decode/station0/pos0/column").unwrap();
        f.new_dataset::<u16>()
            .chunk((64, 64))
            .shape((1_000_000, 1_000_000))
            .create("decode/station0/pos0/column")
            .unwrap();
    }
    let o = run(&[&"verify", &a]);
    let out = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(!o.status.success(), "{out}");
    assert!(
        out.contains("/decode/station0/pos0/column")
            && out.contains("claims 2000000000000 bytes, more than a file of"),
        "{out}"
    );
    unchanged_after_failure(
        &a,
        &[&"run", &"triangulate", &a],
        &["decode/station0/pos0/column", "claims 2000000000000 bytes"],
    );
}

/// A global heap collection (where HDF5 keeps variable-length strings: every `units`
/// attribute, every provenance record) whose free-space object claims 0 bytes, as the
/// archive fuzz target found: HDF5 2.2 loops forever on the first string it reads from
/// it. Every command refuses the file at once, naming where the collection is.
#[test]
fn a_global_heap_that_hdf5_would_loop_on_is_refused_at_once() {
    let (_d, a) = setup();
    let mut bytes = std::fs::read(&a).unwrap();
    let at = bytes
        .windows(4)
        .position(|w| w == b"GCOL")
        .expect("a global heap collection");
    let word = |b: &[u8], i: usize| u64::from_le_bytes(b[i..i + 8].try_into().unwrap());
    let size = word(&bytes, at + 8) as usize;
    // walk the collection's objects to its free space (index 0) and make it claim 0 bytes
    let mut p = 16;
    while u16::from_le_bytes([bytes[at + p], bytes[at + p + 1]]) != 0 {
        p += 16 + (word(&bytes, at + p + 8) as usize).div_ceil(8) * 8;
        assert!(p + 16 <= size, "a collection without free space");
    }
    bytes[at + p + 8..at + p + 16].fill(0);
    std::fs::write(&a, &bytes).unwrap();
    let expected = format!("global heap collection at byte {at} is corrupt");
    for cmd in ["inspect", "validate", "verify"] {
        // a bounded wait: without the guard the command never returns
        let mut child = std::process::Command::new(bin())
            .args(["--quiet", cmd])
            .arg(&a)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let start = std::time::Instant::now();
        while child.try_wait().unwrap().is_none() {
            if start.elapsed().as_secs() > 60 {
                child.kill().unwrap();
                panic!("`{cmd}` still running after 60 s: HDF5 is looping on the heap");
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let o = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "`{cmd}`: {err}");
        assert!(
            err.contains(&expected) && err.contains("size 0") && err.contains("a.h5"),
            "`{cmd}`: {err}"
        );
        assert_eq!(err.trim_end().lines().count(), 1, "`{cmd}`: {err}");
    }
    unchanged_after_failure(&a, &[&"run", &"decode", &a], &[&expected]);
}
