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
    let mut out = Vec::new();
    for t in &mesh.triangles {
        let p = t.map(|i| mesh.vertices[i as usize]);
        let s = p.map(|q| dot(n, q) - d);
        let mut cut = Vec::with_capacity(2);
        for k in 0..3 {
            let (a, b) = (k, (k + 1) % 3);
            // a vertex exactly on the plane counts on the positive side
            if (s[a] >= 0.0) != (s[b] >= 0.0) {
                let f = s[a] / (s[a] - s[b]);
                cut.push([0, 1, 2].map(|c| p[a][c] + f * (p[b][c] - p[a][c])));
            }
        }
        if let [u, v] = cut[..] {
            out.push([u, v]);
        }
    }
    out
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
