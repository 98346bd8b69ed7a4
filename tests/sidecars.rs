//! The archive's bulky groups in sidecar files (docs/format.md, "Sidecars"): commits cost
//! what a stage writes, one writer at a time, and only checksummed files inside the
//! subject's own folder are ever followed.

mod common;
use common::*;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// The analytic phantom at two stations, one position each, 640×512 cameras, decoded.
fn decoded(dir: &Path) -> PathBuf {
    let a = dir.join("a.h5");
    analytic_decoded(&a, 2, &[&"--camera", &"640x512"]);
    a
}

fn stations(a: &Path) -> Vec<String> {
    rangebody::archive::Archive::open(a).unwrap().stations()
}

fn sidecar_files(a: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(rangebody::archive::sidecar::folder(a))
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| !n.starts_with('.'))
        .collect();
    v.sort();
    v
}

fn records(a: &Path, stage: &str) -> Vec<String> {
    rangebody::archive::Archive::open(a)
        .unwrap()
        .records()
        .into_iter()
        .filter(|r| r.stage == stage)
        .map(|r| r.output)
        .collect()
}

#[test]
fn bulky_groups_live_in_sidecars_and_a_commit_leaves_them_alone() {
    let d = tempfile::tempdir().unwrap();
    let a = decoded(d.path());
    // the cameras simulate asks for, the field of view of the default one
    {
        let ar = rangebody::archive::Archive::open(&a).unwrap();
        let cam = ar.read_station(&stations(&a)[0]).unwrap().camera;
        assert_eq!((cam.width, cam.height), (640, 512));
        assert!((cam.k[(0, 0)] - 1200.0).abs() < 1e-9, "{}", cam.k);
        assert_eq!(
            ar.read_capture(&stations(&a)[0], "pos0")
                .unwrap()
                .frames
                .shape()[1..],
            [512, 640]
        );
    }
    let o = run(&[
        &"simulate",
        &d.path().join("x.h5"),
        &"--phantom",
        &"analytic",
        &"--camera",
        &"32x32",
    ]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("64x48"));
    // two captures and two decodes, each in a file of its own; the root holds the rest
    let files = sidecar_files(&a);
    assert_eq!(files.len(), 4, "{files:?}");
    assert_eq!(
        files.iter().filter(|f| f.starts_with("captures-")).count(),
        2
    );
    assert_eq!(files.iter().filter(|f| f.starts_with("decode-")).count(), 2);
    let side: u64 = files
        .iter()
        .map(|f| {
            std::fs::metadata(rangebody::archive::sidecar::folder(&a).join(f))
                .unwrap()
                .len()
        })
        .sum();
    let root = std::fs::metadata(&a).unwrap().len();
    assert!(side > 10 * root, "sidecars {side} bytes, root {root}");
    // a later stage writes new sidecars for its own groups and leaves the others' bytes
    let before = subject_files(&a);
    let times = |a: &Path| -> Vec<(String, std::time::SystemTime)> {
        sidecar_files(a)
            .into_iter()
            .map(|f| {
                let m = std::fs::metadata(rangebody::archive::sidecar::folder(a).join(&f)).unwrap();
                (f, m.modified().unwrap())
            })
            .collect()
    };
    let untouched = times(&a);
    ok(&[&"run", &"triangulate", &a]);
    // the committed sidecars it read were not even opened for writing
    for (f, t) in &untouched {
        assert!(times(&a).contains(&(f.clone(), *t)), "{f} touched");
    }
    for (name, sum) in &before {
        if name != "." {
            assert_eq!(subject_files(&a).get(name), Some(sum), "{name} changed");
        }
    }
    assert_eq!(sidecar_files(&a).len(), 6);
    ok(&[&"verify", &a]);
    ok(&[&"validate", &a]);
    // rewriting a group replaces its sidecar; the replaced one goes a commit later
    let st = stations(&a);
    ok(&[
        &"run",
        &"decode",
        &a,
        &"--station",
        &st[0],
        &"--param",
        &"stripe_smooth=1",
    ]);
    let after = sidecar_files(&a);
    assert_eq!(
        after.len(),
        7,
        "the replaced sidecar is kept one commit: {after:?}"
    );
    ok(&[&"run", &"triangulate", &a, &"--station", &st[0]]);
    // kept: 2 captures, 2 decodes, 2 ranges, and the range just replaced
    assert_eq!(sidecar_files(&a).len(), 7, "{:?}", sidecar_files(&a));
    ok(&[&"run", &"fuse", &a, &"--voxel", &"3"]);
    assert_eq!(sidecar_files(&a).len(), 6, "{:?}", sidecar_files(&a));
    ok(&[&"verify", &a]);
}

#[test]
fn pack_and_unpack_round_trip() {
    let d = tempfile::tempdir().unwrap();
    let a = decoded(d.path());
    let packed = d.path().join("packed.h5");
    ok(&[&"pack", &a, &packed]);
    assert!(!rangebody::archive::sidecar::folder(&packed).exists());
    {
        let f = hdf5_metno::File::open(&packed).unwrap();
        let links = rangebody::archive::sidecar::external_links(&f).unwrap();
        assert!(links.is_empty(), "{links:?}");
        assert!(
            f.attr("sidecars").is_err(),
            "a packed file lists no sidecars"
        );
    }
    // a packed archive is an archive: it verifies (the same checksums) and stages run on it
    ok(&[&"verify", &packed]);
    let back = d.path().join("back.h5");
    ok(&[&"unpack", &packed, &back]);
    assert_eq!(sidecar_files(&back).len(), 4);
    ok(&[&"verify", &back]);
    ok(&[&"validate", &back]);
    // the same datasets, the same bytes
    let sums = |p: &Path| {
        let ar = rangebody::archive::Archive::open(p).unwrap();
        ar.datasets_under("/")
            .into_iter()
            .map(|ds| {
                let s = rangebody::archive::dataset_checksum(&ar, &ds).unwrap();
                (ds, s)
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(sums(&a), sums(&back));
    assert_eq!(sums(&a), sums(&packed));
    // neither overwrites
    fails(&[&"pack", &a, &packed], &["already exists"]);
    fails(&[&"unpack", &packed, &back], &["already exists"]);
    // an archive copied by `copy` is a subject of its own
    let c = d.path().join("c.h5");
    ok(&[&"copy", &a, &c]);
    ok(&[&"verify", &c]);
    ok(&[&"run", &"triangulate", &c]);
    ok(&[&"verify", &a]);
    assert_eq!(records(&a, "triangulate").len(), 0);
    assert_eq!(records(&c, "triangulate").len(), 2);
}

/// Holds the writer lock of `a` as another process would, saying who it is.
fn hold_lock(a: &Path) -> std::fs::File {
    use std::io::Write;
    use std::os::unix::io::AsRawFd;
    let name = a.file_name().unwrap().to_string_lossy().into_owned();
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(true)
        .open(a.with_file_name(format!(".{name}.lock")))
        .unwrap();
    // SAFETY: an open descriptor; flock takes no pointers.
    assert_eq!(unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX) }, 0);
    write!(f, "process 4242 (the test's hand)").unwrap();
    f
}

#[test]
fn one_writer_at_a_time_and_readers_never_wait() {
    let d = tempfile::tempdir().unwrap();
    let a = decoded(d.path());
    ok(&[&"run", &"triangulate", &a]);
    let st = stations(&a);
    // two stages started at once: both results are recorded
    let spawn = |args: &[&str]| {
        Command::new(bin())
            .arg("--quiet")
            .args(args)
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let ap = a.to_str().unwrap();
    let s0 = &st[0];
    let s1 = &st[1];
    for _round in 0..3 {
        let one = spawn(&[
            "run",
            "decode",
            ap,
            "--station",
            s0,
            "--param",
            "stripe_smooth=1",
        ]);
        let two = spawn(&[
            "run",
            "decode",
            ap,
            "--station",
            s1,
            "--param",
            "stripe_smooth=1",
        ]);
        for c in [one, two] {
            let o = c.wait_with_output().unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        }
        let ar = rangebody::archive::Archive::open(&a).unwrap();
        for s in [s0, s1] {
            let p = format!("/decode/{s}/pos0");
            let r = ar
                .records()
                .into_iter()
                .find(|r| r.stage == "decode" && r.output == p)
                .unwrap_or_else(|| panic!("{p} not recorded"));
            assert_eq!(r.parameters["stripe_smooth"], 1, "{p}: {:?}", r.parameters);
        }
        drop(ar);
        // back to the defaults for the next round
        ok(&[&"run", &"decode", &a]);
    }
    ok(&[&"verify", &a, &"--stage", &"decode"]);

    // while another process writes: --no-wait refuses naming it, readers go on
    let held = hold_lock(&a);
    let before = subject_files(&a);
    let t0 = Instant::now();
    fails(
        &[&"--no-wait", &"run", &"decode", &a],
        &[
            "is being written by process 4242 (the test's hand)",
            "--no-wait",
        ],
    );
    assert!(t0.elapsed() < Duration::from_secs(20));
    ok(&[&"inspect", &a]);
    ok(&[&"verify", &a, &"--stage", &"decode"]);
    ok(&[
        &"export",
        &a,
        &format!("range/{s0}/pos0"),
        &d.path().join("r.ply"),
    ]);
    assert_kept(&before, &a, "refused writer");
    // a writer that may wait waits, says for whom, and goes on once the lock is free
    let waiting = spawn(&["run", "fuse", ap, "--voxel", "3"]);
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(
        records(&a, "fuse").len(),
        0,
        "wrote while the lock was held"
    );
    drop(held);
    let o = waiting.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("waiting"), "--quiet waits quietly: {err}");
    assert_eq!(records(&a, "fuse").len(), 1);
}

/// Points the link at `object` (e.g. /captures/S/P) to `file` instead, as a hostile
/// archive would.
fn relink(a: &Path, object: &str, file: &str) {
    let f = open_unlocked(a);
    let (parent, last) = object.trim_start_matches('/').rsplit_once('/').unwrap();
    let g = f.group(parent).unwrap();
    g.unlink(last).unwrap();
    g.link_external(file, object, last).unwrap();
}

/// Every command that reads an archive refuses `a`, naming `needles`, within a bound
/// (a command that opened a FIFO planted outside would hang).
fn all_refuse(a: &Path, out: &Path, needles: &[&str]) {
    let cmds: Vec<Vec<std::ffi::OsString>> = vec![
        vec!["inspect".into(), a.into()],
        vec!["validate".into(), a.into()],
        vec![
            "export".into(),
            a.into(),
            "all".into(),
            out.join("x").into(),
        ],
        vec!["run".into(), "triangulate".into(), a.into()],
        vec!["run".into(), "decode".into(), a.into()],
        vec!["pack".into(), a.into(), out.join("p.h5").into()],
        vec!["copy".into(), a.into(), out.join("c.h5").into()],
        vec!["preview".into(), a.into(), out.join("pv").into()],
    ];
    for c in cmds {
        let mut child = Command::new(bin())
            .arg("--quiet")
            .args(&c)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        while child.try_wait().unwrap().is_none() {
            if t0.elapsed() > Duration::from_secs(60) {
                let _ = child.kill();
                panic!("{c:?} hung: it opened what it must not");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let o = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{c:?} accepted it");
        assert!(!err.contains("panicked"), "{c:?}: {err}");
        for n in needles {
            assert!(err.contains(n), "{c:?}: '{n}' not in: {err}");
        }
    }
    assert!(!out.join("p.h5").exists() && !out.join("c.h5").exists());
}

#[test]
fn hostile_links_and_tampered_sidecars_are_refused_by_every_command() {
    let d = tempfile::tempdir().unwrap();
    let a = decoded(d.path());
    ok(&[&"run", &"triangulate", &a]);
    let st = stations(&a);
    let unit = format!("/captures/{}/pos0", st[0]);
    let pristine = Snapshot::of(&a);
    // outside the subject: a FIFO, which any open for reading would block on
    let outside = tempfile::tempdir().unwrap();
    let fifo = outside.path().join("bait.h5");
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: a NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0);
    let out = d.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    let side = rangebody::archive::sidecar::folder(&a);
    let leaf = sidecar_files(&a)
        .into_iter()
        .find(|f| f.starts_with(&format!("captures-{}-", st[0])))
        .unwrap();

    // an absolute path
    relink(&a, &unit, fifo.to_str().unwrap());
    all_refuse(&a, &out, &["refused", "subject's folder a.h5.d/"]);
    pristine.restore();
    // a `..` out of the folder, and one that comes back into it
    relink(&a, &unit, "a.h5.d/../../bait.h5");
    all_refuse(&a, &out, &["refused", "'..'"]);
    pristine.restore();
    relink(&a, &unit, &format!("a.h5.d/../a.h5.d/{leaf}"));
    all_refuse(&a, &out, &["refused"]);
    pristine.restore();
    // another folder beside it
    relink(&a, &unit, &format!("b.h5.d/{leaf}"));
    all_refuse(&a, &out, &["refused"]);
    pristine.restore();
    // a file in the folder that the archive does not list
    std::fs::copy(side.join(&leaf), side.join("planted.h5")).unwrap();
    relink(&a, &unit, "a.h5.d/planted.h5");
    all_refuse(&a, &out, &["not in the archive's list of sidecars"]);
    pristine.restore();
    std::fs::remove_file(side.join("planted.h5")).unwrap();
    // a listed sidecar replaced by a symbolic link to the outside
    std::fs::remove_file(side.join(&leaf)).unwrap();
    std::os::unix::fs::symlink(&fifo, side.join(&leaf)).unwrap();
    all_refuse(&a, &out, &["not a regular file"]);
    pristine.restore();
    ok(&[&"verify", &a]);

    // a sidecar whose bytes changed (one bit, same size): every command refuses it ...
    let p = side.join(&leaf);
    let mut bytes = std::fs::read(&p).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 1;
    std::fs::remove_file(&p).unwrap();
    std::fs::write(&p, &bytes).unwrap();
    all_refuse(
        &a,
        &out,
        &["checksum differs from the one the archive recorded"],
    );
    // ... but verify, whose finding it is: it names the sidecar and exits 2
    let o = run(&[&"verify", &a, &"--json"]);
    assert_eq!(o.status.code(), Some(2));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let first = &v["problems"][0];
    assert_eq!(first["kind"], "tampered", "{v}");
    assert_eq!(first["object"], unit.as_str(), "{v}");
    // cut short
    std::fs::remove_file(&p).unwrap();
    std::fs::write(&p, &bytes[..mid]).unwrap();
    all_refuse(&a, &out, &["bytes, the archive recorded"]);
    pristine.restore();
    ok(&[&"verify", &a]);
    // the FIFO was never opened: a writer to it now finds no reader
    let w = std::fs::OpenOptions::new()
        .write(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(&fifo);
    assert!(w.is_err(), "something holds the FIFO open");
}

use std::os::unix::fs::OpenOptionsExt;

/// What the stages record and compare is what HDF5 reads: every recorded checksum of
/// every record (outputs, and inputs, unchanged since) is the one computed through HDF5's
/// own reader and filters, for the streamed writes and reads of the frames, the decode's
/// u8/u16/f32 maps and the range images; and a capture read back through the streamed
/// chunk reader equals HDF5's read of it.
#[test]
fn recorded_checksums_and_streamed_reads_are_what_hdf5_reads() {
    use rangebody::archive::{dataset_checksum, Archive};
    let d = tempfile::tempdir().unwrap();
    let a = decoded(d.path());
    ok(&[&"run", &"triangulate", &a]);
    let ar = Archive::open(&a).unwrap();
    let mut n = 0;
    for r in ar.records() {
        for (path, want) in r.outputs.iter().chain(&r.inputs) {
            let got = dataset_checksum(&ar, path.trim_start_matches('/')).unwrap();
            assert_eq!(&got, want, "{path} in the record of {}", r.output);
            n += 1;
        }
    }
    assert!(n > 50, "{n} checksums");
    let st = &stations(&a)[0];
    let cap = ar.read_capture(st, "pos0").unwrap();
    let f = rangebody::archive::h5::open(&a).unwrap();
    let h5: Vec<u8> = f
        .dataset(&format!("captures/{st}/pos0/frames"))
        .unwrap()
        .read_raw::<u8>()
        .unwrap();
    match cap.frames {
        rangebody::capture::Frames::U8(fr) => assert_eq!(fr.as_slice().unwrap(), &h5[..]),
        _ => panic!("8-bit frames"),
    }
}
