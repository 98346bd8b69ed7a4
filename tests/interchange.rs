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
/// `run fit`, then `run deform` into /poses/bend (the ankle 10° in two steps).
fn fit_and_bend(a: &Path) {
    ok(&[&"run", &"fit", &a]);
    ok(&[
        &"run",
        &"deform",
        &a,
        &"--pose",
        &"bend",
        &"--joint",
        &"ankle:10",
        &"--steps",
        &"2",
    ]);
}

/// A range image's valid points, row by row.
fn valid_points(r: &rangebody::range::RangeImage) -> Vec<[f32; 3]> {
    r.points
        .outer_iter()
        .zip(r.valid.outer_iter())
        .flat_map(|(pr, vr)| {
            pr.outer_iter()
                .zip(vr.iter())
                .filter(|(_, &v)| v != 0)
                .map(|(p, _)| [p[0], p[1], p[2]])
                .collect::<Vec<_>>()
        })
        .collect()
}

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
    let want = valid_points(&range);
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
    // a destination misspelt is refused while the line is parsed (a usage error)
    let o = run(&[&"import", &"mesh", &a, &f, &"--as", &"bone"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(64), "{err}");
    assert!(
        err.contains("'bone'") && err.contains("truth, range, skin"),
        "{err}"
    );
    // points without triangles are no skin
    fails(
        &[&"import", &"mesh", &a, &f, &"--as", &"skin"],
        &["points.ply", "no triangles"],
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

#[test]
fn a_mesh_imports_as_the_skin_and_exports_back_bit_for_bit() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("a.h5");
    analytic_ranges(&a, 1);
    let truth = Archive::open(&a).unwrap().read_truth_mesh("skin").unwrap();
    let f = d.path().join("truth.ply");
    ok(&[&"export", &a, &"truth/skin", &f]);
    // `--spacing keep`: the file's own triangles, not remeshed
    ok(&[
        &"import",
        &"mesh",
        &a,
        &f,
        &"--as",
        &"skin",
        &"--model",
        &"net",
        &"--spacing",
        &"keep",
    ]);
    let (net, params) = Archive::open(&a).unwrap().read_skin().unwrap();
    assert_eq!(params.model, rangebody::skin::Model::Net);
    // the vertices are the nodes, the triangles the faces
    let want: Vec<[f64; 3]> = truth
        .points
        .positions
        .iter()
        .map(|v| v.map(f64::from))
        .collect();
    assert_eq!(net.nodes, want);
    assert_eq!(net.faces, truth.triangles);
    // springs: every edge, and the two vertices across every edge between two triangles
    let mut edges = std::collections::BTreeMap::<[u32; 2], Vec<u32>>::new();
    for t in &truth.triangles {
        for k in 0..3 {
            let (p, q) = (t[k], t[(k + 1) % 3]);
            edges
                .entry([p.min(q), p.max(q)])
                .or_default()
                .push(t[(k + 2) % 3]);
        }
    }
    let mut springs: Vec<[u32; 2]> = edges.keys().copied().collect();
    for opp in edges.values() {
        if let [c, e] = opp[..] {
            springs.push([c.min(e), c.max(e)]);
        }
    }
    springs.sort_unstable();
    springs.dedup();
    assert_eq!(net.springs, springs);
    for (s, r) in net.springs.iter().zip(&net.rest) {
        let (p, q) = (net.nodes[s[0] as usize], net.nodes[s[1] as usize]);
        let l = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
        assert_eq!(*r, l, "rest length is the initial distance");
    }
    assert!(
        net.degrees().iter().all(|&k| k >= 3),
        "every node has 3 or more springs"
    );
    // the phantom's skin is closed and outward (positive enclosed volume), and each node's
    // normal agrees with the faces around it, so points outward too
    let tri = |t: &[u32; 3]| t.map(|i| net.nodes[i as usize]);
    let cross = |u: [f64; 3], v: [f64; 3]| {
        [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ]
    };
    let sub = |p: [f64; 3], q: [f64; 3]| [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
    let volume: f64 = net
        .faces
        .iter()
        .map(|t| {
            let [p, q, r] = tri(t);
            let c = cross(q, r);
            (p[0] * c[0] + p[1] * c[1] + p[2] * c[2]) / 6.0
        })
        .sum();
    assert!(volume > 0.0, "enclosed volume {volume}");
    // (area-weighted: the normal agrees with the sum of its faces' area vectors)
    let mut agree = vec![0f64; net.nodes.len()];
    for t in &net.faces {
        let [p, q, r] = tri(t);
        let fnm = cross(sub(q, p), sub(r, p));
        for &i in t {
            let n = net.normals[i as usize];
            let dot: f64 = (0..3).map(|k| n[k] as f64 * fnm[k]).sum();
            agree[i as usize] += dot;
        }
    }
    let bad = agree.iter().filter(|&&v| v <= 0.0).count();
    match &truth.points.normals {
        // the file's normals are kept (normalised): the phantom's own, which at the rim of
        // its caps need not agree with the faces
        Some(ns) => {
            for (n, m) in net.normals.iter().zip(ns) {
                let l = (m.iter().map(|&v| v as f64 * v as f64).sum::<f64>()).sqrt();
                for k in 0..3 {
                    assert!(
                        (n[k] as f64 - m[k] as f64 / l).abs() < 1e-6,
                        "{n:?} vs {m:?}"
                    );
                }
            }
            assert!(
                bad * 100 < net.nodes.len(),
                "{bad} normals disagree with their faces"
            );
        }
        None => assert_eq!(bad, 0, "{bad} normals disagree with their faces"),
    }
    // back out: the same vertices and triangles through binary PLY
    let g = d.path().join("skin.ply");
    ok(&[&"export", &a, &"skin", &g]);
    let back = converters::ply::read(&g).unwrap().to_trimesh();
    assert_eq!(back.points.positions, truth.points.positions);
    assert_eq!(back.triangles, truth.triangles);
    // STL and OBJ give the same net (STL's corners merged again; OBJ to printed precision)
    for ext in ["stl", "obj"] {
        let h = d.path().join(format!("truth.{ext}"));
        ok(&[&"export", &a, &"truth/skin", &h]);
        ok(&[
            &"import",
            &"mesh",
            &a,
            &h,
            &"--as",
            &"skin",
            &"--spacing",
            &"keep",
        ]);
        let (n2, p2) = Archive::open(&a).unwrap().read_skin().unwrap();
        assert_eq!(p2.model, rangebody::skin::Model::Cloth, "the default model");
        // STL merges corners at the same position: triangles that then repeat a corner
        // are dropped
        let distinct = |t: &&[u32; 3]| {
            let p = t.map(|i| truth.points.positions[i as usize].map(f32::to_bits));
            p[0] != p[1] && p[1] != p[2] && p[0] != p[2]
        };
        let want = if ext == "stl" {
            truth.triangles.iter().filter(distinct).count()
        } else {
            truth.triangles.len()
        };
        assert_eq!(n2.faces.len(), want, "{ext}");
        let positions: std::collections::HashSet<[u32; 3]> = truth
            .points
            .positions
            .iter()
            .map(|p| p.map(f32::to_bits))
            .collect();
        let nodes = if ext == "stl" {
            positions.len()
        } else {
            truth.points.positions.len()
        };
        assert_eq!(n2.nodes.len(), nodes, "{ext}");
        assert!(
            (n2.spacing - net.spacing).abs() <= 1e-3 * net.spacing,
            "{ext}"
        );
    }
    // the later stages take it: the fit (its envelope the skin's own faces, as there is no
    // fusion here) and a bend
    fit_and_bend(&a);
    let an = Archive::open(&a).unwrap();
    assert!(an.exists("anatomy") && an.exists("poses/bend"));
    drop(an);
    // the whole subject as one MultiBlockDataSet: a block per artifact, nested per stage in
    // the assembly, each block the bytes of that artifact's own .vtkhdf export
    let sub = d.path().join("subject.vtkhdf");
    ok(&[&"export", &a, &"subject", &sub]);
    let f = hdf5::File::open(&sub).unwrap();
    let root = f.group("VTKHDF").unwrap();
    let ty: hdf5::types::FixedAscii<64> = root.attr("Type").unwrap().read_scalar().unwrap();
    assert_eq!(ty.as_str(), "MultiBlockDataSet");
    let asm = root.group("Assembly").unwrap();
    let mut stages = asm.member_names().unwrap();
    stages.sort();
    // no fusion here: the skin was imported
    assert_eq!(
        stages,
        ["anatomy", "poses", "range", "rig", "skin", "truth"]
    );
    for (stage, block, single) in [
        ("skin", "skin", "skin"),
        ("skin", "skin_springs", "skin/springs"),
        ("anatomy", "fat", "anatomy/fat"),
        ("truth", "truth_skin", "truth/skin"),
    ] {
        assert!(
            asm.group(stage).unwrap().link_exists(block),
            "{stage}/{block}"
        );
        let one = d.path().join(format!("{block}.vtkhdf"));
        ok(&[&"export", &a, &single, &one]);
        let g = hdf5::File::open(&one).unwrap().group("VTKHDF").unwrap();
        let b = root.group(block).unwrap();
        for ds in [
            "Points",
            "NumberOfPoints",
            "Polygons/Connectivity",
            "Lines/Connectivity",
        ] {
            let want: Vec<u8> = g.dataset(ds).unwrap().read_raw::<u8>().unwrap_or_default();
            let got: Vec<u8> = b.dataset(ds).unwrap().read_raw::<u8>().unwrap_or_default();
            assert_eq!(got, want, "{block}/{ds}");
        }
    }
    drop(f);
    let o = run(&[&"verify", &a]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // a triangle naming a missing vertex is refused, naming the file and the triangle
    let bad = d.path().join("bad.obj");
    std::fs::write(&bad, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 4\n").unwrap();
    fails(
        &[&"import", &"mesh", &a, &bad, &"--as", &"skin"],
        &["bad.obj"],
    );
}

/// The formats docs/cli.md's interchange table gives each row: the columns whose cell is
/// not "—", `.stl` where a cell says so, `.pvd` for the steps' collection.
fn documented_table() -> std::collections::BTreeMap<String, std::collections::BTreeSet<String>> {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/cli.md")).unwrap();
    let start = doc
        .find("## Interchange table")
        .expect("the table's heading");
    let mut lines = doc[start..].lines().skip_while(|l| !l.starts_with('|'));
    let header: Vec<String> = lines
        .next()
        .unwrap()
        .split('|')
        .map(|c| {
            c.trim()
                .trim_matches('`')
                .trim_start_matches('.')
                .to_string()
        })
        .collect();
    let mut out = std::collections::BTreeMap::new();
    for l in lines.skip(1).take_while(|l| l.starts_with('|')) {
        let cols: Vec<&str> = l.split('|').map(str::trim).collect();
        let mut formats = std::collections::BTreeSet::new();
        for (k, c) in cols.iter().enumerate().skip(2) {
            if k < header.len() && !c.is_empty() && *c != "—" {
                formats.insert(if c.contains("`.pvd`") {
                    "pvd".into()
                } else {
                    header[k].clone()
                });
            }
        }
        if l.contains("(also `.stl`)") {
            formats.insert("stl".into());
        }
        // the row's patterns: every `code span` in the artifact column
        for pat in cols[1].split('`').skip(1).step_by(2) {
            out.insert(pat.to_string(), formats.clone());
        }
    }
    out
}

#[test]
fn every_cell_of_the_table_is_written_and_the_meshes_read_back() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("a.h5");
    analytic_ranges(&a, 1);
    // the true skin as the skin (a fit to it takes seconds, to a one-station fused skin
    // minutes), then the fusion beside it
    let skin = d.path().join("true_skin.ply");
    ok(&[&"export", &a, &"truth/skin", &skin]);
    ok(&[
        &"import", &"mesh", &a, &skin, &"--as", &"skin", &"--model", &"net",
    ]);
    fit_and_bend(&a);
    ok(&[&"run", &"fuse", &a, &"--voxel", &"4"]); // a coarse mesh: written in seven formats
                                                  // the table in docs/cli.md is the table export follows
    let doc = documented_table();
    for (row, formats) in rangebody::export::TABLE {
        let key = if *row == "decode/S/P" {
            "decode/S/P[/D]"
        } else {
            row
        };
        let want: std::collections::BTreeSet<String> =
            formats.iter().map(|f| f.to_string()).collect();
        assert_eq!(doc.get(key), Some(&want), "docs/cli.md's row {key}");
    }
    let out = d.path().join("all");
    ok(&[&"export", &a, &"all", &out]);
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("manifest.json")).unwrap()).unwrap();
    let cells = manifest["files"].as_array().unwrap();
    // every row of the table, in every format, each file there and not empty
    for (row, formats) in rangebody::export::TABLE {
        for f in *formats {
            let c: Vec<&serde_json::Value> = cells
                .iter()
                .filter(|c| c["row"] == *row && c["format"] == *f)
                .collect();
            assert!(!c.is_empty(), "no {row} as .{f}");
            for c in c {
                for file in c["files"].as_array().unwrap() {
                    let p = out.join(file.as_str().unwrap());
                    assert!(p.metadata().unwrap().len() > 0, "{}", p.display());
                }
            }
        }
    }
    // the meshes through our own readers: PLY and OBJ give the same vertices and
    // triangles bit for bit, STL the same corners; and the stored ones where they are stored
    let ar = Archive::open(&a).unwrap();
    let (net, _) = ar.read_skin().unwrap();
    let pose = ar.read_pose("bend").unwrap();
    let f32s = |v: &[[f64; 3]]| -> Vec<[f32; 3]> {
        v.iter()
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
            .collect()
    };
    let mut checked = 0;
    for c in cells.iter().filter(|c| c["format"] == "ply") {
        let (row, art) = (c["row"].as_str().unwrap(), c["artifact"].as_str().unwrap());
        let stem = out.join(c["files"][0].as_str().unwrap()).with_extension("");
        let ply = converters::ply::read(&stem.with_extension("ply")).unwrap();
        match row {
            "range/S/P" => {
                let (st, pos) = art["range/".len()..].split_once('/').unwrap();
                let r = ar.read_range(st, pos).unwrap();
                let want = valid_points(&r);
                assert_eq!(ply.cloud.positions, want, "{art}");
            }
            "fusion/points" => {
                // opened as the archive opens it (HDF5 wants one locking flag a file)
                let f = rangebody::archive::h5::open(&a).unwrap();
                let sp = f
                    .dataset("fusion/surface_points")
                    .unwrap()
                    .read_raw::<f32>()
                    .unwrap();
                let got: Vec<f32> = ply.cloud.positions.iter().flatten().copied().collect();
                assert_eq!(got, sp, "{art}");
            }
            _ => {
                let mesh = ply.to_trimesh();
                let obj = converters::obj::read(&stem.with_extension("obj")).unwrap();
                assert_eq!(obj.points.positions, mesh.points.positions, "{art} .obj");
                assert_eq!(obj.triangles, mesh.triangles, "{art} .obj");
                let stl = converters::stl::read(&stem.with_extension("stl")).unwrap();
                assert_eq!(stl.triangles.len(), mesh.triangles.len(), "{art} .stl");
                for (ts, tm) in stl.triangles.iter().zip(&mesh.triangles) {
                    for k in 0..3 {
                        assert_eq!(
                            stl.points.positions[ts[k] as usize],
                            mesh.points.positions[tm[k] as usize],
                            "{art} .stl"
                        );
                    }
                }
                let stored = match row {
                    "truth/NAME" => {
                        let t = ar.read_truth_mesh(&art["truth/".len()..]).unwrap();
                        Some((t.points.positions, t.triangles))
                    }
                    "skin" => Some((f32s(&net.nodes), net.faces.clone())),
                    "poses/NAME" => Some((f32s(&pose.last().nodes), net.faces.clone())),
                    _ => None, // computed meshes (fused, anatomy): the formats agree
                };
                if let Some((v, t)) = stored {
                    assert_eq!(mesh.points.positions, v, "{art}");
                    assert_eq!(mesh.triangles, t, "{art}");
                }
            }
        }
        checked += 1;
    }
    assert!(checked >= 8, "{checked} PLY cells");
}
