//! Soft-tissue thickness priors: how far inside the skin each region keeps its bones.
//!
//! Typical unloaded thicknesses between bone and skin, as the plantar-tissue literature
//! reports them (heel pad under the calcaneus on lateral radiographs and ultrasound; the
//! pads under the metatarsal heads by ultrasound): heel pad 14–26 mm; under the 1st
//! metatarsal head about 8.5 mm, under the 2nd about 15 mm, under the 5th about 5.5 mm;
//! the dorsum and the malleoli 2–5 mm. See docs/pipeline.md ("Tissue priors") for the
//! sources and for the Visible Human phantom's own values at these places.
//!
//! The fit's minimum for a region ([`Priors`]) is the low end of a range where the
//! literature gives a range (heel 14, dorsum and malleoli 2), and 70 % of the typical
//! value where it gives one value (MTH1 6.0, MTH2 10.5, MTH5 3.9; MTH3 and MTH4 between
//! MTH2 and MTH5): thickness varies by about that much between healthy adults.

use crate::geometry::vec3::{dot, sub};

/// The minimum tissue per region (mm).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Priors {
    pub heel: f64,
    /// Under the metatarsal heads, 1st to 5th.
    pub mth: [f64; 5],
    pub dorsum: f64,
}

impl Default for Priors {
    fn default() -> Self {
        Priors {
            heel: 14.0,
            mth: [6.0, 10.5, 8.3, 6.1, 3.9],
            dorsum: 2.0,
        }
    }
}

/// Where the regions are on a fitted foot: the floor, the foot's axis, the heel's
/// position along it, the MTP joints.
#[derive(Debug, Clone, PartialEq)]
pub struct Regions {
    pub priors: Priors,
    pub floor: f64,
    pub fwd: [f64; 3],
    /// Heel and toe tip along `fwd` (mm).
    pub heel: f64,
    pub toe: f64,
    /// MTP1…MTP5 centres, where fitted.
    pub mtp: [Option<[f64; 3]>; 5],
}

/// Which plantar prior a template bone carries.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Prior {
    Heel,
    /// Under metatarsal head k (0 = the big toe's).
    Head(usize),
}

fn prior_of(bone: &str) -> Option<Prior> {
    if bone == "foot" {
        return Some(Prior::Heel);
    }
    let k = bone.strip_prefix("toe")?.strip_suffix("_rear")?;
    let k: usize = k.parse().ok()?;
    (1..=5).contains(&k).then(|| Prior::Head(k - 1))
}

/// A skin point counts as sole within this height of the floor (mm).
const SOLE_BAND: f64 = 15.0;
/// A sole point is under a metatarsal head within this horizontal distance of its MTP
/// joint's centre (mm).
const HEAD_REACH: f64 = 12.0;
/// The bone-to-skin direction counts as down where its downward share (the cosine from
/// straight down) is at least this.
const DOWN: f64 = 0.6;
/// Beyond each of those edges a pad's prior fades linearly to the general minimum, over
/// 5 mm of height, 3 mm of reach and 0.2 of the cosine, so that the minimum is continuous:
/// a step from 2 to 3.9 mm at an edge made the fit's samples of a bone (8 per section gap)
/// and a finer check of it (40 × 64) disagree by the whole step where a metatarsal head's
/// side met the edges (the length=1.1 crop 100 simulated foot: toe5_rear 0.53 mm short of
/// a 3.9 mm prior held at 2 mm a sample away). Inside the edges the prior is as before.
const FADE: (f64, f64, f64) = (5.0, 3.0, 0.2);

/// 1 at or below `edge`, falling linearly to 0 at `edge + fade`.
fn fade(x: f64, edge: f64, fade: f64) -> f64 {
    (1.0 - (x - edge) / fade).clamp(0.0, 1.0)
}

impl Regions {
    /// The regions of a foot with landmarks `lm` and MTP1…MTP5 centres `mtp`, under the
    /// default priors.
    pub fn new(lm: &super::register::FootLandmarks, mtp: [Option<[f64; 3]>; 5]) -> Regions {
        Regions {
            priors: Priors::default(),
            floor: lm.floor,
            fwd: lm.fwd,
            heel: dot(lm.heel, lm.fwd),
            toe: dot(lm.toe, lm.fwd),
            mtp,
        }
    }

    /// The largest minimum bone `bone` can be held to ([`Regions::minimum`]).
    pub fn most_for(&self, bone: &str, base: f64) -> f64 {
        let p = &self.priors;
        let own = match prior_of(bone) {
            Some(Prior::Heel) => p.heel,
            Some(Prior::Head(k)) => p.mth[k],
            None => 0.0,
        };
        base.max(p.dorsum).max(own)
    }

    /// The minimum tissue between bone `bone`'s surface point `b` and its nearest skin
    /// point `q`; `base` (the fit's `min_fat`) where no prior is larger. The heel pad's
    /// prior holds for the tarsal block (`foot`: the calcaneus), each metatarsal head's for
    /// its ray's metatarsal (`toek_rear`), only: the pads are under those bones, and the
    /// toes' phalanges beside and before the heads have thin tissue under them.
    pub fn minimum(&self, bone: &str, b: [f64; 3], q: [f64; 3], base: f64) -> f64 {
        let general = base.max(self.priors.dorsum);
        let Some(prior) = prior_of(bone) else {
            return general;
        };
        let d = sub(q, b);
        let len = dot(d, d).sqrt().max(1e-9);
        // how much the skin point is sole below the bone: 1 within the band and down
        let under = fade(q[2] - self.floor, SOLE_BAND, FADE.0) * fade(d[2] / len, -DOWN, FADE.2);
        if !(under > 0.0) {
            return general;
        }
        let x = dot(q, self.fwd) - self.heel;
        let heel = x < 0.3 * (self.toe - self.heel);
        let (prior, w) = match prior {
            Prior::Heel if heel => (self.priors.heel, under),
            Prior::Head(k) if !heel => match self.mtp[k] {
                Some(m) => {
                    let reach = ((q[0] - m[0]).powi(2) + (q[1] - m[1]).powi(2)).sqrt();
                    (self.priors.mth[k], under * fade(reach, HEAD_REACH, FADE.1))
                }
                None => return general,
            },
            _ => return general,
        };
        let full = base.max(prior);
        general + w * (full - general).max(0.0)
    }
}

/// Tissue thickness at the priors' places (mm), for a report beside the ranges: the heel
/// pad (straight down from the lowest bone point in the rear 30 % of the foot), under each
/// metatarsal head (straight down from the lowest bone point within 12 mm, horizontally,
/// of its MTP joint's centre), the dorsum (straight up from the highest bone point within
/// 10 mm of the foot's axis halfway from heel to toe) and the two malleoli (sideways from
/// the bone points farthest either side of the ankle, within 15 mm of its height).
///
/// `bones`: bone surface points; `mtp`: MTP1…MTP5; `ankle`; `fwd`, `heel`, `toe` as in
/// [`Regions`]. Places with no bone points are left out.
pub fn at_landmarks(
    skin: &super::SkinQuery,
    bones: &[[f64; 3]],
    ankle: Option<[f64; 3]>,
    mtp: &[Option<[f64; 3]>; 5],
    fwd: [f64; 3],
    heel: f64,
    toe: f64,
) -> Vec<(String, f64)> {
    let mut out = Vec::new();
    let ray = |o: [f64; 3], d: [f64; 3]| skin.ray(o, d, 200.0);
    let lowest = |f: &dyn Fn(&[f64; 3]) -> bool| {
        bones
            .iter()
            .filter(|p| f(p))
            .min_by(|a, b| a[2].total_cmp(&b[2]))
            .copied()
    };
    let along = |p: &[f64; 3]| dot(*p, fwd) - heel;
    let len = toe - heel;
    if let Some(b) = lowest(&|p| along(p) < 0.3 * len) {
        if let Some(t) = ray(b, [0.0, 0.0, -1.0]) {
            out.push(("heel pad".to_string(), t));
        }
    }
    for (k, m) in mtp.iter().enumerate() {
        let Some(m) = m else { continue };
        let near = |p: &[f64; 3]| ((p[0] - m[0]).powi(2) + (p[1] - m[1]).powi(2)).sqrt() < 12.0;
        if let Some(b) = lowest(&near) {
            if let Some(t) = ray(b, [0.0, 0.0, -1.0]) {
                out.push((format!("MTH{}", k + 1), t));
            }
        }
    }
    // the foot's axis line through the MTP joints' mean
    let have: Vec<[f64; 3]> = mtp.iter().flatten().copied().collect();
    if !have.is_empty() {
        let c = [0, 1, 2].map(|k| have.iter().map(|p| p[k]).sum::<f64>() / have.len() as f64);
        let side = [-fwd[1], fwd[0], 0.0];
        let off = |p: &[f64; 3]| dot(sub(*p, c), side).abs();
        if let Some(b) = bones
            .iter()
            .filter(|p| (along(p) - 0.5 * len).abs() < 10.0 && off(p) < 10.0)
            .max_by(|a, b| a[2].total_cmp(&b[2]))
        {
            if let Some(t) = ray(*b, [0.0, 0.0, 1.0]) {
                out.push(("dorsum".to_string(), t));
            }
        }
        if let Some(a) = ankle {
            for (name, s) in [
                ("malleolus (one side)", 1.0),
                ("malleolus (other side)", -1.0),
            ] {
                let dir = side.map(|v| v * s);
                if let Some(b) = bones
                    .iter()
                    .filter(|p| (p[2] - a[2]).abs() < 15.0 && (along(p) - along(&a)).abs() < 15.0)
                    .max_by(|x, y| dot(**x, dir).total_cmp(&dot(**y, dir)))
                {
                    if let Some(t) = ray(*b, dir) {
                        out.push((name.to_string(), t));
                    }
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn regions() -> Regions {
        Regions {
            priors: Priors::default(),
            floor: 0.0,
            fwd: [1.0, 0.0, 0.0],
            heel: 0.0,
            toe: 250.0,
            mtp: [None, None, None, None, Some([170.0, -30.0, 20.0])],
        }
    }

    #[test]
    fn a_pad_holds_its_prior_inside_its_edges_and_fades_beyond_them() {
        let r = regions();
        let m = |b: [f64; 3], q: [f64; 3]| r.minimum("toe5_rear", b, q, 1.0);
        // straight under the fifth head: the prior; on the dorsum, beside the head, above
        // the sole band, or under another ray: the general 2 mm
        assert_eq!(m([170.0, -30.0, 12.0], [170.0, -30.0, 1.0]), 3.9);
        assert_eq!(m([170.0, -30.0, 25.0], [170.0, -30.0, 30.0]), 2.0);
        assert_eq!(m([170.0, -50.0, 12.0], [170.0, -50.0, 1.0]), 2.0);
        assert_eq!(m([170.0, -30.0, 30.0], [170.0, -30.0, 21.0]), 2.0);
        assert_eq!(
            r.minimum("toe2_rear", [170.0, -30.0, 12.0], [170.0, -30.0, 1.0], 1.0),
            2.0
        );
        // along paths crossing each edge (reach, height, the direction's tilt) the minimum
        // changes by no more than its fades' slopes allow between points 0.01 apart: no step
        let paths: [&dyn Fn(f64) -> ([f64; 3], [f64; 3]); 3] = [
            &|t| {
                (
                    [170.0, -30.0 - 20.0 * t, 12.0],
                    [170.0, -30.0 - 20.0 * t, 1.0],
                )
            },
            &|t| {
                (
                    [170.0, -30.0, 10.0 + 15.0 * t],
                    [170.0, -30.0, 10.0 + 15.0 * t - 4.0],
                )
            },
            &|t| {
                let a = 0.5 * std::f64::consts::PI * t;
                (
                    [170.0, -30.0, 12.0],
                    [170.0, -30.0 - 4.0 * a.sin(), 12.0 - 4.0 * a.cos()],
                )
            },
        ];
        for (k, path) in paths.iter().enumerate() {
            let vals: Vec<f64> = (0..=100)
                .map(|i| path(i as f64 / 100.0))
                .map(|(b, q)| m(b, q))
                .collect();
            assert_eq!(vals[0], 3.9, "path {k}");
            assert_eq!(vals[100], 2.0, "path {k}");
            let step = vals
                .windows(2)
                .map(|w| (w[1] - w[0]).abs())
                .fold(0.0, f64::max);
            assert!(step < 0.2, "path {k}: a step of {step:.2} mm");
        }
    }
}
