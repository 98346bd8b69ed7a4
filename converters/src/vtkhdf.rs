//! VTKHDF writers: ImageData, PolyData (also as a time series) and UnstructuredGrid.
//!
//! Checked against VTK 9.x and ParaView 5.11: the root group `VTKHDF` carries `Version`
//! (two ints) and `Type` as a fixed-length ASCII string (ParaView 5.11 rejects
//! variable-length UTF-8); PolyData needs all four groups Vertices, Lines, Polygons and
//! Strips even when empty; ImageData arrays are stored (z, y, x[, components]).
//! Datasets are gzip + shuffle compressed (VTK cannot read LZF).

use crate::{
    format_err, Attribute, CellArray, ImageGrid, PolyData, Result, UnstructuredGrid, Values,
};
use hdf5::types::FixedAscii;
use hdf5_metno as hdf5;
use std::path::Path;
use std::str::FromStr;

fn h5err(path: &Path) -> impl Fn(hdf5::Error) -> crate::Error + '_ {
    move |e| crate::Error::Hdf5 {
        path: path.to_path_buf(),
        msg: e.to_string(),
    }
}

fn fixed_ascii(g: &hdf5::Group, name: &str, s: &str) -> hdf5::Result<()> {
    fn put<const N: usize>(g: &hdf5::Group, name: &str, s: &str) -> hdf5::Result<()> {
        let v = FixedAscii::<N>::from_ascii(s.as_bytes())
            .map_err(|e| hdf5::Error::from(e.to_string()))?;
        g.new_attr::<FixedAscii<N>>().create(name)?.write_scalar(&v)
    }
    match s.len() {
        8 => put::<8>(g, name, s),
        9 => put::<9>(g, name, s),
        16 => put::<16>(g, name, s),
        _ => put::<32>(g, name, s),
    }
}

/// Writes a dataset of `shape` from `values`, compressed when large enough to chunk
/// (shuffle + deflate, the chunks compressed on the pool: [`crate::h5chunks`]).
fn put_values(g: &hdf5::Group, name: &str, values: &Values, shape: &[usize]) -> hdf5::Result<()> {
    fn put<T: hdf5::H5Type + Copy>(
        g: &hdf5::Group,
        name: &str,
        v: &[T],
        shape: &[usize],
    ) -> hdf5::Result<()> {
        let arr = ndarray::ArrayView::from_shape(ndarray::IxDyn(shape), v)
            .map_err(|e| hdf5::Error::from(e.to_string()))?;
        let bytes = crate::h5chunks::number_bytes(v);
        match bytes {
            Some(bytes) if v.len() >= 1024 => {
                // about 1 Mi elements a chunk, along the first axis
                let row: usize = shape[1..].iter().product::<usize>().max(1);
                let mut chunk = shape.to_vec();
                chunk[0] = (1usize << 20).div_ceil(row).clamp(1, shape[0].max(1));
                let ds = g
                    .new_dataset::<T>()
                    .shape(shape)
                    .chunk(chunk.clone())
                    .shuffle()
                    .deflate(4)
                    .create(name)?;
                let elem = std::mem::size_of::<T>();
                crate::h5chunks::write_deflated_chunks(&ds, bytes, elem, chunk[0], row * elem, 4)
                    .map_err(|e| hdf5::Error::from(format!("{name}: {e}")))
            }
            _ => {
                g.new_dataset_builder().with_data(&arr).create(name)?;
                Ok(())
            }
        }
    }
    match values {
        Values::F32(v) => put(g, name, v, shape),
        Values::F64(v) => put(g, name, v, shape),
        Values::U8(v) => put(g, name, v, shape),
        Values::U16(v) => put(g, name, v, shape),
        Values::I32(v) => put(g, name, v, shape),
        Values::U32(v) => put(g, name, v, shape),
    }
}

fn put_i64(g: &hdf5::Group, name: &str, v: &[i64]) -> hdf5::Result<()> {
    let arr = ndarray::ArrayView1::from(v);
    if v.len() >= 1024 {
        g.new_dataset_builder()
            .with_data(&arr)
            .chunk(v.len().min(1 << 20))
            .shuffle()
            .deflate(4)
            .create(name)?;
    } else {
        g.new_dataset_builder().with_data(&arr).create(name)?;
    }
    Ok(())
}

fn put_points(g: &hdf5::Group, pts: &[[f32; 3]]) -> hdf5::Result<()> {
    let flat: Vec<f32> = pts.iter().flatten().copied().collect();
    put_values(g, "Points", &Values::F32(flat), &[pts.len(), 3])
}

fn put_arrays(
    g: &hdf5::Group,
    name: &str,
    arrays: &[Attribute],
    lead: &[usize],
) -> hdf5::Result<()> {
    let grp = g.create_group(name)?;
    for a in arrays {
        let mut shape = lead.to_vec();
        if a.ncomp > 1 {
            shape.push(a.ncomp);
        }
        put_values(&grp, &a.name, &a.values, &shape)?;
        if name == "PointData" && a.name == crate::NORMALS && a.ncomp == 3 {
            // VTK's writer names an array's attribute type so; its reader sets it active
            let d = grp.dataset(&a.name)?;
            let v = hdf5::types::VarLenAscii::from_ascii("Normals")
                .map_err(|e| hdf5::Error::from(e.to_string()))?;
            d.new_attr::<hdf5::types::VarLenAscii>()
                .create("Attribute")?
                .write_scalar(&v)?;
        }
    }
    Ok(())
}

/// The dataset's field data: each string a one-element variable-length ASCII string
/// dataset under `FieldData`, as VTK's writer stores string arrays.
fn put_field(g: &hdf5::Group, field: &[(String, String)]) -> hdf5::Result<()> {
    if field.is_empty() {
        return Ok(());
    }
    let grp = g.create_group("FieldData")?;
    for (name, value) in field {
        // VTK's reader converts ASCII strings only (its writer's charset); a non-ASCII one
        // goes as UTF-8
        match hdf5::types::VarLenAscii::from_ascii(value) {
            Ok(v) => grp
                .new_dataset_builder()
                .with_data(&ndarray::arr1(&[v]))
                .create(name.as_str())?,
            Err(_) => {
                let v = hdf5::types::VarLenUnicode::from_str(value)
                    .map_err(|e| hdf5::Error::from(e.to_string()))?;
                grp.new_dataset_builder()
                    .with_data(&ndarray::arr1(&[v]))
                    .create(name.as_str())?
            }
        };
    }
    Ok(())
}

fn root(path: &Path, kind: &str, version: [i64; 2]) -> Result<(hdf5::File, hdf5::Group)> {
    use hdf5::plist::group_create::LinkCreationOrder;
    let f = hdf5::File::create(path).map_err(h5err(path))?;
    // VTK's reader lists a composite's blocks in creation order
    let g = f
        .create_group_builder()
        .with_gcpl(|p| p.link_creation_order(LinkCreationOrder::Indexed))
        .create("VTKHDF")
        .map_err(h5err(path))?;
    (|| -> hdf5::Result<()> {
        g.new_attr_builder()
            .with_data(&ndarray::arr1(&version))
            .create("Version")?;
        fixed_ascii(&g, "Type", kind)
    })()
    .map_err(h5err(path))?;
    Ok((f, g))
}

/// Writes ImageData (`Type` = "ImageData", `Version` 1.0).
pub fn write_image(path: &Path, img: &ImageGrid) -> Result<()> {
    img.check()?;
    let (f, g) = root(path, "ImageData", [1, 0])?;
    fill_image(&g, img).map_err(h5err(path))?;
    f.close().map_err(h5err(path))
}

/// ImageData's attributes and arrays, into `g`.
fn fill_image(g: &hdf5::Group, img: &ImageGrid) -> hdf5::Result<()> {
    let [nx, ny, nz] = img.dims;
    let cells = [
        nz.saturating_sub(1).max(1),
        ny.saturating_sub(1).max(1),
        nx.saturating_sub(1).max(1),
    ];
    {
        let ext = [0, nx as i64 - 1, 0, ny as i64 - 1, 0, nz as i64 - 1];
        g.new_attr_builder()
            .with_data(&ndarray::arr1(&ext))
            .create("WholeExtent")?;
        g.new_attr_builder()
            .with_data(&ndarray::arr1(&img.origin))
            .create("Origin")?;
        g.new_attr_builder()
            .with_data(&ndarray::arr1(&img.spacing))
            .create("Spacing")?;
        let dir = [1.0f64, 0., 0., 0., 1., 0., 0., 0., 1.];
        g.new_attr_builder()
            .with_data(&ndarray::arr1(&dir))
            .create("Direction")?;
        // VTK's reader wants as many array dimensions as the image has (z, y, x with
        // size-1 axes left out), plus one for components
        let squeeze = |d: &[usize]| -> Vec<usize> {
            let v: Vec<usize> = d.iter().copied().filter(|&n| n > 1).collect();
            if v.is_empty() {
                vec![1]
            } else {
                v
            }
        };
        let pshape = if nz == 1 {
            squeeze(&[nz, ny, nx])
        } else {
            vec![nz, ny, nx]
        };
        let cshape = if nz == 1 {
            squeeze(&cells)
        } else {
            cells.to_vec()
        };
        put_arrays(g, "PointData", &img.point_data, &pshape)?;
        put_arrays(g, "CellData", &img.cell_data, &cshape)?;
        // ParaView 5.11's reader takes an ImageData's FieldData arrays for image arrays and
        // fails on them (it reads 3-D ImageData otherwise): the strings go as attributes
        for (name, value) in &img.field_data {
            let v = hdf5::types::VarLenUnicode::from_str(value)
                .map_err(|e| hdf5::Error::from(e.to_string()))?;
            g.new_attr::<hdf5::types::VarLenUnicode>()
                .create(name.as_str())?
                .write_scalar(&v)?;
        }
        Ok(())
    }
}

fn put_topology(g: &hdf5::Group, name: &str, c: &CellArray) -> hdf5::Result<()> {
    let t = g.create_group(name)?;
    let offsets = if c.offsets.is_empty() {
        vec![0]
    } else {
        c.offsets.clone()
    };
    put_i64(&t, "NumberOfCells", &[c.len() as i64])?;
    put_i64(
        &t,
        "NumberOfConnectivityIds",
        &[c.connectivity.len() as i64],
    )?;
    put_i64(&t, "Offsets", &offsets)?;
    put_i64(&t, "Connectivity", &c.connectivity)
}

/// Writes PolyData (`Type` = "PolyData", `Version` 2.0).
pub fn write_polydata(path: &Path, p: &PolyData) -> Result<()> {
    let (f, g) = root(path, "PolyData", [2, 0])?;
    fill_polydata(&g, p).map_err(h5err(path))?;
    f.close().map_err(h5err(path))
}

/// PolyData's points, cells and arrays, into `g`.
fn fill_polydata(g: &hdf5::Group, p: &PolyData) -> hdf5::Result<()> {
    put_i64(g, "NumberOfPoints", &[p.points.len() as i64])?;
    put_points(g, &p.points)?;
    put_topology(g, "Vertices", &p.verts)?;
    put_topology(g, "Lines", &p.lines)?;
    put_topology(g, "Polygons", &p.polys)?;
    put_topology(g, "Strips", &CellArray::new())?;
    put_arrays(g, "PointData", &p.point_data, &[p.points.len()])?;
    put_arrays(g, "CellData", &p.cell_data, &[p.n_cells()])?;
    put_field(g, &p.field_data)
}

/// One block of a [`write_multiblock`] file.
#[derive(Debug, Clone, PartialEq)]
pub enum Block {
    Poly(PolyData),
    Image(ImageGrid),
}

/// Writes a MultiBlockDataSet (`Type` = "MultiBlockDataSet", `Version` 2.2): each block a
/// PolyData or ImageData group directly under `/VTKHDF`, and `/VTKHDF/Assembly` holding
/// the tree: a path `a/b/name` puts the block `name` in the nested multiblock `a/b`
/// (groups created in order, their order tracked as the format asks, and a soft link
/// per block). Block names must be unique, without `.`, and not `Assembly`.
pub fn write_multiblock(path: &Path, blocks: &[(String, Block)]) -> Result<()> {
    use hdf5::plist::group_create::LinkCreationOrder;
    let mut names = std::collections::HashSet::new();
    for (tree, b) in blocks {
        let name = tree.rsplit('/').next().unwrap_or(tree);
        if name.is_empty() || name.contains('.') || name == "Assembly" || !names.insert(name) {
            return Err(format_err(
                path,
                format!(
                    "block '{tree}': names must be unique, non-empty, without '.', not Assembly"
                ),
            ));
        }
        if let Block::Image(img) = b {
            img.check()?;
        }
    }
    let (f, g) = root(path, "MultiBlockDataSet", [2, 2])?;
    (|| -> hdf5::Result<()> {
        let ordered = |parent: &hdf5::Group, name: &str| {
            parent
                .create_group_builder()
                .with_gcpl(|p| p.link_creation_order(LinkCreationOrder::Indexed))
                .create(name)
        };
        let assembly = ordered(&g, "Assembly")?;
        for (tree, b) in blocks {
            let mut parts: Vec<&str> = tree.split('/').collect();
            let name = parts.pop().expect("split gives one part");
            let bg = g.create_group(name)?;
            match b {
                Block::Poly(p) => {
                    bg.new_attr_builder()
                        .with_data(&ndarray::arr1(&[2i64, 0]))
                        .create("Version")?;
                    fixed_ascii(&bg, "Type", "PolyData")?;
                    fill_polydata(&bg, p)?;
                }
                Block::Image(img) => {
                    bg.new_attr_builder()
                        .with_data(&ndarray::arr1(&[1i64, 0]))
                        .create("Version")?;
                    fixed_ascii(&bg, "Type", "ImageData")?;
                    fill_image(&bg, img)?;
                }
            }
            let mut node = assembly.clone();
            for part in parts {
                node = match node.group(part) {
                    Ok(n) => n,
                    Err(_) => ordered(&node, part)?,
                };
            }
            node.link_soft(&format!("/VTKHDF/{name}"), name)?;
        }
        Ok(())
    })()
    .map_err(h5err(path))?;
    f.close().map_err(h5err(path))
}

/// Writes a time series of PolyData (`Version` 2.0 with a `Steps` group): frame `i` at
/// time `times[i]`, for a mesh whose points move. Every frame must have the first one's
/// cells (stored once; every step's offsets point at them) and the same arrays (names,
/// types, components); each step's points and arrays are stored one after another.
pub fn write_polydata_steps(path: &Path, frames: &[PolyData], times: &[f64]) -> Result<()> {
    let bad = |msg: &str| crate::Error::Invalid(format!("{}: {msg}", path.display()));
    if frames.is_empty() || frames.len() != times.len() {
        return Err(bad("one time per frame, at least one frame"));
    }
    let same_arrays = |a: &[Attribute], b: &[Attribute]| {
        a.len() == b.len()
            && a.iter().zip(b).all(|(x, y)| {
                x.name == y.name
                    && x.ncomp == y.ncomp
                    && std::mem::discriminant(&x.values) == std::mem::discriminant(&y.values)
            })
    };
    let f0 = &frames[0];
    if frames.iter().any(|f| {
        !same_arrays(&f.point_data, &f0.point_data)
            || !same_arrays(&f.cell_data, &f0.cell_data)
            || f.points.len() != f0.points.len()
            || f.verts != f0.verts
            || f.lines != f0.lines
            || f.polys != f0.polys
    }) {
        return Err(bad(
            "every frame needs the first one's cells, point count and arrays",
        ));
    }
    let ns = frames.len();
    let (f, g) = root(path, "PolyData", [2, 0])?;
    (|| -> hdf5::Result<()> {
        let pts: Vec<[f32; 3]> = frames
            .iter()
            .flat_map(|f| f.points.iter().copied())
            .collect();
        put_points(&g, &pts)?;
        put_i64(&g, "NumberOfPoints", &vec![f0.points.len() as i64; ns])?;
        let strips = CellArray::new();
        for (name, c) in [
            ("Vertices", &f0.verts),
            ("Lines", &f0.lines),
            ("Polygons", &f0.polys),
            ("Strips", &strips),
        ] {
            let t = g.create_group(name)?;
            put_i64(&t, "NumberOfCells", &vec![c.len() as i64; ns])?;
            put_i64(
                &t,
                "NumberOfConnectivityIds",
                &vec![c.connectivity.len() as i64; ns],
            )?;
            let offsets = if c.offsets.is_empty() {
                vec![0]
            } else {
                c.offsets.clone()
            };
            put_i64(&t, "Offsets", &offsets)?;
            put_i64(&t, "Connectivity", &c.connectivity)?;
        }
        // point and cell data: every step's, one after another
        for (grp, rows, pick) in [
            ("PointData", f0.points.len(), 0usize),
            ("CellData", f0.n_cells(), 1usize),
        ] {
            let gg = g.create_group(grp)?;
            let arrays = |fr: &PolyData| -> Vec<Attribute> {
                if pick == 0 {
                    fr.point_data.clone()
                } else {
                    fr.cell_data.clone()
                }
            };
            for (ai, a) in arrays(f0).iter().enumerate() {
                let mut v = a.values.clone();
                for fr in &frames[1..] {
                    v.extend(&arrays(fr)[ai].values)
                        .map_err(hdf5::Error::from)?;
                }
                let mut shape = vec![rows * ns];
                if a.ncomp > 1 {
                    shape.push(a.ncomp);
                }
                put_values(&gg, &a.name, &v, &shape)?;
            }
        }
        let st = g.create_group("Steps")?;
        st.new_attr_builder()
            .with_data(&ndarray::arr0(ns as i64))
            .create("NSteps")?;
        st.new_dataset_builder()
            .with_data(&ndarray::arr1(times))
            .create("Values")?;
        let every = |n: usize| -> Vec<i64> { (0..ns as i64).map(|i| i * n as i64).collect() };
        put_i64(&st, "PartOffsets", &vec![0i64; ns])?;
        put_i64(&st, "NumberOfParts", &vec![1i64; ns])?;
        put_i64(&st, "PointOffsets", &every(f0.points.len()))?;
        let zeros = ndarray::Array2::<i64>::zeros((ns, 4));
        st.new_dataset_builder()
            .with_data(&zeros)
            .create("CellOffsets")?;
        st.new_dataset_builder()
            .with_data(&zeros)
            .create("ConnectivityIdOffsets")?;
        let pdo = st.create_group("PointDataOffsets")?;
        for a in &f0.point_data {
            put_i64(&pdo, &a.name, &every(f0.points.len()))?;
        }
        let cdo = st.create_group("CellDataOffsets")?;
        for a in &f0.cell_data {
            put_i64(&cdo, &a.name, &every(f0.n_cells()))?;
        }
        Ok(())
    })()
    .map_err(h5err(path))?;
    f.close().map_err(h5err(path))
}

/// Writes an UnstructuredGrid (`Type` = "UnstructuredGrid", `Version` 1.0).
pub fn write_unstructured(path: &Path, u: &UnstructuredGrid) -> Result<()> {
    let (f, g) = root(path, "UnstructuredGrid", [1, 0])?;
    (|| -> hdf5::Result<()> {
        put_i64(&g, "NumberOfPoints", &[u.points.len() as i64])?;
        put_i64(&g, "NumberOfCells", &[u.types.len() as i64])?;
        put_i64(
            &g,
            "NumberOfConnectivityIds",
            &[u.cells.connectivity.len() as i64],
        )?;
        put_points(&g, &u.points)?;
        let offsets = if u.cells.offsets.is_empty() {
            vec![0]
        } else {
            u.cells.offsets.clone()
        };
        put_i64(&g, "Offsets", &offsets)?;
        put_i64(&g, "Connectivity", &u.cells.connectivity)?;
        put_values(&g, "Types", &Values::U8(u.types.clone()), &[u.types.len()])?;
        put_arrays(&g, "PointData", &u.point_data, &[u.points.len()])?;
        put_arrays(&g, "CellData", &u.cell_data, &[u.types.len()])?;
        Ok(())
    })()
    .map_err(h5err(path))?;
    f.close().map_err(h5err(path))
}
