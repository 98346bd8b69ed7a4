//! Attribute and dataset helpers, typed artifact reads and writes, provenance, inspect.

use super::Archive;
use crate::capture::{Axis, Capture, FrameLayout, Frames};
use crate::decode::{AxisCode, DecodeParams, Decoded};
use crate::error::{Error, Result};
use crate::range::{RangeImage, TriangulateParams};
use crate::rig::{Camera, CodedAxes, Distortion, Pose, Projector, Station};
use crate::schema::{DatasetSpec, Dim, Schema};
use hdf5::types::{FloatSize, IntSize, TypeDescriptor, VarLenAscii, VarLenUnicode};
use hdf5::H5Type;
use hdf5_metno as hdf5;
use nalgebra::{Matrix3, Matrix4, Vector3};
use ndarray::{Array, Array1, Array2, Array3, ArrayView, Dimension};
use std::collections::BTreeMap;
use std::str::FromStr;

/// gzip level of every chunked dataset (capture frames and large arrays).
const GZIP_LEVEL: u8 = 4;

/// `bytes` (elements of `elem` bytes) as HDF5's shuffle filter lays them out: byte 0 of
/// every element, then byte 1, ...
pub(super) fn shuffled(bytes: &[u8], elem: usize) -> Vec<u8> {
    if elem == 1 {
        return bytes.to_vec();
    }
    let n = bytes.len() / elem;
    let mut out = vec![0u8; bytes.len()];
    for (i, e) in bytes.chunks_exact(elem).enumerate() {
        for (j, &b) in e.iter().enumerate() {
            out[j * n + i] = b;
        }
    }
    out
}

/// The little-endian bytes of a slice of plain numbers (`None` for any other type).
fn number_bytes<T: H5Type>(v: &[T]) -> Option<&[u8]> {
    let numeric = matches!(
        T::type_descriptor(),
        TypeDescriptor::Integer(_) | TypeDescriptor::Unsigned(_) | TypeDescriptor::Float(_)
    );
    if !numeric
        || !cfg!(target_endian = "little")
        || T::type_descriptor().size() != std::mem::size_of::<T>()
    {
        return None;
    }
    // SAFETY: T is a primitive integer or float (no padding, every byte initialised);
    // the slice covers exactly the elements' bytes.
    Some(unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<u8>(), std::mem::size_of_val(v)) })
}

/// The schema's dtype name of a dataset.
pub(crate) fn dtype_name(ds: &hdf5::Dataset) -> String {
    match ds.dtype().and_then(|t| t.to_descriptor()) {
        Ok(TypeDescriptor::Unsigned(s)) => format!("uint{}", int_bits(s)),
        Ok(TypeDescriptor::Integer(s)) => format!("int{}", int_bits(s)),
        Ok(TypeDescriptor::Float(FloatSize::U4)) => "float32".into(),
        Ok(TypeDescriptor::Float(FloatSize::U8)) => "float64".into(),
        Ok(other) => format!("{other:?}"),
        Err(e) => format!("unreadable type ({e})"),
    }
}

fn int_bits(s: IntSize) -> u32 {
    match s {
        IntSize::U1 => 8,
        IntSize::U2 => 16,
        IntSize::U4 => 32,
        IntSize::U8 => 64,
    }
}

/// Checks a dataset against its spec; binds and checks shape symbols.
pub(crate) fn check_dataset(
    ds: &hdf5::Dataset,
    spec: &DatasetSpec,
    symbols: &mut BTreeMap<String, usize>,
) -> std::result::Result<(), String> {
    let dt = dtype_name(ds);
    let allowed = spec.dtype.list();
    if !allowed.contains(&dt.as_str()) {
        return Err(format!("dtype is {dt}, expected {}", allowed.join(" or ")));
    }
    let shape = ds.shape();
    if shape.len() != spec.shape.len() {
        return Err(format!(
            "shape is {shape:?} (rank {}), expected {} (rank {})",
            shape.len(),
            spec.shape_text(),
            spec.shape.len()
        ));
    }
    for (i, (d, &n)) in spec.shape.iter().zip(&shape).enumerate() {
        match d {
            Dim::Fixed(k) if *k != n => {
                return Err(format!(
                    "shape is {shape:?}, expected {} (axis {i} must be {k})",
                    spec.shape_text()
                ))
            }
            Dim::Symbol(s) => {
                if let Some(&prev) = symbols.get(s) {
                    if prev != n {
                        return Err(format!(
                            "shape is {shape:?}, expected {}: '{s}' is {prev} elsewhere in the group",
                            spec.shape_text()
                        ));
                    }
                } else {
                    symbols.insert(s.clone(), n);
                }
            }
            _ => {}
        }
    }
    Ok(())
}

/// Reads a string-like attribute value.
pub(crate) fn attr_string(a: &hdf5::Attribute) -> Option<String> {
    if let Ok(s) = a.read_scalar::<VarLenUnicode>() {
        return Some(s.as_str().to_string());
    }
    if let Ok(s) = a.read_scalar::<VarLenAscii>() {
        return Some(s.as_str().to_string());
    }
    if let Ok(TypeDescriptor::FixedAscii(_) | TypeDescriptor::FixedUnicode(_)) =
        a.dtype().and_then(|t| t.to_descriptor())
    {
        let bytes: Vec<u8> = a.as_byte_reader().ok().and_then(|r| {
            use std::io::Read;
            let mut r = r;
            let mut v = Vec::new();
            r.read_to_end(&mut v).ok().map(|_| v)
        })?;
        let s = String::from_utf8_lossy(&bytes)
            .trim_end_matches('\0')
            .to_string();
        return Some(s);
    }
    None
}

/// Any attribute as JSON (strings, numbers, arrays of numbers).
pub(crate) fn attr_json(a: &hdf5::Attribute) -> serde_json::Value {
    if let Some(s) = attr_string(a) {
        return serde_json::Value::String(s);
    }
    if let Ok(v) = a.read_raw::<f64>() {
        let nums: Vec<serde_json::Value> = v.iter().map(|&x| serde_json::json!(x)).collect();
        return if a.is_scalar() && nums.len() == 1 {
            nums[0].clone()
        } else {
            serde_json::Value::Array(nums)
        };
    }
    serde_json::Value::String(format!(
        "<{}>",
        a.dtype()
            .and_then(|t| t.to_descriptor())
            .map(|d| format!("{d:?}"))
            .unwrap_or_default()
    ))
}

pub(super) fn join(group: &str, name: &str) -> String {
    format!("{}/{}", group.trim_end_matches('/'), name)
}

impl Archive {
    pub(crate) fn location(&self, object: &str) -> Result<hdf5::Location> {
        if object == "/" || object.is_empty() {
            return Ok((**self.file).clone());
        }
        let file = self.via(object);
        let object = object.trim_start_matches('/');
        if let Ok(g) = file.group(object) {
            return Ok((*g).clone());
        }
        let ds = file
            .dataset(object)
            .map_err(|_| self.err(object, "does not exist"))?;
        Ok((**ds).clone())
    }

    /// Sets a UTF-8 string attribute (replacing it).
    pub(crate) fn set_str(&self, object: &str, name: &str, value: &str) -> Result<()> {
        self.before_write(object, false)?;
        let loc = self.location(object)?;
        if loc
            .attr_names()
            .map(|n| n.iter().any(|x| x == name))
            .unwrap_or(false)
        {
            loc.delete_attr(name).map_err(self.h5(object))?;
        }
        let v = VarLenUnicode::from_str(value)
            .map_err(|e| self.err(object, format!("attribute {name}: {e}")))?;
        loc.new_attr::<VarLenUnicode>()
            .create(name)
            .and_then(|a| a.write_scalar(&v))
            .map_err(self.h5(object))
    }

    pub(crate) fn get_str(&self, object: &str, name: &str) -> Result<String> {
        let loc = self.location(object)?;
        let a = loc
            .attr(name)
            .map_err(|_| self.err(object, format!("missing attribute '{name}'")))?;
        attr_string(&a)
            .ok_or_else(|| self.err(object, format!("attribute '{name}' is not a string")))
    }

    pub(crate) fn get_json<T: serde::de::DeserializeOwned>(
        &self,
        object: &str,
        name: &str,
    ) -> Result<T> {
        let s = self.get_str(object, name)?;
        serde_json::from_str(&s).map_err(|e| {
            self.err(
                object,
                format!("attribute '{name}': not the expected JSON: {e}"),
            )
        })
    }

    pub(super) fn ensure_group(&self, group: &str) -> Result<hdf5::Group> {
        self.before_write(group, false)?;
        let file = self.via(group);
        let path = group.trim_start_matches('/');
        if self.exists(group) {
            file.group(path).map_err(self.h5(group))
        } else {
            file.create_group(path).map_err(self.h5(group))
        }
    }

    /// Replaces a group (removing what was there) and marks its kind.
    fn fresh_group(&self, group: &str, kind: &str) -> Result<hdf5::Group> {
        // a sidecar group gets a new, empty sidecar (the old one is left as it was)
        self.before_write(group, true)?;
        if self.exists(group) && !self.is_external(group) {
            self.file.unlink(group).map_err(self.h5(group))?;
        }
        let g = self.ensure_group(group)?;
        self.set_str(group, "kind", kind)?;
        Ok(g)
    }

    /// Writes a numeric dataset with its `units`; large ones chunked, gzip + shuffle.
    pub(crate) fn write_array<T: H5Type + Clone, D: Dimension>(
        &self,
        group: &str,
        name: &str,
        arr: ArrayView<T, D>,
        units: &str,
        chunk: Option<Vec<usize>>,
    ) -> Result<()> {
        let g = self.ensure_group(group)?;
        let path = join(group, name);
        if g.link_exists(name) {
            g.unlink(name).map_err(self.h5(&path))?;
        }
        let shape = arr.shape().to_vec();
        let n: usize = shape.iter().product();
        let b = g.new_dataset_builder();
        let ds = if n >= 4096 && !shape.is_empty() {
            let chunk = chunk.unwrap_or_else(|| {
                // about 1 Mi elements a chunk, split evenly along the first axis
                let parts = n.div_ceil(1 << 20).min(shape[0]).max(1);
                let mut c = shape.clone();
                c[0] = shape[0].div_ceil(parts);
                c
            });
            let std = arr.as_standard_layout();
            let bytes = std.as_slice().and_then(number_bytes);
            match bytes.filter(|_| chunk[1..] == shape[1..]) {
                Some(bytes) => {
                    let ds = g
                        .new_dataset::<T>()
                        .shape(shape.clone())
                        .chunk(chunk.clone())
                        .shuffle()
                        .deflate(GZIP_LEVEL)
                        .create(name)
                        .map_err(self.h5(&path))?;
                    let row_bytes = bytes.len() / shape[0].max(1);
                    self.write_prefiltered(
                        &ds,
                        &path,
                        bytes,
                        std::mem::size_of::<T>(),
                        chunk[0],
                        row_bytes,
                    )?;
                    Ok(ds)
                }
                None => b
                    .with_data(&arr)
                    .chunk(chunk)
                    .shuffle()
                    .deflate(GZIP_LEVEL)
                    .create(name),
            }
        } else {
            b.with_data(&arr).create(name)
        }
        .map_err(self.h5(&path))?;
        drop(ds);
        self.set_str(&path, "units", units)
    }

    /// Opens a dataset and checks it against the schema group of `kind`.
    pub(crate) fn checked(
        &self,
        group: &str,
        kind: &str,
        name: &str,
        symbols: &mut BTreeMap<String, usize>,
    ) -> Result<hdf5::Dataset> {
        let spec = Schema::get().group(kind);
        let ds_spec = spec
            .datasets
            .iter()
            .find(|d| d.name == name)
            .unwrap_or_else(|| panic!("schema group {kind} has no dataset {name}"));
        let path = join(group, name);
        let ds = self.via(&path).dataset(&path).map_err(|_| {
            self.err(
                &path,
                format!(
                    "missing dataset (expected {} {})",
                    ds_spec.dtype.list().join("|"),
                    ds_spec.shape_text()
                ),
            )
        })?;
        check_dataset(&ds, ds_spec, symbols).map_err(|m| self.err(&path, m))?;
        self.check_size(&ds, &path)?;
        Ok(ds)
    }

    pub(crate) fn read_checked<T: H5Type, D: Dimension>(
        &self,
        group: &str,
        kind: &str,
        name: &str,
        symbols: &mut BTreeMap<String, usize>,
    ) -> Result<Array<T, D>> {
        let ds = self.checked(group, kind, name, symbols)?;
        let path = join(group, name);
        ds.read::<T, D>().map_err(self.h5(&path))
    }

    // ---- stations ----

    pub fn write_station(&self, s: &Station, source: Option<&str>) -> Result<()> {
        self.write_station_in("rig", s, source)
    }

    /// Writes the rig a simulation rendered with under `/truth/rig`: the truth a
    /// calibration is judged against.
    pub fn write_truth_station(&self, s: &Station) -> Result<()> {
        if !self.exists("truth/rig") {
            self.ensure_group("truth/rig")?;
            self.set_str("truth/rig", "kind", "truth_rig")?;
        }
        self.write_station_in("truth/rig", s, Some("rangebody simulate"))
    }

    /// Reads a station of the simulated truth rig.
    pub fn read_truth_station(&self, name: &str) -> Result<Station> {
        self.read_station_in("truth/rig", name)
    }

    fn write_station_in(&self, base: &str, s: &Station, source: Option<&str>) -> Result<()> {
        let g = format!("{base}/stations/{}", s.name);
        self.fresh_group(&g, "station")?;
        if let Some(src) = source {
            self.set_str(&g, "source", src)?;
        }
        let m3 = |m: &Matrix3<f64>| Array2::from_shape_fn((3, 3), |(i, j)| m[(i, j)]);
        self.write_array(&g, "camera_matrix", m3(&s.camera.k).view(), "px", None)?;
        self.write_array(
            &g,
            "camera_distortion",
            Array1::from(s.camera.distortion.0.to_vec()).view(),
            "1",
            None,
        )?;
        self.write_array(
            &g,
            "camera_image_size",
            Array1::from(vec![s.camera.width, s.camera.height]).view(),
            "px",
            None,
        )?;
        let pl = &s.projector.lens;
        self.write_array(&g, "projector_matrix", m3(&pl.k).view(), "px", None)?;
        self.write_array(
            &g,
            "projector_distortion",
            Array1::from(pl.distortion.0.to_vec()).view(),
            "1",
            None,
        )?;
        self.write_array(
            &g,
            "projector_resolution",
            Array1::from(vec![pl.width, pl.height]).view(),
            "px",
            None,
        )?;
        let c = s.projector.coded;
        self.write_array(
            &g,
            "projector_coded_axes",
            Array1::from(vec![c.column as u8, c.row as u8]).view(),
            "1",
            None,
        )?;
        self.write_array(
            &g,
            "cam_to_proj_rotation",
            m3(&s.cam_to_proj.r).view(),
            "1",
            None,
        )?;
        self.write_array(
            &g,
            "cam_to_proj_translation",
            Array1::from(s.cam_to_proj.t.as_slice().to_vec()).view(),
            "mm",
            None,
        )?;
        if let Some(st) = &s.stage {
            self.write_array(
                &g,
                "stage_axis_point",
                Array1::from(st.point.as_slice().to_vec()).view(),
                "mm",
                None,
            )?;
            self.write_array(
                &g,
                "stage_axis_direction",
                Array1::from(st.direction.as_slice().to_vec()).view(),
                "1",
                None,
            )?;
            let angles: Vec<f64> = st.positions.iter().map(|p| p.1).collect();
            self.write_array(&g, "stage_angles", Array1::from(angles).view(), "rad", None)?;
            let names: Vec<&str> = st.positions.iter().map(|p| p.0.as_str()).collect();
            self.set_str(
                &g,
                "stage_positions",
                &serde_json::to_string(&names).expect("json"),
            )?;
        }
        let w = s.station_to_world.to_matrix();
        self.write_array(
            &g,
            "station_to_world",
            Array2::from_shape_fn((4, 4), |(i, j)| w[(i, j)]).view(),
            "mm",
            None,
        )
    }

    pub fn stations(&self) -> Vec<String> {
        self.children("rig/stations")
    }

    pub fn read_station(&self, name: &str) -> Result<Station> {
        self.read_station_in("rig", name)
    }

    fn read_station_in(&self, base: &str, name: &str) -> Result<Station> {
        let g = format!("{base}/stations/{name}");
        if !self.exists(&g) {
            return Err(Error::MissingInput {
                file: self.path.clone(),
                msg: format!(
                    "/{g}: no such station (stations: {})",
                    list_or_none(&self.stations())
                ),
            });
        }
        let mut sy = BTreeMap::new();
        let k = "station";
        let m3 = |a: Array2<f64>| Matrix3::from_fn(|i, j| a[(i, j)]);
        let d5 = |a: Array1<f64>| Distortion([a[0], a[1], a[2], a[3], a[4]]);
        let cam_k = m3(self.read_checked(&g, k, "camera_matrix", &mut sy)?);
        let cam_d = d5(self.read_checked(&g, k, "camera_distortion", &mut sy)?);
        let size: Array1<u32> = self.read_checked(&g, k, "camera_image_size", &mut sy)?;
        let pk = m3(self.read_checked(&g, k, "projector_matrix", &mut sy)?);
        let pd = d5(self.read_checked(&g, k, "projector_distortion", &mut sy)?);
        let pres: Array1<u32> = self.read_checked(&g, k, "projector_resolution", &mut sy)?;
        let coded: Array1<u8> = self.read_checked(&g, k, "projector_coded_axes", &mut sy)?;
        let r = m3(self.read_checked(&g, k, "cam_to_proj_rotation", &mut sy)?);
        let t: Array1<f64> = self.read_checked(&g, k, "cam_to_proj_translation", &mut sy)?;
        let w: Array2<f64> = self.read_checked(&g, k, "station_to_world", &mut sy)?;
        let stage = if self.exists(&format!("{g}/stage_angles")) {
            let pt: Array1<f64> = self.read_checked(&g, k, "stage_axis_point", &mut sy)?;
            let dir: Array1<f64> = self.read_checked(&g, k, "stage_axis_direction", &mut sy)?;
            let angles: Array1<f64> = self.read_checked(&g, k, "stage_angles", &mut sy)?;
            let names: Vec<String> = self.get_json(&g, "stage_positions")?;
            if names.len() != angles.len() {
                return Err(self.err(
                    &g,
                    format!(
                        "{} stage_positions for {} stage_angles",
                        names.len(),
                        angles.len()
                    ),
                ));
            }
            Some(crate::rig::Stage {
                point: Vector3::new(pt[0], pt[1], pt[2]),
                direction: Vector3::new(dir[0], dir[1], dir[2]),
                positions: names.into_iter().zip(angles.iter().copied()).collect(),
            })
        } else {
            None
        };
        let s = Station {
            name: name.to_string(),
            camera: Camera {
                k: cam_k,
                distortion: cam_d,
                width: size[0],
                height: size[1],
            },
            projector: Projector {
                lens: Camera {
                    k: pk,
                    distortion: pd,
                    width: pres[0],
                    height: pres[1],
                },
                coded: CodedAxes {
                    column: coded[0] != 0,
                    row: coded[1] != 0,
                },
            },
            cam_to_proj: Pose {
                r,
                t: Vector3::new(t[0], t[1], t[2]),
            },
            station_to_world: Pose::from_matrix(&Matrix4::from_fn(|i, j| w[(i, j)])),
            stage,
        };
        s.check().map_err(|m| self.err(&g, m))?;
        Ok(s)
    }

    // ---- captures ----

    pub fn write_capture(
        &self,
        station: &str,
        position: &str,
        cap: &Capture,
        source: &str,
    ) -> Result<()> {
        let g = format!("captures/{station}/{position}");
        self.fresh_group(&g, "capture")?;
        match &cap.frames {
            Frames::U8(a) => self.write_frames(&g, a)?,
            Frames::U16(a) => self.write_frames(&g, a)?,
        }
        let table = cap.layout.frame_table();
        let t = Array2::from_shape_fn((table.len(), 3), |(i, j)| table[i][j]);
        self.write_array(&g, "frame_table", t.view(), "1", None)?;
        let layout = serde_json::to_string(&cap.layout).expect("layout serialises");
        self.set_str(&g, "layout", &layout)?;
        self.set_str(&g, "layout_name", &cap.layout.name)?;
        self.set_str(&g, "source", source)
    }

    /// Writes an image stack one frame per chunk, gzip + shuffle (through
    /// [`Archive::write_prefiltered`]).
    fn write_frames<T: H5Type + Clone>(&self, group: &str, frames: &Array3<T>) -> Result<()> {
        let path = join(group, "frames");
        let g = self.ensure_group(group)?;
        let (nf, rows, cols) = frames.dim();
        let ds = g
            .new_dataset::<T>()
            .shape([nf, rows, cols])
            .chunk([1, rows, cols])
            .shuffle()
            .deflate(GZIP_LEVEL)
            .create("frames")
            .map_err(self.h5(&path))?;
        let frames = frames.as_standard_layout();
        let bytes = frames
            .as_slice()
            .and_then(number_bytes)
            .expect("frames are u8 or u16");
        let row_bytes = rows * cols * std::mem::size_of::<T>();
        self.write_prefiltered(&ds, &path, bytes, std::mem::size_of::<T>(), 1, row_bytes)?;
        drop(ds);
        self.set_str(&path, "units", "DN")
    }

    /// Writes the values `bytes` (little-endian, row-major, elements of `elem` bytes) of
    /// the chunked dataset `ds` (gzip + shuffle, chunks of `chunk_rows` rows of `row_bytes`
    /// along the first axis, whole along the others), compressing the chunks in parallel
    /// and handing them to HDF5 pre-filtered (H5Dwrite_chunk): HDF5 runs its own filters
    /// on one thread. The file is the same as HDF5's filter pipeline writes (an edge
    /// chunk padded with zeros, as HDF5 pads it with the fill value).
    fn write_prefiltered(
        &self,
        ds: &hdf5::Dataset,
        path: &str,
        bytes: &[u8],
        elem: usize,
        chunk_rows: usize,
        row_bytes: usize,
    ) -> Result<()> {
        use rayon::prelude::*;
        let full = chunk_rows * row_bytes;
        let n = bytes.len().div_ceil(full.max(1));
        let rank = ds.ndim();
        // batches bound the memory held by compressed chunks
        for batch in (0..n).collect::<Vec<_>>().chunks(8) {
            let packed: Vec<Vec<u8>> = batch
                .par_iter()
                .map(|&i| {
                    let part = &bytes[i * full..((i + 1) * full).min(bytes.len())];
                    let mut raw = part.to_vec();
                    raw.resize(full, 0);
                    let raw = shuffled(&raw, elem);
                    let mut z = flate2::write::ZlibEncoder::new(
                        Vec::with_capacity(raw.len() / 2),
                        flate2::Compression::new(GZIP_LEVEL as u32),
                    );
                    std::io::Write::write_all(&mut z, &raw).expect("in-memory write");
                    z.finish().expect("in-memory write")
                })
                .collect();
            for (&i, c) in batch.iter().zip(&packed) {
                let mut offset = vec![0 as hdf5_metno_sys::h5::hsize_t; rank];
                offset[0] = (i * chunk_rows) as u64;
                let rc = hdf5::sync::sync(|| unsafe {
                    // SAFETY: ds is an open dataset of this file; `offset` has its rank;
                    // `c` outlives the call.
                    hdf5_metno_sys::h5d::H5Dwrite_chunk(
                        ds.id(),
                        hdf5_metno_sys::h5p::H5P_DEFAULT,
                        0,
                        offset.as_ptr(),
                        c.len(),
                        c.as_ptr().cast(),
                    )
                });
                if rc < 0 {
                    return Err(self.err(path, format!("writing chunk {i} failed")));
                }
            }
        }
        Ok(())
    }

    /// Writes the fused volume under `/fusion`.
    pub fn write_fusion(
        &self,
        f: &crate::fuse::Fused,
        params: &crate::fuse::FuseParams,
        inputs: &[String],
    ) -> Result<()> {
        let g = "fusion";
        self.fresh_group(g, "fusion")?;
        self.set_str(
            g,
            "parameters",
            &serde_json::to_string(params).expect("json"),
        )?;
        self.set_str(g, "input", &serde_json::to_string(inputs).expect("json"))?;
        self.write_array(
            g,
            "origin",
            Array1::from(f.origin.to_vec()).view(),
            "mm",
            None,
        )?;
        self.write_array(g, "voxel", Array1::from(vec![f.voxel]).view(), "mm", None)?;
        self.write_array(
            g,
            "block_grid",
            Array1::from(f.blocks.iter().map(|&b| b as u32).collect::<Vec<_>>()).view(),
            "1",
            None,
        )?;
        let keys = |v: Vec<[i32; 3]>| Array2::from_shape_fn((v.len(), 3), |(i, j)| v[i][j]);
        self.write_array(
            g,
            "coarse_keys",
            keys(f.coarse.iter().map(|c| c.0).collect()).view(),
            "1",
            None,
        )?;
        self.write_array(
            g,
            "coarse_labels",
            Array1::from(f.coarse.iter().map(|c| c.1 as u8).collect::<Vec<_>>()).view(),
            "1",
            None,
        )?;
        self.write_array(
            g,
            "leaf_keys",
            keys(f.leaves.iter().map(|c| c.0).collect()).view(),
            "1",
            None,
        )?;
        let b = crate::fuse::B;
        let mut flat = Vec::with_capacity(f.leaves.len() * b * b * b);
        for (_, l) in &f.leaves {
            flat.extend_from_slice(l);
        }
        let labels =
            ndarray::Array4::from_shape_vec((f.leaves.len(), b, b, b), flat).expect("sizes");
        self.write_array(g, "leaf_labels", labels.view(), "1", None)?;
        let s = &f.surface;
        self.write_array(
            g,
            "surface_voxels",
            keys(s.iter().map(|p| p.voxel).collect()).view(),
            "1",
            None,
        )?;
        let v3 = |get: &dyn Fn(&crate::fuse::SurfacePoint) -> [f32; 3]| {
            Array2::from_shape_fn((s.len(), 3), |(i, j)| get(&s[i])[j])
        };
        self.write_array(g, "surface_points", v3(&|p| p.point).view(), "mm", None)?;
        self.write_array(g, "surface_normals", v3(&|p| p.normal).view(), "1", None)?;
        self.write_array(
            g,
            "surface_counts",
            Array1::from(s.iter().map(|p| p.count).collect::<Vec<_>>()).view(),
            "1",
            None,
        )?;
        self.write_array(
            g,
            "surface_spread",
            Array1::from(s.iter().map(|p| p.spread).collect::<Vec<_>>()).view(),
            "mm",
            None,
        )
    }

    /// Reads the fused volume.
    /// Writes the skin net under `/skin/net`.
    pub fn write_skin(
        &self,
        net: &crate::skin::SkinNet,
        params: &crate::skin::SkinParams,
        input: &str,
    ) -> Result<()> {
        let g = "skin/net";
        self.ensure_group("skin")?;
        self.fresh_group(g, "skin_net")?;
        self.set_str(
            g,
            "parameters",
            &serde_json::to_string(params).expect("json"),
        )?;
        self.set_str(
            g,
            "model",
            &serde_json::to_string(&params.model)
                .expect("json")
                .replace('"', ""),
        )?;
        self.set_str(g, "input", input)?;
        let v3 = |v: &[[f64; 3]]| Array2::from_shape_fn((v.len(), 3), |(i, j)| v[i][j]);
        self.write_array(g, "nodes", v3(&net.nodes).view(), "mm", None)?;
        let nrm = Array2::from_shape_fn((net.normals.len(), 3), |(i, j)| net.normals[i][j]);
        self.write_array(g, "normals", nrm.view(), "1", None)?;
        let sp = Array2::from_shape_fn((net.springs.len(), 2), |(i, j)| net.springs[i][j]);
        self.write_array(g, "springs", sp.view(), "1", None)?;
        self.write_array(g, "rest", Array1::from(net.rest.clone()).view(), "mm", None)?;
        self.write_array(
            g,
            "k",
            Array1::from(vec![params.k; net.springs.len()]).view(),
            "N/mm",
            None,
        )?;
        let fc = Array2::from_shape_fn((net.faces.len(), 3), |(i, j)| net.faces[i][j]);
        self.write_array(g, "faces", fc.view(), "1", None)?;
        self.write_array(g, "degree", Array1::from(net.degrees()).view(), "1", None)?;
        self.write_array(
            g,
            "spacing",
            Array1::from(vec![net.spacing]).view(),
            "mm",
            None,
        )
    }

    /// Reads `/skin/net` and its parameters.
    pub fn read_skin(&self) -> Result<(crate::skin::SkinNet, crate::skin::SkinParams)> {
        let g = "skin/net";
        if !self.exists(g) {
            return Err(Error::MissingInput {
                file: self.path.clone(),
                msg: "/skin/net: no skin yet".into(),
            });
        }
        let k = "skin_net";
        let mut sy = BTreeMap::new();
        let nodes: Array2<f64> = self.read_checked(g, k, "nodes", &mut sy)?;
        let normals: Array2<f32> = self.read_checked(g, k, "normals", &mut sy)?;
        let springs: Array2<u32> = self.read_checked(g, k, "springs", &mut sy)?;
        let rest: Array1<f64> = self.read_checked(g, k, "rest", &mut sy)?;
        let faces: Array2<u32> = self.read_checked(g, k, "faces", &mut sy)?;
        let spacing: Array1<f64> = self.read_checked(g, k, "spacing", &mut sy)?;
        let n = nodes.nrows() as u32;
        if let Some(bad) = springs.iter().chain(faces.iter()).find(|&&i| i >= n) {
            return Err(self.err(
                format!("/{g}"),
                format!("node index {bad} out of range ({n} nodes)"),
            ));
        }
        let params: crate::skin::SkinParams = serde_json::from_str(&self.get_str(g, "parameters")?)
            .map_err(|e| self.err(format!("/{g}"), format!("parameters: {e}")))?;
        Ok((
            crate::skin::SkinNet {
                nodes: nodes.outer_iter().map(|r| [r[0], r[1], r[2]]).collect(),
                normals: normals.outer_iter().map(|r| [r[0], r[1], r[2]]).collect(),
                springs: springs.outer_iter().map(|r| [r[0], r[1]]).collect(),
                rest: rest.to_vec(),
                faces: faces.outer_iter().map(|r| [r[0], r[1], r[2]]).collect(),
                spacing: spacing.first().copied().unwrap_or(params.spacing),
            },
            params,
        ))
    }

    pub fn read_fusion(&self) -> Result<crate::fuse::Fused> {
        let g = "fusion";
        if !self.exists(g) {
            return Err(Error::MissingInput {
                file: self.path.clone(),
                msg: "/fusion: not fused yet".into(),
            });
        }
        let k = "fusion";
        let mut sy = BTreeMap::new();
        let origin: Array1<f64> = self.read_checked(g, k, "origin", &mut sy)?;
        let voxel: Array1<f64> = self.read_checked(g, k, "voxel", &mut sy)?;
        let grid: Array1<u32> = self.read_checked(g, k, "block_grid", &mut sy)?;
        let ck: Array2<i32> = self.read_checked(g, k, "coarse_keys", &mut sy)?;
        let cl: Array1<u8> = self.read_checked(g, k, "coarse_labels", &mut sy)?;
        let lk: Array2<i32> = self.read_checked(g, k, "leaf_keys", &mut sy)?;
        let ll: ndarray::Array4<u8> = self.read_checked(g, k, "leaf_labels", &mut sy)?;
        let sv: Array2<i32> = self.read_checked(g, k, "surface_voxels", &mut sy)?;
        let sp: Array2<f32> = self.read_checked(g, k, "surface_points", &mut sy)?;
        let sn: Array2<f32> = self.read_checked(g, k, "surface_normals", &mut sy)?;
        let sc: Array1<u32> = self.read_checked(g, k, "surface_counts", &mut sy)?;
        let ss: Array1<f32> = self.read_checked(g, k, "surface_spread", &mut sy)?;
        let bad = |m: String| self.err(format!("/{g}"), m);
        let label = |v: u8| {
            crate::fuse::Label::from_u8(v).ok_or_else(|| bad(format!("label {v} is not 0–3")))
        };
        let row = |a: &Array2<i32>, i: usize| [a[(i, 0)], a[(i, 1)], a[(i, 2)]];
        Ok(crate::fuse::Fused {
            origin: [origin[0], origin[1], origin[2]],
            voxel: voxel[0],
            blocks: [grid[0] as usize, grid[1] as usize, grid[2] as usize],
            coarse: (0..ck.nrows())
                .map(|i| Ok((row(&ck, i), label(cl[i])?)))
                .collect::<Result<_>>()?,
            leaves: (0..lk.nrows())
                .map(|i| {
                    (
                        row(&lk, i),
                        ll.index_axis(ndarray::Axis(0), i).iter().copied().collect(),
                    )
                })
                .collect(),
            surface: (0..sv.nrows())
                .map(|i| crate::fuse::SurfacePoint {
                    voxel: row(&sv, i),
                    point: [sp[(i, 0)], sp[(i, 1)], sp[(i, 2)]],
                    normal: [sn[(i, 0)], sn[(i, 1)], sn[(i, 2)]],
                    count: sc[i],
                    spread: ss[i],
                })
                .collect(),
        })
    }

    /// Marks a capture as a calibration capture (of the reference object).
    pub fn mark_calibration_capture(&self, station: &str, position: &str) -> Result<()> {
        self.set_str(
            &format!("captures/{station}/{position}"),
            "purpose",
            "calibration",
        )
    }

    /// Records which stage position a calibration capture was taken at (when its name is
    /// not itself a stage position) and the reference object it shows (JSON).
    pub fn set_calibration_info(
        &self,
        station: &str,
        capture: &str,
        stage_position: &str,
        reference: Option<&str>,
    ) -> Result<()> {
        let g = format!("captures/{station}/{capture}");
        self.set_str(&g, "stage_position", stage_position)?;
        if let Some(r) = reference {
            self.set_str(&g, "reference", r)?;
        }
        Ok(())
    }

    /// The stage position a capture was taken at: its `stage_position` attribute, else its
    /// name.
    pub fn stage_position_of(&self, station: &str, capture: &str) -> String {
        self.get_str(&format!("captures/{station}/{capture}"), "stage_position")
            .unwrap_or_else(|_| capture.to_string())
    }

    /// The reference object a calibration capture says it shows (JSON), if any.
    pub fn reference_of(&self, station: &str, capture: &str) -> Option<String> {
        self.get_str(&format!("captures/{station}/{capture}"), "reference")
            .ok()
    }

    /// Whether a capture is a calibration capture.
    pub fn is_calibration_capture(&self, station: &str, position: &str) -> bool {
        self.get_str(&format!("captures/{station}/{position}"), "purpose")
            .is_ok_and(|p| p == "calibration")
    }

    pub fn read_layout(&self, station: &str, position: &str) -> Result<FrameLayout> {
        let g = format!("captures/{station}/{position}");
        let l: FrameLayout = self.get_json(&g, "layout")?;
        l.check()
            .map_err(|m| self.err(&g, format!("attribute 'layout': {m}")))?;
        Ok(l)
    }

    /// The bit depth of a capture's frames (8 or 16), from its dataset's type.
    pub fn capture_bit_depth(&self, station: &str, position: &str) -> Result<u32> {
        let g = self.capture_group(station, position)?;
        let ds = self.checked(&g, "capture", "frames", &mut BTreeMap::new())?;
        Ok(if dtype_name(&ds) == "uint8" { 8 } else { 16 })
    }

    /// The group of a capture, which must exist.
    fn capture_group(&self, station: &str, position: &str) -> Result<String> {
        let g = format!("captures/{station}/{position}");
        if !self.exists(&g) {
            return Err(Error::MissingInput {
                file: self.path.clone(),
                msg: format!("/{g}: no such capture"),
            });
        }
        Ok(g)
    }

    pub fn read_capture(&self, station: &str, position: &str) -> Result<Capture> {
        let g = self.capture_group(station, position)?;
        let layout = self.read_layout(station, position)?;
        let mut sy = BTreeMap::new();
        let ds = self.checked(&g, "capture", "frames", &mut sy)?;
        let path = format!("{g}/frames");
        let u8s = dtype_name(&ds) == "uint8";
        let frames = match (self.read_streamed(&path), &ds.shape()[..]) {
            (Some(bytes), &[n, h, w]) => {
                let bytes = bytes?;
                let shape = (n, h, w);
                if u8s {
                    Frames::U8(Array3::from_shape_vec(shape, bytes).expect("plan's size"))
                } else {
                    let v = bytes
                        .chunks_exact(2)
                        .map(|b| u16::from_le_bytes([b[0], b[1]]))
                        .collect();
                    Frames::U16(Array3::from_shape_vec(shape, v).expect("plan's size"))
                }
            }
            _ if u8s => Frames::U8(ds.read::<u8, ndarray::Ix3>().map_err(self.h5(&path))?),
            _ => Frames::U16(ds.read::<u16, ndarray::Ix3>().map_err(self.h5(&path))?),
        };
        let _t: Array2<i16> = self.read_checked(&g, "capture", "frame_table", &mut sy)?;
        let cap = Capture { frames, layout };
        cap.check().map_err(|m| self.err(&path, m))?;
        Ok(cap)
    }

    // ---- decode ----

    pub fn write_decoded(
        &self,
        station: &str,
        position: &str,
        d: &Decoded,
        params: &DecodeParams,
    ) -> Result<()> {
        let g = format!("decode/{station}/{position}");
        self.fresh_group(&g, "decode")?;
        for a in &d.axes {
            let n = a.axis.name();
            self.write_array(&g, n, a.code.view(), "stripe", None)?;
            self.write_array(&g, &format!("{n}_valid"), a.valid.view(), "1", None)?;
            if let Some(f) = &a.fine {
                self.write_array(&g, &format!("{n}_fine"), f.view(), "stripe", None)?;
            }
        }
        self.write_array(&g, "lit", d.lit.view(), "1", None)?;
        self.write_array(&g, "contrast", d.contrast.view(), "DN", None)?;
        self.write_array(&g, "valid", d.valid.view(), "1", None)?;
        self.set_str(
            &g,
            "parameters",
            &serde_json::to_string(params).expect("serialises"),
        )?;
        self.set_str(&g, "input", &format!("/captures/{station}/{position}"))
    }

    pub fn read_decoded(&self, station: &str, position: &str) -> Result<Decoded> {
        let g = format!("decode/{station}/{position}");
        if !self.exists(&g) {
            return Err(Error::MissingInput {
                file: self.path.clone(),
                msg: format!("/{g}: not decoded yet"),
            });
        }
        let mut sy = BTreeMap::new();
        let k = "decode";
        let mut axes = Vec::new();
        for axis in [Axis::Column, Axis::Row] {
            let n = axis.name();
            if self.exists(&format!("{g}/{n}")) {
                axes.push(AxisCode {
                    axis,
                    code: self.read_checked(&g, k, n, &mut sy)?,
                    valid: self.read_checked(&g, k, &format!("{n}_valid"), &mut sy)?,
                    fine: if self.exists(&format!("{g}/{n}_fine")) {
                        Some(self.read_checked(&g, k, &format!("{n}_fine"), &mut sy)?)
                    } else {
                        None
                    },
                });
            }
        }
        Ok(Decoded {
            axes,
            lit: self.read_checked(&g, k, "lit", &mut sy)?,
            contrast: self.read_checked(&g, k, "contrast", &mut sy)?,
            valid: self.read_checked(&g, k, "valid", &mut sy)?,
        })
    }

    // ---- range ----

    pub fn write_range(
        &self,
        station: &str,
        position: &str,
        r: &RangeImage,
        params: &TriangulateParams,
    ) -> Result<()> {
        let g = format!("range/{station}/{position}");
        self.fresh_group(&g, "range_image")?;
        self.write_array(&g, "points", r.points.view(), "mm", None)?;
        self.write_array(&g, "valid", r.valid.view(), "1", None)?;
        if let Some(n) = &r.normals {
            self.write_array(&g, "normals", n.view(), "1", None)?;
        }
        self.set_str(&g, "frame", "world")?;
        let axes: Vec<&str> = r.axes_used.iter().map(|a| a.name()).collect();
        self.set_str(&g, "axes_used", &axes.join("+"))?;
        self.set_str(
            &g,
            "parameters",
            &serde_json::to_string(params).expect("serialises"),
        )?;
        self.set_str(&g, "input", &format!("/decode/{station}/{position}"))
    }

    pub fn read_range(&self, station: &str, position: &str) -> Result<RangeImage> {
        let g = format!("range/{station}/{position}");
        if !self.exists(&g) {
            return Err(Error::MissingInput {
                file: self.path.clone(),
                msg: format!("/{g}: not triangulated yet"),
            });
        }
        let mut sy = BTreeMap::new();
        let points: Array3<f32> = self.read_checked(&g, "range_image", "points", &mut sy)?;
        let valid: Array2<u8> = self.read_checked(&g, "range_image", "valid", &mut sy)?;
        let normals = if self.exists(&format!("{g}/normals")) {
            Some(self.read_checked(&g, "range_image", "normals", &mut sy)?)
        } else {
            None
        };
        let axes_used = self
            .get_str(&g, "axes_used")
            .unwrap_or_default()
            .split('+')
            .filter_map(|s| match s {
                "column" => Some(Axis::Column),
                "row" => Some(Axis::Row),
                _ => None,
            })
            .collect();
        Ok(RangeImage {
            points,
            valid,
            normals,
            axes_used,
        })
    }

    // ---- truth meshes ----

    /// Writes a ground-truth mesh under `/truth/<name>`.
    pub fn write_truth_mesh(
        &self,
        name: &str,
        m: &converters::TriMesh,
        source: &str,
        attribution: &str,
    ) -> Result<()> {
        let g = format!("truth/{name}");
        self.fresh_group(&g, "mesh")?;
        let v = Array2::from_shape_fn((m.points.positions.len(), 3), |(i, j)| {
            m.points.positions[i][j]
        });
        let t = Array2::from_shape_fn((m.triangles.len(), 3), |(i, j)| m.triangles[i][j]);
        self.write_array(&g, "vertices", v.view(), "mm", None)?;
        self.write_array(&g, "triangles", t.view(), "1", None)?;
        self.set_str(&g, "source", source)?;
        self.set_str(&g, "attribution", attribution)
    }

    /// Writes ground-truth joints under `/truth/joints`.
    pub fn write_truth_joints(&self, joints: &[crate::phantom::Joint]) -> Result<()> {
        let g = "truth/joints";
        self.fresh_group(g, "joints")?;
        let c = Array2::from_shape_fn((joints.len(), 3), |(i, j)| joints[i].centre[j]);
        let a = Array2::from_shape_fn((joints.len(), 3), |(i, j)| joints[i].axis[j]);
        self.write_array(g, "centres", c.view(), "mm", None)?;
        self.write_array(g, "axes", a.view(), "1", None)?;
        let names: Vec<&str> = joints.iter().map(|j| j.name.as_str()).collect();
        self.set_str(g, "names", &serde_json::to_string(&names).expect("json"))
    }

    /// Writes ground-truth landmarks (named points) under `/truth/landmarks`.
    pub fn write_truth_landmarks(&self, landmarks: &[(String, [f64; 3])]) -> Result<()> {
        let g = "truth/landmarks";
        self.fresh_group(g, "landmarks")?;
        let c = Array2::from_shape_fn((landmarks.len(), 3), |(i, j)| landmarks[i].1[j]);
        self.write_array(g, "positions", c.view(), "mm", None)?;
        let names: Vec<&str> = landmarks.iter().map(|l| l.0.as_str()).collect();
        self.set_str(g, "names", &serde_json::to_string(&names).expect("json"))
    }

    /// Writes a list of sweeps (generalized cylinders) into group `g` of `kind`.
    fn write_sweeps(
        &self,
        g: &str,
        kind: &str,
        parts: &[(&str, Option<&str>, &crate::geometry::Sweep)],
    ) -> Result<()> {
        self.fresh_group(g, kind)?;
        let names: Vec<&str> = parts.iter().map(|p| p.0).collect();
        let joints: Vec<Option<&str>> = parts.iter().map(|p| p.1).collect();
        self.set_str(g, "names", &serde_json::to_string(&names).expect("json"))?;
        self.set_str(g, "joints", &serde_json::to_string(&joints).expect("json"))?;
        let (mut control, mut coff, mut up, mut ss, mut soff, mut radii) = (
            Vec::new(),
            vec![0u32],
            Vec::new(),
            Vec::new(),
            vec![0u32],
            Vec::new(),
        );
        let m = parts
            .first()
            .map(|p| p.2.angles())
            .unwrap_or(crate::anatomy::ANGLES);
        for (_, _, s) in parts {
            control.extend_from_slice(&s.control);
            coff.push(control.len() as u32);
            up.push(s.up);
            for sec in &s.sections {
                ss.push(sec.s);
                radii.push(sec.radii.clone());
            }
            soff.push(ss.len() as u32);
        }
        let v3 = |v: &[[f64; 3]]| Array2::from_shape_fn((v.len(), 3), |(i, j)| v[i][j]);
        self.write_array(g, "control", v3(&control).view(), "mm", None)?;
        self.write_array(g, "control_offsets", Array1::from(coff).view(), "1", None)?;
        self.write_array(g, "up", v3(&up).view(), "1", None)?;
        self.write_array(g, "section_s", Array1::from(ss).view(), "mm", None)?;
        self.write_array(g, "section_offsets", Array1::from(soff).view(), "1", None)?;
        let r = Array2::from_shape_fn((radii.len(), m), |(i, j)| radii[i][j]);
        self.write_array(g, "radii", r.view(), "mm", None)
    }

    /// Reads the sweeps of group `g`: (name, joint, sweep).
    fn read_sweeps(
        &self,
        g: &str,
        kind: &str,
    ) -> Result<Vec<(String, Option<String>, crate::geometry::Sweep)>> {
        let mut sy = BTreeMap::new();
        let control: Array2<f64> = self.read_checked(g, kind, "control", &mut sy)?;
        let coff: Array1<u32> = self.read_checked(g, kind, "control_offsets", &mut sy)?;
        let up: Array2<f64> = self.read_checked(g, kind, "up", &mut sy)?;
        let ss: Array1<f64> = self.read_checked(g, kind, "section_s", &mut sy)?;
        let soff: Array1<u32> = self.read_checked(g, kind, "section_offsets", &mut sy)?;
        let radii: Array2<f64> = self.read_checked(g, kind, "radii", &mut sy)?;
        let names: Vec<String> = serde_json::from_str(&self.get_str(g, "names")?)
            .map_err(|e| self.err(format!("/{g}"), format!("names: not a JSON list: {e}")))?;
        let joints: Vec<Option<String>> = serde_json::from_str(&self.get_str(g, "joints")?)
            .map_err(|e| self.err(format!("/{g}"), format!("joints: not a JSON list: {e}")))?;
        let n = names.len();
        let ok = |o: &Array1<u32>, len: usize| {
            o.len() == n + 1
                && o[0] == 0
                && o[n] as usize == len
                && o.windows(2).into_iter().all(|w| w[0] <= w[1])
        };
        if joints.len() != n
            || up.nrows() != n
            || !ok(&coff, control.nrows())
            || !ok(&soff, ss.len())
            || radii.nrows() != ss.len()
        {
            return Err(self.err(
                format!("/{g}"),
                format!("{n} names but offsets, up, joints or radii of other lengths"),
            ));
        }
        let mut out = Vec::with_capacity(n);
        for i in 0..n {
            let c: Vec<[f64; 3]> = (coff[i] as usize..coff[i + 1] as usize)
                .map(|r| [control[(r, 0)], control[(r, 1)], control[(r, 2)]])
                .collect();
            let sections: Vec<crate::geometry::SweepSection> = (soff[i] as usize
                ..soff[i + 1] as usize)
                .map(|r| crate::geometry::SweepSection {
                    s: ss[r],
                    radii: radii.row(r).to_vec(),
                })
                .collect();
            let sw = crate::geometry::Sweep::new(c, sections, [up[(i, 0)], up[(i, 1)], up[(i, 2)]])
                .map_err(|e| self.err(format!("/{g}"), format!("{}: {e}", names[i])))?;
            out.push((names[i].clone(), joints[i].clone(), sw));
        }
        Ok(out)
    }

    /// Writes `/anatomy`: bones, muscles, joints and fat.
    pub fn write_anatomy(&self, an: &crate::anatomy::Anatomy, input: &str) -> Result<()> {
        let g = "anatomy";
        self.fresh_group(g, "anatomy")?;
        self.set_str(g, "template", &an.template)?;
        self.set_str(
            g,
            "parameters",
            &serde_json::to_string(&an.params).expect("json"),
        )?;
        self.set_str(
            g,
            "transform",
            &serde_json::to_string(&an.transform).expect("json"),
        )?;
        self.set_str(
            g,
            "missing",
            &serde_json::to_string(&an.missing).expect("json"),
        )?;
        self.set_str(g, "input", input)?;
        let bones: Vec<(&str, Option<&str>, &crate::geometry::Sweep)> = an
            .bones
            .iter()
            .map(|b| (b.name.as_str(), b.joint.as_deref(), &b.sweep))
            .collect();
        self.write_sweeps("anatomy/bones", "anatomy_bones", &bones)?;
        if let Some(m) = &an.muscle {
            self.write_sweeps(
                "anatomy/muscles",
                "anatomy_muscles",
                &[
                    (m.part.name.as_str(), m.part.joint.as_deref(), &m.part.sweep),
                    ("groove", m.part.joint.as_deref(), &m.groove),
                ],
            )?;
            let st = Array2::from_shape_fn((m.stations.len(), 2), |(i, j)| m.stations[i][j]);
            self.write_array("anatomy/muscles", "stations", st.view(), "mm", None)?;
            self.set_str(
                "anatomy/muscles",
                "gain",
                &serde_json::to_string(&m.gain).expect("json"),
            )?;
        }
        let jg = "anatomy/joints";
        self.fresh_group(jg, "anatomy_joints")?;
        let c = Array2::from_shape_fn((an.joints.len(), 3), |(i, j)| an.joints[i].centre[j]);
        let a = Array2::from_shape_fn((an.joints.len(), 3), |(i, j)| an.joints[i].axis[j]);
        self.write_array(jg, "centres", c.view(), "mm", None)?;
        self.write_array(jg, "axes", a.view(), "1", None)?;
        let names: Vec<&str> = an.joints.iter().map(|j| j.name.as_str()).collect();
        self.set_str(jg, "names", &serde_json::to_string(&names).expect("json"))?;
        let fg = "anatomy/fat";
        self.fresh_group(fg, "anatomy_fat")?;
        let parts: Vec<&str> = an.surfaces().iter().map(|s| s.0).collect();
        self.set_str(fg, "parts", &serde_json::to_string(&parts).expect("json"))?;
        self.write_array(
            fg,
            "node",
            Array1::from(an.fat.node.clone()).view(),
            "1",
            None,
        )?;
        let v = Array2::from_shape_fn((an.fat.anchor.len(), 3), |(i, j)| an.fat.anchor[i][j]);
        self.write_array(fg, "anchor", v.view(), "mm", None)?;
        self.write_array(
            fg,
            "part",
            Array1::from(an.fat.part.clone()).view(),
            "1",
            None,
        )?;
        self.write_array(
            fg,
            "rest",
            Array1::from(an.fat.rest.clone()).view(),
            "mm",
            None,
        )
    }

    /// Writes `/poses/<name>`: every step's joint angles, bone transforms, calf scales and
    /// sections (`muscles`, one posed calf per step) and skin nodes, with its solves.
    pub fn write_pose(
        &self,
        pose: &crate::deform::Pose,
        joints: &[String],
        muscles: &[crate::geometry::Sweep],
        input: &str,
    ) -> Result<()> {
        if pose.name.is_empty() || pose.name.contains('/') {
            return Err(Error::Param(format!(
                "pose name '{}': expected a name without '/'",
                pose.name
            )));
        }
        self.ensure_group("poses")?;
        self.set_str("poses", "kind", "poses")?;
        let g = format!("poses/{}", pose.name);
        let g = g.as_str();
        self.fresh_group(g, "pose")?;
        self.set_str(g, "joints", &serde_json::to_string(joints).expect("json"))?;
        self.set_str(
            g,
            "parameters",
            &serde_json::to_string(&pose.params).expect("json"),
        )?;
        self.set_str(g, "from", &pose.from)?;
        self.set_str(g, "input", input)?;
        let st = &pose.steps;
        let (ns, nj) = (st.len(), joints.len());
        let nb = st[0].bones.len();
        let nn = st[0].nodes.len();
        let ang = Array2::from_shape_fn((ns, nj), |(i, j)| st[i].angles[j]);
        self.write_array(g, "angles", ang.view(), "rad", None)?;
        let b = ndarray::Array4::from_shape_fn((ns, nb, 3, 4), |(i, k, r, c)| st[i].bones[k][r][c]);
        self.write_array(g, "bones", b.view(), "mm", None)?;
        let c = Array2::from_shape_fn((ns, 3), |(i, k)| st[i].calf[k]);
        self.write_array(g, "calf", c.view(), "1", None)?;
        let nodes = ndarray::Array3::from_shape_fn((ns, nn, 3), |(i, k, d)| st[i].nodes[k][d]);
        self.write_array(g, "nodes", nodes.view(), "mm", Some(vec![1, nn, 3]))?;
        let rep = |f: &dyn Fn(&crate::solver::Report) -> f64| -> Array1<f64> {
            st.iter()
                .map(|s| s.report.as_ref().map(f).unwrap_or(0.0))
                .collect()
        };
        let its: Array1<u32> = st
            .iter()
            .map(|s| s.report.map(|r| r.iterations as u32).unwrap_or(0))
            .collect();
        self.write_array(g, "iterations", its.view(), "1", None)?;
        self.write_array(g, "residual", rep(&|r| r.residual).view(), "1", None)?;
        self.write_array(g, "energy", rep(&|r| r.energy).view(), "N mm", None)?;
        if !muscles.is_empty() {
            if muscles.len() != ns
                || muscles.iter().any(|m| {
                    m.control.len() != muscles[0].control.len()
                        || m.sections.len() != muscles[0].sections.len()
                        || m.angles() != muscles[0].angles()
                })
            {
                return Err(Error::Param(
                    "pose: one calf of the same shape per step".into(),
                ));
            }
            let (nc, nsec, m) = (
                muscles[0].control.len(),
                muscles[0].sections.len(),
                muscles[0].angles(),
            );
            let ctl =
                ndarray::Array3::from_shape_fn((ns, nc, 3), |(i, k, d)| muscles[i].control[k][d]);
            self.write_array(g, "muscle_control", ctl.view(), "mm", None)?;
            let s = Array2::from_shape_fn((ns, nsec), |(i, k)| muscles[i].sections[k].s);
            self.write_array(g, "muscle_s", s.view(), "mm", None)?;
            let r = ndarray::Array3::from_shape_fn((ns, nsec, m), |(i, k, j)| {
                muscles[i].sections[k].radii[j]
            });
            self.write_array(g, "muscle_radii", r.view(), "mm", None)?;
            let up = Array2::from_shape_fn((ns, 3), |(i, d)| muscles[i].up[d]);
            self.write_array(g, "muscle_up", up.view(), "1", None)?;
        }
        Ok(())
    }

    /// The names of the stored poses.
    pub fn poses(&self) -> Vec<String> {
        self.children("poses")
    }

    /// Reads `/poses/<name>` (its steps; the calf's sections are rebuilt from the rest calf
    /// and the stored scales by [`crate::deform::posed_anatomy`]).
    pub fn read_pose(&self, name: &str) -> Result<crate::deform::Pose> {
        let g = format!("poses/{name}");
        let g = g.as_str();
        if !self.exists(g) {
            let have = self.poses();
            return Err(Error::MissingInput {
                file: self.path.clone(),
                msg: format!(
                    "/{g}: no such pose (have: {})",
                    if have.is_empty() {
                        "none".to_string()
                    } else {
                        have.join(", ")
                    }
                ),
            });
        }
        let k = "pose";
        let mut sy = BTreeMap::new();
        let ang: Array2<f64> = self.read_checked(g, k, "angles", &mut sy)?;
        let bones: ndarray::Array4<f64> = self.read_checked(g, k, "bones", &mut sy)?;
        let calf: Array2<f64> = self.read_checked(g, k, "calf", &mut sy)?;
        let nodes: ndarray::Array3<f64> = self.read_checked(g, k, "nodes", &mut sy)?;
        let its: Array1<u32> = self.read_checked(g, k, "iterations", &mut sy)?;
        let res: Array1<f64> = self.read_checked(g, k, "residual", &mut sy)?;
        let en: Array1<f64> = self.read_checked(g, k, "energy", &mut sy)?;
        let params: crate::deform::DeformParams =
            serde_json::from_str(&self.get_str(g, "parameters")?)
                .map_err(|e| self.err(format!("/{g}"), format!("parameters: {e}")))?;
        if let Some(bad) = nodes
            .iter()
            .chain(bones.iter())
            .chain(ang.iter())
            .find(|v| !v.is_finite())
        {
            return Err(self.err(format!("/{g}"), format!("a non-finite value ({bad})")));
        }
        let steps = (0..ang.nrows())
            .map(|i| crate::deform::Step {
                angles: ang.row(i).to_vec(),
                bones: (0..bones.shape()[1])
                    .map(|b| [0, 1, 2].map(|r| [0, 1, 2, 3].map(|c| bones[[i, b, r, c]])))
                    .collect(),
                calf: [calf[[i, 0]], calf[[i, 1]], calf[[i, 2]]],
                nodes: (0..nodes.shape()[1])
                    .map(|n| [nodes[[i, n, 0]], nodes[[i, n, 1]], nodes[[i, n, 2]]])
                    .collect(),
                report: (i > 0).then(|| crate::solver::Report {
                    method: params.method,
                    iterations: its[i] as usize,
                    residual: res[i],
                    energy: en[i],
                    converged: res[i] <= params.tol.max(params.step_tol),
                }),
            })
            .collect::<Vec<_>>();
        if steps.is_empty() {
            return Err(self.err(format!("/{g}"), "no steps".to_string()));
        }
        Ok(crate::deform::Pose {
            name: name.to_string(),
            from: self.get_str(g, "from")?,
            params,
            steps,
        })
    }

    /// Reads `/anatomy`.
    pub fn read_anatomy(&self) -> Result<crate::anatomy::Anatomy> {
        let g = "anatomy";
        if !self.exists(g) || !self.exists("anatomy/bones") {
            return Err(Error::MissingInput {
                file: self.path.clone(),
                msg: "/anatomy: not fitted yet".into(),
            });
        }
        let json = |name: &str| -> Result<serde_json::Value> {
            serde_json::from_str(&self.get_str(g, name)?)
                .map_err(|e| self.err(format!("/{g}"), format!("{name}: {e}")))
        };
        let params: crate::anatomy::FitParams = serde_json::from_value(json("parameters")?)
            .map_err(|e| self.err(format!("/{g}"), format!("parameters: {e}")))?;
        let transform: [[f64; 4]; 3] = serde_json::from_value(json("transform")?)
            .map_err(|e| self.err(format!("/{g}"), format!("transform: {e}")))?;
        let missing: Vec<String> = serde_json::from_value(json("missing")?)
            .map_err(|e| self.err(format!("/{g}"), format!("missing: {e}")))?;
        let bones = self
            .read_sweeps("anatomy/bones", "anatomy_bones")?
            .into_iter()
            .map(|(name, joint, sweep)| crate::anatomy::Part { name, joint, sweep })
            .collect();
        let muscle = if self.exists("anatomy/muscles") {
            let mg = "anatomy/muscles";
            let mut v = self.read_sweeps(mg, "anatomy_muscles")?;
            if v.len() != 2 {
                return Err(self.err(format!("/{mg}"), "expected calf and groove".to_string()));
            }
            let mut sy = BTreeMap::new();
            let st: Array2<f64> = self.read_checked(mg, "anatomy_muscles", "stations", &mut sy)?;
            let gain: [f64; 2] = serde_json::from_str(&self.get_str(mg, "gain")?)
                .map_err(|e| self.err(format!("/{mg}"), format!("gain: {e}")))?;
            let (_, _, groove) = v.pop().expect("two");
            let (name, joint, sweep) = v.pop().expect("two");
            Some(crate::anatomy::Muscle {
                part: crate::anatomy::Part { name, joint, sweep },
                stations: st.outer_iter().map(|r| [r[0], r[1]]).collect(),
                gain,
                groove,
            })
        } else {
            None
        };
        let jg = "anatomy/joints";
        let mut sy = BTreeMap::new();
        let c: Array2<f64> = self.read_checked(jg, "anatomy_joints", "centres", &mut sy)?;
        let a: Array2<f64> = self.read_checked(jg, "anatomy_joints", "axes", &mut sy)?;
        let names: Vec<String> = serde_json::from_str(&self.get_str(jg, "names")?)
            .map_err(|e| self.err(format!("/{jg}"), format!("names: {e}")))?;
        if names.len() != c.nrows() {
            return Err(self.err(
                format!("/{jg}/centres"),
                format!("{} rows for {} names", c.nrows(), names.len()),
            ));
        }
        let joints = names
            .into_iter()
            .zip(c.outer_iter().zip(a.outer_iter()))
            .map(|(name, (c, a))| crate::phantom::Joint {
                name,
                centre: [c[0], c[1], c[2]],
                axis: [a[0], a[1], a[2]],
            })
            .collect();
        let fg = "anatomy/fat";
        let mut sy = BTreeMap::new();
        let node: Array1<u32> = self.read_checked(fg, "anatomy_fat", "node", &mut sy)?;
        let anchor: Array2<f64> = self.read_checked(fg, "anatomy_fat", "anchor", &mut sy)?;
        let part: Array1<u16> = self.read_checked(fg, "anatomy_fat", "part", &mut sy)?;
        let rest: Array1<f64> = self.read_checked(fg, "anatomy_fat", "rest", &mut sy)?;
        let mut an = crate::anatomy::Anatomy {
            template: self.get_str(g, "template")?,
            bones,
            joints,
            muscle,
            fat: crate::anatomy::Fat {
                node: node.to_vec(),
                anchor: anchor.outer_iter().map(|r| [r[0], r[1], r[2]]).collect(),
                part: part.to_vec(),
                rest: rest.to_vec(),
            },
            missing,
            transform,
            params,
        };
        let nparts = an.surfaces().len();
        if let Some(bad) = an.fat.part.iter().find(|&&p| p as usize >= nparts) {
            return Err(self.err(
                format!("/{fg}/part"),
                format!("part {bad} out of range ({nparts} surfaces)"),
            ));
        }
        an.fat.node.shrink_to_fit();
        Ok(an)
    }

    /// Reads `/truth/joints` (empty when the subject has none).
    pub fn read_truth_joints(&self) -> Result<Vec<crate::phantom::Joint>> {
        let g = "truth/joints";
        if !self.exists(g) {
            return Ok(Vec::new());
        }
        let mut sy = BTreeMap::new();
        let c: Array2<f64> = self.read_checked(g, "joints", "centres", &mut sy)?;
        let a: Array2<f64> = self.read_checked(g, "joints", "axes", &mut sy)?;
        let names: Vec<String> = serde_json::from_str(&self.get_str(g, "names")?)
            .map_err(|e| self.err(format!("/{g}"), format!("names: not a JSON list: {e}")))?;
        if names.len() != c.nrows() || names.len() != a.nrows() {
            return Err(self.err(
                format!("/{g}/centres"),
                format!(
                    "{} centres and {} axes for {} names",
                    c.nrows(),
                    a.nrows(),
                    names.len()
                ),
            ));
        }
        Ok(names
            .into_iter()
            .zip(c.outer_iter().zip(a.outer_iter()))
            .map(|(name, (c, a))| crate::phantom::Joint {
                name,
                centre: [c[0], c[1], c[2]],
                axis: [a[0], a[1], a[2]],
            })
            .collect())
    }

    /// Reads `/truth/landmarks` (empty when the subject has none).
    pub fn read_truth_landmarks(&self) -> Result<Vec<(String, [f64; 3])>> {
        let g = "truth/landmarks";
        if !self.exists(g) {
            return Ok(Vec::new());
        }
        let mut sy = BTreeMap::new();
        let c: Array2<f64> = self.read_checked(g, "landmarks", "positions", &mut sy)?;
        let names: Vec<String> = serde_json::from_str(&self.get_str(g, "names")?)
            .map_err(|e| self.err(format!("/{g}"), format!("names: not a JSON list: {e}")))?;
        if names.len() != c.nrows() {
            return Err(self.err(
                format!("/{g}/positions"),
                format!("{} rows for {} names", c.nrows(), names.len()),
            ));
        }
        Ok(names
            .into_iter()
            .zip(c.outer_iter())
            .map(|(n, r)| (n, [r[0], r[1], r[2]]))
            .collect())
    }

    pub fn read_truth_mesh(&self, name: &str) -> Result<converters::TriMesh> {
        let g = format!("truth/{name}");
        if !self.exists(&g) {
            return Err(Error::MissingInput {
                file: self.path.clone(),
                msg: format!("/{g}: no such truth mesh"),
            });
        }
        let mut sy = BTreeMap::new();
        let v: Array2<f32> = self.read_checked(&g, "mesh", "vertices", &mut sy)?;
        let t: Array2<u32> = self.read_checked(&g, "mesh", "triangles", &mut sy)?;
        let n = v.nrows() as u32;
        if let Some(bad) = t.iter().find(|&&i| i >= n) {
            return Err(self.err(
                format!("/{g}/triangles"),
                format!("vertex index {bad} out of range ({n} vertices)"),
            ));
        }
        Ok(converters::TriMesh {
            points: converters::PointCloud {
                positions: v.outer_iter().map(|r| [r[0], r[1], r[2]]).collect(),
                ..Default::default()
            },
            triangles: t.outer_iter().map(|r| [r[0], r[1], r[2]]).collect(),
            cell_data: Vec::new(),
        })
    }

    // ---- inspect ----

    /// The whole tree as JSON: groups with attributes and children; datasets with
    /// dtype, shape, chunks, filters, units and attributes.
    pub fn tree(&self) -> Result<serde_json::Value> {
        self.tree_of("/")
    }

    fn attrs_json(&self, loc: &hdf5::Location) -> serde_json::Value {
        let mut m = serde_json::Map::new();
        let mut names = loc.attr_names().unwrap_or_default();
        names.sort();
        for n in names {
            if let Ok(a) = loc.attr(&n) {
                let mut v = attr_json(&a);
                // JSON-valued attributes are shown parsed
                if let serde_json::Value::String(s) = &v {
                    if s.starts_with('{') || s.starts_with('[') {
                        if let Ok(p) = serde_json::from_str::<serde_json::Value>(s) {
                            v = p;
                        }
                    }
                }
                m.insert(n, v);
            }
        }
        serde_json::Value::Object(m)
    }

    fn tree_of(&self, path: &str) -> Result<serde_json::Value> {
        let g = self.via(path).group(path).map_err(self.h5(path))?;
        let mut children = serde_json::Map::new();
        let mut names = g.member_names().map_err(self.h5(path))?;
        names.sort();
        for n in names {
            let p = if path == "/" {
                format!("/{n}")
            } else {
                format!("{path}/{n}")
            };
            if let Ok(ds) = self.via(&p).dataset(&p) {
                let filters: Vec<String> = ds.filters().iter().map(|f| format!("{f:?}")).collect();
                children.insert(
                    n,
                    serde_json::json!({
                        "type": "dataset",
                        "dtype": dtype_name(&ds),
                        "shape": ds.shape(),
                        "chunks": ds.chunk(),
                        "filters": filters,
                        "storage_bytes": ds.storage_size(),
                        "attributes": self.attrs_json(&ds),
                    }),
                );
            } else {
                children.insert(n, self.tree_of(&p)?);
            }
        }
        Ok(serde_json::json!({
            "type": "group",
            "attributes": self.attrs_json(&g),
            "children": children,
        }))
    }
}

pub(super) fn list_or_none(v: &[String]) -> String {
    if v.is_empty() {
        "none".into()
    } else {
        v.join(", ")
    }
}
