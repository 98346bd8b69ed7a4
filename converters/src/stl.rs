//! STL: reader (binary and ASCII; identical vertices merged into an indexed mesh) and
//! binary writer.

use crate::{format_err, io_err, PointCloud, Result, TriMesh};
use std::collections::HashMap;
use std::io::{BufWriter, Write};
use std::path::Path;

/// Reads an STL file into an indexed triangle mesh (vertices with identical coordinates
/// are merged, so a closed surface comes back closed).
pub fn read(path: &Path) -> Result<TriMesh> {
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let binary_len = |n: u64| 84 + 50 * n;
    let tris: Vec<[[f32; 3]; 3]> = if bytes.len() >= 84
        && binary_len(u32::from_le_bytes(bytes[80..84].try_into().unwrap()) as u64)
            == bytes.len() as u64
    {
        let n = u32::from_le_bytes(bytes[80..84].try_into().unwrap()) as usize;
        let f = |o: usize| f32::from_le_bytes(bytes[o..o + 4].try_into().unwrap());
        (0..n)
            .map(|i| {
                let b = 84 + 50 * i + 12;
                [0, 1, 2].map(|v| [f(b + 12 * v), f(b + 12 * v + 4), f(b + 12 * v + 8)])
            })
            .collect()
    } else if bytes.starts_with(b"solid") {
        let text = std::str::from_utf8(&bytes)
            .map_err(|_| format_err(path, "ASCII STL is not valid UTF-8"))?;
        let mut out = Vec::new();
        let mut cur: Vec<[f32; 3]> = Vec::with_capacity(3);
        for (ln, line) in text.lines().enumerate() {
            let mut it = line.split_whitespace();
            match it.next() {
                Some("vertex") => {
                    let mut p = [0f32; 3];
                    for c in &mut p {
                        *c = it.next().and_then(|t| t.parse().ok()).ok_or_else(|| {
                            format_err(path, format!("line {}: bad vertex", ln + 1))
                        })?;
                    }
                    cur.push(p);
                }
                Some("endfacet") => {
                    if cur.len() != 3 {
                        return Err(format_err(
                            path,
                            format!(
                                "line {}: a facet needs 3 vertices, has {}",
                                ln + 1,
                                cur.len()
                            ),
                        ));
                    }
                    out.push([cur[0], cur[1], cur[2]]);
                    cur.clear();
                }
                _ => {}
            }
        }
        out
    } else {
        return Err(format_err(
            path,
            format!("not an STL file: {} bytes is not 84 + 50 × the triangle count, and no 'solid' header", bytes.len()),
        ));
    };
    let mut index: HashMap<[u32; 3], u32> = HashMap::new();
    let mut positions = Vec::new();
    let mut triangles = Vec::with_capacity(tris.len());
    for t in &tris {
        if t.iter().flatten().any(|c| !c.is_finite()) {
            return Err(format_err(path, "a vertex is NaN or infinite"));
        }
        let ids = t.map(|p| {
            *index.entry(p.map(f32::to_bits)).or_insert_with(|| {
                positions.push(p);
                (positions.len() - 1) as u32
            })
        });
        triangles.push(ids);
    }
    Ok(TriMesh {
        points: PointCloud {
            positions,
            ..Default::default()
        },
        triangles,
        cell_data: Vec::new(),
    })
}

/// Writes a triangle mesh as binary STL (face normals from the vertex order).
pub fn write(path: &Path, mesh: &TriMesh) -> Result<()> {
    let f = std::fs::File::create(path).map_err(io_err(path))?;
    let mut w = BufWriter::new(f);
    let r: std::io::Result<()> = (|| {
        let mut header = [0u8; 80];
        let text = b"binary STL written by rangebody converters";
        header[..text.len()].copy_from_slice(text);
        w.write_all(&header)?;
        w.write_all(&(mesh.triangles.len() as u32).to_le_bytes())?;
        for t in &mesh.triangles {
            let p = t.map(|i| mesh.points.positions[i as usize]);
            let (a, b) = (sub(p[1], p[0]), sub(p[2], p[0]));
            let mut n = [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ];
            let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if l > 0.0 {
                n = n.map(|c| c / l);
            }
            for v in std::iter::once(n).chain(p) {
                for c in v {
                    w.write_all(&c.to_le_bytes())?;
                }
            }
            w.write_all(&[0, 0])?;
        }
        w.flush()
    })();
    r.map_err(io_err(path))
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
