//! Smooth non-affine reshapings of a foot, for a family of subjects unlike the template
//! whose truth is carried by the same map.
//!
//! A [`Warp`] acts in the foot's frame ([`FootFrame`]): `x` along the foot from the heel
//! (0) to the longest toe's tip (`len`), `y` towards the medial side (the big toe's)
//! from the line between the 2nd and 3rd MTP joints, `z` up from the floor. With
//! `S(t) = 3t² − 2t³` on `[0, 1]` (0 before, 1 after) and its integral
//! `I(x; a, b) = ∫₋∞ˣ S((s − a)/(b − a)) ds`, the displacement is the sum of
//!
//! - **length** `L`: `Δx = (L − 1)·I(x; 0.2 len, 0.5 len)`: the heel and ankle stay, the
//!   midfoot and forefoot stretch by `L` (`∂x'/∂x = 1 + (L − 1)·S ≥ min(1, L)`);
//! - **width** `W`: `Δy = (W − 1)·y·S((x − 0.3 len)/(0.4 len))`: the forefoot only;
//! - **arch** `A` mm: `Δz = A·exp(−((x − 0.45 len)/(0.15 len))²)·S((y + 0.25 w)/(0.75 w))`
//!   (`w` the half-width at the MTP joints): the medial midfoot column rises, bones and
//!   skin together;
//! - **splay** `θ`: `Δy = tan θ · I(x; x_m − 10, x_m + 10)·y / w` (`x_m` the MTP joints'
//!   mean): the toes fan out ahead of the MTP joints;
//! - **hallux** `α`: the big toe turned laterally by `α·S((x − x₁ + 5)/20)·S((y − y₁₂ + 15)/40)`
//!   about the vertical through MTP1 (`y₁₂` halfway between MTP1 and MTP2): hallux valgus,
//!   the second toe carried partly (a turn that changes over 40 mm across the foot keeps the
//!   map one to one up to 12°).
//!
//! Every term is evaluated at the unwarped point, so the warp is one smooth map; joint
//! axes go through its Jacobian (central differences).

use super::{Joint, Phantom};
use crate::geometry::vec3::{dot, sub, unit};

/// A reshaping (see the module docs). `Warp::default()` is the identity.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Warp {
    /// Midfoot and forefoot length factor.
    pub length: f64,
    /// Forefoot width factor.
    pub width: f64,
    /// Medial arch rise (mm; negative flattens).
    pub arch: f64,
    /// Toe splay (degrees).
    pub splay: f64,
    /// Hallux valgus turn (degrees, lateral positive).
    pub hallux: f64,
}

impl Default for Warp {
    fn default() -> Self {
        Warp {
            length: 1.0,
            width: 1.0,
            arch: 0.0,
            splay: 0.0,
            hallux: 0.0,
        }
    }
}

impl std::str::FromStr for Warp {
    type Err = String;
    /// `length=1.1,width=0.9,arch=5,splay=4,hallux=8` (any subset, any order).
    fn from_str(s: &str) -> Result<Warp, String> {
        let mut w = Warp::default();
        for item in s.split(',').filter(|x| !x.trim().is_empty()) {
            let (k, v) = item.split_once('=').ok_or_else(|| {
                format!("--warp {s}: expected KEY=VALUE items (length, width, arch, splay, hallux)")
            })?;
            let v: f64 = v
                .trim()
                .parse()
                .ok()
                .filter(|x: &f64| x.is_finite())
                .ok_or_else(|| format!("--warp {s}: {k}={v} is not a number"))?;
            let (slot, lo, hi) = match k.trim() {
                "length" => (&mut w.length, 0.7, 1.4),
                "width" => (&mut w.width, 0.7, 1.4),
                "arch" => (&mut w.arch, -6.0, 15.0),
                "splay" => (&mut w.splay, -10.0, 15.0),
                "hallux" => (&mut w.hallux, -12.0, 12.0),
                other => {
                    return Err(format!(
                    "--warp {s}: unknown key {other} (known: length, width, arch, splay, hallux)"
                ))
                }
            };
            if !(lo..=hi).contains(&v) {
                return Err(format!(
                    "--warp {s}: {k}={v} is outside {lo}..{hi}, where the map stays one to one"
                ));
            }
            *slot = v;
        }
        Ok(w)
    }
}

impl std::fmt::Display for Warp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "length={},width={},arch={},splay={},hallux={}",
            self.length, self.width, self.arch, self.splay, self.hallux
        )
    }
}

/// The foot's frame: see the module docs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootFrame {
    /// The heel's rearmost point on the floor (world).
    pub origin: [f64; 3],
    /// Forward (horizontal unit).
    pub fwd: [f64; 3],
    /// Medial (horizontal unit).
    pub med: [f64; 3],
    /// Heel to the foremost toe tip (mm).
    pub len: f64,
    /// The MTP joints' mean `x`, MTP1's `x`, the 2nd/3rd MTP line's `y` (0 by
    /// construction), MTP1–MTP2's midline `y`, the half-width at the MTPs.
    pub x_mtp: f64,
    pub x_mtp1: f64,
    pub y_12: f64,
    pub half_width: f64,
}

impl FootFrame {
    /// The frame of a standing phantom (its ankle, its MTP joints and its skin).
    pub fn of(ph: &Phantom) -> Result<FootFrame, String> {
        let joint = |n: &str| {
            ph.joints
                .iter()
                .find(|j| j.name == n)
                .map(|j| j.centre)
                .ok_or_else(|| format!("warp: the phantom has no {n} joint"))
        };
        let ankle = joint("ankle")?;
        let mtp: Vec<[f64; 3]> = (1..=5)
            .map(|i| joint(&format!("mtp{i}")))
            .collect::<Result<_, _>>()?;
        let mean = |p: &[[f64; 3]]| {
            [0, 1, 2].map(|k| p.iter().map(|q| q[k]).sum::<f64>() / p.len() as f64)
        };
        let c = mean(&mtp);
        let fwd = unit([c[0] - ankle[0], c[1] - ankle[1], 0.0]);
        let mut med = [-fwd[1], fwd[0], 0.0];
        if dot(sub(mtp[0], mtp[4]), med) < 0.0 {
            med = med.map(|v| -v);
        }
        let skin: Vec<[f64; 3]> = ph
            .skin
            .points
            .positions
            .iter()
            .map(|p| p.map(f64::from))
            .collect();
        let along = |p: [f64; 3]| dot(p, fwd);
        let (lo, hi) = skin.iter().fold((f64::MAX, f64::MIN), |(a, b), p| {
            (a.min(along(*p)), b.max(along(*p)))
        });
        let floor = skin.iter().map(|p| p[2]).fold(f64::MAX, f64::min);
        let m23 = mean(&mtp[1..3]);
        // origin: on the 2nd/3rd MTP line through the heel's rearmost level, on the floor
        let side = dot(m23, med);
        let origin = [
            fwd[0] * lo + med[0] * side,
            fwd[1] * lo + med[1] * side,
            floor,
        ];
        let local = |p: [f64; 3]| {
            let d = sub(p, origin);
            (dot(d, fwd), dot(d, med))
        };
        let xs: Vec<(f64, f64)> = mtp.iter().map(|p| local(*p)).collect();
        Ok(FootFrame {
            origin,
            fwd,
            med,
            len: hi - lo,
            x_mtp: xs.iter().map(|x| x.0).sum::<f64>() / 5.0,
            x_mtp1: xs[0].0,
            y_12: 0.5 * (xs[0].1 + xs[1].1),
            half_width: 0.5 * (xs[0].1 - xs[4].1).abs() + 10.0,
        })
    }
}

fn smooth(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// `∫₋∞ˣ S((s − a)/(b − a)) ds`.
fn ramp(x: f64, a: f64, b: f64) -> f64 {
    let w = b - a;
    if x <= a {
        0.0
    } else if x >= b {
        0.5 * w + (x - b)
    } else {
        let t = (x - a) / w;
        w * (t * t * t - 0.5 * t * t * t * t)
    }
}

impl Warp {
    /// The warped position of world point `p`.
    pub fn apply(&self, f: &FootFrame, p: [f64; 3]) -> [f64; 3] {
        let d = sub(p, f.origin);
        let (x, y) = (dot(d, f.fwd), dot(d, f.med));
        let len = f.len;
        let w = f.half_width;
        let mut dx = (self.length - 1.0) * ramp(x, 0.2 * len, 0.5 * len);
        let mut dy = (self.width - 1.0) * y * smooth((x - 0.3 * len) / (0.4 * len));
        let dz = self.arch
            * (-((x - 0.45 * len) / (0.15 * len)).powi(2)).exp()
            * smooth((y + 0.25 * w) / (0.75 * w));
        dy += self.splay.to_radians().tan() * ramp(x, f.x_mtp - 10.0, f.x_mtp + 10.0) * y / w;
        if self.hallux != 0.0 {
            let a = -self.hallux.to_radians()
                * smooth((x - f.x_mtp1 + 5.0) / 20.0)
                * smooth((y - f.y_12 + 15.0) / 40.0);
            // about the vertical through MTP1 (at x_mtp1, on the medial line y₁₂ + 6)
            let (cx, cy) = (f.x_mtp1, f.y_12 + 6.0);
            let (rx, ry) = (x - cx, y - cy);
            dx += rx * (a.cos() - 1.0) - ry * a.sin();
            dy += rx * a.sin() + ry * (a.cos() - 1.0);
        }
        [0, 1, 2].map(|k| p[k] + dx * f.fwd[k] + dy * f.med[k] + if k == 2 { dz } else { 0.0 })
    }

    /// A direction at `p` through the warp's Jacobian (unit).
    pub fn apply_dir(&self, f: &FootFrame, p: [f64; 3], d: [f64; 3]) -> [f64; 3] {
        let h = 0.5;
        let a = self.apply(f, [0, 1, 2].map(|k| p[k] + h * d[k]));
        let b = self.apply(f, [0, 1, 2].map(|k| p[k] - h * d[k]));
        unit(sub(a, b))
    }

    pub fn is_identity(&self) -> bool {
        *self == Warp::default()
    }
}

/// The phantom reshaped: its skin, every part, its joints (axes through the Jacobian) and
/// its landmarks, by one map; then stood on the floor again (lowest skin point at z = 0).
pub fn warp_phantom(ph: &mut Phantom, w: &Warp) -> Result<(), String> {
    let f = FootFrame::of(ph)?;
    let mv = |m: &mut converters::TriMesh| {
        for v in m.points.positions.iter_mut() {
            *v = w.apply(&f, v.map(f64::from)).map(|c| c as f32);
        }
        m.points.normals = None;
    };
    mv(&mut ph.skin);
    for p in ph.parts.iter_mut() {
        mv(&mut p.mesh);
    }
    for j in ph.joints.iter_mut() {
        let c = j.centre;
        *j = Joint {
            name: j.name.clone(),
            centre: w.apply(&f, c),
            axis: w.apply_dir(&f, c, j.axis),
        };
    }
    for (_, p) in ph.landmarks.iter_mut() {
        *p = w.apply(&f, *p);
    }
    let floor = ph
        .skin
        .points
        .positions
        .iter()
        .map(|p| p[2])
        .fold(f32::MAX, f32::min);
    for v in ph
        .parts
        .iter_mut()
        .map(|p| &mut p.mesh)
        .chain(std::iter::once(&mut ph.skin))
        .flat_map(|m| m.points.positions.iter_mut())
    {
        v[2] -= floor;
    }
    for j in ph.joints.iter_mut() {
        j.centre[2] -= floor as f64;
    }
    for (_, p) in ph.landmarks.iter_mut() {
        p[2] -= floor as f64;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> FootFrame {
        FootFrame {
            origin: [0.0; 3],
            fwd: [0.0, 1.0, 0.0],
            med: [-1.0, 0.0, 0.0],
            len: 240.0,
            x_mtp: 170.0,
            x_mtp1: 175.0,
            y_12: 20.0,
            half_width: 45.0,
        }
    }

    #[test]
    fn identity_and_one_to_one() {
        let f = frame();
        let id = Warp::default();
        let w: Warp = "length=1.1,width=0.9,arch=6,splay=5,hallux=8"
            .parse()
            .unwrap();
        let mut rng = 1u64;
        let mut next = || {
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (rng >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..2000 {
            let p = [next() * 120.0 - 60.0, next() * 260.0 - 10.0, next() * 120.0];
            assert_eq!(id.apply(&f, p), p);
            // the Jacobian's determinant stays positive: no fold anywhere in the foot
            let h = 0.01;
            let col = |k: usize| {
                let mut a = p;
                let mut b = p;
                a[k] += h;
                b[k] -= h;
                sub(w.apply(&f, a), w.apply(&f, b)).map(|v| v / (2.0 * h))
            };
            let (c0, c1, c2) = (col(0), col(1), col(2));
            let det = dot(c0, crate::geometry::vec3::cross(c1, c2));
            assert!(det > 0.3, "det {det} at {p:?}");
        }
        // the heel stays, the forefoot lengthens by about 10 % of the stretched part
        assert!((w.apply(&f, [0.0, 0.0, 30.0])[1]).abs() < 1e-9);
        let tip = w.apply(&f, [0.0, 240.0, 10.0]);
        assert!(tip[1] > 250.0 && tip[1] < 262.0, "{tip:?}");
        assert!("length=2".parse::<Warp>().is_err());
        assert!("girth=1".parse::<Warp>().is_err());
        assert_eq!(w.to_string().parse::<Warp>().unwrap(), w);
    }
}
