//! The real structured-light captures of ../shared/data/procam-chessboard, end to end
//! through the CLI, checked against the physical truth that the board is a plane.

mod common;
use common::*;
use nalgebra::{Matrix3, Vector3};
use rangebody::archive::Archive;
use std::path::PathBuf;
use std::sync::OnceLock;

/// One archive with all three captures decoded and triangulated by the CLI.
fn archive() -> &'static PathBuf {
    static A: OnceLock<PathBuf> = OnceLock::new();
    A.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap().keep();
        let a = archive_with_calibration(&dir);
        for k in 0..3 {
            import_board(&a, &format!("capture_{k}"), &format!("pos{k}"));
        }
        ok(&[&"run", &"decode", &a]);
        ok(&[&"run", &"triangulate", &a]);
        a
    })
}

/// (fraction of board pixels with a point, plane RMS in mm) for capture k.
fn board_plane(k: usize) -> (f64, f64, usize) {
    common::board_plane(archive(), k)
}

#[test]
fn capture_0_board_is_a_plane() {
    let (frac, rms, n) = board_plane(0);
    eprintln!(
        "capture_0: {:.1}% of board pixels valid ({n}), plane rms {rms:.3} mm",
        100.0 * frac
    );
    assert!(frac >= 0.60, "valid fraction {frac}");
    assert!(rms <= 0.7, "plane rms {rms} mm");
}

#[test]
fn capture_1_board_is_a_plane() {
    let (frac, rms, n) = board_plane(1);
    eprintln!(
        "capture_1: {:.1}% of board pixels valid ({n}), plane rms {rms:.3} mm",
        100.0 * frac
    );
    assert!(frac >= 0.60, "valid fraction {frac}");
    assert!(rms <= 0.7, "plane rms {rms} mm");
}

#[test]
fn capture_2_board_is_a_plane() {
    let (frac, rms, n) = board_plane(2);
    eprintln!(
        "capture_2: {:.1}% of board pixels valid ({n}), plane rms {rms:.3} mm",
        100.0 * frac
    );
    assert!(frac >= 0.60, "valid fraction {frac}");
    assert!(rms <= 0.7, "plane rms {rms} mm");
}

/// A plain per-pixel decoder, written here independently of the library: OpenCV's rule.
fn reference_decode(dir: &std::path::Path) -> (Vec<u16>, Vec<bool>, usize, usize) {
    let frames: Vec<image::GrayImage> = (0..42)
        .map(|i| {
            image::open(dir.join(format!("graycode_{i:02}.png")))
                .unwrap()
                .to_luma8()
        })
        .collect();
    let (w, h) = frames[0].dimensions();
    let mut code = vec![0u16; (w * h) as usize];
    let mut valid = vec![false; (w * h) as usize];
    for y in 0..h {
        for x in 0..w {
            let px = |f: usize| frames[f].get_pixel(x, y)[0] as i32;
            let i = (y * w + x) as usize;
            if px(40) - px(41) <= 40 {
                continue;
            }
            let mut gray = 0u32;
            let mut ok = true;
            for bit in 0..10 {
                let (p, q) = (px(20 + 2 * bit), px(21 + 2 * bit));
                ok &= (p - q).abs() > 5;
                gray = (gray << 1) | (p > q) as u32;
            }
            // Gray → binary, one bit at a time
            let mut bin = 0u32;
            let mut prev = 0u32;
            for bit in (0..10).rev() {
                prev ^= (gray >> bit) & 1;
                bin |= prev << bit;
            }
            if ok {
                code[i] = bin as u16;
                valid[i] = true;
            }
        }
    }
    (code, valid, w as usize, h as usize)
}

#[test]
fn decode_agrees_with_reference_decoder() {
    let dir = tempfile::tempdir().unwrap();
    let a = archive_with_calibration(dir.path());
    import_board(&a, "capture_0", "pos0");
    ok(&[&"run", &"decode", &a, &"--param", &"preset=opencv"]);
    let (rc, rv, w, h) = reference_decode(&board().join("capture_0"));
    let ar = Archive::open(&a).unwrap();
    let d = ar.read_decoded("station0", "pos0").unwrap();
    let row = d.axis(rangebody::capture::Axis::Row).unwrap();
    assert_eq!(row.code.dim(), (h, w));
    let (mut both, mut agree, mut either) = (0usize, 0usize, 0usize);
    for (i, (&c, &v)) in row.code.iter().zip(row.valid.iter()).enumerate() {
        let ours = v != 0;
        if ours || rv[i] {
            either += 1;
        }
        if ours && rv[i] {
            both += 1;
            if c == rc[i] {
                agree += 1;
            }
        }
    }
    let frac = agree as f64 / either as f64;
    eprintln!("reference agreement: {agree} of {either} valid pixels ({both} valid in both)");
    assert!(
        either > 500_000,
        "reference decoder found too few valid pixels: {either}"
    );
    assert!(frac >= 0.999, "agreement {frac}");

    // the default (along-stripe averaged) decode keeps the reference's codes where both are valid
    ok(&[&"run", &"decode", &a]);
    let d = Archive::open(&a)
        .unwrap()
        .read_decoded("station0", "pos0")
        .unwrap();
    let row = d.axis(rangebody::capture::Axis::Row).unwrap();
    let (mut n, mut same) = (0usize, 0usize);
    for (i, (&c, &v)) in row.code.iter().zip(row.valid.iter()).enumerate() {
        if v != 0 && rv[i] {
            n += 1;
            same += (c == rc[i]) as usize;
        }
    }
    eprintln!("default decode vs reference: {same} of {n} agree");
    assert!(
        same as f64 / n as f64 >= 0.99,
        "default decode disagrees with the reference: {same}/{n}"
    );
}

#[test]
fn archive_validates_and_records_provenance() {
    let o = ok(&[&"validate", archive()]);
    let _ = o;
    let a = Archive::open(archive()).unwrap();
    let t = a.tree().unwrap();
    let rec = &t["children"]["provenance"]["children"]["triangulate"]["attributes"]["records"];
    let r = &rec["/range/station0/pos1"];
    assert!(r["inputs"]["/decode/station0/pos1/row"]
        .as_str()
        .unwrap()
        .starts_with("sha256:"));
    assert!(r["outputs"]["/range/station0/pos1/points"]
        .as_str()
        .unwrap()
        .starts_with("sha256:"));
    // provenance checksums match the data
    let now = rangebody::archive::dataset_checksum(&a, "range/station0/pos1/points").unwrap();
    assert_eq!(
        r["outputs"]["/range/station0/pos1/points"]
            .as_str()
            .unwrap(),
        now
    );
}

#[test]
fn normals_are_the_board_normal_and_face_the_camera() {
    let a = Archive::open(archive()).unwrap();
    for k in 0..3 {
        let r = a.read_range("station0", &format!("pos{k}")).unwrap();
        let n = r.normals.as_ref().expect("triangulate writes normals");
        let (rows, cols) = r.shape();
        let (mut pts, mut nrm) = (Vec::new(), Vec::new());
        for y in 0..rows {
            for x in 0..cols {
                if inside(&BOARD[k], x as f64, y as f64) && r.valid[(y, x)] != 0 {
                    pts.push(Vector3::new(
                        r.points[(y, x, 0)] as f64,
                        r.points[(y, x, 1)] as f64,
                        r.points[(y, x, 2)] as f64,
                    ));
                    nrm.push(Vector3::new(
                        n[(y, x, 0)] as f64,
                        n[(y, x, 1)] as f64,
                        n[(y, x, 2)] as f64,
                    ));
                }
            }
        }
        let mean = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
        let mut cov = Matrix3::zeros();
        for p in &pts {
            cov += (p - mean) * (p - mean).transpose();
        }
        let e = cov.symmetric_eigen();
        let mut plane = e.eigenvectors.column(e.eigenvalues.imin()).into_owned();
        // the camera is at the world origin (upright pose): the board normal faces it
        if plane.dot(&(-mean)) < 0.0 {
            plane = -plane;
        }
        let have: Vec<&Vector3<f64>> = nrm.iter().filter(|v| v.x.is_finite()).collect();
        let mut ang: Vec<f64> = have
            .iter()
            .map(|v| v.dot(&plane).clamp(-1.0, 1.0).acos().to_degrees())
            .collect();
        ang.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let present = have.len() as f64 / nrm.len() as f64;
        let median = ang[ang.len() / 2];
        let facing = ang.iter().filter(|&&a| a < 90.0).count() as f64 / ang.len() as f64;
        eprintln!("capture_{k}: normals on {:.1}% of board points, median {median:.2}° from the plane normal", 100.0 * present);
        assert!(
            present >= 0.9 && median < 6.0 && facing > 0.999,
            "capture {k}: {present} {median} {facing}"
        );
        for v in have {
            assert!((v.norm() - 1.0).abs() < 1e-5);
        }
    }
}

/// capture_0's frames written again as cameras write them, into `dst`: each frame's
/// luma passed to `write(frame, path_without_extension)`.
fn rewrite_capture_0(dst: &std::path::Path, write: impl Fn(&image::GrayImage, &std::path::Path)) {
    std::fs::create_dir_all(dst).unwrap();
    for i in 0..42 {
        let f = image::open(board().join(format!("capture_0/graycode_{i:02}.png")))
            .unwrap()
            .to_luma8();
        write(&f, &dst.join(format!("graycode_{i:02}")));
    }
}

fn write_jpeg(f: &image::GrayImage, stem: &std::path::Path) {
    let out = std::fs::File::create(stem.with_extension("jpg")).unwrap();
    image::codecs::jpeg::JpegEncoder::new_with_quality(std::io::BufWriter::new(out), 95)
        .encode_image(f)
        .unwrap();
}

/// A 16-bit TIFF of the 8-bit frame: v·257 maps 0…255 onto 0…65535.
fn write_tiff16(f: &image::GrayImage, stem: &std::path::Path) {
    let (w, h) = f.dimensions();
    let wide = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(w, h, |x, y| {
        image::Luma([f.get_pixel(x, y)[0] as u16 * 257])
    });
    wide.save(stem.with_extension("tif")).unwrap();
}

/// The row codes of `/decode/station0/pos0` and their valid mask.
fn row_codes(a: &std::path::Path) -> (Vec<u16>, Vec<bool>) {
    let d = Archive::open(a)
        .unwrap()
        .read_decoded("station0", "pos0")
        .unwrap();
    let row = d.axis(rangebody::capture::Axis::Row).unwrap();
    (
        row.code.iter().copied().collect(),
        row.valid.iter().map(|&v| v != 0).collect(),
    )
}

/// (pixels valid in either, of those valid in both with equal codes, fraction agreeing)
fn agreement(a: &(Vec<u16>, Vec<bool>), b: &(Vec<u16>, Vec<bool>)) -> (usize, usize, f64) {
    let (mut either, mut same) = (0usize, 0usize);
    for i in 0..a.0.len() {
        if a.1[i] || b.1[i] {
            either += 1;
            same += (a.1[i] && b.1[i] && a.0[i] == b.0[i]) as usize;
        }
    }
    (either, same, same as f64 / either as f64)
}

/// JPEG and 16-bit TIFF folders, made from the real chessboard PNGs, import, decode and
/// triangulate: the 16-bit TIFF decodes as its PNG does, the JPEG (quality 95) nearly so,
/// and both boards are planes.
#[test]
fn jpeg_and_16_bit_tiff_captures_measure_the_board() {
    let dir = tempfile::tempdir().unwrap();
    let png = archive_with_calibration(&subdir(dir.path(), "png"));
    import_board(&png, "capture_0", "pos0");
    ok(&[&"run", &"decode", &png]);
    let reference = row_codes(&png);
    for (name, write) in [
        (
            "jpeg",
            write_jpeg as fn(&image::GrayImage, &std::path::Path),
        ),
        ("tiff16", write_tiff16),
    ] {
        let frames = dir.path().join(format!("{name}_frames"));
        rewrite_capture_0(&frames, write);
        let a = archive_with_calibration(&subdir(dir.path(), name));
        ok(&[
            &"import",
            &"captures",
            &a,
            &frames,
            &"--station",
            &"station0",
            &"--position",
            &"pos0",
        ]);
        let depth = Archive::open(&a)
            .unwrap()
            .read_capture("station0", "pos0")
            .unwrap()
            .frames
            .bit_depth();
        assert_eq!(depth, if name == "jpeg" { 8 } else { 16 }, "{name}");
        ok(&[&"run", &"decode", &a]);
        ok(&[&"run", &"triangulate", &a]);
        let (either, same, frac) = agreement(&reference, &row_codes(&a));
        let (valid, rms, n) = common::board_plane(&a, 0);
        eprintln!(
            "{name}: row codes equal to the PNG's on {same} of {either} pixels ({:.3} %); board {:.1} % valid ({n}), plane rms {rms:.3} mm",
            100.0 * frac,
            100.0 * valid
        );
        let need = if name == "jpeg" { 0.95 } else { 0.999 };
        assert!(frac >= need, "{name}: codes agree on {frac}, need {need}");
        assert!(valid >= 0.60, "{name}: valid fraction {valid}");
        assert!(rms <= 0.7, "{name}: plane rms {rms} mm");
    }
}

/// A folder mixing formats, or depths, is refused with one line naming a file of each.
#[test]
fn mixed_capture_folders_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let a = archive_with_calibration(dir.path());
    let mixed = dir.path().join("mixed");
    rewrite_capture_0(&mixed, |f, stem| {
        if stem.ends_with("graycode_07") {
            write_jpeg(f, stem)
        } else {
            f.save(stem.with_extension("png")).unwrap()
        }
    });
    let import = |d: &std::path::Path, needles: &[&str]| {
        fails(
            &[&"import", &"captures", &a, &d, &"--station", &"station0"],
            needles,
        )
    };
    import(
        &mixed,
        &[
            "mixed frame formats",
            "graycode_00.png is PNG",
            "graycode_07.jpg is JPEG",
        ],
    );
    let depths = dir.path().join("depths");
    rewrite_capture_0(&depths, |f, stem| {
        if stem.ends_with("graycode_30") {
            write_tiff16(f, stem)
        } else {
            let out = std::fs::File::create(stem.with_extension("tiff")).unwrap();
            image::ImageEncoder::write_image(
                image::codecs::tiff::TiffEncoder::new(std::io::BufWriter::new(out)),
                f.as_raw(),
                f.width(),
                f.height(),
                image::ExtendedColorType::L8,
            )
            .unwrap();
        }
    });
    // graycode_30.tif and the others' .tiff are one format: the depth is what differs
    import(
        &depths,
        &[
            "graycode_30.tif",
            "16 bits",
            "graycode_00.tiff",
            "one depth",
        ],
    );
    // nothing was written
    assert!(!Archive::open(&a).unwrap().exists("captures/station0/pos0"));
}

/// `root/name`, made.
fn subdir(root: &std::path::Path, name: &str) -> PathBuf {
    let d = root.join(name);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Logging is off by default (a command's stderr stays empty, so its one-line errors stay
/// one line); -v logs each job's timings and summary, RUST_LOG the debug records too.
#[test]
fn verbose_logs_the_stage_and_is_off_by_default() {
    let dir = tempfile::tempdir().unwrap();
    let a = archive_with_calibration(dir.path());
    import_board(&a, "capture_0", "pos0");
    let run = |args: &[&str], env: Option<&str>| {
        let mut c = std::process::Command::new(bin());
        c.args(args).arg(&a).env_remove("RUST_LOG");
        if let Some(e) = env {
            c.env("RUST_LOG", e);
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    assert_eq!(run(&["--quiet", "run", "decode"], None), "");
    let info = run(&["--quiet", "-v", "run", "decode"], None);
    for needle in [
        "INFO",
        "decode: 1 job(s)",
        "decode decode/station0/pos0: read",
        "computed",
        "valid pixels",
        "written in",
        "decode: done in",
    ] {
        assert!(info.contains(needle), "-v should log '{needle}': {info}");
    }
    assert!(!info.contains("DEBUG"), "{info}");
    let debug = run(&["--quiet", "run", "triangulate"], Some("rangebody=debug"));
    assert!(
        debug.contains("DEBUG") && debug.contains("parameters {"),
        "{debug}"
    );
}
