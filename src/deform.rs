//! Deformation: bend the model at its joints, the paper's loop.
//!
//! A pose names joint angles (radians; **positive is flexion**: the part beyond the joint
//! turns towards the sole for the ankle and the toes, backwards for the knee). From a
//! start state (the rest shape, or a pose reached before) the angles are reached in
//! `steps` equal steps; at each:
//! 1. every joint's rigid transform is composed down the chain (knee → ankle → MTP,
//!    [`parent_joint`]): bending the ankle carries the foot body, the metatarsals and the
//!    toes; an MTP joint carries its toe's front bone;
//! 2. the calf muscle deforms for the ankle's angle ([`CalfMap`]): its sections scale by
//!    `1 + gain·θ` along their medio-lateral and antero-posterior axes (the paper's
//!    swelling elliptic sections; its length is kept, so the skin over it is pushed out,
//!    not dragged along);
//! 3. each fat spring's anchor moves with its part (rigidly with a bone, through the calf
//!    map on the muscle, partly on the groove between tibia and muscle);
//! 4. skin and fat settle under the new loads: the shared solver ([`crate::solver`]) on
//!    the skin's springs (net or cloth, as `/skin/net` was built), one fat spring per
//!    node to its anchor (held), and the Laplacian regularisation whose rest coordinates
//!    turn with each node's part (so a rigidly moved region costs nothing).
//!
//! The solver's factor is computed once per pose and reused by every step; each step
//! starts from the last one's shape carried by its parts' motion. The equilibrium of a
//! spring system does not depend on the path, so the steps in between are solved to a
//! looser tolerance than the last (`step_tol` vs `tol`); they are there, as in the paper,
//! so that the shape is followed through the motion and is never far from its
//! equilibrium.

use crate::anatomy::{parent_joint, Anatomy};
use crate::geometry::vec3::{add, scale, unit_recip as unit};
use crate::geometry::{cross, dot, sub, Sweep};
use crate::skin::{SkinNet, SkinParams};
use crate::solver::{Method, Prepared, Report, SolveParams, SpringSystem};
use nalgebra::{Isometry3, Point3, Unit, UnitDualQuaternion, UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Rest clearances from a bone are kept up to this (mm); beyond, this bounds them.
const CLEARANCE_CAP: f64 = 30.0;

/// A contact spring's constant, relative to the fat's.
const CONTACT_STIFFNESS: f64 = 25.0;
/// A caught node is pulled this far outside the bone (mm), or to its rest clearance where
/// that is nearer, but never nearer than [`CONTACT_NEAREST`].
const CONTACT_OUT: f64 = 0.5;
const CONTACT_NEAREST: f64 = 0.1;

/// A rigid transform as rows of [R | t].
pub type Rigid = [[f64; 4]; 3];

/// Deformation parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DeformParams {
    pub steps: usize,
    /// Fat spring constant, relative to the skin's.
    pub fat_stiffness: f64,
    /// The fat's shear stiffness, relative to `fat_stiffness`: a zero-length spring from
    /// each node to where its part's motion carries its rest position. The paper's fat
    /// spring alone (`0`) holds only the distance to the bone, so the skin slides over it.
    pub fat_shear: f64,
    /// Width (mm) of the band about each boundary between parts that move differently
    /// over which the shear springs' targets blend from one part's motion to the other's
    /// (as skinning weights do): without it the skin is pinned on either side of a joint
    /// and folds over where it is compressed.
    pub blend: f64,
    /// The Laplacian regularisation's weight, relative to the skin's spring constant.
    pub regularisation: f64,
    /// Tolerance of the last step (largest force / k̄h̄).
    pub tol: f64,
    /// Tolerance of the steps before it.
    pub step_tol: f64,
    pub method: Method,
}

impl Default for DeformParams {
    fn default() -> Self {
        DeformParams {
            steps: 20,
            fat_stiffness: 1.0,
            fat_shear: 4.0,
            blend: 20.0,
            regularisation: crate::solver::DEFAULT_REGULARISATION,
            tol: 1e-3,
            step_tol: 1e-2,
            method: Method::Lbfgs,
        }
    }
}

/// One step of a pose.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// Every joint's angle (radians, the anatomy's joint order).
    pub angles: Vec<f64>,
    /// Every bone's rigid transform from rest (the anatomy's bone order).
    pub bones: Vec<Rigid>,
    /// The calf's scales: medio-lateral, antero-posterior, along its axis.
    pub calf: [f64; 3],
    pub nodes: Vec<[f64; 3]>,
    /// The solve that reached it (none for the start).
    pub report: Option<Report>,
}

/// A pose: the steps from its start to its angles.
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    pub name: String,
    /// The pose it started from (empty: the rest shape).
    pub from: String,
    pub params: DeformParams,
    /// Step 0 is the start.
    pub steps: Vec<Step>,
}

impl Pose {
    pub fn last(&self) -> &Step {
        self.steps.last().expect("a pose has its start step")
    }
}

/// Where a fat spring's anchor goes.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Anchor {
    /// Rigidly with the transform of a joint (index into the anatomy's joints), or stays.
    Joint(Option<usize>),
    /// Through the calf map (carried by the knee).
    Calf,
    /// On the groove: this fraction of the calf map's displacement.
    Groove(f64),
}

/// The calf muscle's deformation as a map of space (rest coordinates). A contracting
/// muscle keeps its volume: its belly thickens and its ends thin. So a point's offsets
/// across the calf's axis, along the medio-lateral and antero-posterior directions, scale
/// by `1 + (g − 1)·w(u)` (`g` the section scale, `u` the point's arc length along the axis
/// over its length) with the profile `w(u) = 1 − κ(2u − 1)²`: 1 mid-belly, and `κ` such
/// that the sections' area-weighted mean of `w` is 0, so the muscle's volume is kept to
/// first order. Arc lengths are kept: the skin over the calf is pushed out or drawn in,
/// not dragged along it.
pub struct CalfMap<'a> {
    sweep: &'a Sweep,
    /// The ankle's axis (medio-lateral).
    lateral: [f64; 3],
    scale: [f64; 3],
    kappa: f64,
}

impl<'a> CalfMap<'a> {
    pub fn new(sweep: &'a Sweep, lateral: [f64; 3], scale: [f64; 3]) -> CalfMap<'a> {
        // κ = ∫A / ∫A(2u − 1)², the section area A from 64 radii at 64 stations
        let len = sweep.length();
        let (mut a0, mut a2) = (0.0, 0.0);
        for i in 0..64 {
            let u = (i as f64 + 0.5) / 64.0;
            let area: f64 = (0..64)
                .map(|j| {
                    let r = sweep.radius(u * len, 2.0 * std::f64::consts::PI * j as f64 / 64.0);
                    0.5 * r * r * 2.0 * std::f64::consts::PI / 64.0
                })
                .sum();
            a0 += area;
            a2 += area * (2.0 * u - 1.0).powi(2);
        }
        CalfMap {
            sweep,
            lateral,
            scale,
            kappa: a0 / a2.max(1e-12),
        }
    }

    /// The scales for ankle flexion `theta` with `gain` per radian (clamped to ≥ 0.5).
    pub fn scales(gain: [f64; 2], theta: f64) -> [f64; 3] {
        let ml = (1.0 + gain[0] * theta).max(0.5);
        let ap = (1.0 + gain[1] * theta).max(0.5);
        [ml, ap, 1.0]
    }

    /// The frame at `s`, continued straight beyond the axis's ends.
    fn frame(&self, s: f64) -> ([f64; 3], [f64; 3], [f64; 3], [f64; 3]) {
        let len = self.sweep.length();
        let sc = s.clamp(0.0, len);
        let (o, t, _, _) = self.sweep.frame(sc);
        let o = add(o, scale(t, s - sc));
        let ml = unit(sub(self.lateral, scale(t, dot(self.lateral, t))));
        (o, t, ml, cross(t, ml))
    }

    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        if self.scale == [1.0, 1.0, 1.0] {
            return p;
        }
        let len = self.sweep.length();
        let (s, _) = self.sweep.axis.nearest(p);
        let (o, t, ml, ap) = self.frame(s);
        let d = sub(p, o);
        let u = (s / len.max(1e-9)).clamp(0.0, 1.0);
        let w = 1.0 - self.kappa * (2.0 * u - 1.0).powi(2);
        let g = [0, 1].map(|k| (1.0 + (self.scale[k] - 1.0) * w).max(0.3));
        add(
            add(o, scale(t, dot(d, t))),
            add(scale(ml, g[0] * dot(d, ml)), scale(ap, g[1] * dot(d, ap))),
        )
    }
}

/// Where the skin hangs at a set of joint angles.
struct Placement {
    /// Per fat spring: its anchor (on its bone, the calf or the groove; blended in a band).
    anchor: Vec<[f64; 3]>,
    /// Per skin node: its part's rigid motion (identity for calf, groove, no fat).
    part: Vec<Isometry3<f64>>,
    /// Per fat spring: how its node's rest neighbourhood moves (the part's motion, the
    /// anchor's displacement on the calf, or their blend in a band).
    carry: Vec<Isometry3<f64>>,
}

/// A skin with its anatomy, ready to be posed: the spring system of skin and fat, the
/// solver's shared work, and where each anchor goes.
pub struct Body<'a> {
    pub anatomy: &'a Anatomy,
    pub params: DeformParams,
    system: SpringSystem,
    prepared: Prepared,
    n: usize,
    anchors: Vec<[f64; 3]>,
    kind: Vec<Anchor>,
    /// The rest Laplacian coordinates of the skin nodes.
    laplacian: Vec<[f64; 3]>,
    /// Each joint's flexion axis (unit; positive rotation is flexion) and its parent.
    axes: Vec<[f64; 3]>,
    parents: Vec<Option<usize>>,
    knee: Option<usize>,
    ankle: Option<usize>,
    rest: Vec<[f64; 3]>,
    /// Per skin node within the blend band of other motion groups: for its own group and
    /// each other one, a node of that group (the nearest) and the weight of that group's
    /// motion (summing to 1); empty where the node's own part alone moves it.
    blend: Vec<Vec<(u32, f64)>>,
    /// Where the shear springs start among the system's springs (one per fat spring).
    shear_base: usize,
    /// Each bone's joint (index) and its rest bounding box.
    bone_joint: Vec<Option<usize>>,
    bone_box: Vec<([f64; 3], [f64; 3])>,
    /// Per fat spring: the bones its node was within `CLEARANCE_CAP` of at rest, with
    /// that distance (0 if inside).
    clearance: Vec<Vec<(u8, f32)>>,
    /// Skin nodes caught inside a bone in the last pose, over all its steps.
    pub contacts: usize,
    /// The skin's spring constant.
    k: f64,
    /// Per skin node: its fat spring (`u32::MAX` if none).
    fat_of: Vec<u32>,
}

impl<'a> Body<'a> {
    /// Builds the skin's springs (its model as stored) and the fat's; the skin nodes are
    /// the first `net.nodes.len()` of the system, one held anchor per fat spring after.
    pub fn new(
        net: &SkinNet,
        skin: &SkinParams,
        anatomy: &'a Anatomy,
        params: &DeformParams,
    ) -> Result<Body<'a>, String> {
        let n = net.nodes.len();
        let fat = &anatomy.fat;
        if fat.node.len() != fat.anchor.len()
            || fat.node.len() != fat.rest.len()
            || fat.node.iter().any(|&i| i as usize >= n)
        {
            return Err(format!(
                "the anatomy's fat springs do not match the skin ({n} nodes): refit the anatomy"
            ));
        }
        if params.steps == 0
            || !(params.fat_stiffness > 0.0)
            || !(params.fat_shear >= 0.0)
            || !(params.regularisation >= 0.0)
        {
            return Err(
                "deform: steps ≥ 1, fat_stiffness > 0, fat_shear ≥ 0 and regularisation ≥ 0".into(),
            );
        }
        let joints = &anatomy.joints;
        let index = |name: &str| joints.iter().position(|j| j.name == name);
        let parents: Vec<Option<usize>> = joints
            .iter()
            .map(|j| parent_joint(&j.name).and_then(index))
            .collect();
        let axes = flexion_axes(anatomy);
        let nb = anatomy.bones.len();
        let kind: Vec<Anchor> = fat
            .part
            .iter()
            .zip(&fat.anchor)
            .map(|(&p, &a)| {
                let p = p as usize;
                if p < nb {
                    Anchor::Joint(anatomy.bones[p].joint.as_deref().and_then(index))
                } else if p == nb {
                    Anchor::Calf
                } else {
                    let m = anatomy.muscle.as_ref().expect("a groove part has a muscle");
                    let tibia = anatomy.bones.iter().find(|b| b.name == "tibia");
                    let dc = m.part.sweep.coarse_distance(a);
                    let dt = tibia.map(|t| t.sweep.coarse_distance(a)).unwrap_or(1e9);
                    Anchor::Groove(dt / (dt + dc).max(1e-9))
                }
            })
            .collect();
        let mut system = crate::skin::spring_system(
            &net.nodes,
            &net.springs,
            &net.faces,
            skin.model,
            skin.k,
            skin.cloth_step,
        );
        let (off, nbr) = crate::skin::adjacency(n, &net.springs);
        system.set_bending(params.regularisation * skin.k, off, nbr);
        let laplacian = system.bending.as_ref().expect("set").rest.clone();
        // the anchors: held nodes after the skin's
        for (f, &node) in fat.node.iter().enumerate() {
            let id = system.positions.len() as u32;
            system.positions.push(fat.anchor[f]);
            system.fixed.push(true);
            system.add_spring(
                node,
                &[(id, 1.0)],
                params.fat_stiffness * skin.k,
                fat.rest[f],
            );
        }
        // the fat's shear: a zero-length spring to each node's carried rest position
        let shear_base = system.springs.len();
        {
            // a layer's shear stiffness goes as one over its thickness: full for fat as
            // thin as the fit allows (min_fat), less where it is thicker
            let thin = anatomy.params.min_fat.max(0.5);
            for (f, &node) in fat.node.iter().enumerate() {
                let id = system.positions.len() as u32;
                system.positions.push(net.nodes[node as usize]);
                system.fixed.push(true);
                let thick = thin / fat.rest[f].max(thin);
                system.add_spring(
                    node,
                    &[(id, 1.0)],
                    params.fat_shear * params.fat_stiffness * skin.k * thick,
                    0.0,
                );
            }
        }
        if let Some(b) = system.bending.as_mut() {
            let last = *b.offsets.last().expect("offsets");
            b.offsets.resize(system.positions.len() + 1, last);
            b.rest.resize(system.positions.len(), [0.0; 3]);
        }
        let prepared = system.prepare()?;
        let mut fat_of = vec![u32::MAX; n];
        for (f, &node) in fat.node.iter().enumerate() {
            fat_of[node as usize] = f as u32;
        }
        let group: Vec<usize> = (0..n)
            .map(|i| match fat_of[i] {
                // no fat: no shear spring, not blended
                u32::MAX => usize::MAX,
                f => match kind[f as usize] {
                    Anchor::Joint(Some(j)) => j,
                    Anchor::Joint(None) => usize::MAX - 1,
                    _ => usize::MAX - 2,
                },
            })
            .collect();
        let blend = blend_weights(&net.nodes, &group, params.blend);
        Ok(Body {
            anatomy,
            params: *params,
            system,
            prepared,
            n,
            anchors: fat.anchor.clone(),
            kind,
            laplacian,
            axes,
            parents,
            knee: index("knee"),
            ankle: index("ankle"),
            rest: net.nodes.clone(),
            blend,
            fat_of,
            shear_base,
            bone_joint: anatomy
                .bones
                .iter()
                .map(|b| b.joint.as_deref().and_then(index))
                .collect(),
            bone_box: anatomy
                .bones
                .iter()
                .map(|b| {
                    let (v, _) = b.sweep.mesh(24, 16);
                    let mut lo = [f64::INFINITY; 3];
                    let mut hi = [f64::NEG_INFINITY; 3];
                    for p in v {
                        for k in 0..3 {
                            lo[k] = lo[k].min(p[k] as f64 - 3.0);
                            hi[k] = hi[k].max(p[k] as f64 + 3.0);
                        }
                    }
                    (lo, hi)
                })
                .collect(),
            clearance: Vec::new(),
            contacts: 0,
            k: skin.k,
        }
        .with_clearances())
    }

    fn with_clearances(mut self) -> Self {
        let bones = &self.anatomy.bones;
        let boxes = &self.bone_box;
        self.clearance = self
            .anatomy
            .fat
            .node
            .par_iter()
            .map(|&node| {
                let q = self.rest[node as usize];
                bones
                    .iter()
                    .enumerate()
                    .filter(|(b, _)| {
                        let (lo, hi) = boxes[*b];
                        (0..3)
                            .all(|k| q[k] >= lo[k] - CLEARANCE_CAP && q[k] <= hi[k] + CLEARANCE_CAP)
                    })
                    .map(|(b, bone)| {
                        let d = if bone.sweep.contains(q) {
                            0.0
                        } else {
                            bone.sweep.coarse_distance(q).min(CLEARANCE_CAP)
                        };
                        (b as u8, d as f32)
                    })
                    .collect()
            })
            .collect();
        self
    }

    /// The rest state: every angle zero, the skin as measured.
    pub fn rest_step(&self) -> Step {
        let angles = vec![0.0; self.anatomy.joints.len()];
        self.kinematics(&angles, self.rest.clone(), None)
    }

    /// Each joint's rigid transform for `angles`, composed down the chain.
    pub fn joint_transforms(&self, angles: &[f64]) -> Vec<Isometry3<f64>> {
        let joints = &self.anatomy.joints;
        let mut t: Vec<Option<Isometry3<f64>>> = vec![None; joints.len()];
        fn get(
            i: usize,
            b: &Body,
            angles: &[f64],
            t: &mut Vec<Option<Isometry3<f64>>>,
        ) -> Isometry3<f64> {
            if let Some(x) = t[i] {
                return x;
            }
            let parent = b.parents[i]
                .map(|p| get(p, b, angles, t))
                .unwrap_or_else(Isometry3::identity);
            let j = &b.anatomy.joints[i];
            let r = UnitQuaternion::from_axis_angle(
                &Unit::new_normalize(Vector3::from(b.axes[i])),
                angles[i],
            );
            let x = parent * Isometry3::rotation_wrt_point(r, Point3::from(j.centre));
            t[i] = Some(x);
            x
        }
        (0..joints.len())
            .map(|i| get(i, self, angles, &mut t))
            .collect()
    }

    fn kinematics(&self, angles: &[f64], nodes: Vec<[f64; 3]>, report: Option<Report>) -> Step {
        let jt = self.joint_transforms(angles);
        let bones = self
            .anatomy
            .bones
            .iter()
            .map(|b| {
                let t = b
                    .joint
                    .as_deref()
                    .and_then(|n| self.anatomy.joints.iter().position(|j| j.name == n))
                    .map(|i| jt[i])
                    .unwrap_or_else(Isometry3::identity);
                rigid(&t)
            })
            .collect();
        let calf = match (&self.anatomy.muscle, self.ankle) {
            (Some(m), Some(a)) => CalfMap::scales(m.gain, angles[a]),
            _ => [1.0; 3],
        };
        Step {
            angles: angles.to_vec(),
            bones,
            calf,
            nodes,
            report,
        }
    }

    fn calf_map(&self, scale: [f64; 3]) -> Option<CalfMap<'_>> {
        let m = self.anatomy.muscle.as_ref()?;
        let lateral = self.ankle.map(|a| self.axes[a]).unwrap_or([1.0, 0.0, 0.0]);
        Some(CalfMap::new(&m.part.sweep, lateral, scale))
    }

    /// Where everything the skin hangs on is at `angles`: see [`Placement`].
    fn placement(&self, angles: &[f64]) -> Placement {
        let jt = self.joint_transforms(angles);
        let knee = self.knee.map(|k| jt[k]).unwrap_or_else(Isometry3::identity);
        let scales = match (&self.anatomy.muscle, self.ankle) {
            (Some(m), Some(a)) => CalfMap::scales(m.gain, angles[a]),
            _ => [1.0; 3],
        };
        let map = self.calf_map(scales);
        let moved: Vec<([f64; 3], Isometry3<f64>)> = self
            .anchors
            .par_iter()
            .zip(&self.kind)
            .map(|(&a, k)| match *k {
                Anchor::Joint(j) => {
                    let t = j.map(|j| jt[j]).unwrap_or_else(Isometry3::identity);
                    (apply(&t, a), t)
                }
                Anchor::Calf => {
                    let m = map.as_ref().map(|m| m.apply(a)).unwrap_or(a);
                    (apply(&knee, m), knee)
                }
                Anchor::Groove(w) => {
                    let m = map.as_ref().map(|m| m.apply(a)).unwrap_or(a);
                    (apply(&knee, add(a, scale(sub(m, a), w))), knee)
                }
            })
            .collect();
        let mut part = vec![Isometry3::identity(); self.n];
        for (f, &node) in self.anatomy.fat.node.iter().enumerate() {
            part[node as usize] = moved[f].1;
        }
        let mut anchor: Vec<[f64; 3]> = moved.into_iter().map(|m| m.0).collect();
        // each node's own motion: its part's, or (calf, groove) its anchor's displacement
        let motion = |j: usize| -> Isometry3<f64> {
            let fj = self.fat_of[j] as usize;
            match self.kind[fj] {
                Anchor::Joint(_) => part[j],
                _ => {
                    let d = sub(anchor[fj], self.anchors[fj]);
                    Isometry3::translation(d[0], d[1], d[2])
                }
            }
        };
        // in a blend band, the dual-quaternion blend of the nearby parts' motions (Kavan
        // et al. 2008): between two parts turning about one joint that is the turn by the
        // blended angle about it, so the band keeps its distance from the joint; it stays
        // continuous where three or more parts meet (toe clefts)
        let carry: Vec<Isometry3<f64>> = self
            .anatomy
            .fat
            .node
            .par_iter()
            .map(|&node| {
                let i = node as usize;
                let list = self.blend[i].as_slice();
                if list.is_empty() {
                    return motion(i);
                }
                let own = UnitDualQuaternion::from_isometry(&motion(i));
                let mut sum = own.into_inner() * 0.0;
                for &(j, w) in list {
                    let q = UnitDualQuaternion::from_isometry(&motion(j as usize)).into_inner();
                    let w = if q.real.coords.dot(&own.real.coords) < 0.0 {
                        -w
                    } else {
                        w
                    };
                    sum += q * w;
                }
                UnitDualQuaternion::new_normalize(sum).to_isometry()
            })
            .collect();
        // the fat in a band moves with the blend too: its anchor on one bone and its
        // shear target blended between two would pull the node two ways (the skin
        // folded at the heel and under the toes)
        for (f, &node) in self.anatomy.fat.node.iter().enumerate() {
            if !self.blend[node as usize].is_empty() {
                anchor[f] = apply(&carry[f], self.anchors[f]);
            }
        }
        Placement {
            anchor,
            part,
            carry,
        }
    }

    /// Puts the system in the state of a step: skin nodes at `x`, fat anchors where `at`
    /// puts them, shear springs' ends at the nodes' rest positions carried by `at`, the
    /// regularisation's rest coordinates turned by each node's part.
    fn load(&mut self, x: &[[f64; 3]], at: &Placement) {
        let n = self.n;
        let nf = at.anchor.len();
        let fat = &self.anatomy.fat;
        let part = &at.part;
        self.system.positions[..n].copy_from_slice(x);
        self.system.positions[n..n + nf].copy_from_slice(&at.anchor);
        if self.system.positions.len() > n + nf {
            let rest = &self.rest;
            let targets = fat
                .node
                .iter()
                .zip(&at.carry)
                .map(|(&node, t)| apply(t, rest[node as usize]));
            for (p, t) in self.system.positions[n + nf..].iter_mut().zip(targets) {
                *p = t;
            }
        }
        if let Some(b) = self.system.bending.as_mut() {
            for i in 0..n {
                let l = Vector3::from(self.laplacian[i]);
                let r = part[i].rotation * l;
                b.rest[i] = [r.x, r.y, r.z];
            }
        }
    }

    /// The largest-force check's quantity per skin node at `step`: the norm of the net
    /// force on it (N, for the skin's spring constant in N/mm).
    pub fn forces(&mut self, step: &Step) -> Vec<f64> {
        let at = self.placement(&step.angles);
        self.load(&step.nodes, &at);
        let mut g = vec![[0.0; 3]; self.system.positions.len()];
        self.system
            .energy_gradient(&self.system.positions.clone(), &mut g);
        g[..self.n].iter().map(|v| dot(*v, *v).sqrt()).collect()
    }

    /// The fat anchors at `step` (one per fat spring).
    pub fn anchors(&self, step: &Step) -> Vec<[f64; 3]> {
        self.placement(&step.angles).anchor
    }

    /// Bends from `start` to `target` angles (every joint, radians) in the pose's steps.
    pub fn pose(
        &mut self,
        name: &str,
        from: &str,
        start: &Step,
        target: &[f64],
        mut progress: impl FnMut(usize),
    ) -> Result<Pose, String> {
        let nj = self.anatomy.joints.len();
        if target.len() != nj || start.angles.len() != nj || start.nodes.len() != self.n {
            return Err("deform: one angle per joint and the skin's nodes expected".into());
        }
        let p = self.params;
        self.contacts = 0;
        let mut steps = vec![start.clone()];
        let mut prev = self.placement(&start.angles);
        let mut x = start.nodes.clone();
        let mut correction = vec![[0.0; 3]; self.n];
        for k in 1..=p.steps {
            let f = k as f64 / p.steps as f64;
            let angles: Vec<f64> = (0..nj)
                .map(|j| start.angles[j] + f * (target[j] - start.angles[j]))
                .collect();
            let at = self.placement(&angles);
            // the start: each node carried by its motion since the last step, plus the last
            // step's correction carried likewise (the steps are equal, so is the skin's
            // response to each: a secant predictor)
            let fat = &self.anatomy.fat;
            let mut carried = x.clone();
            let mut start_x = x.clone();
            for (fi, &node) in fat.node.iter().enumerate() {
                let i = node as usize;
                let step = at.carry[fi] * prev.carry[fi].inverse();
                let r = step.rotation * Vector3::from(correction[i]);
                let m = apply(&step, x[i]);
                (carried[i], start_x[i]) = (m, add(m, [r.x, r.y, r.z]));
            }
            let n = self.n;
            let nf = at.anchor.len();
            self.load(&start_x, &at);
            let sp = SolveParams {
                method: p.method,
                tol: if k == p.steps { p.tol } else { p.step_tol },
                ..SolveParams::default()
            };
            let (mut sol, mut rep) = self.system.solve_prepared(&mut self.prepared, &sp)?;
            // contact: a node the solve left inside a bone is pulled out to just above
            // the surface by a stiff spring in place of its shear spring, and the step
            // solved again (the factor stays: it only preconditions)
            let jt = self.joint_transforms(&angles);
            let mut held: Vec<(usize, f64, [f64; 3])> = Vec::new();
            for _pass in 0..4 {
                let caught = self.inside_bones(&sol[..n], &jt);
                if caught.is_empty() {
                    break;
                }
                for (f, out) in caught {
                    let si = self.shear_base + f;
                    if !held.iter().any(|h| h.0 == si) {
                        held.push((
                            si,
                            self.system.springs[si].k,
                            self.system.positions[n + nf + f],
                        ));
                        self.contacts += 1;
                    }
                    self.system.springs[si].k = CONTACT_STIFFNESS * p.fat_stiffness * self.k;
                    self.system.positions[n + nf + f] = out;
                }
                self.system.positions[..n].copy_from_slice(&sol[..n]);
                (sol, rep) = self.system.solve_prepared(&mut self.prepared, &sp)?;
            }
            for (si, k, target) in held {
                self.system.springs[si].k = k;
                self.system.positions[n + nf + (si - self.shear_base)] = target;
            }
            x = sol[..n].to_vec();
            for i in 0..n {
                correction[i] = sub(x[i], carried[i]);
            }
            steps.push(self.kinematics(&angles, x.clone(), Some(rep)));
            prev = at;
            progress(k);
        }
        Ok(Pose {
            name: name.to_string(),
            from: from.to_string(),
            params: p,
            steps,
        })
    }

    /// Skin nodes with fat inside a bone posed by `jt`: (fat spring, a point outside the
    /// bone's surface nearest the node: its rest clearance within [`CONTACT_NEAREST`] …
    /// [`CONTACT_OUT`]), tested in each bone's rest frame.
    fn inside_bones(&self, x: &[[f64; 3]], jt: &[Isometry3<f64>]) -> Vec<(usize, [f64; 3])> {
        let fat = &self.anatomy.fat;
        let to_rest: Vec<Isometry3<f64>> = self
            .bone_joint
            .iter()
            .map(|j| {
                j.map(|j| jt[j].inverse())
                    .unwrap_or_else(Isometry3::identity)
            })
            .collect();
        let found: Vec<Option<(usize, [f64; 3])>> = fat
            .node
            .par_iter()
            .enumerate()
            .map(|(f, &node)| {
                let q = x[node as usize];
                let x0 = self.rest[node as usize];
                let near = &self.clearance[f];
                for (b, bone) in self.anatomy.bones.iter().enumerate() {
                    let y = apply(&to_rest[b], q);
                    // it was this far outside at rest: it cannot be inside having moved less
                    // (in the bone's frame)
                    let d0 = near
                        .iter()
                        .find(|c| c.0 as usize == b)
                        .map(|c| c.1 as f64)
                        .unwrap_or(CLEARANCE_CAP);
                    let moved = dot(sub(y, x0), sub(y, x0)).sqrt();
                    if moved < d0 {
                        continue;
                    }
                    let (lo, hi) = self.bone_box[b];
                    if (0..3).any(|k| y[k] < lo[k] || y[k] > hi[k]) || !bone.sweep.contains(y) {
                        continue;
                    }
                    // out to where it was at rest, if that was nearer than the usual
                    // 0.5 mm (else the skin cannot come back), never nearer than 0.1 mm
                    let (a, d) = bone.sweep.nearest(y);
                    let gap = d0.clamp(CONTACT_NEAREST, CONTACT_OUT);
                    let out = add(a, scale(sub(a, y), gap / d.max(1e-9)));
                    let t = self.bone_joint[b]
                        .map(|j| jt[j])
                        .unwrap_or_else(Isometry3::identity);
                    return Some((f, apply(&t, out)));
                }
                None
            })
            .collect();
        found.into_iter().flatten().collect()
    }

    /// Each skin node's part rotation at `step` (identity for a node without fat).
    pub fn node_rotations(&self, step: &Step) -> Vec<UnitQuaternion<f64>> {
        let part = self.placement(&step.angles).part;
        part.iter().map(|t| t.rotation).collect()
    }
}

/// For each node near other groups (within `band` mm; `usize::MAX`: no group), its own
/// group's and each other group's nearest node with that group's weight: raw weight 1 for
/// its own, `1 − s(d/band)` for another at distance `d` (`s` the smoothstep), normalised,
/// so two groups share ½ and ½ at their boundary and the other's weight fades to 0 at
/// `band`. Empty lists for nodes with no other group in reach (a uniform grid of
/// `band`-sized cells; ties to the lower index, so the result is deterministic).
fn blend_weights(x: &[[f64; 3]], group: &[usize], band: f64) -> Vec<Vec<(u32, f64)>> {
    let n = x.len();
    if !(band > 0.0) || n == 0 {
        return vec![Vec::new(); n];
    }
    let key = |p: [f64; 3]| p.map(|c| (c / band).floor() as i64);
    let mut cells: rustc_hash::FxHashMap<[i64; 3], Vec<u32>> = Default::default();
    for (i, &p) in x.iter().enumerate() {
        cells.entry(key(p)).or_default().push(i as u32);
    }
    (0..n)
        .into_par_iter()
        .map(|i| {
            if group[i] == usize::MAX {
                return Vec::new();
            }
            let k = key(x[i]);
            // per other group: (group, nearest node, distance)
            let mut near: Vec<(usize, u32, f64)> = Vec::new();
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        let Some(c) = cells.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) else {
                            continue;
                        };
                        for &j in c {
                            let g = group[j as usize];
                            if g == group[i] || g == usize::MAX {
                                continue;
                            }
                            let d = dot(sub(x[i], x[j as usize]), sub(x[i], x[j as usize])).sqrt();
                            if d >= band {
                                continue;
                            }
                            match near.iter_mut().find(|e| e.0 == g) {
                                Some(e) => {
                                    if d < e.2 || (d == e.2 && j < e.1) {
                                        (e.1, e.2) = (j, d);
                                    }
                                }
                                None => near.push((g, j, d)),
                            }
                        }
                    }
                }
            }
            if near.is_empty() {
                return Vec::new();
            }
            // a fixed order (by group) so the sums do not depend on the cells' order
            near.sort_by_key(|e| e.0);
            let raw: Vec<(u32, f64)> = std::iter::once((i as u32, 1.0))
                .chain(near.iter().map(|&(_, j, d)| {
                    let t = (d / band).clamp(0.0, 1.0);
                    (j, 1.0 - t * t * (3.0 - 2.0 * t))
                }))
                .collect();
            let total: f64 = raw.iter().map(|e| e.1).sum();
            raw.into_iter().map(|(j, w)| (j, w / total)).collect()
        })
        .collect()
}

/// Each joint's flexion axis: its axis turned so that a positive rotation moves the part
/// beyond it towards the sole (ankle, toes) or backwards (knee).
pub fn flexion_axes(an: &Anatomy) -> Vec<[f64; 3]> {
    let forward = an.forward();
    an.joints
        .iter()
        .map(|j| {
            let a = unit(j.axis);
            // the distal direction and where flexion moves it
            let (d, towards) = if j.name == "knee" {
                ([0.0, 0.0, -1.0], scale(forward, -1.0))
            } else {
                (forward, [0.0, 0.0, -1.0])
            };
            if dot(cross(a, d), towards) >= 0.0 {
                a
            } else {
                scale(a, -1.0)
            }
        })
        .collect()
}

/// The anatomy's joints as `step` has them: each carried by its parent's transform (a
/// joint turns about itself; the parent's transform is that of any bone on the parent
/// joint). `step` holds one transform per bone.
pub fn posed_joints(an: &Anatomy, step: &Step) -> Vec<crate::phantom::Joint> {
    let index = |name: &str| an.joints.iter().position(|j| j.name == name);
    an.joints
        .iter()
        .map(|j| {
            let t = parent_joint(&j.name)
                .and_then(index)
                .and_then(|p| {
                    an.bones
                        .iter()
                        .position(|b| b.joint.as_deref() == Some(an.joints[p].name.as_str()))
                })
                .map(|bi| isometry(&step.bones[bi]))
                .unwrap_or_else(Isometry3::identity);
            let a = t.rotation * Vector3::from(j.axis);
            crate::phantom::Joint {
                name: j.name.clone(),
                centre: apply(&t, j.centre),
                axis: [a.x, a.y, a.z],
            }
        })
        .collect()
}

/// The anatomy posed as `step` has it: bones moved, the calf deformed, the groove rebuilt
/// between them, the joints carried by their parents.
pub fn posed_anatomy(an: &Anatomy, step: &Step) -> Result<Anatomy, String> {
    let mut out = an.clone();
    if step.bones.len() != an.bones.len() || step.angles.len() != an.joints.len() {
        return Err("pose: one transform per bone and one angle per joint expected".into());
    }
    for (b, t) in out.bones.iter_mut().zip(&step.bones) {
        b.sweep = rigid_sweep(&b.sweep, &isometry(t))?;
    }
    out.joints = posed_joints(an, step);
    if let Some(m) = out.muscle.as_mut() {
        m.part.sweep = posed_calf(an, step)?;
        if let Some(tibia) = out.bones.iter().find(|b| b.name == "tibia") {
            m.groove = crate::anatomy::groove(&tibia.sweep, &m.part.sweep)?;
        }
    }
    Ok(out)
}

/// The calf at `step`: the rest calf through its map for the step's scales, carried by
/// the tibia.
pub fn posed_calf(an: &Anatomy, step: &Step) -> Result<Sweep, String> {
    let m = an.muscle.as_ref().ok_or("the anatomy has no calf muscle")?;
    let knee = an
        .bones
        .iter()
        .position(|b| b.name == "tibia")
        .and_then(|bi| step.bones.get(bi))
        .map(isometry)
        .unwrap_or_else(Isometry3::identity);
    let lateral = an
        .joints
        .iter()
        .position(|j| j.name == "ankle")
        .map(|a| flexion_axes(an)[a])
        .unwrap_or([1.0, 0.0, 0.0]);
    let rest = &m.part.sweep;
    let map = CalfMap::new(rest, lateral, step.calf);
    let up = knee.rotation * Vector3::from(rest.up);
    crate::anatomy::map_sweep(rest, |p| apply(&knee, map.apply(p)), [up.x, up.y, up.z])
}

/// The enclosed volume of a closed, outward-oriented triangle mesh (mm³).
pub fn volume(nodes: &[[f64; 3]], faces: &[[u32; 3]]) -> f64 {
    faces
        .iter()
        .map(|f| {
            let (a, b, c) = (
                nodes[f[0] as usize],
                nodes[f[1] as usize],
                nodes[f[2] as usize],
            );
            dot(a, cross(b, c)) / 6.0
        })
        .sum()
}

/// Faces folded over: the normal now points against the rest normal turned by the
/// rotation of the face's first node's part.
pub fn inverted_faces(
    rest: &[[f64; 3]],
    now: &[[f64; 3]],
    faces: &[[u32; 3]],
    rotations: &[UnitQuaternion<f64>],
) -> usize {
    let normal = |x: &[[f64; 3]], f: &[u32; 3]| {
        let (a, b, c) = (x[f[0] as usize], x[f[1] as usize], x[f[2] as usize]);
        cross(sub(b, a), sub(c, a))
    };
    faces
        .par_iter()
        .filter(|f| {
            let r = rotations[f[0] as usize] * Vector3::from(normal(rest, f));
            dot([r.x, r.y, r.z], normal(now, f)) < 0.0
        })
        .count()
}

fn rigid(t: &Isometry3<f64>) -> Rigid {
    let m = t.to_homogeneous();
    [0, 1, 2].map(|r| [m[(r, 0)], m[(r, 1)], m[(r, 2)], m[(r, 3)]])
}

/// The isometry of a stored rigid transform.
pub fn isometry(t: &Rigid) -> Isometry3<f64> {
    let r = nalgebra::Matrix3::from_fn(|i, j| t[i][j]);
    let rot = UnitQuaternion::from_matrix(&r);
    Isometry3::from_parts(nalgebra::Translation3::new(t[0][3], t[1][3], t[2][3]), rot)
}

/// A sweep moved rigidly: exact, as its frame and sections move with its axis (arc
/// lengths and the rotation-minimising frame are unchanged by a rigid motion).
pub fn rigid_sweep(s: &Sweep, t: &Isometry3<f64>) -> Result<Sweep, String> {
    let up = t.rotation * Vector3::from(s.up);
    Sweep::new(
        s.control.iter().map(|&p| apply(t, p)).collect(),
        s.sections.clone(),
        [up.x, up.y, up.z],
    )
    .map_err(|e| e.to_string())
}

fn apply(t: &Isometry3<f64>, p: [f64; 3]) -> [f64; 3] {
    let q = t * Point3::from(p);
    [q.x, q.y, q.z]
}
