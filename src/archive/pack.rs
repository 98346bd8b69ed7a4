//! Moving a subject as one unit: `pack` (the root file and its sidecars into one
//! self-contained HDF5 file, itself an archive every command reads), `unpack` (back into a
//! root file and sidecars) and `copy` (a second subject beside the first, its sidecars
//! hard-linked).

use super::codec::attr_string;
use super::sidecar::{self, external_links, Manifest};
use super::{commit, h5, lock, temp_path, Archive};
use crate::error::{Error, Result};
use hdf5_metno as hdf5;
use hdf5_metno_sys as sys;
use std::ffi::CString;
use std::path::Path;

fn refuse_existing(out: &Path) -> Result<()> {
    if out.exists() {
        return Err(Error::bad_input(out, "already exists (remove it first)"));
    }
    if sidecar::folder(out).exists() {
        return Err(Error::bad_input(
            sidecar::folder(out),
            "already exists (remove it first)",
        ));
    }
    Ok(())
}

/// Checks `archive` (and that `out` is free), copies its root file beside `out` as the
/// temporary file a commit renames, and returns the root's external links and that file.
fn root_copy(
    archive: &Path,
    out: &Path,
) -> Result<(Vec<sidecar::ExternalLink>, std::path::PathBuf)> {
    refuse_existing(out)?;
    let a = Archive::open(archive)?;
    let links = external_links(&a.file).map_err(|m| a.err("/", m))?;
    drop(a);
    let tmp = temp_path(out);
    if let Err(e) = std::fs::copy(archive, &tmp) {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(&tmp)(e));
    }
    Ok((links, tmp))
}

/// Copies the object `src_path` of `src` to `dst_path` of `dst` (with everything below it).
pub(super) fn copy_object(
    src: &hdf5::Location,
    src_path: &str,
    dst: &hdf5::Location,
    dst_path: &str,
) -> std::result::Result<(), String> {
    let (s, d) = (
        CString::new(src_path).map_err(|e| e.to_string())?,
        CString::new(dst_path).map_err(|e| e.to_string())?,
    );
    let rc = hdf5::sync::sync(|| unsafe {
        // SAFETY: both locations are open; the names are NUL-terminated.
        sys::h5o::H5Ocopy(
            src.id(),
            s.as_ptr(),
            dst.id(),
            d.as_ptr(),
            sys::h5p::H5P_DEFAULT,
            sys::h5p::H5P_DEFAULT,
        )
    });
    if rc < 0 {
        return Err(format!("cannot copy {src_path}"));
    }
    Ok(())
}

fn split(path: &str) -> (String, String) {
    let p = path.trim_matches('/');
    match p.rsplit_once('/') {
        Some((parent, last)) => (parent.to_string(), last.to_string()),
        None => ("/".to_string(), p.to_string()),
    }
}

/// `rangebody pack`: writes `out`, one HDF5 file holding the whole subject (every sidecar's
/// group copied in at its place, no external link, no list of sidecars). Every command
/// reads it as an archive; `unpack` turns it back into a root file and sidecars.
pub fn pack(archive: &Path, out: &Path) -> Result<()> {
    let (links, tmp) = root_copy(archive, out)?;
    let r = (|| -> Result<()> {
        let f = h5::open_rw(&tmp)
            .map_err(|e| Error::bad_input(out, format!("cannot open for writing: {e}")))?;
        let dir = sidecar::folder(archive);
        for l in &links {
            let leaf = l.file.rsplit('/').next().unwrap_or_default();
            let side_path = dir.join(leaf);
            let side = h5::open(&side_path)
                .map_err(|e| Error::bad_input(&side_path, format!("cannot open sidecar: {e}")))?;
            let (parent, last) = split(&l.path);
            let g = f
                .group(&parent)
                .map_err(|e| Error::bad_input(out, e.to_string()))?;
            g.unlink(&last)
                .map_err(|e| Error::bad_input(out, e.to_string()))?;
            copy_object(&side, &l.object, &g, &last)
                .map_err(|m| Error::bad_input(&side_path, m))?;
        }
        if f.attr_names()
            .map(|n| n.iter().any(|x| x == sidecar::MANIFEST))
            .unwrap_or(false)
        {
            f.delete_attr(sidecar::MANIFEST)
                .map_err(|e| Error::bad_input(out, e.to_string()))?;
        }
        close_and_commit(f, &tmp, out)
    })();
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r
}

/// Copies the string attributes of `src` onto `dst` (all of ours are strings).
fn copy_attrs(
    src: &hdf5::Location,
    dst: &hdf5::Location,
    what: &str,
) -> std::result::Result<(), String> {
    for name in src.attr_names().map_err(|e| e.to_string())? {
        let a = src.attr(&name).map_err(|e| e.to_string())?;
        let v =
            attr_string(&a).ok_or_else(|| format!("{what}: attribute '{name}' is not a string"))?;
        let v: hdf5::types::VarLenUnicode = v
            .parse()
            .map_err(|e| format!("{what}: attribute '{name}': {e:?}"))?;
        dst.new_attr::<hdf5::types::VarLenUnicode>()
            .create(name.as_str())
            .and_then(|x| x.write_scalar(&v))
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// `rangebody unpack`: writes the archive `out` (a root file and its sidecar folder) from
/// `packed`, a packed archive (or any archive whose bulky groups are in its own file, as
/// archives made before sidecars are).
pub fn unpack(packed: &Path, out: &Path) -> Result<()> {
    refuse_existing(out)?;
    let src = Archive::open(packed)?;
    if !external_links(&src.file)
        .map_err(|m| src.err("/", m))?
        .is_empty()
    {
        return Err(src.err(
            "/",
            "has sidecars already (unpack takes a packed archive; `rangebody pack` makes one)",
        ));
    }
    let _lock = lock::acquire(out)?;
    let tmp = temp_path(out);
    let mut written = Manifest::new();
    let r = (|| -> Result<Manifest> {
        let f = h5::create(&tmp)
            .map_err(|e| Error::bad_input(out, format!("cannot create HDF5 file: {e}")))?;
        let a = Archive {
            file: f,
            path: out.to_path_buf(),
            writer: Some(std::sync::Mutex::new(sidecar::Writer::new(out))),
            committed: None,
            sidecars_hashed: false,
            written_sums: Default::default(),
        };
        let bad = |m: String| Error::bad_input(packed, m);
        copy_attrs(&src.file, &a.file, "/").map_err(bad)?;
        for top in src.children("/") {
            let bulky = crate::schema::Schema::get()
                .groups
                .iter()
                .any(|g| g.sidecar && g.path.split('/').next() == Some(top.as_str()));
            if !bulky || src.file.group(&top).is_err() {
                copy_object(&src.file, &top, &a.file, &top).map_err(bad)?;
                continue;
            }
            let g = a.ensure_group(&top)?;
            let sg = src.file.group(&top).map_err(|e| bad(e.to_string()))?;
            copy_attrs(&sg, &g, &top).map_err(bad)?;
            for st in src.children(&top) {
                let sp = format!("{top}/{st}");
                let Ok(sg) = src.file.group(&sp) else {
                    copy_object(&src.file, &sp, &a.file, &sp).map_err(bad)?;
                    continue;
                };
                let g = a.ensure_group(&sp)?;
                copy_attrs(&sg, &g, &sp).map_err(bad)?;
                for pos in src.children(&sp) {
                    let unit = format!("{sp}/{pos}");
                    if src.file.group(&unit).is_err() {
                        copy_object(&src.file, &unit, &a.file, &unit).map_err(bad)?;
                        continue;
                    }
                    a.copy_unit_from(&src, &unit)?;
                }
            }
        }
        written = a.close_commit()?;
        let m = Archive::write_manifest(out, &tmp, &written, &Manifest::new())?;
        commit(&tmp, out)?;
        Ok(m)
    })();
    match r {
        Ok(m) => {
            sidecar::after_commit(out, &m, &Manifest::new(), &written);
            Ok(())
        }
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            let _ = std::fs::remove_dir_all(sidecar::folder(out));
            Err(e)
        }
    }
}

/// `rangebody copy`: a second archive `out` beside nothing but itself: its root file
/// copied, its sidecars hard-linked into its own folder (copied where the file system
/// cannot link) and its links pointed at them.
pub fn copy(archive: &Path, out: &Path) -> Result<()> {
    let (links, tmp) = root_copy(archive, out)?;
    let r = (|| -> Result<()> {
        if links.is_empty() {
            return commit(&tmp, out);
        }
        let (from, to) = (sidecar::folder(archive), sidecar::folder(out));
        std::fs::create_dir_all(&to).map_err(Error::io(&to))?;
        let f = h5::open_rw(&tmp)
            .map_err(|e| Error::bad_input(out, format!("cannot open for writing: {e}")))?;
        let prefix = sidecar::folder_name(out);
        for l in &links {
            let leaf = l.file.rsplit('/').next().unwrap_or_default();
            let (s, d) = (from.join(leaf), to.join(leaf));
            if !d.exists() && std::fs::hard_link(&s, &d).is_err() {
                std::fs::copy(&s, &d).map_err(Error::io(&d))?;
            }
            let (parent, last) = split(&l.path);
            let g = f
                .group(&parent)
                .map_err(|e| Error::bad_input(out, e.to_string()))?;
            g.unlink(&last)
                .and_then(|_| g.link_external(&format!("{prefix}/{leaf}"), &l.object, &last))
                .map_err(|e| Error::bad_input(out, e.to_string()))?;
        }
        close_and_commit(f, &tmp, out)
    })();
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
        let _ = std::fs::remove_dir_all(sidecar::folder(out));
    }
    r
}

/// `rangebody move`: the archive and its sidecars under a new name (a copy with hard links,
/// then the old name removed), holding the old archive's writer lock.
pub fn rename(archive: &Path, out: &Path) -> Result<()> {
    let lock = lock::acquire(archive)?;
    copy(archive, out)?;
    drop(lock);
    remove(archive);
    Ok(())
}

/// Removes an archive, its sidecar folder and its lock file (what `copy` made, for one).
pub fn remove(archive: &Path) {
    let _ = std::fs::remove_file(archive);
    let _ = std::fs::remove_dir_all(sidecar::folder(archive));
    let _ = std::fs::remove_file(lock::lock_path(archive));
}

impl Archive {
    /// Copies the group `unit` of `src` into a new sidecar of this commit.
    fn copy_unit_from(&self, src: &Archive, unit: &str) -> Result<()> {
        self.before_write(unit, true)?;
        // the new sidecar holds an empty group at `unit`: replace it by the copy
        let w = self.writer.as_ref().expect("a writer");
        let w = w.lock().unwrap_or_else(|e| e.into_inner());
        let side = w.sidecar_of(unit).expect("just made");
        let (parent, last) = split(unit);
        let g = side.group(&parent).map_err(self.h5(unit))?;
        g.unlink(&last).map_err(self.h5(unit))?;
        copy_object(&src.file, unit, &g, &last).map_err(|m| src.err(unit, m))
    }
}

/// Closes the finished temporary file `tmp` and renames it over `out` (the commit).
fn close_and_commit(f: hdf5::File, tmp: &Path, out: &Path) -> Result<()> {
    f.close()
        .map_err(|e| Error::bad_input(out, format!("closing: {e}")))?;
    commit(tmp, out)
}
