//! The readers take paths (they name the file in their errors), so each input is written
//! to a file in a per-process scratch folder (tmpfs when there is one) and read back.
use std::path::PathBuf;

pub fn scratch(name: &str, data: &[u8]) -> PathBuf {
    let base = if std::path::Path::new("/dev/shm").is_dir() {
        PathBuf::from("/dev/shm")
    } else {
        std::env::temp_dir()
    };
    let dir = base.join(format!("rangebody-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch folder");
    let p = dir.join(name);
    std::fs::create_dir_all(p.parent().expect("a parent")).expect("scratch folder");
    std::fs::write(&p, data).expect("scratch file");
    p
}
