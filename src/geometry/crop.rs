//! What a scan covers, and scans cut as scanners deliver them.
//!
//! Foot scanners stop 100–150 mm above the floor and deliver the foot closed by a flat cap
//! (or left open at the rim); leg scanners stop below the knee. [`crop_above`] cuts a
//! closed mesh at a height the same way (for the tests' truth family), and [`coverage`]
//! finds, on any skin, where it ends: the lowest point (the sole on the floor), the top,
//! and whether the top is a cut (a flat cap, or an open rim of boundary edges) or the
//! surface closes over it, so that the anatomy is fitted only where the skin was measured.

use super::vec3::{cross, dot, norm, sub};
use rayon::prelude::*;
use std::collections::HashMap;

/// A mesh: vertices and counter-clockwise (outward) triangles.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    pub vertices: Vec<[f64; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

impl From<&converters::TriMesh> for Mesh {
    /// A mesh file's triangles, its positions in f64.
    fn from(m: &converters::TriMesh) -> Mesh {
        Mesh {
            vertices: m
                .points
                .positions
                .iter()
                .map(|p| p.map(f64::from))
                .collect(),
            triangles: m.triangles.clone(),
        }
    }
}

impl Mesh {
    /// An icosphere of radius `r` about `centre`: the icosahedron subdivided `n` times
    /// (20·4ⁿ triangles), its vertices pushed out to the sphere.
    pub fn icosphere(centre: [f64; 3], r: f64, n: usize) -> Mesh {
        let p = (1.0 + 5f64.sqrt()) / 2.0;
        let mut v: Vec<[f64; 3]> = vec![
            [-1.0, p, 0.0],
            [1.0, p, 0.0],
            [-1.0, -p, 0.0],
            [1.0, -p, 0.0],
            [0.0, -1.0, p],
            [0.0, 1.0, p],
            [0.0, -1.0, -p],
            [0.0, 1.0, -p],
            [p, 0.0, -1.0],
            [p, 0.0, 1.0],
            [-p, 0.0, -1.0],
            [-p, 0.0, 1.0],
        ];
        let mut t: Vec<[u32; 3]> = vec![
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ];
        for _ in 0..n {
            let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
            let mut m = |a: u32, b: u32, v: &mut Vec<[f64; 3]>| -> u32 {
                *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                    let (x, y) = (v[a as usize], v[b as usize]);
                    v.push([0, 1, 2].map(|k| (x[k] + y[k]) / 2.0));
                    (v.len() - 1) as u32
                })
            };
            t = t
                .iter()
                .flat_map(|&[a, b, c]| {
                    let (ab, bc, ca) = (m(a, b, &mut v), m(b, c, &mut v), m(c, a, &mut v));
                    [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
                })
                .collect();
        }
        let vertices = v
            .iter()
            .map(|q| {
                let l = norm(*q);
                [0, 1, 2].map(|k| centre[k] + r * q[k] / l)
            })
            .collect();
        Mesh {
            vertices,
            triangles: t,
        }
    }
}

/// `mesh` with everything above `z = h` cut away: each triangle clipped by the plane (the
/// new vertices on the cut edges shared by both triangles of an edge), the cut left open,
/// or closed by a flat cap (`cap`: each loop of the cut fanned from its centroid, facing
/// +z), so a closed manifold stays closed.
pub fn crop_above(mesh: &Mesh, h: f64, cap: bool) -> Mesh {
    let v = &mesh.vertices;
    let below = |i: u32| v[i as usize][2] < h;
    let mut out = Mesh::default();
    let mut kept: HashMap<u32, u32> = HashMap::new();
    let mut cut: HashMap<(u32, u32), u32> = HashMap::new();
    // directed edges of the rim, in the kept triangles' order: from → to
    let mut rim: HashMap<u32, u32> = HashMap::new();
    let mut keep = |i: u32, out: &mut Mesh| -> u32 {
        *kept.entry(i).or_insert_with(|| {
            out.vertices.push(v[i as usize]);
            (out.vertices.len() - 1) as u32
        })
    };
    let mut crossing = |a: u32, b: u32, out: &mut Mesh| -> u32 {
        let key = (a.min(b), a.max(b));
        *cut.entry(key).or_insert_with(|| {
            let (p, q) = (v[key.0 as usize], v[key.1 as usize]);
            let t = (h - p[2]) / (q[2] - p[2]);
            out.vertices
                .push([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]), h]);
            (out.vertices.len() - 1) as u32
        })
    };
    for t in &mesh.triangles {
        let n = t.iter().filter(|&&i| below(i)).count();
        if n == 3 {
            let k = t.map(|i| keep(i, &mut out));
            out.triangles.push(k);
            continue;
        }
        if n == 0 {
            continue;
        }
        // Sutherland–Hodgman against the half-space z < h, walking the triangle's order
        let mut poly: Vec<u32> = Vec::with_capacity(4);
        let mut rim_edge: Vec<u32> = Vec::with_capacity(2);
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            if below(a) {
                poly.push(keep(a, &mut out));
            }
            if below(a) != below(b) {
                let c = crossing(a, b, &mut out);
                poly.push(c);
                rim_edge.push(c);
            }
        }
        for k in 1..poly.len() - 1 {
            out.triangles.push([poly[0], poly[k], poly[k + 1]]);
        }
        // the rim runs from the crossing where the walk leaves the half-space to the one
        // where it comes back, along the polygon's order
        if let [x, y] = rim_edge[..] {
            let (ix, iy) = (
                poly.iter().position(|&p| p == x).unwrap_or(0),
                poly.iter().position(|&p| p == y).unwrap_or(0),
            );
            let (from, to) = if (ix + 1) % poly.len() == iy {
                (x, y)
            } else {
                (y, x)
            };
            rim.insert(from, to);
        }
    }
    if cap {
        let mut seen = std::collections::BTreeSet::new();
        let mut starts: Vec<u32> = rim.keys().copied().collect();
        starts.sort_unstable();
        for s in starts {
            if seen.contains(&s) {
                continue;
            }
            let mut lp = vec![s];
            seen.insert(s);
            let mut c = s;
            while let Some(&n) = rim.get(&c) {
                if n == s || !seen.insert(n) {
                    break;
                }
                lp.push(n);
                c = n;
            }
            if lp.len() < 3 {
                continue;
            }
            let m = lp.len() as f64;
            let centre =
                [0, 1].map(|k| lp.iter().map(|&i| out.vertices[i as usize][k]).sum::<f64>() / m);
            out.vertices.push([centre[0], centre[1], h]);
            let ci = (out.vertices.len() - 1) as u32;
            for k in 0..lp.len() {
                // the cap runs the rim the other way round: its faces look up
                out.triangles.push([ci, lp[(k + 1) % lp.len()], lp[k]]);
            }
        }
    }
    out
}

/// How a scan ends at its top.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Top {
    /// Cut flat and closed by a cap (as foot scanners deliver a scan).
    Cap,
    /// Cut and left open: a rim of boundary edges.
    OpenRim,
    /// The surface closes over the top: nothing says it was cut there.
    Closed,
}

/// What a scan covers, heights in its z (up).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Coverage {
    /// The lowest point (the sole on the floor).
    pub bottom: f64,
    /// Where the scan ends: the cap's or the rim's height, or the highest point.
    pub top: f64,
    pub ends: Top,
    /// The area of the flat cap (mm², 0 without one).
    pub cap_area: f64,
}

/// A top within this of the highest point is flat (mm).
const FLAT_TOL: f64 = 0.5;
/// A flat top of at least this area is a cut (mm²): a limb's section is thousands; the
/// faces of a rounded surface within [`FLAT_TOL`] of its top, a few.
const CAP_AREA: f64 = 100.0;
/// How deep below the highest point the top's flatness is judged (mm).
const DOME_DEPTH: f64 = 6.0;
/// A top is a cut when at least this share of the surface within [`DOME_DEPTH`] of its
/// highest point is flat and faces up: a capped cut (its cap against the sides' band) and a
/// fusion's voxel terraces over a cut no camera saw (the simulated leg cut at 250 mm: 64 %)
/// have most; a rounded end has little (the VHF phantom's fused top 18 %, a ball 8 %).
const FLAT_SHARE: f64 = 0.4;

/// Where a scan ends (see [`Coverage`]): boundary edges near its top make an open rim; a
/// top mostly flat ([`FLAT_SHARE`]) with a level of near-horizontal faces covering at
/// least [`CAP_AREA`] is a cap, at the highest such level (a stray voxel or a fusion's
/// terraces above a cap leave it a cap); anything else is closed.
pub fn coverage(mesh: &Mesh) -> Coverage {
    let v = &mesh.vertices;
    let (bottom, zmax) = v
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[2]), hi.max(p[2]))
        });
    let tol = FLAT_TOL.max(0.01 * (zmax - bottom));
    // boundary edges: used by one triangle (the edges sorted, so that the rim's heights
    // are summed in one order: a hash map's iteration order, random per process, made
    // the rim's mean differ in its last bits between runs; and sorting 3.6 M edges of a
    // fused leg takes a fifth of the map's time)
    let mut edges: Vec<(u32, u32)> = mesh
        .triangles
        .iter()
        .flat_map(|t| {
            (0..3).map(move |k| {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                (a.min(b), a.max(b))
            })
        })
        .collect();
    edges.par_sort_unstable();
    let rim: Vec<f64> = edges
        .chunk_by(|a, b| a == b)
        .filter(|run| run.len() == 1)
        .flat_map(|run| [v[run[0].0 as usize][2], v[run[0].1 as usize][2]])
        .filter(|&z| z > zmax - tol)
        .collect();
    if !rim.is_empty() {
        let top = rim.iter().sum::<f64>() / rim.len() as f64;
        return Coverage {
            bottom,
            top,
            ends: Top::OpenRim,
            cap_area: 0.0,
        };
    }
    let faces = top_faces(mesh);
    let (flat, all) = faces
        .iter()
        .filter(|f| f.1 >= zmax - DOME_DEPTH)
        .fold((0.0, 0.0), |(a, b), f| {
            (a + if f.3 { f.2 } else { 0.0 }, b + f.2)
        });
    let (top, cap_area) = flat_top(&faces);
    if cap_area >= CAP_AREA && flat >= FLAT_SHARE * all {
        Coverage {
            bottom,
            top,
            ends: Top::Cap,
            cap_area,
        }
    } else {
        Coverage {
            bottom,
            top: zmax,
            ends: Top::Closed,
            cap_area: cap_at(&faces, zmax),
        }
    }
}

/// Each face's (lowest vertex z, highest vertex z, area, flat and facing up), highest
/// first.
fn top_faces(mesh: &Mesh) -> Vec<(f64, f64, f64, bool)> {
    let v = &mesh.vertices;
    let mut faces: Vec<(f64, f64, f64, bool)> = mesh
        .triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| v[i as usize]);
            let n = cross(sub(b, a), sub(c, a));
            let l = norm(n);
            let lo = a[2].min(b[2]).min(c[2]);
            let hi = a[2].max(b[2]).max(c[2]);
            (
                lo,
                hi,
                0.5 * l,
                l > 0.0 && dot(n, [0.0, 0.0, 1.0]) > 0.99 * l,
            )
        })
        .collect();
    faces.sort_by(|x, y| y.1.total_cmp(&x.1));
    faces
}

/// The area of the upward flat faces wholly within [h − [`FLAT_TOL`], h].
fn cap_at(faces: &[(f64, f64, f64, bool)], h: f64) -> f64 {
    // the faces wholly below h start where the sorted highest vertices fall to h (found by
    // bisection: skipping them one by one for every level tried made the flat-top search
    // quadratic, 1-2 s of a fused leg's fit)
    let from = faces.partition_point(|f| f.1 > h);
    faces[from..]
        .iter()
        .take_while(|f| f.1 >= h - FLAT_TOL)
        .filter(|f| f.3 && f.0 >= h - FLAT_TOL)
        .map(|f| f.2)
        .sum()
}

/// The highest flat level ([`top_faces`], highest first): (its height, [`cap_at`] it), the
/// first of at least [`CAP_AREA`] from the top down (each upward face's highest vertex a
/// candidate); (the highest point, its area) when none has that much.
fn flat_top(faces: &[(f64, f64, f64, bool)]) -> (f64, f64) {
    let mut last = f64::INFINITY;
    for f in faces {
        if f.3 && f.1 < last {
            last = f.1;
            let area = cap_at(faces, f.1);
            if area >= CAP_AREA {
                return (f.1, area);
            }
        }
    }
    let zmax = faces.first().map_or(0.0, |f| f.1);
    (zmax, cap_at(faces, zmax))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn volume(m: &Mesh) -> f64 {
        m.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| m.vertices[i as usize]);
                dot(a, cross(b, c)) / 6.0
            })
            .sum()
    }

    #[test]
    fn a_capped_cut_stays_closed_and_keeps_the_volume_below() {
        let r = 50.0;
        let s = Mesh::icosphere([0.0; 3], r, 4);
        assert!(crate::geometry::is_closed_manifold(&s.triangles));
        let full = volume(&s);
        for h in [-20.0, 0.0, 15.0, 35.0] {
            let c = crop_above(&s, h, true);
            assert!(crate::geometry::is_closed_manifold(&c.triangles), "h {h}");
            assert!(c.vertices.iter().all(|p| p[2] <= h + 1e-9));
            // the part of the ball below z = h: the whole minus the cap of height r − h
            let k = r - h;
            let want = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3)
                - std::f64::consts::PI * k * k * (3.0 * r - k) / 3.0;
            // the mesh's own volume bias (an inscribed polyhedron) scales alike
            let got = volume(&c) * (4.0 / 3.0 * std::f64::consts::PI * r.powi(3)) / full;
            assert!((got / want - 1.0).abs() < 0.01, "h {h}: {got} vs {want}");
            let cov = coverage(&c);
            assert_eq!(cov.ends, Top::Cap, "h {h}: {cov:?}");
            assert!(
                (cov.top - h).abs() < 1e-9 && (cov.bottom + r).abs() < 0.5,
                "{cov:?}"
            );
            let section = std::f64::consts::PI * (r * r - h * h);
            assert!(
                (cov.cap_area / section - 1.0).abs() < 0.01,
                "{cov:?} vs {section}"
            );
            // left open: the rim is found at the cut
            let o = coverage(&crop_above(&s, h, false));
            assert_eq!(o.ends, Top::OpenRim, "h {h}");
            assert!((o.top - h).abs() < 1e-9);
        }
        // the whole ball ends where its surface closes, not at a cut
        let whole = coverage(&s);
        assert_eq!(whole.ends, Top::Closed, "{whole:?}");
        assert!((whole.top - r).abs() < 1e-9);
    }

    /// A fused surface's cap with a stray voxel above it (the simulated capture's leg cut at
    /// 250 mm: 2 mm² a millimetre above a 560 mm² top) is still a cap, at its own height.
    #[test]
    fn a_spur_above_a_cap_leaves_it_a_cap() {
        let s = Mesh::icosphere([0.0; 3], 50.0, 4);
        let h = 15.0;
        let mut c = crop_above(&s, h, true);
        let clean = coverage(&c);
        // a small closed tetrahedron floating 0.3–1.5 mm above the cap
        tetrahedron(&mut c, 1.5, [0.3, 0.3], h + 0.3, h + 1.5);
        let spur = coverage(&c);
        assert_eq!(spur.ends, Top::Cap, "{spur:?}");
        assert_eq!(spur.top, clean.top);
        assert!(
            (spur.cap_area - clean.cap_area).abs() < 1e-9,
            "{spur:?} vs {clean:?}"
        );
        // a low terraced dome over it (a fusion's voxels over a cut no camera saw: discs
        // 1 mm apart, each 8 mm narrower, a 90 mm² stray blob on the highest) leaves the
        // cap a cap, at its highest terrace
        let mut terraced = c.clone();
        for k in 1..=4 {
            disc(&mut terraced, 40.0 - 8.0 * k as f64, h + k as f64);
        }
        tetrahedron(&mut terraced, 7.0, [1.0, 1.0], h + 4.3, h + 9.0);
        let t = coverage(&terraced);
        assert_eq!(t.ends, Top::Cap, "{t:?}");
        assert!((t.top - (h + 4.0)).abs() < 1e-9, "{t:?}");
        // a tall rounded end over it (a cone 40 mm high) is surface: closed
        let mut tall = c.clone();
        let b = tall.vertices.len() as u32;
        let n = 48u32;
        for k in 0..n {
            let a = std::f64::consts::TAU * k as f64 / n as f64;
            tall.vertices
                .push([40.0 * a.cos(), 40.0 * a.sin(), h + 0.3]);
        }
        tall.vertices.push([0.0, 0.0, h + 40.0]);
        tall.vertices.push([0.0, 0.0, h + 0.3]);
        for k in 0..n {
            let j = (k + 1) % n;
            tall.triangles.push([b + k, b + j, b + n]);
            tall.triangles.push([b + j, b + k, b + n + 1]);
        }
        let t = coverage(&tall);
        assert_eq!(t.ends, Top::Closed, "{t:?}");
    }

    /// A flat disc of radius `r` at height `z` facing up (its underside 0.01 mm below,
    /// facing down).
    /// A closed tetrahedron: a right triangle of legs `leg` at height `z`, its apex at
    /// `apex` (x, y) and height `top`.
    fn tetrahedron(m: &mut Mesh, leg: f64, apex: [f64; 2], z: f64, top: f64) {
        let b = m.vertices.len() as u32;
        m.vertices.extend([
            [0.0, 0.0, z],
            [leg, 0.0, z],
            [0.0, leg, z],
            [apex[0], apex[1], top],
        ]);
        m.triangles
            .extend([[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]].map(|t| t.map(|i| b + i)));
    }

    fn disc(m: &mut Mesh, r: f64, z: f64) {
        let b = m.vertices.len() as u32;
        let n = 48u32;
        for k in 0..n {
            let a = std::f64::consts::TAU * k as f64 / n as f64;
            m.vertices.push([r * a.cos(), r * a.sin(), z]);
        }
        m.vertices.push([0.0, 0.0, z]);
        m.vertices.push([0.0, 0.0, z - 0.01]);
        for k in 0..n {
            let j = (k + 1) % n;
            m.triangles.push([b + k, b + j, b + n]);
            m.triangles.push([b + j, b + k, b + n + 1]);
        }
    }

    /// The analytic phantom's leg, cut as foot and leg scanners cut: a cap at the cut,
    /// nothing above it, the sole where it was.
    #[test]
    fn the_phantom_cut_as_scanners_cut_it() {
        let ph = crate::phantom::analytic(10.0);
        let leg = Mesh::from(&ph.skin);
        let whole = coverage(&leg);
        for h in [100.0, 150.0, 250.0] {
            let c = crop_above(&leg, whole.bottom + h, true);
            assert!(crate::geometry::is_closed_manifold(&c.triangles), "{h}");
            let cov = coverage(&c);
            assert_eq!(cov.ends, Top::Cap, "{h}: {cov:?}");
            assert!((cov.top - whole.bottom - h).abs() < 1e-9, "{h}: {cov:?}");
            assert_eq!(cov.bottom, whole.bottom);
            assert!(cov.cap_area > 1000.0, "{h}: a limb's section, {cov:?}");
        }
    }
}
