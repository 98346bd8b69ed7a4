//! PLY: reader (ASCII and binary, through `ply-rs-bw`) and writer (header through
//! `ply-rs-bw`, payload written in bulk).
//!
//! Vertex properties understood: `x y z` (any numeric type), `nx ny nz`, `red green blue`
//! (uchar, or float in 0..1); every other scalar vertex property is kept as a named
//! `f32` array. Faces: `vertex_indices` or `vertex_index` lists of any integer type;
//! polygons with more than three corners are kept as polygons ([`PlyData::faces`]).

use crate::{format_err, io_err, Attribute, PointCloud, Result, TriMesh, Values};
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{
    Addable, ElementDef, Encoding, Header, Property, PropertyAccess, PropertyDef, PropertyType,
    ScalarType,
};
use ply_rs_bw::writer::Writer;
use std::cell::RefCell;
use std::io::{BufReader, BufWriter, Write};
use std::path::Path;

/// What a PLY file held.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlyData {
    pub cloud: PointCloud,
    /// Faces as read (any polygon size).
    pub faces: Vec<Vec<u32>>,
    pub comments: Vec<String>,
    pub obj_info: Vec<String>,
}

impl PlyData {
    /// The faces fan-triangulated into a [`TriMesh`].
    pub fn to_trimesh(&self) -> TriMesh {
        let mut tris = Vec::with_capacity(self.faces.len());
        for f in &self.faces {
            for k in 1..f.len().saturating_sub(1) {
                tris.push([f[0], f[k], f[k + 1]]);
            }
        }
        TriMesh {
            points: self.cloud.clone(),
            triangles: tris,
            cell_data: Vec::new(),
        }
    }
}

thread_local! {
    /// Names of the extra scalar vertex properties of the file being read, in order.
    static EXTRA_KEYS: RefCell<Vec<String>> = const { RefCell::new(Vec::new()) };
}

#[derive(Debug, Clone)]
struct Vertex {
    p: [f32; 3],
    n: [f32; 3],
    c: [u8; 3],
    extra: Vec<f32>,
}

impl PropertyAccess for Vertex {
    fn new() -> Self {
        let n = EXTRA_KEYS.with(|k| k.borrow().len());
        Vertex {
            p: [0.0; 3],
            n: [0.0; 3],
            c: [0; 3],
            extra: vec![0.0; n],
        }
    }
    fn set_property(
        &mut self,
        key: &str,
        property: Property,
    ) -> ply_rs_bw::ply::PropertyAccessResult {
        let colour = |p: &Property| match p {
            Property::UChar(v) => *v,
            Property::Float(f) => (f.clamp(0.0, 1.0) * 255.0).round() as u8,
            Property::Double(f) => (f.clamp(0.0, 1.0) * 255.0).round() as u8,
            other => other.to_f32_lossy().unwrap_or(0.0).clamp(0.0, 255.0) as u8,
        };
        let f = property.to_f32_lossy();
        match key {
            "x" => self.p[0] = f.unwrap_or(f32::NAN),
            "y" => self.p[1] = f.unwrap_or(f32::NAN),
            "z" => self.p[2] = f.unwrap_or(f32::NAN),
            "nx" => self.n[0] = f.unwrap_or(f32::NAN),
            "ny" => self.n[1] = f.unwrap_or(f32::NAN),
            "nz" => self.n[2] = f.unwrap_or(f32::NAN),
            "red" => self.c[0] = colour(&property),
            "green" => self.c[1] = colour(&property),
            "blue" => self.c[2] = colour(&property),
            other => {
                let idx = EXTRA_KEYS.with(|k| k.borrow().iter().position(|s| s == other));
                if let (Some(i), Some(v)) = (idx, f) {
                    self.extra[i] = v;
                }
            }
        }
        ply_rs_bw::ply::PropertyAccessResult::Set
    }
}

#[derive(Debug, Clone, Default)]
struct Face {
    idx: Vec<u32>,
    bad: bool,
}

impl PropertyAccess for Face {
    fn new() -> Self {
        Face::default()
    }
    fn set_property(
        &mut self,
        key: &str,
        property: Property,
    ) -> ply_rs_bw::ply::PropertyAccessResult {
        if key == "vertex_indices" || key == "vertex_index" {
            let mut conv = |v: Vec<i64>| {
                self.bad |= v.iter().any(|&i| i < 0 || i > u32::MAX as i64);
                self.idx = v.into_iter().map(|i| i as u32).collect();
            };
            match property {
                Property::ListChar(v) => conv(v.into_iter().map(i64::from).collect()),
                Property::ListUChar(v) => conv(v.into_iter().map(i64::from).collect()),
                Property::ListShort(v) => conv(v.into_iter().map(i64::from).collect()),
                Property::ListUShort(v) => conv(v.into_iter().map(i64::from).collect()),
                Property::ListInt(v) => conv(v.into_iter().map(i64::from).collect()),
                Property::ListUInt(v) => conv(v.into_iter().map(i64::from).collect()),
                _ => self.bad = true,
            }
        }
        ply_rs_bw::ply::PropertyAccessResult::Set
    }
}

/// Ignores an element's content (elements other than vertex and face).
#[derive(Debug, Clone, Copy)]
struct Skip;
impl PropertyAccess for Skip {
    fn new() -> Self {
        Skip
    }
    fn set_property(&mut self, _: &str, _: Property) -> ply_rs_bw::ply::PropertyAccessResult {
        ply_rs_bw::ply::PropertyAccessResult::Set
    }
}

fn scalar_size(t: &ScalarType) -> u64 {
    match t {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

/// Reads a PLY file (ASCII or binary).
pub fn read(path: &Path) -> Result<PlyData> {
    let file = std::fs::File::open(path).map_err(io_err(path))?;
    let file_len = file.metadata().map_err(io_err(path))?.len();
    let mut reader = Reader::new(BufReader::new(file));
    let vparser = Parser::<Vertex>::new();
    let header = vparser
        .read_header(&mut reader)
        .map_err(|e| format_err(path, format!("bad PLY header: {e}")))?;
    // Refuse counts the file cannot hold before anything is allocated.
    let mut min_bytes: u64 = 0;
    for (_, el) in &header.elements {
        let per: u64 = el
            .properties
            .iter()
            .map(|(_, p)| match &p.data_type {
                PropertyType::Scalar(s) => scalar_size(s),
                PropertyType::List(c, _) => scalar_size(c),
            })
            .sum::<u64>()
            .max(1);
        let per = if header.encoding == Encoding::Ascii {
            2.min(per).max(1)
        } else {
            per
        };
        min_bytes = min_bytes.saturating_add((el.count as u64).saturating_mul(per));
    }
    if min_bytes > file_len {
        return Err(format_err(
            path,
            format!(
                "PLY header declares elements needing at least {min_bytes} bytes, the file has {file_len}"
            ),
        ));
    }
    let vertex_def = header.elements.get("vertex");
    let mut extra_names = Vec::new();
    if let Some(v) = vertex_def {
        for (name, p) in &v.properties {
            let known = matches!(
                name.as_str(),
                "x" | "y" | "z" | "nx" | "ny" | "nz" | "red" | "green" | "blue"
            );
            if !known && matches!(p.data_type, PropertyType::Scalar(_)) {
                extra_names.push(name.clone());
            }
        }
    }
    let has = |n: &str| vertex_def.is_some_and(|v| v.properties.contains_key(n));
    EXTRA_KEYS.with(|k| *k.borrow_mut() = extra_names.clone());
    let mut out = PlyData {
        comments: header.comments.clone(),
        obj_info: header.obj_infos.clone(),
        ..Default::default()
    };
    let fparser = Parser::<Face>::new();
    let sparser = Parser::<Skip>::new();
    let mut verts: Vec<Vertex> = Vec::new();
    for (name, el) in &header.elements {
        let ctx =
            |e: ply_rs_bw::parser::ParseError| format_err(path, format!("element '{name}': {e}"));
        match name.as_str() {
            "vertex" => {
                verts = vparser
                    .read_payload_for_element(&mut reader, el, &header)
                    .map_err(ctx)?
            }
            "face" => {
                let faces = fparser
                    .read_payload_for_element(&mut reader, el, &header)
                    .map_err(ctx)?;
                out.faces.reserve(faces.len());
                for (i, f) in faces.into_iter().enumerate() {
                    if f.bad {
                        return Err(format_err(path, format!("face {i}: bad vertex index list")));
                    }
                    out.faces.push(f.idx);
                }
            }
            _ => {
                sparser
                    .read_payload_for_element(&mut reader, el, &header)
                    .map_err(ctx)?;
            }
        }
    }
    let nv = verts.len();
    for (i, f) in out.faces.iter().enumerate() {
        if let Some(&bad) = f.iter().find(|&&j| j as usize >= nv) {
            return Err(format_err(
                path,
                format!("face {i} refers to vertex {bad}, there are {nv}"),
            ));
        }
    }
    out.cloud.positions = verts.iter().map(|v| v.p).collect();
    if has("nx") && has("ny") && has("nz") {
        out.cloud.normals = Some(verts.iter().map(|v| v.n).collect());
    }
    if has("red") && has("green") && has("blue") {
        out.cloud.colors = Some(verts.iter().map(|v| v.c).collect());
    }
    for (i, name) in extra_names.iter().enumerate() {
        out.cloud.scalars.push(Attribute::scalars(
            name.clone(),
            Values::F32(verts.iter().map(|v| v.extra[i]).collect()),
        ));
    }
    Ok(out)
}

/// PLY encodings we write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    Ascii,
    BinaryLittleEndian,
}

fn scalar_type(v: &Values) -> ScalarType {
    match v {
        Values::F32(_) => ScalarType::Float,
        Values::F64(_) => ScalarType::Double,
        Values::U8(_) => ScalarType::UChar,
        Values::U16(_) => ScalarType::UShort,
        Values::I32(_) => ScalarType::Int,
        Values::U32(_) => ScalarType::UInt,
    }
}

fn push_value(out: &mut Vec<u8>, v: &Values, i: usize, ascii: bool) {
    macro_rules! put {
        ($x:expr) => {
            if ascii {
                out.push(b' ');
                out.extend_from_slice($x.to_string().as_bytes());
            } else {
                out.extend_from_slice(&$x.to_le_bytes());
            }
        };
    }
    match v {
        Values::F32(a) => put!(a[i]),
        Values::F64(a) => put!(a[i]),
        Values::U8(a) => put!(a[i]),
        Values::U16(a) => put!(a[i]),
        Values::I32(a) => put!(a[i]),
        Values::U32(a) => put!(a[i]),
    }
}

/// Writes points (and optionally faces) as PLY.
pub fn write(
    path: &Path,
    cloud: &PointCloud,
    faces: &[[u32; 3]],
    encoding: PlyEncoding,
    comments: &[String],
) -> Result<()> {
    let n = cloud.positions.len();
    for a in &cloud.scalars {
        if a.tuples() != n {
            return Err(crate::Error::Invalid(format!(
                "array '{}' has {} tuples for {} points",
                a.name,
                a.tuples(),
                n
            )));
        }
    }
    // Multi-component arrays are written as NAME_0, NAME_1, ...
    let mut props: Vec<(String, &Values, usize, usize)> = Vec::new();
    for a in &cloud.scalars {
        if a.ncomp == 1 {
            props.push((a.name.clone(), &a.values, 0, 1));
        } else {
            for c in 0..a.ncomp {
                props.push((format!("{}_{c}", a.name), &a.values, c, a.ncomp));
            }
        }
    }
    let mut header = Header::new();
    header.encoding = match encoding {
        PlyEncoding::Ascii => Encoding::Ascii,
        PlyEncoding::BinaryLittleEndian => Encoding::BinaryLittleEndian,
    };
    header.comments = comments.to_vec();
    let mut vdef = ElementDef::new("vertex".to_string());
    vdef.count = n;
    let f32p =
        |name: &str| PropertyDef::new(name.to_string(), PropertyType::Scalar(ScalarType::Float));
    for k in ["x", "y", "z"] {
        vdef.properties.add(f32p(k));
    }
    if cloud.normals.is_some() {
        for k in ["nx", "ny", "nz"] {
            vdef.properties.add(f32p(k));
        }
    }
    if cloud.colors.is_some() {
        for k in ["red", "green", "blue"] {
            vdef.properties.add(PropertyDef::new(
                k.to_string(),
                PropertyType::Scalar(ScalarType::UChar),
            ));
        }
    }
    for (name, v, _, _) in &props {
        vdef.properties.add(PropertyDef::new(
            name.clone(),
            PropertyType::Scalar(scalar_type(v)),
        ));
    }
    header.elements.add(vdef);
    if !faces.is_empty() {
        let mut fdef = ElementDef::new("face".to_string());
        fdef.count = faces.len();
        fdef.properties.add(PropertyDef::new(
            "vertex_indices".to_string(),
            PropertyType::List(ScalarType::UChar, ScalarType::Int),
        ));
        header.elements.add(fdef);
    }
    let file = std::fs::File::create(path).map_err(io_err(path))?;
    let mut w = BufWriter::with_capacity(1 << 20, file);
    Writer::<ply_rs_bw::ply::DefaultElement>::new()
        .write_header(&mut w, &header)
        .map_err(io_err(path))?;
    let ascii = encoding == PlyEncoding::Ascii;
    let mut buf = Vec::with_capacity(1 << 16);
    for i in 0..n {
        let p = cloud.positions[i];
        for x in p {
            if ascii {
                buf.extend_from_slice(format!("{x} ").as_bytes());
            } else {
                buf.extend_from_slice(&x.to_le_bytes());
            }
        }
        if ascii {
            buf.pop();
        }
        if let Some(nrm) = &cloud.normals {
            for x in nrm[i] {
                push_value(&mut buf, &Values::F32(vec![x]), 0, ascii);
            }
        }
        if let Some(c) = &cloud.colors {
            for x in c[i] {
                if ascii {
                    buf.extend_from_slice(format!(" {x}").as_bytes());
                } else {
                    buf.push(x);
                }
            }
        }
        for (_, v, c, nc) in &props {
            push_value(&mut buf, v, i * nc + c, ascii);
        }
        if ascii {
            buf.push(b'\n');
        }
        if buf.len() > (1 << 16) - 256 {
            w.write_all(&buf).map_err(io_err(path))?;
            buf.clear();
        }
    }
    for f in faces {
        if ascii {
            buf.extend_from_slice(format!("3 {} {} {}\n", f[0], f[1], f[2]).as_bytes());
        } else {
            buf.push(3);
            for &j in f {
                buf.extend_from_slice(&(j as i32).to_le_bytes());
            }
        }
        if buf.len() > (1 << 16) - 256 {
            w.write_all(&buf).map_err(io_err(path))?;
            buf.clear();
        }
    }
    w.write_all(&buf).map_err(io_err(path))?;
    w.flush().map_err(io_err(path))?;
    Ok(())
}

/// Writes a triangle mesh as PLY.
pub fn write_mesh(path: &Path, mesh: &TriMesh, encoding: PlyEncoding) -> Result<()> {
    write(path, &mesh.points, &mesh.triangles, encoding, &[])
}
