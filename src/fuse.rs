//! Fusion: the extended octree (Sakaguchi et al., MVA 1990) as a two-level sparse grid.
//!
//! Space is cut into blocks of 8 × 8 × 8 voxels. A block that every view agrees about is
//! one coarse leaf (all *space*, or all *object*); only blocks that the measured surface
//! crosses, or that the views disagree about, are split into voxels (a leaf block). Blocks
//! that no view sees are not stored (*unseen*). This is an octree with the levels between
//! block and voxel collapsed: the same labels and the same storage order (Morton-free
//! block keys, voxels in x-fastest order inside a block), at a fraction of a dense grid's
//! bytes, without pointer chasing.
//!
//! **Carving.** Each range image is a depth map in its camera. A voxel (or a whole block,
//! tested against a min/max pyramid of the depth map over its footprint) lies
//! * in front of the measured surface by more than the band (± `band` voxels): a
//!   *space* vote from that view: a structured-light point is measured only where camera
//!   and projector both see it, so the camera's line of sight to it is empty;
//! * behind it by more than the band: an *occluded* vote;
//! * at a pixel without a measurement: no space vote. A pixel lit by the projector whose code
//!   did not decode and a pixel in the projector's shadow both give no point, and neither
//!   says anything about the space in front of it (a shadowed surface may be there), so
//!   neither carves. Only pixels that the capture shows as *empty* (nothing lit and
//!   nothing visible: white and black frames both dark, see `View::empty`) carve their
//!   whole line of sight.
//!
//! **Labels.** *surface*: the voxel holds measured points (their mean, count, normal and
//! spread are kept: sub-voxel accuracy); *space*: at least one space vote; *object*: at
//! occluded votes (behind a measured surface) from views of at least `min_occluded` (3)
//! stations and no space vote; *unseen*: no
//! votes. A block whose voxels are only space and unseen is stored as one space leaf,
//! only object and unseen as one object leaf: unseen voxels there are air no view carved
//! (or solid no view saw through), and keeping them apart would split thousands of blocks
//! along the edges of the views' fields for nothing. **Conflicts**: points in
//! a voxel that more views see through (space votes) than measured it are outliers and
//! dropped. Points below the floor (plus one voxel) and out of the volume are removed.
//!
//! **Smoothing** (as the paper does before sampling): each surface point moves along its
//! normal by `smooth_weight` × the mean normal offset of its surface neighbours, for
//! `smooth_iterations` rounds.

use crate::rig::{Camera, Pose};
use ndarray::Array2;
use rayon::prelude::*;
use rustc_hash::{FxHashMap as HashMap, FxHashSet as HashSet};
use serde::{Deserialize, Serialize};

/// Block edge in voxels.
pub const B: usize = 8;
const B3: usize = B * B * B;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[repr(u8)]
pub enum Label {
    Unseen = 0,
    Space = 1,
    Surface = 2,
    Object = 3,
}

impl Label {
    pub fn from_u8(v: u8) -> Option<Label> {
        Some(match v {
            0 => Label::Unseen,
            1 => Label::Space,
            2 => Label::Surface,
            3 => Label::Object,
            _ => return None,
        })
    }
}

/// One range image as fusion sees it.
#[derive(Debug, Clone)]
pub struct View {
    pub name: String,
    /// Views of one group (a station at its several stage positions) see the same
    /// silhouettes: occluded votes count once per group.
    pub group: usize,
    /// The camera and its world → camera transform; None for foreign range data without a
    /// camera model: its points fuse, but it carves nothing.
    pub camera: Option<(Camera, Pose)>,
    /// `[rows, cols, 3]` world points, NaN where not measured (the range image).
    pub points: ndarray::Array3<f32>,
    /// Pixels known to see nothing (carve their whole line of sight), if known.
    pub empty: Option<Array2<u8>>,
}

/// Fusion parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FuseParams {
    /// Voxel edge (mm).
    pub voxel: f64,
    /// Half-width of the surface band, in voxels: within it a view neither carves nor
    /// occludes.
    pub band: f64,
    /// Floor height (mm): points below floor + one voxel are removed. None: no floor.
    pub floor: Option<f64>,
    pub smooth_iterations: u32,
    pub smooth_weight: f64,
    /// A voxel no view carved is object when views of at least this many groups (stations;
    /// at most as many as there are) see it behind their measured surface: the blind
    /// wedges behind one or two stations' silhouette edges, which no view can carve, are
    /// not solid. Measured on the four-station VHF rig: 2 gives IoU 0.943, 3 gives 0.981.
    #[serde(default = "three")]
    pub min_occluded: u32,
}

fn three() -> u32 {
    3
}

impl Default for FuseParams {
    fn default() -> Self {
        FuseParams {
            voxel: 1.0,
            band: 2.0,
            floor: None,
            smooth_iterations: 1,
            smooth_weight: 0.5,
            min_occluded: 3,
        }
    }
}

/// A surface voxel's measurement.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SurfacePoint {
    /// Voxel index (global).
    pub voxel: [i32; 3],
    /// Mean measured point (mm), after smoothing.
    pub point: [f32; 3],
    /// Unit normal, pointing out of the object.
    pub normal: [f32; 3],
    /// Number of measured points.
    pub count: u32,
    /// RMS distance of the points from their mean (mm).
    pub spread: f32,
}

/// The fused volume.
#[derive(Debug, Clone, PartialEq)]
pub struct Fused {
    /// World position of voxel (0, 0, 0)'s corner (mm).
    pub origin: [f64; 3],
    pub voxel: f64,
    /// Grid size in blocks.
    pub blocks: [usize; 3],
    /// Blocks with one label for all their voxels (space or object), by block key.
    pub coarse: Vec<([i32; 3], Label)>,
    /// Split blocks: key and B³ labels (x fastest).
    pub leaves: Vec<([i32; 3], Vec<u8>)>,
    pub surface: Vec<SurfacePoint>,
}

impl Fused {
    /// Bytes the labels take (coarse leaves and split blocks), against a dense grid of
    /// one byte per voxel.
    pub fn label_bytes(&self) -> (usize, usize) {
        let sparse = self.coarse.len() * (12 + 1) + self.leaves.len() * (12 + B3);
        let dense = self.blocks.iter().product::<usize>() * B3;
        (sparse, dense)
    }

    /// The label of a voxel (global index).
    pub fn label(&self, v: [i32; 3]) -> Label {
        let map = self.index();
        map.label(v)
    }

    /// A lookup table over the blocks.
    pub fn index(&self) -> FusedIndex<'_> {
        let mut coarse = HashMap::default();
        for (k, l) in &self.coarse {
            coarse.insert(*k, *l);
        }
        let mut leaves = HashMap::default();
        for (i, (k, _)) in self.leaves.iter().enumerate() {
            leaves.insert(*k, i);
        }
        FusedIndex {
            f: self,
            coarse,
            leaves,
        }
    }

    /// World centre of a voxel.
    pub fn centre(&self, v: [i32; 3]) -> [f64; 3] {
        [0, 1, 2].map(|k| self.origin[k] + (v[k] as f64 + 0.5) * self.voxel)
    }
}

pub struct FusedIndex<'a> {
    f: &'a Fused,
    coarse: HashMap<[i32; 3], Label>,
    leaves: HashMap<[i32; 3], usize>,
}

impl FusedIndex<'_> {
    pub fn label(&self, v: [i32; 3]) -> Label {
        let b = v.map(|c| c.div_euclid(B as i32));
        if let Some(l) = self.coarse.get(&b) {
            return *l;
        }
        if let Some(&i) = self.leaves.get(&b) {
            let l = v.map(|c| c.rem_euclid(B as i32) as usize);
            return Label::from_u8(self.f.leaves[i].1[l[0] + B * (l[1] + B * l[2])])
                .unwrap_or(Label::Unseen);
        }
        Label::Unseen
    }
}

/// Min/max pyramid of a depth map (NaN = no measurement): level k covers 2ᵏ × 2ᵏ pixels.
struct Pyramid {
    levels: Vec<(usize, usize, Vec<f32>, Vec<f32>, Vec<u8>)>, // w, h, min, max, all-valid
}

impl Pyramid {
    fn new(depth: &Array2<f32>, empty: Option<&Array2<u8>>) -> Pyramid {
        let (h, w) = depth.dim();
        let mut mn = vec![f32::INFINITY; w * h];
        let mut mx = vec![f32::NEG_INFINITY; w * h];
        let mut all = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let d = depth[(y, x)];
                let i = y * w + x;
                if d.is_finite() {
                    mn[i] = d;
                    mx[i] = d;
                    all[i] = 1;
                } else if empty.is_some_and(|e| e[(y, x)] != 0) {
                    // empty: the line of sight is free to infinity
                    mn[i] = f32::INFINITY;
                    mx[i] = f32::INFINITY;
                    all[i] = 1;
                }
            }
        }
        let mut levels = vec![(w, h, mn, mx, all)];
        while {
            let (w, h, ..) = levels.last().expect("one level");
            *w > 1 || *h > 1
        } {
            let (pw, ph, pmn, pmx, pall) = levels.last().expect("one level");
            let (w, h) = (pw.div_ceil(2), ph.div_ceil(2));
            let mut mn = vec![f32::INFINITY; w * h];
            let mut mx = vec![f32::NEG_INFINITY; w * h];
            let mut all = vec![1u8; w * h];
            for y in 0..h {
                for x in 0..w {
                    let i = y * w + x;
                    for (dy, dx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                        let (yy, xx) = (2 * y + dy, 2 * x + dx);
                        if yy < *ph && xx < *pw {
                            let j = yy * pw + xx;
                            mn[i] = mn[i].min(pmn[j]);
                            mx[i] = mx[i].max(pmx[j]);
                            all[i] &= pall[j];
                        }
                    }
                }
            }
            levels.push((w, h, mn, mx, all));
        }
        Pyramid { levels }
    }

    /// (min depth, max depth, every pixel measured or empty) over pixel box [x0, x1] × [y0, y1]
    /// (conservative: the covering cells of a level where the box spans ≤ 2 cells a side).
    fn query(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> (f32, f32, bool) {
        let span = (x1 - x0).max(y1 - y0) + 1;
        let mut k = 0;
        while (1usize << (k + 1)) <= span && k + 1 < self.levels.len() {
            k += 1;
        }
        let (w, h, mn, mx, all) = &self.levels[k];
        let (a0, b0, a1, b1) = (x0 >> k, y0 >> k, (x1 >> k).min(w - 1), (y1 >> k).min(h - 1));
        let (mut lo, mut hi, mut ok) = (f32::INFINITY, f32::NEG_INFINITY, true);
        for y in b0..=b1 {
            for x in a0..=a1 {
                let i = y * w + x;
                lo = lo.min(mn[i]);
                hi = hi.max(mx[i]);
                ok &= all[i] != 0;
            }
        }
        (lo, hi, ok)
    }
}

#[derive(Clone, Copy, PartialEq)]
enum BlockVote {
    None,
    Space,
    Occluded,
    Mixed,
}

struct PreparedView<'a> {
    v: &'a View,
    camera: &'a Camera,
    world_to_camera: Pose,
    depth: Array2<f32>,
    pyramid: Pyramid,
}

impl PreparedView<'_> {
    fn to_camera(&self, p: [f64; 3]) -> nalgebra::Vector3<f64> {
        self.world_to_camera
            .apply(&nalgebra::Vector3::new(p[0], p[1], p[2]))
    }
    /// Pixel (nearest) of a camera-frame point, if inside the image.
    fn pixel(&self, c: &nalgebra::Vector3<f64>) -> Option<(usize, usize)> {
        if c.z <= 1e-6 {
            return None;
        }
        let q = self.camera.project(c);
        let (x, y) = (q.x.round(), q.y.round());
        let (h, w) = self.depth.dim();
        (x >= 0.0 && y >= 0.0 && (x as usize) < w && (y as usize) < h)
            .then_some((x as usize, y as usize))
    }
}

/// The measured point of a range-image pixel (world mm), if any.
fn measured(points: &ndarray::Array3<f32>, y: usize, x: usize) -> Option<[f64; 3]> {
    let q = [points[(y, x, 0)], points[(y, x, 1)], points[(y, x, 2)]];
    q.iter().all(|c| c.is_finite()).then(|| q.map(|c| c as f64))
}

/// The memory [`fuse`] needs on these views with these parameters (bytes; an upper
/// bound within a small factor) and what it is made of. Per measured point above the floor
/// its copy and its surface voxel's sums (≈ 104 B), per block of B³ voxels over the points'
/// bounding box (padded as `fuse` pads it) its vote (64 B), per block holding points its
/// labels (≈ 600 B), per pixel of a view with a camera its depth map and pyramid (≈ 10 B).
pub fn estimate(views: &[View], p: &FuseParams) -> (u64, String) {
    let h = p.voxel;
    let floor_cut = p.floor.map(|f| f + h);
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    let (mut n, mut pixels) = (0u64, 0u64);
    for v in views {
        if v.camera.is_some() {
            pixels += (v.points.len() / 3) as u64;
        }
        for q in v
            .points
            .as_slice()
            .into_iter()
            .flat_map(|f| f.chunks_exact(3))
        {
            if q.iter().all(|c| c.is_finite()) && !floor_cut.is_some_and(|f| (q[2] as f64) < f) {
                n += 1;
                for k in 0..3 {
                    lo[k] = lo[k].min(q[k] as f64);
                    hi[k] = hi[k].max(q[k] as f64);
                }
            }
        }
    }
    if n == 0 {
        return (0, "no points".into());
    }
    let bl = B as f64 * h;
    let extent = [0, 1, 2].map(|k| hi[k] - lo[k]);
    let nb: f64 = extent
        .iter()
        .map(|e| ((e + 4.0 * bl) / bl).ceil() + 1.0)
        .product();
    let bytes = 104.0 * n as f64 + 64.0 * nb + 600.0 * nb.min(n as f64) + 10.0 * pixels as f64;
    (
        bytes.min(u64::MAX as f64) as u64,
        format!(
            "{n} points over {:.0} × {:.0} × {:.0} mm: {nb:.3e} blocks of {B}³ voxels of {h} mm",
            extent[0], extent[1], extent[2]
        ),
    )
}

/// Fuses range images into the extended octree.
pub fn fuse(views: &[View], p: &FuseParams) -> Result<Fused, String> {
    if !(p.voxel > 0.0 && p.voxel.is_finite()) {
        return Err(format!("voxel {} mm: must be positive", p.voxel));
    }
    let h = p.voxel;
    let floor_cut = p.floor.map(|f| f + h);
    // 1. measured points → surface voxels
    #[derive(Clone, Copy, Default)]
    struct Acc {
        sum: [f64; 3],
        sq: f64,
        n: u32,
        views: u64,
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let per_view: Vec<Vec<[f64; 3]>> = views
        .par_iter()
        .map(|v| {
            let cells: Vec<[f64; 3]> = match v.points.as_slice() {
                Some(flat) => flat
                    .chunks_exact(3)
                    .filter(|q| q.iter().all(|c| c.is_finite()))
                    .map(|q| [q[0] as f64, q[1] as f64, q[2] as f64])
                    .collect(),
                None => {
                    let (rows, cols, _) = v.points.dim();
                    (0..rows)
                        .flat_map(|y| (0..cols).filter_map(move |x| measured(&v.points, y, x)))
                        .collect()
                }
            };
            cells
                .into_iter()
                .filter(|q| !floor_cut.is_some_and(|f| q[2] < f))
                .collect::<Vec<_>>()
        })
        .collect();
    for q in per_view.iter().flatten() {
        for k in 0..3 {
            lo[k] = lo[k].min(q[k]);
            hi[k] = hi[k].max(q[k]);
        }
    }
    if per_view.iter().all(|v| v.is_empty()) {
        return Err("no measured points above the floor in the range images".into());
    }
    let pad = 2.0 * B as f64 * h;
    let origin = [0, 1, 2].map(|k| ((lo[k] - pad) / (B as f64 * h)).floor() * B as f64 * h);
    let blocks = [0, 1, 2].map(|k| (((hi[k] + pad - origin[k]) / (B as f64 * h)).ceil()) as usize);
    let key =
        |q: &[f64; 3]| -> [i32; 3] { [0, 1, 2].map(|k| ((q[k] - origin[k]) / h).floor() as i32) };
    let mut acc: HashMap<[i32; 3], Acc> = HashMap::default();
    for (vi, q) in per_view
        .iter()
        .enumerate()
        .flat_map(|(vi, v)| v.iter().map(move |q| (vi, q)))
    {
        let a = acc.entry(key(q)).or_default();
        for k in 0..3 {
            a.sum[k] += q[k];
        }
        a.sq += q.iter().map(|c| c * c).sum::<f64>();
        a.n += 1;
        a.views |= 1u64 << (vi % 64);
    }
    drop(per_view);
    // 2. views: depth maps and pyramids
    let prepared: Vec<PreparedView> = views
        .par_iter()
        .filter_map(|v| v.camera.as_ref().map(|c| (v, c)))
        .map(|(v, (camera, w2c))| {
            let (rows, cols, _) = v.points.dim();
            let mut depth = Array2::from_elem((rows, cols), f32::NAN);
            for y in 0..rows {
                for x in 0..cols {
                    if let Some(q) = measured(&v.points, y, x) {
                        let c = w2c.apply(&nalgebra::Vector3::from(q));
                        depth[(y, x)] = c.z as f32;
                    }
                }
            }
            let pyramid = Pyramid::new(&depth, v.empty.as_ref());
            PreparedView {
                v,
                camera,
                world_to_camera: *w2c,
                depth,
                pyramid,
            }
        })
        .collect();
    let band = p.band * h;
    // a rig of fewer stations cannot give more groups
    let n_groups = {
        let mut g: Vec<usize> = prepared.iter().map(|p| p.v.group).collect();
        g.sort();
        g.dedup();
        g.len() as u32
    };
    let min_occluded = p.min_occluded.clamp(1, n_groups.max(1));
    // per block holding measured points: a bit per voxel that holds some
    let mut surface_bits: HashMap<[i32; 3], [u64; B3 / 64]> = HashMap::default();
    for k in acc.keys() {
        let l = k.map(|c| c.rem_euclid(B as i32) as usize);
        let li = l[0] + B * (l[1] + B * l[2]);
        surface_bits
            .entry(k.map(|c| c.div_euclid(B as i32)))
            .or_insert([0; B3 / 64])[li / 64] |= 1u64 << (li % 64);
    }
    // 3. blocks
    let nb = blocks[0] * blocks[1] * blocks[2];
    let block_key = |i: usize| -> [i32; 3] {
        [
            (i % blocks[0]) as i32,
            ((i / blocks[0]) % blocks[1]) as i32,
            (i / (blocks[0] * blocks[1])) as i32,
        ]
    };
    let bl = B as f64 * h;
    // the vote of one view on a cube (`corner`, edge `size` mm); the pixel box grows by
    // `grow` pixels (sub-cubes: so that every voxel centre's pixel lies inside it despite
    // the lens distortion bending the cube's edges)
    let cube_votes = |corner: [f64; 3], size: f64, grow: f64, pv: &PreparedView| -> BlockVote {
        let mut zmin = f64::INFINITY;
        let mut zmax = f64::NEG_INFINITY;
        let (mut x0, mut y0, mut x1, mut y1) = (
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        );
        for c in 0..8 {
            let corner = [0, 1, 2].map(|k| corner[k] + ((c >> k) & 1) as f64 * size);
            let cc = pv.to_camera(corner);
            if cc.z <= 1e-6 {
                return BlockVote::None;
            }
            let q = pv.camera.project(&cc);
            zmin = zmin.min(cc.z);
            zmax = zmax.max(cc.z);
            x0 = x0.min(q.x);
            y0 = y0.min(q.y);
            x1 = x1.max(q.x);
            y1 = y1.max(q.y);
        }
        let (x0, y0, x1, y1) = (x0 - grow, y0 - grow, x1 + grow, y1 + grow);
        let (h_img, w_img) = pv.depth.dim();
        if x1 < 0.0 || y1 < 0.0 || x0 > (w_img - 1) as f64 || y0 > (h_img - 1) as f64 {
            return BlockVote::None;
        }
        let inside = x0 >= 0.0 && y0 >= 0.0 && x1 <= (w_img - 1) as f64 && y1 <= (h_img - 1) as f64;
        let c = |v: f64, n: usize| v.round().clamp(0.0, (n - 1) as f64) as usize;
        let (dmin, dmax, all) =
            pv.pyramid
                .query(c(x0, w_img), c(y0, h_img), c(x1, w_img), c(y1, h_img));
        if all && inside && zmax < dmin as f64 - band {
            BlockVote::Space
        } else if all && inside && zmin > dmax as f64 + band {
            BlockVote::Occluded
        } else if dmin.is_finite() || dmax.is_finite() || all {
            BlockVote::Mixed
        } else {
            BlockVote::None
        }
    };
    let block_votes = |bk: [i32; 3], pv: &PreparedView| -> BlockVote {
        let corner = [0, 1, 2].map(|k| origin[k] + bk[k] as f64 * bl);
        cube_votes(corner, bl, 0.0, pv)
    };
    // per-voxel votes in one view: (space, occluded)
    let voxel_vote = |centre: [f64; 3], pv: &PreparedView| -> (bool, bool) {
        let cc = pv.to_camera(centre);
        let Some((x, y)) = pv.pixel(&cc) else {
            return (false, false);
        };
        let d = pv.depth[(y, x)];
        if d.is_finite() {
            let d = d as f64;
            (cc.z < d - band, cc.z > d + band)
        } else if pv.v.empty.as_ref().is_some_and(|e| e[(y, x)] != 0) {
            (true, false)
        } else {
            (false, false)
        }
    };
    enum BlockOut {
        Unseen,
        Coarse(Label),
        Leaf(Vec<u8>, Vec<([i32; 3], u32)>), // labels, space votes of surface voxels
    }
    let outs: Vec<([i32; 3], BlockOut)> = (0..nb)
        .into_par_iter()
        .map(|i| {
            let bk = block_key(i);
            // out of the volume: entirely below the floor cut
            if floor_cut.is_some_and(|f| origin[2] + (bk[2] as f64 + 1.0) * bl <= f) {
                return (bk, BlockOut::Unseen);
            }
            let votes: Vec<BlockVote> = prepared.iter().map(|pv| block_votes(bk, pv)).collect();
            let bits = surface_bits.get(&bk);
            let has_surface = bits.is_some();
            let is_surface = |li: usize| bits.is_some_and(|b| b[li / 64] >> (li % 64) & 1 != 0);
            let straddles_floor = floor_cut.is_some_and(|f| origin[2] + bk[2] as f64 * bl < f);
            if !has_surface && !straddles_floor {
                if votes.iter().all(|v| *v == BlockVote::None) {
                    return (bk, BlockOut::Unseen);
                }
                if votes.contains(&BlockVote::Space) {
                    return (bk, BlockOut::Coarse(Label::Space));
                }
                let occluded = prepared
                    .iter()
                    .zip(&votes)
                    .filter(|(_, v)| **v == BlockVote::Occluded)
                    .fold(0u64, |g, (pv, _)| g | 1u64 << (pv.v.group % 64))
                    .count_ones();
                if !votes.contains(&BlockVote::Mixed) && occluded >= min_occluded {
                    return (bk, BlockOut::Coarse(Label::Object));
                }
            }
            let mut labels = vec![Label::Unseen as u8; B3];
            let mut surf_votes = Vec::new();
            // octants of 4³ voxels: a view mixed over the block may be all space or all
            // occluded over an octant (the answer its voxels would each give)
            const O: usize = B / 2;
            for oct in 0..8 {
                let o = [oct & 1, (oct >> 1) & 1, (oct >> 2) & 1].map(|c| c * O);
                let corner =
                    [0, 1, 2].map(|k| origin[k] + (bk[k] as f64 * B as f64 + o[k] as f64) * h);
                let ovotes: Vec<BlockVote> = prepared
                    .iter()
                    .zip(&votes)
                    .map(|(pv, bv)| match bv {
                        BlockVote::Mixed => match cube_votes(corner, O as f64 * h, 1.0, pv) {
                            BlockVote::Space => BlockVote::Space,
                            BlockVote::Occluded => BlockVote::Occluded,
                            _ => BlockVote::Mixed,
                        },
                        other => *other,
                    })
                    .collect();
                // a view that sees all of the octant as space decides its voxels without
                // measured points; elsewhere the first space vote does
                let oct_space = ovotes.contains(&BlockVote::Space);
                for lz in o[2]..o[2] + O {
                    for ly in o[1]..o[1] + O {
                        for lx in o[0]..o[0] + O {
                            let v = [
                                bk[0] * B as i32 + lx as i32,
                                bk[1] * B as i32 + ly as i32,
                                bk[2] * B as i32 + lz as i32,
                            ];
                            let centre = [0, 1, 2].map(|k| origin[k] + (v[k] as f64 + 0.5) * h);
                            let li = lx + B * (ly + B * lz);
                            if floor_cut.is_some_and(|f| centre[2] < f) && !is_surface(li) {
                                continue; // below the floor: out of the volume (unseen)
                            }
                            let surface = is_surface(li);
                            if !surface && oct_space {
                                labels[li] = Label::Space as u8;
                                continue;
                            }
                            let (mut sp, mut groups) = (0u32, 0u64);
                            for (pv, bv) in prepared.iter().zip(&ovotes) {
                                let g = 1u64 << (pv.v.group % 64);
                                match bv {
                                    BlockVote::None => {}
                                    BlockVote::Space => sp += 1,
                                    BlockVote::Occluded => groups |= g,
                                    BlockVote::Mixed => {
                                        let (s, o) = voxel_vote(centre, pv);
                                        sp += s as u32;
                                        if o {
                                            groups |= g;
                                        }
                                    }
                                }
                                if sp > 0 && !surface {
                                    break; // space whatever the other views say
                                }
                            }
                            let oc = groups.count_ones();
                            labels[li] = if surface {
                                surf_votes.push((v, sp));
                                Label::Surface as u8
                            } else if sp > 0 {
                                Label::Space as u8
                            } else if oc >= min_occluded {
                                Label::Object as u8
                            } else {
                                Label::Unseen as u8
                            };
                        }
                    }
                }
            }
            // uniform children merge into one coarse leaf (or nothing, when unseen); unseen
            // voxels go with the one other label of their block
            if surf_votes.is_empty() {
                let has = |l: Label| labels.contains(&(l as u8));
                match (has(Label::Space), has(Label::Object)) {
                    (false, false) => return (bk, BlockOut::Unseen),
                    (true, false) => return (bk, BlockOut::Coarse(Label::Space)),
                    (false, true) => return (bk, BlockOut::Coarse(Label::Object)),
                    (true, true) => {}
                }
            }
            (bk, BlockOut::Leaf(labels, surf_votes))
        })
        .collect();
    // 4. conflicts: points in voxels that more views see through than measured them
    let mut coarse = Vec::new();
    let mut leaves = Vec::new();
    let mut dropped = HashSet::default();
    for (bk, o) in outs {
        match o {
            BlockOut::Unseen => {}
            BlockOut::Coarse(l) => coarse.push((bk, l)),
            BlockOut::Leaf(mut labels, sv) => {
                for (v, sp) in sv {
                    let measured = acc[&v].views.count_ones();
                    if sp >= 2 && sp > measured {
                        let l = v.map(|c| c.rem_euclid(B as i32) as usize);
                        labels[l[0] + B * (l[1] + B * l[2])] = Label::Space as u8;
                        dropped.insert(v);
                    }
                }
                leaves.push((bk, labels));
            }
        }
    }
    // 5. surface points: mean, spread; normals by PCA of the neighbourhood, oriented
    // towards the cameras that measured them. Arrays over the sorted surface voxels, with
    // each voxel's 27-neighbourhood (itself included) as indices.
    let mut keys: Vec<[i32; 3]> = acc
        .keys()
        .filter(|k| !dropped.contains(*k))
        .copied()
        .collect();
    keys.par_sort_unstable();
    let index: HashMap<[i32; 3], u32> = keys
        .iter()
        .enumerate()
        .map(|(i, k)| (*k, i as u32))
        .collect();
    let accs: Vec<Acc> = keys.iter().map(|k| acc[k]).collect();
    drop(acc);
    let nbrs: Vec<Vec<u32>> = keys
        .par_iter()
        .map(|k| {
            let mut out = Vec::with_capacity(27);
            for dz in -1..=1 {
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        if let Some(&j) = index.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                            out.push(j);
                        }
                    }
                }
            }
            out
        })
        .collect();
    drop(index);
    let means: Vec<[f64; 3]> = accs
        .iter()
        .map(|a| {
            let n = a.n as f64;
            [a.sum[0] / n, a.sum[1] / n, a.sum[2] / n]
        })
        .collect();
    let centres: Vec<Option<nalgebra::Vector3<f64>>> = views
        .iter()
        .map(|v| {
            v.camera.as_ref().map(|(_, w2c)| {
                let r = w2c.r.transpose();
                -(r * w2c.t)
            })
        })
        .collect();
    // without cameras, normals point away from the centroid of the surface
    let centroid = {
        let n = means.len().max(1) as f64;
        means.iter().fold(nalgebra::Vector3::zeros(), |a, m| {
            a + nalgebra::Vector3::from(*m) / n
        })
    };
    let normal_of = |i: usize| -> [f64; 3] {
        let nb = &nbrs[i];
        let n = nb.len() as f64;
        let c = nb.iter().fold([0.0; 3], |a, &j| {
            let q = means[j as usize];
            [a[0] + q[0] / n, a[1] + q[1] / n, a[2] + q[2] / n]
        });
        let mut cov = nalgebra::Matrix3::<f64>::zeros();
        for &j in nb {
            let q = means[j as usize];
            let d = nalgebra::Vector3::new(q[0] - c[0], q[1] - c[1], q[2] - c[2]);
            cov += d * d.transpose();
        }
        let e = cov.symmetric_eigen();
        let mut nrm = e.eigenvectors.column(e.eigenvalues.imin()).into_owned();
        // towards the cameras that measured it
        let m = nalgebra::Vector3::from(means[i]);
        let a = &accs[i];
        let mut to_cam = nalgebra::Vector3::zeros();
        for (vi, cc) in centres.iter().enumerate() {
            if let Some(cc) = cc {
                if a.views & (1u64 << (vi % 64)) != 0 {
                    to_cam += (cc - m).normalize();
                }
            }
        }
        if to_cam.norm() < 1e-9 {
            to_cam = m - centroid;
        }
        if nrm.dot(&to_cam) < 0.0 {
            nrm = -nrm;
        }
        if nb.len() < 3 || !nrm.iter().all(|v| v.is_finite()) {
            let t = to_cam.normalize();
            return [t.x, t.y, t.z];
        }
        [nrm.x, nrm.y, nrm.z]
    };
    let normals: Vec<[f64; 3]> = (0..keys.len()).into_par_iter().map(normal_of).collect();
    let mut pts = means.clone();
    for _ in 0..p.smooth_iterations {
        pts = (0..keys.len())
            .into_par_iter()
            .map(|i| {
                let q = pts[i];
                let n = normals[i];
                let (mut s, mut c) = (0.0, 0.0);
                for &j in &nbrs[i] {
                    if j as usize == i {
                        continue;
                    }
                    let o = pts[j as usize];
                    s += (0..3).map(|k| (o[k] - q[k]) * n[k]).sum::<f64>();
                    c += 1.0;
                }
                let off = if c > 0.0 {
                    p.smooth_weight * s / c
                } else {
                    0.0
                };
                [0, 1, 2].map(|k| q[k] + off * n[k])
            })
            .collect();
    }
    let surface = (0..keys.len())
        .map(|i| {
            let a = &accs[i];
            let m = means[i];
            let n = a.n as f64;
            let var = (a.sq / n - m.iter().map(|c| c * c).sum::<f64>()).max(0.0);
            SurfacePoint {
                voxel: keys[i],
                point: pts[i].map(|c| c as f32),
                normal: normals[i].map(|c| c as f32),
                count: a.n,
                spread: var.sqrt() as f32,
            }
        })
        .collect();
    coarse.sort_by_key(|c| c.0);
    leaves.sort_by_key(|l| l.0);
    Ok(Fused {
        origin,
        voxel: h,
        blocks,
        coarse,
        leaves,
        surface,
    })
}

/// The surface of the fused solid as a closed triangle mesh: marching tetrahedra over the
/// voxel centres of a signed field. Within two voxels (in x, y and z) of a surface voxel
/// the field is a moving-least-squares distance from the measured points: at a grid point
/// x, with p its nearest measured point,
///
/// f(x) = Σᵢ wᵢ nᵢ·(x − pᵢ) / Σᵢ wᵢ,  wᵢ = exp(−|x − pᵢ|² / h²),
///
/// over the points pᵢ within reach whose normals nᵢ agree with p's (nᵢ·n_p ≥ 0.5, so the
/// two sides of a cleft are not averaged), h the voxel size: the mesh passes through the
/// measured points, not the voxel faces, and the field is continuous where the nearest
/// point changes (the nearest point's plane alone left steps, pits and ridges there).
/// Elsewhere the field is −2 voxels in object voxels and +2 voxels in space and unseen
/// ones, and smoothed where the measured points do not hold it (`smooth_unmeasured`):
/// where no view saw (toe clefts, the sole on the floor, a scan's cut top) the surface is
/// the labels' voxel staircase blurred by about 1.6 voxels, which keeps a cut top flat;
/// [`observed`] tells those vertices apart. The largest component is kept: closed and
/// manifold wherever the labels enclose the object. (Fairing the mesh's unobserved
/// vertices into a membrane was tried: it domed a cut scan's flat top, which is how the
/// anatomy fit tells where a scan ends.)
pub fn surface_mesh(f: &Fused) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    // The field is +2h wherever no object voxel and no measured point is near, with no
    // zero level there. It is computed on boxes of the grid: around each group of blocks
    // holding object voxels or measured points (blocks two blocks apart or closer are one
    // group: farther, no reach of the field — the points' ±2 voxels, the smoothing's 3 and
    // its sweeps' neighbours — joins them), with a margin of 8 grid points past its
    // blocks, clamped to the grid. Inside its box every value, sum and order is the whole
    // grid's, so the largest component found in the boxes is the whole grid's, triangle
    // for triangle; the demo's leg fused at 1 mm takes its box of 23 million points instead
    // of the grid's 930 million (stray points of the floor and the background spread the grid).
    let full = f.blocks.map(|b| b * B);
    let groups = block_groups(f, full);
    let most = groups.first().map_or(0, |g| g.2);
    let mut best: (Vec<[f32; 3]>, Vec<[u32; 3]>) = (Vec::new(), Vec::new());
    // the groups that could hold the largest component (a quarter of the most points and
    // blocks or more)
    for (lo, hi, weight) in groups {
        if weight * 4 < most {
            break;
        }
        let lo = lo.map(|c| c.saturating_sub(8));
        let hi = [0, 1, 2].map(|k| (hi[k] + 8).min(full[k]));
        let m = mesh_in_box(f, full, lo, hi);
        if m.1.len() > best.1.len() {
            best = m;
        }
    }
    best
}

/// The groups of blocks holding object voxels or measured points, blocks at most two
/// apart (in x, y and z) in one group: each group's box of grid points (global indices,
/// `lo..hi`, without margin) and weight (its measured points and object blocks), the
/// heaviest first.
fn block_groups(f: &Fused, full: [usize; 3]) -> Vec<([usize; 3], [usize; 3], usize)> {
    let mut weight: HashMap<[i32; 3], usize> = HashMap::default();
    for (k, l) in &f.coarse {
        if *l == Label::Object {
            *weight.entry(*k).or_insert(0) += 1;
        }
    }
    for (k, ls) in &f.leaves {
        if ls.contains(&(Label::Object as u8)) {
            *weight.entry(*k).or_insert(0) += 1;
        }
    }
    for s in &f.surface {
        if (0..3).all(|k| s.voxel[k] >= 0 && (s.voxel[k] as usize) < full[k]) {
            *weight
                .entry(s.voxel.map(|c| c.div_euclid(B as i32)))
                .or_insert(0) += 1;
        }
    }
    let mut keys: Vec<[i32; 3]> = weight.keys().copied().collect();
    keys.sort_unstable();
    let mut seen: HashMap<[i32; 3], bool> = keys.iter().map(|k| (*k, false)).collect();
    let mut groups = Vec::new();
    for start in keys {
        if seen[&start] {
            continue;
        }
        seen.insert(start, true);
        let (mut lo, mut hi, mut w) = (start, start, 0usize);
        let mut stack = vec![start];
        while let Some(k) = stack.pop() {
            w += weight[&k];
            for c in 0..3 {
                lo[c] = lo[c].min(k[c]);
                hi[c] = hi[c].max(k[c]);
            }
            for dz in -2..=2 {
                for dy in -2..=2 {
                    for dx in -2..=2 {
                        let m = [k[0] + dx, k[1] + dy, k[2] + dz];
                        if let Some(v) = seen.get_mut(&m) {
                            if !*v {
                                *v = true;
                                stack.push(m);
                            }
                        }
                    }
                }
            }
        }
        let b = B as i32;
        groups.push((
            lo.map(|c| (c * b).max(0) as usize),
            [0, 1, 2].map(|c| (((hi[c] + 1) * b) as usize).min(full[c])),
            w,
        ));
    }
    groups.sort_by_key(|g| std::cmp::Reverse(g.2));
    groups
}

/// The fused surface's largest component over the box `lo..hi` of the grid of `full`
/// points (see [`surface_mesh`]).
fn mesh_in_box(
    f: &Fused,
    full: [usize; 3],
    lo: [usize; 3],
    hi: [usize; 3],
) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let h = f.voxel as f32;
    let far = 2.0 * h;
    let n = [0, 1, 2].map(|k| hi[k] - lo[k]);
    log::debug!("surface mesh: the field on {n:?} of the grid's {full:?} points, from {lo:?}");
    let mut field = vec![far; n[0] * n[1] * n[2]];
    // a global grid point's index in the box (callers keep it inside)
    let at = |x: usize, y: usize, z: usize| (x - lo[0]) + n[0] * ((y - lo[1]) + n[1] * (z - lo[2]));
    // (blocks of other groups, outside the box, are not this box's)
    let inside = |k: &[i32; 3]| {
        (0..3).all(|c| k[c] >= 0 && k[c] as usize * B >= lo[c] && (k[c] as usize + 1) * B <= hi[c])
    };
    for (k, l) in &f.coarse {
        if *l == Label::Object && inside(k) {
            let k = k.map(|c| c as usize);
            for z in 0..B {
                for y in 0..B {
                    for x in 0..B {
                        field[at(k[0] * B + x, k[1] * B + y, k[2] * B + z)] = -far;
                    }
                }
            }
        }
    }
    for (k, ls) in &f.leaves {
        if !inside(k) {
            continue;
        }
        let k = k.map(|c| c as usize);
        for z in 0..B {
            for y in 0..B {
                for x in 0..B {
                    if ls[x + B * (y + B * z)] == Label::Object as u8 {
                        field[at(k[0] * B + x, k[1] * B + y, k[2] * B + z)] = -far;
                    }
                }
            }
        }
    }
    // the field near the measured points, slab by slab of grid planes (each slab writes
    // only its own planes, and sums its points in their stored order: the same field on
    // any number of threads)
    let plane = n[0] * n[1];
    let mut by_z: Vec<Vec<u32>> = vec![Vec::new(); n[2]];
    for (j, s) in f.surface.iter().enumerate() {
        if (lo[2] as i32..hi[2] as i32).contains(&s.voxel[2]) {
            by_z[s.voxel[2] as usize - lo[2]].push(j as u32);
        }
    }
    const SLAB: usize = 4;
    let sigma2 = h * h;
    // the grid points the measured points hold (the rest are smoothed)
    let mut measured = vec![false; field.len()];
    field
        .par_chunks_mut(plane * SLAB)
        .zip(measured.par_chunks_mut(plane * SLAB))
        .enumerate()
        .for_each(|(c, (chunk, set))| {
            // the slab's planes, global z0..z1
            let z0 = lo[2] + c * SLAB;
            let z1 = z0 + chunk.len() / plane;
            let points: Vec<u32> = (z0.saturating_sub(2).max(lo[2])..(z1 + 2).min(hi[2]))
                .flat_map(|z| by_z[z - lo[2]].iter().copied())
                .collect();
            // each grid point's offsets from the points within two voxels (in x, y, z)
            let around = |j: u32, visit: &mut dyn FnMut(usize, [f32; 3])| {
                let s = &f.surface[j as usize];
                for dz in -2..=2i32 {
                    let z = s.voxel[2] + dz;
                    if z < z0 as i32 || z >= z1 as i32 {
                        continue;
                    }
                    for dy in -2..=2i32 {
                        for dx in -2..=2i32 {
                            let v = [s.voxel[0] + dx, s.voxel[1] + dy, z];
                            if (0..2).any(|k| v[k] < lo[k] as i32 || v[k] as usize >= hi[k]) {
                                continue;
                            }
                            let c = f.centre(v);
                            let d = [0, 1, 2].map(|k| (c[k] - s.point[k] as f64) as f32);
                            let i = (v[0] as usize - lo[0])
                                + n[0] * ((v[1] as usize - lo[1]) + n[1] * (z as usize - z0));
                            visit(i, d);
                        }
                    }
                }
            };
            let d2 = |d: [f32; 3]| d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            // the nearest measured point of each grid point
            let mut best = vec![(f32::INFINITY, u32::MAX); chunk.len()];
            for &j in &points {
                around(j, &mut |i, d| {
                    if d2(d) < best[i].0 {
                        best[i] = (d2(d), j);
                    }
                });
            }
            // the Gaussian-weighted mean of the signed distances from the tangent planes of
            // the points whose normals agree with the nearest one's (the two sides of a
            // thin part or a cleft are not averaged): continuous where the nearest point
            // changes, so no step, pit or ridge where two points' planes disagree
            let mut acc = vec![[0f32; 2]; chunk.len()];
            for &j in &points {
                let sn = f.surface[j as usize].normal;
                around(j, &mut |i, d| {
                    let m = f.surface[best[i].1 as usize].normal;
                    if m[0] * sn[0] + m[1] * sn[1] + m[2] * sn[2] < 0.5 {
                        return;
                    }
                    let w = (-d2(d) / sigma2).exp();
                    acc[i][0] += w * (d[0] * sn[0] + d[1] * sn[1] + d[2] * sn[2]);
                    acc[i][1] += w;
                });
            }
            for ((v, a), m) in chunk.iter_mut().zip(&acc).zip(set.iter_mut()) {
                if a[1] > 0.0 {
                    *v = (a[0] / a[1]).clamp(-far, far);
                    *m = a[1] >= HELD_SUPPORT;
                }
            }
        });
    // (the grid planes above the highest measured point keep the labels' terraces)
    let top = f.surface.iter().map(|s| s.voxel[2]).max().unwrap_or(-1);
    smooth_unmeasured(&mut field, &measured, (lo, hi), full, top);
    // no zero level within SNAP of a grid point: the vertices of all the edges at such a
    // point would be one point, and their zero-area triangles outlast the remesher (the
    // smoothing's means hit exactly 0 where the labels split evenly: 12 such faces on a
    // reshaped foot's toe web, five of them turned over when it was bent)
    let snap = SNAP * h;
    field.par_iter_mut().with_min_len(1 << 16).for_each(|v| {
        if v.abs() < snap {
            *v = if *v < 0.0 { -snap } else { snap };
        }
    });
    let grid = crate::geometry::Grid {
        origin: [0, 1, 2].map(|k| f.origin[k] + 0.5 * f.voxel),
        h: f.voxel,
        dims: n,
    };
    let (v, t) = crate::geometry::iso_surface_at(&grid, lo, &field);
    // the outer skin: the level set also rings small pockets of unlabelled voxels
    crate::geometry::largest_component(&v, &t)
}

/// The measured points' summed weight `Σ wᵢ` at which a grid point's field is held: a
/// surface sampled once per voxel gives `Σ ≈ π e^{−d²/h²}`, so 1 holds the points within
/// about a voxel of it, the corners of the cells its zero level crosses. Farther, at the
/// edge of what the views saw, the field extrapolates a few grazing points' planes, and
/// there it is smoothed with the unseen part (on the foot-shaped subject: the fused
/// mesh's faces > 30° off the true skin from 1.13 to 0.69 %, the sole's flakes gone).
const HELD_SUPPORT: f32 = 1.0;
/// The field's least magnitude, in voxels (see `surface_mesh`): a zero level crosses an
/// edge of the grid no nearer than 1 % of it to either end.
const SNAP: f32 = 0.02;
/// Grid points within this many of a sign change the labels made are smoothed.
const SMOOTH_REACH: i64 = 3;
/// Jacobi sweeps of the six-neighbour mean: a Gaussian blur of σ ≈ √(sweeps / 3) voxels.
const SMOOTH_SWEEPS: usize = 8;

/// Smooths where the measured points do not hold the field (`measured`, see
/// [`HELD_SUPPORT`]; what the views did not see: toe clefts, the sole on the floor, a cut
/// top): there the field is the labels' ±2h, whose zero level is a voxel staircase. The
/// grid points within [`SMOOTH_REACH`] of a sign change with an end not held take
/// [`SMOOTH_SWEEPS`] Jacobi sweeps of the mean of their six neighbours, the held ones
/// fixed: the staircase becomes a surface blurred by about 1.6 voxels that meets the
/// measured one where the views stop; a flat cap stays flat (its rim rounded by about as
/// much). Grid planes less than [`SMOOTH_REACH`] below `top` (the highest measured
/// point's plane), and above it, are left as they are: nothing there was seen, and the
/// labels' flat terraces are how [`crate::geometry::crop::coverage`] tells a scan's cut
/// top from a rounded end (blurred, the reshaped foot cut at 150 mm kept 37 % of its top
/// 6 mm flat against the 40 % it asks, and a foot cut there was fitted with a knee).
/// Double-buffered over a fixed list, so the same field on any number of threads.
fn smooth_unmeasured(
    field: &mut [f32],
    measured: &[bool],
    (lo, hi): ([usize; 3], [usize; 3]),
    full: [usize; 3],
    top: i32,
) {
    // `field` is the box lo..hi of the grid of `full` points; indices below are the
    // box's, coordinates the grid's
    let n = [0, 1, 2].map(|k| hi[k] - lo[k]);
    let at = |x: usize, y: usize, z: usize| x + n[0] * (y + n[1] * z);
    let plane = n[0] * n[1];
    let coords = |i: usize| (i % n[0], (i / n[0]) % n[1], i / plane);
    // the points next to a sign change along x, y or z with an unmeasured end
    let seeds: Vec<usize> = (0..field.len())
        .into_par_iter()
        .with_min_len(1 << 14)
        .filter(|&i| {
            let (x, y, z) = coords(i);
            let step =
                |j: usize| (field[i] < 0.0) != (field[j] < 0.0) && !(measured[i] && measured[j]);
            (x + 1 < n[0] && step(i + 1))
                || (y + 1 < n[1] && step(i + n[0]))
                || (z + 1 < n[2] && step(i + plane))
        })
        .collect();
    if seeds.is_empty() {
        return;
    }
    // every grid point within SMOOTH_REACH (a box) of a seed
    let mut near = vec![false; field.len()];
    let r = SMOOTH_REACH as usize;
    let span = |c: usize, k: usize| c.saturating_sub(r)..=(c + r).min(n[k] - 1);
    for &i in &seeds {
        let (x, y, z) = coords(i);
        for c in span(z, 2) {
            for b in span(y, 1) {
                near[at(0, b, c) + x.saturating_sub(r)..=at(0, b, c) + (x + r).min(n[0] - 1)]
                    .fill(true);
            }
        }
    }
    // the free points: near a seed, not measured, not on the grid's faces
    let free: Vec<usize> = (0..field.len())
        .into_par_iter()
        .with_min_len(1 << 14)
        .filter(|&i| {
            let (x, y, z) = coords(i);
            let (x, y, z) = (x + lo[0], y + lo[1], z + lo[2]);
            near[i]
                && !measured[i]
                && (z as i64) + SMOOTH_REACH <= top as i64
                && x > 0
                && y > 0
                && z > 0
                && x + 1 < full[0]
                && y + 1 < full[1]
                && z + 1 < full[2]
        })
        .collect();
    let mut next = vec![0f32; free.len()];
    for _ in 0..SMOOTH_SWEEPS {
        next.par_iter_mut()
            .zip(free.par_iter())
            .with_min_len(4096)
            .for_each(|(v, &i)| {
                let f = &*field;
                *v =
                    (f[i - 1] + f[i + 1] + f[i - n[0]] + f[i + n[0]] + f[i - plane] + f[i + plane])
                        / 6.0;
            });
        for (&i, &v) in free.iter().zip(&next) {
            field[i] = v;
        }
    }
}

/// The fused solid's closed surface as `run fuse` stores it (`/fusion/mesh`): the mesh of
/// [`surface_mesh`] and which of its vertices a view measured ([`observed`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SurfaceMesh {
    /// Vertices, world mm.
    pub vertices: Vec<[f32; 3]>,
    /// Triangles, outward by the right-hand rule.
    pub triangles: Vec<[u32; 3]>,
    /// Per vertex: within 1.5 voxels of a measured surface point.
    pub observed: Vec<bool>,
}

impl SurfaceMesh {
    /// The surface of `f`: [`surface_mesh`] and [`observed`].
    pub fn of(f: &Fused) -> Self {
        let (vertices, triangles) = surface_mesh(f);
        let observed = observed(f, &vertices);
        SurfaceMesh {
            vertices,
            triangles,
            observed,
        }
    }
}

/// Whether each of `vertices` lies within one and a half voxels of a measured surface
/// point: the part of the fused surface a view saw; the rest closes what no view saw.
pub fn observed(f: &Fused, vertices: &[[f32; 3]]) -> Vec<bool> {
    let near = crate::geometry::quality::Near::new(
        f.surface.iter().map(|s| s.point.map(f64::from)),
        1.5 * f.voxel,
    );
    vertices
        .par_iter()
        .map(|v| near.any(v.map(f64::from)))
        .collect()
}
