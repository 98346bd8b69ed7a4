//! The skin: a spring net sampled from the fused surface (the paper's "elastic net"), and
//! its upgrade, the "elastic cloth".
//!
//! **Sampling** (remeshing). The fused solid's closed surface
//! ([`crate::fuse::surface_mesh`]: through the measured points, faired where no view saw)
//! is remeshed to near-equilateral triangles of edge `spacing`
//! ([`crate::geometry::remesh::isotropic`], each vertex projected back onto that surface);
//! its vertices are the nodes, its triangles the faces. **Springs** ([`net_from_mesh`]):
//! every face edge, and across every edge the two opposite nodes (the diagonal of the
//! quad the two faces make): the ring of six neighbours of a regular node and the six
//! beyond them, where the paper's voxel sampling tied a node to the nodes of its 26
//! neighbouring cells; rest length the initial distance. (The net was first built by
//! surface nets over the fusion's labels: its nodes lay on the measured points, p50
//! 0.05 mm, but its faces followed the voxel staircase, a third of them more than 30° off
//! the true skin's normal, and its slivers folded when the model was bent.)
//!
//! **Elastic net**: those springs (force: the paper's equation 1). **Elastic cloth**: a
//! node whose neighbours in the faces form one closed ring gets, instead of its springs,
//! springs to points sampled every `cloth_step` mm on a circle around it in its tangent
//! plane (radius 0.8 × its distance to the ring polygon); each sample is interpolated
//! from the ring: the barycentric combination of the node and the two ring nodes of the
//! sector holding it, fixed at rest. The springs thus integrate along a path through the
//! neighbours (the paper's line integral), evenly in direction, so the response no longer
//! depends on how the neighbours happen to lie. Each sample's constant is
//! `k · 4A / (ρ² · count)` (A a third of the ring's triangle area, ρ the radius): under a
//! uniform strain a node stores the energy of an isotropic sheet over its area. (A closed
//! Catmull–Rom spline through the ring nodes themselves, tried first, keeps the ring's
//! shape and reduced the layout dependence only 1.4×.) Nodes without a single ring keep
//! their net springs, and so do nodes whose circle does not lie in their ring's sectors
//! all the way round (the ring folds over in the tangent plane, or a sector's two ring
//! nodes are in line with the node, which would give unbounded sample weights).
//!
//! **Imported skins** ([`net_from_mesh`]): a triangle mesh from another tool, its vertices
//! the nodes.

use crate::fuse::Fused;
use crate::geometry::vec3::dist;
use crate::solver::SpringSystem;
use rustc_hash::FxHashMap as HashMap;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Model {
    Net,
    Cloth,
}

impl std::str::FromStr for Model {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "net" => Ok(Model::Net),
            "cloth" => Ok(Model::Cloth),
            _ => Err(format!("model '{s}': expected net or cloth")),
        }
    }
}

/// Skin parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SkinParams {
    /// Sampling size (mm): one node per cell of this size the surface passes through.
    pub spacing: f64,
    pub model: Model,
    /// Sample step along a cloth ring (mm).
    pub cloth_step: f64,
    /// Spring constant (N/mm, a scale: equilibria do not depend on it).
    pub k: f64,
}

impl Default for SkinParams {
    fn default() -> Self {
        SkinParams {
            spacing: 2.0,
            model: Model::Cloth,
            cloth_step: 0.5,
            k: 1.0,
        }
    }
}

/// A sampled skin.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SkinNet {
    pub nodes: Vec<[f64; 3]>,
    pub normals: Vec<[f32; 3]>,
    /// Node pairs (i < j), sorted.
    pub springs: Vec<[u32; 2]>,
    pub rest: Vec<f64>,
    pub faces: Vec<[u32; 3]>,
    pub spacing: f64,
    /// Whether a view measured each node's place (within a voxel and a half of a fused
    /// surface point, `fuse::observed`); empty when not known (a skin imported from a mesh).
    pub observed: Vec<bool>,
}

impl SkinNet {
    /// Springs per node.
    pub fn degrees(&self) -> Vec<u32> {
        let mut d = vec![0u32; self.nodes.len()];
        for s in &self.springs {
            d[s[0] as usize] += 1;
            d[s[1] as usize] += 1;
        }
        d
    }
}

/// A skin net from a triangle mesh made by another tool (`import mesh --as skin`): its
/// vertices are the nodes (vertices on no triangle dropped, the rest kept in order), its
/// triangles the faces; springs join the ends of every edge and, across every edge shared
/// by two triangles, the two opposite vertices (the diagonal a quad of the sampled net
/// would have), rest length the initial distance. Normals: `normals` if given (one per
/// vertex, normalised), else the area-weighted face normals. `spacing` is the median edge
/// length. Triangles that repeat a vertex (a zero-area sliver, as an STL reader's merged
/// corners can make) are dropped. Returns the net and how many vertices and triangles were
/// dropped.
pub fn net_from_mesh(
    vertices: &[[f64; 3]],
    normals: Option<&[[f32; 3]]>,
    triangles: &[[u32; 3]],
) -> Result<(SkinNet, [usize; 2]), String> {
    let n = vertices.len();
    let n_triangles = triangles.len();
    if triangles.is_empty() {
        return Err("the mesh has no triangles".into());
    }
    if let Some(ns) = normals {
        if ns.len() != n {
            return Err(format!("{} normals for {n} vertices", ns.len()));
        }
    }
    for (t, tri) in triangles.iter().enumerate() {
        if let Some(&v) = tri.iter().find(|&&v| v as usize >= n) {
            return Err(format!(
                "triangle {t} names vertex {v}, but there are {n} vertices"
            ));
        }
    }
    let triangles: Vec<[u32; 3]> = triangles
        .iter()
        .filter(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2])
        .copied()
        .collect();
    let slivers = triangles.len().abs_diff(n_triangles);
    if triangles.is_empty() {
        return Err("every triangle repeats a vertex".into());
    }
    if let Some(i) = vertices
        .iter()
        .position(|v| v.iter().any(|c| !c.is_finite()))
    {
        return Err(format!("vertex {i} is NaN or infinite"));
    }
    let mut used = vec![u32::MAX; n];
    for tri in &triangles {
        for &v in tri {
            used[v as usize] = 0;
        }
    }
    let mut kept = Vec::new();
    for (i, u) in used.iter_mut().enumerate() {
        if *u == 0 {
            *u = kept.len() as u32;
            kept.push(i);
        }
    }
    let faces: Vec<[u32; 3]> = triangles
        .iter()
        .map(|t| t.map(|v| used[v as usize]))
        .collect();
    let nodes: Vec<[f64; 3]> = kept.iter().map(|&i| vertices[i]).collect();
    let acc = face_normal_sums(&nodes, &faces);
    let normals: Vec<[f32; 3]> = kept
        .iter()
        .zip(&acc)
        .map(|(&i, fv)| {
            let v = match normals {
                Some(ns) => ns[i].map(f64::from),
                None => *fv,
            };
            let l = (v.iter().map(|x| x * x).sum::<f64>()).sqrt().max(1e-12);
            v.map(|x| (x / l) as f32)
        })
        .collect();
    // each edge's ends, and the vertices opposite it
    let mut opposite: HashMap<[u32; 2], Vec<u32>> = HashMap::default();
    for t in &faces {
        for k in 0..3 {
            let (a, b, c) = (t[k], t[(k + 1) % 3], t[(k + 2) % 3]);
            opposite.entry([a.min(b), a.max(b)]).or_default().push(c);
        }
    }
    let mut springs: Vec<[u32; 2]> = Vec::with_capacity(2 * opposite.len());
    let mut lengths = Vec::with_capacity(opposite.len());
    for (e, opp) in &opposite {
        springs.push(*e);
        lengths.push(dist(nodes[e[0] as usize], nodes[e[1] as usize]));
        if let [c, d] = opp[..] {
            if c != d {
                springs.push([c.min(d), c.max(d)]);
            }
        }
    }
    let (springs, rest) = sorted_springs(springs, &nodes);
    lengths.sort_by(f64::total_cmp);
    let spacing = lengths[lengths.len() / 2];
    if !(spacing > 0.0) {
        return Err("the mesh's edges have zero length".into());
    }
    Ok((
        SkinNet {
            nodes,
            normals,
            springs,
            rest,
            faces,
            spacing,
            observed: Vec::new(),
        },
        [n - kept.len(), slivers],
    ))
}

/// Samples the fused surface into a skin net (see the module docs): the fused solid's
/// closed surface `m` ([`crate::fuse::SurfaceMesh::of`] `f`) remeshed to `spacing`, its
/// vertices the nodes, its edges and across-edge diagonals the springs ([`net_from_mesh`]).
pub fn net_from_fusion(
    f: &Fused,
    m: &crate::fuse::SurfaceMesh,
    spacing: f64,
) -> Result<SkinNet, String> {
    if !(spacing.is_finite() && spacing > 0.0) {
        return Err(format!("spacing {spacing} mm: must be positive"));
    }
    if f.surface.is_empty() {
        return Err("the fusion holds no surface points".into());
    }
    if m.triangles.is_empty() {
        return Err("the fusion encloses no solid".into());
    }
    let mesh = crate::geometry::crop::Mesh {
        vertices: m.vertices.iter().map(|p| p.map(f64::from)).collect(),
        triangles: m.triangles.clone(),
    };
    let mesh = crate::geometry::remesh::isotropic(&mesh, spacing)?;
    let (mut net, _) = net_from_mesh(&mesh.vertices, None, &mesh.triangles)?;
    net.spacing = spacing;
    let nodes: Vec<[f32; 3]> = net.nodes.iter().map(|p| p.map(|c| c as f32)).collect();
    net.observed = crate::fuse::observed(f, &nodes);
    Ok(net)
}

/// The faces' edges, each once, as (smaller, larger) index pairs, sorted.
pub fn face_edges(faces: &[[u32; 3]]) -> Vec<[u32; 2]> {
    let mut e: Vec<[u32; 2]> = faces
        .iter()
        .flat_map(|t| (0..3).map(move |k| [t[k].min(t[(k + 1) % 3]), t[k].max(t[(k + 1) % 3])]))
        .collect();
    e.sort_unstable();
    e.dedup();
    e
}

/// Springs sorted and deduplicated, with their rest lengths (the current distances).
fn sorted_springs(mut springs: Vec<[u32; 2]>, nodes: &[[f64; 3]]) -> (Vec<[u32; 2]>, Vec<f64>) {
    springs.sort_unstable();
    springs.dedup();
    let rest = springs
        .iter()
        .map(|s| dist(nodes[s[0] as usize], nodes[s[1] as usize]))
        .collect();
    (springs, rest)
}

/// Per node, the sum of its faces' area vectors (twice their areas along their normals):
/// the area-weighted vertex normal, unnormalised.
fn face_normal_sums(nodes: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<[f64; 3]> {
    let mut acc = vec![[0.0f64; 3]; nodes.len()];
    for t in faces {
        let [a, b, c] = t.map(|i| nodes[i as usize]);
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let nn = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        for &i in t {
            for k in 0..3 {
                acc[i as usize][k] += nn[k];
            }
        }
    }
    acc
}

/// Each node's spring neighbours as CSR (offsets, neighbours), ascending: the
/// neighbourhoods of the solver's Laplacian regularisation.
pub fn adjacency(n: usize, springs: &[[u32; 2]]) -> (Vec<u32>, Vec<u32>) {
    let mut off = vec![0u32; n + 1];
    for s in springs {
        off[s[0] as usize + 1] += 1;
        off[s[1] as usize + 1] += 1;
    }
    for i in 0..n {
        off[i + 1] += off[i];
    }
    let mut fill = off.clone();
    let mut nb = vec![0u32; off[n] as usize];
    for s in springs {
        for (a, b) in [(s[0], s[1]), (s[1], s[0])] {
            nb[fill[a as usize] as usize] = b;
            fill[a as usize] += 1;
        }
    }
    for i in 0..n {
        nb[off[i] as usize..off[i + 1] as usize].sort_unstable();
    }
    (off, nb)
}

/// The cyclically ordered ring of neighbours of every node in `faces` (None where the
/// neighbours do not form one closed ring: boundary or pinched nodes).
pub fn rings(n: usize, faces: &[[u32; 3]]) -> Vec<Option<Vec<u32>>> {
    // per node: the (next, prev) pairs of its faces, oriented
    let mut fan: Vec<Vec<(u32, u32)>> = vec![Vec::new(); n];
    for t in faces {
        for e in 0..3 {
            fan[t[e] as usize].push((t[(e + 1) % 3], t[(e + 2) % 3]));
        }
    }
    fan.into_iter()
        .map(|pairs| {
            if pairs.len() < 3 {
                return None;
            }
            let next: HashMap<u32, u32> = pairs.iter().copied().collect();
            if next.len() != pairs.len() {
                return None;
            }
            let start = pairs.iter().map(|p| p.0).min()?;
            let mut ring = vec![start];
            let mut cur = start;
            loop {
                let nx = *next.get(&cur)?;
                if nx == start {
                    break;
                }
                if ring.len() > pairs.len() {
                    return None;
                }
                ring.push(nx);
                cur = nx;
            }
            (ring.len() == pairs.len()).then_some(ring)
        })
        .collect()
}

/// The spring system of a skin: plain springs (`Model::Net`) or the elastic cloth, all of
/// constant `k`. No node is fixed; the caller fixes or prescribes nodes.
pub fn spring_system(
    nodes: &[[f64; 3]],
    springs: &[[u32; 2]],
    faces: &[[u32; 3]],
    model: Model,
    k: f64,
    cloth_step: f64,
) -> SpringSystem {
    let mut s = SpringSystem {
        positions: nodes.to_vec(),
        fixed: vec![false; nodes.len()],
        ..Default::default()
    };
    let ring = match model {
        Model::Net => vec![None; nodes.len()],
        Model::Cloth => rings(nodes.len(), faces),
    };
    // plain springs where neither end has a cloth ring; a node with a ring gets its
    // springs from its ring instead
    for sp in springs {
        let (a, b) = (sp[0] as usize, sp[1] as usize);
        match (ring[a].is_some(), ring[b].is_some()) {
            (false, false) => s.link(sp[0], sp[1], k),
            (true, false) => s.link(sp[1], sp[0], k), // b keeps its spring to a
            (false, true) => s.link(sp[0], sp[1], k),
            (true, true) => {}
        }
    }
    let step = cloth_step.max(1e-3);
    let mut clothed = vec![false; nodes.len()];
    let mut degree_of = vec![0usize; nodes.len()];
    for sp in springs {
        degree_of[sp[0] as usize] += 1;
        degree_of[sp[1] as usize] += 1;
    }
    for (p, r) in ring.iter().enumerate() {
        let Some(r) = r else { continue };
        let m = r.len();
        let pp = nodes[p];
        let rel: Vec<[f64; 3]> = r
            .iter()
            .map(|&q| {
                let v = nodes[q as usize];
                [v[0] - pp[0], v[1] - pp[1], v[2] - pp[2]]
            })
            .collect();
        // tangent frame: the ring's area-weighted normal
        let mut nrm = [0.0; 3];
        for i in 0..m {
            let (u, v) = (rel[i], rel[(i + 1) % m]);
            nrm[0] += u[1] * v[2] - u[2] * v[1];
            nrm[1] += u[2] * v[0] - u[0] * v[2];
            nrm[2] += u[0] * v[1] - u[1] * v[0];
        }
        let ln = (nrm.iter().map(|v| v * v).sum::<f64>()).sqrt();
        if ln < 1e-12 {
            continue;
        }
        let nrm = nrm.map(|v| v / ln);
        let e1 = {
            let u = rel[0];
            let d = u[0] * nrm[0] + u[1] * nrm[1] + u[2] * nrm[2];
            let t = [u[0] - d * nrm[0], u[1] - d * nrm[1], u[2] - d * nrm[2]];
            let l = (t.iter().map(|v| v * v).sum::<f64>()).sqrt().max(1e-12);
            t.map(|v| v / l)
        };
        let e2 = [
            nrm[1] * e1[2] - nrm[2] * e1[1],
            nrm[2] * e1[0] - nrm[0] * e1[2],
            nrm[0] * e1[1] - nrm[1] * e1[0],
        ];
        let flat: Vec<[f64; 2]> = rel
            .iter()
            .map(|u| {
                [
                    u[0] * e1[0] + u[1] * e1[1] + u[2] * e1[2],
                    u[0] * e2[0] + u[1] * e2[1] + u[2] * e2[2],
                ]
            })
            .collect();
        // the circle: radius 0.8 × the distance from the node to its ring polygon
        let mut inr = f64::INFINITY;
        for i in 0..m {
            let (a, b) = (flat[i], flat[(i + 1) % m]);
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let l = (dx * dx + dy * dy).sqrt().max(1e-12);
            inr = inr.min((a[0] * dy - a[1] * dx).abs() / l);
        }
        // a node (nearly) on its ring's polygon has an inradius near 0, and its samples'
        // constants, which go as 1/ρ², would swamp every other spring: ρ is kept at least a
        // quarter of the mean distance to the ring
        let mean = flat.iter().map(|u| u[0].hypot(u[1])).sum::<f64>() / m as f64;
        let rho = (0.8 * inr).max(0.25 * mean);
        if !(rho > 0.0) {
            continue;
        }
        let count = ((2.0 * std::f64::consts::PI * rho / step).ceil() as usize).max(8);
        // the node's area (a third of its ring's triangles): each sample's constant is
        // k · 4 A / (ρ² · count), so under a uniform strain the node stores the energy of
        // an isotropic sheet over its area, whatever ρ and the ring's shape
        let area = ln / 6.0;
        let angle = |v: [f64; 2]| v[1].atan2(v[0]);
        let mut samples = Vec::with_capacity(count);
        for c in 0..count {
            let th = 2.0 * std::f64::consts::PI * (c as f64 + 0.5) / count as f64;
            let th = if th > std::f64::consts::PI {
                th - 2.0 * std::f64::consts::PI
            } else {
                th
            };
            let q = [rho * th.cos(), rho * th.sin()];
            // the ring sector (node, r_i, r_{i+1}) holding the direction
            let mut found = None;
            for i in 0..m {
                let (a, b) = (flat[i], flat[(i + 1) % m]);
                let (ta, tb) = (angle(a), angle(b));
                let span = (tb - ta).rem_euclid(2.0 * std::f64::consts::PI);
                let off = (th - ta).rem_euclid(2.0 * std::f64::consts::PI);
                if span < std::f64::consts::PI && off <= span {
                    found = Some(i);
                    break;
                }
            }
            let Some(i) = found else { break };
            let (a, b) = (flat[i], flat[(i + 1) % m]);
            // a sector whose two ring nodes are (nearly) in line with the node gives the
            // sample weights that grow without bound: no cloth there
            let det = a[0] * b[1] - a[1] * b[0];
            // (or a ring node on top of the node: zero lengths fail this too)
            if !(det.abs() > 1e-3 * a[0].hypot(a[1]) * b[0].hypot(b[1])) {
                break;
            }
            let wa = (q[0] * b[1] - q[1] * b[0]) / det;
            let wb = (a[0] * q[1] - a[1] * q[0]) / det;
            if !(wa.abs() + wb.abs() <= 4.0) {
                break;
            }
            let terms = [(p as u32, 1.0 - wa - wb), (r[i], wa), (r[(i + 1) % m], wb)];
            let at = [0, 1, 2].map(|k| {
                terms
                    .iter()
                    .map(|&(n, w)| w * nodes[n as usize][k])
                    .sum::<f64>()
            });
            samples.push((terms, dist(pp, at)));
        }
        // the circle must lie in the ring's sectors all the way round; where it does not
        // (the ring folds over in the tangent plane, as at a sharp rim), the node keeps its
        // net springs instead
        if samples.len() < count {
            continue;
        }
        clothed[p] = true;
        for (terms, rest) in samples {
            s.add_spring(
                p as u32,
                &terms,
                k * 4.0 * area / (rho * rho * count as f64),
                rest,
            );
        }
    }
    // springs between two ring nodes, one of which could not be clothed
    for sp in springs {
        let (a, b) = (sp[0] as usize, sp[1] as usize);
        if ring[a].is_some() && ring[b].is_some() && !(clothed[a] && clothed[b]) {
            if clothed[a] {
                s.link(sp[1], sp[0], k)
            } else {
                s.link(sp[0], sp[1], k)
            }
        }
    }
    s
}
