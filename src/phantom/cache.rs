//! A built VHF phantom kept on disk, for runs that build the same phantom many times (a
//! test suite's simulated captures, a batch of warped subjects): `RANGEBODY_PHANTOM_CACHE=DIR`.
//!
//! Building the phantom (voxelising 40 bones and muscles, four exact distance transforms,
//! marching tetrahedra) takes about 4.5 s of the 10 s that `simulate --phantom vhf --crop
//! 100` takes on 2 cores; reading it back takes about 0.1 s. The file is the phantom bit for
//! bit (every f32 and f64 as its bits), so a run from the cache writes the same bytes as one
//! without it.
//!
//! Its name is the SHA-256 of what the phantom is built from: the format's version, this
//! program (its version, git commit and the executable's size and modification time, so
//! that a rebuilt program never reads an older one's phantom), the parameters, and the
//! names and contents of the data's STL files. The file ends with the SHA-256 of its
//! payload: a truncated or damaged file is built again (and rewritten), never read. Written
//! to a temporary file and renamed, so that two processes building the same phantom at once
//! each leave a whole file.
//!
//! Only a phantom whose meshes are positions and triangles alone (no normals, colours or
//! attributes: the VHF phantom's) is kept; another is built every time.

use super::{Joint, Part, Phantom, PhantomParams};
use crate::error::Result;
use converters::{PointCloud, TriMesh};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// The environment variable naming the cache's folder (no cache without it).
pub const ENV: &str = "RANGEBODY_PHANTOM_CACHE";
const MAGIC: &[u8] = b"rangebody phantom cache 1\n";

/// [`super::vhf`], read from the cache folder `RANGEBODY_PHANTOM_CACHE` names when it holds
/// this phantom, else built (and kept there).
pub fn vhf(data: &Path, p: &PhantomParams) -> Result<Phantom> {
    let Some(dir) = std::env::var_os(ENV).filter(|d| !d.is_empty()) else {
        return super::vhf(data, p);
    };
    let dir = PathBuf::from(dir);
    let file = match key(data, p) {
        Ok(k) => dir.join(format!("vhf-{k}.bin")),
        Err(e) => {
            log::debug!("phantom cache: no key ({e}); building the phantom");
            return super::vhf(data, p);
        }
    };
    if let Ok(bytes) = std::fs::read(&file) {
        match decode(&bytes) {
            Some(ph) => {
                log::debug!("phantom cache: read {}", file.display());
                return Ok(ph);
            }
            None => log::warn!(
                "phantom cache: {} is damaged; building the phantom again",
                file.display()
            ),
        }
    }
    let ph = super::vhf(data, p)?;
    if let Some(bytes) = encode(&ph) {
        let tmp = dir.join(format!(".vhf-{}.tmp", crate::archive::sidecar::unique()));
        let kept = std::fs::create_dir_all(&dir)
            .and_then(|_| std::fs::write(&tmp, &bytes))
            .and_then(|_| std::fs::rename(&tmp, &file));
        match kept {
            Ok(()) => {
                log::debug!("phantom cache: wrote {}", file.display());
                prune(&dir);
            }
            Err(e) => {
                let _ = std::fs::remove_file(&tmp);
                log::warn!("phantom cache: cannot write {}: {e}", file.display())
            }
        }
    }
    Ok(ph)
}

/// How many phantoms the folder keeps (the newest; each is about 20 MB, and every rebuilt
/// program writes its own).
const KEEP: usize = 4;

/// Removes all but the [`KEEP`] newest phantoms from the folder.
fn prune(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let mut files: Vec<(std::time::SystemTime, PathBuf)> = entries
        .flatten()
        .filter(|e| {
            let n = e.file_name();
            let n = n.to_string_lossy();
            n.starts_with("vhf-") && n.ends_with(".bin")
        })
        .filter_map(|e| Some((e.metadata().ok()?.modified().ok()?, e.path())))
        .collect();
    files.sort();
    for (_, f) in files.iter().rev().skip(KEEP) {
        let _ = std::fs::remove_file(f);
    }
}

/// The cache file's key: see the module docs.
fn key(data: &Path, p: &PhantomParams) -> std::io::Result<String> {
    let mut h = Sha256::new();
    h.update(MAGIC);
    h.update(env!("CARGO_PKG_VERSION"));
    h.update(option_env!("RANGEBODY_GIT_COMMIT").unwrap_or("unknown"));
    let exe = std::fs::metadata(std::env::current_exe()?)?;
    h.update(exe.len().to_le_bytes());
    let mtime = exe
        .modified()?
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    h.update(mtime.to_le_bytes());
    h.update(serde_json::to_string(p).unwrap_or_default());
    for sub in ["bones", "muscles"] {
        let mut files: Vec<PathBuf> = std::fs::read_dir(data.join(sub))?
            .flatten()
            .map(|e| e.path())
            .filter(|f| f.extension().is_some_and(|e| e.eq_ignore_ascii_case("stl")))
            .collect();
        files.sort();
        for f in files {
            let bytes = std::fs::read(&f)?;
            h.update(f.file_name().unwrap_or_default().as_encoded_bytes());
            h.update((bytes.len() as u64).to_le_bytes());
            h.update(&bytes);
        }
    }
    Ok(crate::archive::sidecar::hex(&h.finalize()))
}

/// The phantom as bytes (`None` when a mesh carries more than positions and triangles).
pub fn encode(ph: &Phantom) -> Option<Vec<u8>> {
    let mut w = Vec::new();
    w.extend_from_slice(MAGIC);
    mesh(&mut w, &ph.skin)?;
    u64_(&mut w, ph.parts.len() as u64);
    for part in &ph.parts {
        str_(&mut w, &part.name);
        mesh(&mut w, &part.mesh)?;
    }
    u64_(&mut w, ph.joints.len() as u64);
    for j in &ph.joints {
        str_(&mut w, &j.name);
        for v in j.centre.iter().chain(&j.axis) {
            u64_(&mut w, v.to_bits());
        }
    }
    u64_(&mut w, ph.landmarks.len() as u64);
    for (n, p) in &ph.landmarks {
        str_(&mut w, n);
        for v in p {
            u64_(&mut w, v.to_bits());
        }
    }
    str_(&mut w, &ph.attribution);
    str_(&mut w, &ph.source);
    u64_(&mut w, ph.dorsiflexion.to_bits());
    let sum = Sha256::digest(&w[MAGIC.len()..]);
    w.extend_from_slice(&sum);
    Some(w)
}

/// The phantom from [`encode`]'s bytes (`None` when they are not a whole, intact file).
pub fn decode(b: &[u8]) -> Option<Phantom> {
    let body = b.strip_prefix(MAGIC)?;
    let (payload, sum) = body.split_at(body.len().checked_sub(32)?);
    if Sha256::digest(payload).as_slice() != sum {
        return None;
    }
    let mut r = Reader(payload);
    let skin = r.mesh()?;
    let parts = (0..r.len(1)?)
        .map(|_| {
            Some(Part {
                name: r.str()?,
                mesh: r.mesh()?,
            })
        })
        .collect::<Option<Vec<_>>>()?;
    let joints = (0..r.len(1)?)
        .map(|_| {
            let name = r.str()?;
            let v = r.f64s::<6>()?;
            Some(Joint {
                name,
                centre: [v[0], v[1], v[2]],
                axis: [v[3], v[4], v[5]],
            })
        })
        .collect::<Option<Vec<_>>>()?;
    let landmarks = (0..r.len(1)?)
        .map(|_| Some((r.str()?, r.f64s::<3>()?)))
        .collect::<Option<Vec<_>>>()?;
    let ph = Phantom {
        skin,
        parts,
        joints,
        landmarks,
        attribution: r.str()?,
        source: r.str()?,
        dorsiflexion: f64::from_bits(r.u64()?),
    };
    r.0.is_empty().then_some(ph)
}

fn u64_(w: &mut Vec<u8>, v: u64) {
    w.extend_from_slice(&v.to_le_bytes());
}

fn str_(w: &mut Vec<u8>, s: &str) {
    u64_(w, s.len() as u64);
    w.extend_from_slice(s.as_bytes());
}

fn mesh(w: &mut Vec<u8>, m: &TriMesh) -> Option<()> {
    let pc = &m.points;
    if pc.normals.is_some()
        || pc.colors.is_some()
        || !pc.scalars.is_empty()
        || !m.cell_data.is_empty()
    {
        return None;
    }
    u64_(w, pc.positions.len() as u64);
    for v in pc.positions.iter().flatten() {
        w.extend_from_slice(&v.to_bits().to_le_bytes());
    }
    u64_(w, m.triangles.len() as u64);
    for v in m.triangles.iter().flatten() {
        w.extend_from_slice(&v.to_le_bytes());
    }
    Some(())
}

struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn take(&mut self, n: usize) -> Option<&[u8]> {
        if self.0.len() < n {
            return None;
        }
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        Some(a)
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
    /// A count of items of at least `size` bytes each, no more than the bytes left hold.
    fn len(&mut self, size: usize) -> Option<usize> {
        let n = usize::try_from(self.u64()?).ok()?;
        (n.checked_mul(size)? <= self.0.len()).then_some(n)
    }
    fn str(&mut self) -> Option<String> {
        let n = self.len(1)?;
        String::from_utf8(self.take(n)?.to_vec()).ok()
    }
    fn f64s<const N: usize>(&mut self) -> Option<[f64; N]> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = f64::from_bits(self.u64()?);
        }
        Some(out)
    }
    fn mesh(&mut self) -> Option<TriMesh> {
        let n = self.len(12)?;
        let positions = self
            .take(12 * n)?
            .chunks_exact(12)
            .map(|c| {
                [0, 4, 8]
                    .map(|k| f32::from_bits(u32::from_le_bytes(c[k..k + 4].try_into().unwrap())))
            })
            .collect();
        let n = self.len(12)?;
        let triangles = self
            .take(12 * n)?
            .chunks_exact(12)
            .map(|c| [0, 4, 8].map(|k| u32::from_le_bytes(c[k..k + 4].try_into().unwrap())))
            .collect();
        Some(TriMesh {
            points: PointCloud {
                positions,
                ..Default::default()
            },
            triangles,
            cell_data: vec![],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn same(a: &Phantom, b: &Phantom) {
        assert_eq!(a.skin, b.skin);
        assert_eq!(a.parts.len(), b.parts.len());
        for (x, y) in a.parts.iter().zip(&b.parts) {
            assert_eq!((&x.name, &x.mesh), (&y.name, &y.mesh));
        }
        assert_eq!(a.joints, b.joints);
        assert_eq!(a.landmarks, b.landmarks);
        assert_eq!(
            (&a.attribution, &a.source, a.dorsiflexion.to_bits()),
            (&b.attribution, &b.source, b.dorsiflexion.to_bits())
        );
    }

    #[test]
    fn a_phantom_comes_back_bit_for_bit_and_a_damaged_file_is_refused() {
        let mut ph = super::super::analytic(10.0);
        ph.landmarks
            .push(("toe1".into(), [1.0 / 3.0, -0.0, 1e-300]));
        ph.dorsiflexion = 0.1 + 0.2;
        let b = encode(&ph).expect("the analytic phantom is positions and triangles");
        same(&decode(&b).unwrap(), &ph);
        // truncated, one bit flipped anywhere, or trailing bytes: refused
        assert!(decode(&b[..b.len() - 1]).is_none());
        for at in [MAGIC.len(), b.len() / 2, b.len() - 1] {
            let mut bad = b.clone();
            bad[at] ^= 1;
            assert!(decode(&bad).is_none(), "bit flipped at {at} of {}", b.len());
        }
        let mut long = b.clone();
        long.push(0);
        assert!(decode(&long).is_none());
        // a mesh with more than positions and triangles is not kept
        ph.skin.points.normals = Some(vec![[0.0, 0.0, 1.0]; ph.skin.points.positions.len()]);
        assert!(encode(&ph).is_none());
    }
}
