//! Shared helpers for the integration tests.
#![allow(dead_code)]

pub mod anatomy;
pub mod surface;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_rangebody")
}

/// ../shared/data from the project root.
pub fn data() -> PathBuf {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    assert!(
        d.join("procam-chessboard").is_dir(),
        "shared data not found at {}",
        d.display()
    );
    d
}

pub fn board() -> PathBuf {
    data().join("procam-chessboard")
}

pub fn run(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    let mut c = Command::new(bin());
    c.arg("--quiet");
    // the VHF phantom built once per program build, not by every `simulate --phantom vhf`
    // (bit for bit the same phantom: phantom::cache)
    if std::env::var_os(rangebody::phantom::cache::ENV).is_none() {
        c.env(rangebody::phantom::cache::ENV, phantom_cache());
    }
    for a in args {
        c.arg(a);
    }
    c.output().expect("run rangebody")
}

/// The tests' phantom cache: target/phantom-cache.
pub fn phantom_cache() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("target/phantom-cache")
}

/// `verify --recompute` on one thread: every recorded stage re-run on a copy must give
/// the stored bytes (made with the default thread count, 2 on the CI machine). Returns how
/// many records were re-run.
pub fn recomputes_on_one_thread(a: &Path) -> u64 {
    let o = Command::new(bin())
        .args(["--quiet", "verify"])
        .arg(a)
        .args(["--recompute", "--json"])
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .expect("run rangebody");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&o.stderr)));
    assert!(o.status.success() && v["verified"] == true, "{v}");
    v["recomputed"].as_u64().unwrap()
}

pub fn ok(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    let o = run(args);
    assert!(
        o.status.success(),
        "rangebody failed: {}\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    o
}

/// Asserts a clean failure: non-zero exit, one line on stderr naming `needles`, no panic.
pub fn fails(args: &[&dyn AsRef<std::ffi::OsStr>], needles: &[&str]) -> String {
    let o = run(args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success(), "expected failure, got success: {err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    assert_eq!(
        o.status.code(),
        Some(1),
        "exit code for a clean error is 1: {err}"
    );
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "one-line error expected, got: {err}"
    );
    for n in needles {
        assert!(err.contains(n), "error should mention '{n}': {err}");
    }
    err
}

pub fn sha(path: &Path) -> Vec<u8> {
    use sha2::Digest;
    sha2::Sha256::digest(std::fs::read(path).expect("read")).to_vec()
}

/// A fresh archive with the real calibration imported.
pub fn archive_with_calibration(dir: &Path) -> PathBuf {
    let a = dir.join("a.h5");
    ok(&[&"new", &a, &"--subject", &"test"]);
    ok(&[
        &"import",
        &"calibration",
        &a,
        &board().join("calibration_result.xml"),
        &"--station",
        &"station0",
    ]);
    a
}

/// Writes a small synthetic OpenCV Gray-code capture (projector = camera, `w × h`):
/// 2·(cb + rb) + 2 frames.
pub fn synthetic_capture(dir: &Path, w: u32, h: u32) -> usize {
    std::fs::create_dir_all(dir).unwrap();
    let bits = |n: u32| (n as f64).log2().ceil() as u32;
    let (cb, rb) = (bits(w), bits(h));
    let mut frames: Vec<image::GrayImage> = Vec::new();
    for (nb, is_col) in [(cb, true), (rb, false)] {
        for k in 0..nb {
            let shift = nb - 1 - k;
            let img = image::GrayImage::from_fn(w, h, |x, y| {
                let v = if is_col { x } else { y };
                let g = v ^ (v >> 1);
                image::Luma([if (g >> shift) & 1 == 1 { 200 } else { 20 }])
            });
            let inv =
                image::GrayImage::from_fn(w, h, |x, y| image::Luma([220 - img.get_pixel(x, y)[0]]));
            frames.push(img);
            frames.push(inv);
        }
    }
    frames.push(image::GrayImage::from_pixel(w, h, image::Luma([220])));
    frames.push(image::GrayImage::from_pixel(w, h, image::Luma([10])));
    for (i, f) in frames.iter().enumerate() {
        f.save(dir.join(format!("frame_{i:02}.png"))).unwrap();
    }
    frames.len()
}

/// A synthetic 64×48 capture in `dir/cap`, imported as station0/pos0 of `archive`.
pub fn import_synthetic(dir: &Path, archive: &Path) {
    let cap = dir.join("cap");
    synthetic_capture(&cap, 64, 48);
    ok(&[
        &"import",
        &"captures",
        &archive,
        &cap,
        &"--station",
        &"station0",
        &"--layout",
        &"opencv-graycode:64x48",
    ]);
}

/// Imports the real procam-chessboard `capture` (e.g. "capture_0") as station0/`position`.
pub fn import_board(archive: &Path, capture: &str, position: &str) {
    ok(&[
        &"import",
        &"captures",
        &archive,
        &board().join(capture),
        &"--station",
        &"station0",
        &"--position",
        &position,
    ]);
}

/// The outline of the printed checker pattern (the outer corners of its border squares)
/// in each capture's image, in pixels: found once with OpenCV's findChessboardCorners +
/// cornerSubPix on the white frame (9 × 7 inner corners), extrapolated one square out.
pub const BOARD: [[[f64; 2]; 4]; 3] = [
    [
        [254.5, 201.7],
        [955.1, 201.9],
        [955.5, 767.0],
        [240.4, 760.6],
    ],
    [
        [837.7, 811.2],
        [377.8, 774.9],
        [442.7, 190.4],
        [901.1, 108.0],
    ],
    [[72.0, 104.0], [760.9, 168.9], [789.3, 776.4], [94.0, 790.2]],
];

pub fn inside(q: &[[f64; 2]; 4], x: f64, y: f64) -> bool {
    let mut sign = 0.0;
    for i in 0..4 {
        let (a, b) = (q[i], q[(i + 1) % 4]);
        let c = (b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0]);
        if sign == 0.0 {
            sign = c.signum();
        } else if c.signum() != sign && c != 0.0 {
            return false;
        }
    }
    true
}

/// (fraction of board pixels with a point, plane RMS in mm, points) for capture k
/// (stored as station0/pos{k}).
pub fn board_plane(archive: &Path, k: usize) -> (f64, f64, usize) {
    let a = rangebody::archive::Archive::open(archive).unwrap();
    let r = a.read_range("station0", &format!("pos{k}")).unwrap();
    let (rows, cols) = r.shape();
    let (mut n_board, mut pts) = (0usize, Vec::new());
    for y in 0..rows {
        for x in 0..cols {
            if inside(&BOARD[k], x as f64, y as f64) {
                n_board += 1;
                if r.valid[(y, x)] != 0 {
                    let p = nalgebra::Vector3::new(
                        r.points[(y, x, 0)] as f64,
                        r.points[(y, x, 1)] as f64,
                        r.points[(y, x, 2)] as f64,
                    );
                    assert!(
                        p.iter().all(|v| v.is_finite()),
                        "valid point must be finite"
                    );
                    pts.push(p);
                }
            }
        }
    }
    let n = pts.len() as f64;
    let mean = pts.iter().sum::<nalgebra::Vector3<f64>>() / n;
    let mut cov = nalgebra::Matrix3::zeros();
    for p in &pts {
        let d = p - mean;
        cov += d * d.transpose();
    }
    let eig = cov.symmetric_eigen();
    let i = eig.eigenvalues.imin();
    let normal = eig.eigenvectors.column(i).into_owned();
    let ss: f64 = pts.iter().map(|p| (p - mean).dot(&normal).powi(2)).sum();
    (
        pts.len() as f64 / n_board as f64,
        (ss / n).sqrt(),
        pts.len(),
    )
}

/// Median and 95th percentile of |point − true surface| over all range images of the subject (not of calibration captures), and the
/// fraction of the true surface area above the floor that is seen: triangles whose
/// centroid has a measured point within 1 mm.
pub fn compare_to_truth(archive: &std::path::Path) -> (f64, f64, f64, usize) {
    use parry3d::query::PointQuery;
    let a = rangebody::archive::Archive::open(archive).unwrap();
    let truth = a.read_truth_mesh("skin").unwrap();
    let scene = rangebody::capture::simulate::Scene::from_mesh(
        &truth.points.positions,
        &truth.triangles,
        None,
    )
    .unwrap();
    let zmin = truth
        .points
        .positions
        .iter()
        .map(|p| p[2])
        .fold(f32::MAX, f32::min);
    let mut err = Vec::new();
    let mut grid: std::collections::HashMap<[i32; 3], Vec<[f32; 3]>> =
        std::collections::HashMap::new();
    let cell = |p: [f32; 3]| p.map(|c| c.floor() as i32);
    for (s, p) in a.pairs("range") {
        if a.is_calibration_capture(&s, &p) {
            continue; // the reference object, not the subject
        }
        let r = a.read_range(&s, &p).unwrap();
        let (pts, _) = r.valid_points();
        for q in pts {
            if q[2] < zmin + 0.5 {
                continue; // the floor
            }
            let v = parry3d::math::Vector::new(q[0], q[1], q[2]);
            let proj = scene.mesh().project_local_point(v, false);
            err.push((proj.point - v).length() as f64);
            grid.entry(cell(q)).or_default().push(q);
        }
    }
    let pos = |i: u32| truth.points.positions[i as usize];
    let (mut total, mut covered) = (0.0, 0.0);
    for t in &truth.triangles {
        let p =
            t.map(|i| nalgebra::Vector3::new(pos(i)[0] as f64, pos(i)[1] as f64, pos(i)[2] as f64));
        if p.iter().any(|v| v.z <= zmin as f64 + 2.0) {
            continue;
        }
        let area = (p[1] - p[0]).cross(&(p[2] - p[0])).norm() / 2.0;
        let c = (p[0] + p[1] + p[2]) / 3.0;
        let cc = cell([c.x as f32, c.y as f32, c.z as f32]);
        let mut seen = false;
        'search: for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(v) = grid.get(&[cc[0] + dx, cc[1] + dy, cc[2] + dz]) {
                        if v.iter().any(|q| {
                            (nalgebra::Vector3::new(q[0] as f64, q[1] as f64, q[2] as f64) - c)
                                .norm()
                                < 1.0
                        }) {
                            seen = true;
                            break 'search;
                        }
                    }
                }
            }
        }
        total += area;
        if seen {
            covered += area;
        }
    }
    let n = err.len();
    (
        percentile(&mut err, 0.5),
        percentile(&mut err, 0.95),
        covered / total,
        n,
    )
}

pub fn percentile(v: &mut [f64], q: f64) -> f64 {
    rangebody::geometry::quality::quantile(v, q)
}
pub mod deform;

/// The analytic phantom simulated into `a` at `stations` stations, one position each,
/// with `extra` simulate options (e.g. `--camera 640x512`), then decoded.
pub fn analytic_decoded(a: &Path, stations: usize, extra: &[&dyn AsRef<std::ffi::OsStr>]) {
    let n = stations.to_string();
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![
        &"simulate",
        &a,
        &"--phantom",
        &"analytic",
        &"--stations",
        &n,
        &"--positions",
        &"1",
    ];
    args.extend_from_slice(extra);
    ok(&args);
    ok(&[&"run", &"decode", &a]);
}

/// The analytic phantom simulated at `stations` stations (one position each), decoded and
/// triangulated into `a`.
pub fn analytic_ranges(a: &Path, stations: usize) {
    analytic_decoded(a, stations, &[]);
    ok(&[&"run", &"triangulate", &a]);
}

/// The archive opened for writing as the archive opens it, without HDF5's file lock:
/// children spawned meanwhile by other tests of the same binary inherit the descriptor
/// (HDF5 opens files without O_CLOEXEC), and with it the lock, which makes their own
/// opens of the file fail.
pub fn open_unlocked(a: &Path) -> hdf5_metno::File {
    rangebody::archive::h5::open_rw(a).unwrap()
}

/// The SHA-256 of the archive's root file and of each file in its sidecar folder, by
/// name (the folder's remembered checks, `.verified`, left out).
pub fn subject_files(a: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let mut m = std::collections::BTreeMap::new();
    m.insert(".".to_string(), sha(a));
    let dir = rangebody::archive::sidecar::folder(a);
    if let Ok(entries) = std::fs::read_dir(&dir) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name != ".verified" {
                m.insert(name, sha(&e.path()));
            }
        }
    }
    m
}

/// Every file of `before` is still there with the same bytes (files may have been added).
pub fn assert_kept(before: &std::collections::BTreeMap<String, Vec<u8>>, a: &Path, what: &str) {
    let now = subject_files(a);
    for (name, sum) in before {
        assert_eq!(now.get(name), Some(sum), "{what}: {name} changed or went");
    }
}

/// The archive's root file and sidecar files as bytes, to put back after a test edits them.
pub struct Snapshot(Vec<(PathBuf, Vec<u8>)>);

impl Snapshot {
    pub fn of(a: &Path) -> Snapshot {
        let mut v = vec![(a.to_path_buf(), std::fs::read(a).unwrap())];
        if let Ok(entries) = std::fs::read_dir(rangebody::archive::sidecar::folder(a)) {
            for e in entries.flatten() {
                v.push((e.path(), std::fs::read(e.path()).unwrap()));
            }
        }
        Snapshot(v)
    }

    /// Writes every file back (as new files: hard links elsewhere keep their bytes).
    pub fn restore(&self) {
        for (p, b) in &self.0 {
            let _ = std::fs::remove_file(p);
            std::fs::write(p, b).unwrap();
        }
    }
}

/// Makes `a` one self-contained file (`rangebody pack` in place), for tests that edit an
/// archive's datasets through HDF5 as another tool would.
pub fn pack_in_place(a: &Path) {
    let packed = a.with_extension("packed.h5");
    ok(&[&"pack", &a, &packed]);
    rangebody::archive::remove(a);
    std::fs::rename(&packed, a).unwrap();
}

/// A phantom's skin vertices and the vertices of all its bones (`bone_*` parts), in f64.
pub fn skin_and_bone_points(ph: &rangebody::phantom::Phantom) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let f64s = |v: &[[f32; 3]]| -> Vec<[f64; 3]> { v.iter().map(|p| p.map(f64::from)).collect() };
    let bones = ph
        .parts
        .iter()
        .filter(|p| p.name.starts_with("bone_"))
        .flat_map(|p| f64s(&p.mesh.points.positions))
        .collect();
    (f64s(&ph.skin.points.positions), bones)
}

/// `simulate --phantom vhf --warp WARP [--crop MM]` (the default rig: four stations,
/// Gray-code stacks with noise), then decode, triangulate, `run fuse --voxel 1` and `run
/// skin` (the 2 mm cloth): a reshaped leg scanned whole, or cut as a foot scanner cuts it.
pub fn simulated_foot(a: &Path, warp: &str, crop: Option<f64>) {
    let mut args: Vec<std::ffi::OsString> = vec![
        "simulate".into(),
        a.into(),
        "--phantom".into(),
        "vhf".into(),
        "--warp".into(),
        warp.into(),
        "--data".into(),
        data().into(),
    ];
    if let Some(c) = crop {
        args.extend(["--crop".into(), format!("{c}").into()]);
    }
    let args: Vec<&dyn AsRef<std::ffi::OsStr>> = args
        .iter()
        .map(|x| x as &dyn AsRef<std::ffi::OsStr>)
        .collect();
    ok(&args);
    for stage in ["decode", "triangulate"] {
        ok(&[&"run", &stage, &a]);
    }
    ok(&[&"run", &"fuse", &a, &"--voxel", &"1"]);
    ok(&[&"run", &"skin", &a]);
}

/// `run deform --pose POSE --joint ankle:20 --joint mtp:20`: the paper's figure 15 bend.
pub fn bend_fig15(a: &Path, pose: &str) {
    ok(&[
        &"run",
        &"deform",
        &a,
        &"--pose",
        &pose,
        &"--joint",
        &"ankle:20",
        &"--joint",
        &"mtp:20",
    ]);
}

/// Writes a mesh as a binary STL (positions in f32), as a scanner delivers one.
pub fn write_stl(path: &Path, mesh: &rangebody::geometry::crop::Mesh) {
    let m = converters::TriMesh {
        points: converters::PointCloud {
            positions: mesh.vertices.iter().map(|p| p.map(|c| c as f32)).collect(),
            ..Default::default()
        },
        triangles: mesh.triangles.clone(),
        cell_data: vec![],
    };
    converters::stl::write(path, &m).unwrap();
}
