//! The capture simulator: renders the pattern frames a real station would record of a
//! known scene, so that every later stage can be judged against the truth.
//!
//! Per camera pixel, one ray (through the undistorted pixel centre) is cast into the
//! scene (a triangle mesh, and optionally a floor plane). At the hit point the projector's
//! pixel coordinate is found by projecting into the projector (with its distortion), and a
//! shadow ray towards the projector centre decides whether the projector lights it. The
//! camera's rays all pass through its centre and the shadow rays through the projector's:
//! each set is cast as one pencil ([`crate::geometry::pencil`]: the rays binned in an
//! image plane, each triangle tested against the rays its projection covers), not ray by
//! ray through a tree. The pixel value of every frame is
//!
//! `albedo · (ambient + gain · cos θ · (d₀ / d)² · pattern(u, v))`, then camera blur,
//! Gaussian sensor noise and quantisation,
//!
//! where `pattern` is the frame's stripe pattern blurred by the projector's defocus
//! (Gaussian, σ in projector pixels; integrated by 5-point Gauss–Hermite quadrature),
//! θ the angle of incidence and d the distance to the projector. Geometry is computed
//! once per capture (and each lit pixel's blurred stripe as a mask of quadrature nodes per
//! bit); a frame is then a lookup, the blur and the noise per pixel, in bands of rows, the
//! frames in parallel. The noise of each pixel and frame is a table lookup keyed by a
//! counter-based hash of (seed, capture, frame, pixel) ([`noise_table`]), so the result
//! does not depend on the thread count.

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

/// splitmix64's finaliser: a bijection of u64 whose outputs pass as independent uniform bits.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The sensor noise's random bits for pixels `4k .. 4k + 3` of a frame (16 each), counter
/// based: a function of (seed, k) alone, so the frames do not depend on the thread count.
fn noise_word(seed: u64, k: u64) -> u64 {
    mix(seed ^ mix(k))
}

/// The sensor noise's deviates: [`noise_table`], built once.
static NOISE: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();

/// 65 536 standard normal deviates indexed by 16 random bits: the quantiles
/// `Φ⁻¹((k + ½) / 65 536)` (Acklam's rational approximation, relative error 1.2·10⁻⁹),
/// scaled to unit variance (the table's tails stop at ±4.3σ, which a sensor's 8-bit DN at
/// σ ≈ 1 cannot tell from a Gaussian's). A lookup per pixel instead of a logarithm and a
/// square root per pair: the noise was a third of the simulator's time.
fn noise_table() -> Vec<f32> {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let tail = |q: f64| {
        let t = (-2.0 * q.ln()).sqrt();
        (((((C[0] * t + C[1]) * t + C[2]) * t + C[3]) * t + C[4]) * t + C[5])
            / ((((D[0] * t + D[1]) * t + D[2]) * t + D[3]) * t + 1.0)
    };
    let inv = |p: f64| -> f64 {
        if p < 0.02425 {
            tail(p)
        } else if p > 1.0 - 0.02425 {
            -tail(1.0 - p)
        } else {
            let q = p - 0.5;
            let r = q * q;
            (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
                / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
        }
    };
    let n = 1usize << 16;
    let z: Vec<f64> = (0..n).map(|k| inv((k as f64 + 0.5) / n as f64)).collect();
    let var = z.iter().map(|x| x * x).sum::<f64>() / n as f64;
    z.iter().map(|x| (x / var.sqrt()) as f32).collect()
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
    // the primary rays: a pencil through the camera centre, in the camera's frame
    let to_cam = w.r.transpose();
    let dirs: Vec<[f64; 3]> = (0..rows * cols)
        .into_par_iter()
        .map(|i| rays.at(i % cols, i / cols, 1, 1).into())
        .collect();
    let primary = scene.hits_from(&w.t, &to_cam, &dirs, &vec![1e6; dirs.len()], false);
    drop(dirs);
    let primary_s = clock.elapsed().as_secs_f64();
    let none = Px {
        base: 0.0,
        lit: 0.0,
        u: -1e9,
        v: -1e9,
    };
    // shading up to the shadow test: a pixel the projector may light keeps the point its
    // shadow ray starts from, in the projector's frame (the pencil through its centre)
    let shade: Vec<(Px, Option<[f64; 3]>)> = primary
        .par_iter()
        .enumerate()
        .map(|(i, hit)| {
            let (y, x) = (i / cols, i % cols);
            let Some((t, nrm, floor)) = *hit else {
                return (none, None);
            };
            let dir = (w.r * rays.at(x, y, 1, 1)).normalize();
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
            let unlit = (Px { base, ..none }, None);
            // projector pixel of the point
            let x_c = to_cam * (x_w - w.t);
            let x_p = rcp * x_c + tcp;
            if x_p.z <= 0.0 {
                return unlit;
            }
            let q = lens.project(&x_p);
            let (pw, ph) = (lens.width as f64, lens.height as f64);
            if !(q.x >= -0.5 && q.x < pw - 0.5 && q.y >= -0.5 && q.y < ph - 0.5) {
                return unlit;
            }
            let to_p = proj_c - x_w;
            let dist = to_p.norm();
            let l = to_p / dist;
            let cos = nrm.dot(&l);
            if cos <= 0.0 {
                return unlit;
            }
            let falloff = (p.reference_distance / dist).powi(2);
            let px = Px {
                base,
                lit: (albedo * p.gain * cos * falloff) as f32,
                u: q.x as f32,
                v: q.y as f32,
            };
            // shadow: anything between the point (lifted off the surface) and the projector
            let start = x_w + nrm * 1e-3 + l * 1e-3;
            (px, Some((rcp * (to_cam * (start - w.t)) + tcp).into()))
        })
        .collect();
    drop(primary);
    let shade_s = clock.elapsed().as_secs_f64();
    let (which, shadow_dirs): (Vec<usize>, Vec<[f64; 3]>) = shade
        .iter()
        .enumerate()
        .filter_map(|(i, (_, s))| s.map(|s| (i, s)))
        .unzip();
    let blocked = scene.hits_from(
        &proj_c,
        &(rcp * to_cam),
        &shadow_dirs,
        &vec![1.0; shadow_dirs.len()],
        true,
    );
    let mut geo: Vec<Px> = shade.into_iter().map(|(px, _)| px).collect();
    for (&i, b) in which.iter().zip(&blocked) {
        if b.is_some() {
            geo[i] = Px {
                base: geo[i].base,
                ..none
            };
        }
    }
    let geometry_s = clock.elapsed().as_secs_f64();
    log::debug!(
        "simulate: primary rays {primary_s:.3} s, shading {:.3} s, shadow rays {:.3} s",
        shade_s - primary_s,
        geometry_s - shade_s
    );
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
            let noise = p.noise as f32;
            let table = NOISE.get_or_init(noise_table);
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
                    // pixel i takes 16 bits (lane i mod 4) of word ⌊i / 4⌋
                    let o = &mut out[y * cols..(y + 1) * cols];
                    let quantise =
                        |a: f32, g: f32| (a + noise * g + 0.5).clamp(0.0, max) as i32 as u8;
                    if cols % 4 == 0 {
                        for (k, (o4, a4)) in
                            o.chunks_exact_mut(4).zip(acc.chunks_exact(4)).enumerate()
                        {
                            let word = noise_word(seed, (y * cols / 4 + k) as u64);
                            for (j, (px, &a)) in o4.iter_mut().zip(a4).enumerate() {
                                *px = quantise(a, table[(word >> (16 * j)) as usize & 0xFFFF]);
                            }
                        }
                    } else {
                        for (x, (px, &a)) in o.iter_mut().zip(&acc).enumerate() {
                            let i = y * cols + x;
                            let word = noise_word(seed, (i / 4) as u64);
                            *px = quantise(a, table[(word >> (16 * (i % 4))) as usize & 0xFFFF]);
                        }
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
    use super::{noise_table, noise_word};

    /// The sensor noise is standard normal: the moments and the tail fractions of 400 000
    /// deviates (as the frames draw them: 16 bits of a counter's word each) within a few
    /// standard errors of N(0, 1)'s, neighbours uncorrelated, and a word depends only on
    /// (seed, counter).
    #[test]
    fn noise_deviates_are_standard_normal_and_counter_based() {
        let table = noise_table();
        let n = 100_000u64;
        let (mut m1, mut m2, mut m4, mut cross, mut beyond2, mut beyond3) =
            (0.0, 0.0, 0.0, 0.0, 0usize, 0usize);
        for i in 0..n {
            let w = noise_word(7, i);
            let g: Vec<f64> = (0..4)
                .map(|k| table[(w >> (16 * k)) as usize & 0xFFFF] as f64)
                .collect();
            for &x in &g {
                m1 += x;
                m2 += x * x;
                m4 += x * x * x * x;
                beyond2 += (x.abs() > 2.0) as usize;
                beyond3 += (x.abs() > 3.0) as usize;
            }
            cross += g[0] * g[1] + g[2] * g[3];
        }
        let k = (4 * n) as f64;
        let (mean, var, kurt) = (m1 / k, m2 / k, m4 / k);
        assert!(mean.abs() < 4.0 / k.sqrt(), "mean {mean}");
        assert!((var - 1.0).abs() < 4.0 * (2.0 / k).sqrt(), "variance {var}");
        assert!(
            (kurt - 3.0).abs() < 4.0 * (96.0 / k).sqrt(),
            "fourth moment {kurt}"
        );
        assert!(
            (cross / (2 * n) as f64).abs() < 4.0 / ((2 * n) as f64).sqrt(),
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
        // the table: symmetric quantiles, median 0, the 97.5 % point 1.96
        assert!((table[32768] as f64 - 0.5 / 65536.0 * 2.5066).abs() < 1e-4);
        assert!((table[(0.975 * 65536.0) as usize] - 1.96).abs() < 2e-3);
        assert_eq!(table[0], -table[65535]);
        assert_eq!(noise_word(7, 12345), noise_word(7, 12345));
        assert_ne!(noise_word(7, 12345), noise_word(8, 12345));
    }
}
