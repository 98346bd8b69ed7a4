//! What a stage may use of this machine's memory: each stage estimates what its parameters
//! need on its input before it starts, and refuses, with the estimate, what would not fit
//! (`--max-memory` raises or lowers the bound).

use crate::error::{Error, Result};

/// The bytes this machine has available now (`MemAvailable` of /proc/meminfo; without it,
/// 8 GiB).
pub fn available() -> u64 {
    std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("MemAvailable:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        })
        .map_or(8 << 30, |kib| kib * 1024)
}

/// A size for people: `3.2 GB`, `640 MB`.
pub fn human(bytes: u64) -> String {
    let b = bytes as f64;
    if b >= 1e9 {
        format!("{:.1} GB", b / 1e9)
    } else {
        format!("{:.0} MB", (b / 1e6).max(1.0))
    }
}

/// Refuses an estimate over `limit` bytes, naming the stage, the estimate and what it is
/// made of (`given`: the limit came from `--max-memory`, not from the machine).
pub fn check(stage: &str, bytes: u64, what: &str, limit: u64, given: bool) -> Result<()> {
    if bytes <= limit {
        return Ok(());
    }
    Err(Error::Param(format!(
        "{stage} would need about {} of memory ({what}), more than {}; choose coarser parameters, or pass --max-memory GB to run it anyway",
        human(bytes),
        if given {
            format!("--max-memory's {}", human(limit))
        } else {
            format!("the {} this machine has available", human(limit))
        }
    )))
}

/// `--max-memory GB`: gigabytes (10⁹ bytes), positive.
pub fn parse_gb(s: &str) -> std::result::Result<u64, String> {
    s.parse::<f64>()
        .ok()
        .filter(|g| g.is_finite() && *g > 0.0)
        .map(|g| (g * 1e9) as u64)
        .ok_or_else(|| format!("{s}: expected gigabytes, a number > 0"))
}

#[cfg(test)]
mod tests {
    #[test]
    fn refuses_over_the_limit_with_the_estimate() {
        assert!(super::check("fuse", 10, "x", 10, false).is_ok());
        let e = super::check(
            "fuse",
            268_000_000_000,
            "5.6e9 blocks",
            22_000_000_000,
            false,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("about 268.0 GB") && e.contains("22.0 GB this machine"),
            "{e}"
        );
        assert_eq!(super::parse_gb("0.5"), Ok(500_000_000));
        assert!(super::parse_gb("-1").is_err());
    }
}
