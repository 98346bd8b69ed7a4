//! Captures leave the archive and come back: a PNG folder exported by `export` imports into
//! the same frames and layout, bit for bit, for the real 8-bit chessboard capture and for a
//! 16-bit one; the `.vtkhdf` image stack holds the same frames (rows upright). pyvista's
//! readings of the `.vti` and `.vtkhdf` stacks are checked in tests/python/check_clients.py.

mod common;
use common::*;
use hdf5_metno as hdf5;
use rangebody::archive::{dataset_checksum, Archive};
use std::path::Path;

fn frames_and_layout(a: &Path) -> (String, rangebody::capture::FrameLayout) {
    let ar = Archive::open(a).unwrap();
    (
        dataset_checksum(&ar, "captures/station0/pos0/frames").unwrap(),
        ar.read_layout("station0", "pos0").unwrap(),
    )
}

/// export → PNG folder → import into a new archive: the same frames and layout; and the
/// .vtkhdf stack read back through HDF5 holds the frames with their rows reversed.
fn round_trip(dir: &Path, a: &Path) {
    let folder = dir.join("out_png");
    ok(&[&"export", &a, &"captures/station0/pos0", &folder]);
    let b = dir.join("back.h5");
    ok(&[&"new", &b, &"--subject", &"back"]);
    ok(&[
        &"import",
        &"captures",
        &b,
        &folder,
        &"--station",
        &"station0",
        &"--layout",
        &folder.join("layout.json"),
    ]);
    assert_eq!(frames_and_layout(a), frames_and_layout(&b));
    // a second export into the same, now full, folder is refused rather than mixed
    fails(
        &[&"export", &a, &"captures/station0/pos0", &folder],
        &["out_png", "not empty"],
    );

    let stack = dir.join("stack.vtkhdf");
    ok(&[&"export", &a, &"captures/station0/pos0", &stack]);
    let cap = Archive::open(a)
        .unwrap()
        .read_capture("station0", "pos0")
        .unwrap();
    let [n, h, w] = cap.frames.shape();
    let f = hdf5::File::open(&stack).unwrap();
    let extent: Vec<i64> = f
        .group("VTKHDF")
        .unwrap()
        .attr("WholeExtent")
        .unwrap()
        .read_raw()
        .unwrap();
    assert_eq!(extent, [0, w as i64 - 1, 0, h as i64 - 1, 0, n as i64 - 1]);
    let ds = f.dataset("VTKHDF/PointData/intensity").unwrap();
    macro_rules! same {
        ($t:ty, $frames:expr) => {{
            let got: Vec<$t> = ds.read_raw().unwrap();
            assert_eq!(got.len(), n * h * w);
            for k in 0..n {
                for y in 0..h {
                    let row = &got[(k * h + (h - 1 - y)) * w..][..w];
                    let want: Vec<$t> = $frames
                        .slice(ndarray::s![k, y, ..])
                        .iter()
                        .copied()
                        .collect();
                    assert_eq!(row, &want[..], "frame {k} row {y}");
                }
            }
        }};
    }
    match &cap.frames {
        rangebody::capture::Frames::U8(fr) => same!(u8, fr),
        rangebody::capture::Frames::U16(fr) => same!(u16, fr),
    }
}

#[test]
fn real_capture_round_trips_through_a_png_folder_and_a_vtkhdf_stack() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("a.h5");
    ok(&[&"new", &a, &"--subject", &"board"]);
    import_board(&a, "capture_0", "pos0");
    round_trip(d.path(), &a);
    // formats that do not hold an image stack are refused by name
    fails(
        &[
            &"export",
            &a,
            &"captures/station0/pos0",
            &d.path().join("x.ply"),
        ],
        &["captures export to .vti, .vtkhdf or .vtk", ".ply"],
    );
}

#[test]
fn sixteen_bit_capture_round_trips_bit_exact() {
    let d = tempfile::tempdir().unwrap();
    let src = d.path().join("cap8");
    let n = synthetic_capture(&src, 64, 48);
    // the same frames as 16-bit PNGs whose low bits vary too
    let cap16 = d.path().join("cap16");
    std::fs::create_dir_all(&cap16).unwrap();
    for i in 0..n {
        let g = image::open(src.join(format!("frame_{i:02}.png")))
            .unwrap()
            .to_luma8();
        let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(64, 48, |x, y| {
            image::Luma([
                g.get_pixel(x, y)[0] as u16 * 257 + ((x * 7 + y * 3 + i as u32) % 251) as u16
            ])
        });
        img.save(cap16.join(format!("frame_{i:02}.png"))).unwrap();
    }
    let a = d.path().join("a.h5");
    ok(&[&"new", &a, &"--subject", &"s16"]);
    ok(&[
        &"import",
        &"captures",
        &a,
        &cap16,
        &"--station",
        &"station0",
        &"--layout",
        &"opencv-graycode:64x48",
    ]);
    assert_eq!(
        Archive::open(&a)
            .unwrap()
            .read_capture("station0", "pos0")
            .unwrap()
            .frames
            .bit_depth(),
        16
    );
    round_trip(d.path(), &a);
}
