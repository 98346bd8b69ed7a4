//! The archive: one HDF5 file per subject. This is the only module that touches HDF5.
//!
//! Reads check every dataset against the schema ([`crate::schema`]) before use, so a
//! wrong dtype or shape is an error naming the file and the dataset, never a panic.
//! Writes are atomic ([`Archive::modify`]): the stage writes into a copy beside the
//! archive, which replaces the original by a rename only when everything succeeded.

mod checks;
mod guard;
mod io;
mod provenance;

pub use checks::{validate, Problem};
pub use provenance::{dataset_checksum, log_records, Record, Verification, VerifyProblem};

use crate::error::{Error, Result};
use crate::schema::Schema;
use hdf5_metno as hdf5;
use std::path::{Path, PathBuf};

/// An open archive (read-only, or the writable copy inside [`Archive::modify`]).
pub struct Archive {
    pub(crate) file: hdf5::File,
    /// The user's path (not the temporary copy), for messages.
    pub(crate) path: PathBuf,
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
        }
        let file = std::fs::metadata(self.file.filename())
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
        let tmp = temp_path(path);
        let r = (|| -> Result<()> {
            let f = hdf5::File::create(&tmp)
                .map_err(|e| Error::bad_input(path, format!("cannot create HDF5 file: {e}")))?;
            let a = Archive {
                file: f,
                path: path.to_path_buf(),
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
        }
        r
    }

    /// Opens an archive read-only, checking that it is HDF5 and a rangebody archive.
    pub fn open(path: &Path) -> Result<Archive> {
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
        let f = hdf5::File::open(path)
            .map_err(|e| Error::bad_input(path, format!("corrupt or unreadable HDF5 file: {e}")))?;
        let a = Archive {
            file: f,
            path: path.to_path_buf(),
        };
        match a.get_str("/", "schema") {
            Ok(s) if s == Schema::get().name => Ok(a),
            Ok(s) => Err(a.err(
                "/",
                format!("root attribute 'schema' is '{s}', expected 'rangebody'"),
            )),
            Err(_) => Err(a.err("/", "not a rangebody archive (no root attribute 'schema')")),
        }
    }

    /// Runs `f` on a writable copy of the archive and replaces the original only if `f`
    /// and the final close succeed. An error or a kill at any point leaves the original
    /// archive byte-for-byte unchanged.
    pub fn modify<T>(path: &Path, f: impl FnOnce(&Archive) -> Result<T>) -> Result<T> {
        drop(Archive::open(path)?);
        remove_stale_temps(path);
        let tmp = temp_path(path);
        let r = (|| -> Result<T> {
            std::fs::copy(path, &tmp).map_err(Error::io(&tmp))?;
            let file = hdf5::File::open_rw(&tmp)
                .map_err(|e| Error::bad_input(path, format!("cannot open for writing: {e}")))?;
            let a = Archive {
                file,
                path: path.to_path_buf(),
            };
            let out = f(&a)?;
            a.file.flush().map_err(a.h5("/"))?;
            a.file
                .close()
                .map_err(|e| Error::bad_input(path, format!("closing: {e}")))?;
            if std::env::var_os("RANGEBODY_FAULT_BEFORE_COMMIT").is_some() {
                // Test hook: die like a killed process after writing, before the rename.
                std::process::abort();
            }
            commit(&tmp, path)?;
            Ok(out)
        })();
        if r.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        r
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
            let Ok(g) = self.file.group(&parent) else {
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
            .file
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
