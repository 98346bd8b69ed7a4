//! Wavefront OBJ: reader (`v`, `vn`, `f` with `v`, `v/t`, `v//n`, `v/t/n` and negative
//! indices; polygons fan-triangulated; other statements ignored) and writer.

use crate::{format_err, io_err, PointCloud, Result, TriMesh};
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::Path;

/// Reads an OBJ file into a triangle mesh. Vertex normals are kept when every vertex
/// is given exactly one normal through the faces (or `vn` count equals `v` count).
pub fn read(path: &Path) -> Result<TriMesh> {
    let file = std::fs::File::open(path).map_err(io_err(path))?;
    let r = BufReader::new(file);
    let mut pos: Vec<[f32; 3]> = Vec::new();
    let mut nrm: Vec<[f32; 3]> = Vec::new();
    let mut tris: Vec<[u32; 3]> = Vec::new();
    let mut vn_of_v: Vec<Option<u32>> = Vec::new();
    let mut normals_consistent = true;
    let mut line = String::new();
    let mut r = r;
    let mut lineno = 0usize;
    loop {
        line.clear();
        let n = r.read_line(&mut line).map_err(io_err(path))?;
        if n == 0 {
            break;
        }
        lineno += 1;
        let s = line.trim();
        let mut it = s.split_whitespace();
        let Some(tag) = it.next() else { continue };
        let bad = |what: &str| format_err(path, format!("line {lineno}: {what}: '{s}'"));
        match tag {
            "v" | "vn" => {
                let mut p = [0f32; 3];
                for c in &mut p {
                    *c = it
                        .next()
                        .and_then(|t| t.parse().ok())
                        .ok_or_else(|| bad("expected three numbers"))?;
                }
                if tag == "v" {
                    pos.push(p);
                    vn_of_v.push(None);
                } else {
                    nrm.push(p);
                }
            }
            "f" => {
                let mut corners: Vec<u32> = Vec::with_capacity(4);
                for tok in it {
                    let mut parts = tok.split('/');
                    let vi =
                        resolve(parts.next(), pos.len()).ok_or_else(|| bad("bad vertex index"))?;
                    let _vt = parts.next();
                    if let Some(nt) = parts.next().filter(|t| !t.is_empty()) {
                        let ni =
                            resolve(Some(nt), nrm.len()).ok_or_else(|| bad("bad normal index"))?;
                        match vn_of_v[vi as usize] {
                            None => vn_of_v[vi as usize] = Some(ni),
                            Some(prev) if prev != ni => normals_consistent = false,
                            _ => {}
                        }
                    }
                    corners.push(vi);
                }
                if corners.len() < 3 {
                    return Err(bad("a face needs three corners"));
                }
                for k in 1..corners.len() - 1 {
                    tris.push([corners[0], corners[k], corners[k + 1]]);
                }
            }
            _ => {}
        }
    }
    let normals = if !nrm.is_empty() && normals_consistent && vn_of_v.iter().all(|x| x.is_some()) {
        Some(vn_of_v.iter().map(|i| nrm[i.unwrap() as usize]).collect())
    } else if !nrm.is_empty() && nrm.len() == pos.len() && vn_of_v.iter().all(|x| x.is_none()) {
        Some(nrm)
    } else {
        None
    };
    Ok(TriMesh {
        points: PointCloud {
            positions: pos,
            normals,
            ..Default::default()
        },
        triangles: tris,
        cell_data: Vec::new(),
    })
}

/// OBJ index (1-based, or negative from the end) to a 0-based index below `len`.
fn resolve(tok: Option<&str>, len: usize) -> Option<u32> {
    let i: i64 = tok?.parse().ok()?;
    let j = if i > 0 { i - 1 } else { len as i64 + i };
    (j >= 0 && (j as usize) < len).then_some(j as u32)
}

/// Writes a triangle mesh as OBJ (with `vn` when the mesh has normals).
pub fn write(path: &Path, mesh: &TriMesh) -> Result<()> {
    let file = std::fs::File::create(path).map_err(io_err(path))?;
    let mut w = BufWriter::with_capacity(1 << 20, file);
    let e = io_err(path);
    let res: std::io::Result<()> = (|| {
        writeln!(w, "# written by rangebody converters")?;
        for p in &mesh.points.positions {
            writeln!(w, "v {} {} {}", p[0], p[1], p[2])?;
        }
        if let Some(n) = &mesh.points.normals {
            for p in n {
                writeln!(w, "vn {} {} {}", p[0], p[1], p[2])?;
            }
            for t in &mesh.triangles {
                let (a, b, c) = (t[0] + 1, t[1] + 1, t[2] + 1);
                writeln!(w, "f {a}//{a} {b}//{b} {c}//{c}")?;
            }
        } else {
            for t in &mesh.triangles {
                writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
            }
        }
        w.flush()
    })();
    res.map_err(e)
}
