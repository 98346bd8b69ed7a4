//! Deformation: the paper's loop on a fitted model, its properties measured from the
//! archive. The full pipeline's pose (simulate → … → fit → deform) is checked in
//! tests/simulate.rs; this file holds a dev check for any archive.

mod common;

/// RB_DEFORM_ARCHIVE=… [RB_DEFORM_POSE=…]: measures and checks a stored bent pose (a
/// development check, compiled with `--features dev-checks`).
#[cfg(feature = "dev-checks")]
#[test]
fn a_stored_pose() {
    let a = std::env::var("RB_DEFORM_ARCHIVE").expect("RB_DEFORM_ARCHIVE");
    let p = std::env::var("RB_DEFORM_POSE").unwrap_or("p15".into());
    let c = common::deform::check_pose(std::path::Path::new(&a), &p);
    common::deform::assert_pose_properties(&c);
}
