//! Deformation: the paper's loop on a fitted model, its properties measured from the
//! archive.

mod common;

/// A dev check on any archive with a pose: RB_DEFORM_ARCHIVE=… RB_DEFORM_POSE=…
#[test]
#[ignore]
fn a_stored_pose() {
    let a = std::env::var("RB_DEFORM_ARCHIVE").expect("RB_DEFORM_ARCHIVE");
    let p = std::env::var("RB_DEFORM_POSE").unwrap_or("p15".into());
    let c = common::deform::check_pose(std::path::Path::new(&a), &p);
    eprintln!("{c:?}");
}
