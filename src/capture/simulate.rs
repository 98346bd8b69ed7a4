//! The capture simulator: renders the pattern frames a real station would record of a
//! known scene, so that every later stage can be judged against the truth.
//!
//! Per camera pixel, one ray (through the undistorted pixel centre) is cast into the
//! scene (a triangle mesh in a BVH, and optionally a floor plane). At the hit point the
//! projector's pixel coordinate is found by projecting into the projector (with its
//! distortion), and a shadow ray towards the projector centre decides whether the
//! projector lights it. The pixel value of every frame is
//!
//! `albedo · (ambient + gain · cos θ · (d₀ / d)² · pattern(u, v))`, then camera blur,
//! Gaussian sensor noise and quantisation,
//!
//! where `pattern` is the frame's stripe pattern blurred by the projector's defocus
//! (Gaussian, σ in projector pixels; integrated by 5-point Gauss–Hermite quadrature),
//! θ the angle of incidence and d the distance to the projector. Geometry is computed
//! once per capture (and each lit pixel's blurred stripe as a mask of quadrature nodes per
//! bit); a frame is then a lookup, the blur, the noise and the quantisation per pixel, in
//! bands of rows held in small buffers, the frames in parallel. The noise of each pixel and frame
//! comes from a counter-based generator keyed by the seed, so the result does not depend
//! on the thread count.

use super::{Axis, Capture, CodeKind, FrameLayout, FrameRole, Frames};
use crate::rig::Station;
use nalgebra::Vector3;
use ndarray::Array3;
use parry3d::query::{Ray, RayCast};
use parry3d::shape::TriMesh;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Rendering parameters (grey levels are 8-bit digital numbers).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SimParams {
    /// Diffuse reflectance of the subject (skin ≈ 0.5–0.6).
    pub albedo: f64,
    /// Reflectance of the floor.
    pub floor_albedo: f64,
    /// Ambient light, DN for a white (albedo 1) surface.
    pub ambient: f64,
    /// Projector brightness: DN for a white surface at normal incidence at `reference_distance`.
    pub gain: f64,
    /// Distance (mm) at which `gain` holds; irradiance falls with the inverse square.
    pub reference_distance: f64,
    /// Projector defocus, Gaussian σ in projector pixels.
    pub projector_blur: f64,
    /// Camera defocus, Gaussian σ in camera pixels.
    pub camera_blur: f64,
    /// Sensor noise σ in DN.
    pub noise: f64,
    pub seed: u64,
}

impl Default for SimParams {
    fn default() -> Self {
        SimParams {
            albedo: 0.55,
            floor_albedo: 0.3,
            ambient: 10.0,
            gain: 400.0,
            reference_distance: 800.0,
            projector_blur: 0.5,
            camera_blur: 0.5,
            noise: 1.0,
            seed: 1,
        }
    }
}

/// What the camera sees.
pub struct Scene {
    /// The subject as parry3d's mesh: [`Scene::mesh`].
    mesh: std::sync::OnceLock<TriMesh>,
    /// The subject's corners (world mm) and triangles.
    vertices: Vec<[f64; 3]>,
    triangles: Vec<[u32; 3]>,
    /// Height of a floor plane (z = floor), if any.
    pub floor: Option<f64>,
    /// Chessboards printed on the subject's surface (world frame): their squares replace
    /// the subject's albedo (reference objects for calibration).
    pub boards: Vec<crate::calibrate::reference::Board>,
}

/// Albedo of the printed squares (dark, light).
const BOARD_ALBEDO: (f64, f64) = (0.08, 0.8);

impl Scene {
    /// The printed albedo at a surface point, if it lies on a board.
    fn board_albedo(&self, q: &Vector3<f64>) -> Option<f64> {
        self.boards.iter().find_map(|b| {
            let (o, x, y) = (
                Vector3::from(b.origin),
                Vector3::from(b.x_axis),
                Vector3::from(b.y_axis),
            );
            let d = q - o;
            if d.dot(&x.cross(&y)).abs() > 0.5 {
                return None;
            }
            b.albedo(
                d.dot(&x) / b.square,
                d.dot(&y) / b.square,
                BOARD_ALBEDO.0,
                BOARD_ALBEDO.1,
            )
        })
    }
}

impl Scene {
    /// A scene of one mesh (world millimetres). Refused: no triangles, a corner index past
    /// the vertices, a non-finite vertex.
    pub fn from_mesh(
        positions: &[[f32; 3]],
        triangles: &[[u32; 3]],
        floor: Option<f64>,
    ) -> Result<Scene, String> {
        if triangles.is_empty() {
            return Err("subject mesh: no triangles".into());
        }
        if let Some(t) = triangles
            .iter()
            .find(|t| t.iter().any(|&i| i as usize >= positions.len()))
        {
            return Err(format!(
                "subject mesh: triangle {t:?} names a vertex past the {} given",
                positions.len()
            ));
        }
        if positions.iter().flatten().any(|c| !c.is_finite()) {
            return Err("subject mesh: a vertex is not finite".into());
        }
        Ok(Scene {
            mesh: std::sync::OnceLock::new(),
            vertices: positions.iter().map(|p| p.map(f64::from)).collect(),
            triangles: triangles.to_vec(),
            floor,
            boards: Vec::new(),
        })
    }

    /// The subject as parry3d's mesh (its BVH and pseudo-normals, for point queries and
    /// single rays), built on first use: the simulator casts its pencils without it.
    pub fn mesh(&self) -> &TriMesh {
        self.mesh.get_or_init(|| {
            let v: Vec<parry3d::math::Vector> = self
                .vertices
                .iter()
                .map(|p| parry3d::math::Vector::new(p[0] as f32, p[1] as f32, p[2] as f32))
                .collect();
            // oriented (pseudo-normals): point containment then works on closed meshes
            let flags = parry3d::shape::TriMeshFlags::ORIENTED;
            TriMesh::with_flags(v.clone(), self.triangles.clone(), flags)
                .or_else(|_| TriMesh::new(v, self.triangles.clone()))
                .expect("from_mesh checked the triangles (some, with valid corners)")
        })
    }

    /// The nearest hit along a ray: (distance, unit normal facing the ray origin, is floor).
    /// The simulator's geometry kernel (one primary and one shadow ray per pixel; bench/raycast.rs
    /// times it against Open3D's and Embree's).
    pub fn hit(
        &self,
        o: &Vector3<f64>,
        d: &Vector3<f64>,
        max: f64,
    ) -> Option<(f64, Vector3<f64>, bool)> {
        let ray = Ray::new(
            parry3d::math::Vector::new(o.x as f32, o.y as f32, o.z as f32),
            parry3d::math::Vector::new(d.x as f32, d.y as f32, d.z as f32),
        );
        let mut best = self
            .mesh()
            .cast_local_ray_and_get_normal(&ray, max as f32, false)
            .map(|h| {
                (
                    h.time_of_impact as f64,
                    Vector3::new(h.normal.x as f64, h.normal.y as f64, h.normal.z as f64),
                    false,
                )
            });
        if let Some(z) = self.floor {
            if d.z.abs() > 1e-12 {
                let t = (z - o.z) / d.z;
                if t > 0.0 && t < max && best.as_ref().is_none_or(|b| t < b.0) {
                    best = Some((t, Vector3::new(0.0, 0.0, 1.0), true));
                }
            }
        }
        best.map(|(t, mut n, fl)| {
            if n.dot(d) > 0.0 {
                n = -n;
            }
            (t, n, fl)
        })
    }
}

impl Scene {
    /// The nearest hits of a pencil of rays from `origin`: ray `i` is `origin + t·Rᵀ·dirs[i]`,
    /// 0 < t < `max_t[i]`, with `R` the rotation `to_frame` (world to the pencil's frame)
    /// and every `dirs[i].z > 0` (a camera's pixel rays in its own frame, say). The same
    /// answer as [`Scene::hit`] per ray, (distance along the unit direction, unit normal
    /// facing the ray's origin, is floor), cast by binning ([`crate::geometry::pencil`]).
    /// With `any`, a hit is some hit within the limit, not the nearest (shadow rays).
    ///
    /// Not yet the renderer's kernel: its hits agree with [`Scene::hit`]'s, but its f64
    /// distances differ from parry3d's f32 ones in the last bits, which moves some pixels
    /// by a DN, and two heavy checks downstream of the fit are not yet robust to such a
    /// change of the captures (issue 49's third note). bench/raycast.rs times the two.
    pub fn hits_from(
        &self,
        origin: &Vector3<f64>,
        to_frame: &nalgebra::Matrix3<f64>,
        dirs: &[[f64; 3]],
        max_t: &[f64],
        any: bool,
    ) -> Vec<Option<(f64, Vector3<f64>, bool)>> {
        let o = *origin;
        let r = *to_frame;
        let frame = move |p: [f64; 3]| -> [f64; 3] { (r * (Vector3::from(p) - o)).into() };
        let hits =
            crate::geometry::pencil::cast(&self.vertices, &self.triangles, frame, dirs, max_t, any);
        dirs.par_iter()
            .zip(max_t.par_iter())
            .zip(hits.par_iter())
            .map(|((d, &max), h)| {
                let dv = Vector3::from(*d);
                let len = dv.norm();
                let w = r.transpose() * dv;
                if !(d[2] > 0.0 && len.is_finite()) {
                    // not a ray of the pencil: cast alone
                    return if len > 0.0 && len.is_finite() {
                        self.hit(origin, &(w / len), max * len)
                    } else {
                        None
                    };
                }
                let mut best = h.map(|h| {
                    let [a, b, c] = self.triangles[h.triangle as usize]
                        .map(|i| Vector3::from(self.vertices[i as usize]));
                    let n = (b - a).cross(&(c - a)).normalize();
                    (h.t, n, false)
                });
                if let Some(z) = self.floor {
                    if w.z.abs() > 1e-12 * len {
                        let t = (z - o.z) / w.z;
                        if t > 0.0 && t < max && best.as_ref().is_none_or(|b| t < b.0) {
                            best = Some((t, Vector3::new(0.0, 0.0, 1.0), true));
                        }
                    }
                }
                best.map(|(t, mut n, fl)| {
                    if n.dot(&w) > 0.0 {
                        n = -n;
                    }
                    (t * len, n, fl)
                })
            })
            .collect()
    }
}

/// Per-pixel result of the geometry pass.
#[derive(Clone, Copy)]
struct Px {
    /// albedo · ambient
    base: f32,
    /// albedo · gain · cos θ · falloff (0 where the projector does not light the point)
    lit: f32,
    /// projector pixel coordinates
    u: f32,
    v: f32,
}

/// Counter-based pair of independent standard normal deviates (splitmix64 + Marsaglia's
/// polar method): pixel `i` of a frame takes `.0` or `.1` of pair `i / 2`.
///
/// Attempt `k` of pair `p` hashes `(p, k)` to a point (u, v) uniform in [−1, 1)²; the first
/// with 0 < s = u² + v² < 1 (π/4 of them) gives (u, v) · √(−2 ln s / s), two exact normal
/// deviates without the sine and cosine of Box–Muller.
fn gauss_pair(seed: u64, pair: u64) -> (f64, f64) {
    let mix = |mut z: u64| {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let mut k = 0u64;
    loop {
        let h = mix(seed ^ mix(pair.wrapping_mul(64).wrapping_add(k)));
        let scale = 1.0 / (1u64 << 31) as f64;
        let u = (h >> 32) as f64 * scale - 1.0;
        let v = (h & 0xFFFF_FFFF) as f64 * scale - 1.0;
        let s = u * u + v * v;
        if s > 0.0 && s < 1.0 {
            let f = (-2.0 * s.ln() / s).sqrt();
            return (u * f, v * f);
        }
        k += 1;
    }
}

/// 5-point Gauss–Hermite nodes and weights (for ∫ f(x) e^{−x²} dx, weights / √π).
const GH: [(f64, f64); 5] = [
    (-2.020_182_870_456_086, 0.011_257_411_327_721),
    (-0.958_572_464_613_819, 0.222_075_922_005_613),
    (0.0, 0.533_333_333_333_333),
    (0.958_572_464_613_819, 0.222_075_922_005_613),
    (2.020_182_870_456_086, 0.011_257_411_327_721),
];

/// A camera's pixels as undistorted normalised coordinates (`Camera::normalize`, an
/// iterative inversion of the distortion): the pixel centres, and with `fine` the 3 × 3
/// sub-pixel grid (offsets −⅓, 0, ⅓) a printed board's albedo is averaged over. They
/// depend on the camera alone, so a rig's simulator computes them once per station for
/// all its captures (the board shots undistorted 9 points per pixel per capture, a
/// quarter of the simulator's time).
pub struct PixelRays {
    cols: usize,
    fine: bool,
    n: Vec<[f64; 2]>,
}

impl PixelRays {
    pub fn new(cam: &crate::rig::Camera, fine: bool) -> PixelRays {
        let (rows, cols) = (cam.height as usize, cam.width as usize);
        let m = if fine { 3 } else { 1 };
        let n = (0..rows * m * cols * m)
            .into_par_iter()
            .map(|i| {
                let (fy, fx) = (i / (cols * m), i % (cols * m));
                let q = if fine {
                    let (sx, sy) = ((fx % 3) as f64 - 1.0, (fy % 3) as f64 - 1.0);
                    cam.normalize((fx / 3) as f64 + sx / 3.0, (fy / 3) as f64 + sy / 3.0)
                } else {
                    cam.normalize(fx as f64, fy as f64)
                };
                [q.x, q.y]
            })
            .collect();
        PixelRays { cols, fine, n }
    }

    /// Pixel (x, y)'s point at sub-pixel offset (sx, sy) ∈ {−1, 0, 1}² thirds.
    fn at(&self, x: usize, y: usize, sx: usize, sy: usize) -> Vector3<f64> {
        let q = if self.fine {
            self.n[(3 * y + sy) * 3 * self.cols + 3 * x + sx]
        } else {
            self.n[y * self.cols + x]
        };
        Vector3::new(q[0], q[1], 1.0)
    }
}

/// Renders the frames of `layout` as seen by `station` (its `station_to_world` pose is
/// where the camera is for this capture). `key` separates the noise of different
/// captures rendered with one seed.
pub fn render(
    scene: &Scene,
    station: &Station,
    layout: &FrameLayout,
    p: &SimParams,
    key: u64,
) -> Result<Capture, String> {
    station.check()?;
    let rays = PixelRays::new(&station.camera, !scene.boards.is_empty());
    render_with(scene, station, &rays, layout, p, key)
}

/// [`render`] with the camera's [`PixelRays`] computed beforehand (fine ones where the
/// scene has boards).
pub fn render_with(
    scene: &Scene,
    station: &Station,
    rays: &PixelRays,
    layout: &FrameLayout,
    p: &SimParams,
    key: u64,
) -> Result<Capture, String> {
    station.check()?;
    layout.check()?;
    let cam = &station.camera;
    if rays.n.len() != cam.width as usize * cam.height as usize * if rays.fine { 9 } else { 1 }
        || (!scene.boards.is_empty() && !rays.fine)
    {
        return Err(
            "render: pixel rays of another camera, or without the sub-pixel grid a board needs"
                .into(),
        );
    }
    let (rows, cols) = (cam.height as usize, cam.width as usize);
    let w = station.station_to_world;
    let (rcp, tcp) = (station.cam_to_proj.r, station.cam_to_proj.t);
    let proj_c = w.apply(&(-(rcp.transpose() * tcp)));
    let lens = &station.projector.lens;
    let clock = std::time::Instant::now();
    let geo: Vec<Px> = (0..rows * cols)
        .into_par_iter()
        .map(|i| {
            let (y, x) = (i / cols, i % cols);
            let dir = (w.r * rays.at(x, y, 1, 1)).normalize();
            let none = Px {
                base: 0.0,
                lit: 0.0,
                u: -1e9,
                v: -1e9,
            };
            let Some((t, nrm, floor)) = scene.hit(&w.t, &dir, 1e6) else {
                return none;
            };
            let x_w = w.t + dir * t;
            let albedo = if floor {
                p.floor_albedo
            } else if scene.boards.is_empty() {
                p.albedo
            } else {
                // printed squares, averaged over 3 × 3 sub-pixel rays on the hit's plane
                let mut acc = 0.0;
                for sy in 0..3 {
                    for sx in 0..3 {
                        let d2 = (w.r * rays.at(x, y, sx, sy)).normalize();
                        let den = d2.dot(&nrm);
                        let q = if den.abs() > 1e-9 {
                            w.t + d2 * ((x_w - w.t).dot(&nrm) / den)
                        } else {
                            x_w
                        };
                        acc += scene.board_albedo(&q).unwrap_or(p.albedo);
                    }
                }
                acc / 9.0
            };
            let base = (albedo * p.ambient) as f32;
            // projector pixel of the point
            let x_c = w.r.transpose() * (x_w - w.t);
            let x_p = rcp * x_c + tcp;
            if x_p.z <= 0.0 {
                return Px { base, ..none };
            }
            let q = lens.project(&x_p);
            let (pw, ph) = (lens.width as f64, lens.height as f64);
            if !(q.x >= -0.5 && q.x < pw - 0.5 && q.y >= -0.5 && q.y < ph - 0.5) {
                return Px { base, ..none };
            }
            // shadow: anything between the point and the projector
            let to_p = proj_c - x_w;
            let dist = to_p.norm();
            let l = to_p / dist;
            let cos = nrm.dot(&l);
            if cos <= 0.0 {
                return Px { base, ..none };
            }
            let start = x_w + nrm * 1e-3 + l * 1e-3;
            if scene.hit(&start, &l, dist - 2e-3).is_some() {
                return Px { base, ..none };
            }
            let falloff = (p.reference_distance / dist).powi(2);
            Px {
                base,
                lit: (albedo * p.gain * cos * falloff) as f32,
                u: q.x as f32,
                v: q.y as f32,
            }
        })
        .collect();
    let geometry_s = clock.elapsed().as_secs_f64();
    let roles = layout.roles();
    let max = 255.0f32;
    // per lit pixel and coded axis, the stripe code (as transmitted: Gray or binary) at
    // each Gauss–Hermite node of the projector blur, computed once for all frames
    const OUT: u32 = u32::MAX;
    let nodes: Vec<(f64, f64)> = if p.projector_blur > 0.0 {
        GH.iter()
            .map(|&(n, w)| (std::f64::consts::SQRT_2 * p.projector_blur * n, w))
            .collect()
    } else {
        vec![(0.0, 1.0)]
    };
    let nn = nodes.len();
    // A pixel's blurred bit is Σₖ wₖ·bitₖ over the nodes, so it is one of 2^nn sums, fixed
    // by which nodes' codes have the bit set (nn ≤ 5: a byte). Each lit pixel keeps that
    // mask per coded bit, computed once for the stack; a frame then looks its value up
    // (the pattern's and the inverse's as f32, as the pixel takes them).
    let table: Vec<f64> = (0..1usize << nn)
        .map(|m| {
            nodes
                .iter()
                .enumerate()
                .map(|(k, &(_, w))| w * ((m >> k) & 1) as f64)
                .sum()
        })
        .collect();
    let pattern_lut: Vec<f32> = table.iter().map(|&v| v as f32).collect();
    let inverse_lut: Vec<f32> = table.iter().map(|&v| (1.0 - v) as f32).collect();
    // (axis, per bit the masks of every pixel; 0 where unlit or every node is off the
    // pattern)
    let masks: Vec<(Axis, Vec<Vec<u8>>)> = layout
        .axes
        .iter()
        .map(|a| {
            let bits = a.bits as usize;
            // pixel-major first (each pixel's codes once), then one row per bit
            let mut flat = vec![0u8; geo.len() * bits];
            flat.par_chunks_mut(bits)
                .zip(geo.par_iter())
                .for_each(|(out, g)| {
                    if g.lit <= 0.0 {
                        return;
                    }
                    let x = (if a.axis == Axis::Column { g.u } else { g.v }) as f64;
                    let mut codes = [OUT; 5];
                    for (c, &(dx, _)) in codes.iter_mut().zip(&nodes) {
                        // the projector pixel ⌊x + dx + ½⌋, on the pattern when ≥ 0 (so
                        // truncation is the floor)
                        let at = x + dx + 0.5;
                        if at >= 0.0 && at < a.resolution as f64 {
                            let pixel = at as i64;
                            let code = ((pixel - a.offset as i64).max(0) / a.step as i64) as u32;
                            *c = if a.code == CodeKind::Gray {
                                code ^ (code >> 1)
                            } else {
                                code
                            };
                        }
                    }
                    for (bit, o) in out.iter_mut().enumerate() {
                        let shift = a.bits - 1 - bit as u32;
                        for (k, &c) in codes[..nn].iter().enumerate() {
                            if c != OUT && (c >> shift) & 1 == 1 {
                                *o |= 1 << k;
                            }
                        }
                    }
                });
            let per_bit: Vec<Vec<u8>> = (0..bits)
                .into_par_iter()
                .map(|bit| flat.iter().skip(bit).step_by(bits).copied().collect())
                .collect();
            (a.axis, per_bit)
        })
        .collect();
    let masks_s = clock.elapsed().as_secs_f64();
    // Each frame: the pixel values, the camera blur (separable; rows first, then columns,
    // borders clamped, as `geometry::gaussian_blur` sums them) and the noise, in bands of
    // rows held in small buffers; the frames in parallel.
    let (r, kernel) = if p.camera_blur > 0.0 {
        crate::geometry::gaussian_kernel(p.camera_blur)
    } else {
        (0, vec![1.0])
    };
    let r = r as usize;
    let npx = rows * cols;
    let (base, lit): (Vec<f32>, Vec<f32>) = geo
        .par_iter()
        .map(|g| (g.base, if g.lit > 0.0 { g.lit } else { 0.0 }))
        .unzip();
    let mut data = vec![0u8; roles.len() * npx];
    data.par_chunks_mut(npx)
        .zip(roles.par_iter())
        .enumerate()
        .for_each(|(f, (out, role))| {
            // the frame's light per pixel: a constant share of the projector's, or the
            // blurred stripe's looked up from the pixel's node mask
            let (mask, lut, level): (Option<&[u8]>, &[f32], f32) = match *role {
                FrameRole::White => (None, &[], 1.0),
                FrameRole::Black | FrameRole::Unused => (None, &[], 0.0),
                FrameRole::Pattern { axis, bit } | FrameRole::Inverse { axis, bit } => {
                    let (_, per_bit) = masks
                        .iter()
                        .find(|(x, _)| *x == axis)
                        .expect("role from layout");
                    let lut = if matches!(role, FrameRole::Pattern { .. }) {
                        &pattern_lut
                    } else {
                        &inverse_lut
                    };
                    (Some(&per_bit[bit as usize][..]), &lut[..], 0.0)
                }
            };
            // base + lit · share (lit is 0 where the projector does not light the pixel)
            let value_row = |y: usize, line: &mut [f32]| {
                let (b, l) = (
                    &base[y * cols..(y + 1) * cols],
                    &lit[y * cols..(y + 1) * cols],
                );
                match mask {
                    Some(m) => {
                        let m = &m[y * cols..(y + 1) * cols];
                        for (((o, &b), &l), &m) in line.iter_mut().zip(b).zip(l).zip(m) {
                            *o = b + l * lut[m as usize];
                        }
                    }
                    None => {
                        for ((o, &b), &l) in line.iter_mut().zip(b).zip(l) {
                            *o = b + l * level;
                        }
                    }
                }
            };
            let seed = p.seed
                ^ key.wrapping_mul(0xA24B_AED4_963E_E407)
                ^ (f as u64).wrapping_mul(0x9FB2_1C65_1E98_DF25);
            let noise = p.noise;
            const BAND: usize = 32;
            let mut line = vec![0f32; cols];
            let mut acc = vec![0f32; cols];
            let mut hb = vec![0f32; (BAND + 2 * r) * cols];
            let inner = r.min(cols)..cols.saturating_sub(r);
            for y0 in (0..rows).step_by(BAND) {
                let y1 = (y0 + BAND).min(rows);
                let lo = y0.saturating_sub(r);
                let hi = (y1 + r).min(rows);
                // along the rows: away from the borders a weight at a time over the run
                for y in lo..hi {
                    value_row(y, &mut line);
                    let h = &mut hb[(y - lo) * cols..(y - lo + 1) * cols];
                    if !inner.is_empty() {
                        let run = &mut h[inner.clone()];
                        let len = run.len();
                        run.fill(0.0);
                        for (j, w) in kernel.iter().enumerate() {
                            let from = inner.start + j - r;
                            for (o, v) in run.iter_mut().zip(&line[from..from + len]) {
                                *o += w * v;
                            }
                        }
                    }
                    for x in (0..cols).filter(|x| !inner.contains(x)) {
                        let mut a = 0.0f32;
                        for (j, w) in kernel.iter().enumerate() {
                            a += w * line[(x + j).saturating_sub(r).min(cols - 1)];
                        }
                        h[x] = a;
                    }
                }
                // along the columns (whole rows a weight at a time), then the noise and
                // the quantisation (round half up, saturating)
                for y in y0..y1 {
                    acc.fill(0.0);
                    for (j, w) in kernel.iter().enumerate() {
                        let yy = (y + j).saturating_sub(r).min(rows - 1) - lo;
                        for (o, v) in acc.iter_mut().zip(&hb[yy * cols..(yy + 1) * cols]) {
                            *o += w * v;
                        }
                    }
                    // pixel i takes deviate i mod 2 of pair ⌊i / 2⌋; round half up (as
                    // `round` for the positive values kept), saturating
                    let o = &mut out[y * cols..(y + 1) * cols];
                    let quantise = |v: f32, g: f64| -> u8 {
                        let x = v as f64 + noise * g;
                        if x > 0.0 {
                            (x + 0.5).min(max as f64) as u8
                        } else {
                            0
                        }
                    };
                    let mut pair = (0.0, 0.0);
                    for (x, (px, &a)) in o.iter_mut().zip(&acc).enumerate() {
                        let i = y * cols + x;
                        if i % 2 == 0 || x == 0 {
                            pair = gauss_pair(seed, (i / 2) as u64);
                        }
                        *px = quantise(a, if i % 2 == 0 { pair.0 } else { pair.1 });
                    }
                }
            }
        });
    log::debug!(
        "simulate: {} × {} pixels, geometry {geometry_s:.2} s, stripe masks {:.2} s, {} frames {:.2} s",
        cols,
        rows,
        masks_s - geometry_s,
        roles.len(),
        clock.elapsed().as_secs_f64() - masks_s
    );
    Ok(Capture {
        frames: Frames::U8(Array3::from_shape_vec((roles.len(), rows, cols), data).expect("sizes")),
        layout: layout.clone(),
    })
}

/// A shaded grey image of the scene as `station`'s camera sees it, lit from the camera
/// (for pictures of subjects; no patterns, no noise). Row-major, `height × width`.
pub fn shaded_view(scene: &Scene, station: &Station) -> Vec<u8> {
    let cam = &station.camera;
    let (rows, cols) = (cam.height as usize, cam.width as usize);
    let w = station.station_to_world;
    (0..rows * cols)
        .into_par_iter()
        .map(|i| {
            let (y, x) = (i / cols, i % cols);
            let n = cam.normalize(x as f64, y as f64);
            let dir = (w.r * Vector3::new(n.x, n.y, 1.0)).normalize();
            match scene.hit(&w.t, &dir, 1e6) {
                None => 255,
                Some((_, nrm, floor)) => {
                    let c = (-nrm.dot(&dir)).max(0.0);
                    let v = if floor {
                        200.0 + 30.0 * c
                    } else {
                        30.0 + 200.0 * c.powf(0.8)
                    };
                    v.round().clamp(0.0, 255.0) as u8
                }
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::gauss_pair;

    /// The sensor noise is standard normal: its moments and the tail fractions of 200 000
    /// deviates within a few standard errors of N(0, 1)'s, the pair's halves uncorrelated,
    /// and a pair depends only on (seed, index).
    #[test]
    fn noise_deviates_are_standard_normal_and_counter_based() {
        let n = 100_000u64;
        let (mut m1, mut m2, mut m4, mut cross, mut beyond2, mut beyond3) =
            (0.0, 0.0, 0.0, 0.0, 0usize, 0usize);
        for i in 0..n {
            let (a, b) = gauss_pair(7, i);
            for x in [a, b] {
                m1 += x;
                m2 += x * x;
                m4 += x * x * x * x;
                beyond2 += (x.abs() > 2.0) as usize;
                beyond3 += (x.abs() > 3.0) as usize;
            }
            cross += a * b;
        }
        let k = (2 * n) as f64;
        let (mean, var, kurt) = (m1 / k, m2 / k, m4 / k);
        assert!(mean.abs() < 4.0 / k.sqrt(), "mean {mean}");
        assert!((var - 1.0).abs() < 4.0 * (2.0 / k).sqrt(), "variance {var}");
        assert!(
            (kurt - 3.0).abs() < 4.0 * (96.0 / k).sqrt(),
            "fourth moment {kurt}"
        );
        assert!(
            (cross / n as f64).abs() < 4.0 / (n as f64).sqrt(),
            "correlation"
        );
        // P(|x| > 2) = 0.04550, P(|x| > 3) = 0.00270
        let (p2, p3) = (beyond2 as f64 / k, beyond3 as f64 / k);
        assert!(
            (p2 - 0.0455).abs() < 4.0 * (0.0455f64 * 0.9545 / k).sqrt(),
            "{p2}"
        );
        assert!(
            (p3 - 0.0027).abs() < 4.0 * (0.0027f64 * 0.9973 / k).sqrt(),
            "{p3}"
        );
        assert_eq!(gauss_pair(7, 12345), gauss_pair(7, 12345));
        assert_ne!(gauss_pair(7, 12345), gauss_pair(8, 12345));
    }
}
