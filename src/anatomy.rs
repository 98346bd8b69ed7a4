//! Anatomy: bones, joints, the calf muscle and fat, fitted to a measured skin.
//!
//! **Bones** are generalized cylinders with discrete sections ([`Sweep`]), as in the paper:
//! the shin (tibia), the foot body (tarsals as one), and each of the five toe rays as one
//! cylinder cut at its MTP joint into a rear bone (the metatarsal) and a front bone (the
//! phalanges). The thigh (femur) is in the paper's thirteen but not in the Visible Human
//! data this template comes from: the fit leaves it out and says so (`missing`).
//!
//! **The template** ([`Template`], shipped as `data/template/vhf.json`) is fitted once to the
//! real Visible Human Female bones, posed as the phantom stands them
//! ([`template_from_phantom`]): each bone's vertices cut into slabs along its long axis, a
//! section per slab (the farthest vertex in each of `m` angular bins about the slab's
//! centroid), the axis a natural spline through the centroids. It also holds the joints
//! (knee, ankle, mtp1…5) and a sample of the phantom's skin.
//!
//! **The fit** ([`fit`]) sees only the measured skin, which may be partial (a foot scanner
//! stops about 100 mm above the floor) and shaped unlike the template. It finds where the
//! skin ends ([`crate::geometry::crop::coverage`]) and registers only the template parts
//! the scan covers ([`register`]: landmarks, a similarity, an affine ICP, then a
//! thin-plate spline defined in the whole volume). Joints go through the spline; each
//! bone moves as one similarity fitted to its warped surface, is cut where the scan ends,
//! and is kept inside the skin by its region's minimum tissue ([`tissue`]). Joints and
//! parts the scan does not cover are `missing`, with the reason. The calf muscle is built
//! on the fitted tibia when the scan reaches the knee (see [`calf_muscle`]); fat is a
//! spring from every skin node to its nearest point on a bone, the muscle or the groove
//! between tibia and muscle ([`fat_springs`]).

pub mod register;
pub mod tissue;

use crate::geometry::vec3::{add, axpy, dot, norm, scale, sub, unit};
use crate::geometry::{Profile, Sweep, SweepSection, SweepSpec};
use crate::phantom::{Joint, Phantom};
use parry3d::query::{PointQuery, Ray, RayCast};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The template fitted to the Visible Human Female (see the module docs).
pub const TEMPLATE_VHF: &str = include_str!("../data/template/vhf.json");

/// Angles per section.
pub const ANGLES: usize = 32;

/// A bone of a template or a fit: its name, the joint it turns about, its cylinder.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BoneSpec {
    pub name: String,
    pub joint: Option<String>,
    pub sweep: SweepSpec,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Template {
    pub name: String,
    pub attribution: String,
    pub bones: Vec<BoneSpec>,
    pub joints: Vec<Joint>,
    /// A sample of the template subject's skin (mm), for the fit's registration.
    pub skin: Vec<[f64; 3]>,
    /// Parts of the paper's model the template lacks.
    pub missing: Vec<String>,
}

impl Template {
    /// The shipped template `name` (`vhf`) or a template JSON file.
    pub fn load(name: &str) -> Result<Template, String> {
        let text = if name == "vhf" {
            TEMPLATE_VHF.to_string()
        } else {
            std::fs::read_to_string(name)
                .map_err(|e| format!("template {name}: {e} (expected vhf or a JSON file)"))?
        };
        serde_json::from_str(&text).map_err(|e| format!("template {name}: not a template: {e}"))
    }
}

/// Fit parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FitParams {
    /// Fat never thinner than this between a bone or the muscle and the skin (mm).
    pub min_fat: f64,
    /// ICP iterations.
    pub iterations: usize,
    /// The calf's ellipse axes change by these fractions per radian of ankle flexion
    /// (plantar flexion positive: the calf contracts and swells; along the section's
    /// medio-lateral and antero-posterior axes; [`crate::deform::CalfMap`]). Empirical, as
    /// the paper says of its own.
    pub calf_gain: [f64; 2],
    /// Keep the bones above the sole by the literature's plantar minima ([`tissue`]; on by
    /// default); off: `min_fat` everywhere. (Absent from a record written before it was
    /// on by default: off.)
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub tissue_priors: bool,
}

impl Default for FitParams {
    fn default() -> Self {
        FitParams {
            min_fat: 2.0,
            iterations: 40,
            calf_gain: [0.25, 0.15],
            tissue_priors: true,
        }
    }
}

/// A fitted bone or muscle.
#[derive(Debug, Clone)]
pub struct Part {
    pub name: String,
    pub joint: Option<String>,
    pub sweep: Sweep,
}

/// The calf muscle: its cylinder and the stations its circles were taken at.
#[derive(Debug, Clone)]
pub struct Muscle {
    pub part: Part,
    /// (fraction from ankle to knee, diameter mm) per station.
    pub stations: Vec<[f64; 2]>,
    pub gain: [f64; 2],
    /// The groove between tibia and muscle: a cylinder whose sections are the convex hull
    /// of the two sections (the paper's line a–b on each side).
    pub groove: Sweep,
}

/// Fat springs: one per skin node to its nearest point on a bone, the muscle or the
/// groove.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Fat {
    pub node: Vec<u32>,
    pub anchor: Vec<[f64; 3]>,
    /// Index into [`Anatomy::surfaces`]'s order: the bones, then the muscle, then the
    /// groove.
    pub part: Vec<u16>,
    pub rest: Vec<f64>,
}

#[derive(Debug, Clone)]
pub struct Anatomy {
    pub template: String,
    pub bones: Vec<Part>,
    pub joints: Vec<Joint>,
    pub muscle: Option<Muscle>,
    pub fat: Fat,
    pub missing: Vec<String>,
    /// The template → subject map: rows of [A | t].
    pub transform: [[f64; 4]; 3],
    pub params: FitParams,
}

impl Anatomy {
    /// The surfaces fat can hold to, in part-id order: bones, muscle, groove.
    pub fn surfaces(&self) -> Vec<(&str, &Sweep)> {
        let mut v: Vec<(&str, &Sweep)> = self
            .bones
            .iter()
            .map(|b| (b.name.as_str(), &b.sweep))
            .collect();
        if let Some(m) = &self.muscle {
            v.push((m.part.name.as_str(), &m.part.sweep));
            v.push(("groove", &m.groove));
        }
        v
    }

    /// The horizontal direction from the ankle towards the MTP joints' centroid (unit;
    /// +y without them).
    pub fn forward(&self) -> [f64; 3] {
        let mtp: Vec<[f64; 3]> = self
            .joints
            .iter()
            .filter(|j| j.name.starts_with("mtp"))
            .map(|j| j.centre)
            .collect();
        match (self.joint("ankle"), mtp.is_empty()) {
            (Some(a), false) => {
                let c = centroid(&mtp);
                unit([c[0] - a.centre[0], c[1] - a.centre[1], 0.0])
            }
            _ => [0.0, 1.0, 0.0],
        }
    }

    pub fn joint(&self, name: &str) -> Option<&Joint> {
        self.joints.iter().find(|j| j.name == name)
    }
}

fn centroid(p: &[[f64; 3]]) -> [f64; 3] {
    let mut c = [0.0; 3];
    for q in p {
        for k in 0..3 {
            c[k] += q[k] / p.len().max(1) as f64;
        }
    }
    c
}

/// A sweep fitted to surface points of one bone: `k` slabs along `dir`, each slab's
/// centroid a control point and its farthest point per angular bin a section radius.
pub fn fit_sweep(
    points: &[[f64; 3]],
    dir: [f64; 3],
    k: usize,
    up: [f64; 3],
) -> Result<Sweep, String> {
    let dir = unit(dir);
    if points.len() < 50 {
        return Err(format!(
            "a bone needs ≥ 50 surface points, got {}",
            points.len()
        ));
    }
    let c = centroid(points);
    let t: Vec<f64> = points.iter().map(|p| dot(sub(*p, c), dir)).collect();
    let (lo, hi) = t
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    let k = k.max(3);
    let slab = (hi - lo) / k as f64;
    let mut rings = Vec::with_capacity(k);
    for i in 0..k {
        let (a, b) = (lo + i as f64 * slab, lo + (i + 1) as f64 * slab);
        let members: Vec<[f64; 3]> = points
            .iter()
            .zip(&t)
            .filter(|(_, &v)| v >= a && v <= b)
            .map(|(p, _)| *p)
            .collect();
        if members.len() < 8 {
            continue;
        }
        let mc = centroid(&members);
        // bins about the slab centroid in a plane ⟂ dir
        let e1 = unit(sub(up, dir.map(|v| v * dot(up, dir))));
        let e2 = [
            dir[1] * e1[2] - dir[2] * e1[1],
            dir[2] * e1[0] - dir[0] * e1[2],
            dir[0] * e1[1] - dir[1] * e1[0],
        ];
        let mut far = vec![0.0f64; ANGLES];
        for p in &members {
            let d = sub(*p, mc);
            let (x, y) = (dot(d, e1), dot(d, e2));
            let j = ((y.atan2(x).rem_euclid(2.0 * std::f64::consts::PI))
                / (2.0 * std::f64::consts::PI)
                * ANGLES as f64) as usize
                % ANGLES;
            far[j] = far[j].max((x * x + y * y).sqrt());
        }
        // empty bins: the mean of the nearest filled neighbours
        let filled: Vec<usize> = (0..ANGLES).filter(|&j| far[j] > 0.0).collect();
        if filled.len() < 3 {
            continue;
        }
        let orig = far.clone();
        for j in 0..ANGLES {
            if orig[j] > 0.0 {
                continue;
            }
            let mut l = j;
            while orig[l] == 0.0 {
                l = (l + ANGLES - 1) % ANGLES;
            }
            let mut r = j;
            while orig[r] == 0.0 {
                r = (r + 1) % ANGLES;
            }
            far[j] = 0.5 * (orig[l] + orig[r]);
        }
        let mid = 0.5 * (a + b);
        let centre = axpy(mc, mid - dot(sub(mc, c), dir), dir);
        let ring: Vec<[f64; 3]> = (0..ANGLES)
            .map(|j| {
                let phi = 2.0 * std::f64::consts::PI * (j as f64 + 0.5) / ANGLES as f64;
                let r = far[j].max(0.5);
                let e = [0, 1, 2].map(|q| e1[q] * phi.cos() + e2[q] * phi.sin());
                axpy(centre, r, e)
            })
            .collect();
        rings.push(ring);
    }
    if rings.len() < 2 {
        return Err("a bone needs at least two populated slabs".into());
    }
    Sweep::from_rings(&rings, up, ANGLES).map_err(|e| e.to_string())
}

/// The template from the (standing) VHF phantom: see the module docs.
pub fn template_from_phantom(ph: &Phantom) -> Result<Template, String> {
    let part = |n: &str| {
        ph.parts
            .iter()
            .find(|p| p.name == n)
            .ok_or_else(|| format!("phantom: no {n}"))
    };
    let pts = |names: &[&str]| -> Result<Vec<[f64; 3]>, String> {
        let mut v = Vec::new();
        for n in names {
            v.extend(
                part(n)?
                    .mesh
                    .points
                    .positions
                    .iter()
                    .map(|p| p.map(|c| c as f64)),
            );
        }
        Ok(v)
    };
    let joint = |n: &str| {
        ph.joints
            .iter()
            .find(|j| j.name == n)
            .cloned()
            .ok_or_else(|| format!("phantom: no joint {n}"))
    };
    let (knee, ankle) = (joint("knee")?, joint("ankle")?);
    let rays = crate::phantom::toe_rays(&ph.parts).map_err(|e| e.to_string())?;
    let mut bones = Vec::new();
    let up = [0.0, 0.0, 1.0];
    let shin = fit_sweep(
        &pts(&["bone_tibia"])?,
        sub(knee.centre, ankle.centre),
        14,
        rays.axial,
    )?;
    bones.push(BoneSpec {
        name: "tibia".into(),
        joint: Some("knee".into()),
        sweep: (&shin).into(),
    });
    let foot = fit_sweep(
        &pts(&crate::phantom::FOOT_BONES[..7])?, // the tarsals
        rays.axial,
        10,
        up,
    )?;
    bones.push(BoneSpec {
        name: "foot".into(),
        joint: Some("ankle".into()),
        sweep: (&foot).into(),
    });
    // the toe rays: the Phalanges vertices by their ray's label (nearest labelled grid
    // point within 1.5 mm), each ray cut at its metatarsal head
    let g = &rays.grid;
    let label_at = |p: [f64; 3]| -> u8 {
        let idx = [0, 1, 2].map(|a| ((p[a] - g.origin[a]) / g.h).round() as i64);
        let reach = (1.5 / g.h).ceil() as i64;
        let mut best = (f64::MAX, 0u8);
        for dz in -reach..=reach {
            for dy in -reach..=reach {
                for dx in -reach..=reach {
                    let (i, j, k) = (idx[0] + dx, idx[1] + dy, idx[2] + dz);
                    if i < 0
                        || j < 0
                        || k < 0
                        || i >= g.dims[0] as i64
                        || j >= g.dims[1] as i64
                        || k >= g.dims[2] as i64
                    {
                        continue;
                    }
                    let l =
                        rays.labels[i as usize + g.dims[0] * (j as usize + g.dims[1] * k as usize)];
                    let d = (dx * dx + dy * dy + dz * dz) as f64;
                    if l > 0 && d < best.0 {
                        best = (d, l);
                    }
                }
            }
        }
        best.1
    };
    let phal = pts(&["bone_phalanges"])?;
    let labels: Vec<u8> = phal.par_iter().map(|p| label_at(*p)).collect();
    for r in 0..5 {
        let head = rays.heads[r];
        let dir = unit(sub(rays.tips[r], head));
        let ray: Vec<[f64; 3]> = phal
            .iter()
            .zip(&labels)
            .filter(|(_, &l)| l as usize == r + 1)
            .map(|(p, _)| *p)
            .collect();
        let (rear, front): (Vec<[f64; 3]>, Vec<[f64; 3]>) =
            ray.iter().partition(|p| dot(sub(**p, head), dir) < 0.0);
        let rear_dir = unit(sub(head, centroid(&rear)));
        let rear_s = fit_sweep(&rear, rear_dir, 10, up)?;
        let front_s = fit_sweep(&front, dir, 10, up)?;
        bones.push(BoneSpec {
            name: format!("toe{}_rear", r + 1),
            joint: Some("ankle".into()),
            sweep: (&rear_s).into(),
        });
        bones.push(BoneSpec {
            name: format!("toe{}_front", r + 1),
            joint: Some(format!("mtp{}", r + 1)),
            sweep: (&front_s).into(),
        });
    }
    // a slab's farthest points overestimate a curved or tapering bone: every section is
    // kept 1 mm inside the template subject's own skin (its thinnest tissue is 1.09 mm)
    let own = SkinQuery::from_f32(&ph.skin.points.positions, &ph.skin.triangles)?;
    for b in bones.iter_mut() {
        let s = b.sweep.build().map_err(|e| e.to_string())?;
        b.sweep = (&keep_inside(&s, &own, 1.0)?).into();
    }
    // the skin sample: the first vertex in each 5 mm cell, to 0.01 mm
    let mut seen = std::collections::HashSet::new();
    let skin: Vec<[f64; 3]> = ph
        .skin
        .points
        .positions
        .iter()
        .filter(|p| seen.insert(p.map(|c| (c as f64 / 5.0).floor() as i64)))
        .map(|p| p.map(|c| (c as f64 * 100.0).round() / 100.0))
        .collect();
    // sections and control points to 1 µm: the file stays small and diffs stay readable
    let r3 = |v: f64| (v * 1000.0).round() / 1000.0;
    for b in bones.iter_mut() {
        for c in b.sweep.control.iter_mut() {
            *c = c.map(r3);
        }
        for sec in b.sweep.sections.iter_mut() {
            sec.s = r3(sec.s);
            for r in sec.radii.iter_mut() {
                *r = r3(*r);
            }
        }
    }
    Ok(Template {
        name: "vhf".into(),
        attribution: ph.attribution.clone(),
        bones,
        joints: ph.joints.clone(),
        skin,
        missing: vec![
            "femur: the Visible Human lower-limb data end at the knee; no thigh bone".into(),
        ],
    })
}

/// A closed skin mesh for queries (oriented: inside tests work).
pub struct SkinQuery {
    mesh: parry3d::shape::TriMesh,
}

impl SkinQuery {
    pub fn new(nodes: &[[f64; 3]], faces: &[[u32; 3]]) -> Result<SkinQuery, String> {
        let v: Vec<[f32; 3]> = nodes.iter().map(|p| p.map(|c| c as f32)).collect();
        SkinQuery::from_f32(&v, faces)
    }

    pub fn from_f32(nodes: &[[f32; 3]], faces: &[[u32; 3]]) -> Result<SkinQuery, String> {
        let v = nodes
            .iter()
            .map(|p| parry3d::math::Vector::new(p[0], p[1], p[2]))
            .collect();
        let mesh = parry3d::shape::TriMesh::with_flags(
            v,
            faces.to_vec(),
            parry3d::shape::TriMeshFlags::ORIENTED,
        )
        .map_err(|e| format!("skin mesh: {e:?}"))?;
        Ok(SkinQuery { mesh })
    }

    /// The mesh queried.
    pub fn mesh(&self) -> crate::geometry::crop::Mesh {
        crate::geometry::crop::Mesh {
            vertices: self
                .mesh
                .vertices()
                .iter()
                .map(|v| [v.x as f64, v.y as f64, v.z as f64])
                .collect(),
            triangles: self.mesh.indices().to_vec(),
        }
    }

    /// The nearest skin point and whether `p` is inside.
    pub fn project(&self, p: [f64; 3]) -> ([f64; 3], bool) {
        let q = parry3d::math::Vector::new(p[0] as f32, p[1] as f32, p[2] as f32);
        let pr = self.mesh.project_local_point(q, false);
        (
            [pr.point.x as f64, pr.point.y as f64, pr.point.z as f64],
            pr.is_inside,
        )
    }

    /// Signed distance to the skin: positive inside.
    pub fn depth(&self, p: [f64; 3]) -> f64 {
        self.depth_from(p).0
    }

    /// [`SkinQuery::depth`] and the nearest skin point it is measured from.
    pub fn depth_from(&self, p: [f64; 3]) -> (f64, [f64; 3]) {
        let (q, inside) = self.project(p);
        let d = norm(sub(p, q));
        (if inside { d } else { -d }, q)
    }

    /// The distance from `o` along unit `d` to the skin.
    pub fn ray(&self, o: [f64; 3], d: [f64; 3], max: f64) -> Option<f64> {
        let ray = Ray::new(
            parry3d::math::Vector::new(o[0] as f32, o[1] as f32, o[2] as f32),
            parry3d::math::Vector::new(d[0] as f32, d[1] as f32, d[2] as f32),
        );
        self.mesh
            .cast_local_ray(&ray, max as f32, false)
            .map(|t| t as f64)
    }
}

use register::apply;
fn apply_dir(t: &[[f64; 4]; 3], d: [f64; 3]) -> [f64; 3] {
    unit([0, 1, 2].map(|r| t[r][0] * d[0] + t[r][1] * d[1] + t[r][2] * d[2]))
}

/// The calf muscle on the fitted tibia: stations from the ankle's level (0) to the knee's
/// (1); at each, from the tibia's posterior surface a ray backwards to the skin gives the
/// bone-to-skin distance D, and the station's circle has diameter D − `min_fat`, touching
/// the tibia behind (so its sections are parallel to the tibia's). The belly runs from 0.3
/// to 0.9 with tapered ends at 0.15 and 0.97; the diameters are interpolated by the
/// sweep's cubic spline.
pub fn calf_muscle(
    tibia: &Sweep,
    ankle: &Joint,
    knee: &Joint,
    forward: [f64; 3],
    skin: &SkinQuery,
    p: &FitParams,
) -> Result<Muscle, String> {
    let (sa, _) = tibia.axis.nearest(ankle.centre);
    let (sk, _) = tibia.axis.nearest(knee.centre);
    let stations = [
        (0.15, 0.3),
        (0.3, 1.0),
        (0.45, 1.0),
        (0.6, 1.0),
        (0.75, 1.0),
        (0.9, 1.0),
        (0.97, 0.5),
    ];
    let mut centres = Vec::new();
    let mut radii = Vec::new();
    let mut table = Vec::new();
    for &(f, taper) in &stations {
        let s = sa + f * (sk - sa);
        let (o, t, n, b) = tibia.frame(s);
        let back = unit(sub(
            forward.map(|v| -v),
            t.map(|v| v * dot(forward.map(|v| -v), t)),
        ));
        let phi = dot(back, b).atan2(dot(back, n));
        let surf = tibia.surface_point(s, phi);
        let d_skin = skin
            .ray(axpy(surf, 0.01, back), back, 300.0)
            .ok_or_else(|| {
                format!(
                    "calf: no skin behind the tibia at {:.0} % of its height",
                    100.0 * f
                )
            })?;
        let d = ((d_skin - p.min_fat) * taper).max(2.0);
        let _ = o;
        centres.push(axpy(surf, 0.5 * d, back));
        radii.push(0.5 * d);
        table.push([f, d]);
    }
    let probe = Sweep::new(
        centres.clone(),
        vec![
            SweepSection {
                s: 0.0,
                radii: vec![1.0; ANGLES],
            },
            SweepSection {
                s: 1e3,
                radii: vec![1.0; ANGLES],
            },
        ],
        tibia.up,
    )
    .map_err(|e| e.to_string())?;
    let sections = centres
        .iter()
        .zip(&radii)
        .map(|(c, r)| SweepSection {
            s: probe.axis.nearest(*c).0,
            radii: Profile::Circle(*r).radii(ANGLES),
        })
        .collect();
    let sweep = Sweep::new(centres, sections, tibia.up).map_err(|e| e.to_string())?;
    // between stations the spline can bulge: kept `min_fat` inside the skin as the bones
    let sweep = keep_inside(&sweep, skin, p.min_fat)?;
    let groove = groove(tibia, &sweep)?;
    let groove = keep_inside(&groove, skin, p.min_fat)?;
    Ok(Muscle {
        part: Part {
            name: "calf".into(),
            joint: Some("ankle".into()),
            sweep,
        },
        stations: table,
        gain: p.calf_gain,
        groove,
    })
}

/// The groove between the tibia and the calf: per calf section, the convex hull of the
/// tibia's and the muscle's sections there (the paper's line a–b on each side).
pub fn groove(tibia: &Sweep, sweep: &Sweep) -> Result<Sweep, String> {
    let mut rings = Vec::new();
    for sec in &sweep.sections {
        let (o, _, n, b) = sweep.frame(sec.s);
        let (st, _) = tibia.axis.nearest(o);
        let mut pts2: Vec<[f64; 2]> = Vec::new();
        let proj = |q: [f64; 3]| {
            let d = sub(q, o);
            [dot(d, n), dot(d, b)]
        };
        for j in 0..4 * ANGLES {
            let phi = 2.0 * std::f64::consts::PI * j as f64 / (4 * ANGLES) as f64;
            pts2.push(proj(tibia.surface_point(st, phi)));
            pts2.push(proj(sweep.surface_point(sec.s, phi)));
        }
        let hull = crate::geometry::plane::convex_hull(&pts2);
        rings.push(
            hull.iter()
                .map(|h| axpy(axpy(o, h[0], n), h[1], b))
                .collect::<Vec<_>>(),
        );
    }
    Sweep::from_rings(&rings, tibia.up, ANGLES).map_err(|e| e.to_string())
}

/// The joint a joint's rotation is carried by (the kinematic chain of the paper's model:
/// the thigh is the root; the knee carries the shin, the ankle the foot, each MTP joint
/// its toe's front bone).
pub fn parent_joint(name: &str) -> Option<&'static str> {
    match name {
        "ankle" => Some("knee"),
        n if n.starts_with("mtp") => Some("ankle"),
        _ => None,
    }
}

/// Carries a sweep through an affine map: its rings mapped, the sweep rebuilt through them.
pub fn transform_sweep(s: &Sweep, t: &[[f64; 4]; 3]) -> Result<Sweep, String> {
    map_sweep(s, |p| apply(t, p), apply_dir(t, s.up))
}

/// Carries a sweep through any smooth map `f` of space (`up` the mapped up direction):
/// its rings mapped, the sweep rebuilt through them.
pub fn map_sweep(
    s: &Sweep,
    f: impl Fn([f64; 3]) -> [f64; 3],
    up: [f64; 3],
) -> Result<Sweep, String> {
    let rings: Vec<Vec<[f64; 3]>> = s
        .rings()
        .into_iter()
        .map(|r| r.into_iter().map(&f).collect())
        .collect();
    Sweep::from_rings(&rings, up, s.angles()).map_err(|e| e.to_string())
}

/// Shrinks the sections until the surface is at least `min_fat` inside the skin: checked
/// at every section and at three places between neighbours, at twice the sweep's angles;
/// a shortfall between two sections shrinks both at the nearest angles. Up to eight passes.
fn keep_inside(s: &Sweep, skin: &SkinQuery, min_fat: f64) -> Result<Sweep, String> {
    keep_inside_by(s, skin, &|_, _| min_fat)
}

/// The minimum tissue between a bone's surface point and its nearest skin point.
type Minimum<'a> = &'a (dyn Fn([f64; 3], [f64; 3]) -> f64 + Sync);

/// The thinnest a bone's section gets when [`keep_inside_by`] and [`keep_clear`] shrink it
/// (mm).
const RADIUS_FLOOR: f64 = 0.5;
/// [`axis_inside`]'s walk: at most this many steps of at most this length (mm), each away
/// from the nearest skin point, so that a thin toe's axis climbs to its middle, not through it.
const AXIS_STEPS: usize = 10;
const AXIS_STEP: f64 = 1.0;

/// The axis moved into the skin where it runs nearer to it than [`RADIUS_FLOOR`] plus the
/// region's minimum tissue, which no shrinking of the radii can mend: each such section's
/// ring moved away from the nearest skin point to its axis point (on the envelope, or a
/// skin net's node `nodes` inside it, which can lie a few millimetres deeper: the net cuts
/// across a toe; `most` is the largest minimum) until that deep, in steps ([`AXIS_STEPS`]),
/// kept only where it ends deeper than it began. The axis is tried at each section and at
/// a quarter, half and three quarters of the way to the next; a ring moves by the largest
/// shift of the points it carries. On the simulated capture a phalanx carried by its
/// bone's similarity into a toe's tip ran 1 mm out of the skin over its last 15 mm, and a
/// net's pit between two sections of the fifth metatarsal's base came within 0.1 mm of it.
fn axis_inside(
    s: &Sweep,
    skin: &SkinQuery,
    nodes: &[[f64; 3]],
    min_fat: Minimum,
    most: f64,
) -> Result<Sweep, String> {
    // nodes farther than the largest minimum from the bone's box are never too near its axis
    let nodes: Vec<[f64; 3]> = nodes
        .iter()
        .filter(|q| s.box_distance(**q) < most + RADIUS_FLOOR)
        .copied()
        .collect();
    // (depth, the skin point it is measured from, its minimum tissue)
    let depth = |c: [f64; 3]| {
        let mut best = skin.depth_from(c);
        if best.0 >= 0.0 {
            for n in &nodes {
                let dn = norm(sub(c, *n));
                if dn < best.0 {
                    best = (dn, *n);
                }
            }
        }
        (best.0, best.1, min_fat(c, best.1))
    };
    // the axis at each section and a quarter, a half and three quarters of the way to the
    // next (a net's pit between two sections 7 mm apart), with the sections it moves
    let secs = &s.sections;
    let mut samples: Vec<(f64, usize, usize)> = Vec::new();
    for k in 0..secs.len() {
        samples.push((secs[k].s, k, k));
        if k + 1 < secs.len() {
            for f in [0.25, 0.5, 0.75] {
                samples.push((secs[k].s + f * (secs[k + 1].s - secs[k].s), k, k + 1));
            }
        }
    }
    let shifts: Vec<Option<[f64; 3]>> = samples
        .iter()
        .map(|&(sv, _, _)| {
            let c0 = s.frame(sv).0;
            let (d0, _, m0) = depth(c0);
            let mut c = c0;
            for _ in 0..AXIS_STEPS {
                let (d, q, m) = depth(c);
                let need = m + RADIUS_FLOOR - d;
                if need <= 0.0 {
                    break;
                }
                let inward = unit(if d >= 0.0 { sub(c, q) } else { sub(q, c) });
                c = axpy(c, (need + 0.05).min(AXIS_STEP), inward);
            }
            let (d1, _, m1) = depth(c);
            (c != c0 && m1 - d1 < m0 - d0).then(|| sub(c, c0))
        })
        .collect();
    // each ring moved by the largest shift of the samples it carries
    let mut shift = vec![[0.0f64; 3]; secs.len()];
    for (&(_, a, b), sh) in samples.iter().zip(&shifts) {
        if let Some(sh) = sh {
            for k in [a, b] {
                if norm(*sh) > norm(shift[k]) {
                    shift[k] = *sh;
                }
            }
        }
    }
    if shift.iter().all(|v| *v == [0.0; 3]) {
        return Ok(s.clone());
    }
    let mut rings = s.rings();
    for (ring, sh) in rings.iter_mut().zip(&shift) {
        for p in ring.iter_mut() {
            *p = add(*p, *sh);
        }
    }
    Sweep::from_rings(&rings, s.up, s.angles()).map_err(|e| e.to_string())
}

/// [`SkinQuery::depth_from`] remembered by the query point's bits: [`keep_inside_by`]'s
/// passes sample the same points again wherever no radius near them changed (and its fine
/// pass repeats its coarse samples), so most of a pass's queries are answered from here,
/// with the same bits.
struct DepthMemo<'a> {
    skin: &'a SkinQuery,
    seen: rustc_hash::FxHashMap<[u64; 3], (f64, [f64; 3])>,
}

impl<'a> DepthMemo<'a> {
    fn new(skin: &'a SkinQuery) -> Self {
        DepthMemo {
            skin,
            seen: Default::default(),
        }
    }

    fn depth_from(&mut self, p: [f64; 3]) -> (f64, [f64; 3]) {
        *self
            .seen
            .entry(p.map(f64::to_bits))
            .or_insert_with(|| self.skin.depth_from(p))
    }
}

/// [`keep_inside`] with a minimum that varies over the skin ([`tissue::Regions`]).
fn keep_inside_by(s: &Sweep, skin: &SkinQuery, min_fat: Minimum) -> Result<Sweep, String> {
    let mut memo = DepthMemo::new(skin);
    let mut sections = s.sections.clone();
    let m = s.angles();
    // four samples between sections until none lacks, then one pass at eight (the radii
    // are a spline: between two sections far apart in radius it can bulge between the
    // samples)
    let mut fine = false;
    for _ in 0..9 {
        let cur =
            Sweep::new(s.control.clone(), sections.clone(), s.up).map_err(|e| e.to_string())?;
        let mut shrink = vec![vec![0.0f64; m]; sections.len()];
        let n = sections.len();
        let per = if fine { 8 } else { 4 };
        for k in 0..n {
            let steps: Vec<f64> = if k + 1 < n {
                (0..per).map(|i| i as f64 / per as f64).collect()
            } else {
                vec![0.0]
            };
            for &f in &steps {
                let sv = if k + 1 < n {
                    sections[k].s + f * (sections[k + 1].s - sections[k].s)
                } else {
                    sections[k].s
                };
                let section = cur.cross_section(sv);
                for j2 in 0..2 * m {
                    let phi = std::f64::consts::PI * j2 as f64 / m as f64;
                    let b = section.point(phi);
                    let (depth, q) = memo.depth_from(b);
                    let min_fat = min_fat(b, q);
                    if depth >= min_fat {
                        continue;
                    }
                    let need = min_fat - depth + 0.05;
                    let (ja, jb) = ((j2 / 2) % m, (j2.div_ceil(2)) % m);
                    for (kk, w) in [(k, 1.0 - f), (k + 1, f)] {
                        if kk < n && w > 0.0 {
                            for j in [ja, jb] {
                                shrink[kk][j] = shrink[kk][j].max(need);
                            }
                        }
                    }
                }
            }
        }
        let mut any = false;
        for (sec, sh) in sections.iter_mut().zip(&shrink) {
            for j in 0..m {
                if sh[j] > 0.0 {
                    sec.radii[j] = (sec.radii[j] - sh[j]).max(RADIUS_FLOOR);
                    any = true;
                }
            }
        }
        if !any {
            if fine {
                break;
            }
            fine = true;
        }
    }
    let mut out = Sweep::new(s.control.clone(), sections, s.up).map_err(|e| e.to_string())?;
    // the tips: a bone's end caps meet at its axis' ends, which no radius moves (a toe's
    // phalanges, carried by the similarity, reach into the toe's tip)
    let full = out.length();
    let mut pulled = [0.0f64; 2];
    for _ in 0..4 {
        let mut moved = false;
        for (e, at_end) in [(0, false), (1, true)] {
            let tip = out.axis.point(if at_end { out.length() } else { 0.0 });
            let (depth, q) = memo.depth_from(tip);
            let need = min_fat(tip, q) - depth;
            if need > 0.0 && pulled[e] + need <= (MAX_PULL_BACK * full).min(MAX_PULL_BACK_MM) {
                if let Some(t) = pull_back(&out, at_end, need + 0.05) {
                    // kept only when the new tip lacks less (along a skin parallel to the
                    // axis, pulling back gains nothing)
                    let tip = t.axis.point(if at_end { t.length() } else { 0.0 });
                    let (d, q) = memo.depth_from(tip);
                    let after = min_fat(tip, q) - d;
                    if after < need {
                        out = t;
                        pulled[e] += need + 0.05;
                        moved = true;
                    }
                }
            }
        }
        if !moved {
            break;
        }
    }
    Ok(out)
}

/// How far the end ring (and the tip) of one end of `s` (`at_end`: the axis' end, else its
/// start) lacks of its minimum tissue inside `skin` (mm; ≤ 0 when none lacks): its ring's
/// points at twice the sweep's angles and its axis point.
fn end_lack(s: &Sweep, skin: &SkinQuery, min_fat: Minimum, at_end: bool) -> f64 {
    let m = s.angles();
    let sv = if at_end { s.length() } else { 0.0 };
    (0..2 * m)
        .map(|j| s.surface_point(sv, std::f64::consts::PI * j as f64 / m as f64))
        .chain([s.axis.point(sv)])
        .map(|b| {
            let (depth, q) = skin.depth_from(b);
            min_fat(b, q) - depth
        })
        .fold(f64::NEG_INFINITY, f64::max)
}

/// A standing bone (its axis within 45° of vertical at its upper end: the tibia, the
/// fibula) cut lower ([`cut_below`]) while its top ring lacks of its minimum tissue under
/// the skins given (the fused surface and the net): no shrinking of radii takes a ring
/// away from a skin across the bone's end, such as a scan's top cap (on the simulated
/// length=1.1 whole leg the tibia's top ring, tilted over 6 mm, came within 1.65 mm of the
/// leg's top for 2). Up to four cuts, each by the lack; the bone is kept as it is where a
/// cut would leave fewer than two rings.
fn lower_top_end(mut s: Sweep, skins: &[Option<&SkinQuery>], min_fat: Minimum) -> Sweep {
    let at_end = s.axis.point(s.length())[2] > s.axis.point(0.0)[2];
    let (_, t, _, _) = s.frame(if at_end { s.length() } else { 0.0 });
    if t[2].abs() < std::f64::consts::FRAC_1_SQRT_2 {
        return s;
    }
    for _ in 0..4 {
        let need = skins
            .iter()
            .flatten()
            .map(|k| end_lack(&s, k, min_fat, at_end))
            .fold(f64::NEG_INFINITY, f64::max);
        if need <= 0.0 {
            break;
        }
        let rings = s.rings();
        let Some(ring) = (if at_end { rings.last() } else { rings.first() }) else {
            break;
        };
        let top = ring.iter().map(|p| p[2]).fold(f64::MIN, f64::max);
        match cut_below(&s, top - need - 0.05) {
            Some((t, _)) => s = t,
            None => break,
        }
    }
    s
}

/// The most of a bone's length [`keep_inside_by`] takes off its tips (per end), as a
/// share of its length and in mm: a tip lacks a millimetre or two where the similarity
/// carried a phalanx into a toe's tip; more is a bone running along the skin (bounded by
/// the share alone, the VHF pipeline's fit gave a heel node a fat spring of 34 mm where a
/// bone was 5 mm away).
const MAX_PULL_BACK: f64 = 0.3;
const MAX_PULL_BACK_MM: f64 = 4.0;

/// The sweep with one end (`at_end`: the end of the axis, else its start) pulled back
/// along the axis by `by` mm: the end ring moved towards its neighbour, rings dropped when
/// it would reach them (`None` when fewer than two would be left).
fn pull_back(s: &Sweep, at_end: bool, by: f64) -> Option<Sweep> {
    let mut rings = s.rings();
    if !at_end {
        rings.reverse();
    }
    let mut left = by;
    loop {
        let n = rings.len();
        if n < 2 {
            return None;
        }
        let (a, b) = (centroid(&rings[n - 2]), centroid(&rings[n - 1]));
        let seg = norm(sub(b, a));
        if left < 0.8 * seg {
            let d = scale(sub(a, b), left / seg);
            for p in &mut rings[n - 1] {
                *p = add(*p, d);
            }
            break;
        }
        left -= seg;
        rings.pop();
    }
    if rings.len() < 2 {
        return None;
    }
    if !at_end {
        rings.reverse();
    }
    Sweep::from_rings(&rings, s.up, s.angles()).ok()
}

/// Shrinks the sections until every skin node is at least `min_fat` (at most `most`)
/// outside: the skin
/// net's nodes can lie inside the finer envelope (a coarse net cuts across a toe's tip),
/// and a node inside a bone has no fat. A node too near shrinks the two sections either
/// side of its arc length at the two angles either side of its direction. Up to eight
/// passes.
fn keep_clear(s: &Sweep, nodes: &[[f64; 3]], min_fat: Minimum, most: f64) -> Result<Sweep, String> {
    let mut sections = s.sections.clone();
    let m = s.angles();
    let mut cur = s.clone();
    // nodes `most` (the largest minimum) or more from the bone's box are never near it,
    // and the bone only shrinks
    let nodes: Vec<[f64; 3]> = nodes
        .iter()
        .filter(|q| s.box_distance(**q) < most)
        .copied()
        .collect();
    for _ in 0..8 {
        let near: Vec<(f64, f64, f64)> = nodes
            .par_iter()
            .filter_map(|&q| {
                let (d, inside) = cur.probe(q);
                if d >= most && !inside {
                    return None;
                }
                let (sv, _) = cur.axis.nearest(q);
                let min_fat = min_fat(cur.axis.point(sv), q);
                if d >= min_fat && !inside {
                    return None;
                }
                let need = if inside { min_fat + d } else { min_fat - d };
                if need <= 0.0 {
                    return None;
                }
                let (o, _, n, b) = cur.frame(sv);
                let r = sub(q, o);
                Some((sv, dot(r, b).atan2(dot(r, n)), need + 0.05))
            })
            .collect();
        if near.is_empty() {
            break;
        }
        let ns = sections.len();
        let mut shrink = vec![vec![0.0f64; m]; ns];
        for &(sv, phi, need) in &near {
            let k = sections.partition_point(|x| x.s <= sv).saturating_sub(1);
            let x = phi.rem_euclid(2.0 * std::f64::consts::PI) / (2.0 * std::f64::consts::PI)
                * m as f64;
            let (ja, jb) = ((x.floor() as usize) % m, (x.floor() as usize + 1) % m);
            for kk in [k, (k + 1).min(ns - 1)] {
                for j in [ja, jb] {
                    shrink[kk][j] = shrink[kk][j].max(need);
                }
            }
        }
        for (sec, sh) in sections.iter_mut().zip(&shrink) {
            for j in 0..m {
                if sh[j] > 0.0 {
                    sec.radii[j] = (sec.radii[j] - sh[j]).max(RADIUS_FLOOR);
                }
            }
        }
        cur = Sweep::new(s.control.clone(), sections.clone(), s.up).map_err(|e| e.to_string())?;
    }
    Ok(cur)
}

/// A joint is fitted only with at least this much measured skin above its centre (mm).
pub const JOINT_MARGIN: f64 = 10.0;

/// Landmarks a user gives the fit (world mm): `heel` (the heel's rearmost point) and `toe`
/// (the tip of the longest toe) replace the ones found on the skin.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Landmarks {
    pub heel: Option<[f64; 3]>,
    pub toe: Option<[f64; 3]>,
}

impl Landmarks {
    /// `NAME:x,y,z` items (heel, toe).
    pub fn parse(items: &[String]) -> Result<Landmarks, String> {
        let mut l = Landmarks::default();
        for it in items {
            let (name, xyz) = it
                .split_once(':')
                .ok_or_else(|| format!("--landmark {it}: expected NAME:x,y,z (heel or toe)"))?;
            let v: Vec<f64> = xyz
                .split(',')
                .map(|c| c.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|_| format!("--landmark {it}: expected three numbers x,y,z (mm)"))?;
            let p: [f64; 3] = v
                .try_into()
                .ok()
                .filter(|p: &[f64; 3]| p.iter().all(|c| c.is_finite()))
                .ok_or_else(|| {
                    format!("--landmark {it}: expected three finite numbers x,y,z (mm)")
                })?;
            match name.trim() {
                "heel" => l.heel = Some(p),
                "toe" => l.toe = Some(p),
                other => {
                    return Err(format!(
                        "--landmark {it}: unknown landmark {other} (known: heel, toe)"
                    ))
                }
            }
        }
        Ok(l)
    }
}

/// Fits the template to a measured skin (nodes and closed faces): see the module docs.
///
/// `envelope` is the finest closed surface of the subject at hand (the fused surface
/// mesh, or the imported skin): the registration, the coverage, the tissue checks and the
/// calf's rays use it; the skin net's `nodes` get the fat springs.
pub fn fit(
    nodes: &[[f64; 3]],
    envelope: &SkinQuery,
    template: &Template,
    p: &FitParams,
) -> Result<Anatomy, String> {
    fit_with(nodes, envelope, None, template, p, &Landmarks::default())
}

/// [`fit`] with a user's landmarks, and the skin net's own faces `net` where the envelope
/// is another surface (the fused one): the bones are then kept inside both by their
/// region's minimum. The net's faces are chords of the envelope and lie inside it (by up
/// to 0.25 mm on the simulated family's toes at 2 mm), and the net is the skin that bends.
pub fn fit_with(
    nodes: &[[f64; 3]],
    envelope: &SkinQuery,
    net: Option<&SkinQuery>,
    template: &Template,
    p: &FitParams,
    landmarks: &Landmarks,
) -> Result<Anatomy, String> {
    use crate::geometry::crop::{coverage, Top};
    use register::{Covered, FootLandmarks};
    let skin = envelope;
    let mesh = skin.mesh();
    let cov = coverage(&mesh);
    let top = match cov.ends {
        Top::Closed => f64::INFINITY,
        _ => cov.top,
    };
    let reach = if top.is_finite() {
        top
    } else {
        mesh.vertices.iter().map(|v| v[2]).fold(f64::MIN, f64::max)
    };
    let measured = register::thin(&mesh.vertices, 4.0, 20_000);
    let lm = FootLandmarks::find(&measured, reach)?.with(landmarks.heel, landmarks.toe);
    log::info!(
        "fit: the scan ends at z = {:.1} mm ({:?}); floor {:.1} mm, heel {:.1?}, toe {:.1?} (given: heel {}, toe {}), foot length {:.1} mm",
        cov.top,
        cov.ends,
        lm.floor,
        lm.heel,
        lm.toe,
        landmarks.heel.is_some(),
        landmarks.toe.is_some(),
        norm(sub(lm.toe, lm.heel))
    );
    let t_top = template.skin.iter().map(|v| v[2]).fold(f64::MIN, f64::max);
    let lt = FootLandmarks::find(&template.skin, t_top)?;
    let covered = Covered { top };
    let t0 = register::similarity(&lt, &lm);
    let t = register::affine_icp(&template.skin, skin, &covered, t0, p.iterations);
    let field = register::thin_plate(&template.skin, &measured, skin, &covered, t);
    let mut missing = template.missing.clone();
    let ends = |what: &str, z: f64| {
        format!(
            "{what}: the scan ends at z = {top:.0} mm ({}), below where it would be (z = {z:.0} mm)",
            match cov.ends {
                Top::Cap => "a flat cap",
                Top::OpenRim => "an open rim",
                Top::Closed => "closed",
            }
        )
    };
    let mut joints = Vec::new();
    for j in &template.joints {
        let centre = field.apply(j.centre);
        if centre[2] > top - JOINT_MARGIN {
            missing.push(ends(&format!("joint {}", j.name), centre[2]));
            continue;
        }
        joints.push(Joint {
            name: j.name.clone(),
            centre,
            axis: field.apply_dir(j.centre, j.axis),
        });
    }
    let mtp = |k: usize| {
        joints
            .iter()
            .find(|j| j.name == format!("mtp{}", k + 1))
            .map(|j| j.centre)
    };
    let regions = tissue::Regions::new(&lm, [0, 1, 2, 3, 4].map(mtp));
    // each bone's minimum tissue and the largest it can be
    let minimum_of = |bone: &str| {
        let bone = bone.to_string();
        let (regions, p) = (&regions, p);
        move |b: [f64; 3], q: [f64; 3]| {
            if p.tissue_priors {
                regions.minimum(&bone, b, q, p.min_fat)
            } else {
                p.min_fat
            }
        }
    };
    let most_of = |bone: &str| {
        if p.tissue_priors {
            regions.most_for(bone, p.min_fat)
        } else {
            p.min_fat
        }
    };
    // each bone fitted, and whether the scan's top cut it
    let fitted: Vec<Result<(Part, bool), String>> = template
        .bones
        .par_iter()
        .map(|b| -> Result<(Part, bool), String> {
            let s = b
                .sweep
                .build()
                .map_err(|e| format!("template bone {}: {e}", b.name))?;
            // one similarity per bone, fitted to its surface carried by the field
            let x: Vec<[f64; 3]> = s.rings().into_iter().flatten().collect();
            let y: Vec<[f64; 3]> = x.iter().map(|q| field.apply(*q)).collect();
            let sim = register::similarity_fit(&x, &y)
                .ok_or_else(|| format!("bone {}: no similarity fits its warped surface", b.name))?;
            let s = transform_sweep(&s, &sim)?;
            let (s, cut) = cut_below(&s, top - p.min_fat).ok_or_else(|| {
                ends(
                    &b.name,
                    s.axis.point(0.0)[2].min(s.axis.point(s.length())[2]),
                )
            })?;
            let (minimum, most) = (minimum_of(&b.name), most_of(&b.name));
            let s = axis_inside(&s, skin, nodes, &minimum, most)?;
            let s = keep_inside_by(&s, skin, &minimum)?;
            let s = match net {
                Some(net) => keep_inside_by(&s, net, &minimum)?,
                None => s,
            };
            let s = lower_top_end(s, &[Some(skin), net], &minimum);
            let s = keep_clear(&s, nodes, &minimum, most)?;
            let part = Part {
                name: b.name.clone(),
                joint: b.joint.clone(),
                sweep: s,
            };
            Ok((part, cut))
        })
        .collect();
    let mut bones = Vec::new();
    for (b, r) in template.bones.iter().zip(fitted) {
        match r {
            Ok((part, cut)) => {
                if cut {
                    missing.push(format!(
                        "{} above z = {:.0} mm: the scan ends there; the bone is cut",
                        b.name, top
                    ));
                }
                bones.push(part)
            }
            Err(why) if why.contains("the scan ends") => missing.push(why),
            Err(e) => return Err(e),
        }
    }
    // each joint inside its bones: the field carries the centre, the bones' similarities
    // and their shrinking inside the skin may leave it just outside (up to 1 mm at the
    // thin fifth ray)
    for j in &mut joints {
        let homes: Vec<&Sweep> = bones
            .iter()
            .filter(|b| is_home(&j.name, &b.name))
            .map(|b| &b.sweep)
            .collect();
        j.centre = into_bones(j.centre, &homes);
    }
    let get = |n: &str| joints.iter().find(|j| j.name == n);
    let tibia = bones.iter().find(|b| b.name == "tibia");
    let muscle = match (tibia, get("ankle"), get("knee")) {
        (Some(tb), Some(a), Some(k)) => {
            let mtp: Vec<[f64; 3]> = joints
                .iter()
                .filter(|j| j.name.starts_with("mtp"))
                .map(|j| j.centre)
                .collect();
            let f = sub(centroid(&mtp), a.centre);
            let forward = unit([f[0], f[1], 0.0]);
            Some(calf_muscle(&tb.sweep, a, k, forward, skin, p)?)
        }
        _ => {
            missing.push(format!(
                "calf muscle: built between the ankle and the knee; the scan ends at z = {top:.0} mm, below the knee"
            ));
            None
        }
    };
    let mut an = Anatomy {
        template: template.name.clone(),
        bones,
        joints,
        muscle,
        fat: Fat::default(),
        missing,
        transform: t,
        params: *p,
    };
    an.fat = fat_springs(&an, nodes);
    Ok(an)
}

/// How deep inside its bone a joint moved into one is put (mm).
pub const JOINT_DEPTH: f64 = 0.5;

/// Whether joint `joint` lies in bone `bone`: the ankle in the tarsal block or the tibia,
/// MTP *k* in its ray's two bones (`toek_rear`, `toek_front`), the knee in the femur's
/// condyles (which the VHF template does not have: its knee sits above the tibial plateau,
/// in no bone of the template).
pub fn is_home(joint: &str, bone: &str) -> bool {
    match joint {
        "ankle" => bone == "foot" || bone == "tibia",
        "knee" => bone == "femur",
        m => m
            .strip_prefix("mtp")
            .is_some_and(|k| bone.starts_with(&format!("toe{k}_"))),
    }
}

/// A joint centre `c` inside one of its bones `homes` as it is; else moved along the
/// straight line to the nearest bone's axis (at least 2 mm in from its ends), to the first
/// point [`JOINT_DEPTH`] inside it (in 1/40 steps; the axis point itself when none is).
fn into_bones(c: [f64; 3], homes: &[&Sweep]) -> [f64; 3] {
    let Some(s) = homes
        .iter()
        .min_by(|a, b| a.coarse_distance(c).total_cmp(&b.coarse_distance(c)))
    else {
        return c;
    };
    if homes.iter().any(|h| h.contains(c)) {
        return c;
    }
    // the axis' ends lie on the end caps: a point 2 mm in from them is inside
    let (sv, _) = s.axis.nearest(c);
    let d = (0.25 * s.length()).min(2.0);
    let a = s.axis.point(sv.clamp(d, s.length() - d));
    (1..=40)
        .map(|i| add(c, scale(sub(a, c), i as f64 / 40.0)))
        .find(|&p| s.contains(p) && s.coarse_distance(p) >= JOINT_DEPTH)
        .unwrap_or(a)
}

/// The sweep without its rings that reach above `z`, ended by a ring interpolated between
/// the last ring kept and the first one dropped, as high as it can be while wholly below
/// `z` (the template's tibia has a ring every 27 mm: without it the bone ended up to that
/// far below a scan's top); `None` when fewer than two rings are left. The flag says
/// whether anything was cut.
fn cut_below(s: &Sweep, z: f64) -> Option<(Sweep, bool)> {
    let rings = s.rings();
    let below = |r: &[[f64; 3]]| r.iter().all(|p| p[2] < z);
    if rings.iter().all(|r| below(r)) {
        return Some((s.clone(), false));
    }
    let mut keep: Vec<Vec<[f64; 3]>> = Vec::new();
    for (i, r) in rings.iter().enumerate() {
        let lerp = |a: &[[f64; 3]], b: &[[f64; 3]], t: f64| -> Vec<[f64; 3]> {
            a.iter()
                .zip(b)
                .map(|(p, q)| [0, 1, 2].map(|k| p[k] + t * (q[k] - p[k])))
                .collect()
        };
        // the highest ring between a kept ring `a` and a dropped one `b` wholly below z
        let between = |a: &[[f64; 3]], b: &[[f64; 3]]| -> Option<Vec<[f64; 3]>> {
            let (mut lo, mut hi) = (0.0, 1.0);
            for _ in 0..40 {
                let t = 0.5 * (lo + hi);
                if below(&lerp(a, b, t)) {
                    lo = t;
                } else {
                    hi = t;
                }
            }
            // a ring within a tenth of the spacing of the kept one adds nothing
            (lo > CUT_MIN_STEP).then(|| lerp(a, b, lo))
        };
        if below(r) {
            if i > 0 && !below(&rings[i - 1]) {
                keep.extend(between(r, &rings[i - 1]));
            }
            keep.push(r.clone());
            if i + 1 < rings.len() && !below(&rings[i + 1]) {
                keep.extend(between(r, &rings[i + 1]));
            }
        }
    }
    if keep.len() < 2 {
        return None;
    }
    Some((Sweep::from_rings(&keep, s.up, s.angles()).ok()?, true))
}

/// A ring interpolated at a cut nearer its kept neighbour than this share of their spacing
/// is left out.
const CUT_MIN_STEP: f64 = 0.1;

/// Fat: for every skin node, the nearest point on a bone, the muscle or the groove that
/// is not buried in another of them; rest length = that distance.
pub fn fat_springs(an: &Anatomy, nodes: &[[f64; 3]]) -> Fat {
    let surf = an.surfaces();
    let found: Vec<(u16, [f64; 3], f64)> = nodes
        .par_iter()
        .map(|&q| {
            // the surfaces by their boxes' distance (a lower bound of their distance):
            // those whose box is farther than the nearest surface + 1 mm are never
            // candidates, so their distance is not needed
            let mut order: Vec<(f64, usize)> = surf
                .iter()
                .enumerate()
                .map(|(i, (_, s))| (s.box_distance(q), i))
                .collect();
            order.sort_by(|a, b| a.0.total_cmp(&b.0));
            let mut coarse = vec![f64::INFINITY; surf.len()];
            let mut lo = f64::INFINITY;
            for &(b, i) in &order {
                if b > lo + 1.0 {
                    break;
                }
                coarse[i] = surf[i].1.coarse_distance(q);
                lo = lo.min(coarse[i]);
            }
            let mut best = (u16::MAX, q, f64::INFINITY);
            // candidates nearest first: one whose coarse distance (within µm of its
            // distance) exceeds the best found cannot beat it
            let mut cand: Vec<usize> = (0..surf.len()).filter(|&i| coarse[i] <= lo + 1.0).collect();
            cand.sort_by(|a, b| coarse[*a].total_cmp(&coarse[*b]).then(a.cmp(b)));
            for i in cand {
                if coarse[i] > best.2 + 0.01 {
                    break;
                }
                let s = surf[i].1;
                let (a, d) = s.nearest(q);
                if d >= best.2 {
                    continue;
                }
                // buried: a little beyond the anchor is inside another solid
                let beyond = axpy(a, 0.1 / d.max(1e-9), sub(a, q));
                let buried = surf.iter().enumerate().any(|(k, (_, o))| {
                    k != i && o.box_distance(beyond) < 3.0 && {
                        let (db, inside) = o.probe(beyond);
                        db < 3.0 && inside && o.probe(a).1
                    }
                });
                if !buried {
                    best = (i as u16, a, d);
                }
            }
            if best.0 == u16::MAX {
                // every candidate buried (inside a solid): the nearest anyway
                let (i, _) = coarse
                    .iter()
                    .enumerate()
                    .min_by(|a, b| a.1.total_cmp(b.1))
                    .expect("surfaces");
                let (a, d) = surf[i].1.nearest(q);
                best = (i as u16, a, d);
            }
            best
        })
        .collect();
    Fat {
        node: (0..nodes.len() as u32).collect(),
        anchor: found.iter().map(|f| f.1).collect(),
        part: found.iter().map(|f| f.0).collect(),
        rest: found.iter().map(|f| f.2).collect(),
    }
}
