//! Sidecars: the bulky, write-once groups of an archive in files of their own.
//!
//! Every `{station}/{position}` group under `/captures`, `/decode` and `/range` (the
//! schema's groups marked `sidecar`: image stacks and per-pixel maps, 95 % of a subject's bytes) is written
//! to a file of its own in the folder `NAME.d/` beside the archive `NAME` and joined to the
//! archive by an HDF5 external link at its usual path. h5py, HDFView and ParaView follow
//! such links, so the subject still opens as one file. A stage's commit
//! ([`super::Archive::modify`]) copies only the root file (metadata, provenance and the
//! small groups) and writes sidecars only for the groups it writes, so its cost follows
//! what it writes, not the size of the subject.
//!
//! A sidecar is never changed once its commit is done: a stage that rewrites a group
//! writes a new sidecar (one that only adds an attribute copies the old one first), and
//! the root's rename is the single atomic step that makes the new sidecars part of the
//! archive. A kill before it leaves the archive as it was, with unreferenced files in
//! `NAME.d/` that the next commit removes.
//!
//! The root file lists its sidecars in the root attribute `sidecars` (JSON: file name →
//! object, SHA-256 of the file's bytes, size). Opening an archive checks every external
//! link before HDF5 may follow one ([`check`]): it must point into the subject's own
//! folder (no absolute path, no `..`, no other folder), at a file the manifest lists, and
//! that file's bytes must hash to the listed checksum. Hashing is remembered per file (its
//! inode, size and change times) in `NAME.d/.verified`, so that opening an archive does
//! not re-read gigabytes each time; a file that was changed in any way (its change time
//! moves, and no user can set it back) is hashed again. `verify` always re-hashes.

use super::{h5, Archive};
use crate::error::{Error, Result};
use hdf5_metno as hdf5;
use hdf5_metno_sys as sys;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::ffi::{c_char, c_void, CStr, CString};
use std::path::{Path, PathBuf};

/// The root attribute that lists the sidecars.
pub(crate) const MANIFEST: &str = "sidecars";

/// The remembered checks, in the sidecar folder.
const VERIFIED: &str = ".verified";

/// The name of an archive's sidecar folder (`NAME.d`).
pub fn folder_name(archive: &Path) -> String {
    let name = archive
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    format!("{name}.d")
}

/// An archive's sidecar folder.
pub fn folder(archive: &Path) -> PathBuf {
    archive.with_file_name(folder_name(archive))
}

/// The sidecar group (e.g. `captures/S/P`) at or above `object`, if it is inside one:
/// the schema's groups marked `sidecar`.
pub fn unit_of(object: &str) -> Option<String> {
    crate::schema::Schema::get().sidecar_group(object)
}

/// One sidecar as the root's manifest lists it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Entry {
    /// The group it holds, e.g. `/captures/station0/pos0`.
    pub object: String,
    /// SHA-256 of the file's bytes (hex).
    pub sha256: String,
    pub bytes: u64,
}

/// File name (inside the folder) → entry.
pub type Manifest = BTreeMap<String, Entry>;

/// An external link found in a file: where it is, the file and object it names.
#[derive(Debug, Clone)]
pub struct ExternalLink {
    pub path: String,
    pub file: String,
    pub object: String,
}

struct Visit {
    links: Vec<ExternalLink>,
    error: Option<String>,
}

extern "C" fn visit_cb(
    group: sys::h5i::hid_t,
    name: *const c_char,
    info: *const sys::h5l::H5L_info2_t,
    data: *mut c_void,
) -> sys::h5::herr_t {
    // SAFETY: HDF5 passes the `Visit` given to H5Lvisit2, a valid name and info.
    let v = unsafe { &mut *(data as *mut Visit) };
    let mut info = unsafe { *info };
    if info.type_ != sys::h5l::H5L_type_t::H5L_TYPE_EXTERNAL {
        return 0;
    }
    let path = unsafe { CStr::from_ptr(name) }
        .to_string_lossy()
        .into_owned();
    let size = unsafe { *info.u.val_size() };
    if size > 1 << 16 {
        v.error = Some(format!("external link /{path} has a value of {size} bytes"));
        return -1;
    }
    let mut buf = vec![0u8; size.max(1)];
    // SAFETY: `buf` holds `size` bytes; `name` is relative to `group`, as HDF5 gave it.
    let rc = unsafe {
        sys::h5l::H5Lget_val(
            group,
            name,
            buf.as_mut_ptr().cast(),
            size,
            sys::h5p::H5P_DEFAULT,
        )
    };
    let (mut file, mut object): (*const c_char, *const c_char) =
        (std::ptr::null(), std::ptr::null());
    let mut flags = 0u32;
    let ok = rc >= 0
        && unsafe {
            sys::h5l::H5Lunpack_elink_val(
                buf.as_ptr().cast(),
                size,
                &mut flags,
                &mut file,
                &mut object,
            )
        } >= 0
        && !file.is_null()
        && !object.is_null();
    if !ok {
        v.error = Some(format!("external link /{path} cannot be read"));
        return -1;
    }
    // SAFETY: both point into `buf`, NUL-terminated as H5Lunpack_elink_val checked.
    let (file, object) = unsafe {
        (
            CStr::from_ptr(file).to_string_lossy().into_owned(),
            CStr::from_ptr(object).to_string_lossy().into_owned(),
        )
    };
    v.links.push(ExternalLink {
        path: format!("/{path}"),
        file,
        object,
    });
    0
}

/// Every external link in `file`, found without following any (HDF5's link visit walks
/// hard links only, each group once).
pub fn external_links(file: &hdf5::File) -> std::result::Result<Vec<ExternalLink>, String> {
    let mut v = Visit {
        links: Vec::new(),
        error: None,
    };
    let dot = CString::new(".").expect("no NUL");
    let rc = hdf5::sync::sync(|| unsafe {
        // SAFETY: the file is open; the callback gets `v` back and only for this call.
        sys::h5l::H5Lvisit_by_name2(
            file.id(),
            dot.as_ptr(),
            sys::h5::H5_index_t::H5_INDEX_NAME,
            sys::h5::H5_iter_order_t::H5_ITER_NATIVE,
            Some(visit_cb),
            (&mut v as *mut Visit).cast(),
            sys::h5p::H5P_DEFAULT,
        )
    });
    if let Some(e) = v.error {
        return Err(e);
    }
    if rc < 0 {
        return Err("its links cannot be listed".into());
    }
    Ok(v.links)
}

/// Whether `leaf` is a name we give sidecars: letters, digits, `-`, `_`, `.`, ending in
/// `.h5`, not hidden.
fn plain_leaf(leaf: &str) -> bool {
    !leaf.is_empty()
        && !leaf.starts_with('.')
        && leaf.ends_with(".h5")
        && leaf
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_' || b == b'.')
}

/// The root's manifest (empty when it has none).
pub(crate) fn read_manifest(a: &Archive) -> Result<Manifest> {
    if a.file
        .attr_names()
        .map(|n| n.iter().any(|x| x == MANIFEST))
        .unwrap_or(false)
    {
        a.get_json("/", MANIFEST)
    } else {
        Ok(Manifest::new())
    }
}

/// How far [`check`] goes with the sidecar files themselves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Files {
    /// Hash a file again only when it changed since it was last hashed; a mismatch is an
    /// error (every command but `verify`).
    Cached,
    /// Only that each file is there, a regular file (`verify` opening: it hashes next).
    Present,
    /// Hash every file again; mismatches are returned, not errors, once the file's own
    /// guards pass (`verify`, which then names the datasets that changed).
    Rehash,
}

/// Checks every external link of the archive `a` (opened at its user's path, which names
/// the sidecar folder) before anything follows one: inside the subject's folder, listed
/// in the manifest at its own place, the file there with the listed size and, as `files`
/// says, the listed checksum. Returns the manifest's entries that the links use and
/// (with [`Files::Rehash`]) the sidecars whose bytes differ, as (object, why).
pub(crate) fn check(a: &Archive, files: Files) -> Result<(Manifest, Vec<(String, String)>)> {
    let links = external_links(&a.file).map_err(|m| a.err("/", m))?;
    if links.is_empty() {
        return Ok((Manifest::new(), Vec::new()));
    }
    let manifest = read_manifest(a)?;
    let folder_name = folder_name(&a.path);
    let mut used = Manifest::new();
    for l in &links {
        let leaf = l
            .file
            .strip_prefix(&format!("{folder_name}/"))
            .filter(|leaf| plain_leaf(leaf));
        let Some(leaf) = leaf else {
            // an archive renamed without its folder links the folder of its old name
            let renamed = l
                .file
                .split_once(".d/")
                .filter(|(dir, leaf)| !dir.contains('/') && plain_leaf(leaf) && !dir.starts_with('.'))
                .map(|(dir, _)| format!(" (it links the sidecars of an archive named {dir}: renamed or copied without them?)"))
                .unwrap_or_default();
            return Err(a.err(
                &l.path,
                format!(
                    "external link to '{}' refused: only files inside the subject's folder {folder_name}/ are followed (no absolute path, no '..', no other folder){renamed}",
                    l.file
                ),
            ));
        };
        let Some(e) = manifest.get(leaf) else {
            return Err(a.err(
                &l.path,
                format!("external link to '{}' refused: the file is not in the archive's list of sidecars", l.file),
            ));
        };
        if e.object != l.object || e.object != l.path {
            return Err(a.err(
                &l.path,
                format!(
                    "external link to {}:{} refused: the list of sidecars says that file holds {}",
                    l.file, l.object, e.object
                ),
            ));
        }
        used.insert(leaf.to_string(), e.clone());
    }
    let dir = folder(&a.path);
    let mut cache = read_cache(&dir);
    let mut changed = false;
    let mut differ = Vec::new();
    // the guards of every file first, then the files to hash, hashed side by side
    let mut todo = Vec::new();
    for (leaf, e) in &used {
        let p = dir.join(leaf);
        let stamp = match stamp_of(&p) {
            Ok(s) => s,
            Err(m) => return Err(a.err(&e.object, format!("sidecar {}: {m}", p.display()))),
        };
        let size = (stamp.bytes != e.bytes).then(|| {
            format!(
                "sidecar {} is {} bytes, the archive recorded {} (tampered, damaged or cut short)",
                p.display(),
                stamp.bytes,
                e.bytes
            )
        });
        match (files, size) {
            (Files::Present, _) => continue,
            (Files::Cached, Some(m)) => return Err(tampered(a, e, m)),
            _ => {}
        }
        if files == Files::Cached
            && cache
                .get(leaf)
                .is_some_and(|c| c.stamp == stamp && c.sha256 == e.sha256)
        {
            continue;
        }
        todo.push((leaf, e, p, stamp));
    }
    let sums: Vec<std::result::Result<String, String>> = {
        use rayon::prelude::*;
        todo.par_iter().map(|(_, _, p, _)| file_sha256(p)).collect()
    };
    for ((leaf, e, p, stamp), got) in todo.into_iter().zip(sums) {
        let got = got.map_err(|m| a.err(&e.object, format!("sidecar {}: {m}", p.display())))?;
        check_sidecar_file(&p)
            .map_err(|m| a.err(&e.object, format!("sidecar {}: {m}", p.display())))?;
        if got != e.sha256 {
            let m = format!(
                "sidecar {}: its checksum differs from the one the archive recorded (tampered or damaged; sha256 {}… instead of {}…)",
                p.display(),
                &got[..12],
                e.sha256.get(..12).unwrap_or("?")
            );
            if files == Files::Cached {
                return Err(tampered(a, e, m));
            }
            differ.push((e.object.clone(), m));
            continue;
        }
        cache.insert(
            leaf.clone(),
            Cached {
                stamp,
                sha256: e.sha256.clone(),
            },
        );
        changed = true;
    }
    if changed {
        write_cache(&dir, &cache);
    }
    Ok((used, differ))
}

fn tampered(a: &Archive, e: &Entry, msg: String) -> Error {
    Error::Tampered {
        file: a.path.clone(),
        object: e.object.clone(),
        msg,
    }
}

/// A sidecar's own checks, once its bytes are known to be the recorded ones: no global
/// heap HDF5 would hang on, and no external link of its own.
fn check_sidecar_file(p: &Path) -> std::result::Result<(), String> {
    super::guard::check_global_heaps(p)?;
    let f = h5::open(p).map_err(|e| format!("not readable as HDF5: {e}"))?;
    let links = external_links(&f)?;
    if let Some(l) = links.first() {
        return Err(format!(
            "holds an external link ({} → {}), which sidecars may not",
            l.path, l.file
        ));
    }
    Ok(())
}

/// What identifies one state of a file: a change of any kind moves its change time.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
struct Stamp {
    dev: u64,
    ino: u64,
    bytes: u64,
    mtime_ns: i128,
    ctime_ns: i128,
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Cached {
    stamp: Stamp,
    sha256: String,
}

fn stamp_of(p: &Path) -> std::result::Result<Stamp, String> {
    use std::os::unix::fs::MetadataExt;
    let m = std::fs::symlink_metadata(p).map_err(|e| format!("cannot be read: {e}"))?;
    if !m.file_type().is_file() {
        return Err("is not a regular file (links are not followed)".into());
    }
    Ok(Stamp {
        dev: m.dev(),
        ino: m.ino(),
        bytes: m.len(),
        mtime_ns: m.mtime() as i128 * 1_000_000_000 + m.mtime_nsec() as i128,
        ctime_ns: m.ctime() as i128 * 1_000_000_000 + m.ctime_nsec() as i128,
    })
}

fn read_cache(dir: &Path) -> BTreeMap<String, Cached> {
    std::fs::read(dir.join(VERIFIED))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default()
}

/// Writes the remembered checks (atomically; a failure only costs a later re-hash).
fn write_cache(dir: &Path, cache: &BTreeMap<String, Cached>) {
    let tmp = dir.join(format!(
        "{VERIFIED}.tmp-{}-{}",
        std::process::id(),
        unique()
    ));
    let json = serde_json::to_vec(cache).expect("serialises");
    if std::fs::write(&tmp, json).is_ok() && std::fs::rename(&tmp, dir.join(VERIFIED)).is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
}

/// SHA-256 of a file's bytes (hex), read in 4 MiB blocks.
pub fn file_sha256(p: &Path) -> std::result::Result<String, String> {
    use std::io::Read;
    let mut f = std::fs::File::open(p).map_err(|e| format!("cannot be read: {e}"))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 4 << 20];
    loop {
        let n = f
            .read(&mut buf)
            .map_err(|e| format!("cannot be read: {e}"))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex(&h.finalize()))
}

pub(crate) fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// A name part no other call gets: the time, the process and a counter (temporary files).
pub(crate) fn unique() -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    format!(
        "{:x}{:x}{:x}",
        nanos,
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// The sidecars a commit writes.
pub(crate) struct Writer {
    /// The sidecar folder (beside the user's archive).
    dir: PathBuf,
    /// The folder's name as links give it (`NAME.d`).
    prefix: String,
    /// Unit → (file name, the open file) for each sidecar written in this commit.
    created: BTreeMap<String, (String, hdf5::File)>,
}

impl Writer {
    pub(crate) fn new(archive: &Path) -> Writer {
        Writer {
            dir: folder(archive),
            prefix: folder_name(archive),
            created: BTreeMap::new(),
        }
    }

    /// The open sidecar this commit writes `unit` to.
    pub(crate) fn sidecar_of(&self, unit: &str) -> Option<&hdf5::File> {
        self.created.get(unit).map(|(_, f)| f)
    }
}

impl Archive {
    fn writer(&self) -> Option<std::sync::MutexGuard<'_, Writer>> {
        self.writer
            .as_ref()
            .map(|w| w.lock().unwrap_or_else(|e| e.into_inner()))
    }

    /// Makes `object` writable before a write into it: a sidecar group this commit has not
    /// written yet gets a sidecar of this commit (new and empty when the group does not
    /// exist or `fresh`, a copy of the old sidecar's group otherwise), linked at its place.
    /// Groups of archives written before sidecars (in the root file) stay where they are.
    pub(crate) fn before_write(&self, object: &str, fresh: bool) -> Result<()> {
        let Some(unit) = unit_of(object) else {
            return Ok(());
        };
        let Some(mut w) = self.writer() else {
            return Ok(());
        };
        // only a whole sidecar group is made afresh
        let fresh = fresh && unit == object.trim_matches('/');
        if w.created.contains_key(&unit) && !fresh {
            return Ok(());
        }
        let exists = self.exists(&unit);
        let external = exists && self.is_external(&unit);
        if exists && !external && !fresh {
            return Ok(()); // a group of the root file: written where it is
        }
        let parts: Vec<&str> = unit.split('/').collect();
        let clean = |s: &str| -> String {
            s.chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                        c
                    } else {
                        '_'
                    }
                })
                .take(40)
                .collect()
        };
        let leaf = format!(
            "{}-{}-{}-{}.h5",
            parts[0],
            clean(parts[1]),
            clean(parts[2]),
            unique()
        );
        std::fs::create_dir_all(&w.dir).map_err(Error::io(&w.dir))?;
        let path = w.dir.join(&leaf);
        let side = h5::create(&path)
            .map_err(|e| Error::bad_input(&path, format!("cannot create sidecar: {e}")))?;
        let parent = format!("{}/{}", parts[0], parts[1]);
        side.create_group(parts[0])
            .and_then(|_| side.create_group(&parent))
            .map_err(|e| Error::bad_input(&path, format!("cannot write sidecar: {e}")))?;
        if external && !fresh {
            // copy the old sidecar's group: the old file stays as it was
            // (the writer is locked here: not `via`, which would lock it again)
            super::pack::copy_object(&self.committed_via(&unit), &unit, &side, &unit).map_err(
                |m| self.err(&unit, format!("{m} into a new sidecar {}", path.display())),
            )?;
        } else {
            side.create_group(&unit)
                .map_err(|e| Error::bad_input(&path, format!("cannot write sidecar: {e}")))?;
        }
        let g = self.ensure_group(&parent)?;
        if g.link_exists(parts[2]) {
            g.unlink(parts[2]).map_err(self.h5(&unit))?;
        }
        g.link_external(
            &format!("{}/{leaf}", w.prefix),
            &format!("/{unit}"),
            parts[2],
        )
        .map_err(self.h5(&unit))?;
        w.created.insert(unit, (leaf, side));
        Ok(())
    }

    /// The file to reach `object` through. Outside a commit: the archive. Inside one: the
    /// sidecar this commit writes that holds it (its own handle), or, for a group of a
    /// committed sidecar, the committed archive, open read-only. HDF5 opens a link's target
    /// with the access of the file it is followed from, and the commit's copy of the root is
    /// open for writing: followed from it, a committed sidecar would be opened for writing,
    /// which touches its bytes (and fails for a reader that has it open).
    pub(crate) fn via(&self, object: &str) -> hdf5::File {
        match self.own_sidecar(object) {
            Some(f) => f,
            None => self.committed_via(object),
        }
    }

    /// [`Archive::via`] for an object this commit has not written.
    fn committed_via(&self, object: &str) -> hdf5::File {
        if let (Some(c), Some(unit)) = (&self.committed, unit_of(object)) {
            if self.is_external(&unit) {
                return c.clone();
            }
        }
        self.file.clone()
    }

    /// The open sidecar of this commit that holds `object` (writes go through it).
    pub(crate) fn own_sidecar(&self, object: &str) -> Option<hdf5::File> {
        let unit = unit_of(object)?;
        let w = self.writer()?;
        w.created.get(&unit).map(|(_, f)| f.clone())
    }

    /// Whether the link at `object` is an external one (not followed).
    pub(crate) fn is_external(&self, object: &str) -> bool {
        let c = match CString::new(object.trim_start_matches('/')) {
            Ok(c) => c,
            Err(_) => return false,
        };
        let mut info = sys::h5l::H5L_info2_t::default();
        let rc = hdf5::sync::sync(|| unsafe {
            // SAFETY: the file is open; `info` is written by the call.
            sys::h5l::H5Lget_info2(self.file.id(), c.as_ptr(), &mut info, sys::h5p::H5P_DEFAULT)
        });
        rc >= 0 && info.type_ == sys::h5l::H5L_type_t::H5L_TYPE_EXTERNAL
    }
}

/// Closes a commit's sidecars (the root file, closed first, let go of them) and returns
/// their entries.
pub(crate) fn finish(w: Writer) -> Result<Manifest> {
    let mut out = Manifest::new();
    for (unit, (leaf, file)) in w.created {
        let path = w.dir.join(&leaf);
        file.close()
            .map_err(|e| Error::bad_input(&path, format!("closing sidecar: {e}")))?;
        let f = std::fs::File::open(&path).map_err(Error::io(&path))?;
        f.sync_all().map_err(Error::io(&path))?;
        let bytes = f.metadata().map_err(Error::io(&path))?.len();
        let sha256 = file_sha256(&path).map_err(|m| Error::bad_input(&path, m))?;
        out.insert(
            leaf,
            Entry {
                object: format!("/{unit}"),
                sha256,
                bytes,
            },
        );
    }
    Ok(out)
}

/// After a commit: remembers the new sidecars as checked, and removes the files of the
/// folder that neither the new root nor the one it replaced lists (left by killed
/// writers, or replaced two commits ago; a reader that opened the replaced root can
/// still follow its links).
pub(crate) fn after_commit(archive: &Path, new: &Manifest, old: &Manifest, written: &Manifest) {
    let dir = folder(archive);
    let mut cache = read_cache(&dir);
    for (leaf, e) in written {
        if let Ok(stamp) = stamp_of(&dir.join(leaf)) {
            cache.insert(
                leaf.clone(),
                Cached {
                    stamp,
                    sha256: e.sha256.clone(),
                },
            );
        }
    }
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let ours = plain_leaf(&name) || name.starts_with(&format!("{VERIFIED}.tmp-"));
        if ours && !new.contains_key(&name) && !old.contains_key(&name) {
            let _ = std::fs::remove_file(e.path());
            cache.remove(&name);
        }
    }
    cache.retain(|k, _| new.contains_key(k) || old.contains_key(k));
    write_cache(&dir, &cache);
}
