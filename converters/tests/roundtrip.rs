//! Round trips through our readers, and structural checks of the writers.

use converters::*;
use std::path::Path;

fn cloud(n: usize) -> PointCloud {
    PointCloud {
        positions: (0..n)
            .map(|i| {
                [
                    i as f32 * 0.1,
                    (i as f32).sin() * 1e3,
                    -1.0 / (i as f32 + 3.0),
                ]
            })
            .collect(),
        normals: Some(
            (0..n)
                .map(|i| [0.0, (i as f32).cos(), (i as f32).sin()])
                .collect(),
        ),
        colors: Some((0..n).map(|i| [(i % 256) as u8, 7, 200]).collect()),
        scalars: vec![Attribute::scalars(
            "quality",
            Values::F32((0..n).map(|i| i as f32 / 7.0).collect()),
        )],
    }
}

fn mesh() -> TriMesh {
    let mut pc = cloud(5);
    pc.scalars.clear();
    TriMesh {
        points: pc,
        triangles: vec![[0, 1, 2], [0, 2, 3], [1, 3, 4]],
        cell_data: vec![],
    }
}

#[test]
fn ply_binary_and_ascii_round_trip_bit_exact() {
    let d = tempfile::tempdir().unwrap();
    for (enc, name) in [
        (ply::PlyEncoding::BinaryLittleEndian, "b.ply"),
        (ply::PlyEncoding::Ascii, "a.ply"),
    ] {
        let p = d.path().join(name);
        let m = mesh();
        let mut pc = m.points.clone();
        pc.scalars = cloud(5).scalars;
        ply::write(&p, &pc, &m.triangles, enc, &["test".into()]).unwrap();
        let r = ply::read(&p).unwrap();
        assert_eq!(r.cloud.positions, pc.positions, "{name}");
        assert_eq!(r.cloud.normals, pc.normals, "{name}");
        assert_eq!(r.cloud.colors, pc.colors, "{name}");
        assert_eq!(r.cloud.scalars, pc.scalars, "{name}");
        assert_eq!(r.to_trimesh().triangles, m.triangles, "{name}");
        assert_eq!(r.comments, vec!["test".to_string()]);
    }
}

#[test]
fn ply_large_point_cloud_round_trip() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("big.ply");
    let pc = cloud(200_000);
    ply::write(&p, &pc, &[], ply::PlyEncoding::BinaryLittleEndian, &[]).unwrap();
    let r = ply::read(&p).unwrap();
    assert_eq!(r.cloud, pc);
}

#[test]
fn ply_header_claiming_too_many_vertices_fails_at_once() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("huge.ply");
    std::fs::write(
        &p,
        b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n\x00\x00",
    )
    .unwrap();
    let t = std::time::Instant::now();
    let e = ply::read(&p).unwrap_err().to_string();
    assert!(e.contains("huge.ply") && e.contains("bytes"), "{e}");
    assert!(t.elapsed().as_secs() < 2);
}

#[test]
fn ply_rejects_out_of_range_face_index() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("bad.ply");
    std::fs::write(&p, "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n").unwrap();
    let e = ply::read(&p).unwrap_err().to_string();
    assert!(e.contains("vertex 7"), "{e}");
}

#[test]
fn obj_round_trip() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("m.obj");
    let mut m = mesh();
    m.points.colors = None;
    obj::write(&p, &m).unwrap();
    let r = obj::read(&p).unwrap();
    assert_eq!(r.points.positions, m.points.positions);
    assert_eq!(r.points.normals, m.points.normals);
    assert_eq!(r.triangles, m.triangles);
}

#[test]
fn obj_reads_polygons_negative_indices_and_slashes() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("q.obj");
    std::fs::write(
        &p,
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1 -1/1\n",
    )
    .unwrap();
    let r = obj::read(&p).unwrap();
    assert_eq!(r.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    std::fs::write(&p, "v 0 0 0\nf 1 2 3\n").unwrap();
    assert!(obj::read(&p).unwrap_err().to_string().contains("line 2"));
}

fn text(p: &Path) -> String {
    String::from_utf8_lossy(&std::fs::read(p).unwrap()).into_owned()
}

#[test]
fn vtk_writers_produce_well_formed_files() {
    let d = tempfile::tempdir().unwrap();
    let m = mesh();
    let pd = PolyData::from(&m);
    let vtp = d.path().join("m.vtp");
    vtk_xml::write_vtp(&vtp, &pd).unwrap();
    let t = text(&vtp);
    assert!(
        t.contains("NumberOfPoints=\"5\"")
            && t.contains("NumberOfPolys=\"3\"")
            && t.contains("<AppendedData encoding=\"raw\">")
    );
    let vtk = d.path().join("m.vtk");
    vtk_legacy::write_polydata(&vtk, &pd).unwrap();
    let t = text(&vtk);
    assert!(t.starts_with("# vtk DataFile Version 4.2\n") && t.contains("POLYGONS 3 12\n"));
    let ug = UnstructuredGrid::from(&pd);
    assert_eq!(ug.types, vec![cell_type::TRIANGLE; 3]);
    let vtu = d.path().join("m.vtu");
    vtk_xml::write_vtu(&vtu, &ug).unwrap();
    assert!(text(&vtu).contains("NumberOfCells=\"3\""));
    let img = ImageGrid {
        dims: [4, 3, 1],
        origin: [0.0; 3],
        spacing: [1.0; 3],
        point_data: vec![Attribute::scalars("v", Values::U16((0..12).collect()))],
        cell_data: vec![],
        field_data: vec![],
    };
    let vti = d.path().join("i.vti");
    vtk_xml::write_vti(&vti, &img).unwrap();
    assert!(text(&vti).contains("WholeExtent=\"0 3 0 2 0 0\""));
    let bad = ImageGrid {
        point_data: vec![Attribute::scalars("v", Values::U16(vec![1, 2]))],
        ..img.clone()
    };
    assert!(vtk_xml::write_vti(&d.path().join("bad.vti"), &bad).is_err());
}

#[test]
fn vtkhdf_image_layout() {
    use hdf5_metno as hdf5;
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("i.vtkhdf");
    let img = ImageGrid {
        dims: [4, 3, 2],
        origin: [1.0, 2.0, 3.0],
        spacing: [0.5, 0.5, 2.0],
        point_data: vec![Attribute {
            name: "vec".into(),
            ncomp: 3,
            values: Values::F32((0..72).map(|i| i as f32).collect()),
        }],
        cell_data: vec![],
        field_data: vec![],
    };
    vtkhdf::write_image(&p, &img).unwrap();
    let f = hdf5::File::open(&p).unwrap();
    let g = f.group("VTKHDF").unwrap();
    assert_eq!(
        g.attr("Version").unwrap().read_raw::<i64>().unwrap(),
        vec![1, 0]
    );
    let ty = g.attr("Type").unwrap();
    assert!(matches!(
        ty.dtype().unwrap().to_descriptor().unwrap(),
        hdf5::types::TypeDescriptor::FixedAscii(9)
    ));
    let ds = g.dataset("PointData/vec").unwrap();
    assert_eq!(ds.shape(), vec![2, 3, 4, 3]);
    let v: Vec<f32> = ds.read_raw().unwrap();
    assert_eq!(v[3 * (1 + 4 * (2 + 3))], 3.0 * 21.0); // x=1, y=2, z=1 → point 1 + 4·(2 + 3·1) = 21
                                                      // PolyData: all four topology groups even when empty
    let pp = d.path().join("p.vtkhdf");
    vtkhdf::write_polydata(&pp, &PolyData::from(&cloud(10))).unwrap();
    let f = hdf5::File::open(&pp).unwrap();
    for t in ["Vertices", "Lines", "Polygons", "Strips"] {
        assert!(f.group(&format!("VTKHDF/{t}")).is_ok(), "{t}");
    }
    assert_eq!(
        f.dataset("VTKHDF/Vertices/NumberOfCells")
            .unwrap()
            .read_raw::<i64>()
            .unwrap(),
        vec![10]
    );
}

#[test]
fn stl_round_trip_and_real_file() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("m.stl");
    let mut m = mesh();
    m.points.normals = None;
    m.points.colors = None;
    stl::write(&p, &m).unwrap();
    let r = stl::read(&p).unwrap();
    assert_eq!(r.points.positions, m.points.positions);
    assert_eq!(r.triangles, m.triangles);
    // ASCII
    let a = d.path().join("a.stl");
    std::fs::write(&a, "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid t\n").unwrap();
    assert_eq!(stl::read(&a).unwrap().triangles, vec![[0, 1, 2]]);
    std::fs::write(&a, b"garbage").unwrap();
    assert!(stl::read(&a)
        .unwrap_err()
        .to_string()
        .contains("not an STL"));
    // a real Visible Human bone: closed after merging (every edge shared by two triangles)
    let tal = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/vhf-lower-limb/bones");
    let f = std::fs::read_dir(&tal)
        .unwrap_or_else(|e| {
            panic!(
                "shared data not found at {}: {e} (the tests read ../shared/data beside the checkout)",
                tal.display()
            )
        })
        .flatten()
        .find(|e| {
            e.file_name()
                .to_string_lossy()
                .to_lowercase()
                .contains("talus")
        })
        .unwrap();
    let t = stl::read(&f.path()).unwrap();
    let mut edges = std::collections::HashMap::new();
    for tri in &t.triangles {
        for k in 0..3 {
            let (a, b) = (tri[k].min(tri[(k + 1) % 3]), tri[k].max(tri[(k + 1) % 3]));
            *edges.entry((a, b)).or_insert(0) += 1;
        }
    }
    assert!(t.triangles.len() > 1000);
    assert!(
        edges.values().all(|&c| c == 2),
        "talus STL is not closed after merging"
    );
}

/// The VTK XML conventions: zlib-compressed appended blocks (VTK's header: count, block
/// size, last size, compressed sizes) that inflate back to the values, the field data as
/// strings (`.vtp`) or bytes (`.vtu`), and `Normals` marked as the active normals.
#[test]
fn vtk_xml_is_compressed_and_carries_field_data_and_normals() {
    let d = tempfile::tempdir().unwrap();
    let n = 70_000; // more than one 64 KiB block of points
    let points: Vec<[f32; 3]> = (0..n).map(|i| [i as f32, 0.5, -1.0]).collect();
    let pc = PointCloud {
        positions: points.clone(),
        normals: Some(vec![[0.0, 0.0, 1.0]; n]),
        ..Default::default()
    };
    let mut pd = PolyData::from(&pc);
    pd.field_data = vec![
        ("units".into(), "mm".into()),
        ("subject".into(), "a & b".into()),
    ];
    let p = d.path().join("c.vtp");
    vtk_xml::write_vtp(&p, &pd).unwrap();
    let bytes = std::fs::read(&p).unwrap();
    let mark = b"<AppendedData encoding=\"raw\">\n_";
    let start = bytes.windows(mark.len()).position(|w| w == mark).unwrap() + mark.len();
    let head = String::from_utf8_lossy(&bytes[..start]).into_owned();
    assert!(
        head.contains("compressor=\"vtkZLibDataCompressor\""),
        "{head}"
    );
    assert!(head.contains("<PointData Normals=\"Normals\">"), "{head}");
    // "mm" and "a & b" as VTK's character codes, each ending in 0
    assert!(
        head.contains("Name=\"units\" NumberOfTuples=\"1\" format=\"ascii\">109 109 0<"),
        "{head}"
    );
    assert!(
        head.contains("Name=\"subject\" NumberOfTuples=\"1\" format=\"ascii\">97 32 38 32 98 0<"),
        "{head}"
    );
    // the Points array: its offset in the appended data, its blocks inflated
    let at = head.find("Name=\"Points\"").unwrap();
    let off: usize = head[at..]
        .split("offset=\"")
        .nth(1)
        .unwrap()
        .split('"')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let data = &bytes[start + off..];
    let word = |i: usize| u64::from_le_bytes(data[8 * i..8 * i + 8].try_into().unwrap()) as usize;
    let (blocks, size, last) = (word(0), word(1), word(2));
    let raw = n * 12;
    assert_eq!(
        (blocks, size, last),
        (raw.div_ceil(size), 1 << 16, raw - (blocks - 1) * size)
    );
    let mut at = 8 * (3 + blocks);
    let mut out = Vec::new();
    let mut z = libdeflater::Decompressor::new();
    for b in 0..blocks {
        let len = word(3 + b);
        let mut buf = vec![0u8; if b + 1 == blocks { last } else { size }];
        let got = z.zlib_decompress(&data[at..at + len], &mut buf).unwrap();
        assert_eq!(got, buf.len());
        out.extend_from_slice(&buf);
        at += len;
    }
    let want: Vec<u8> = points
        .iter()
        .flatten()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    assert_eq!(out, want);
    // .vtu: the field data as UInt8 arrays (meshio reads no string arrays)
    let u = d.path().join("c.vtu");
    vtk_xml::write_vtu(&u, &UnstructuredGrid::from(&pd)).unwrap();
    let t = String::from_utf8_lossy(&std::fs::read(&u).unwrap()).into_owned();
    assert!(
        t.contains("<DataArray type=\"UInt8\" Name=\"units\" NumberOfTuples=\"2\""),
        "{t}"
    );
    assert!(!t.contains("type=\"String\""));
}
