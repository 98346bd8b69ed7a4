//! Calibration from the real procam-chessboard captures.

mod common;
use rangebody::calibrate::corners::{find_chessboard, CornerParams, Gray};
use rangebody::calibrate::projector::{calibrate_procam, corners_in_projector, ProcamView};
use rangebody::calibrate::zhang::{calibrate_camera, DistortionTerms, PlanarView};
use rangebody::capture::FrameLayout;
use rangebody::rig::CodedAxes;

fn white(k: usize) -> Gray {
    let p = common::board().join(format!("capture_{k}/graycode_40.png"));
    let img = image::open(&p).unwrap().into_luma8();
    let (w, h) = img.dimensions();
    Gray::new(
        w as usize,
        h as usize,
        img.into_raw().into_iter().map(f32::from).collect(),
    )
}

fn board_points(cols: usize, rows: usize, square: f64) -> Vec<[f64; 2]> {
    (0..rows)
        .flat_map(|j| (0..cols).map(move |i| [i as f64 * square, j as f64 * square]))
        .collect()
}

fn views() -> Vec<PlanarView> {
    (0..3)
        .map(|k| {
            let c = find_chessboard(&white(k), 9, 7, &CornerParams::default()).unwrap();
            PlanarView {
                object: board_points(9, 7, 75.0),
                image: c.points,
            }
        })
        .collect()
}

#[test]
fn corners_of_the_real_board_calibrate_the_camera() {
    let cal = calibrate_camera(&views(), DistortionTerms::Full).unwrap();
    eprintln!(
        "camera: fx {:.1} fy {:.1} cx {:.1} cy {:.1} dist {:?}; rms {:.3} px, per view {:?}",
        cal.lens[0],
        cal.lens[1],
        cal.lens[2],
        cal.lens[3],
        &cal.lens[4..],
        cal.rms,
        cal.view_rms
    );
    assert!(cal.rms < 0.5, "rms {}", cal.rms);
}

#[test]
fn camera_and_projector_from_the_real_captures() {
    let layout = FrameLayout::opencv_graycode(1024, 768);
    let mut pv = Vec::new();
    for (k, board) in views().into_iter().enumerate() {
        let (cap, _) = rangebody::import::read_capture_dir(
            &common::board().join(format!("capture_{k}")),
            layout.clone(),
        )
        .unwrap();
        let dec =
            rangebody::decode::decode(&cap, &rangebody::decode::DecodeParams::defaults_for(8))
                .unwrap();
        let codes = rangebody::calibrate::projector_codes(&dec, &layout);
        let projector = corners_in_projector(&codes, &board.image, 20);
        if std::env::var_os("RANGEBODY_DUMP_CORNERS").is_some() {
            let pj: Vec<[f64; 2]> = projector
                .iter()
                .map(|q| [q[0].unwrap_or(f64::NAN), q[1].unwrap_or(f64::NAN)])
                .collect();
            eprintln!("view {k} {:?} {:?}", board.image, pj);
        }
        pv.push(ProcamView { board, projector });
    }
    let c = calibrate_procam(
        &pv,
        (1024, 768),
        CodedAxes {
            column: true,
            row: true,
        },
        DistortionTerms::K1K2P1P2,
        DistortionTerms::K1K2P1P2,
    )
    .unwrap();
    eprintln!(
        "procam: camera rms {:.3} px, projector rms {:.3} px, per view {:?}, corners {:?}\n  camera {:?}\n  projector {:?}\n  R {:?} T {:?}",
        c.camera_rms, c.projector_rms, c.view_rms, c.projector_corners, c.camera, c.projector, c.cam_to_proj.r, c.cam_to_proj.t
    );
    assert!(c.camera_rms < 0.5 && c.projector_rms < 1.0);
}

/// Board-plane statistics of capture k: (plane-fit RMS, quadric-fit RMS, median
/// triangulated square along i and along j), from the points within 3 px of each corner.
fn board_geometry(
    archive: &std::path::Path,
    k: usize,
    corners: &[[f64; 2]],
) -> (f64, f64, f64, f64) {
    let (_, plane, _) = common::board_plane(archive, k);
    let a = rangebody::archive::Archive::open(archive).unwrap();
    let r = a.read_range("station0", &format!("pos{k}")).unwrap();
    let (rows, cols) = r.shape();
    // quadric fit over the board pixels, in the plane's own frame
    let mut pts = Vec::new();
    for y in 0..rows {
        for x in 0..cols {
            if common::inside(&common::BOARD[k], x as f64, y as f64) && r.valid[(y, x)] != 0 {
                pts.push(nalgebra::Vector3::new(
                    r.points[(y, x, 0)] as f64,
                    r.points[(y, x, 1)] as f64,
                    r.points[(y, x, 2)] as f64,
                ));
            }
        }
    }
    let n = pts.len() as f64;
    let mean = pts.iter().sum::<nalgebra::Vector3<f64>>() / n;
    let cov = pts.iter().fold(nalgebra::Matrix3::zeros(), |c, p| {
        c + (p - mean) * (p - mean).transpose()
    });
    let e = cov.symmetric_eigen();
    let mut order = [0, 1, 2];
    order.sort_by(|&x, &y| e.eigenvalues[y].total_cmp(&e.eigenvalues[x]));
    let ax = |i: usize| e.eigenvectors.column(order[i]).into_owned();
    let (u, v, w) = (ax(0), ax(1), ax(2));
    let mut ata = nalgebra::DMatrix::<f64>::zeros(6, 6);
    let mut atb = nalgebra::DVector::<f64>::zeros(6);
    let rows_of: Vec<([f64; 6], f64)> = pts
        .iter()
        .map(|p| {
            let d = p - mean;
            let (a, b) = (d.dot(&u) / 100.0, d.dot(&v) / 100.0);
            ([1.0, a, b, a * a, a * b, b * b], d.dot(&w))
        })
        .collect();
    for (row, z) in &rows_of {
        for i in 0..6 {
            atb[i] += row[i] * z;
            for j in 0..6 {
                ata[(i, j)] += row[i] * row[j];
            }
        }
    }
    let c = ata.lu().solve(&atb).unwrap();
    let ss: f64 = rows_of
        .iter()
        .map(|(row, z)| (z - (0..6).map(|i| row[i] * c[i]).sum::<f64>()).powi(2))
        .sum();
    let quad = (ss / n).sqrt();
    // corner points: mean of the valid points within 3 px
    let at = |q: [f64; 2]| -> Option<nalgebra::Vector3<f64>> {
        let (x0, y0) = (q[0].round() as isize, q[1].round() as isize);
        let mut s = nalgebra::Vector3::zeros();
        let mut m = 0.0;
        for y in y0 - 3..=y0 + 3 {
            for x in x0 - 3..=x0 + 3 {
                if r.valid[(y as usize, x as usize)] != 0 {
                    s += nalgebra::Vector3::new(
                        r.points[(y as usize, x as usize, 0)] as f64,
                        r.points[(y as usize, x as usize, 1)] as f64,
                        r.points[(y as usize, x as usize, 2)] as f64,
                    );
                    m += 1.0;
                }
            }
        }
        (m > 0.0).then(|| s / m)
    };
    let p: Vec<Option<nalgebra::Vector3<f64>>> = corners.iter().map(|&q| at(q)).collect();
    let med = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (mut di, mut dj) = (Vec::new(), Vec::new());
    for j in 0..7 {
        for i in 0..9 {
            if let (Some(a), Some(b)) = (p[j * 9 + i], p.get(j * 9 + i + 1).copied().flatten()) {
                if i < 8 {
                    di.push((b - a).norm());
                }
            }
            if j < 6 {
                if let (Some(a), Some(b)) = (p[j * 9 + i], p[(j + 1) * 9 + i]) {
                    dj.push((b - a).norm());
                }
            }
        }
    }
    (plane, quad, med(di), med(dj))
}

/// The CLI path: calibration captures → decode → calibrate → triangulate. The board must
/// come out metric (75 mm squares both ways) and flat: a plane fits it as well as a
/// quadric does, so the calibration does not bend it. Beside it, the same measures with
/// the source's own (five-pose) calibration.
#[test]
fn calibrated_from_three_captures_the_board_is_metric_and_flat() {
    use common::*;
    let d = tempfile::tempdir().unwrap();
    let ours = d.path().join("ours.h5");
    ok(&[&"new", &ours, &"--subject", &"board"]);
    for k in 0..3 {
        ok(&[
            &"import",
            &"captures",
            &ours,
            &board().join(format!("capture_{k}")),
            &"--station",
            &"station0",
            &"--position",
            &format!("pos{k}"),
            &"--calibration",
        ]);
    }
    // calibrate before decode, or with a malformed reference: clear errors
    fails(
        &[
            &"run",
            &"calibrate",
            &ours,
            &"--reference",
            &"chessboard:9x7:75",
        ],
        &["decode"],
    );
    fails(
        &[
            &"run",
            &"calibrate",
            &ours,
            &"--reference",
            &"chessboard:9x7",
        ],
        &["--reference", "SQUARE_MM"],
    );
    ok(&[&"run", &"decode", &ours]);
    // a board of the wrong size is not found, and the error names the capture
    fails(
        &[
            &"run",
            &"calibrate",
            &ours,
            &"--reference",
            &"chessboard:8x6:75",
        ],
        &["/captures/station0/pos0", "8×6"],
    );
    ok(&[
        &"run",
        &"calibrate",
        &ours,
        &"--reference",
        &"chessboard:9x7:75",
    ]);
    ok(&[&"run", &"triangulate", &ours]);
    ok(&[&"validate", &ours]);
    // decode, calibrate and triangulate again on one thread: the same bytes
    assert_eq!(recomputes_on_one_thread(&ours), 7);
    let prov = String::from_utf8(ok(&[&"inspect", &ours]).stdout).unwrap();
    assert!(
        prov.contains("calibrate") && prov.contains("projector_rms_px"),
        "{prov}"
    );
    let theirs = archive_with_calibration(d.path());
    for k in 0..3 {
        import_board(&theirs, &format!("capture_{k}"), &format!("pos{k}"));
    }
    ok(&[&"run", &"decode", &theirs]);
    ok(&[&"run", &"triangulate", &theirs]);
    for (k, v) in views().iter().enumerate() {
        let (po, qo, io, jo) = board_geometry(&ours, k, &v.image);
        let (pt, qt, it, jt) = board_geometry(&theirs, k, &v.image);
        eprintln!(
            "capture_{k}: ours: squares {io:.2} × {jo:.2} mm, plane rms {po:.3} mm, quadric rms {qo:.3} mm; \
             source calibration: squares {it:.2} × {jt:.2} mm, plane rms {pt:.3} mm, quadric rms {qt:.3} mm"
        );
        assert!(
            (io - 75.0).abs() < 0.4 && (jo - 75.0).abs() < 0.4,
            "squares {io} × {jo}"
        );
        assert!(
            po <= 1.2 * qo,
            "capture_{k}: the board bends: plane {po} vs quadric {qo}"
        );
    }
}

/// Station `name`'s camera → world pose at each of its stage positions.
fn poses_at(st: &rangebody::rig::Station) -> Vec<(String, rangebody::rig::Pose)> {
    st.stage
        .as_ref()
        .unwrap()
        .positions
        .iter()
        .map(|(p, _)| (p.clone(), st.at_position(p).station_to_world))
        .collect()
}

/// A simulated four-station rig, two measurement positions each, calibrated from its own
/// simulated reference captures (handheld boards and the prism at three stage positions),
/// not from truth: camera centres and stage axes against the true rig, and the subject
/// reconstructed with the calibrated rig against the one reconstructed with the true rig.
#[test]
#[ignore = "full suite (cargo test --release -- --include-ignored): the full-size rig, 200 s"]
fn simulated_rig_calibrates_from_its_reference_captures() {
    use common::*;
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("rig.h5");
    ok(&[
        &"simulate",
        &a,
        &"--phantom",
        &"analytic",
        &"--calibration-captures",
        &"--seed",
        &"5",
    ]);
    ok(&[&"run", &"decode", &a]);
    let cal = d.path().join("cal.h5");
    rangebody::archive::copy(&a, &cal).unwrap();
    // with the true rig (the measurement positions only)
    let only = [
        &"--position" as &dyn AsRef<std::ffi::OsStr>,
        &"pos0",
        &"--position",
        &"pos1",
    ];
    let tri = |f: &std::path::Path| {
        let mut v: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"run", &"triangulate"];
        v.push(&f as &dyn AsRef<std::ffi::OsStr>);
        v.extend_from_slice(&only);
        ok(&v);
    };
    tri(&a);
    let (med_true, p95_true, _, _) = compare_to_truth(&a);
    // calibrated (the stored reference: no --reference needed)
    ok(&[&"run", &"calibrate", &cal]);
    ok(&[&"validate", &cal]);
    let ar = rangebody::archive::Archive::open(&cal).unwrap();
    for s in ar.stations() {
        let (c, t) = (
            ar.read_station(&s).unwrap(),
            ar.read_truth_station(&s).unwrap(),
        );
        let (dc, dt) = (
            c.stage.as_ref().unwrap().direction,
            t.stage.as_ref().unwrap().direction,
        );
        let axis = dc.dot(&dt).abs().min(1.0).acos().to_degrees();
        let truth: std::collections::HashMap<_, _> = poses_at(&t).into_iter().collect();
        let mut worst: f64 = 0.0;
        for (p, w) in poses_at(&c) {
            worst = worst.max((w.t - truth[&p].t).norm());
        }
        eprintln!("{s}: stage axis {axis:.4}° from truth, camera centres within {worst:.3} mm");
        assert!(axis < 0.05, "{s}: axis {axis}°");
        assert!(worst < 0.5, "{s}: camera centre {worst} mm off");
    }
    drop(ar);
    tri(&cal);
    let (med_cal, p95_cal, _, _) = compare_to_truth(&cal);
    eprintln!(
        "subject vs truth: true rig median {med_true:.3} mm (p95 {p95_true:.3}), calibrated rig median {med_cal:.3} mm (p95 {p95_cal:.3})"
    );
    assert!(
        med_cal <= 1.2 * med_true,
        "calibrated {med_cal} vs true {med_true}"
    );
}

/// One view of a board cannot calibrate a camera: a clear error naming the station.
#[test]
fn one_view_is_too_few() {
    use common::*;
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("one.h5");
    ok(&[&"new", &a, &"--subject", &"board"]);
    ok(&[
        &"import",
        &"captures",
        &a,
        &board().join("capture_0"),
        &"--station",
        &"station0",
        &"--position",
        &"pos0",
        &"--calibration",
    ]);
    ok(&[&"run", &"decode", &a]);
    fails(
        &[
            &"run",
            &"calibrate",
            &a,
            &"--reference",
            &"chessboard:9x7:75",
        ],
        &["station0", "at least 2"],
    );
    // no reference given and none stored with the captures
    fails(&[&"run", &"calibrate", &a], &["station0", "--reference"]);
}
