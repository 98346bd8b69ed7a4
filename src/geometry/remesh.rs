//! Isotropic remeshing: a surface's triangles made near-equilateral at one edge length.
//!
//! Scanners' meshes (and iso-surfaces of voxel grids) hold slivers: on the VHF phantom's
//! skin at 3 mm voxels 13 % of the triangles have an angle under 10° and 30 % under 20°.
//! A spring net built on such triangles folds where it is bent (a sliver of 0.005 mm²
//! turns over at the smallest push), so a skin taken from a mesh file is first remeshed.
//!
//! [`isotropic`] is the incremental remeshing of Botsch & Kobbelt ("A remeshing approach
//! to multiresolution modeling", SGP 2004), as `baby_shark`'s `IncrementalRemesher`
//! implements it: each round splits the edges longer than ⁴⁄₃·L at their middle,
//! collapses those shorter than ⁴⁄₅·L, flips edges towards valence 6, relaxes every
//! vertex tangentially towards its neighbours' centroid and projects it back onto the
//! input surface (so the result stays on it). Boundary edges (an open rim) are kept.
//! Single-threaded and free of hashing order: the same input gives the same mesh.
//!
//! The remesher flips for valence only, so a *cap* can outlast it: a triangle whose
//! apex lies on its opposite edge (one seen at a simulated toe web: angles 1°, 1.1°,
//! 177.9°, 0.018 mm²), whose normal is the noise of that apex's height and turns over
//! at the first push. [`flip_caps`] then flips each cap's long edge, as a Delaunay
//! flip would: the cap `a b c` (apex `a`) and its neighbour `c b d` across `b c`
//! become `a b d` and `a d c`.

use super::crop::Mesh;
use super::vec3::{cross, dot, norm, sub};
use baby_shark::exports::nalgebra::Vector3;
use baby_shark::mesh::corner_table::CornerTableD;
use baby_shark::mesh::traits::TriangleMesh;
use baby_shark::remeshing::incremental::IncrementalRemesher;

/// The remesher's median edge is this many times the length it is given (measured on
/// skins of 5–25 k vertices at 1.8–3 mm: 1.12–1.14), so [`isotropic`] asks for
/// `spacing / EDGE_GAIN` to give a median edge of `spacing`.
pub const EDGE_GAIN: f64 = 1.13;

/// Rounds of split, collapse, flip, relax and project.
pub const ROUNDS: u16 = 10;

/// A triangle with an angle above this (degrees) is a cap that [`flip_caps`] flips away.
pub const CAP_ANGLE: f64 = 150.0;

/// The most triangles a remesh may make (about 1 GB of working memory in the remesher).
pub const MAX_TRIANGLES: f64 = 8.0e6;

/// The mesh remeshed to a median edge of about `spacing` (mm). Refuses a spacing that
/// is not positive, one that would make more than [`MAX_TRIANGLES`], and a mesh that is
/// not edge-manifold (the remesher's corner table needs each edge on at most two
/// triangles, consistently oriented).
pub fn isotropic(mesh: &Mesh, spacing: f64) -> Result<Mesh, String> {
    if !(spacing > 0.0 && spacing.is_finite()) {
        return Err(format!(
            "spacing {spacing}: expected a positive length (mm)"
        ));
    }
    let area = area(mesh);
    // an equilateral triangle of edge L covers √3/4·L²
    let want = area / (3f64.sqrt() / 4.0 * spacing * spacing);
    if want > MAX_TRIANGLES {
        return Err(format!(
            "spacing {spacing} mm would make about {:.1} M triangles over the surface's {:.0} mm²; at most {:.0} M (choose a spacing of at least {:.2} mm)",
            want / 1e6,
            area,
            MAX_TRIANGLES / 1e6,
            (area / (3f64.sqrt() / 4.0 * MAX_TRIANGLES)).sqrt()
        ));
    }
    let vertices: Vec<Vector3<f64>> = mesh
        .vertices
        .iter()
        .map(|v| Vector3::new(v[0], v[1], v[2]))
        .collect();
    // triangles repeating a vertex (an STL's corners merged) have no surface
    let faces: Vec<usize> = mesh
        .triangles
        .iter()
        .filter(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2])
        .flat_map(|t| t.map(|i| i as usize))
        .collect();
    // each directed edge once: no edge on three triangles, none between two that face
    // opposite ways (the corner table would drop such a triangle without a word)
    let mut directed: Vec<(usize, usize)> = faces
        .chunks(3)
        .flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])])
        .collect();
    directed.sort_unstable();
    let repeated = directed.windows(2).any(|w| w[0] == w[1]);
    let mut table = CornerTableD::from_vertex_and_face_slices(&vertices, &faces);
    if repeated || table.faces().count() != faces.len() / 3 {
        return Err(
            "the mesh is not edge-manifold (an edge on three or more triangles, or two triangles facing opposite ways across one): it cannot be remeshed".into(),
        );
    }
    IncrementalRemesher::new()
        .with_iterations_count(ROUNDS)
        .with_keep_boundary(true)
        .remesh(&mut table, spacing / EDGE_GAIN);
    // the vertices on a triangle, renumbered in order
    let faces: Vec<_> = TriangleMesh::faces(&table).collect();
    let used: std::collections::BTreeSet<_> = faces.iter().flatten().copied().collect();
    let index: std::collections::BTreeMap<_, u32> = used
        .iter()
        .enumerate()
        .map(|(i, &v)| (v, i as u32))
        .collect();
    let vertices = used.iter().map(|&v| table.position(v)).collect();
    let triangles = faces.iter().map(|f| f.map(|v| index[&v])).collect();
    let mut out = Mesh {
        vertices,
        triangles,
    };
    flip_caps(&mut out, CAP_ANGLE);
    Ok(out)
}

/// Flips away the caps of `mesh`: each triangle `a b c` with an angle above `max_deg`
/// at `a` and its neighbour `c b d` across the opposite edge become `a b d` and `a d c`,
/// when the edge `a d` is not already in the mesh, both new triangles face the old
/// pair's way (their normals' dot with the old pair's area vector is positive) and the
/// pair's smallest angle grows. Passes in triangle order until none flips (at most 8);
/// returns the number of flips. The surface moves by at most the cap's height.
pub fn flip_caps(mesh: &mut Mesh, max_deg: f64) -> usize {
    let cos_max = max_deg.to_radians().cos();
    let mut flips = 0;
    for _ in 0..8 {
        // each directed edge → its triangle (a manifold mesh has each at most once)
        let mut edge: std::collections::HashMap<(u32, u32), usize> =
            std::collections::HashMap::with_capacity(3 * mesh.triangles.len());
        let mut undirected: std::collections::HashSet<(u32, u32)> =
            std::collections::HashSet::with_capacity(3 * mesh.triangles.len());
        for (f, t) in mesh.triangles.iter().enumerate() {
            for k in 0..3 {
                let (u, v) = (t[k], t[(k + 1) % 3]);
                edge.insert((u, v), f);
                undirected.insert((u.min(v), u.max(v)));
            }
        }
        let mut touched = vec![false; mesh.triangles.len()];
        let mut this_pass = 0;
        for f in 0..mesh.triangles.len() {
            if touched[f] {
                continue;
            }
            let t = mesh.triangles[f];
            let p = t.map(|i| mesh.vertices[i as usize]);
            // the apex: the corner whose two edges point most apart
            let Some(k) = (0..3).find(|&k| {
                let (u, v) = (sub(p[(k + 1) % 3], p[k]), sub(p[(k + 2) % 3], p[k]));
                let d = norm(u) * norm(v);
                d > 0.0 && dot(u, v) < cos_max * d
            }) else {
                continue;
            };
            let (a, b, c) = (t[k], t[(k + 1) % 3], t[(k + 2) % 3]);
            let Some(&g) = edge.get(&(c, b)) else {
                continue; // a rim edge
            };
            if touched[g] || g == f {
                continue;
            }
            let tg = mesh.triangles[g];
            let Some(&d) = tg.iter().find(|&&x| x != b && x != c) else {
                continue;
            };
            if d == a || undirected.contains(&(a.min(d), a.max(d))) {
                continue;
            }
            let x = |i: u32| mesh.vertices[i as usize];
            let area = |i: u32, j: u32, l: u32| cross(sub(x(j), x(i)), sub(x(l), x(i)));
            let old = crate::geometry::vec3::add(area(a, b, c), area(c, b, d));
            let (n1, n2) = (area(a, b, d), area(a, d, c));
            if dot(n1, old) <= 0.0 || dot(n2, old) <= 0.0 {
                continue;
            }
            let before = min_angle(x(a), x(b), x(c)).min(min_angle(x(c), x(b), x(d)));
            let after = min_angle(x(a), x(b), x(d)).min(min_angle(x(a), x(d), x(c)));
            if after <= before {
                continue;
            }
            mesh.triangles[f] = [a, b, d];
            mesh.triangles[g] = [a, d, c];
            // the pass's later flips see the new edge: two flips making one edge would
            // leave it shared by four faces
            undirected.remove(&(b.min(c), b.max(c)));
            undirected.insert((a.min(d), a.max(d)));
            touched[f] = true;
            touched[g] = true;
            this_pass += 1;
        }
        flips += this_pass;
        if this_pass == 0 {
            break;
        }
    }
    flips
}

/// The mesh's surface area (mm²).
pub fn area(mesh: &Mesh) -> f64 {
    mesh.triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
            0.5 * norm(cross(sub(b, a), sub(c, a)))
        })
        .sum()
}

/// The share of the triangles with an angle under `deg` degrees (0 for no triangles).
pub fn share_below(mesh: &Mesh, deg: f64) -> f64 {
    let a = min_angles(mesh);
    a.iter().filter(|&&x| x < deg).count() as f64 / a.len().max(1) as f64
}

/// Each triangle's smallest angle (degrees; 0 for a degenerate one).
pub fn min_angles(mesh: &Mesh) -> Vec<f64> {
    mesh.triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
            min_angle(a, b, c)
        })
        .collect()
}

/// The smallest angle of triangle a b c (degrees; 0 for a degenerate one).
pub fn min_angle(a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> f64 {
    let angle = |p: [f64; 3], q: [f64; 3], r: [f64; 3]| {
        let (u, v) = (sub(q, p), sub(r, p));
        let d = norm(u) * norm(v);
        if d > 0.0 {
            (dot(u, v) / d).clamp(-1.0, 1.0).acos().to_degrees()
        } else {
            0.0
        }
    };
    angle(a, b, c).min(angle(b, c, a)).min(angle(c, a, b))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An icosphere's triangles squeezed into slivers along z (an ellipsoid of half-axes
    /// 60, 40, 12: long thin triangles near the rim).
    fn slivery() -> Mesh {
        let mut m = Mesh::icosphere([0.0; 3], 1.0, 4);
        for v in &mut m.vertices {
            *v = [60.0 * v[0], 40.0 * v[1], 12.0 * v[2]];
        }
        m
    }

    #[test]
    fn remeshed_triangles_are_near_equilateral_on_the_same_surface() {
        let m = slivery();
        let r = isotropic(&m, 3.0).unwrap();
        assert!(share_below(&m, 20.0) > 0.1, "the input has slivers");
        assert!(
            share_below(&r, 20.0) < 0.01,
            "{:.3} under 20°",
            share_below(&r, 20.0)
        );
        // the median edge is the spacing asked for
        let mut e: Vec<f64> = r
            .triangles
            .iter()
            .map(|t| norm(sub(r.vertices[t[0] as usize], r.vertices[t[1] as usize])))
            .collect();
        e.sort_by(f64::total_cmp);
        let med = e[e.len() / 2];
        assert!((med - 3.0).abs() < 0.3, "median edge {med}");
        // every vertex on the ellipsoid (the input's chords lie inside it by < 0.3 mm)
        for v in &r.vertices {
            let f = ((v[0] / 60.0).powi(2) + (v[1] / 40.0).powi(2) + (v[2] / 12.0).powi(2)).sqrt();
            assert!((f - 1.0).abs() < 0.03, "{v:?} off the surface ({f})");
        }
        // closed, consistently oriented: the volume is the ellipsoid's within 1 %
        let vol = crate::deform::volume(&r.vertices, &r.triangles);
        let want = 4.0 / 3.0 * std::f64::consts::PI * 60.0 * 40.0 * 12.0;
        assert!((vol / want - 1.0).abs() < 0.01, "{vol} vs {want}");
        // deterministic
        assert_eq!(isotropic(&m, 3.0).unwrap(), r);
    }

    /// The largest angle of any triangle (degrees).
    fn max_angle(m: &Mesh) -> f64 {
        m.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| m.vertices[i as usize]);
                let ang = |p: [f64; 3], q: [f64; 3], r: [f64; 3]| {
                    let (u, v) = (sub(q, p), sub(r, p));
                    (dot(u, v) / (norm(u) * norm(v)))
                        .clamp(-1.0, 1.0)
                        .acos()
                        .to_degrees()
                };
                ang(a, b, c).max(ang(b, c, a)).max(ang(c, a, b))
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn a_cap_is_flipped_away_and_the_solid_kept() {
        // a closed sphere; one face p q r split at a point just inside it beside q r's
        // middle: the face q r a is a cap (≈ 179.8° at a)
        let mut m = Mesh::icosphere([0.0; 3], 10.0, 1);
        let [p, q, r] = m.triangles[0];
        let x = |i: u32| m.vertices[i as usize];
        let at = (0..3)
            .map(|k| 0.001 * x(p)[k] + 0.4995 * x(q)[k] + 0.4995 * x(r)[k])
            .collect::<Vec<_>>();
        let a = m.vertices.len() as u32;
        m.vertices.push([at[0], at[1], at[2]]);
        m.triangles[0] = [p, q, a];
        m.triangles.push([q, r, a]);
        m.triangles.push([r, p, a]);
        let vol = crate::deform::volume(&m.vertices, &m.triangles);
        assert!(max_angle(&m) > 179.0);
        let mut fixed = m.clone();
        assert_eq!(flip_caps(&mut fixed, CAP_ANGLE), 1);
        assert!(max_angle(&fixed) < CAP_ANGLE, "{}", max_angle(&fixed));
        // still closed and oriented: every directed edge once, its reverse once
        let mut e: Vec<(u32, u32)> = fixed
            .triangles
            .iter()
            .flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])])
            .collect();
        e.sort_unstable();
        assert!(e.windows(2).all(|w| w[0] != w[1]));
        assert!(e.iter().all(|&(u, v)| e.binary_search(&(v, u)).is_ok()));
        // the solid moves by the cap's height only
        let v2 = crate::deform::volume(&fixed.vertices, &fixed.triangles);
        assert!((v2 / vol - 1.0).abs() < 1e-3, "{vol} → {v2}");
        // nothing left to flip; a sphere without caps is left alone
        assert_eq!(flip_caps(&mut fixed, CAP_ANGLE), 0);
        let mut s = Mesh::icosphere([0.0; 3], 10.0, 2);
        let before = s.clone();
        assert_eq!(flip_caps(&mut s, CAP_ANGLE), 0);
        assert_eq!(s, before);
    }

    #[test]
    fn remeshing_refuses_what_it_cannot_do() {
        let m = slivery();
        assert!(isotropic(&m, 0.0).unwrap_err().contains("positive"));
        assert!(isotropic(&m, 0.001).unwrap_err().contains("at most"));
        // three triangles on one edge
        let bad = Mesh {
            vertices: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, -1.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            triangles: vec![[0, 1, 2], [1, 0, 3], [0, 1, 4]],
        };
        assert!(isotropic(&bad, 0.5).unwrap_err().contains("manifold"));
    }
}
