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
//! once per capture; frames are rendered in parallel. The noise of each pixel and frame
//! comes from a counter-based generator keyed by the seed, so the result does not depend
//! on the thread count.

use super::{Axis, AxisLayout, Capture, CodeKind, FrameLayout, FrameRole, Frames};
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
    /// The subject, world millimetres.
    pub mesh: TriMesh,
    /// Height of a floor plane (z = floor), if any.
    pub floor: Option<f64>,
}

impl Scene {
    /// A scene of one mesh (world millimetres).
    pub fn from_mesh(
        positions: &[[f32; 3]],
        triangles: &[[u32; 3]],
        floor: Option<f64>,
    ) -> Result<Scene, String> {
        let v: Vec<parry3d::math::Vector> = positions
            .iter()
            .map(|p| parry3d::math::Vector::new(p[0], p[1], p[2]))
            .collect();
        // oriented (pseudo-normals): point containment then works on closed meshes
        let mesh = TriMesh::with_flags(
            v,
            triangles.to_vec(),
            parry3d::shape::TriMeshFlags::ORIENTED,
        )
        .map_err(|e| format!("subject mesh: {e:?}"))?;
        Ok(Scene { mesh, floor })
    }

    /// The nearest hit along a ray: (distance, unit normal facing the ray origin, is floor).
    fn hit(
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
            .mesh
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

/// Counter-based standard normal deviate (splitmix64 + Box–Muller).
fn gauss(seed: u64, idx: u64) -> f64 {
    let mix = |mut z: u64| {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let a = mix(seed ^ mix(2 * idx));
    let b = mix(seed ^ mix(2 * idx + 1));
    let u1 = ((a >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let u2 = (b >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Value (0 or 1) of bit `k` (0 = most significant) of an axis's code at projector pixel `x`.
fn code_bit(a: &AxisLayout, x: f64, k: usize) -> f64 {
    let pixel = (x + 0.5).floor();
    if pixel < 0.0 || pixel >= a.resolution as f64 {
        return 0.0;
    }
    let code = ((pixel as i64 - a.offset as i64).max(0) / a.step as i64) as u32;
    let c = if a.code == CodeKind::Gray {
        code ^ (code >> 1)
    } else {
        code
    };
    ((c >> (a.bits as usize - 1 - k)) & 1) as f64
}

/// 5-point Gauss–Hermite nodes and weights (for ∫ f(x) e^{−x²} dx, weights / √π).
const GH: [(f64, f64); 5] = [
    (-2.020_182_870_456_086, 0.011_257_411_327_721),
    (-0.958_572_464_613_819, 0.222_075_922_005_613),
    (0.0, 0.533_333_333_333_333),
    (0.958_572_464_613_819, 0.222_075_922_005_613),
    (2.020_182_870_456_086, 0.011_257_411_327_721),
];

fn blurred_bit(a: &AxisLayout, x: f64, k: usize, sigma: f64) -> f64 {
    if sigma <= 0.0 {
        return code_bit(a, x, k);
    }
    GH.iter()
        .map(|&(n, w)| w * code_bit(a, x + std::f64::consts::SQRT_2 * sigma * n, k))
        .sum()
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
    layout.check()?;
    let cam = &station.camera;
    let (rows, cols) = (cam.height as usize, cam.width as usize);
    let w = station.station_to_world;
    let (rcp, tcp) = (station.cam_to_proj.r, station.cam_to_proj.t);
    let proj_c = w.apply(&(-(rcp.transpose() * tcp)));
    let lens = &station.projector.lens;
    let geo: Vec<Px> = (0..rows * cols)
        .into_par_iter()
        .map(|i| {
            let (y, x) = (i / cols, i % cols);
            let n = cam.normalize(x as f64, y as f64);
            let dir = (w.r * Vector3::new(n.x, n.y, 1.0)).normalize();
            let none = Px {
                base: 0.0,
                lit: 0.0,
                u: -1e9,
                v: -1e9,
            };
            let Some((t, nrm, floor)) = scene.hit(&w.t, &dir, 1e6) else {
                return none;
            };
            let albedo = if floor { p.floor_albedo } else { p.albedo };
            let x_w = w.t + dir * t;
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
    let roles = layout.roles();
    let max = 255.0f32;
    let frames: Vec<Vec<u8>> = roles
        .par_iter()
        .enumerate()
        .map(|(f, role)| {
            let pattern = |g: &Px| -> f64 {
                let coord = |axis: Axis| {
                    if axis == Axis::Column {
                        g.u as f64
                    } else {
                        g.v as f64
                    }
                };
                match *role {
                    FrameRole::White => 1.0,
                    FrameRole::Black | FrameRole::Unused => 0.0,
                    FrameRole::Pattern { axis, bit } => {
                        let a = layout.axis(axis).expect("role from layout");
                        blurred_bit(a, coord(axis), bit as usize, p.projector_blur)
                    }
                    FrameRole::Inverse { axis, bit } => {
                        let a = layout.axis(axis).expect("role from layout");
                        1.0 - blurred_bit(a, coord(axis), bit as usize, p.projector_blur)
                    }
                }
            };
            let mut img: Vec<f32> = geo
                .iter()
                .map(|g| {
                    if g.lit > 0.0 {
                        g.base + g.lit * pattern(g) as f32
                    } else {
                        g.base
                    }
                })
                .collect();
            // a camera image is a grid of one z slice, spacing one pixel
            let grid = crate::geometry::Grid {
                origin: [0.0; 3],
                h: 1.0,
                dims: [cols, rows, 1],
            };
            crate::geometry::gaussian_blur(&grid, &mut img, p.camera_blur);
            let seed = p.seed
                ^ key.wrapping_mul(0xA24B_AED4_963E_E407)
                ^ (f as u64).wrapping_mul(0x9FB2_1C65_1E98_DF25);
            img.iter()
                .enumerate()
                .map(|(i, &v)| {
                    (v as f64 + p.noise * gauss(seed, i as u64))
                        .round()
                        .clamp(0.0, max as f64) as u8
                })
                .collect()
        })
        .collect();
    let mut data = Vec::with_capacity(frames.len() * rows * cols);
    for f in frames {
        data.extend_from_slice(&f);
    }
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
