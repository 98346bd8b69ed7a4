//! Writes are atomic: a process killed in the middle of a stage leaves the previous
//! archive readable and byte-for-byte unchanged.

mod common;
use common::*;
use std::process::Command;
use std::time::{Duration, Instant};

#[test]
fn abort_before_commit_leaves_archive_unchanged() {
    let d = tempfile::tempdir().unwrap();
    let a = archive_with_calibration(d.path());
    let before = sha(&a);
    let o = Command::new(bin())
        .args(["--quiet", "import", "captures"])
        .arg(&a)
        .arg(board().join("capture_0"))
        .args(["--station", "station0"])
        .env("RANGEBODY_FAULT_BEFORE_COMMIT", "1")
        .output()
        .unwrap();
    assert!(!o.status.success(), "the fault hook must abort the process");
    assert_eq!(before, sha(&a), "archive changed by an aborted write");
    ok(&[&"validate", &a]);
    ok(&[&"inspect", &a]);
    ok(&[&"verify", &a]);
    // the capture's sidecar was written in full before the abort, and nothing links it
    let side = rangebody::archive::sidecar::folder(&a);
    let sidecars = || {
        std::fs::read_dir(&side)
            .map(|r| {
                r.flatten()
                    .filter(|e| e.file_name().to_string_lossy().ends_with(".h5"))
                    .count()
            })
            .unwrap_or(0)
    };
    assert_eq!(sidecars(), 1, "the aborted writer's sidecar");
    let ar = rangebody::archive::Archive::open(&a).unwrap();
    assert!(
        ar.pairs("captures").is_empty(),
        "{:?}",
        ar.pairs("captures")
    );
    drop(ar);
    // the dead writer's copy is removed by the next writer
    let temps = || {
        std::fs::read_dir(d.path())
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
            .count()
    };
    assert_eq!(temps(), 1, "the aborted writer leaves its copy");
    import_board(&a, "capture_0", "pos0");
    assert_eq!(temps(), 0, "stale copy not removed");
    // the next commit removes the orphan; the new capture has its own sidecar
    assert_eq!(sidecars(), 1, "orphan sidecar not removed");
    ok(&[&"verify", &a]);
}

#[test]
fn sigkill_mid_write_leaves_archive_unchanged() {
    let d = tempfile::tempdir().unwrap();
    let a = archive_with_calibration(d.path());
    import_board(&a, "capture_0", "pos0");
    let before = sha(&a);
    let files = subject_files(&a);
    // decode + write of a 42-frame capture: kill it once its temporary copy exists
    let mut killed_mid_write = 0;
    for _attempt in 0..5 {
        let mut child = Command::new(bin())
            .args(["--quiet", "import", "captures"])
            .arg(&a)
            .arg(board().join("capture_1"))
            .args(["--station", "station0", "--position", "pos1"])
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        let mut seen = false;
        while t0.elapsed() < Duration::from_secs(30) {
            let tmp = std::fs::read_dir(d.path())
                .unwrap()
                .filter_map(|e| e.ok())
                .any(|e| e.file_name().to_string_lossy().contains(".tmp-"));
            if tmp {
                seen = true;
                break;
            }
            if child.try_wait().unwrap().is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        if seen {
            std::thread::sleep(Duration::from_millis(30));
            let _ = child.kill(); // SIGKILL
            let status = child.wait().unwrap();
            if !status.success() {
                killed_mid_write += 1;
                assert_eq!(before, sha(&a), "archive changed by a killed write");
                assert_kept(&files, &a, "a killed write");
                ok(&[&"validate", &a]);
                ok(&[&"verify", &a]);
            }
        } else {
            let _ = child.kill();
            let _ = child.wait();
        }
        for e in std::fs::read_dir(d.path()).unwrap().flatten() {
            if e.file_name().to_string_lossy().contains(".tmp-") {
                std::fs::remove_file(e.path()).unwrap();
            }
        }
        if killed_mid_write > 0 {
            break;
        }
    }
    assert!(killed_mid_write > 0, "never caught the write in progress");
}
