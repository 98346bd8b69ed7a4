//! The codec: attribute and dataset helpers every artifact reads and writes through (units,
//! dtypes and shapes from the schema; chunking, the prefiltered deflate of large arrays).

use super::Archive;
use crate::error::{Error, Result};
use crate::schema::{DatasetSpec, Dim, Schema};
use hdf5::types::{FloatSize, IntSize, TypeDescriptor, VarLenAscii, VarLenUnicode};
use hdf5::H5Type;
use hdf5_metno as hdf5;
use ndarray::{Array, ArrayView, Dimension};
use std::collections::BTreeMap;
use std::str::FromStr;

/// gzip level of every chunked dataset (capture frames and large arrays).
pub(crate) const GZIP_LEVEL: u8 = 4;
/// The level of the chunks this crate compresses itself ([`Archive::write_prefiltered`],
/// libdeflate): its level 1 on the simulator's noisy frames is within a few per cent of
/// level 4's size at twice its speed.
const PREFILTERED_LEVEL: i32 = 1;

pub(crate) use converters::h5chunks::number_bytes;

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

pub(crate) fn join(group: &str, name: &str) -> String {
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

    pub(crate) fn ensure_group(&self, group: &str) -> Result<hdf5::Group> {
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
    pub(crate) fn fresh_group(&self, group: &str, kind: &str) -> Result<hdf5::Group> {
        // a sidecar group gets a new, empty sidecar (the old one is left as it was)
        self.before_write(group, true)?;
        self.forget_sums(group);
        if self.exists(group) && !self.is_external(group) {
            self.file.unlink(group).map_err(self.h5(group))?;
        }
        let g = self.ensure_group(group)?;
        self.set_str(group, "kind", kind)?;
        Ok(g)
    }

    /// Writes a numeric dataset with the `units` the schema gives it (every dataset an
    /// artifact writes is in the schema: a test writes them all and validates); large ones
    /// chunked, gzip + shuffle.
    pub(crate) fn write_array<T: H5Type + Clone, D: Dimension>(
        &self,
        group: &str,
        name: &str,
        arr: ArrayView<T, D>,
        chunk: Option<Vec<usize>>,
    ) -> Result<()> {
        let units = &Schema::get()
            .dataset_at(group, name)
            .unwrap_or_else(|| panic!("the schema has no dataset {name} in a group at /{group}"))
            .units;
        let g = self.ensure_group(group)?;
        let path = join(group, name);
        self.forget_sums(&path);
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

    /// Refuses (as a missing input, `/GROUP: WHY`) a group that does not exist.
    pub(crate) fn require(&self, group: &str, why: impl FnOnce() -> String) -> Result<()> {
        if self.exists(group) {
            return Ok(());
        }
        Err(Error::MissingInput {
            file: self.path.clone(),
            msg: format!("/{group}: {}", why()),
        })
    }

    /// The `names` attribute of `group` (a JSON list), one per row of its dataset `rows_of`
    /// (which has `rows` rows).
    pub(crate) fn read_names(
        &self,
        group: &str,
        rows_of: &str,
        rows: usize,
    ) -> Result<Vec<String>> {
        let names: Vec<String> = serde_json::from_str(&self.get_str(group, "names")?)
            .map_err(|e| self.err(format!("/{group}"), format!("names: not a JSON list: {e}")))?;
        if names.len() != rows {
            return Err(self.err(
                format!("/{group}/{rows_of}"),
                format!("{rows} rows for {} names", names.len()),
            ));
        }
        Ok(names)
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

    /// Writes the values `bytes` (little-endian, row-major, elements of `elem` bytes) of
    /// the chunked dataset `ds` (gzip + shuffle, chunks of `chunk_rows` rows of `row_bytes`
    /// along the first axis, whole along the others), compressing the chunks in parallel
    /// and handing them to HDF5 pre-filtered (H5Dwrite_chunk): HDF5 runs its own filters
    /// on one thread. The file is the same as HDF5's filter pipeline writes (an edge
    /// chunk padded with zeros, as HDF5 pads it with the fill value).
    pub(crate) fn write_prefiltered(
        &self,
        ds: &hdf5::Dataset,
        path: &str,
        bytes: &[u8],
        elem: usize,
        chunk_rows: usize,
        row_bytes: usize,
    ) -> Result<()> {
        converters::h5chunks::write_deflated_chunks(
            ds,
            bytes,
            elem,
            chunk_rows,
            row_bytes,
            PREFILTERED_LEVEL,
        )
        .map_err(|m| self.err(path, m))?;
        // the checksum of what was just written, from the bytes in hand (as
        // `dataset_checksum` defines it: dtype, shape, then the little-endian values, which
        // `bytes` are on the little-endian hosts `number_bytes` admits)
        let mut h = <sha2::Sha256 as sha2::Digest>::new();
        sha2::Digest::update(
            &mut h,
            format!("{};{:?};", dtype_name(ds), ds.shape()).as_bytes(),
        );
        sha2::Digest::update(&mut h, bytes);
        let sum = format!("sha256:{}", super::sidecar::hex(&sha2::Digest::finalize(h)));
        self.written_sums
            .lock()
            .expect("not poisoned")
            .insert(format!("/{}", path.trim_start_matches('/')), sum);
        Ok(())
    }

    /// Forgets the written checksums ([`Archive::written_sums`]) of `path` and everything
    /// under it: the dataset or group is being replaced.
    pub(crate) fn forget_sums(&self, path: &str) {
        let key = format!("/{}", path.trim_matches('/'));
        let inside = format!("{key}/");
        self.written_sums
            .lock()
            .expect("not poisoned")
            .retain(|k, _| *k != key && !k.starts_with(&inside));
    }
}

pub(crate) fn list_or_none(v: &[String]) -> String {
    if v.is_empty() {
        "none".into()
    } else {
        v.join(", ")
    }
}
