//! Legacy VTK (`.vtk`), binary (big-endian), file version 4.2: PolyData, ImageData
//! (STRUCTURED_POINTS) and UnstructuredGrid writers. A point array named [`NORMALS`] with
//! three components is written as the dataset's `NORMALS` (VTK's active normals), but for
//! an UnstructuredGrid, which meshio 5 reads and whose reader has no `NORMALS`; the
//! dataset's field data (named strings) as `FIELD FieldData` arrays of each string's bytes
//! (`unsigned_char`: meshio 5 reads no string arrays).

use crate::{
    io_err, Attribute, CellArray, ImageGrid, PolyData, Result, UnstructuredGrid, Values, NORMALS,
};
use std::io::{BufWriter, Write};
use std::path::Path;

struct Out<W: Write> {
    w: W,
}

impl<W: Write> Out<W> {
    fn text(&mut self, s: &str) -> std::io::Result<()> {
        self.w.write_all(s.as_bytes())
    }
    fn bin(&mut self, b: &[u8]) -> std::io::Result<()> {
        self.w.write_all(b)?;
        self.w.write_all(b"\n")
    }
    fn points(&mut self, pts: &[[f32; 3]]) -> std::io::Result<()> {
        self.text(&format!("POINTS {} float\n", pts.len()))?;
        let mut b = Vec::with_capacity(pts.len() * 12);
        for p in pts {
            for x in p {
                b.extend_from_slice(&x.to_be_bytes());
            }
        }
        self.bin(&b)
    }
    fn cells(&mut self, keyword: &str, c: &CellArray) -> std::io::Result<()> {
        let n = c.len();
        self.text(&format!("{keyword} {} {}\n", n, n + c.connectivity.len()))?;
        let mut b = Vec::with_capacity((n + c.connectivity.len()) * 4);
        for i in 0..n {
            let cell = c.cell(i);
            b.extend_from_slice(&(cell.len() as i32).to_be_bytes());
            for &id in cell {
                b.extend_from_slice(&(id as i32).to_be_bytes());
            }
        }
        self.bin(&b)
    }
    /// The dataset's field data: each string as an `unsigned_char` array of its bytes
    /// (meshio 5, which reads legacy files, reads no string arrays).
    fn field(&mut self, field: &[(String, String)]) -> std::io::Result<()> {
        if field.is_empty() {
            return Ok(());
        }
        self.text(&format!("FIELD FieldData {}\n", field.len()))?;
        for (name, value) in field {
            self.text(&format!(
                "{} 1 {} unsigned_char\n",
                legacy_name(name),
                value.len()
            ))?;
            self.bin(value.as_bytes())?;
        }
        Ok(())
    }
    /// `section`'s arrays; with `normals`, a point array [`NORMALS`] as the `NORMALS`
    /// section (VTK's active normals).
    fn arrays(
        &mut self,
        section: &str,
        n: usize,
        arrays: &[Attribute],
        normals: bool,
    ) -> std::io::Result<()> {
        if arrays.is_empty() {
            return Ok(());
        }
        self.text(&format!("{section} {n}\n"))?;
        let (normals, rest): (Vec<&Attribute>, Vec<&Attribute>) = arrays
            .iter()
            .partition(|a| normals && section == "POINT_DATA" && a.name == NORMALS && a.ncomp == 3);
        for a in normals.iter().take(1) {
            self.text(&format!("NORMALS {NORMALS} {}\n", a.values.legacy_type()))?;
            self.bin(&a.values.to_be_bytes())?;
        }
        let rest: Vec<&Attribute> = rest
            .into_iter()
            .chain(normals.into_iter().skip(1))
            .collect();
        if rest.is_empty() {
            return Ok(());
        }
        self.text(&format!("FIELD FieldData {}\n", rest.len()))?;
        for a in rest {
            self.text(&format!(
                "{} {} {} {}\n",
                legacy_name(&a.name),
                a.ncomp,
                a.tuples(),
                a.values.legacy_type()
            ))?;
            self.bin(&a.values.to_be_bytes())?;
        }
        Ok(())
    }
}

/// A name as the legacy format takes it (no whitespace).
fn legacy_name(name: &str) -> String {
    name.chars()
        .map(|c| if c.is_whitespace() { '_' } else { c })
        .collect()
}

fn header<W: Write>(o: &mut Out<W>, kind: &str, field: &[(String, String)]) -> std::io::Result<()> {
    o.text("# vtk DataFile Version 4.2\nwritten by rangebody converters\nBINARY\n")?;
    o.text(&format!("DATASET {kind}\n"))?;
    o.field(field)
}

fn create(path: &Path) -> Result<Out<BufWriter<std::fs::File>>> {
    let f = std::fs::File::create(path).map_err(io_err(path))?;
    Ok(Out {
        w: BufWriter::with_capacity(1 << 20, f),
    })
}

/// Writes PolyData (points, vertices, lines, polygons, point and cell arrays).
pub fn write_polydata(path: &Path, p: &PolyData) -> Result<()> {
    let mut o = create(path)?;
    let r: std::io::Result<()> = (|| {
        header(&mut o, "POLYDATA", &p.field_data)?;
        o.points(&p.points)?;
        if !p.verts.is_empty() {
            o.cells("VERTICES", &p.verts)?;
        }
        if !p.lines.is_empty() {
            o.cells("LINES", &p.lines)?;
        }
        if !p.polys.is_empty() {
            o.cells("POLYGONS", &p.polys)?;
        }
        o.arrays("CELL_DATA", p.n_cells(), &p.cell_data, true)?;
        o.arrays("POINT_DATA", p.points.len(), &p.point_data, true)?;
        o.w.flush()
    })();
    r.map_err(io_err(path))
}

/// Writes an UnstructuredGrid.
pub fn write_unstructured(path: &Path, g: &UnstructuredGrid) -> Result<()> {
    let mut o = create(path)?;
    let r: std::io::Result<()> = (|| {
        header(&mut o, "UNSTRUCTURED_GRID", &g.field_data)?;
        o.points(&g.points)?;
        o.cells("CELLS", &g.cells)?;
        o.text(&format!("CELL_TYPES {}\n", g.types.len()))?;
        let t = Values::I32(g.types.iter().map(|&t| t as i32).collect());
        o.bin(&t.to_be_bytes())?;
        // meshio 5 reads legacy unstructured grids but has no NORMALS section: there the
        // normals stay a plain array
        o.arrays("CELL_DATA", g.types.len(), &g.cell_data, false)?;
        o.arrays("POINT_DATA", g.points.len(), &g.point_data, false)?;
        o.w.flush()
    })();
    r.map_err(io_err(path))
}

/// Writes ImageData as STRUCTURED_POINTS.
pub fn write_image(path: &Path, g: &ImageGrid) -> Result<()> {
    g.check()?;
    let mut o = create(path)?;
    let r: std::io::Result<()> = (|| {
        header(&mut o, "STRUCTURED_POINTS", &g.field_data)?;
        let [nx, ny, nz] = g.dims;
        o.text(&format!("DIMENSIONS {nx} {ny} {nz}\n"))?;
        o.text(&format!(
            "ORIGIN {} {} {}\nSPACING {} {} {}\n",
            g.origin[0], g.origin[1], g.origin[2], g.spacing[0], g.spacing[1], g.spacing[2]
        ))?;
        o.arrays("CELL_DATA", g.n_cells(), &g.cell_data, true)?;
        o.arrays("POINT_DATA", g.n_points(), &g.point_data, true)?;
        o.w.flush()
    })();
    r.map_err(io_err(path))
}
