//! Sections of meshes by planes and the polygons in them: the cut of a plane through a
//! triangle mesh ([`section`]), convex hulls ([`convex_hull`]) and perimeters
//! ([`perimeter`]), which a tape measure's girth is.

use super::crop::Mesh;
use super::vec3::dot;

/// The segments where the plane `dot(n, p) = d` cuts the mesh's triangles. A vertex
/// exactly on the plane counts on its positive side, so that each crossing is counted
/// once: a plane through a closed mesh's highest face (along `n`) gives that face's
/// outline, one through its lowest face nothing.
pub fn section(mesh: &Mesh, n: [f64; 3], d: f64) -> Vec<[[f64; 3]; 2]> {
    // each vertex's side once (a vertex is shared by about six triangles)
    let side: Vec<f64> = mesh.vertices.iter().map(|q| dot(n, *q) - d).collect();
    let mut out = Vec::new();
    for t in &mesh.triangles {
        let s = t.map(|i| side[i as usize]);
        let up = s.map(|x| x >= 0.0);
        if up[0] == up[1] && up[1] == up[2] {
            continue;
        }
        let mut cut = [[0.0; 3]; 2];
        let mut m = 0;
        for k in 0..3 {
            let (a, b) = (k, (k + 1) % 3);
            // a vertex exactly on the plane counts on the positive side
            if up[a] != up[b] {
                let (pa, pb) = (mesh.vertices[t[a] as usize], mesh.vertices[t[b] as usize]);
                let f = s[a] / (s[a] - s[b]);
                cut[m] = [0, 1, 2].map(|c| pa[c] + f * (pb[c] - pa[c]));
                m += 1;
            }
        }
        out.push(cut);
    }
    out
}

/// The plane `dot(n, p) = d`'s cut through the mesh as its connected pieces, each a
/// polyline through the points where the plane crosses the mesh's edges (each edge's
/// point computed once, so that neighbouring triangles share it exactly), closed — its
/// first point repeated — where the piece closes, as every piece of a closed mesh's cut
/// does. The side rule is [`section`]'s. Pieces in the order of their first triangle.
pub fn section_pieces(mesh: &Mesh, n: [f64; 3], d: f64) -> Vec<Vec<[f64; 3]>> {
    use std::collections::HashMap;
    let sides: Vec<f64> = mesh.vertices.iter().map(|q| dot(n, *q) - d).collect();
    let side = |i: u32| sides[i as usize];
    let mut id: HashMap<(u32, u32), usize> = HashMap::new();
    let mut points: Vec<[f64; 3]> = Vec::new();
    let mut next: Vec<Vec<usize>> = Vec::new();
    let mut node = |a: u32, b: u32| -> usize {
        let key = (a.min(b), a.max(b));
        *id.entry(key).or_insert_with(|| {
            let (sa, sb) = (side(key.0), side(key.1));
            let (pa, pb) = (mesh.vertices[key.0 as usize], mesh.vertices[key.1 as usize]);
            let f = sa / (sa - sb);
            points.push([0, 1, 2].map(|c| pa[c] + f * (pb[c] - pa[c])));
            next.push(Vec::new());
            points.len() - 1
        })
    };
    let mut links = Vec::new();
    for t in &mesh.triangles {
        let s = t.map(side);
        let cut: Vec<(u32, u32)> = (0..3)
            .filter(|&k| (s[k] >= 0.0) != (s[(k + 1) % 3] >= 0.0))
            .map(|k| (t[k], t[(k + 1) % 3]))
            .collect();
        if let [e, f] = cut[..] {
            links.push((node(e.0, e.1), node(f.0, f.1)));
        }
    }
    for &(a, b) in &links {
        next[a].push(b);
        next[b].push(a);
    }
    let mut seen = vec![false; points.len()];
    let mut pieces = Vec::new();
    // open pieces from their ends first, then the closed ones
    let starts: Vec<usize> = (0..points.len())
        .filter(|&i| next[i].len() == 1)
        .chain(0..points.len())
        .collect();
    for start in starts {
        if seen[start] {
            continue;
        }
        let mut piece = vec![points[start]];
        seen[start] = true;
        let mut at = start;
        loop {
            if let Some(&to) = next[at].iter().find(|&&j| !seen[j]) {
                piece.push(points[to]);
                seen[to] = true;
                at = to;
            } else {
                if piece.len() > 2 && next[at].contains(&start) {
                    piece.push(points[start]);
                }
                break;
            }
        }
        pieces.push(piece);
    }
    pieces
}

/// The convex hull of points in a plane by Andrew's monotone chain: anticlockwise from
/// the lowest-leftmost point, without repeated or collinear points.
pub fn convex_hull(p: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut p = p.to_vec();
    p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let turn = |h: &[[f64; 2]], q| cross(h[h.len() - 2], h[h.len() - 1], q) <= 0.0;
    let mut h: Vec<[f64; 2]> = Vec::new();
    // the lower chain left to right, then the upper one back, which never pops a point of
    // the lower
    for &q in &p {
        while h.len() >= 2 && turn(&h, q) {
            h.pop();
        }
        h.push(q);
    }
    let lower = h.len() + 1;
    for &q in p.iter().rev().skip(1) {
        while h.len() >= lower && turn(&h, q) {
            h.pop();
        }
        h.push(q);
    }
    h.pop();
    h
}

/// The perimeter of a closed polygon.
pub fn perimeter(h: &[[f64; 2]]) -> f64 {
    (0..h.len())
        .map(|i| {
            let (a, b) = (h[i], h[(i + 1) % h.len()]);
            (b[0] - a[0]).hypot(b[1] - a[1])
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cut_of_two_spheres_is_two_closed_loops() {
        let mut m = Mesh::icosphere([0.0; 3], 10.0, 3);
        let b = Mesh::icosphere([30.0, 0.0, 0.0], 5.0, 3);
        let n0 = m.vertices.len() as u32;
        m.vertices.extend(&b.vertices);
        m.triangles
            .extend(b.triangles.iter().map(|t| t.map(|i| i + n0)));
        let pieces = section_pieces(&m, [0.0, 0.0, 1.0], 0.3);
        assert_eq!(pieces.len(), 2);
        for (p, r) in pieces.iter().zip([10.0f64, 5.0]) {
            assert_eq!(p.first(), p.last(), "closed");
            let len: f64 = p
                .windows(2)
                .map(|w| {
                    (0..3)
                        .map(|c| (w[1][c] - w[0][c]).powi(2))
                        .sum::<f64>()
                        .sqrt()
                })
                .sum();
            let want = 2.0 * std::f64::consts::PI * (r * r - 0.09).sqrt();
            assert!((len - want).abs() < 0.02 * want, "{len} {want}");
        }
        // as many segments as section() gives, each piece's points its own
        let segs = section(&m, [0.0, 0.0, 1.0], 0.3).len();
        assert_eq!(pieces.iter().map(|p| p.len() - 1).sum::<usize>(), segs);
    }

    #[test]
    fn the_hull_keeps_the_corners_of_collinear_edges() {
        // a 90 x 50 rectangle sampled along its edges and inside, with vertical edges whose
        // points share an x (the case a single-pass chain gets wrong)
        let mut p = Vec::new();
        for i in 0..=9 {
            for j in 0..=5 {
                p.push([10.0 * i as f64, 10.0 * j as f64]);
            }
        }
        p.push([40.0, 20.0]);
        let h = convex_hull(&p);
        assert_eq!(h, vec![[0.0, 0.0], [90.0, 0.0], [90.0, 50.0], [0.0, 50.0]]);
        assert!((perimeter(&h) - 280.0).abs() < 1e-12);
        // a disc's hull is the disc
        let disc: Vec<[f64; 2]> = (0..360)
            .map(|k| {
                let a = (k as f64).to_radians();
                [3.0 * a.cos(), 3.0 * a.sin()]
            })
            .collect();
        let h = convex_hull(&disc);
        assert_eq!(h.len(), 360);
        let two_pi_r = 2.0 * std::f64::consts::PI * 3.0;
        assert!((perimeter(&h) - two_pi_r).abs() < 1e-3 * two_pi_r);
        assert_eq!(convex_hull(&[[1.0, 1.0], [1.0, 1.0]]), vec![[1.0, 1.0]]);
    }

    #[test]
    fn a_cube_cut_through_its_middle_and_through_its_vertices() {
        // a 10 x 20 x 30 box: its 8 corners, two triangles per face
        let vertices: Vec<[f64; 3]> = (0..8)
            .map(|k| {
                [
                    10.0 * (k & 1) as f64,
                    20.0 * (k >> 1 & 1) as f64,
                    30.0 * (k >> 2) as f64,
                ]
            })
            .collect();
        let quads = [
            [0, 2, 3, 1],
            [4, 5, 7, 6],
            [0, 1, 5, 4],
            [2, 6, 7, 3],
            [0, 4, 6, 2],
            [1, 3, 7, 5],
        ];
        let triangles = quads
            .iter()
            .flat_map(|q: &[u32; 4]| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
            .collect();
        let m = Mesh {
            vertices,
            triangles,
        };
        for d in [5.0, 10.0] {
            let segs = section(&m, [1.0, 0.0, 0.0], d);
            let pts: Vec<[f64; 2]> = segs.iter().flatten().map(|p| [p[1], p[2]]).collect();
            assert!(
                (perimeter(&convex_hull(&pts)) - 100.0).abs() < 1e-9,
                "x = {d}"
            );
            assert!(segs.iter().flatten().all(|p| p[0] == d));
        }
        assert!(section(&m, [1.0, 0.0, 0.0], 0.0).is_empty());
        assert!(section(&m, [1.0, 0.0, 0.0], 10.5).is_empty());
    }
}
