//! Dataset checksums at file speed.
//!
//! A dataset's checksum is `sha256:HEX` over `"{dtype};{shape:?};"` and then its values'
//! little-endian bytes in row-major order ([`super::dataset_checksum`] defines it). For
//! the datasets we write (chunked along the first axis only, shuffle and deflate, or no
//! filter, little-endian) the values are streamed from the file without HDF5: the
//! chunks' addresses come from HDF5 once, then each chunk is read with `pread`,
//! inflated and unshuffled on the thread pool, and fed to the hash in order; at most a
//! batch of chunks per dataset is in memory. HDF5 runs its filters on one thread under
//! its global lock, so its own reads cannot use the second core. Any other dataset (a
//! foreign filter, big-endian, chunks across the other axes, contiguous) is read through
//! HDF5 as before.

use super::codec::dtype_name;
use super::Archive;
use crate::error::Result;
use hdf5_metno as hdf5;
use hdf5_metno_sys as sys;
use rayon::prelude::*;
use sha2::{Digest, Sha256};
use std::path::PathBuf;

/// How one dataset's bytes can be streamed.
struct Plan {
    /// The file its chunks are in.
    file: PathBuf,
    /// The hash's header: `"{dtype};{shape:?};"`.
    head: String,
    elem: usize,
    /// Bytes of one index along the first axis.
    row_bytes: usize,
    rows: usize,
    chunk_rows: usize,
    /// The pipeline's positions of shuffle and deflate (the only filters streamed).
    shuffle: Option<u32>,
    deflate: Option<u32>,
    /// (first row, address, stored size, filter mask), by first row.
    chunks: Vec<(u64, u64, u64, u32)>,
}

/// Chunks hashed per batch (the memory held per dataset).
const BATCH: usize = 16;

fn plan(a: &Archive, path: &str) -> Option<Plan> {
    let ds = a.via(path).dataset(path).ok()?;
    a.check_size(&ds, path).ok()?;
    let shape = ds.shape();
    let chunk = ds.chunk()?;
    if shape.is_empty() || chunk.len() != shape.len() || chunk[1..] != shape[1..] {
        return None;
    }
    let dt = ds.dtype().ok()?;
    let elem = dt.size();
    let order = hdf5::sync::sync(|| unsafe { sys::h5t::H5Tget_order(dt.id()) });
    let little = matches!(
        order,
        sys::h5t::H5T_order_t::H5T_ORDER_LE | sys::h5t::H5T_order_t::H5T_ORDER_NONE
    );
    let name = dtype_name(&ds);
    let numeric = [
        "uint8", "uint16", "uint32", "uint64", "int8", "int16", "int32", "int64", "float32",
        "float64",
    ]
    .contains(&name.as_str());
    if !little || !numeric {
        return None;
    }
    let (mut shuffle, mut deflate) = (None, None);
    for (i, f) in ds.filters().iter().enumerate() {
        match f {
            hdf5::filters::Filter::Shuffle => shuffle = Some(i as u32),
            hdf5::filters::Filter::Deflate(_) => deflate = Some(i as u32),
            _ => return None,
        }
    }
    // chunk addresses are relative to the superblock, which is at 0 in files we write
    let file = PathBuf::from(ds.filename());
    let mut f = std::fs::File::open(&file).ok()?;
    if super::guard::superblock(&mut f).ok()? != Some(0) {
        return None;
    }
    let mut chunks = Vec::new();
    ds.chunks_visit(|c| {
        chunks.push((c.offset[0], c.addr, c.size, c.filter_mask));
        0
    })
    .ok()?;
    chunks.sort_unstable();
    let chunk_rows = chunk[0].max(1);
    let rows = shape[0];
    // every chunk present, one per block of rows (an unwritten chunk reads as fill values)
    let expected = rows.div_ceil(chunk_rows);
    if chunks.len() != expected
        || chunks
            .iter()
            .enumerate()
            .any(|(i, c)| c.0 != (i * chunk_rows) as u64)
    {
        return None;
    }
    let row_bytes = shape[1..].iter().product::<usize>() * elem;
    Some(Plan {
        file,
        head: format!("{name};{shape:?};"),
        elem,
        row_bytes,
        rows,
        chunk_rows,
        shuffle,
        deflate,
        chunks,
    })
}

/// One chunk's values as stored before the filters (the chunk's full extent).
fn unfilter(
    p: &Plan,
    f: &std::fs::File,
    c: &(u64, u64, u64, u32),
) -> std::result::Result<Vec<u8>, String> {
    use std::os::unix::fs::FileExt;
    let full = p.chunk_rows * p.row_bytes;
    let mut raw = vec![0u8; c.2 as usize];
    f.read_exact_at(&mut raw, c.1)
        .map_err(|e| format!("reading a chunk at byte {}: {e}", c.1))?;
    let applied = |pos: Option<u32>| pos.is_some_and(|i| c.3 & (1 << i) == 0);
    if applied(p.deflate) {
        // libdeflate: one call into a buffer of the chunk's size (about twice zlib's speed
        // on whole buffers); more than that size is an error
        let mut out = vec![0u8; full];
        let n = libdeflater::Decompressor::new()
            .zlib_decompress(&raw, &mut out)
            .map_err(|e| format!("inflating a chunk at byte {}: {e:?}", c.1))?;
        out.truncate(n);
        raw = out;
    }
    if raw.len() != full {
        return Err(format!(
            "a chunk at byte {} holds {} bytes, expected {full}",
            c.1,
            raw.len()
        ));
    }
    if applied(p.shuffle) && p.elem > 1 {
        let n = full / p.elem;
        let mut out = vec![0u8; full];
        match p.elem {
            2 => unshuffle::<2>(&raw, &mut out),
            4 => unshuffle::<4>(&raw, &mut out),
            8 => unshuffle::<8>(&raw, &mut out),
            e => {
                for (j, plane) in raw.chunks_exact(n).enumerate() {
                    for (o, &b) in out[j..].iter_mut().step_by(e).zip(plane) {
                        *o = b;
                    }
                }
            }
        }
        raw = out;
    }
    Ok(raw)
}

/// Undoes HDF5's shuffle of `E`-byte elements: element i's byte j is at `j·n + i`.
fn unshuffle<const E: usize>(raw: &[u8], out: &mut [u8]) {
    let n = raw.len() / E;
    let planes: [&[u8]; E] = std::array::from_fn(|j| &raw[j * n..(j + 1) * n]);
    for (i, o) in out.chunks_exact_mut(E).enumerate() {
        for j in 0..E {
            o[j] = planes[j][i];
        }
    }
}

fn stream(p: &Plan) -> std::result::Result<String, String> {
    let f = std::fs::File::open(&p.file).map_err(|e| format!("{}: {e}", p.file.display()))?;
    let mut h = Sha256::new();
    h.update(p.head.as_bytes());
    for batch in p.chunks.chunks(BATCH) {
        let parts: Vec<std::result::Result<Vec<u8>, String>> =
            batch.par_iter().map(|c| unfilter(p, &f, c)).collect();
        for (c, part) in batch.iter().zip(parts) {
            let part = part?;
            let rows = (p.rows - c.0 as usize).min(p.chunk_rows);
            h.update(&part[..rows * p.row_bytes]);
        }
    }
    Ok(format!("sha256:{}", super::sidecar::hex(&h.finalize())))
}

/// A dataset's values, little-endian, row-major, its chunks read and inflated in parallel.
fn read_all(p: &Plan) -> std::result::Result<Vec<u8>, String> {
    let f = std::fs::File::open(&p.file).map_err(|e| format!("{}: {e}", p.file.display()))?;
    let mut out = vec![0u8; p.rows * p.row_bytes];
    out.par_chunks_mut(p.chunk_rows * p.row_bytes)
        .zip(p.chunks.par_iter())
        .try_for_each(|(o, c)| {
            let part = unfilter(p, &f, c)?;
            o.copy_from_slice(&part[..o.len()]);
            Ok::<(), String>(())
        })?;
    Ok(out)
}

/// The output checksums of `records`, by path (`/…`).
pub(crate) fn outputs_of(records: &[super::Record]) -> std::collections::BTreeMap<String, String> {
    records
        .iter()
        .flat_map(|r| r.outputs.iter().map(|(p, s)| (p.clone(), s.clone())))
        .collect()
}

impl Archive {
    /// The values of the dataset at `path` as little-endian bytes in row-major order,
    /// read without HDF5 and in parallel as the checksums are (`None` for a dataset not
    /// stored so: read it through HDF5). HDF5 inflates on one thread under its global
    /// lock; a capture's stack of frames is most of what the stages read.
    pub(crate) fn read_streamed(&self, path: &str) -> Option<Result<Vec<u8>>> {
        let path = path.trim_start_matches('/');
        let p = plan(self, path)?;
        Some(read_all(&p).map_err(|m| self.err(path, m)))
    }

    /// Whether `path` lies in a committed sidecar (not one this commit writes) whose bytes
    /// were hashed when the archive was opened.
    pub(crate) fn in_hashed_sidecar(&self, path: &str) -> bool {
        let path = path.trim_start_matches('/');
        self.sidecars_hashed
            && super::sidecar::unit_of(path).is_some_and(|u| self.is_external(&u))
            && self.own_sidecar(path).is_none()
    }

    /// Every recorded output's checksum, by path (`/…`), as its record gives it.
    pub(crate) fn recorded_outputs(&self) -> std::collections::BTreeMap<String, String> {
        outputs_of(&self.records())
    }

    /// The checksums of `paths` as stored now. A dataset in a committed sidecar whose bytes
    /// were hashed at open ([`Archive::in_hashed_sidecar`]) has the checksum its writer
    /// recorded (`recorded`, from [`Archive::recorded_outputs`]): the sidecar is the file
    /// that record's commit wrote, byte for byte, and no later commit writes into it. The
    /// others are computed, together (the streamed reads flush this commit's files first:
    /// [`Archive::check_size`]).
    pub(crate) fn current_checksums(
        &self,
        paths: &[String],
        recorded: &std::collections::BTreeMap<String, String>,
    ) -> Vec<Result<String>> {
        let written = self.written_sums.lock().expect("not poisoned").clone();
        let known: Vec<Option<String>> = paths
            .iter()
            .map(|p| {
                let key = format!("/{}", p.trim_start_matches('/'));
                written.get(&key).cloned().or_else(|| {
                    recorded
                        .get(&key)
                        .filter(|_| self.in_hashed_sidecar(p))
                        .cloned()
                })
            })
            .collect();
        let todo: Vec<String> = paths
            .iter()
            .zip(&known)
            .filter(|(_, k)| k.is_none())
            .map(|(p, _)| p.clone())
            .collect();
        let mut computed = self.checksums(&todo).into_iter();
        known
            .into_iter()
            .map(|k| match k {
                Some(s) => Ok(s),
                None => computed.next().expect("one a path computed"),
            })
            .collect()
    }

    /// The checksums of `paths` (each as [`super::dataset_checksum`] gives it, or its
    /// error), the streamable ones in parallel.
    pub(crate) fn checksums(&self, paths: &[String]) -> Vec<Result<String>> {
        let plans: Vec<Option<Plan>> = paths
            .iter()
            .map(|p| plan(self, p.trim_start_matches('/')))
            .collect();
        let fast: Vec<Option<std::result::Result<String, String>>> =
            plans.par_iter().map(|p| p.as_ref().map(stream)).collect();
        paths
            .iter()
            .zip(fast)
            .map(|(path, f)| {
                let path = path.trim_start_matches('/');
                match f {
                    Some(Ok(s)) => Ok(s),
                    Some(Err(m)) => Err(self.err(path, m)),
                    None => super::dataset_checksum(self, path),
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::unshuffle;
    use converters::h5chunks::shuffled;

    /// Undoing the shuffle gives back the elements, for every element size we store.
    #[test]
    fn unshuffle_inverts_the_shuffle() {
        let bytes: Vec<u8> = (0..8 * 1000u32)
            .map(|i| ((i * 2_654_435_761) >> 13) as u8)
            .collect();
        for e in [2usize, 4, 8] {
            let s = shuffled(&bytes, e);
            assert_ne!(s, bytes);
            let mut back = vec![0u8; bytes.len()];
            match e {
                2 => unshuffle::<2>(&s, &mut back),
                4 => unshuffle::<4>(&s, &mut back),
                _ => unshuffle::<8>(&s, &mut back),
            }
            assert_eq!(back, bytes, "element size {e}");
        }
    }
}
