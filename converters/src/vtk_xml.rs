//! VTK XML: `.vtp` (PolyData), `.vtu` (UnstructuredGrid) and `.vti` (ImageData) writers.
//! Binary data go raw into an appended section (UInt64 block headers, little-endian).

use crate::{io_err, Attribute, CellArray, ImageGrid, PolyData, Result, UnstructuredGrid};
use std::fmt::Write as _;
use std::io::{BufWriter, Write};
use std::path::Path;

#[derive(Default)]
struct Doc {
    xml: String,
    blocks: Vec<Vec<u8>>,
    offset: u64,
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
        self.offset += 8 + bytes.len() as u64;
        self.blocks.push(bytes);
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
        let _ = writeln!(self.xml, "<{tag}>");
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
                "<?xml version=\"1.0\"?>\n<VTKFile type=\"{kind}\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n{open}\n"
            )?;
            w.write_all(self.xml.as_bytes())?;
            write!(w, "</{kind}>\n<AppendedData encoding=\"raw\">\n_")?;
            for b in &self.blocks {
                w.write_all(&(b.len() as u64).to_le_bytes())?;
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

/// Writes ImageData as `.vti`.
pub fn write_vti(path: &Path, g: &ImageGrid) -> Result<()> {
    g.check()?;
    let [nx, ny, nz] = g.dims;
    let ext = format!(
        "0 {} 0 {} 0 {}",
        nx.saturating_sub(1),
        ny.saturating_sub(1),
        nz.saturating_sub(1)
    );
    let mut d = Doc::default();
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
