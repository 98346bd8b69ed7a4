//! The neutral data types shared by every format module.

use crate::{Error, Result};

/// A typed, flat array of values with `ncomp` components per tuple (VTK's "DataArray").
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    F32(Vec<f32>),
    F64(Vec<f64>),
    U8(Vec<u8>),
    U16(Vec<u16>),
    I32(Vec<i32>),
    U32(Vec<u32>),
}

impl Values {
    /// Appends `other`'s values (of the same type).
    pub fn extend(&mut self, other: &Values) -> std::result::Result<(), String> {
        match (self, other) {
            (Values::F32(a), Values::F32(b)) => a.extend_from_slice(b),
            (Values::F64(a), Values::F64(b)) => a.extend_from_slice(b),
            (Values::U8(a), Values::U8(b)) => a.extend_from_slice(b),
            (Values::U16(a), Values::U16(b)) => a.extend_from_slice(b),
            (Values::I32(a), Values::I32(b)) => a.extend_from_slice(b),
            (Values::U32(a), Values::U32(b)) => a.extend_from_slice(b),
            _ => return Err("arrays of different types".into()),
        }
        Ok(())
    }

    pub fn len(&self) -> usize {
        match self {
            Values::F32(v) => v.len(),
            Values::F64(v) => v.len(),
            Values::U8(v) => v.len(),
            Values::U16(v) => v.len(),
            Values::I32(v) => v.len(),
            Values::U32(v) => v.len(),
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// VTK's name of the element type (`Float32`, `UInt8`, ...).
    pub fn vtk_type(&self) -> &'static str {
        match self {
            Values::F32(_) => "Float32",
            Values::F64(_) => "Float64",
            Values::U8(_) => "UInt8",
            Values::U16(_) => "UInt16",
            Values::I32(_) => "Int32",
            Values::U32(_) => "UInt32",
        }
    }
    /// The legacy VTK name of the element type.
    pub fn legacy_type(&self) -> &'static str {
        match self {
            Values::F32(_) => "float",
            Values::F64(_) => "double",
            Values::U8(_) => "unsigned_char",
            Values::U16(_) => "unsigned_short",
            Values::I32(_) => "int",
            Values::U32(_) => "unsigned_int",
        }
    }
    /// Little-endian bytes of the values.
    pub fn to_le_bytes(&self) -> Vec<u8> {
        self.bytes(false)
    }
    /// Big-endian bytes of the values (legacy VTK binary).
    pub fn to_be_bytes(&self) -> Vec<u8> {
        self.bytes(true)
    }
    fn bytes(&self, big: bool) -> Vec<u8> {
        macro_rules! conv {
            ($v:expr) => {{
                let mut out = Vec::with_capacity(std::mem::size_of_val(&$v[..]));
                for &x in $v.iter() {
                    out.extend_from_slice(&if big {
                        x.to_be_bytes()
                    } else {
                        x.to_le_bytes()
                    });
                }
                out
            }};
        }
        match self {
            Values::F32(v) => conv!(v),
            Values::F64(v) => conv!(v),
            Values::U8(v) => v.clone(),
            Values::U16(v) => conv!(v),
            Values::I32(v) => conv!(v),
            Values::U32(v) => conv!(v),
        }
    }
}

/// A named attribute array attached to points or cells.
#[derive(Debug, Clone, PartialEq)]
pub struct Attribute {
    pub name: String,
    /// Components per tuple (1 for scalars, 3 for vectors).
    pub ncomp: usize,
    pub values: Values,
}

impl Attribute {
    pub fn scalars(name: impl Into<String>, values: Values) -> Self {
        Attribute {
            name: name.into(),
            ncomp: 1,
            values,
        }
    }
    pub fn vectors(name: impl Into<String>, v: &[[f32; 3]]) -> Self {
        Attribute {
            name: name.into(),
            ncomp: 3,
            values: Values::F32(v.iter().flatten().copied().collect()),
        }
    }
    /// Number of tuples.
    pub fn tuples(&self) -> usize {
        self.values.len() / self.ncomp.max(1)
    }
}

/// Points with optional normals, colours and any number of named per-point arrays.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    pub positions: Vec<[f32; 3]>,
    pub normals: Option<Vec<[f32; 3]>>,
    pub colors: Option<Vec<[u8; 3]>>,
    pub scalars: Vec<Attribute>,
}

/// A triangle mesh: a point cloud plus triangles (indices into `points.positions`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriMesh {
    pub points: PointCloud,
    pub triangles: Vec<[u32; 3]>,
    /// Per-triangle arrays.
    pub cell_data: Vec<Attribute>,
}

/// Polylines: each line is a list of indices into `points.positions`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Polylines {
    pub points: PointCloud,
    pub lines: Vec<Vec<u32>>,
    pub cell_data: Vec<Attribute>,
}

/// A regular grid of points (VTK ImageData). Arrays are ordered x fastest, then y, then z.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ImageGrid {
    /// Number of points along x, y, z.
    pub dims: [usize; 3],
    pub origin: [f64; 3],
    pub spacing: [f64; 3],
    pub point_data: Vec<Attribute>,
    pub cell_data: Vec<Attribute>,
    /// The dataset's field data: named strings (units, subject, source …).
    pub field_data: Vec<(String, String)>,
}

impl ImageGrid {
    pub fn n_points(&self) -> usize {
        self.dims.iter().product()
    }
    pub fn n_cells(&self) -> usize {
        self.dims
            .iter()
            .map(|&d| d.saturating_sub(1).max(1))
            .product()
    }
    /// Checks that every array has one tuple per point (or cell).
    pub fn check(&self) -> Result<()> {
        for a in &self.point_data {
            if a.tuples() != self.n_points() || a.values.len() % a.ncomp != 0 {
                return Err(Error::Invalid(format!(
                    "point array '{}' has {} tuples, grid has {} points",
                    a.name,
                    a.tuples(),
                    self.n_points()
                )));
            }
        }
        for a in &self.cell_data {
            if a.tuples() != self.n_cells() {
                return Err(Error::Invalid(format!(
                    "cell array '{}' has {} tuples, grid has {} cells",
                    a.name,
                    a.tuples(),
                    self.n_cells()
                )));
            }
        }
        Ok(())
    }
}

/// Cells as VTK stores them: `offsets` (n + 1 entries, starting at 0) into `connectivity`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CellArray {
    pub offsets: Vec<i64>,
    pub connectivity: Vec<i64>,
}

impl CellArray {
    pub fn new() -> Self {
        CellArray {
            offsets: vec![0],
            connectivity: Vec::new(),
        }
    }
    pub fn push(&mut self, ids: impl IntoIterator<Item = i64>) {
        if self.offsets.is_empty() {
            self.offsets.push(0);
        }
        self.connectivity.extend(ids);
        self.offsets.push(self.connectivity.len() as i64);
    }
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn cell(&self, i: usize) -> &[i64] {
        &self.connectivity[self.offsets[i] as usize..self.offsets[i + 1] as usize]
    }
}

/// VTK's PolyData: the common form that point clouds, meshes and polylines are written in.
/// Cell data is ordered vertices, then lines, then polygons (VTK's order).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PolyData {
    pub points: Vec<[f32; 3]>,
    pub verts: CellArray,
    pub lines: CellArray,
    pub polys: CellArray,
    pub point_data: Vec<Attribute>,
    pub cell_data: Vec<Attribute>,
    /// The dataset's field data: named strings (units, subject, source …).
    pub field_data: Vec<(String, String)>,
}

impl PolyData {
    pub fn n_cells(&self) -> usize {
        self.verts.len() + self.lines.len() + self.polys.len()
    }
}

fn point_attributes(pc: &PointCloud) -> Vec<Attribute> {
    let mut out = Vec::new();
    if let Some(n) = &pc.normals {
        out.push(Attribute::vectors(NORMALS, n));
    }
    if let Some(c) = &pc.colors {
        out.push(Attribute {
            name: "RGB".into(),
            ncomp: 3,
            values: Values::U8(c.iter().flatten().copied().collect()),
        });
    }
    out.extend(pc.scalars.iter().cloned());
    out
}

impl From<&PointCloud> for PolyData {
    /// One vertex cell per point, so that every reader shows the points.
    fn from(pc: &PointCloud) -> Self {
        let n = pc.positions.len() as i64;
        PolyData {
            points: pc.positions.clone(),
            verts: CellArray {
                offsets: (0..=n).collect(),
                connectivity: (0..n).collect(),
            },
            lines: CellArray::new(),
            polys: CellArray::new(),
            point_data: point_attributes(pc),
            cell_data: Vec::new(),
            field_data: Vec::new(),
        }
    }
}

impl From<&TriMesh> for PolyData {
    fn from(m: &TriMesh) -> Self {
        let n = m.triangles.len() as i64;
        PolyData {
            points: m.points.positions.clone(),
            verts: CellArray::new(),
            lines: CellArray::new(),
            polys: CellArray {
                offsets: (0..=n).map(|i| 3 * i).collect(),
                connectivity: m.triangles.iter().flatten().map(|&i| i as i64).collect(),
            },
            point_data: point_attributes(&m.points),
            cell_data: m.cell_data.clone(),
            field_data: Vec::new(),
        }
    }
}

impl From<&Polylines> for PolyData {
    fn from(p: &Polylines) -> Self {
        let mut lines = CellArray::new();
        for l in &p.lines {
            lines.push(l.iter().map(|&i| i as i64));
        }
        PolyData {
            points: p.points.positions.clone(),
            verts: CellArray::new(),
            lines,
            polys: CellArray::new(),
            point_data: point_attributes(&p.points),
            cell_data: p.cell_data.clone(),
            field_data: Vec::new(),
        }
    }
}

/// VTK cell type ids used here.
pub mod cell_type {
    pub const VERTEX: u8 = 1;
    pub const LINE: u8 = 3;
    pub const POLY_LINE: u8 = 4;
    pub const TRIANGLE: u8 = 5;
    pub const POLYGON: u8 = 7;
    pub const HEXAHEDRON: u8 = 12;
}

/// VTK's UnstructuredGrid.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct UnstructuredGrid {
    pub points: Vec<[f32; 3]>,
    pub cells: CellArray,
    pub types: Vec<u8>,
    pub point_data: Vec<Attribute>,
    pub cell_data: Vec<Attribute>,
    /// The dataset's field data: named strings (units, subject, source …).
    pub field_data: Vec<(String, String)>,
}

/// VTK's StructuredGrid: `dims[0] × dims[1] × dims[2]` points, x fastest, each with its own
/// position. A point may be blanked (hidden) by a `vtkGhostType` point array holding 2
/// (VTK's HIDDENPOINT) there.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StructuredGrid {
    pub dims: [usize; 3],
    pub points: Vec<[f32; 3]>,
    pub point_data: Vec<Attribute>,
    pub field_data: Vec<(String, String)>,
}

/// The value of a `vtkGhostType` point array marking a hidden point.
pub const HIDDEN_POINT: u8 = 2;

/// The name VTK gives a dataset's normals, which the writers mark as its active normals.
pub const NORMALS: &str = "Normals";

impl From<&PolyData> for UnstructuredGrid {
    fn from(p: &PolyData) -> Self {
        let mut cells = CellArray::new();
        let mut types = Vec::new();
        for i in 0..p.verts.len() {
            cells.push(p.verts.cell(i).iter().copied());
            types.push(cell_type::VERTEX);
        }
        for i in 0..p.lines.len() {
            let c = p.lines.cell(i);
            types.push(if c.len() == 2 {
                cell_type::LINE
            } else {
                cell_type::POLY_LINE
            });
            cells.push(c.iter().copied());
        }
        for i in 0..p.polys.len() {
            let c = p.polys.cell(i);
            types.push(if c.len() == 3 {
                cell_type::TRIANGLE
            } else {
                cell_type::POLYGON
            });
            cells.push(c.iter().copied());
        }
        UnstructuredGrid {
            points: p.points.clone(),
            cells,
            types,
            point_data: p.point_data.clone(),
            cell_data: p.cell_data.clone(),
            field_data: p.field_data.clone(),
        }
    }
}
