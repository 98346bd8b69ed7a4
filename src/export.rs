//! Export: archive artifacts → interchange files, format from the output's extension.
//!
//! | artifact kind | formats |
//! |---|---|
//! | `range_image` | `.ply` (binary, or ASCII), `.vtp`, `.vtk`, `.vtu` (valid points as a point cloud); `.vti`, `.vtkhdf` (the full image grid) |
//! | `decode` | `.png` previews of the code maps and masks |

use crate::archive::Archive;
use crate::capture::{Capture, Frames};
use crate::decode::Decoded;
use crate::error::{Error, Result};
use crate::range::RangeImage;
use converters::{Attribute, ImageGrid, PointCloud, PolyData, UnstructuredGrid, Values};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Default)]
pub struct ExportOptions {
    /// ASCII instead of binary where the format has both (PLY).
    pub ascii: bool,
    /// The field data of every VTK file written ([`field_data`]; `export` sets it from the
    /// archive when empty).
    pub field: Vec<(String, String)>,
}

impl ExportOptions {
    fn poly(&self, mut p: PolyData) -> PolyData {
        p.field_data = self.field.clone();
        p
    }
    fn grid(&self, mut g: UnstructuredGrid) -> UnstructuredGrid {
        g.field_data = self.field.clone();
        g
    }
    fn image(&self, mut g: ImageGrid) -> ImageGrid {
        g.field_data = self.field.clone();
        g
    }
}

/// What every VTK file an archive exports to carries as field data: `units` (mm: world
/// millimetres, z up), `subject` (the archive's) and `source` (the archive's full path).
pub fn field_data(a: &Archive) -> Vec<(String, String)> {
    let source = std::fs::canonicalize(a.path()).unwrap_or_else(|_| a.path().to_path_buf());
    vec![
        ("units".into(), "mm".into()),
        (
            "subject".into(),
            a.get_str("/", "subject").unwrap_or_default(),
        ),
        ("source".into(), source.display().to_string()),
    ]
}

/// Lines or vertices (the rig, springs, joints, fat) in the format of `ext`: `.vtp`,
/// `.vtu` (which meshio reads), `.vtk` (legacy POLYDATA) or `.vtkhdf`.
fn export_lines(
    pd: PolyData,
    out: &Path,
    ext: &str,
    what: &str,
    opt: &ExportOptions,
) -> Result<()> {
    let pd = opt.poly(pd);
    match ext {
        "vtp" => converters::vtk_xml::write_vtp(out, &pd)?,
        "vtu" => converters::vtk_xml::write_vtu(out, &UnstructuredGrid::from(&pd))?,
        "vtk" => converters::vtk_legacy::write_polydata(out, &pd)?,
        "vtkhdf" | "hdf" => converters::vtkhdf::write_polydata(out, &pd)?,
        _ => {
            return Err(Error::Param(format!(
                "{}: {what} exports to .vtp, .vtu, .vtk or .vtkhdf, not '.{ext}'",
                out.display()
            )))
        }
    }
    Ok(())
}

fn ext_of(out: &Path) -> String {
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    name.rsplit_once('.')
        .map(|(_, e)| e.to_string())
        .unwrap_or_default()
}

/// Splits `range/station0/pos0` into (top, station, position).
fn split3(artifact: &str) -> Option<(&str, &str, &str)> {
    let mut it = artifact.trim_matches('/').split('/');
    let (a, b, c) = (it.next()?, it.next()?, it.next()?);
    Some((a, b, c))
}

/// Exports one artifact; returns the files written.
pub fn export(
    a: &Archive,
    artifact: &str,
    out: &Path,
    opt: &ExportOptions,
) -> Result<Vec<PathBuf>> {
    let art = artifact.trim_matches('/');
    let ext = ext_of(out);
    let with_field;
    let opt = if opt.field.is_empty() {
        with_field = ExportOptions {
            field: field_data(a),
            ..opt.clone()
        };
        &with_field
    } else {
        opt
    };
    if art == "subject" {
        if !matches!(ext.as_str(), "vtkhdf" | "hdf") {
            return Err(Error::Param(format!(
                "{}: the whole subject exports to one .vtkhdf MultiBlockDataSet, not '.{ext}'",
                out.display()
            )));
        }
        converters::vtkhdf::write_multiblock(out, &subject_blocks(a)?)?;
        return Ok(vec![out.to_path_buf()]);
    }
    if art == "measurements" {
        return export_measurements(a, out, &ext);
    }
    if art == "rig" || art == "rig/stations" {
        export_lines(PolyData::from(&rig_lines(a)?), out, &ext, "the rig", opt)?;
        return Ok(vec![out.to_path_buf()]);
    }
    if art == "fusion" || art == "fusion/points" {
        let f = a.read_fusion()?;
        let cloud = fusion_cloud(&f);
        match ext.as_str() {
            "ply" => converters::ply::write(
                out,
                &cloud,
                &[],
                if opt.ascii {
                    converters::ply::PlyEncoding::Ascii
                } else {
                    converters::ply::PlyEncoding::BinaryLittleEndian
                },
                &["rangebody fused surface points, world mm".into()],
            )?,
            "vtp" => converters::vtk_xml::write_vtp(out, &opt.poly(PolyData::from(&cloud)))?,
            "vtu" => converters::vtk_xml::write_vtu(out, &opt.grid(UnstructuredGrid::from(&PolyData::from(&cloud))))?,
            "vtk" => converters::vtk_legacy::write_unstructured(out, &opt.grid(UnstructuredGrid::from(&PolyData::from(&cloud))))?,
            _ => {
                return Err(Error::Param(format!(
                    "{}: fused surface points export to .ply, .vtp, .vtu or .vtk, not '.{ext}' (labels: fusion/labels or fusion/blocks to .vti or .vtkhdf)",
                    out.display()
                )))
            }
        }
        return Ok(vec![out.to_path_buf()]);
    }
    if art == "fusion/mesh" {
        let m = fusion_mesh(&a.read_fusion_mesh(None)?);
        export_mesh(&m, out, &ext, opt)?;
        return Ok(vec![out.to_path_buf()]);
    }
    if art == "fusion/labels" || art == "fusion/blocks" {
        let f = a.read_fusion()?;
        let blocks = art == "fusion/blocks";
        match ext.as_str() {
            "vti" => converters::vtk_xml::write_vti(out, &opt.image(fusion_labels(&f, blocks)))?,
            "vtkhdf" | "hdf" => converters::vtkhdf::write_image(out, &opt.image(fusion_labels(&f, blocks)))?,
            "vtu" => converters::vtk_xml::write_vtu(out, &opt.grid(fusion_hexahedra(&f, blocks)))?,
            "vtk" => converters::vtk_legacy::write_unstructured(out, &opt.grid(fusion_hexahedra(&f, blocks)))?,
            _ => {
                return Err(Error::Param(format!(
                    "{}: fusion labels export to .vti or .vtkhdf ImageData, or to .vtu or .vtk hexahedra, not '.{ext}'",
                    out.display()
                )))
            }
        }
        return Ok(vec![out.to_path_buf()]);
    }
    if art == "skin" || art == "skin/net" || art == "skin/springs" {
        let (net, _) = a.read_skin()?;
        if art == "skin/springs" {
            export_lines(skin_springs(&net), out, &ext, "skin/springs", opt)?;
        } else {
            export_mesh(&skin_mesh(&net), out, &ext, opt)?;
        }
        return Ok(vec![out.to_path_buf()]);
    }
    if art == "anatomy"
        || art == "anatomy/bones"
        || art == "anatomy/muscles"
        || art == "anatomy/joints"
        || art == "anatomy/fat"
    {
        let an = a.read_anatomy()?;
        match art {
            "anatomy/joints" | "anatomy/fat" => {
                let pd = if art == "anatomy/joints" {
                    anatomy_joints(&an)
                } else {
                    anatomy_fat(&an, &a.read_skin()?.0)
                };
                export_lines(pd, out, &ext, art, opt)?;
            }
            _ => {
                let which = match art {
                    "anatomy/bones" => AnatomyParts::Bones,
                    "anatomy/muscles" => AnatomyParts::Muscles,
                    _ => AnatomyParts::All,
                };
                export_mesh(&anatomy_mesh(&an, which), out, &ext, opt)?;
            }
        }
        return Ok(vec![out.to_path_buf()]);
    }
    if let Some(rest) = art.strip_prefix("poses/") {
        return export_pose(a, rest, out, &ext, opt);
    }
    if let Some(name) = art.strip_prefix("truth/") {
        let m = a.read_truth_mesh(name)?;
        export_mesh(&m, out, &ext, opt)?;
        return Ok(vec![out.to_path_buf()]);
    }
    let (top, station, position) = split3(art)
        .filter(|(t, _, _)| matches!(*t, "range" | "decode" | "captures"))
        .ok_or_else(|| {
            Error::Param(format!(
                "cannot export '{artifact}': expected range/STATION/POSITION, decode/STATION/POSITION[/DATASET] or captures/STATION/POSITION"
            ))
        })?;
    if top == "captures" {
        let cap = a.read_capture(station, position)?;
        return export_capture(&cap, out, &ext, &opt.field);
    }
    match top {
        "range" => {
            let r = a.read_range(station, position)?;
            export_range(&r, out, &ext, opt)?;
            Ok(vec![out.to_path_buf()])
        }
        _ => {
            if ext != "png" {
                return Err(Error::Param(format!(
                    "decode artifacts export to .png previews, not '.{ext}'"
                )));
            }
            let d = a.read_decoded(station, position)?;
            let only = art.split('/').nth(3);
            export_decode_png(&d, out, only)
        }
    }
}

/// Formats of a triangle mesh.
const MESH: &[&str] = &["ply", "obj", "stl", "vtk", "vtp", "vtu", "vtkhdf"];
/// Formats of lines (springs) and vertices (joints).
const LINES: &[&str] = &["vtk", "vtp", "vtu", "vtkhdf"];
/// Formats of a voxel grid (ImageData) or its hexahedra.
const VOXELS: &[&str] = &["vtk", "vtu", "vti", "vtkhdf"];

/// The interchange table (docs/cli.md): every artifact, as a pattern over the archive's
/// groups (`S`, `P`: each station and position; `NAME`: each truth mesh or pose), and the
/// formats it exports to; `png` for a capture is a folder of frames, `pvd` a collection of
/// one `.vtp` per step. `export ARCHIVE all DIR` writes every cell of it.
pub const TABLE: &[(&str, &[&str])] = &[
    ("captures/S/P", &["vtk", "vti", "vtkhdf", "png"]),
    (
        "range/S/P",
        &["ply", "vtk", "vtp", "vtu", "vti", "vts", "vtkhdf"],
    ),
    ("decode/S/P", &["png"]),
    ("truth/NAME", MESH),
    ("rig", LINES),
    ("fusion/points", &["ply", "vtk", "vtp", "vtu"]),
    ("fusion/mesh", MESH),
    ("fusion/labels", VOXELS),
    ("fusion/blocks", VOXELS),
    ("skin", MESH),
    ("skin/springs", LINES),
    ("anatomy", MESH),
    ("anatomy/joints", LINES),
    ("anatomy/fat", LINES),
    ("poses/NAME", MESH),
    ("poses/NAME/steps", &["pvd", "vtkhdf"]),
    ("poses/NAME/anatomy", MESH),
    ("poses/NAME/fat", LINES),
    ("subject", &["vtkhdf"]),
];

/// One file (or set of files) `export_all` wrote: a cell of the table for one artifact.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Exported {
    /// The artifact as `export` names it, e.g. `range/station0/pos0`.
    pub artifact: String,
    /// The table's row, e.g. `range/S/P`.
    pub row: String,
    /// The format (the extension asked for).
    pub format: String,
    /// The files written, relative to the output folder (a PNG folder's frames, a `.pvd`'s
    /// steps, a decode's previews).
    pub files: Vec<String>,
}

/// The archive's artifacts, row by row of [`TABLE`]: those the archive holds (a pose made
/// from another skin than the one stored is left out, as `export` refuses it).
pub fn artifacts(a: &Archive) -> Vec<(&'static str, &'static [&'static str], String)> {
    let mut out = Vec::new();
    let skin = a.exists("skin/net").then(|| a.read_skin().ok()).flatten();
    let poses: Vec<String> = match &skin {
        Some((net, _)) if a.exists("anatomy") => a
            .poses()
            .into_iter()
            .filter(|n| {
                a.read_pose(n)
                    .map(|p| p.last().nodes.len() == net.nodes.len())
                    .unwrap_or(false)
            })
            .collect(),
        _ => Vec::new(),
    };
    for &(row, formats) in TABLE {
        let mut push = |name: String| out.push((row, formats, name));
        match row {
            "captures/S/P" | "range/S/P" | "decode/S/P" => {
                let top = row.split('/').next().unwrap_or_default();
                for (st, pos) in a.pairs(top) {
                    push(format!("{top}/{st}/{pos}"));
                }
            }
            "truth/NAME" => {
                for name in a.children("truth") {
                    if a.read_truth_mesh(&name).is_ok() {
                        push(format!("truth/{name}"));
                    }
                }
            }
            "rig" if a.exists("rig/stations") => push(row.into()),
            "fusion/points" | "fusion/mesh" | "fusion/labels" | "fusion/blocks"
                if a.exists("fusion") =>
            {
                push(row.into())
            }
            "skin" | "skin/springs" if skin.is_some() => push(row.into()),
            "anatomy" | "anatomy/joints" | "anatomy/fat"
                if skin.is_some() && a.exists("anatomy") =>
            {
                push(row.into())
            }
            _ if row.starts_with("poses/NAME") => {
                for p in &poses {
                    push(row.replace("NAME", p));
                }
            }
            "subject" => push(row.into()),
            _ => {}
        }
    }
    out
}

/// `export ARCHIVE all DIR`: every artifact the archive holds in every format of the
/// table, into `dir` (created), each file named after its artifact (`range/station0/pos0`
/// → `range_station0_pos0.vtp`), leaving out artifacts under any of `skip` (groups such
/// as `captures` or `range/station1`, or name prefixes ending in `*`: `truth/bone_*`). Writes `dir/manifest.json`
/// (`archive`, `files`: each [`Exported`]) and returns the cells; `tick` is called before
/// each cell with its name.
pub fn export_all(
    a: &Archive,
    dir: &Path,
    skip: &[String],
    opt: &ExportOptions,
    tick: &dyn Fn(usize, usize, &str),
) -> Result<Vec<Exported>> {
    std::fs::create_dir_all(dir).map_err(Error::io(dir))?;
    let skipped = |name: &str| {
        skip.iter().any(|s| {
            let s = s.trim_matches('/');
            match s.strip_suffix('*') {
                Some(prefix) => name.starts_with(prefix),
                None => name == s || name.starts_with(&format!("{s}/")),
            }
        })
    };
    let cells: Vec<(&str, &str, String)> = artifacts(a)
        .into_iter()
        .filter(|(_, _, name)| !skipped(name))
        .flat_map(|(row, formats, name)| formats.iter().map(move |f| (row, *f, name.clone())))
        .collect();
    let mut done = Vec::with_capacity(cells.len());
    for (i, (row, format, name)) in cells.iter().enumerate() {
        tick(i, cells.len(), &format!("{name} .{format}"));
        let stem = name.replace(['/', '.'], "_");
        let out = match (row.split('/').next(), *format) {
            (Some("captures"), "png") => dir.join(format!("{stem}_png")),
            _ => dir.join(format!("{stem}.{format}")),
        };
        let written = export(a, name, &out, opt)?;
        let files = written
            .iter()
            .map(|f| {
                f.strip_prefix(dir)
                    .unwrap_or(f)
                    .to_string_lossy()
                    .into_owned()
            })
            .collect();
        done.push(Exported {
            artifact: name.clone(),
            row: row.to_string(),
            format: format.to_string(),
            files,
        });
    }
    let manifest = serde_json::json!({"archive": a.path(), "table": TABLE, "files": done});
    let path = dir.join("manifest.json");
    std::fs::write(
        &path,
        serde_json::to_string_pretty(&manifest).expect("json"),
    )
    .map_err(Error::io(&path))?;
    Ok(done)
}

/// Every stage the archive holds as the blocks of one MultiBlockDataSet, grouped by stage:
/// `rig/rig` (lines), `truth/truth_NAME` (meshes), `range/range_S_P` (each range image's
/// valid points, world mm), `fusion/fusion_points`, `fusion/fusion_mesh`,
/// `fusion/fusion_labels` (ImageData), `skin/skin` (mesh + `degree`), `skin/skin_springs`,
/// `anatomy/anatomy` (mesh + `part`), `anatomy/joints`, `anatomy/fat`, and
/// `poses/pose_NAME` (each pose's last step + `displacement`). A stage not run yet has no
/// blocks; names have `.` replaced by `_` (VTKHDF names cannot hold it).
pub fn subject_blocks(a: &Archive) -> Result<Vec<(String, converters::vtkhdf::Block)>> {
    use converters::vtkhdf::Block;
    let clean = |s: &str| s.replace(['.', '/'], "_");
    let mut blocks = Vec::new();
    if a.exists("rig") {
        blocks.push((
            "rig/rig".into(),
            Block::Poly(PolyData::from(&rig_lines(a)?)),
        ));
    }
    if a.exists("truth") {
        for name in a.children("truth") {
            if ["rig", "joints", "landmarks", "stations"].contains(&name.as_str()) {
                continue;
            }
            if let Ok(m) = a.read_truth_mesh(&name) {
                blocks.push((
                    format!("truth/truth_{}", clean(&name)),
                    Block::Poly(PolyData::from(&m)),
                ));
            }
        }
    }
    for (st, pos) in a.pairs("range") {
        let r = a.read_range(&st, &pos)?;
        blocks.push((
            format!("range/range_{}_{}", clean(&st), clean(&pos)),
            Block::Poly(PolyData::from(&range_cloud(&r))),
        ));
    }
    if a.exists("fusion") {
        let f = a.read_fusion()?;
        blocks.push((
            "fusion/fusion_points".into(),
            Block::Poly(PolyData::from(&fusion_cloud(&f))),
        ));
        let m = fusion_mesh(&a.read_fusion_mesh(Some(&f))?);
        blocks.push(("fusion/fusion_mesh".into(), Block::Poly(PolyData::from(&m))));
        blocks.push((
            "fusion/fusion_labels".into(),
            Block::Image(fusion_labels(&f, false)),
        ));
    }
    let skin = if a.exists("skin/net") {
        let (net, _) = a.read_skin()?;
        blocks.push((
            "skin/skin".into(),
            Block::Poly(PolyData::from(&skin_mesh(&net))),
        ));
        blocks.push(("skin/skin_springs".into(), Block::Poly(skin_springs(&net))));
        Some(net)
    } else {
        None
    };
    if let (true, Some(net)) = (a.exists("anatomy"), &skin) {
        let an = a.read_anatomy()?;
        blocks.push((
            "anatomy/anatomy".into(),
            Block::Poly(PolyData::from(&anatomy_mesh(&an, AnatomyParts::All))),
        ));
        blocks.push(("anatomy/joints".into(), Block::Poly(anatomy_joints(&an))));
        blocks.push(("anatomy/fat".into(), Block::Poly(anatomy_fat(&an, net))));
    }
    if let Some(net) = &skin {
        for name in a.poses() {
            let pose = a.read_pose(&name)?;
            if pose.last().nodes.len() != net.nodes.len() {
                continue; // made from another skin (export poses/NAME says so)
            }
            blocks.push((
                format!("poses/pose_{}", clean(&name)),
                Block::Poly(PolyData::from(&pose_mesh(net, pose.last(), None))),
            ));
        }
    }
    if blocks.is_empty() {
        return Err(Error::MissingInput {
            file: a.path().to_path_buf(),
            msg: "nothing to export yet: no rig, truth, range, fusion, skin, anatomy or pose"
                .into(),
        });
    }
    Ok(blocks)
}

/// A capture's frames as an image stack: `.vti`, `.vtkhdf` or legacy `.vtk` ImageData of
/// width × height × frames points (x = column, y = up the image, so frames show upright,
/// z = frame index; one `intensity` array, uint8 or uint16 as captured); or, when `out` has
/// no extension, a folder of PNG frames (`frame_000.png`, …, 8 or 16 bit as captured) with
/// the layout as `layout.json`: what `import captures DIR --layout DIR/layout.json` reads
/// back into the same frames.
pub fn export_capture(
    cap: &Capture,
    out: &Path,
    ext: &str,
    field: &[(String, String)],
) -> Result<Vec<PathBuf>> {
    let [n, h, w] = cap.frames.shape();
    match ext {
        "vti" | "vtkhdf" | "hdf" | "vtk" => {
            // rows reversed: VTK's y points up, an image's rows go down
            fn upright<T: Copy>(f: &ndarray::Array3<T>) -> Vec<T> {
                let mut v = Vec::with_capacity(f.len());
                for frame in f.outer_iter() {
                    for row in frame.outer_iter().rev() {
                        v.extend(row.iter().copied());
                    }
                }
                v
            }
            let values = match &cap.frames {
                Frames::U8(f) => Values::U8(upright(f)),
                Frames::U16(f) => Values::U16(upright(f)),
            };
            let g = converters::ImageGrid {
                dims: [w, h, n],
                origin: [0.0; 3],
                spacing: [1.0; 3],
                point_data: vec![Attribute::scalars("intensity", values)],
                cell_data: vec![],
                field_data: field.to_vec(),
            };
            match ext {
                "vti" => converters::vtk_xml::write_vti(out, &g)?,
                "vtk" => converters::vtk_legacy::write_image(out, &g)?,
                _ => converters::vtkhdf::write_image(out, &g)?,
            }
            Ok(vec![out.to_path_buf()])
        }
        "" => {
            if out.exists() {
                let busy = std::fs::read_dir(out)
                    .map_err(Error::io(out))?
                    .next()
                    .is_some();
                if busy {
                    return Err(Error::bad_input(
                        out,
                        "the folder for the PNG frames exists and is not empty",
                    ));
                }
            }
            std::fs::create_dir_all(out).map_err(Error::io(out))?;
            let digits = n.saturating_sub(1).to_string().len().max(3);
            let mut written = Vec::with_capacity(n + 1);
            let names: Vec<PathBuf> = (0..n)
                .map(|k| out.join(format!("frame_{k:0digits$}.png")))
                .collect();
            let save = |k: usize| -> Result<()> {
                let path = &names[k];
                let r = match &cap.frames {
                    Frames::U8(f) => image::GrayImage::from_raw(
                        w as u32,
                        h as u32,
                        f.index_axis(ndarray::Axis(0), k).iter().copied().collect(),
                    )
                    .expect("sizes")
                    .save_with_format(path, image::ImageFormat::Png),
                    Frames::U16(f) => image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(
                        w as u32,
                        h as u32,
                        f.index_axis(ndarray::Axis(0), k).iter().copied().collect(),
                    )
                    .expect("sizes")
                    .save_with_format(path, image::ImageFormat::Png),
                };
                r.map_err(|e| Error::bad_input(path, format!("cannot write PNG: {e}")))
            };
            {
                use rayon::prelude::*;
                (0..n).into_par_iter().try_for_each(save)?;
            }
            written.extend(names);
            let layout = out.join("layout.json");
            std::fs::write(
                &layout,
                serde_json::to_string_pretty(&cap.layout).expect("json") + "\n",
            )
            .map_err(Error::io(&layout))?;
            written.push(layout);
            Ok(written)
        }
        _ => Err(Error::Param(format!(
            "{}: captures export to .vti, .vtkhdf or .vtk image stacks, or to a folder of PNG frames (a path without an extension), not '.{ext}'",
            out.display()
        ))),
    }
}

/// The valid points of a range image as a point cloud, with their pixel coordinates.
/// The fused surface points with their normals, point counts and spread.
pub fn fusion_cloud(f: &crate::fuse::Fused) -> PointCloud {
    PointCloud {
        positions: f.surface.iter().map(|s| s.point).collect(),
        normals: Some(f.surface.iter().map(|s| s.normal).collect()),
        colors: None,
        scalars: vec![
            Attribute::scalars(
                "count",
                Values::U32(f.surface.iter().map(|s| s.count).collect()),
            ),
            Attribute::scalars(
                "spread",
                Values::F32(f.surface.iter().map(|s| s.spread).collect()),
            ),
        ],
    }
}

/// The labels as ImageData cell data (0 unseen, 1 space, 2 surface, 3 object): one cell
/// per voxel, or per block (`blocks`: a split block shows as surface when it holds
/// surface voxels, else as its most common label).
/// The fused solid's closed surface mesh (`/fusion/mesh`), with point data `observed`
/// (`fuse::observed`: 1 where a view measured it, 0 where it closes the unseen).
pub fn fusion_mesh(m: &crate::fuse::SurfaceMesh) -> converters::TriMesh {
    converters::TriMesh {
        points: PointCloud {
            positions: m.vertices.clone(),
            scalars: vec![observed(&m.observed)],
            ..Default::default()
        },
        triangles: m.triangles.clone(),
        cell_data: vec![],
    }
}

pub fn fusion_labels(f: &crate::fuse::Fused, blocks: bool) -> converters::ImageGrid {
    let b = crate::fuse::B;
    let scale = if blocks { 1 } else { b };
    let n = f.blocks.map(|k| k * scale);
    let mut labels = vec![0u8; n[0] * n[1] * n[2]];
    let at = |x: usize, y: usize, z: usize| x + n[0] * (y + n[1] * z);
    for (k, l) in &f.coarse {
        let k = k.map(|c| c as usize);
        for z in 0..scale {
            for y in 0..scale {
                for x in 0..scale {
                    labels[at(k[0] * scale + x, k[1] * scale + y, k[2] * scale + z)] = *l as u8;
                }
            }
        }
    }
    for (k, ls) in &f.leaves {
        let k = k.map(|c| c as usize);
        if blocks {
            let mut count = [0usize; 4];
            for &l in ls {
                count[(l as usize).min(3)] += 1;
            }
            let l = if count[2] > 0 {
                2
            } else {
                (0..4).max_by_key(|&i| count[i]).unwrap_or(0) as u8
            };
            labels[at(k[0], k[1], k[2])] = l;
        } else {
            for z in 0..b {
                for y in 0..b {
                    for x in 0..b {
                        labels[at(k[0] * b + x, k[1] * b + y, k[2] * b + z)] =
                            ls[x + b * (y + b * z)];
                    }
                }
            }
        }
    }
    let h = f.voxel * (b / scale) as f64;
    converters::ImageGrid {
        dims: [n[0] + 1, n[1] + 1, n[2] + 1],
        origin: f.origin,
        spacing: [h; 3],
        point_data: vec![],
        cell_data: vec![Attribute::scalars("label", Values::U8(labels))],
        field_data: Vec::new(),
    }
}

/// The surface and object voxels as hexahedra, each octree leaf as one cell: a block
/// with one label is one 8³ cell, and inside a split block every homogeneous octant
/// (4³, 2³) is one cell, down to single voxels (`blocks`: one cell per block that is
/// object or holds surface). Cell data: `label` (2 surface, 3 object), `size` (edge, mm)
/// and `level` (log₂ of the edge in voxels). Corners are shared; faces between leaves of
/// different size are not conforming (hanging corners), as in any octree.
pub fn fusion_hexahedra(f: &crate::fuse::Fused, blocks: bool) -> UnstructuredGrid {
    use crate::fuse::{Label, B};
    let mut points: Vec<[f32; 3]> = Vec::new();
    let mut ids: HashMap<[i32; 3], i64> = HashMap::new();
    let mut cells = converters::CellArray::new();
    let (mut label, mut size, mut level) = (Vec::new(), Vec::new(), Vec::new());
    let mut hex = |corner: [i32; 3], n: i32, l: u8| {
        const ORDER: [[i32; 3]; 8] = [
            [0, 0, 0],
            [1, 0, 0],
            [1, 1, 0],
            [0, 1, 0],
            [0, 0, 1],
            [1, 0, 1],
            [1, 1, 1],
            [0, 1, 1],
        ];
        let c: Vec<i64> = ORDER
            .iter()
            .map(|o| {
                let v = [0, 1, 2].map(|a| corner[a] + o[a] * n);
                *ids.entry(v).or_insert_with(|| {
                    points.push([0, 1, 2].map(|a| (f.origin[a] + v[a] as f64 * f.voxel) as f32));
                    points.len() as i64 - 1
                })
            })
            .collect();
        cells.push(c);
        label.push(l);
        size.push((n as f64 * f.voxel) as f32);
        level.push(n.trailing_zeros() as u8);
    };
    let solid = |l: u8| l == Label::Surface as u8 || l == Label::Object as u8;
    let b = B as i32;
    for (k, l) in &f.coarse {
        if solid(*l as u8) {
            hex(k.map(|c| c * b), b, *l as u8);
        }
    }
    for (k, ls) in &f.leaves {
        let base = k.map(|c| c * b);
        if blocks {
            let l = if ls.contains(&(Label::Surface as u8)) {
                Label::Surface as u8
            } else if ls.iter().filter(|&&l| l == Label::Object as u8).count() * 2 > ls.len() {
                Label::Object as u8
            } else {
                continue;
            };
            hex(base, b, l);
            continue;
        }
        // octree inside the block: emit homogeneous solid octants, split the others
        let mut stack = vec![([0i32; 3], b)];
        while let Some((o, n)) = stack.pop() {
            let at = |v: [i32; 3]| ls[(v[0] + b * (v[1] + b * v[2])) as usize];
            let first = at(o);
            let uniform = (0..n).all(|z| {
                (0..n).all(|y| (0..n).all(|x| at([o[0] + x, o[1] + y, o[2] + z]) == first))
            });
            if uniform {
                if solid(first) {
                    hex([0, 1, 2].map(|a| base[a] + o[a]), n, first);
                }
            } else {
                let h = n / 2;
                for q in (0..8).rev() {
                    stack.push((
                        [
                            o[0] + (q & 1) * h,
                            o[1] + ((q >> 1) & 1) * h,
                            o[2] + ((q >> 2) & 1) * h,
                        ],
                        h,
                    ));
                }
            }
        }
    }
    let n = cells.len();
    UnstructuredGrid {
        points,
        cells,
        types: vec![converters::cell_type::HEXAHEDRON; n],
        point_data: vec![],
        cell_data: vec![
            Attribute::scalars("label", Values::U8(label)),
            Attribute::scalars("size", Values::F32(size)),
            Attribute::scalars("level", Values::U8(level)),
        ],
        field_data: Vec::new(),
    }
}

/// Point data `observed`: 1 where a view measured the surface, 0 where it was closed over.
fn observed(o: &[bool]) -> Attribute {
    Attribute::scalars("observed", Values::U8(o.iter().map(|&b| b as u8).collect()))
}

/// The skin's surface: its nodes and faces, with the node's normal, `degree` and, for a
/// sampled skin, `observed`.
pub fn skin_mesh(net: &crate::skin::SkinNet) -> converters::TriMesh {
    converters::TriMesh {
        points: PointCloud {
            positions: net.nodes.iter().map(|p| p.map(|c| c as f32)).collect(),
            normals: Some(net.normals.clone()),
            colors: None,
            scalars: std::iter::once(Attribute::scalars("degree", Values::U32(net.degrees())))
                .chain((!net.observed.is_empty()).then(|| observed(&net.observed)))
                .collect(),
        },
        triangles: net.faces.clone(),
        cell_data: vec![],
    }
}

/// `poses/NAME[/WHAT]`: the last step's skin (mesh formats; point data `displacement`
/// from rest (mm) and `force`, the net force left on each node (N)), `steps` (every
/// step's skin: a `.pvd` collection of `.vtp` files written beside it, or one temporal
/// `.vtkhdf`; time = step), `anatomy` / `bones` / `muscles` (the posed parts' meshes, as
/// `anatomy`), `fat` (the posed fat springs as `.vtp`/`.vtk`/`.vtkhdf` lines).
fn export_pose(
    a: &Archive,
    rest: &str,
    out: &Path,
    ext: &str,
    opt: &ExportOptions,
) -> Result<Vec<PathBuf>> {
    let (name, what) = rest.split_once('/').unwrap_or((rest, ""));
    let pose = a.read_pose(name)?;
    let (net, skin) = a.read_skin()?;
    let an = a.read_anatomy()?;
    let object = format!("/poses/{name}");
    let mismatch = |msg: String| Error::Archive {
        file: a.path().to_path_buf(),
        object: object.clone(),
        msg,
    };
    if pose.last().nodes.len() != net.nodes.len() || pose.last().bones.len() != an.bones.len() {
        return Err(mismatch(
            "made from another skin or anatomy than the archive now holds".into(),
        ));
    }
    let last = pose.last();
    match what {
        "" | "skin" => {
            let mut body = crate::deform::Body::new(&net, &skin, &an, &pose.params)
                .map_err(&mismatch)?;
            let force = body.forces(last);
            export_mesh(&pose_mesh(&net, last, Some(&force)), out, ext, opt)?;
            Ok(vec![out.to_path_buf()])
        }
        "steps" => {
            let frames: Vec<PolyData> = pose
                .steps
                .iter()
                .map(|s| opt.poly(PolyData::from(&pose_mesh(&net, s, None))))
                .collect();
            let times: Vec<f64> = (0..frames.len()).map(|i| i as f64).collect();
            match ext {
                "pvd" => {
                    let stem = out
                        .file_stem()
                        .map(|s| s.to_string_lossy().to_string())
                        .unwrap_or_else(|| name.to_string());
                    let dir = out.parent().unwrap_or(Path::new("."));
                    let mut written = Vec::new();
                    let mut entries = Vec::new();
                    for (i, f) in frames.iter().enumerate() {
                        let file = format!("{stem}_{i:03}.vtp");
                        converters::vtk_xml::write_vtp(&dir.join(&file), f)?;
                        written.push(dir.join(&file));
                        entries.push((times[i], file));
                    }
                    converters::vtk_xml::write_pvd(out, &entries)?;
                    written.insert(0, out.to_path_buf());
                    Ok(written)
                }
                "vtkhdf" | "hdf" => {
                    converters::vtkhdf::write_polydata_steps(out, &frames, &times)?;
                    Ok(vec![out.to_path_buf()])
                }
                _ => Err(Error::Param(format!(
                    "{}: a pose's steps export to .pvd (with one .vtp per step) or a temporal .vtkhdf, not '.{ext}'",
                    out.display()
                ))),
            }
        }
        "anatomy" | "bones" | "muscles" => {
            let posed = crate::deform::posed_anatomy(&an, last).map_err(&mismatch)?;
            let which = match what {
                "bones" => AnatomyParts::Bones,
                "muscles" => AnatomyParts::Muscles,
                _ => AnatomyParts::All,
            };
            export_mesh(&anatomy_mesh(&posed, which), out, ext, opt)?;
            Ok(vec![out.to_path_buf()])
        }
        "fat" => {
            let body = crate::deform::Body::new(&net, &skin, &an, &pose.params)
                .map_err(&mismatch)?;
            let mut posed = an.clone();
            posed.fat.anchor = body.anchors(last);
            let mut moved = net.clone();
            moved.nodes = last.nodes.clone();
            let pd = anatomy_fat(&posed, &moved);
            export_lines(pd, out, ext, &format!("poses/{name}/fat"), opt)?;
            Ok(vec![out.to_path_buf()])
        }
        _ => Err(Error::Param(format!(
            "cannot export 'poses/{rest}': expected poses/NAME, poses/NAME/steps, poses/NAME/anatomy, poses/NAME/bones, poses/NAME/muscles or poses/NAME/fat"
        ))),
    }
}

/// A pose step's skin: the net's faces on the step's nodes; point data `displacement`
/// (mm from rest) and, when given, `force` (N).
fn pose_mesh(
    net: &crate::skin::SkinNet,
    step: &crate::deform::Step,
    force: Option<&[f64]>,
) -> converters::TriMesh {
    let disp: Vec<f32> = step
        .nodes
        .iter()
        .zip(&net.nodes)
        .map(|(p, q)| {
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt() as f32
        })
        .collect();
    let mut scalars = vec![Attribute::scalars("displacement", Values::F32(disp))];
    if let Some(f) = force {
        scalars.push(Attribute::scalars(
            "force",
            Values::F32(f.iter().map(|&v| v as f32).collect()),
        ));
    }
    converters::TriMesh {
        points: PointCloud {
            positions: step.nodes.iter().map(|p| p.map(|c| c as f32)).collect(),
            scalars,
            ..Default::default()
        },
        triangles: net.faces.clone(),
        cell_data: Vec::new(),
    }
}

/// Which parts of the anatomy a mesh export holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AnatomyParts {
    Bones,
    Muscles,
    All,
}

/// Bones and/or the calf (and its groove with the tibia, for `Muscles`) as one closed mesh
/// per part, cell data `part`: the index in `/anatomy/fat`'s `parts` list.
pub fn anatomy_mesh(an: &crate::anatomy::Anatomy, which: AnatomyParts) -> converters::TriMesh {
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    let mut part = Vec::new();
    for (i, (name, s)) in an.surfaces().iter().enumerate() {
        let is_bone = i < an.bones.len();
        let keep = match which {
            AnatomyParts::Bones => is_bone,
            AnatomyParts::Muscles => !is_bone,
            AnatomyParts::All => is_bone || *name != "groove",
        };
        if !keep {
            continue;
        }
        let rings = ((s.length() / 1.0).ceil() as usize).max(8);
        let (v, t) = s.mesh(rings, 2 * s.angles());
        let base = positions.len() as u32;
        positions.extend(v);
        part.extend(std::iter::repeat_n(i as u32, t.len()));
        triangles.extend(t.into_iter().map(|f| f.map(|x| x + base)));
    }
    converters::TriMesh {
        points: PointCloud {
            positions,
            ..Default::default()
        },
        triangles,
        cell_data: vec![Attribute::scalars("part", Values::U32(part))],
    }
}

/// The fitted joints as vertices: point data `joint` (row of /anatomy/joints: knee,
/// ankle, mtp1…mtp5 in the names' order) and `axis`.
pub fn anatomy_joints(an: &crate::anatomy::Anatomy) -> PolyData {
    let mut verts = converters::CellArray::new();
    for i in 0..an.joints.len() {
        verts.push([i as i64]);
    }
    let axes: Vec<[f32; 3]> = an.joints.iter().map(|j| j.axis.map(|c| c as f32)).collect();
    PolyData {
        points: an
            .joints
            .iter()
            .map(|j| j.centre.map(|c| c as f32))
            .collect(),
        verts,
        point_data: vec![
            Attribute::scalars("joint", Values::U32((0..an.joints.len() as u32).collect())),
            Attribute::vectors("axis", &axes),
        ],
        ..Default::default()
    }
}

/// Fat springs as lines from each skin node to its anchor; cell data `part` and `rest`.
pub fn anatomy_fat(an: &crate::anatomy::Anatomy, net: &crate::skin::SkinNet) -> PolyData {
    let n = net.nodes.len();
    let mut points: Vec<[f32; 3]> = net.nodes.iter().map(|p| p.map(|c| c as f32)).collect();
    points.extend(an.fat.anchor.iter().map(|p| p.map(|c| c as f32)));
    let mut lines = converters::CellArray::new();
    for (i, &node) in an.fat.node.iter().enumerate() {
        lines.push([node as i64, (n + i) as i64]);
    }
    PolyData {
        points,
        lines,
        cell_data: vec![
            Attribute::scalars(
                "part",
                Values::U32(an.fat.part.iter().map(|&p| p as u32).collect()),
            ),
            Attribute::scalars(
                "rest",
                Values::F32(an.fat.rest.iter().map(|&r| r as f32).collect()),
            ),
        ],
        ..Default::default()
    }
}

/// The skin's springs as lines, with their rest length (cell data `rest`, mm).
pub fn skin_springs(net: &crate::skin::SkinNet) -> PolyData {
    let mut lines = converters::CellArray::new();
    for s in &net.springs {
        lines.push([s[0] as i64, s[1] as i64]);
    }
    PolyData {
        points: net.nodes.iter().map(|p| p.map(|c| c as f32)).collect(),
        lines,
        point_data: vec![Attribute::scalars("degree", Values::U32(net.degrees()))],
        cell_data: vec![Attribute::scalars(
            "rest",
            Values::F32(net.rest.iter().map(|&r| r as f32).collect()),
        )],
        ..Default::default()
    }
}

pub fn range_cloud(r: &RangeImage) -> PointCloud {
    let (pts, px) = r.valid_points();
    // normals where every valid point has one; otherwise (holes) NaN-free zero vectors
    let normals = r.normals.as_ref().map(|n| {
        px.iter()
            .map(|p| {
                let (y, x) = (p[0] as usize, p[1] as usize);
                let v = [n[(y, x, 0)], n[(y, x, 1)], n[(y, x, 2)]];
                if v.iter().all(|c| c.is_finite()) {
                    v
                } else {
                    [0.0; 3]
                }
            })
            .collect()
    });
    PointCloud {
        positions: pts,
        normals,
        colors: None,
        scalars: vec![
            Attribute::scalars(
                "pixel_row",
                Values::I32(px.iter().map(|p| p[0] as i32).collect()),
            ),
            Attribute::scalars(
                "pixel_col",
                Values::I32(px.iter().map(|p| p[1] as i32).collect()),
            ),
        ],
    }
}

/// The range image as a grid of `cols × rows` points (x = column, y = row).
pub fn range_grid(r: &RangeImage) -> ImageGrid {
    let (rows, cols) = r.shape();
    ImageGrid {
        dims: [cols, rows, 1],
        origin: [0.0; 3],
        spacing: [1.0; 3],
        point_data: vec![
            Attribute {
                name: "points".into(),
                ncomp: 3,
                values: Values::F32(r.points.iter().copied().collect()),
            },
            Attribute::scalars("valid", Values::U8(r.valid.iter().copied().collect())),
        ]
        .into_iter()
        .chain(r.normals.as_ref().map(|n| Attribute {
            name: "normals".into(),
            ncomp: 3,
            values: Values::F32(n.iter().copied().collect()),
        }))
        .collect(),
        cell_data: vec![],
        field_data: Vec::new(),
    }
}

/// The range image as a structured grid of `cols × rows` points at their measured
/// positions (world mm; x = column, y = row): pixels without a point are hidden
/// (`vtkGhostType` = HIDDENPOINT) with NaN coordinates; point data `valid` and, when
/// triangulated with them, `Normals` (active).
pub fn range_structured(r: &RangeImage) -> converters::StructuredGrid {
    let (rows, cols) = r.shape();
    let points: Vec<[f32; 3]> = r
        .points
        .as_slice()
        .expect("standard layout")
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    let valid: Vec<u8> = r.valid.iter().copied().collect();
    let mut point_data = vec![Attribute::scalars("valid", Values::U8(valid.clone()))];
    if let Some(n) = &r.normals {
        point_data.push(Attribute {
            name: converters::NORMALS.into(),
            ncomp: 3,
            values: Values::F32(n.iter().copied().collect()),
        });
    }
    if valid.contains(&0) {
        point_data.push(Attribute::scalars(
            "vtkGhostType",
            Values::U8(
                valid
                    .iter()
                    .map(|&v| if v == 0 { converters::HIDDEN_POINT } else { 0 })
                    .collect(),
            ),
        ));
    }
    converters::StructuredGrid {
        dims: [cols, rows, 1],
        points,
        point_data,
        field_data: Vec::new(),
    }
}

fn export_range(r: &RangeImage, out: &Path, ext: &str, opt: &ExportOptions) -> Result<()> {
    match ext {
        "ply" => {
            let enc = if opt.ascii {
                converters::ply::PlyEncoding::Ascii
            } else {
                converters::ply::PlyEncoding::BinaryLittleEndian
            };
            converters::ply::write(
                out,
                &range_cloud(r),
                &[],
                enc,
                &["rangebody range image, world mm".into()],
            )?
        }
        "vtp" => converters::vtk_xml::write_vtp(out, &opt.poly(PolyData::from(&range_cloud(r))))?,
        // legacy VTK as an unstructured grid of vertices: meshio reads no legacy POLYDATA
        "vtk" => converters::vtk_legacy::write_unstructured(
            out,
            &opt.grid(UnstructuredGrid::from(&PolyData::from(&range_cloud(r)))),
        )?,
        "vtu" => converters::vtk_xml::write_vtu(
            out,
            &opt.grid(UnstructuredGrid::from(&PolyData::from(&range_cloud(r)))),
        )?,
        "vti" => converters::vtk_xml::write_vti(out, &opt.image(range_grid(r)))?,
        "vts" => {
            let mut g = range_structured(r);
            g.field_data = opt.field.clone();
            converters::vtk_xml::write_vts(out, &g)?
        }
        "vtkhdf" | "hdf" => converters::vtkhdf::write_image(out, &opt.image(range_grid(r)))?,
        _ => {
            return Err(Error::Param(format!(
                "{}: range images export to .ply, .vtp, .vtk, .vtu, .vti, .vts or .vtkhdf, not '.{ext}'",
                out.display()
            )))
        }
    }
    Ok(())
}

/// The rig as lines, for ParaView next to the subject: per station and stage position the
/// camera frustum (to 300 mm), the baseline to the projector centre, and the stage axis
/// (±150 mm). Cell array `part`: 0 frustum, 1 baseline, 2 stage axis; `station`: index.
pub fn rig_lines(a: &Archive) -> Result<converters::Polylines> {
    use nalgebra::Vector3;
    let mut pts: Vec<[f32; 3]> = Vec::new();
    let mut lines: Vec<Vec<u32>> = Vec::new();
    let (mut part, mut station_id) = (Vec::new(), Vec::new());
    let mut push = |ps: &[Vector3<f64>],
                    kind: i32,
                    sid: i32,
                    pts: &mut Vec<[f32; 3]>,
                    lines: &mut Vec<Vec<u32>>| {
        let base = pts.len() as u32;
        pts.extend(ps.iter().map(|p| [p.x as f32, p.y as f32, p.z as f32]));
        lines.push((0..ps.len() as u32).map(|i| base + i).collect());
        part.push(kind);
        station_id.push(sid);
    };
    for (si, name) in a.stations().iter().enumerate() {
        let s = a.read_station(name)?;
        let positions: Vec<String> = match &s.stage {
            Some(st) => st.positions.iter().map(|p| p.0.clone()).collect(),
            None => vec![String::new()],
        };
        for pos in positions {
            let sp = s.at_position(&pos);
            let w = sp.station_to_world;
            let c = w.t;
            let (cw, ch) = (sp.camera.width as f64 - 1.0, sp.camera.height as f64 - 1.0);
            let corners: Vec<Vector3<f64>> = [(0.0, 0.0), (cw, 0.0), (cw, ch), (0.0, ch)]
                .iter()
                .map(|&(u, v)| {
                    let n = sp.camera.normalize(u, v);
                    w.apply(&(Vector3::new(n.x, n.y, 1.0) * 300.0))
                })
                .collect();
            for k in 0..4 {
                push(&[c, corners[k]], 0, si as i32, &mut pts, &mut lines);
            }
            // the image's outline as four segments: every rig line has two points, so
            // that a .vtu holds VTK_LINE cells (meshio reads no poly-lines)
            for k in 0..4 {
                push(
                    &[corners[k], corners[(k + 1) % 4]],
                    0,
                    si as i32,
                    &mut pts,
                    &mut lines,
                );
            }
            let proj = w.apply(&(-(sp.cam_to_proj.r.transpose() * sp.cam_to_proj.t)));
            push(&[c, proj], 1, si as i32, &mut pts, &mut lines);
        }
        if let Some(st) = &s.stage {
            let d = st.direction.normalize() * 150.0;
            push(
                &[st.point - d, st.point + d],
                2,
                si as i32,
                &mut pts,
                &mut lines,
            );
        }
    }
    Ok(converters::Polylines {
        points: PointCloud {
            positions: pts,
            ..Default::default()
        },
        lines,
        cell_data: vec![
            Attribute::scalars("part", Values::I32(part)),
            Attribute::scalars("station", Values::I32(station_id)),
        ],
    })
}

/// Writes a triangle mesh in the format of `ext`.
pub fn export_mesh(
    m: &converters::TriMesh,
    out: &Path,
    ext: &str,
    opt: &ExportOptions,
) -> Result<()> {
    match ext {
        "ply" => converters::ply::write_mesh(
            out,
            m,
            if opt.ascii {
                converters::ply::PlyEncoding::Ascii
            } else {
                converters::ply::PlyEncoding::BinaryLittleEndian
            },
        )?,
        "obj" => converters::obj::write(out, m)?,
        "stl" => converters::stl::write(out, m)?,
        "vtp" => converters::vtk_xml::write_vtp(out, &opt.poly(PolyData::from(m)))?,
        "vtu" => converters::vtk_xml::write_vtu(
            out,
            &opt.grid(UnstructuredGrid::from(&PolyData::from(m))),
        )?,
        "vtk" => converters::vtk_legacy::write_unstructured(
            out,
            &opt.grid(UnstructuredGrid::from(&PolyData::from(m))),
        )?,
        "vtkhdf" | "hdf" => converters::vtkhdf::write_polydata(out, &opt.poly(PolyData::from(m)))?,
        _ => {
            return Err(Error::Param(format!(
                "{}: meshes export to .ply, .obj, .stl, .vtp, .vtu, .vtk or .vtkhdf, not '.{ext}'",
                out.display()
            )))
        }
    }
    Ok(())
}

/// Google's Turbo colour map (polynomial approximation), t in 0..1 (dark blue … dark red).
pub fn turbo(t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let r = 0.13572138
        + t * (4.61539260
            + t * (-42.66032258 + t * (132.13108234 + t * (-152.94239396 + t * 59.28637943))));
    let g = 0.09140261
        + t * (2.19418839
            + t * (4.84296658 + t * (-14.18503333 + t * (4.27729857 + t * 2.82956604))));
    let b = 0.10667330
        + t * (12.64194608
            + t * (-60.58204836 + t * (110.36276771 + t * (-89.90310912 + t * 27.34824973))));
    let c = |x: f64| (x.clamp(0.0, 1.0) * 255.0).round() as u8;
    [c(r), c(g), c(b)]
}

fn save_png(path: &Path, w: usize, h: usize, rgb: Vec<u8>) -> Result<()> {
    image::RgbImage::from_raw(w as u32, h as u32, rgb)
        .expect("buffer size")
        .save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| Error::bad_input(path, format!("cannot write PNG: {e}")))
}

/// A decode's pictures, as (name, RGB rows): per axis its code map (turbo over its codes,
/// black where not valid, named by the axis) and mask (`AXIS_valid`), then `valid`, `lit`
/// and `contrast` (grey, stretched to its maximum).
pub fn decode_images(d: &Decoded) -> Vec<(String, Vec<u8>)> {
    let (h, w) = d.shape();
    let mut images: Vec<(String, Vec<u8>)> = Vec::new();
    for a in &d.axes {
        let max = a.code.iter().copied().max().unwrap_or(1).max(1) as f64;
        let mut rgb = Vec::with_capacity(w * h * 3);
        for (c, v) in a.code.iter().zip(a.valid.iter()) {
            rgb.extend_from_slice(&if *v != 0 {
                turbo(*c as f64 / max)
            } else {
                [0, 0, 0]
            });
        }
        images.push((a.axis.name().into(), rgb));
        let mask: Vec<u8> = a.valid.iter().flat_map(|&v| [v * 255; 3]).collect();
        images.push((format!("{}_valid", a.axis.name()), mask));
    }
    for (name, m) in [("valid", &d.valid), ("lit", &d.lit)] {
        images.push((name.into(), m.iter().flat_map(|&v| [v * 255; 3]).collect()));
    }
    let cmax = d.contrast.iter().copied().fold(1.0f32, f32::max);
    images.push((
        "contrast".into(),
        d.contrast
            .iter()
            .flat_map(|&c| [((c.max(0.0) / cmax) * 255.0) as u8; 3])
            .collect(),
    ));
    images
}

/// Writes PNG previews: code maps in a colour map (black where not valid), masks in
/// black and white, contrast in grey. With `only`, just that dataset to `out`;
/// otherwise `STEM_<dataset>.png` beside `out` for each.
pub fn export_decode_png(d: &Decoded, out: &Path, only: Option<&str>) -> Result<Vec<PathBuf>> {
    let (h, w) = d.shape();
    let images = decode_images(d);
    let mut written = Vec::new();
    if let Some(name) = only {
        let (_, rgb) = images
            .into_iter()
            .find(|(n, _)| n == name)
            .ok_or_else(|| Error::Param(format!("decode has no dataset '{name}' to preview")))?;
        save_png(out, w, h, rgb)?;
        written.push(out.to_path_buf());
    } else {
        let stem = out
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        for (name, rgb) in images {
            let p = out.with_file_name(format!("{stem}_{name}.png"));
            save_png(&p, w, h, rgb)?;
            written.push(p);
        }
    }
    Ok(written)
}

/// What a pose picture shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PictureStyle {
    /// The skin, shaded (the paper's figure 15).
    Surface,
    /// Wireframes of the bones, the calf and the fat springs (its figure 16).
    Anatomy,
    /// The bones and the calf shaded, seen through the translucent skin.
    Xray,
}

/// How much of the skin shows over the bones in [`PictureStyle::Xray`].
const XRAY_SKIN: f64 = 0.45;

/// The rest shape and the pose's last step side by side, seen from the lateral side along
/// the ankle's axis.
pub fn pose_picture(
    net: &crate::skin::SkinNet,
    skin: &crate::skin::SkinParams,
    an: &crate::anatomy::Anatomy,
    pose: &crate::deform::Pose,
    style: PictureStyle,
) -> std::result::Result<(usize, usize, Vec<u8>), String> {
    use crate::render::{Canvas, View};
    let get = |n: &str| an.joints.iter().find(|j| j.name == n);
    let ankle = get("ankle").ok_or("the anatomy has no ankle")?;
    let mut lateral = ankle.axis;
    lateral[2] = 0.0;
    let l = (lateral[0].powi(2) + lateral[1].powi(2)).sqrt().max(1e-9);
    let lateral = lateral.map(|v| v / l);
    // frame the foot and the lower shin: from the heel to the toes, up to 250 mm above
    // the ankle
    let fwd = an.forward();
    let c = [
        ankle.centre[0] + 45.0 * fwd[0],
        ankle.centre[1] + 45.0 * fwd[1],
        ankle.centre[2] + 70.0,
    ];
    let view = View {
        eye: [
            c[0] + 950.0 * lateral[0],
            c[1] + 950.0 * lateral[1],
            c[2] + 40.0,
        ],
        target: c,
        up: [0.0, 0.0, 1.0],
        fov: 26f64.to_radians(),
    };
    let (w, h) = (560, 640);
    let body = crate::deform::Body::new(net, skin, an, &pose.params)?;
    let draw = |step: &crate::deform::Step| -> std::result::Result<Canvas, String> {
        let mut cv = Canvas::new(w, h, &view, [255, 255, 255]);
        match style {
            PictureStyle::Surface => cv.mesh(&step.nodes, &net.faces, [0.93, 0.78, 0.66]),
            PictureStyle::Xray => {
                let posed = crate::deform::posed_anatomy(an, step)?;
                for (i, (name, s)) in posed.surfaces().iter().enumerate() {
                    if *name == "groove" {
                        continue;
                    }
                    let (v, t) = s.mesh(((s.length() / 2.0).ceil() as usize).max(8), 32);
                    let v: Vec<[f64; 3]> = v.iter().map(|p| p.map(f64::from)).collect();
                    let colour = if i < posed.bones.len() {
                        [0.62, 0.58, 0.50]
                    } else {
                        [0.75, 0.22, 0.20]
                    };
                    cv.mesh(&v, &t, colour);
                }
                let mut skin = Canvas::new(w, h, &view, [255, 255, 255]);
                skin.mesh(&step.nodes, &net.faces, [0.93, 0.78, 0.66]);
                cv.overlay(&skin, XRAY_SKIN);
            }
            PictureStyle::Anatomy => {
                let posed = crate::deform::posed_anatomy(an, step)?;
                for (i, (name, s)) in posed.surfaces().iter().enumerate() {
                    if *name == "groove" {
                        continue;
                    }
                    let is_bone = i < posed.bones.len();
                    let (rings, around) = (((s.length() / 6.0).ceil() as usize).max(4), 16);
                    let (v, _) = s.mesh(rings, around);
                    let v: Vec<[f64; 3]> = v.iter().map(|p| p.map(|c| c as f64)).collect();
                    let mut segs = Vec::new();
                    for r in 0..rings {
                        for j in 0..around {
                            let id = (r * around + j) as u32;
                            segs.push([id, (r * around + (j + 1) % around) as u32]);
                            if r + 1 < rings {
                                segs.push([id, id + around as u32]);
                            }
                        }
                    }
                    let colour = if is_bone { [40, 40, 40] } else { [200, 30, 30] };
                    cv.lines(&v, &segs, colour);
                }
                // about 2 500 fat springs
                let anchors = body.anchors(step);
                let mut v = Vec::new();
                let mut segs = Vec::new();
                let every = (an.fat.node.len() / 2500).max(1);
                for (f, &node) in an.fat.node.iter().enumerate().step_by(every) {
                    let b = v.len() as u32;
                    v.push(step.nodes[node as usize]);
                    v.push(anchors[f]);
                    segs.push([b, b + 1]);
                }
                cv.lines(&v, &segs, [220, 170, 0]);
            }
        }
        Ok(cv)
    };
    let a = draw(&pose.steps[0])?;
    let b = draw(pose.last())?;
    Ok(a.beside(&b))
}

/// `export ARCHIVE measurements OUT.json|OUT.csv`: a row per state and step (`rest`, then
/// each pose's steps), each measurement a column (CSV) or a key (JSON, with the
/// definitions, each row's frame and landmarks); a pose's joint angles in degrees.
pub fn export_measurements(a: &Archive, out: &Path, ext: &str) -> Result<Vec<PathBuf>> {
    let tables: Vec<crate::measure::Table> = a
        .measured_states()
        .iter()
        .map(|s| a.read_measurements(s))
        .collect::<Result<_>>()?;
    if tables.is_empty() {
        return Err(Error::MissingInput {
            file: a.path().to_path_buf(),
            msg: "/measurements holds no table (run measure)".into(),
        });
    }
    let mut names: Vec<String> = Vec::new();
    let mut joints: Vec<String> = Vec::new();
    for t in &tables {
        for n in &t.names {
            if !names.contains(n) {
                names.push(n.clone());
            }
        }
        for j in &t.joints {
            if !joints.contains(j) {
                joints.push(j.clone());
            }
        }
    }
    let text = match ext {
        "csv" => {
            let mut s = String::from("state,step");
            for j in &joints {
                s.push_str(&format!(",{j}_deg"));
            }
            for n in &names {
                s.push_str(&format!(",{n}"));
            }
            s.push('\n');
            for t in &tables {
                for (k, row) in t.values.iter().enumerate() {
                    s.push_str(&format!("{},{k}", t.state));
                    for j in &joints {
                        s.push(',');
                        if let Some(i) = t.joints.iter().position(|x| x == j) {
                            s.push_str(&format!("{}", t.angles[k][i].to_degrees()));
                        }
                    }
                    for n in &names {
                        s.push(',');
                        if let Some(i) = t.names.iter().position(|x| x == n) {
                            s.push_str(&format!("{}", row[i]));
                        }
                    }
                    s.push('\n');
                }
            }
            s
        }
        "json" => {
            let defs: serde_json::Map<String, serde_json::Value> = crate::measure::DEFINITIONS
                .iter()
                .filter(|d| names.iter().any(|n| n == d.0))
                .map(|(n, u, d)| {
                    (
                        n.to_string(),
                        serde_json::json!({"units": u, "definition": d}),
                    )
                })
                .collect();
            let mut rows = Vec::new();
            for t in &tables {
                for (k, row) in t.values.iter().enumerate() {
                    let mut r = serde_json::Map::new();
                    r.insert("state".into(), t.state.clone().into());
                    r.insert("step".into(), k.into());
                    if !t.joints.is_empty() {
                        let ang: serde_json::Map<String, serde_json::Value> = t
                            .joints
                            .iter()
                            .zip(&t.angles[k])
                            .map(|(j, v)| (j.clone(), v.to_degrees().into()))
                            .collect();
                        r.insert("angles_deg".into(), ang.into());
                    }
                    for (n, v) in t.names.iter().zip(row) {
                        r.insert(n.clone(), (*v).into());
                    }
                    let [o, x, m, u] = t.axes[k];
                    r.insert(
                        "frame".into(),
                        serde_json::json!({"origin": o, "axis": x, "medial": m, "up": u}),
                    );
                    let lms: serde_json::Map<String, serde_json::Value> = t
                        .landmark_names
                        .iter()
                        .zip(&t.landmarks[k])
                        .map(|(n, p)| (n.clone(), serde_json::json!(p)))
                        .collect();
                    r.insert("landmarks".into(), lms.into());
                    let uses: serde_json::Map<String, serde_json::Value> = t
                        .uses
                        .iter()
                        .map(|(n, l)| (n.clone(), serde_json::json!(l)))
                        .collect();
                    r.insert("measurement_landmarks".into(), uses.into());
                    rows.push(serde_json::Value::Object(r));
                }
            }
            let params: serde_json::Value = a.get_json("measurements", "parameters")?;
            serde_json::to_string_pretty(&serde_json::json!({
                "archive": a.path(),
                "parameters": params,
                "definitions": defs,
                "rows": rows,
            }))
            .expect("json")
                + "\n"
        }
        _ => {
            return Err(Error::Param(format!(
                "{}: measurements export to .json or .csv, not '.{ext}'",
                out.display()
            )))
        }
    };
    std::fs::write(out, text).map_err(Error::io(out))?;
    Ok(vec![out.to_path_buf()])
}
