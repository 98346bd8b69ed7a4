//! Chunked HDF5 datasets compressed on every core: HDF5 runs its filters on one thread
//! under its global lock, so a large array's chunks are shuffled (HDF5's byte shuffle) and
//! deflated (a zlib stream, libdeflate) on the thread pool, in batches, and handed to
//! `H5Dwrite_chunk` in order. A reader sees an ordinary shuffle + deflate dataset.

use hdf5::types::{H5Type, TypeDescriptor};
use hdf5_metno as hdf5;
use rayon::prelude::*;

/// HDF5's shuffle filter: byte `j` of element `i` goes to `j · n + i`.
pub fn shuffled(bytes: &[u8], elem: usize) -> Vec<u8> {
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
pub fn number_bytes<T: H5Type>(v: &[T]) -> Option<&[u8]> {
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

/// Writes `bytes` (the dataset's elements of `elem` bytes, row-major) into `ds`, a
/// dataset created with chunks of `chunk_rows` rows along its first axis (the others
/// whole, `row_bytes` bytes a row) and the shuffle and deflate filters, chunk by chunk:
/// each shuffled and deflated at `level` on the pool (the last padded to a whole chunk,
/// as HDF5 stores it). Errors name the chunk.
pub fn write_deflated_chunks(
    ds: &hdf5::Dataset,
    bytes: &[u8],
    elem: usize,
    chunk_rows: usize,
    row_bytes: usize,
    level: i32,
) -> Result<(), String> {
    let full = chunk_rows * row_bytes;
    let n = bytes.len().div_ceil(full.max(1));
    let rank = ds.ndim();
    // batches bound the memory held by compressed chunks
    for batch in (0..n).collect::<Vec<_>>().chunks(8) {
        let packed: Vec<Vec<u8>> = batch
            .par_iter()
            .map(|&i| {
                let part = &bytes[i * full..((i + 1) * full).min(bytes.len())];
                // a whole chunk of bytes is deflated as it lies; others are padded to a
                // whole chunk and shuffled first
                let owned;
                let raw: &[u8] = if elem == 1 && part.len() == full {
                    part
                } else {
                    let mut padded = part.to_vec();
                    padded.resize(full, 0);
                    owned = shuffled(&padded, elem);
                    &owned
                };
                // into this thread's scratch (fresh pages for every chunk's bound were
                // half the time of a sparse label image's export), then copied out
                thread_local! {
                    static SCRATCH: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
                }
                SCRATCH.with(|s| {
                    let mut z = s.borrow_mut();
                    let mut c = libdeflater::Compressor::new(
                        libdeflater::CompressionLvl::new(level).expect("level 0-12"),
                    );
                    let bound = c.zlib_compress_bound(raw.len());
                    if z.len() < bound {
                        z.resize(bound, 0);
                    }
                    let n = c.zlib_compress(raw, &mut z[..bound]).expect("the bound is enough");
                    z[..n].to_vec()
                })
            })
            .collect();
        for (&i, c) in batch.iter().zip(&packed) {
            let mut offset = vec![0 as hdf5_metno_sys::h5::hsize_t; rank];
            offset[0] = (i * chunk_rows) as u64;
            let rc = hdf5::sync::sync(|| unsafe {
                // SAFETY: ds is an open dataset; `offset` has its rank; `c` outlives the call.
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
                return Err(format!("writing chunk {i} failed"));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Chunks written on the pool read back through HDF5's own filters bit for bit: a
    /// u16 array whose last chunk is partial, and a u8 one of whole chunks (deflated as
    /// they lie, unshuffled).
    #[test]
    fn deflated_chunks_read_back_through_hdf5() {
        let d = tempfile::tempdir().unwrap();
        let f = hdf5::File::create(d.path().join("c.h5")).unwrap();
        let (rows, cols, chunk) = (1037usize, 301usize, 128usize);
        let a: Vec<u16> = (0..rows * cols)
            .map(|i| ((i * 7919) % 65521) as u16)
            .collect();
        let ds = f
            .new_dataset::<u16>()
            .shape([rows, cols])
            .chunk([chunk, cols])
            .shuffle()
            .deflate(4)
            .create("a")
            .unwrap();
        write_deflated_chunks(&ds, number_bytes(&a).unwrap(), 2, chunk, cols * 2, 4).unwrap();
        assert_eq!(ds.read_raw::<u16>().unwrap(), a);
        let b: Vec<u8> = (0..256 * 1024).map(|i| (i % 251) as u8).collect();
        let ds = f
            .new_dataset::<u8>()
            .shape([256, 1024])
            .chunk([64, 1024])
            .shuffle()
            .deflate(4)
            .create("b")
            .unwrap();
        write_deflated_chunks(&ds, &b, 1, 64, 1024, 1).unwrap();
        assert_eq!(ds.read_raw::<u8>().unwrap(), b);
        assert!(ds.storage_size() < b.len() as u64 / 4, "compressed");
    }
}
