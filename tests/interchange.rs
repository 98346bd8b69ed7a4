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

/// A mesh or point cloud from elsewhere: the simulated skin exported as binary PLY, OBJ and
/// STL and a range image as PLY points come back through `import mesh` as truth and as range
/// data with the same numbers (bit for bit through the binary formats, to printed precision
/// through OBJ); --scale and --pose place it; the archive still verifies.
#[test]
fn meshes_and_point_clouds_import_as_truth_and_as_range_data() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("a.h5");
    analytic_ranges(&a, 1);
    let ar = Archive::open(&a).unwrap();
    let skin = ar.read_truth_mesh("skin").unwrap();
    let (st, pos) = ar.pairs("range")[0].clone();
    let range = ar.read_range(&st, &pos).unwrap();
    drop(ar);
    for ext in ["ply", "obj", "stl"] {
        let f = d.path().join(format!("skin.{ext}"));
        ok(&[&"export", &a, &"truth/skin", &f]);
        ok(&[
            &"import",
            &"mesh",
            &a,
            &f,
            &"--as",
            &"truth",
            &"--name",
            &format!("skin_{ext}"),
        ]);
        let back = Archive::open(&a)
            .unwrap()
            .read_truth_mesh(&format!("skin_{ext}"))
            .unwrap();
        assert_eq!(back.triangles.len(), skin.triangles.len(), "{ext}");
        // STL keeps each triangle's corners (a reader may merge shared ones): compare corners
        for (tb, ts) in back.triangles.iter().zip(&skin.triangles) {
            for k in 0..3 {
                let (p, q) = (
                    back.points.positions[tb[k] as usize],
                    skin.points.positions[ts[k] as usize],
                );
                if ext == "obj" {
                    for c in 0..3 {
                        assert!(
                            (p[c] - q[c]).abs() <= 1e-4 * q[c].abs().max(1.0),
                            "{ext}: {p:?} vs {q:?}"
                        );
                    }
                } else {
                    assert_eq!(p, q, "{ext}");
                }
            }
        }
        if ext == "ply" {
            assert_eq!(back, skin, "binary PLY: the same vertices and triangles");
        }
    }
    // scaled and moved: world = scale·(v + t) with the identity rotation
    let f = d.path().join("skin.ply");
    ok(&[
        &"import",
        &"mesh",
        &a,
        &f,
        &"--as",
        &"truth",
        &"--name",
        &"moved",
        &"--scale",
        &"2",
        &"--pose",
        &"1,2,3,0,0,0,1",
    ]);
    let moved = Archive::open(&a).unwrap().read_truth_mesh("moved").unwrap();
    for (p, q) in moved.points.positions.iter().zip(&skin.points.positions) {
        for (c, t) in [1.0f64, 2.0, 3.0].iter().enumerate() {
            let want = 2.0 * (q[c] as f64 + t);
            assert!(
                (p[c] as f64 - want).abs() <= 1e-4 * want.abs().max(1.0),
                "{p:?} vs {q:?}"
            );
        }
    }
    // a range image's points as PLY, back as range data (a 1 × N grid of the valid points)
    let f = d.path().join("points.ply");
    ok(&[&"export", &a, &format!("range/{st}/{pos}"), &f]);
    ok(&[
        &"import",
        &"mesh",
        &a,
        &f,
        &"--as",
        &"range",
        &"--station",
        &"other",
        &"--position",
        &"p",
    ]);
    let back = Archive::open(&a).unwrap().read_range("other", "p").unwrap();
    let want: Vec<[f32; 3]> = range
        .points
        .outer_iter()
        .zip(range.valid.outer_iter())
        .flat_map(|(pr, vr)| {
            pr.outer_iter()
                .zip(vr.iter())
                .filter(|(_, &v)| v != 0)
                .map(|(p, _)| [p[0], p[1], p[2]])
                .collect::<Vec<_>>()
        })
        .collect();
    assert_eq!(back.shape(), (1, want.len()));
    let got: Vec<[f32; 3]> = back
        .points
        .outer_iter()
        .next()
        .unwrap()
        .outer_iter()
        .map(|p| [p[0], p[1], p[2]])
        .collect();
    assert_eq!(got, want, "range points through binary PLY");
    // the fusion takes it, and every record still vouches for what it wrote
    ok(&[
        &"run",
        &"fuse",
        &a,
        &"--voxel",
        &"2",
        &"--station",
        &"other",
    ]);
    let o = run(&[&"verify", &a]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    fails(
        &[&"import", &"mesh", &a, &f, &"--as", &"skin"],
        &["--as skin", "truth or range"],
    );
    fails(
        &[
            &"import",
            &"mesh",
            &a,
            &d.path().join("none.ply"),
            &"--as",
            &"truth",
        ],
        &["none.ply"],
    );
}
