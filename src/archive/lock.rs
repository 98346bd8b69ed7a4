//! One writer at a time: an advisory lock (`flock`) on a small file beside the archive,
//! `.NAME.lock`, held for the whole of a commit ([`super::Archive::modify`],
//! [`super::Archive::create`], `unpack`). A second writer waits for it (or, with
//! [`set_wait`]`(false, _)`, the command line's `--no-wait`, refuses at once), naming the
//! process that holds it. Readers take no lock: they open the committed file, which a
//! writer replaces only by a rename.
//!
//! The lock file is never removed (removing it would let two writers lock two different
//! files of one name); it holds the holder's process id and command line, for the
//! message. The kernel drops a `flock` when its holder dies, however it dies, so a killed
//! writer never leaves the archive locked.

use crate::error::{Error, Result};
use std::io::{Read, Seek, Write};
use std::os::unix::io::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

static WAIT: AtomicBool = AtomicBool::new(true);
static QUIET: AtomicBool = AtomicBool::new(false);

/// Whether a writer that finds the archive locked waits (the default) or refuses, and
/// whether a waiting writer says so on stderr.
pub fn set_wait(wait: bool, quiet: bool) {
    WAIT.store(wait, Ordering::Relaxed);
    QUIET.store(quiet, Ordering::Relaxed);
}

/// The lock file of an archive: `.NAME.lock` in the archive's folder.
pub(crate) fn lock_path(archive: &Path) -> PathBuf {
    let name = archive
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    archive.with_file_name(format!(".{name}.lock"))
}

/// A held writer lock; dropping it releases the lock.
pub(crate) struct WriterLock {
    file: std::fs::File,
}

impl Drop for WriterLock {
    fn drop(&mut self) {
        // SAFETY: the descriptor is open for as long as `self.file` lives.
        unsafe {
            libc::flock(self.file.as_raw_fd(), libc::LOCK_UN);
        }
    }
}

fn flock(f: &std::fs::File, op: i32) -> std::io::Result<()> {
    loop {
        // SAFETY: `f` is an open file; flock takes no pointers.
        let rc = unsafe { libc::flock(f.as_raw_fd(), op) };
        if rc == 0 {
            return Ok(());
        }
        let e = std::io::Error::last_os_error();
        if e.kind() != std::io::ErrorKind::Interrupted {
            return Err(e);
        }
    }
}

/// Who holds the lock, as its file says (process id and command line).
fn holder(f: &mut std::fs::File) -> String {
    let mut s = String::new();
    let _ = f.rewind().and_then(|_| f.read_to_string(&mut s));
    let s = s.trim();
    if s.is_empty() {
        "another process".into()
    } else {
        s.to_string()
    }
}

/// Takes the writer lock of `archive`: at once if free, else waiting for it (saying so on
/// stderr unless `quiet`) or, when waiting is off, refusing with who holds it.
pub(crate) fn acquire(archive: &Path) -> Result<WriterLock> {
    let path = lock_path(archive);
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(Error::io(&path))?;
    match flock(&file, libc::LOCK_EX | libc::LOCK_NB) {
        Ok(()) => {}
        Err(e) if e.raw_os_error() == Some(libc::EWOULDBLOCK) => {
            let who = holder(&mut file);
            if !WAIT.load(Ordering::Relaxed) {
                return Err(Error::Locked {
                    file: archive.to_path_buf(),
                    msg: format!("is being written by {who}; --no-wait refuses to wait for it"),
                });
            }
            if !QUIET.load(Ordering::Relaxed) {
                eprintln!(
                    "rangebody: {}: waiting for {who}, which is writing it",
                    archive.display()
                );
            }
            flock(&file, libc::LOCK_EX).map_err(Error::io(&path))?;
        }
        Err(e) => return Err(Error::io(&path)(e)),
    }
    // say who holds it, for the next writer's message
    let cmd: Vec<String> = std::env::args().collect();
    let me = format!(
        "process {} ({})",
        std::process::id(),
        cmd.join(" ").chars().take(200).collect::<String>()
    );
    let _ = file
        .set_len(0)
        .and_then(|_| file.rewind())
        .and_then(|_| file.write_all(me.as_bytes()))
        .and_then(|_| file.flush());
    Ok(WriterLock { file })
}
