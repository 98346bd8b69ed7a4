//! VTK XML: `.vtp` (PolyData), `.vtu` (UnstructuredGrid), `.vti` (ImageData) and `.vts`
//! (StructuredGrid) writers.
//!
//! Binary data go into an appended section, zlib-compressed as VTK's own writer does
//! (`compressor="vtkZLibDataCompressor"`, UInt64 headers: per array the number of blocks,
//! the block size, the last block's size and each block's compressed size, then the
//! blocks). The dataset's field data (named strings) is written as `String` arrays (in
//! `.vtu`, which meshio reads, as UInt8 arrays of their bytes); a point array named
//! [`NORMALS`] with three components is marked as the active normals.

use crate::{
    io_err, Attribute, CellArray, ImageGrid, PolyData, Result, StructuredGrid, UnstructuredGrid,
    NORMALS,
};
use std::fmt::Write as _;
use std::io::{BufWriter, Write};
use std::path::Path;

/// Bytes per compressed block (VTK's default is 32 KiB; any size reads back).
const BLOCK: usize = 1 << 16;
/// libdeflate's level: with the blocks on both cores, 1 wrote the phantom's true skin (300 k
/// vertices) as `.vtp` in 0.058 s against 0.209 s at 6 (one core), the file no larger (5.7 MB;
/// bench/export.rs).
const LEVEL: i32 = 1;

#[derive(Default)]
struct Doc {
    xml: String,
    blocks: Vec<Vec<u8>>,
    offset: u64,
}

/// `bytes` as VTK's compressed appended block: the header (UInt64 count, block size, last
/// block's size, each block's compressed size) and the zlib streams.
fn compressed(bytes: &[u8]) -> Vec<u8> {
    use rayon::prelude::*;
    let chunks: Vec<&[u8]> = bytes.chunks(BLOCK).collect();
    let mut header: Vec<u64> = vec![
        chunks.len() as u64,
        BLOCK as u64,
        chunks.last().map_or(0, |c| c.len() as u64),
    ];
    // blocks are independent streams: compressed on every core, in order
    let streams: Vec<Vec<u8>> = chunks
        .par_iter()
        .map_init(
            || {
                libdeflater::Compressor::new(
                    libdeflater::CompressionLvl::new(LEVEL).expect("level"),
                )
            },
            |z, c| {
                let mut out = vec![0u8; z.zlib_compress_bound(c.len())];
                let n = z.zlib_compress(c, &mut out).expect("bound is enough");
                out.truncate(n);
                out
            },
        )
        .collect();
    let mut body = Vec::with_capacity(streams.iter().map(Vec::len).sum());
    for s in &streams {
        header.push(s.len() as u64);
        body.extend_from_slice(s);
    }
    let mut v: Vec<u8> = header.iter().flat_map(|h| h.to_le_bytes()).collect();
    v.extend_from_slice(&body);
    v
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('"', "&quot;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

impl Doc {
    fn array(&mut self, vtk_type: &str, name: Option<&str>, ncomp: usize, bytes: Vec<u8>) {
        let name = name
            .map(|n| format!(" Name=\"{}\"", esc(n)))
            .unwrap_or_default();
        let _ = writeln!(
            self.xml,
            "<DataArray type=\"{vtk_type}\"{name} NumberOfComponents=\"{ncomp}\" format=\"appended\" offset=\"{}\"/>",
            self.offset
        );
        let block = compressed(&bytes);
        self.offset += block.len() as u64;
        self.blocks.push(block);
    }
    /// The dataset's field data, as VTK writes strings (each a tuple of character codes
    /// ending in 0), or, with `chars`, as UInt8 arrays of the strings' bytes: meshio 5 reads
    /// no VTK string arrays, and it reads `.vtu`.
    fn field(&mut self, field: &[(String, String)], chars: bool) {
        if field.is_empty() {
            return;
        }
        self.xml.push_str("<FieldData>\n");
        for (name, value) in field {
            if chars {
                let _ = writeln!(
                    self.xml,
                    "<DataArray type=\"UInt8\" Name=\"{}\" NumberOfTuples=\"{}\" NumberOfComponents=\"1\" format=\"appended\" offset=\"{}\"/>",
                    esc(name),
                    value.len(),
                    self.offset
                );
                let block = compressed(value.as_bytes());
                self.offset += block.len() as u64;
                self.blocks.push(block);
                continue;
            }
            let codes: Vec<String> = value
                .bytes()
                .chain(std::iter::once(0))
                .map(|b| b.to_string())
                .collect();
            let _ = writeln!(
                self.xml,
                "<Array type=\"String\" Name=\"{}\" NumberOfTuples=\"1\" format=\"ascii\">{}</Array>",
                esc(name),
                codes.join(" ")
            );
        }
        self.xml.push_str("</FieldData>\n");
    }
    fn attr(&mut self, a: &Attribute) {
        self.array(
            a.values.vtk_type(),
            Some(&a.name),
            a.ncomp,
            a.values.to_le_bytes(),
        );
    }
    fn data(&mut self, tag: &str, arrays: &[Attribute]) {
        let normals =
            tag == "PointData" && arrays.iter().any(|a| a.name == NORMALS && a.ncomp == 3);
        if normals {
            let _ = writeln!(self.xml, "<{tag} Normals=\"{NORMALS}\">");
        } else {
            let _ = writeln!(self.xml, "<{tag}>");
        }
        for a in arrays {
            self.attr(a);
        }
        let _ = writeln!(self.xml, "</{tag}>");
    }
    fn points(&mut self, pts: &[[f32; 3]]) {
        self.xml.push_str("<Points>\n");
        let b: Vec<u8> = pts.iter().flatten().flat_map(|x| x.to_le_bytes()).collect();
        self.array("Float32", Some("Points"), 3, b);
        self.xml.push_str("</Points>\n");
    }
    fn cells(&mut self, tag: &str, c: &CellArray, types: Option<&[u8]>) {
        let _ = writeln!(self.xml, "<{tag}>");
        let conn: Vec<u8> = c
            .connectivity
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        self.array("Int64", Some("connectivity"), 1, conn);
        let offs: Vec<u8> = c
            .offsets
            .iter()
            .skip(1)
            .flat_map(|x| x.to_le_bytes())
            .collect();
        self.array("Int64", Some("offsets"), 1, offs);
        if let Some(t) = types {
            self.array("UInt8", Some("types"), 1, t.to_vec());
        }
        let _ = writeln!(self.xml, "</{tag}>");
    }
    fn write(self, path: &Path, kind: &str, open: &str) -> Result<()> {
        let f = std::fs::File::create(path).map_err(io_err(path))?;
        let mut w = BufWriter::with_capacity(1 << 20, f);
        let r: std::io::Result<()> = (|| {
            write!(
                w,
                "<?xml version=\"1.0\"?>\n<VTKFile type=\"{kind}\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\" compressor=\"vtkZLibDataCompressor\">\n{open}\n"
            )?;
            w.write_all(self.xml.as_bytes())?;
            write!(w, "</{kind}>\n<AppendedData encoding=\"raw\">\n_")?;
            for b in &self.blocks {
                w.write_all(b)?;
            }
            write!(w, "\n</AppendedData>\n</VTKFile>\n")?;
            w.flush()
        })();
        r.map_err(io_err(path))
    }
}

/// Writes PolyData as `.vtp`.
pub fn write_vtp(path: &Path, p: &PolyData) -> Result<()> {
    let mut d = Doc::default();
    d.field(&p.field_data, false);
    let _ = writeln!(
        d.xml,
        "<Piece NumberOfPoints=\"{}\" NumberOfVerts=\"{}\" NumberOfLines=\"{}\" NumberOfStrips=\"0\" NumberOfPolys=\"{}\">",
        p.points.len(),
        p.verts.len(),
        p.lines.len(),
        p.polys.len()
    );
    d.data("PointData", &p.point_data);
    d.data("CellData", &p.cell_data);
    d.points(&p.points);
    d.cells("Verts", &p.verts, None);
    d.cells("Lines", &p.lines, None);
    d.cells("Strips", &CellArray::new(), None);
    d.cells("Polys", &p.polys, None);
    d.xml.push_str("</Piece>\n");
    d.write(path, "PolyData", "<PolyData>")
}

/// Writes a ParaView collection (`.pvd`): a time series of datasets, each `(time, file)`
/// with the file relative to the collection's folder.
pub fn write_pvd(path: &Path, entries: &[(f64, String)]) -> Result<()> {
    let mut x = String::from(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\" byte_order=\"LittleEndian\">\n<Collection>\n",
    );
    for (t, f) in entries {
        let f = f
            .replace('&', "&amp;")
            .replace('"', "&quot;")
            .replace('<', "&lt;");
        let _ = writeln!(
            x,
            "<DataSet timestep=\"{t}\" group=\"\" part=\"0\" file=\"{f}\"/>"
        );
    }
    x.push_str("</Collection>\n</VTKFile>\n");
    std::fs::write(path, x).map_err(io_err(path))
}

/// Writes an UnstructuredGrid as `.vtu`.
pub fn write_vtu(path: &Path, g: &UnstructuredGrid) -> Result<()> {
    let mut d = Doc::default();
    d.field(&g.field_data, true);
    let _ = writeln!(
        d.xml,
        "<Piece NumberOfPoints=\"{}\" NumberOfCells=\"{}\">",
        g.points.len(),
        g.types.len()
    );
    d.data("PointData", &g.point_data);
    d.data("CellData", &g.cell_data);
    d.points(&g.points);
    d.cells("Cells", &g.cells, Some(&g.types));
    d.xml.push_str("</Piece>\n");
    d.write(path, "UnstructuredGrid", "<UnstructuredGrid>")
}

/// VTK's extent of a grid of `dims` points: `0 nx-1 0 ny-1 0 nz-1`.
fn extent(dims: [usize; 3]) -> String {
    let [nx, ny, nz] = dims.map(|d| d.saturating_sub(1));
    format!("0 {nx} 0 {ny} 0 {nz}")
}

/// Writes ImageData as `.vti`.
pub fn write_vti(path: &Path, g: &ImageGrid) -> Result<()> {
    g.check()?;
    let [nx, ny, nz] = g.dims;
    let ext = extent([nx, ny, nz]);
    let mut d = Doc::default();
    d.field(&g.field_data, false);
    let _ = writeln!(d.xml, "<Piece Extent=\"{ext}\">");
    d.data("PointData", &g.point_data);
    d.data("CellData", &g.cell_data);
    d.xml.push_str("</Piece>\n");
    let open = format!(
        "<ImageData WholeExtent=\"{ext}\" Origin=\"{} {} {}\" Spacing=\"{} {} {}\" Direction=\"1 0 0 0 1 0 0 0 1\">",
        g.origin[0], g.origin[1], g.origin[2], g.spacing[0], g.spacing[1], g.spacing[2]
    );
    d.write(path, "ImageData", &open)
}

/// Writes a StructuredGrid as `.vts` (points hidden by a `vtkGhostType` array stay in the
/// file with whatever coordinates they have, NaN included; VTK skips them).
pub fn write_vts(path: &Path, g: &StructuredGrid) -> Result<()> {
    let [nx, ny, nz] = g.dims;
    let n = nx * ny * nz;
    if g.points.len() != n {
        return Err(crate::Error::Invalid(format!(
            "structured grid of {nx}×{ny}×{nz} with {} points",
            g.points.len()
        )));
    }
    if let Some(a) = g.point_data.iter().find(|a| a.tuples() != n) {
        return Err(crate::Error::Invalid(format!(
            "point array '{}' has {} tuples, grid has {n} points",
            a.name,
            a.tuples()
        )));
    }
    let ext = extent([nx, ny, nz]);
    let mut d = Doc::default();
    d.field(&g.field_data, false);
    let _ = writeln!(d.xml, "<Piece Extent=\"{ext}\">");
    d.data("PointData", &g.point_data);
    d.data("CellData", &[]);
    d.points(&g.points);
    d.xml.push_str("</Piece>\n");
    d.write(
        path,
        "StructuredGrid",
        &format!("<StructuredGrid WholeExtent=\"{ext}\">"),
    )
}
