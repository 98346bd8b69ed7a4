//! How faithfully and how smoothly a triangle mesh follows a reference surface: the
//! measures a user sees when a skin is opened with flat shading, not only its median.
//!
//! For a mesh *M* and a closed reference *T* (the true skin), over the part of *T* a
//! predicate keeps (the part the cameras saw, say):
//! * **nodes**: the distance from each vertex of *M* to *T* (p50, p99, max);
//! * **normals**: the angle between each face's normal and the normal of the reference
//!   triangle its centroid projects onto (p50, p95, and the share over 30°);
//! * **dihedral**: the angle between the normals of the two faces across each edge (p95):
//!   a pit or a pyramid a voxel wide shows here even where the vertices lie on *T*;
//! * **min angle**: the share of faces whose smallest angle is at least 20° (slivers fold
//!   where a spring net is bent), over all faces.
//!
//! A vertex counts when the predicate keeps it (given its nearest point of *T*); a face when its three vertices
//! count; an edge when both its faces do.

use super::remesh::min_angle;
use super::vec3::{cross, dot, norm, sub, unit};

/// The measures (angles in degrees, distances in mm).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Quality {
    pub vertices: usize,
    pub faces: usize,
    pub nodes_p50: f64,
    pub nodes_p99: f64,
    pub nodes_max: f64,
    pub normal_p50: f64,
    pub normal_p95: f64,
    /// Share (0–1) of the counted faces whose normal is more than 30° off the reference's.
    pub normal_over_30: f64,
    pub dihedral_p95: f64,
    /// Share (0–1) of all faces whose smallest angle is at least 20°.
    pub min_angle_20: f64,
}

impl std::fmt::Display for Quality {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} vertices, {} faces: nodes p50 {:.3} / p99 {:.2} / max {:.2} mm; normals p50 {:.1}° / p95 {:.1}°, {:.2} % > 30°; dihedral p95 {:.1}°; min angle >= 20° on {:.2} %",
            self.vertices,
            self.faces,
            self.nodes_p50,
            self.nodes_p99,
            self.nodes_max,
            self.normal_p50,
            self.normal_p95,
            100.0 * self.normal_over_30,
            self.dihedral_p95,
            100.0 * self.min_angle_20
        )
    }
}

/// The reference surface, for nearest-point queries.
pub struct Reference {
    mesh: parry3d::shape::TriMesh,
    normals: Vec<[f64; 3]>,
}

impl Reference {
    pub fn new(vertices: &[[f64; 3]], triangles: &[[u32; 3]]) -> Result<Reference, String> {
        let v = vertices
            .iter()
            .map(|p| parry3d::math::Vector::new(p[0] as f32, p[1] as f32, p[2] as f32))
            .collect();
        let mesh = parry3d::shape::TriMesh::new(v, triangles.to_vec())
            .map_err(|e| format!("reference mesh: {e:?}"))?;
        // the triangles as parry keeps them (its feature ids index these)
        let v: Vec<[f64; 3]> = mesh
            .vertices()
            .iter()
            .map(|p| [p.x as f64, p.y as f64, p.z as f64])
            .collect();
        let normals = mesh.indices().iter().map(|t| face_normal(&v, t)).collect();
        Ok(Reference { mesh, normals })
    }

    /// The nearest point of the reference and the normal of its triangle (on an edge or a
    /// vertex, of one of the triangles there: off by at most the reference's own dihedral).
    pub fn nearest(&self, p: [f64; 3]) -> ([f64; 3], [f64; 3]) {
        use parry3d::query::PointQueryWithLocation;
        let q = parry3d::math::Vector::new(p[0] as f32, p[1] as f32, p[2] as f32);
        let (pr, (t, _)) = self.mesh.project_local_point_and_get_location(q, false);
        (
            [pr.point.x as f64, pr.point.y as f64, pr.point.z as f64],
            self.normals[t as usize],
        )
    }
}

fn face_normal(v: &[[f64; 3]], t: &[u32; 3]) -> [f64; 3] {
    let [a, b, c] = t.map(|i| v[i as usize]);
    unit(cross(sub(b, a), sub(c, a)))
}

fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    dot(a, b).clamp(-1.0, 1.0).acos().to_degrees()
}

/// The `q` quantile (0–1) of `v` (sorted in place); NaN when empty.
pub fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// The measures of `vertices`/`faces` against `reference` over the vertices `keep` keeps
/// (called with the vertex's index and its nearest reference point).
pub fn measure(
    vertices: &[[f64; 3]],
    faces: &[[u32; 3]],
    reference: &Reference,
    keep: impl Fn(usize, [f64; 3]) -> bool + Sync,
) -> Quality {
    use rayon::prelude::*;
    let near: Vec<(f64, bool)> = vertices
        .par_iter()
        .enumerate()
        .map(|(i, &p)| {
            let (q, _) = reference.nearest(p);
            (norm(sub(p, q)), keep(i, q))
        })
        .collect();
    let mut nodes: Vec<f64> = near.iter().filter(|n| n.1).map(|n| n.0).collect();
    let counted: Vec<bool> = faces
        .iter()
        .map(|t| t.iter().all(|&i| near[i as usize].1))
        .collect();
    let normals: Vec<[f64; 3]> = faces.iter().map(|t| face_normal(vertices, t)).collect();
    let mut off: Vec<f64> = faces
        .par_iter()
        .zip(&normals)
        .zip(&counted)
        .filter(|(_, &c)| c)
        .filter_map(|((t, &n), _)| {
            let c =
                [0, 1, 2].map(|k| t.iter().map(|&i| vertices[i as usize][k]).sum::<f64>() / 3.0);
            Some(angle_deg(n, reference.nearest(c).1))
        })
        .collect();
    let mut by_edge: std::collections::HashMap<[u32; 2], Vec<usize>> =
        std::collections::HashMap::new();
    for (f, t) in faces.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            by_edge.entry([a.min(b), a.max(b)]).or_default().push(f);
        }
    }
    let mut dihedral: Vec<f64> = by_edge
        .values()
        .filter_map(|fs| match fs[..] {
            [f, g] if counted[f] && counted[g] => Some(angle_deg(normals[f], normals[g])),
            _ => None,
        })
        .collect();
    let good = faces
        .iter()
        .filter(|t| {
            let [a, b, c] = t.map(|i| vertices[i as usize]);
            min_angle(a, b, c) >= 20.0
        })
        .count();
    let over = off.iter().filter(|&&a| a > 30.0).count();
    Quality {
        vertices: nodes.len(),
        faces: counted.iter().filter(|&&c| c).count(),
        nodes_p50: quantile(&mut nodes, 0.5),
        nodes_p99: quantile(&mut nodes, 0.99),
        nodes_max: nodes.last().copied().unwrap_or(f64::NAN),
        normal_over_30: over as f64 / off.len().max(1) as f64,
        normal_p50: quantile(&mut off, 0.5),
        normal_p95: quantile(&mut off, 0.95),
        dihedral_p95: quantile(&mut dihedral, 0.95),
        min_angle_20: good as f64 / faces.len().max(1) as f64,
    }
}

/// Points binned in cubes of edge `cell`, for nearest-point queries within reach.
pub struct Bins {
    cell: f64,
    points: Vec<[f64; 3]>,
    map: std::collections::HashMap<[i64; 3], Vec<usize>>,
}

impl Bins {
    pub fn new(points: impl IntoIterator<Item = [f64; 3]>, cell: f64) -> Bins {
        let points: Vec<[f64; 3]> = points.into_iter().collect();
        let mut map: std::collections::HashMap<[i64; 3], Vec<usize>> = Default::default();
        for (i, q) in points.iter().enumerate() {
            map.entry(q.map(|c| (c / cell).floor() as i64))
                .or_default()
                .push(i);
        }
        Bins { cell, points, map }
    }

    /// The nearest point among the 27 cells about `q` (its index and distance; the first
    /// in index order within a cell, cells in x, y, z order, on a tie).
    pub fn nearest(&self, q: [f64; 3]) -> Option<(usize, f64)> {
        let k = q.map(|c| (c / self.cell).floor() as i64);
        let mut best: Option<(usize, f64)> = None;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(v) = self.map.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                        for &i in v {
                            let d = norm(sub(self.points[i], q));
                            if best.is_none_or(|b| d < b.1) {
                                best = Some((i, d));
                            }
                        }
                    }
                }
            }
        }
        best
    }
}

/// Points binned in cubes, to ask whether any lies within `r` of a place.
pub struct Near(Bins);

impl Near {
    pub fn new(points: impl IntoIterator<Item = [f64; 3]>, r: f64) -> Near {
        Near(Bins::new(points, r))
    }

    /// Whether a point lies within `r` of `p`.
    pub fn any(&self, p: [f64; 3]) -> bool {
        self.0.nearest(p).is_some_and(|(_, d)| d <= self.0.cell)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::crop::Mesh;

    #[test]
    fn a_sphere_against_itself_and_a_bumpy_copy() {
        let s = Mesh::icosphere([0.0; 3], 30.0, 4);
        let r = Reference::new(&s.vertices, &s.triangles).unwrap();
        let q = measure(&s.vertices, &s.triangles, &r, |_, _| true);
        assert!(q.nodes_max < 1e-4, "{q}");
        assert!(q.normal_p95 < 0.01 && q.normal_over_30 == 0.0, "{q}");
        // an icosphere's faces turn by its edge's angle, about 1.2 mm / 30 mm rad
        assert!(q.dihedral_p95 < 5.0, "{q}");
        // every other vertex pushed out 1 mm: pyramids, faithful nodes on average but
        // rough faces
        let mut b = s.clone();
        for (i, v) in b.vertices.iter_mut().enumerate() {
            if i % 2 == 0 {
                *v = v.map(|c| c * 31.0 / 30.0);
            }
        }
        let qb = measure(&b.vertices, &b.triangles, &r, |_, _| true);
        assert!((qb.nodes_max - 1.0).abs() < 1e-3, "{qb}");
        assert!(qb.dihedral_p95 > 4.0 * q.dihedral_p95, "{q}\n{qb}");
        assert!(qb.normal_p95 > 20.0, "{qb}");
        // only the upper half kept
        let qh = measure(&b.vertices, &b.triangles, &r, |_, p| p[2] > 0.0);
        assert!(qh.vertices < b.vertices.len() * 6 / 10 && qh.vertices > 0);
        let near = Near::new(s.vertices.iter().copied(), 2.0);
        assert!(near.any([0.0, 0.0, 31.0]) && !near.any([0.0, 0.0, 33.0]));
    }
}
