//! Checks on a file's raw bytes before HDF5 parses it, for corruptions that the HDF5 C
//! library (2.2, bundled) does not survive. Each guard mirrors the library's own parse
//! closely enough to refuse exactly what would hang or crash it, and nothing a valid file
//! holds.
//!
//! * **Global heap collections** (`GCOL`, where variable-length strings live: every
//!   `units` attribute and provenance record of ours). HDF5 decodes a collection's objects
//!   in a loop that advances by each object's stored size; a free-space object (index 0)
//!   claiming size 0 does not advance it, and the process spins forever on the first
//!   string read (found by fuzz/fuzz_targets/archive.rs; regression test in
//!   tests/bad_input.rs). The guard finds every collection signature in the file and
//!   walks its objects as `H5HG__cache_heap_deserialize` does.

use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

/// The first bytes of every HDF5 file (at offset 0, 512, 1024, … with a user block).
const HDF5_SIGNATURE: &[u8; 8] = b"\x89HDF\r\n\x1a\n";

/// A global heap collection's signature.
const GCOL: &[u8; 4] = b"GCOL";

/// Where the superblock is (the first signature at 0, 512, 1024, 2048, …), if anywhere.
pub(crate) fn superblock(f: &mut std::fs::File) -> std::io::Result<Option<u64>> {
    let len = f.metadata()?.len();
    let mut off = 0u64;
    let mut buf = [0u8; 8];
    while off + 8 <= len {
        f.seek(SeekFrom::Start(off))?;
        f.read_exact(&mut buf)?;
        if &buf == HDF5_SIGNATURE {
            return Ok(Some(off));
        }
        off = if off == 0 { 512 } else { off * 2 };
    }
    Ok(None)
}

/// The superblock's "size of lengths" (bytes of a stored length: 2, 4, 8, 16 or 32), or
/// `None` if the superblock is not one HDF5 would open.
fn length_size(f: &mut std::fs::File, at: u64) -> std::io::Result<Option<usize>> {
    let mut sb = [0u8; 16];
    f.seek(SeekFrom::Start(at))?;
    if f.read(&mut sb)? < 16 {
        return Ok(None);
    }
    let size = match sb[8] {
        0 | 1 => sb[14],
        2..=4 => sb[10],
        _ => return Ok(None),
    };
    Ok(matches!(size, 2 | 4 | 8 | 16 | 32).then_some(size as usize))
}

fn align8(x: u64) -> u64 {
    x.div_ceil(8).saturating_mul(8)
}

/// Walks the objects of the collection whose bytes start `c` (its signature first, as
/// many of its bytes as the file holds) as HDF5 does; `Err` names the object that would
/// stop the walk from advancing.
fn walk_collection(c: &[u8], ls: usize) -> Result<(), String> {
    if c.len() < 16 || c[4] != 1 {
        return Ok(()); // not a collection HDF5 would accept (version 1 only)
    }
    // the collection's header (signature, version, reserved, size) and each object's
    // (index, references, reserved, size) are both 8 bytes plus a length, padded to 8
    let objhdr = align8(8 + ls as u64);
    let Some(size) = read_length(c, 8, ls) else {
        return Ok(());
    };
    // HDF5 reads `size` bytes; a collection past the end of the file fails to load
    if size > c.len() as u64 || size < objhdr {
        return Ok(());
    }
    let mut p = objhdr;
    while p < size {
        if p + objhdr > size {
            return Ok(()); // the tail is free space
        }
        let q = p as usize;
        let idx = u16::from_le_bytes([c[q], c[q + 1]]);
        let Some(obj) = read_length(c, q + 8, ls) else {
            return Ok(());
        };
        let need = if idx > 0 {
            objhdr.saturating_add(align8(obj))
        } else {
            obj
        };
        if need == 0 {
            return Err(format!(
                "its object at byte {p} of the collection is free space of size 0, which the HDF5 library loops on forever"
            ));
        }
        if p.saturating_add(need) > size {
            return Ok(()); // HDF5 stops with an overflow error
        }
        p += need;
    }
    Ok(())
}

fn read_length(c: &[u8], at: usize, ls: usize) -> Option<u64> {
    let b = c.get(at..at + ls)?;
    let mut v = 0u64;
    for (i, &x) in b.iter().enumerate() {
        if i >= 8 {
            if x != 0 {
                return Some(u64::MAX);
            }
        } else {
            v |= (x as u64) << (8 * i);
        }
    }
    Some(v)
}

/// Refuses a file holding a global heap collection that HDF5 would hang on; the error
/// says where. Reads the whole file once (0.3–0.6 s per GB from the page cache here).
pub(crate) fn check_global_heaps(path: &Path) -> Result<(), String> {
    let io = |e: std::io::Error| format!("cannot read: {e}");
    let mut f = std::fs::File::open(path).map_err(io)?;
    let Some(sb) = superblock(&mut f).map_err(io)? else {
        return Ok(());
    };
    let Some(ls) = length_size(&mut f, sb).map_err(io)? else {
        return Ok(());
    };
    let len = f.metadata().map_err(io)?.len();
    let finder = memchr::memmem::Finder::new(GCOL);
    const BLOCK: usize = 8 << 20;
    let mut buf = vec![0u8; BLOCK + 3];
    let mut carry = 0usize; // bytes kept from the previous block (a split signature)
    let mut base = 0u64; // file offset of buf[0]
    let mut reader = std::fs::File::open(path).map_err(io)?;
    let mut hits = Vec::new();
    loop {
        let mut got = carry;
        while got < buf.len() {
            let n = reader.read(&mut buf[got..]).map_err(io)?;
            if n == 0 {
                break;
            }
            got += n;
        }
        hits.extend(finder.find_iter(&buf[..got]).map(|i| base + i as u64));
        if got < buf.len() {
            break;
        }
        // keep the last 3 bytes: a signature may straddle the blocks
        buf.copy_within(got - 3..got, 0);
        carry = 3;
        base += (got - 3) as u64;
    }
    hits.dedup();
    // the bytes walked, bounded: valid files hold a few collections of 4 kB and up, one
    // per batch of strings; a file made of overlapping signatures would make this
    // quadratic
    let budget = len.saturating_mul(4).saturating_add(64 << 20);
    let mut walked = 0u64;
    let mut c = Vec::new();
    for at in hits {
        let mut head = [0u8; 48];
        f.seek(SeekFrom::Start(at)).map_err(io)?;
        let n = f.read(&mut head).map_err(io)?;
        if n < 16 || head[4] != 1 {
            continue;
        }
        let size = read_length(&head[..n], 8, ls).unwrap_or(0);
        if size > len - at || size < 16 {
            continue; // HDF5 cannot load it: an error, not a hang
        }
        walked += size;
        if walked > budget {
            return Err(format!(
                "global heap collection signatures overlap through the file (the one at byte {at} among them); not a file HDF5 wrote"
            ));
        }
        c.resize(size as usize, 0);
        f.seek(SeekFrom::Start(at)).map_err(io)?;
        f.read_exact(&mut c).map_err(io)?;
        walk_collection(&c, ls)
            .map_err(|e| format!("global heap collection at byte {at} is corrupt: {e}"))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn collection(objects: &[(u16, u64)], size: u64) -> Vec<u8> {
        let mut c = vec![0u8; size as usize];
        c[..4].copy_from_slice(GCOL);
        c[4] = 1;
        c[8..16].copy_from_slice(&size.to_le_bytes());
        let mut p = 16usize;
        for &(idx, obj) in objects {
            c[p..p + 2].copy_from_slice(&idx.to_le_bytes());
            c[p + 8..p + 16].copy_from_slice(&obj.to_le_bytes());
            p += if idx > 0 {
                16 + align8(obj) as usize
            } else {
                obj as usize
            };
        }
        c
    }

    #[test]
    fn a_valid_collection_walks_and_a_zero_free_space_object_is_refused() {
        // two strings, then the free space to the end, as HDF5 writes them
        let ok = collection(&[(1, 9), (2, 30), (0, 4096 - 16 - 32 - 48)], 4096);
        assert_eq!(walk_collection(&ok, 8), Ok(()));
        // exactly full: no free-space object
        let full = collection(&[(1, 4096 - 32)], 4096);
        assert_eq!(walk_collection(&full, 8), Ok(()));
        // the fuzzer's finding: a string, then free space claiming 0 bytes
        let bad = collection(&[(1, 9), (0, 0)], 4096);
        let e = walk_collection(&bad, 8).unwrap_err();
        assert!(e.contains("byte 48") && e.contains("size 0"), "{e}");
        // an overflowing object is HDF5's own error, not ours
        let over = collection(&[(1, 1 << 40)], 4096);
        assert_eq!(walk_collection(&over, 8), Ok(()));
    }
}
