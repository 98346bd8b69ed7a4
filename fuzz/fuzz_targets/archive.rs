#![no_main]
//! Our archive reader on arbitrary bytes (seeded with small valid archives): open, validate,
//! the tree and the provenance, and every typed read of every group the file claims to
//! hold. An error or a value, never a panic, a hang or an allocation the file cannot
//! justify (a dataset's shape is checked against what its type needs before it is read).
use libfuzzer_sys::fuzz_target;
mod common;

fuzz_target!(|data: &[u8]| {
    let p = common::scratch("input.h5", data);
    let Ok(a) = rangebody::archive::Archive::open(&p) else {
        return;
    };
    let _ = rangebody::archive::validate(&a);
    let _ = a.tree();
    let _ = a.records();
    let _ = a.stale_records();
    for s in a.children("rig/stations") {
        let _ = a.read_station(&s);
    }
    for (s, q) in a.pairs("captures") {
        let _ = a.read_capture(&s, &q);
    }
    for (s, q) in a.pairs("decode") {
        let _ = a.read_decoded(&s, &q);
    }
    for (s, q) in a.pairs("range") {
        let _ = a.read_range(&s, &q);
    }
    for n in a.children("truth") {
        let _ = a.read_truth_mesh(&n);
    }
    let _ = a.read_truth_joints();
    let _ = a.read_fusion();
    let _ = a.read_skin();
    let _ = a.read_anatomy();
    for n in a.poses() {
        let _ = a.read_pose(&n);
    }
});
