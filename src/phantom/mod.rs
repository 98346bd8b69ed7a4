//! Synthetic subjects with known ground truth.
//!
//! The Visible Human phantom: the real bones and lower-leg muscles of one right leg and
//! foot (Visible Human Female, University of Denver, CC BY 4.0, see [`VHF_ATTRIBUTION`])
//! wrapped in a soft-tissue envelope. The envelope is the level set `F = 0` of a smooth
//! minimum over tissue groups of (distance to the group − the group's tissue thickness):
//! thin (3 mm) over the tibia, fibula and patella (6 mm at the malleoli), 3.5 mm over the
//! foot bones, 5 mm over the muscles, under the calcaneus a heel pad growing to 17 mm and
//! under the metatarsal heads the ball's pads (11, 15, 14.5, 12, 9.5 mm, big toe first):
//! the plantar tissue the literature reports ([`crate::anatomy::tissue`]). Distances are exact
//! Euclidean distance transforms of the voxelised solids; the level set is meshed by
//! marching tetrahedra, so the skin is closed, manifold and free of self-intersections.

pub mod cache;
pub mod rays;
pub mod warp;

use crate::error::{Error, Result};
use crate::geometry::{
    distance_transform, iso_surface, voxelize_into, GeneralizedCylinder, Grid, Section, Spline,
};
use converters::TriMesh;
use rayon::prelude::*;
use std::path::Path;

pub const VHF_ATTRIBUTION: &str = "Visible Human Female lower-extremity geometry, Center for Orthopaedic Biomechanics, University of Denver, CC BY 4.0; Andreassen et al., \"Three-dimensional lower extremity musculoskeletal geometry of the Visible Human Female and Male\", Scientific Data 2022, doi:10.1038/s41597-022-01905-2";

/// A named surface of the phantom.
#[derive(Debug, Clone)]
pub struct Part {
    /// e.g. `bone_tibia`, `muscle_soleus`.
    pub name: String,
    pub mesh: TriMesh,
}

/// A joint centre with its axis (world mm, unit axis).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Joint {
    pub name: String,
    pub centre: [f64; 3],
    pub axis: [f64; 3],
}

#[derive(Debug, Clone)]
pub struct Phantom {
    pub skin: TriMesh,
    pub parts: Vec<Part>,
    pub joints: Vec<Joint>,
    /// Named anatomical points (world mm): `toe1`…`toe5`, the distal end of each toe's
    /// bones (big toe first).
    pub landmarks: Vec<(String, [f64; 3])>,
    pub attribution: String,
    pub source: String,
    /// Turn applied to the foot bones about the ankle axis to stand the foot (radians).
    pub dorsiflexion: f64,
}

/// Phantom construction parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PhantomParams {
    /// Voxel size of the distance fields (mm).
    pub voxel: f64,
    /// Smooth-minimum blend radius (mm).
    pub blend: f64,
    /// Gaussian smoothing of the envelope field, σ (mm): rounds the surface and fills
    /// clefts narrower than a few σ, as subcutaneous fat does.
    pub smooth: f64,
    /// Tissue never thinner than this over any bone or muscle (mm).
    pub min_thickness: f64,
    /// Radius of the morphological closing of the anatomy (mm).
    pub closing: f64,
    /// Half-width of the clefts between the toes (mm); 0: the toes stay joined.
    pub toe_cleft: f64,
    /// The clefts begin this far distal of the two metatarsal heads' centres (mm).
    pub toe_web: f64,
    /// Tissue never thinner than this over the toe bones beside a cleft (mm).
    pub toe_tissue: f64,
    /// The heel pad: tissue under the calcaneus's plantar-posterior side (mm; growing
    /// from 5 mm on its other sides).
    pub heel_pad: f64,
    /// The ball's pads: tissue straight under the 1st … 5th metatarsal heads (mm; fading
    /// to the foot bones' 3.5 mm away from straight below).
    pub ball_pad: [f64; 5],
    /// Tissue over the malleoli (mm; the tibia's and fibula's 3 mm elsewhere).
    pub malleolus: f64,
}

impl Default for PhantomParams {
    fn default() -> Self {
        PhantomParams {
            voxel: 1.5,
            blend: 3.0,
            smooth: 3.0,
            min_thickness: 4.0,
            closing: 12.0,
            toe_cleft: 1.5,
            toe_web: 15.0,
            toe_tissue: 2.0,
            heel_pad: HEEL_PAD,
            ball_pad: BALL_PAD,
            malleolus: MALLEOLUS,
        }
    }
}

fn name_of(file: &str) -> String {
    // VHF_Right_Bone_Tibia_smooth.stl → bone_tibia
    let s = file.trim_end_matches(".stl").trim_end_matches("_smooth");
    let s = s.strip_prefix("VHF_Right_").unwrap_or(s);
    let mut parts = s.splitn(2, '_');
    let kind = parts.next().unwrap_or("").to_lowercase();
    let rest = parts
        .next()
        .unwrap_or("")
        .to_lowercase()
        .replace("calcaneous", "calcaneus");
    format!("{kind}_{rest}")
}

/// Reads every STL of `dir` as parts.
fn read_parts(dir: &Path) -> Result<Vec<Part>> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .map_err(|e| Error::bad_input(dir, format!("cannot read: {e}")))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("stl")))
        .collect();
    files.sort();
    files
        .iter()
        .map(|f| {
            Ok(Part {
                name: name_of(&f.file_name().unwrap_or_default().to_string_lossy()),
                mesh: converters::stl::read(f)?,
            })
        })
        .collect()
}

fn bounds(parts: &[&TriMesh]) -> ([f64; 3], [f64; 3]) {
    let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
    for m in parts {
        for p in &m.points.positions {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k] as f64);
                hi[k] = hi[k].max(p[k] as f64);
            }
        }
    }
    (lo, hi)
}

/// Builds the Visible Human phantom from `data` (the `vhf-lower-limb` folder).
pub fn vhf(data: &Path, p: &PhantomParams) -> Result<Phantom> {
    let mut parts = read_parts(&data.join("bones"))?;
    parts.extend(read_parts(&data.join("muscles"))?);
    if parts.len() < 10 {
        return Err(Error::bad_input(
            data,
            format!(
                "expected the VHF bones/ and muscles/ STL files, found {}",
                parts.len()
            ),
        ));
    }
    let dorsiflexion = stand_foot(&mut parts, stand_gap(p))?;
    let rays = toe_rays(&parts)?;
    let meshes: Vec<&TriMesh> = parts.iter().map(|x| &x.mesh).collect();
    let (lo, hi) = bounds(&meshes);
    let grid = Grid::covering(lo, hi, p.voxel, 24.0 + p.closing);
    // tissue groups: (members, thickness function)
    let group_of = |name: &str| -> usize {
        if name.starts_with("muscle_") {
            0
        } else if ["bone_tibia", "bone_fibula", "bone_patella"].contains(&name) {
            1
        } else if name == "bone_calcaneus" {
            3
        } else {
            2
        }
    };
    let mut fields = Vec::new();
    for g in 0..4 {
        let mut inside = vec![false; grid.len()];
        for part in parts.iter().filter(|x| group_of(&x.name) == g) {
            voxelize_into(
                &grid,
                &part.mesh.points.positions,
                &part.mesh.triangles,
                &mut inside,
            );
        }
        fields.push(distance_transform(&grid, &inside));
    }
    // heel pad: thickness grows towards the calcaneus's plantar-posterior side
    let calc = parts
        .iter()
        .find(|x| x.name == "bone_calcaneus")
        .ok_or_else(|| Error::bad_input(data, "no calcaneus STL"))?;
    let cpos = &calc.mesh.points.positions;
    let centroid = {
        let s = cpos.iter().fold([0f64; 3], |a, v| {
            [a[0] + v[0] as f64, a[1] + v[1] as f64, a[2] + v[2] as f64]
        });
        s.map(|c| c / cpos.len() as f64)
    };
    let lowest = cpos
        .iter()
        .min_by(|a, b| a[2].total_cmp(&b[2]))
        .expect("vertices");
    let mut plantar = [
        lowest[0] as f64 - centroid[0],
        lowest[1] as f64 - centroid[1],
        lowest[2] as f64 - centroid[2],
    ];
    let l = (plantar.iter().map(|v| v * v).sum::<f64>()).sqrt();
    plantar = plantar.map(|v| v / l);
    // the patellar ligament (not in the data): a 6 mm thick band from the patella's apex
    // to the tibial tuberosity, so the patella is held where the knee has it
    let pos_of = |n: &str| {
        parts
            .iter()
            .find(|x| x.name == n)
            .map(|x| &x.mesh.points.positions)
    };
    let ligament = match (pos_of("bone_patella"), pos_of("bone_tibia")) {
        (Some(pat), Some(tib)) => {
            let apex = *pat
                .iter()
                .min_by(|a, b| a[2].total_cmp(&b[2]))
                .expect("vertices");
            let top = tib.iter().map(|v| v[2]).fold(f32::MIN, f32::max);
            let tub = tib
                .iter()
                .filter(|v| v[2] > top - 60.0 && v[2] < top - 20.0)
                .max_by(|a, b| a[1].total_cmp(&b[1]))
                .copied();
            tub.map(|t| (apex.map(|c| c as f64), t.map(|c| c as f64)))
        }
        _ => None,
    };
    // the ball's pads: under each metatarsal head, fading as cos² of the angle from
    // straight below its centre (the nearest head's)
    let ball = |q: [f64; 3]| -> f64 {
        (0..5)
            .map(|k| {
                let c = rays.heads[k];
                let below = c[2] - q[2];
                if below <= 0.0 {
                    return 0.0;
                }
                let d2: f64 = (0..3).map(|a| (q[a] - c[a]).powi(2)).sum();
                (p.ball_pad[k] - 3.5).max(0.0) * below * below / d2.max(1e-9)
            })
            .fold(0.0, f64::max)
    };
    // the malleoli: thicker tissue over the tibia and fibula within 25 mm of the ankle's
    // height, fading linearly
    let ankle_z = joints(&parts)?
        .iter()
        .find(|j| j.name == "ankle")
        .map(|j| j.centre[2])
        .expect("ankle");
    let malleoli =
        |q: [f64; 3]| 3.0 + (p.malleolus - 3.0) * (1.0 - (q[2] - ankle_z).abs() / 25.0).max(0.0);
    let [nx, ny, _] = grid.dims;
    let k = p.blend;
    let field_groups: Vec<f32> = (0..grid.len())
        .map(|i| {
            let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
            let q = grid.point(x, y, z);
            let d = [q[0] - centroid[0], q[1] - centroid[1], q[2] - centroid[2]];
            let dn = (d.iter().map(|v| v * v).sum::<f64>()).sqrt().max(1e-9);
            let cos = (d[0] * plantar[0] + d[1] * plantar[1] + d[2] * plantar[2]) / dn;
            let heel = 5.0 + (p.heel_pad - 5.0) * cos.max(0.0).powi(2);
            let t = [5.0, malleoli(q), 3.5 + ball(q), heel];
            // smooth minimum of (distance − thickness) over the groups
            let mut vals: Vec<f64> = (0..4).map(|g| fields[g][i] as f64 - t[g]).collect();
            if let Some((a, b)) = ligament {
                let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
                let aq = [q[0] - a[0], q[1] - a[1], q[2] - a[2]];
                let l2 = ab.iter().map(|v| v * v).sum::<f64>().max(1e-9);
                let s = ((aq[0] * ab[0] + aq[1] * ab[1] + aq[2] * ab[2]) / l2).clamp(0.0, 1.0);
                let d = [0, 1, 2].map(|c| q[c] - (a[c] + s * ab[c]));
                vals.push((d.iter().map(|v| v * v).sum::<f64>()).sqrt() - 6.0 - 3.0);
            }
            let m = vals.iter().copied().fold(f64::INFINITY, f64::min);
            let s: f64 = vals.iter().map(|v| (-(v - m) / k).exp()).sum();
            let f = m - k * s.ln();
            // never exactly zero at a grid point (keeps every triangle non-degenerate)
            (if f == 0.0 { 1e-6 } else { f }) as f32
        })
        .collect();
    // morphological closing of the whole anatomy (radius `closing`): fills the clefts and
    // gaps between structures as the subcutaneous tissue of a real leg does, and makes
    // one body of it
    let nearest: Vec<f32> = (0..grid.len())
        .map(|i| (0..4).map(|g| fields[g][i]).fold(f32::INFINITY, f32::min))
        .collect();
    let r = p.closing as f32;
    let outside_dilation: Vec<bool> = nearest.iter().map(|&d| d > r).collect();
    let d2 = distance_transform(&grid, &outside_dilation);
    let closed: Vec<bool> = d2.iter().map(|&d| d >= r).collect();
    let d3 = distance_transform(&grid, &closed);
    let mut field: Vec<f32> = field_groups
        .iter()
        .zip(&d3)
        .map(|(&f, &d)| f.min(d - p.min_thickness as f32))
        .collect();
    // smooth, then make sure the minimum thickness holds everywhere
    crate::geometry::gaussian_blur(&grid, &mut field, p.smooth);
    // the thickness floor from a lightly smoothed distance (the raw transform of voxel
    // centres is a staircase that would print on the skin where the floor is active)
    let mut nearest = nearest;
    crate::geometry::gaussian_blur(&grid, &mut nearest, 1.5 * p.voxel);
    // the clefts between the toes, and under them a thinner floor
    let clefts = toe_clefts(&grid, &rays, p, &mut field);
    for ((f, d), &(b, toe)) in field.iter_mut().zip(&nearest).zip(&clefts) {
        let general = *d - p.min_thickness as f32;
        let cap = if b > 0.0 {
            (1.0 - b) * general + b * (toe - p.toe_tissue as f32)
        } else {
            general
        };
        *f = f.min(cap);
        if *f == 0.0 {
            *f = 1e-6;
        }
    }
    let (verts, tris) = iso_surface(&grid, &field);
    // the outer surface (the level set may also enclose small internal voids)
    let (verts, tris) = crate::geometry::largest_component(&verts, &tris);
    let mut skin = TriMesh {
        points: converters::PointCloud {
            positions: verts,
            ..Default::default()
        },
        triangles: tris,
        cell_data: vec![],
    };
    // stand the phantom on the floor (skin's lowest point at z = 0), centred on the z axis
    let (slo, shi) = bounds(&[&skin]);
    let shift = [-(slo[0] + shi[0]) / 2.0, -(slo[1] + shi[1]) / 2.0, -slo[2]];
    let mv = |m: &mut TriMesh| {
        for v in m.points.positions.iter_mut() {
            *v = [
                (v[0] as f64 + shift[0]) as f32,
                (v[1] as f64 + shift[1]) as f32,
                (v[2] as f64 + shift[2]) as f32,
            ];
        }
    };
    mv(&mut skin);
    for part in parts.iter_mut() {
        mv(&mut part.mesh);
    }
    let mut joints = joints(&parts)?;
    joints.extend(rays.mtp_joints([0.0, 0.0, 1.0]).into_iter().map(|mut j| {
        j.centre = [0, 1, 2].map(|k| j.centre[k] + shift[k]);
        j
    }));
    let landmarks = (0..5)
        .map(|k| {
            (
                format!("toe{}", k + 1),
                [0, 1, 2].map(|a| rays.tips[k][a] + shift[a]),
            )
        })
        .collect();
    // the calf muscle: gastrocnemius (both heads) and soleus, as three closed shells
    let mut calf = TriMesh::default();
    for n in [
        "muscle_gastrocnemiusmedial",
        "muscle_gastrocnemiuslateral",
        "muscle_soleus",
    ] {
        if let Some(m) = parts.iter().find(|x| x.name == n) {
            let base = calf.points.positions.len() as u32;
            calf.points
                .positions
                .extend_from_slice(&m.mesh.points.positions);
            calf.triangles
                .extend(m.mesh.triangles.iter().map(|t| t.map(|i| i + base)));
        }
    }
    parts.push(Part {
        name: "calf".into(),
        mesh: calf,
    });
    Ok(Phantom {
        dorsiflexion,
        skin,
        parts,
        joints,
        landmarks,
        attribution: VHF_ATTRIBUTION.into(),
        source: data.display().to_string(),
    })
}

/// The five rays of the (stood) foot, from the `Phalanges` surface.
/// The five toe rays of the (posed) parts' Phalanges surface.
pub fn toe_rays(parts: &[Part]) -> Result<rays::Rays> {
    let centroid = |n: &str| -> Result<[f64; 3]> {
        let m = parts
            .iter()
            .find(|x| x.name == n)
            .ok_or_else(|| Error::Param(format!("phantom: no {n} STL")))?;
        let v = &m.mesh.points.positions;
        Ok(v.iter()
            .fold([0.0; 3], |a, p| {
                [a[0] + p[0] as f64, a[1] + p[1] as f64, a[2] + p[2] as f64]
            })
            .map(|s| s / v.len().max(1) as f64))
    };
    let (heel, toes) = (centroid("bone_calcaneus")?, centroid("bone_phalanges")?);
    let ankle = joints(parts)?
        .into_iter()
        .find(|j| j.name == "ankle")
        .expect("ankle");
    let phalanges = &parts
        .iter()
        .find(|x| x.name == "bone_phalanges")
        .expect("found above")
        .mesh;
    rays::segment(phalanges, [0, 1, 2].map(|k| toes[k] - heel[k]), ankle.axis)
}

/// Carves a cleft between each pair of neighbouring toes into the envelope `field`: a
/// slot of half-width `toe_cleft` along the surface equidistant from the two rays' bones,
/// from `toe_web` mm distal of their metatarsal heads (with a rounded end) to the tips,
/// smoothed (σ = 1 mm) and blended in by a smooth maximum. Returns, per grid point, how
/// much the tissue floor beside a cleft is lowered (0 elsewhere, 1 at the cleft) and the
/// distance to the toe bones there (from 0.75 mm distance fields, finer than the
/// envelope's), so the floor can be `toe_tissue` over them.
fn toe_clefts(
    grid: &Grid,
    rays: &rays::Rays,
    p: &PhantomParams,
    field: &mut [f32],
) -> Vec<(f32, f32)> {
    let mut out = vec![(0f32, f32::INFINITY); grid.len()];
    if p.toe_cleft <= 0.0 {
        return out;
    }
    // per-ray distance fields on a 0.75 mm grid around the rays
    let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
    let rg = &rays.grid;
    let [rx, ry, _] = rg.dims;
    for (i, &l) in rays.labels.iter().enumerate() {
        if l != 0 {
            let q = rg.point(i % rx, (i / rx) % ry, i / (rx * ry));
            for a in 0..3 {
                lo[a] = lo[a].min(q[a]);
                hi[a] = hi[a].max(q[a]);
            }
        }
    }
    let dg = Grid::covering(lo, hi, 0.75, 12.0);
    let [dx, dy, _] = dg.dims;
    let sites: Vec<Vec<bool>> = (0..5u8)
        .map(|k| {
            (0..dg.len())
                .map(|i| rays.label_at(dg.point(i % dx, (i / dx) % dy, i / (dx * dy))) == k + 1)
                .collect()
        })
        .collect();
    let dist: Vec<Vec<f32>> = sites
        .par_iter()
        .map(|s| distance_transform(&dg, s))
        .collect();
    // trilinear sample of a distance field (None outside its grid)
    let sample = |f: &[f32], q: [f64; 3]| -> Option<f64> {
        let mut base = [0usize; 3];
        let mut w = [0f64; 3];
        for a in 0..3 {
            let t = (q[a] - dg.origin[a]) / dg.h;
            if t < 0.0 || t >= (dg.dims[a] - 1) as f64 {
                return None;
            }
            base[a] = t.floor() as usize;
            w[a] = t - t.floor();
        }
        let mut v = 0.0;
        for c in 0..8 {
            let o = [c & 1, (c >> 1) & 1, (c >> 2) & 1];
            let wt: f64 = (0..3)
                .map(|a| if o[a] == 1 { w[a] } else { 1.0 - w[a] })
                .product();
            let idx = (base[0] + o[0]) + dx * ((base[1] + o[1]) + dy * (base[2] + o[2]));
            v += wt * f[idx] as f64;
        }
        Some(v)
    };
    let s_of = |q: [f64; 3]| {
        (0..3)
            .map(|a| (q[a] - rays.origin[a]) * rays.axial[a])
            .sum::<f64>()
    };
    let web: Vec<f64> = (0..4)
        .map(|k| s_of(rays.heads[k]).max(s_of(rays.heads[k + 1])) + p.toe_web)
        .collect();
    let w = p.toe_cleft;
    let low = -3.0 * w;
    let [nx, ny, _] = grid.dims;
    let mut slot = vec![low as f32; grid.len()];
    slot.par_iter_mut()
        .zip(out.par_iter_mut())
        .enumerate()
        .for_each(|(i, (sl, o))| {
            let q = grid.point(i % nx, (i / nx) % ny, i / (nx * ny));
            let mut d = [0f64; 5];
            for k in 0..5 {
                match sample(&dist[k], q) {
                    Some(v) => d[k] = v,
                    None => return,
                }
            }
            let mut order = [0usize, 1, 2, 3, 4];
            order.sort_by(|&a, &b| d[a].total_cmp(&d[b]));
            o.1 = d[order[0]] as f32;
            let (k1, k2) = (order[0], order[1]);
            if k1.abs_diff(k2) != 1 {
                return;
            }
            let pair = k1.min(k2);
            let half = 0.5 * (d[k2] - d[k1]);
            let behind = (web[pair] - s_of(q)).max(0.0);
            *sl = (w - (half * half + behind * behind).sqrt()).max(low) as f32;
        });
    crate::geometry::gaussian_blur(grid, &mut slot, 1.0);
    let kb = 0.5f64;
    field
        .par_iter_mut()
        .zip(out.par_iter_mut())
        .zip(&slot)
        .for_each(|((f, o), &sl)| {
            let (a, b) = (*f as f64, sl as f64);
            if b <= low + 1e-3 {
                return;
            }
            // smooth maximum of the envelope and the slot
            let m = a.max(b);
            *f = (m + kb * (1.0 + (-(a - b).abs() / kb).exp()).ln()) as f32;
            o.0 = ((b + 2.0 * w) / (2.0 * w)).clamp(0.0, 1.0) as f32;
        });
    out
}

/// The foot bones (everything but the tibia, fibula, patella and the muscles), turned
/// about the ankle axis: the seven tarsals, then the Phalanges (metatarsals and toes).
/// The heel pad's default (mm): unloaded heel pads are 14–26 mm thick (docs/pipeline.md,
/// "Tissue priors").
pub const HEEL_PAD: f64 = 17.0;
/// The ball's pads' defaults under the 1st … 5th metatarsal heads (mm): about 8.5, 15 and
/// 5.5 under the 1st, 2nd and 5th in the literature (docs/pipeline.md, "Tissue priors");
/// the 3rd and 4th between.
pub const BALL_PAD: [f64; 5] = [11.0, 15.0, 14.5, 12.0, 9.5];
/// Tissue over the malleoli (mm): 2–5 in the literature.
pub const MALLEOLUS: f64 = 6.0;

/// How far the calcaneus's lowest point stands above the toe bones' (mm) for the phantom
/// to stand on heel and ball: the heel pad against the ball's pads' mean.
fn stand_gap(p: &PhantomParams) -> f64 {
    p.heel_pad - p.ball_pad.iter().sum::<f64>() / 5.0
}

pub(crate) const FOOT_BONES: [&str; 8] = [
    "bone_calcaneus",
    "bone_talus",
    "bone_navicular",
    "bone_cuboid",
    "bone_medialcuneiform",
    "bone_intermediatecuneiform",
    "bone_lateralcuneiform",
    "bone_phalanges",
];

/// The cadaver's foot is plantarflexed (the heel about 85 mm above the toes). Turns the
/// foot bones about the ankle axis until the calcaneus's lowest point stands `target` mm
/// above the toe bones' lowest point ([`stand_gap`]), so the phantom stands on heel and
/// ball. Returns the angle (radians).
fn stand_foot(parts: &mut [Part], target: f64) -> Result<f64> {
    let ankle = joints(parts)?
        .into_iter()
        .find(|j| j.name == "ankle")
        .expect("ankle");
    let rot = |theta: f64| {
        nalgebra::Rotation3::from_axis_angle(
            &nalgebra::Unit::new_normalize(nalgebra::Vector3::from(ankle.axis)),
            theta,
        )
    };
    let c = nalgebra::Vector3::from(ankle.centre);
    let min_z = |parts: &[Part], names: &[&str], theta: f64| -> f64 {
        let r = rot(theta);
        parts
            .iter()
            .filter(|p| names.contains(&p.name.as_str()))
            .flat_map(|p| p.mesh.points.positions.iter())
            .map(|v| {
                (r * (nalgebra::Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64) - c) + c).z
            })
            .fold(f64::INFINITY, f64::min)
    };
    let gap = |theta: f64| {
        min_z(parts, &["bone_calcaneus"], theta) - min_z(parts, &["bone_phalanges"], theta) - target
    };
    // the sign of the turn that lowers the heel
    let sign = if gap(0.1) < gap(0.0) { 1.0 } else { -1.0 };
    let (mut lo, mut hi) = (0.0f64, 60f64.to_radians());
    if gap(0.0) <= 0.0 || gap(sign * hi) > 0.0 {
        return Ok(0.0);
    }
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if gap(sign * mid) > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let theta = sign * 0.5 * (lo + hi);
    let r = rot(theta);
    for p in parts
        .iter_mut()
        .filter(|p| FOOT_BONES.contains(&p.name.as_str()))
    {
        for v in p.mesh.points.positions.iter_mut() {
            let q = r * (nalgebra::Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64) - c) + c;
            *v = [q.x as f32, q.y as f32, q.z as f32];
        }
    }
    Ok(theta)
}

/// Ankle (midway between the malleoli, axis through them) and knee (centre of the tibial
/// plateau, axis along its medio-lateral extent) from the bone surfaces.
fn joints(parts: &[Part]) -> Result<Vec<Joint>> {
    let get = |n: &str| {
        parts
            .iter()
            .find(|p| p.name == n)
            .map(|p| &p.mesh.points.positions)
    };
    let (Some(tibia), Some(fibula)) = (get("bone_tibia"), get("bone_fibula")) else {
        return Err(Error::Param(
            "phantom: tibia and fibula are needed for the joints".into(),
        ));
    };
    let lowest = |v: &Vec<[f32; 3]>| {
        *v.iter()
            .min_by(|a, b| a[2].total_cmp(&b[2]))
            .expect("vertices")
    };
    let (med, lat) = (lowest(tibia), lowest(fibula));
    let f = |a: [f32; 3]| a.map(|c| c as f64);
    let (med, lat) = (f(med), f(lat));
    let axis = crate::geometry::vec3::unit([lat[0] - med[0], lat[1] - med[1], lat[2] - med[2]]);
    let ankle = Joint {
        name: "ankle".into(),
        centre: [0, 1, 2].map(|k| (med[k] + lat[k]) / 2.0),
        axis,
    };
    let top = tibia.iter().map(|v| v[2]).fold(f32::MIN, f32::max);
    let plateau: Vec<[f64; 3]> = tibia
        .iter()
        .filter(|v| v[2] > top - 12.0)
        .map(|v| f(*v))
        .collect();
    let c = plateau
        .iter()
        .fold([0.0; 3], |a, v| [a[0] + v[0], a[1] + v[1], a[2] + v[2]])
        .map(|s| s / plateau.len() as f64);
    // medio-lateral direction: the plateau's longest horizontal extent (principal axis)
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for v in &plateau {
        let (dx, dy) = (v[0] - c[0], v[1] - c[1]);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    let theta = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let mut kaxis = [theta.cos(), theta.sin(), 0.0];
    if kaxis[0] * axis[0] + kaxis[1] * axis[1] < 0.0 {
        kaxis = kaxis.map(|v| -v); // same sense as the ankle axis (medial → lateral)
    }
    let knee = Joint {
        name: "knee".into(),
        centre: c,
        axis: kaxis,
    };
    Ok(vec![knee, ankle])
}

/// A generalized cylinder of the analytic phantom: an axis through `axis` and round or
/// elliptic sections `(at, a, b)`, `a` along x (medio-lateral).
fn gc(axis: &[[f64; 3]], sections: &[(f64, f64, f64)]) -> GeneralizedCylinder {
    GeneralizedCylinder::new(
        Spline::new(axis).expect("analytic phantom axes are valid"),
        sections
            .iter()
            .map(|&(at, a, b)| Section {
                at,
                a,
                b,
                twist: 0.0,
            })
            .collect(),
        [1.0, 0.0, 0.0],
    )
    .expect("analytic phantom sections are valid")
}

/// Medio-lateral positions (x, mm) of the five rays at the metatarsal heads, big toe
/// first (a right foot, toes towards +y: the big toe is medial, at −x).
const RAY_X: [f64; 5] = [-24.0, -6.0, 7.0, 18.0, 28.0];

/// A small analytic right foot and shank for fast tests, built entirely from generalized
/// cylinders: the skin is the smooth union of a shank (curved axis, elliptic sections
/// swelling at the calf), a heel, a flattened foot and five toes, cut flat at the sole and
/// the knee and meshed by marching tetrahedra at `voxel` mm (10 mm: about twelve thousand
/// triangles; the toes then merge into one forefoot, finer voxels separate them). Inside:
/// tibia, fibula, calcaneus, talus, five metatarsals and five toes as bones, the calf
/// muscle, each meshed from its own cylinder. Joints: knee, ankle and the five MTP joints
/// (at the metatarsal heads, axis medio-lateral). Stands on z = 0, toes towards +y.
pub fn analytic(voxel: f64) -> Phantom {
    let skin_parts = {
        let mut v = vec![
            gc(
                &[[0.0, 0.0, 70.0], [0.0, -6.0, 250.0], [0.0, 0.0, 430.0]],
                &[(0.0, 32.0, 30.0), (0.55, 46.0, 52.0), (1.0, 50.0, 48.0)],
            ),
            gc(
                &[[0.0, -20.0, 35.0], [0.0, 70.0, 32.0], [0.0, 150.0, 22.0]],
                &[(0.0, 30.0, 24.0), (0.5, 38.0, 20.0), (1.0, 44.0, 16.0)],
            ),
            gc(
                &[[0.0, -25.0, 40.0], [0.0, 5.0, 75.0]],
                &[(0.0, 30.0, 30.0), (1.0, 30.0, 30.0)],
            ),
        ];
        for (i, &x) in RAY_X.iter().enumerate() {
            let (r, len) = if i == 0 {
                (12.0, 45.0)
            } else {
                (8.5, 38.0 - 3.0 * i as f64)
            };
            v.push(gc(
                &[[x, 140.0, 20.0], [x * 1.05, 140.0 + len, 14.0]],
                &[(0.0, r, r), (1.0, r * 0.85, r * 0.8)],
            ));
        }
        v
    };
    let mut bones: Vec<(String, GeneralizedCylinder)> = vec![
        (
            "bone_tibia".into(),
            gc(
                &[[-6.0, 4.0, 90.0], [-6.0, 2.0, 250.0], [-6.0, 0.0, 415.0]],
                &[(0.0, 16.0, 14.0), (0.5, 11.0, 11.0), (1.0, 24.0, 20.0)],
            ),
        ),
        (
            "bone_fibula".into(),
            gc(
                &[[24.0, -6.0, 85.0], [23.0, -8.0, 250.0], [22.0, -6.0, 395.0]],
                &[(0.0, 6.0, 6.0), (0.5, 4.5, 4.5), (1.0, 7.0, 7.0)],
            ),
        ),
        (
            "bone_talus".into(),
            gc(
                &[[-2.0, -5.0, 52.0], [-2.0, 25.0, 45.0]],
                &[(0.0, 16.0, 11.0), (1.0, 11.0, 8.0)],
            ),
        ),
        (
            "bone_calcaneus".into(),
            gc(
                &[[0.0, -24.0, 44.0], [0.0, 0.0, 46.0], [2.0, 30.0, 40.0]],
                &[(0.0, 13.0, 13.0), (0.5, 15.0, 16.0), (1.0, 12.0, 11.0)],
            ),
        ),
    ];
    let mut joints = vec![
        Joint {
            name: "knee".into(),
            centre: [0.0, 0.0, 415.0],
            axis: [1.0, 0.0, 0.0],
        },
        Joint {
            name: "ankle".into(),
            centre: [0.0, 0.0, 70.0],
            axis: [1.0, 0.0, 0.0],
        },
    ];
    let mut landmarks = Vec::new();
    for (i, &x) in RAY_X.iter().enumerate() {
        let base = [x * 0.6, 60.0, 36.0];
        let head = [x, 138.0, 20.0];
        let (r, len) = if i == 0 {
            (7.0, 40.0)
        } else {
            (4.0, 33.0 - 3.0 * i as f64)
        };
        bones.push((
            format!("bone_metatarsal{}", i + 1),
            gc(
                &[base, head],
                &[(0.0, r, r), (0.8, r * 0.8, r * 0.8), (1.0, r * 1.2, r)],
            ),
        ));
        bones.push((
            format!("bone_toe{}", i + 1),
            gc(
                &[[x, 145.0, 19.0], [x * 1.05, 140.0 + len, 15.0]],
                &[(0.0, r * 0.9, r * 0.8), (1.0, r * 0.6, r * 0.5)],
            ),
        ));
        joints.push(Joint {
            name: format!("mtp{}", i + 1),
            centre: head,
            axis: [1.0, 0.0, 0.0],
        });
        landmarks.push((format!("toe{}", i + 1), [x * 1.05, 140.0 + len, 15.0]));
    }
    let calf = gc(
        &[
            [0.0, -24.0, 170.0],
            [0.0, -30.0, 290.0],
            [0.0, -20.0, 390.0],
        ],
        &[(0.0, 16.0, 8.0), (0.5, 30.0, 17.0), (1.0, 26.0, 12.0)],
    );
    let grid = Grid::covering(
        [-80.0, -80.0, -10.0],
        [80.0, 220.0, 470.0],
        voxel,
        2.0 * voxel,
    );
    let [nx, ny, _] = grid.dims;
    let k = 8.0;
    let field: Vec<f32> = (0..grid.len())
        .into_par_iter()
        .map(|i| {
            let q = grid.point(i % nx, (i / nx) % ny, i / (nx * ny));
            let v: Vec<f64> = skin_parts.iter().map(|t| t.sdf(q)).collect();
            let m = v.iter().copied().fold(f64::INFINITY, f64::min);
            let f = m - k * v.iter().map(|x| (-(x - m) / k).exp()).sum::<f64>().ln();
            // flat sole and flat knee cut
            let f = f.max(-q[2]).max(q[2] - 440.0);
            (if f == 0.0 { 1e-6 } else { f }) as f32
        })
        .collect();
    let (verts, tris) = iso_surface(&grid, &field);
    let (verts, tris) = crate::geometry::largest_component(&verts, &tris);
    let mesh_of = |(v, t): (Vec<[f32; 3]>, Vec<[u32; 3]>)| TriMesh {
        points: converters::PointCloud {
            positions: v,
            ..Default::default()
        },
        triangles: t,
        cell_data: vec![],
    };
    let mut skin = mesh_of((verts, tris));
    let zmin = skin
        .points
        .positions
        .iter()
        .map(|p| p[2])
        .fold(f32::MAX, f32::min);
    let mut parts: Vec<Part> = bones
        .iter()
        .map(|(n, c)| Part {
            name: n.clone(),
            mesh: mesh_of(c.mesh(24, 16)),
        })
        .collect();
    parts.push(Part {
        name: "calf".into(),
        mesh: mesh_of(calf.mesh(24, 16)),
    });
    for p in skin.points.positions.iter_mut().chain(
        parts
            .iter_mut()
            .flat_map(|p| p.mesh.points.positions.iter_mut()),
    ) {
        p[2] -= zmin;
    }
    for j in joints.iter_mut() {
        j.centre[2] -= zmin as f64;
    }
    Phantom {
        skin,
        parts,
        joints,
        attribution: "analytic phantom (rangebody)".into(),
        source: "analytic".into(),
        landmarks,
        dorsiflexion: 0.0,
    }
}

/// Finds `shared/data` beside an ancestor of the working folder or of the source tree.
pub fn find_data_dir() -> Option<std::path::PathBuf> {
    if let Some(d) = std::env::var_os("RANGEBODY_DATA") {
        return Some(std::path::PathBuf::from(d));
    }
    let starts = [
        std::env::current_dir().ok(),
        Some(std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))),
    ];
    for s in starts.into_iter().flatten() {
        for anc in s.ancestors() {
            let d = anc.join("shared/data");
            if d.join("procam-chessboard").is_dir() {
                return Some(d);
            }
        }
    }
    None
}
