//! The archive: one HDF5 file per subject. This is the only module that touches HDF5.
//!
//! Reads check every dataset against the schema ([`crate::schema`]) before use, so a
//! wrong dtype or shape is an error naming the file and the dataset, never a panic.
//! Writes are atomic ([`Archive::modify`]): the stage writes into a copy beside the
//! archive, which replaces the original by a rename only when everything succeeded.

mod artifact;
mod checks;
mod checksum;
mod codec;
mod guard;
pub mod lock;
mod pack;
mod provenance;
pub mod sidecar;

pub use checks::{validate, Problem};
pub use pack::{copy, pack, remove, rename, unpack};
pub use provenance::{dataset_checksum, log_records, Record, Replay, Verification, VerifyProblem};

use crate::error::{Error, Result};
use crate::schema::Schema;
use hdf5_metno as hdf5;
use std::path::{Path, PathBuf};

/// An open archive (read-only, or the writable copy inside [`Archive::modify`]).
pub struct Archive {
    pub(crate) file: hdf5::File,
    /// The user's path (not the temporary copy), for messages and the sidecar folder.
    pub(crate) path: PathBuf,
    /// The sidecars being written (inside [`Archive::modify`] only).
    pub(crate) writer: Option<std::sync::Mutex<sidecar::Writer>>,
    /// The committed archive, open read-only (inside [`Archive::modify`] only): the
    /// committed sidecars are read through it (see [`Archive::via`]).
    pub(crate) committed: Option<hdf5::File>,
    /// Whether every committed sidecar's bytes were found to be the listed ones when the
    /// archive was opened ([`sidecar::Files::Cached`]): then a dataset in one is what the
    /// record that wrote it says, and its recorded checksum stands for its bytes.
    pub(crate) sidecars_hashed: bool,
    /// Checksums of datasets this `Archive` wrote from bytes in memory
    /// ([`Archive::write_prefiltered`]: the simulator's and the importer's frames), by
    /// `/path`: the provenance record that follows takes them instead of reading the
    /// chunks back and inflating them. Forgotten when the dataset's group is made afresh
    /// or the dataset replaced ([`Archive::forget_sums`]).
    pub(crate) written_sums: std::sync::Mutex<std::collections::HashMap<String, String>>,
}

/// How every file of an archive is opened: without HDF5's own file lock. Writers are
/// serialised by the archive's lock ([`lock`]) and readers only read committed files
/// (sidecars never change; a root file is replaced by a rename, so a reader keeps the
/// file it opened), while HDF5's lock would make a reader fail outright on a sidecar that
/// a writer's copy of the root has open through its external link (HDF5 opens link
/// targets with the parent's access: read-write). External links inherit the setting from
/// the file they are followed from. A program that opens an archive's file with HDF5
/// itself while an [`Archive`] holds it open must use these too: HDF5 refuses to open
/// one file twice in a process with different locking flags.
pub mod h5 {
    use hdf5_metno as hdf5;
    use std::path::Path;

    fn options() -> hdf5::FileBuilder {
        let mut b = hdf5::File::with_options();
        b.with_fapl(|p| p.file_locking(false));
        b
    }

    pub fn open(p: &Path) -> hdf5::Result<hdf5::File> {
        options().open(p)
    }

    pub fn open_rw(p: &Path) -> hdf5::Result<hdf5::File> {
        options().open_rw(p)
    }

    pub fn create(p: &Path) -> hdf5::Result<hdf5::File> {
        options().create(p)
    }
}

fn looks_like_hdf5(path: &Path) -> std::io::Result<bool> {
    let mut f = std::fs::File::open(path)?;
    Ok(guard::superblock(&mut f)?.is_some())
}

pub(crate) fn now_iso8601() -> String {
    let d = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    let secs = d.as_secs() as i64;
    let (days, rem) = (secs.div_euclid(86400), secs.rem_euclid(86400));
    // civil from days (H. Hinnant)
    let z = days + 719468;
    let era = z.div_euclid(146097);
    let doe = z - era * 146097;
    let yoe = (doe - doe / 1460 + doe / 36524 - doe / 146096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = if month <= 2 { y + 1 } else { y };
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60
    )
}

impl Archive {
    pub(crate) fn err(&self, object: impl Into<String>, msg: impl Into<String>) -> Error {
        Error::Archive {
            file: self.path.clone(),
            object: object.into(),
            msg: msg.into(),
        }
    }

    /// Refuses a dataset whose shape claims more bytes than this file could hold even at
    /// deflate's densest (about 1032:1; every chunk of ours is written), so that a corrupt
    /// or hostile header fails at once instead of allocating what it claims. A file open to
    /// write (a stage's temporary copy) is flushed first, so that its size on disk counts
    /// what HDF5 still caches.
    pub(crate) fn check_size(&self, ds: &hdf5::Dataset, object: &str) -> Result<()> {
        if !self.file.is_read_only() {
            let _ = self.file.flush();
            if let Some(side) = self.own_sidecar(object) {
                let _ = side.flush();
            }
        }
        // the file the dataset is stored in: the root, or the sidecar its group lives in
        let file = std::fs::metadata(ds.filename())
            .map(|m| m.len())
            .unwrap_or(u64::MAX);
        let elem = ds.dtype().map(|t| t.size() as u64).unwrap_or(1);
        let bytes = ds
            .shape()
            .iter()
            .try_fold(elem, |n, &d| n.checked_mul(d as u64))
            .unwrap_or(u64::MAX);
        let limit = file.saturating_mul(1100).max(1 << 20);
        if bytes > limit {
            return Err(self.err(
                object,
                format!(
                    "shape {:?} claims {bytes} bytes, more than a file of {file} bytes can hold even compressed",
                    ds.shape()
                ),
            ));
        }
        Ok(())
    }

    pub(crate) fn h5(&self, object: &str) -> impl Fn(hdf5::Error) -> Error + '_ {
        let object = object.to_string();
        move |e| self.err(object.clone(), e.to_string())
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Creates a new archive with its root attributes. Refuses to overwrite unless `force`.
    pub fn create(path: &Path, subject: &str, force: bool) -> Result<()> {
        if path.exists() && !force {
            return Err(Error::bad_input(
                path,
                "already exists (use --force to replace it)",
            ));
        }
        if subject.trim().is_empty() {
            return Err(Error::Param("--subject must not be empty".into()));
        }
        let _lock = lock::acquire(path)?;
        let tmp = temp_path(path);
        let r = (|| -> Result<()> {
            let f = h5::create(&tmp)
                .map_err(|e| Error::bad_input(path, format!("cannot create HDF5 file: {e}")))?;
            let a = Archive {
                file: f,
                path: path.to_path_buf(),
                writer: None,
                committed: None,
                sidecars_hashed: false,
                written_sums: Default::default(),
            };
            let s = Schema::get();
            a.set_str("/", "schema", &s.name)?;
            a.set_str("/", "schema_version", &s.version)?;
            a.set_str("/", "creator", "rangebody")?;
            a.set_str("/", "creator_version", env!("CARGO_PKG_VERSION"))?;
            a.set_str("/", "created", &now_iso8601())?;
            a.set_str("/", "subject", subject)?;
            a.file
                .close()
                .map_err(|e| Error::bad_input(path, format!("closing: {e}")))?;
            commit(&tmp, path)
        })();
        if r.is_err() {
            let _ = std::fs::remove_file(&tmp);
        } else {
            // a replaced archive's sidecars go with it
            let none = sidecar::Manifest::new();
            sidecar::after_commit(path, &none, &none, &none);
        }
        r
    }

    /// Opens an archive read-only, checking that it is HDF5 and a rangebody archive, and
    /// that each of its sidecars is where it may be and holds the bytes it recorded.
    pub fn open(path: &Path) -> Result<Archive> {
        Archive::open_with(path, sidecar::Files::Cached)
    }

    /// Opens an archive as [`Archive::open`] does, checking only that its sidecars are
    /// where they may be: [`Archive::verify`] hashes them next, and names what changed.
    pub fn open_to_verify(path: &Path) -> Result<Archive> {
        Archive::open_with(path, sidecar::Files::Present)
    }

    fn open_with(path: &Path, files: sidecar::Files) -> Result<Archive> {
        match looks_like_hdf5(path) {
            Err(e) => return Err(Error::bad_input(path, format!("cannot read archive: {e}"))),
            Ok(false) => {
                return Err(Error::bad_input(
                    path,
                    "not an HDF5 file (no HDF5 signature)",
                ))
            }
            Ok(true) => {}
        }
        guard::check_global_heaps(path).map_err(|e| Error::bad_input(path, e))?;
        let f = h5::open(path)
            .map_err(|e| Error::bad_input(path, format!("corrupt or unreadable HDF5 file: {e}")))?;
        let a = Archive {
            file: f,
            path: path.to_path_buf(),
            writer: None,
            committed: None,
            sidecars_hashed: files == sidecar::Files::Cached,
            written_sums: Default::default(),
        };
        match a.get_str("/", "schema") {
            Ok(s) if s == Schema::get().name => {
                // before anything may follow an external link
                sidecar::check(&a, files)?;
                Ok(a)
            }
            Ok(s) => Err(a.err(
                "/",
                format!("root attribute 'schema' is '{s}', expected 'rangebody'"),
            )),
            Err(_) => Err(a.err("/", "not a rangebody archive (no root attribute 'schema')")),
        }
    }

    /// Runs `f` on a writable copy of the archive's root file and replaces the original
    /// only if `f` and the final close succeed, holding the archive's writer lock
    /// ([`lock`]) throughout. The bulky groups `f` writes go to new sidecar files
    /// ([`sidecar`]), which the copy links and lists; the copy's rename is the commit. An
    /// error or a kill at any point leaves the archive as it was (byte for byte, its
    /// sidecars too).
    pub fn modify<T>(path: &Path, f: impl FnOnce(&Archive) -> Result<T>) -> Result<T> {
        let _lock = lock::acquire(path)?;
        let old = Archive::open(path)?;
        let old_manifest = sidecar::read_manifest(&old)?;
        remove_stale_temps(path);
        let tmp = temp_path(path);
        let mut written = sidecar::Manifest::new();
        let r = (|| -> Result<(T, sidecar::Manifest)> {
            std::fs::copy(path, &tmp).map_err(Error::io(&tmp))?;
            let file = h5::open_rw(&tmp)
                .map_err(|e| Error::bad_input(path, format!("cannot open for writing: {e}")))?;
            let a = Archive {
                file,
                path: path.to_path_buf(),
                writer: Some(std::sync::Mutex::new(sidecar::Writer::new(path))),
                committed: Some(old.file.clone()),
                sidecars_hashed: old.sidecars_hashed,
                written_sums: Default::default(),
            };
            let out = f(&a)?;
            written = a.close_commit()?;
            let manifest = Archive::write_manifest(path, &tmp, &written, &old_manifest)?;
            if std::env::var_os("RANGEBODY_FAULT_BEFORE_COMMIT").is_some() {
                // Test hook: die like a killed process after writing, before the rename.
                std::process::abort();
            }
            commit(&tmp, path)?;
            Ok((out, manifest))
        })();
        drop(old);
        match r {
            Ok((out, manifest)) => {
                sidecar::after_commit(path, &manifest, &old_manifest, &written);
                Ok(out)
            }
            Err(e) => {
                let _ = std::fs::remove_file(&tmp);
                for leaf in written.keys() {
                    let _ = std::fs::remove_file(sidecar::folder(path).join(leaf));
                }
                Err(e)
            }
        }
    }

    /// Closes a commit's copy of the root file, then the sidecars it wrote (the root let go
    /// of them), and returns their entries.
    fn close_commit(self) -> Result<sidecar::Manifest> {
        self.file.flush().map_err(self.h5("/"))?;
        let Archive {
            file, writer, path, ..
        } = self;
        file.close()
            .map_err(|e| Error::bad_input(&path, format!("closing: {e}")))?;
        let w = writer
            .expect("a commit's writer")
            .into_inner()
            .unwrap_or_else(|e| e.into_inner());
        sidecar::finish(w)
    }

    /// Lists the sidecars the committed copy `tmp` links (entries of this commit's, else
    /// of the archive's earlier ones) in its root attribute; returns the list.
    fn write_manifest(
        path: &Path,
        tmp: &Path,
        written: &sidecar::Manifest,
        old: &sidecar::Manifest,
    ) -> Result<sidecar::Manifest> {
        let file = h5::open_rw(tmp)
            .map_err(|e| Error::bad_input(path, format!("cannot open for writing: {e}")))?;
        let a = Archive {
            file,
            path: path.to_path_buf(),
            writer: None,
            committed: None,
            sidecars_hashed: false,
            written_sums: Default::default(),
        };
        let prefix = format!("{}/", sidecar::folder_name(path));
        let mut m = sidecar::Manifest::new();
        for l in sidecar::external_links(&a.file).map_err(|e| a.err("/", e))? {
            let leaf = l.file.strip_prefix(&prefix).unwrap_or(&l.file);
            let Some(e) = written.get(leaf).or_else(|| old.get(leaf)) else {
                return Err(a.err(
                    &l.path,
                    format!(
                        "external link to '{}' is not a sidecar of this archive",
                        l.file
                    ),
                ));
            };
            m.insert(leaf.to_string(), e.clone());
        }
        let has = a
            .file
            .attr_names()
            .map(|n| n.iter().any(|x| x == sidecar::MANIFEST))
            .unwrap_or(false);
        if !m.is_empty() {
            a.set_str(
                "/",
                sidecar::MANIFEST,
                &serde_json::to_string(&m).expect("json"),
            )?;
        } else if has {
            a.file.delete_attr(sidecar::MANIFEST).map_err(a.h5("/"))?;
        }
        let Archive { file, .. } = a;
        file.close()
            .map_err(|e| Error::bad_input(path, format!("closing: {e}")))?;
        Ok(m)
    }

    pub fn exists(&self, object: &str) -> bool {
        // link_exists fails on intermediate missing groups; walk the path.
        let mut cur = String::new();
        for part in object
            .trim_matches('/')
            .split('/')
            .filter(|s| !s.is_empty())
        {
            let parent = if cur.is_empty() {
                "/".to_string()
            } else {
                cur.clone()
            };
            let Ok(g) = self.via(&parent).group(&parent) else {
                return false;
            };
            if !g.link_exists(part) {
                return false;
            }
            cur = format!("{cur}/{part}");
        }
        true
    }

    /// Names of the children of a group (empty if it does not exist).
    pub fn children(&self, group: &str) -> Vec<String> {
        if !self.exists(group) {
            return Vec::new();
        }
        let mut v = self
            .via(group)
            .group(group)
            .and_then(|g| g.member_names())
            .unwrap_or_default();
        v.sort();
        v
    }

    /// The (station, position) pairs under a top-level group (`captures`, `decode`, `range`).
    pub fn pairs(&self, top: &str) -> Vec<(String, String)> {
        let mut out = Vec::new();
        for s in self.children(top) {
            for p in self.children(&format!("{top}/{s}")) {
                out.push((s.clone(), p));
            }
        }
        out
    }
}

fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    path.with_file_name(format!(".{name}.tmp-{}-{nanos}", std::process::id()))
}

/// Removes copies left beside `path` by writers that were killed (their process is gone).
fn remove_stale_temps(path: &Path) {
    let (Some(dir), Some(name)) = (path.parent(), path.file_name()) else {
        return;
    };
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let prefix = format!(".{}.tmp-", name.to_string_lossy());
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let f = e.file_name().to_string_lossy().into_owned();
        let Some(rest) = f.strip_prefix(&prefix) else {
            continue;
        };
        let Some(pid) = rest.split('-').next().and_then(|p| p.parse::<u32>().ok()) else {
            continue;
        };
        let alive = Path::new("/proc").is_dir() && Path::new(&format!("/proc/{pid}")).exists();
        if Path::new("/proc").is_dir() && !alive {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// fsync the new file, rename it over the old one, fsync the folder.
fn commit(tmp: &Path, path: &Path) -> Result<()> {
    std::fs::File::open(tmp)
        .and_then(|f| f.sync_all())
        .map_err(Error::io(tmp))?;
    std::fs::rename(tmp, path).map_err(Error::io(path))?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
    }
    Ok(())
}
