//! Mesh export benchmark (run by bench/run): the VHF phantom's true skin (about 300k
//! vertices, 600k triangles) read from an archive and written by our converters as binary
//! PLY, OBJ, binary STL, VTU and VTP (zlib-compressed appended data) and VTKHDF, median of BENCH_REPS
//! runs each. The peers (bench/peers_export.py: meshio and trimesh) read the same arrays
//! from the same archive with h5py and write the formats they have. Prints one JSON object
//! per line.
//!
//! Usage: cargo bench --bench export -- ARCHIVE OUT_DIR

mod common;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use converters::ply::PlyEncoding;
use converters::{PolyData, TriMesh, UnstructuredGrid};
use rangebody::archive::Archive;
use std::path::Path;
use std::time::Instant;

fn main() {
    let args = common::positional(2, "cargo bench --bench export -- ARCHIVE OUT_DIR");
    let (archive, out) = (args[0].clone(), args[1].clone());
    let reps = common::reps(5);
    std::fs::create_dir_all(&out).unwrap();
    let mesh: TriMesh = Archive::open(&archive)
        .unwrap()
        .read_truth_mesh("skin")
        .unwrap();
    type Writer = fn(&Path, &TriMesh) -> converters::Result<()>;
    let writers: [(&str, Writer); 6] = [
        ("ply", |p, m| {
            converters::ply::write_mesh(p, m, PlyEncoding::BinaryLittleEndian)
        }),
        ("obj", |p, m| converters::obj::write(p, m)),
        ("stl", |p, m| converters::stl::write(p, m)),
        ("vtu", |p, m| {
            converters::vtk_xml::write_vtu(p, &UnstructuredGrid::from(&PolyData::from(m)))
        }),
        ("vtp", |p, m| {
            converters::vtk_xml::write_vtp(p, &PolyData::from(m))
        }),
        ("vtkhdf", |p, m| {
            converters::vtkhdf::write_polydata(p, &PolyData::from(m))
        }),
    ];
    for (ext, write) in writers {
        let path = out.join(format!("rangebody.{ext}"));
        let mut times = Vec::new();
        for _ in 0..reps {
            let _ = std::fs::remove_file(&path);
            let t = Instant::now();
            write(&path, &mesh).unwrap();
            times.push(t.elapsed().as_secs_f64());
        }
        times.sort_by(f64::total_cmp);
        let bytes = std::fs::metadata(&path).unwrap().len();
        println!(
            "{}",
            serde_json::json!({
                "bench": "export", "impl": "rangebody", "format": ext,
                "vertices": mesh.points.positions.len(), "triangles": mesh.triangles.len(),
                "seconds": (times[times.len() / 2] * 1e4).round() / 1e4, "bytes": bytes,
            })
        );
    }
}
