//! `run fuse`: every selected range image of the subject (not of calibration captures,
//! unless those are all there is) into the extended octree (`/fusion`).

use super::params::{Key, Kind, Spec};
use super::{select, Ctx, Invocation, Job, NoOptions, Stage};
use crate::archive::Archive;
use crate::error::{Error, Result};
use crate::fuse::{FuseParams, Fused, View};
use serde::{Deserialize, Serialize};
use serde_json::Value;

pub struct Fuse;

/// `run fuse`'s parameters: the fusion's, the floor as asked, the empty-pixel level.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Params {
    pub fuse: FuseParams,
    /// `auto` (found in the points' heights), `none`, or a height (mm).
    pub floor: Value,
    /// Pixels whose white and black frames both lie below this (DN) see nothing and carve
    /// their whole line of sight; 0: off.
    pub empty_level: f64,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            fuse: FuseParams::default(),
            floor: "auto".into(),
            empty_level: 3.0,
        }
    }
}

/// The fusion and its closed surface, the range images it fused, the floor removed.
pub struct Work {
    fused: Fused,
    mesh: crate::fuse::SurfaceMesh,
    names: Vec<String>,
    floor: Option<f64>,
}

/// The views, the archive paths they came from, and the floor found or given.
pub struct Input {
    views: Vec<View>,
    names: Vec<String>,
    floor: Option<f64>,
}

impl Stage for Fuse {
    const NAME: &'static str = "fuse";
    const SPEC: Spec = &[
        Key::new(
            "voxel",
            Kind::Num {
                min: 0.0,
                open: true,
            },
            "voxel edge (mm)",
        )
        .at("fuse.voxel")
        .flag("voxel"),
        Key::new(
            "band",
            Kind::Num {
                min: 0.0,
                open: false,
            },
            "half-width of the surface band (voxels)",
        )
        .at("fuse.band"),
        Key::new(
            "floor",
            Kind::NumOr(&["auto", "none"]),
            "the floor under the subject, removed (mm)",
        ),
        Key::new(
            "smooth_iterations",
            Kind::Int { min: 0, max: 1000 },
            "smoothing passes of the surface points",
        )
        .at("fuse.smooth_iterations"),
        Key::new(
            "smooth_weight",
            Kind::Num {
                min: 0.0,
                open: false,
            },
            "weight of a smoothing pass",
        )
        .at("fuse.smooth_weight"),
        Key::new(
            "empty_level",
            Kind::Num {
                min: 0.0,
                open: false,
            },
            "pixels darker than this in white and black see nothing (DN; 0: off)",
        ),
        Key::new(
            "min_occluded",
            Kind::Int { min: 0, max: 64 },
            "stations that must see an uncarved voxel behind their surface",
        )
        .at("fuse.min_occluded"),
    ];
    type Options = NoOptions;
    type Params = Params;
    type Input = Input;
    type Work = Work;

    fn jobs(a: &Archive, inv: &Invocation, _: &NoOptions) -> Result<Vec<Job>> {
        let pairs = pairs(a, inv);
        if pairs.is_empty() {
            return Err(Error::MissingInput {
                file: a.path().to_path_buf(),
                msg: "no range images under /range to fuse".into(),
            });
        }
        let empty_level = super::params::apply::<Params>(
            Self::NAME,
            Self::SPEC,
            &Params::default(),
            &inv.params,
        )?
        .empty_level;
        Ok(vec![Job {
            output: "fusion".into(),
            inputs: inputs(a, &pairs, empty_level),
            pairs,
            ..Default::default()
        }])
    }

    fn read(a: &Archive, job: &Job, _: &NoOptions, p: &Params) -> Result<Input> {
        let (views, names, mut zs) = views(
            a,
            &job.pairs,
            p.empty_level,
            &indicatif::ProgressBar::hidden(),
        )?;
        let floor = match &p.floor {
            Value::Number(z) => z.as_f64(),
            Value::String(s) if s == "auto" => detect_floor(&mut zs),
            _ => None,
        };
        Ok(Input {
            views,
            names,
            floor,
        })
    }

    fn estimate(i: &Input, p: &Params) -> Option<(u64, String)> {
        Some(crate::fuse::estimate(&i.views, &resolved(p, i.floor)))
    }

    fn compute(i: Input, _: &NoOptions, p: &Params, cx: &Ctx) -> Result<Work> {
        let fused = crate::fuse::fuse(&i.views, &resolved(p, i.floor)).map_err(cx.fail())?;
        // the closed surface, once: skin, fit, the exports and the preview read it
        let mesh = crate::fuse::SurfaceMesh::of(&fused);
        cx.bar.inc(1);
        Ok(Work {
            fused,
            mesh,
            names: i.names,
            floor: i.floor,
        })
    }

    fn write(a: &Archive, _: &Job, _: &NoOptions, p: &Params, w: &Work) -> Result<Value> {
        let params = resolved(p, w.floor);
        a.write_fusion(&w.fused, &params, &w.names)?;
        a.write_fusion_mesh(&w.mesh)?;
        Ok(serde_json::to_value(params).expect("json"))
    }

    fn summary(_: &Job, _: &NoOptions, p: &Params, w: &Work) -> String {
        let Work {
            fused,
            mesh,
            names,
            floor,
        } = w;
        let (sparse, dense) = fused.label_bytes();
        format!(
            "fused {} range images at {} mm: {} surface points, {} split and {} coarse blocks ({:.1}% of a dense grid's bytes), a closed surface of {} triangles{}",
            names.len(),
            p.fuse.voxel,
            fused.surface.len(),
            fused.leaves.len(),
            fused.coarse.len(),
            100.0 * sparse as f64 / dense as f64,
            mesh.triangles.len(),
            floor.map_or(String::new(), |f| format!(", floor at z = {f:.1} mm removed"))
        )
    }
}

/// The fusion's parameters with the floor found or given.
fn resolved(p: &Params, floor: Option<f64>) -> FuseParams {
    FuseParams { floor, ..p.fuse }
}

/// The range images fused: those of the subject, or, when there are none, all.
fn pairs(a: &Archive, inv: &Invocation) -> Vec<(String, String)> {
    let all = select(a, "range", inv);
    let subject: Vec<_> = all
        .iter()
        .filter(|(s, p)| !a.is_calibration_capture(s, p))
        .cloned()
        .collect();
    if subject.is_empty() {
        all
    } else {
        subject
    }
}

/// What fusing `pairs` reads: the range images, their stations, the captures' white and
/// black frames (for the empty pixels).
fn inputs(a: &Archive, pairs: &[(String, String)], empty_level: f64) -> Vec<String> {
    let mut ds: Vec<String> = Vec::new();
    for (s, p) in pairs {
        ds.extend(a.datasets_of(&format!("range/{s}/{p}")));
        if a.stations().contains(s) {
            ds.extend(a.datasets_of(&format!("rig/stations/{s}")));
        }
        if empty_level > 0.0 {
            ds.extend(a.datasets_of(&format!("captures/{s}/{p}")));
        }
    }
    ds.sort();
    ds.dedup();
    ds
}

/// The range images `pairs` of an archive as fusion views: their points, their stations
/// posed at the captures' stage positions (none for foreign range data), the pixels whose
/// white and black frames both lie below `empty_level` (DN; 0: none), and the heights of
/// all points (for the floor). Returns the views, their archive paths and the heights.
pub fn views(
    a: &Archive,
    pairs: &[(String, String)],
    empty_level: f64,
    pb: &indicatif::ProgressBar,
) -> Result<(Vec<View>, Vec<String>, Vec<f32>)> {
    let mut views = Vec::new();
    let mut inputs = Vec::new();
    let mut zs: Vec<f32> = Vec::new();
    let mut stations_seen: Vec<String> = Vec::new();
    for (s, p) in pairs {
        let r = a.read_range(s, p)?;
        // foreign range data has no station: its points fuse without carving
        let st = if a.stations().contains(s) {
            Some(a.read_station(s)?.at_position(&a.stage_position_of(s, p)))
        } else {
            None
        };
        let empty = if empty_level > 0.0 && a.exists(&format!("captures/{s}/{p}")) {
            let cap = a.read_capture(s, p)?;
            let (wi, bi) = (cap.layout.white, cap.layout.black);
            match (wi, bi, &cap.frames) {
                (Some(wi), Some(bi), crate::capture::Frames::U8(f)) => {
                    let (wf, bf) = (
                        f.index_axis(ndarray::Axis(0), wi),
                        f.index_axis(ndarray::Axis(0), bi),
                    );
                    Some(ndarray::Zip::from(&wf).and(&bf).map_collect(|&x, &y| {
                        ((x as f64) < empty_level && (y as f64) < empty_level) as u8
                    }))
                }
                (Some(wi), Some(bi), crate::capture::Frames::U16(f)) => {
                    let (wf, bf) = (
                        f.index_axis(ndarray::Axis(0), wi),
                        f.index_axis(ndarray::Axis(0), bi),
                    );
                    let l = empty_level * 257.0;
                    Some(
                        ndarray::Zip::from(&wf)
                            .and(&bf)
                            .map_collect(|&x, &y| ((x as f64) < l && (y as f64) < l) as u8),
                    )
                }
                _ => None,
            }
        } else {
            None
        };
        zs.extend(r.points.outer_iter().flat_map(|row| {
            row.outer_iter()
                .filter_map(|v| v[2].is_finite().then_some(v[2]))
                .collect::<Vec<_>>()
        }));
        let group = stations_seen
            .iter()
            .position(|x| x == s)
            .unwrap_or_else(|| {
                stations_seen.push(s.clone());
                stations_seen.len() - 1
            });
        views.push(View {
            name: format!("/range/{s}/{p}"),
            group,
            camera: st.as_ref().map(|st| {
                let w = st.station_to_world;
                let rt = w.r.transpose();
                (
                    st.camera.clone(),
                    crate::rig::Pose {
                        r: rt,
                        t: -(rt * w.t),
                    },
                )
            }),
            points: r.points,
            empty,
        });
        inputs.push(format!("/range/{s}/{p}"));
        pb.inc(1);
    }
    Ok((views, inputs, zs))
}

/// A floor under the subject: the 1 mm slice among the lowest tenth of the points' heights
/// that holds the most points, if it stands out: at least [`FLOOR_SHARE`] of all the points
/// and [`FLOOR_PEAK`] times the median slice of that tenth. (A floor seen around a foot
/// holds 4–7 % of a capture's points, the 1 mm slices above it about 0.1–0.5 % each; a 5 % share
/// alone, the rule before, missed one foot's floor at 4.96 %.)
pub fn detect_floor(zs: &mut [f32]) -> Option<f64> {
    if zs.len() < 100 {
        return None;
    }
    zs.sort_by(f32::total_cmp);
    let (lo, hi) = (zs[0] as f64, zs[zs.len() - 1] as f64);
    let top = lo + 0.1 * (hi - lo);
    let count = |z: f64| {
        zs.partition_point(|&v| (v as f64) < z + 0.5)
            - zs.partition_point(|&v| (v as f64) < z - 0.5)
    };
    let mut slices = Vec::new();
    let mut z = lo;
    while z <= top {
        slices.push((count(z), z));
        z += 0.5;
    }
    let best = *slices.iter().max_by_key(|s| s.0)?;
    // the median of the disjoint 1 mm slices (every other one)
    let mut each: Vec<usize> = slices.iter().step_by(2).map(|s| s.0).collect();
    each.sort_unstable();
    let median = each[each.len() / 2];
    (best.0 as f64 >= FLOOR_SHARE * zs.len() as f64 && best.0 >= FLOOR_PEAK * median.max(1))
        .then_some(best.1)
}

/// [`detect_floor`]: the share of all points a floor's slice holds at least.
const FLOOR_SHARE: f64 = 0.01;
/// [`detect_floor`]: a floor's slice holds at least this many times the median slice.
const FLOOR_PEAK: usize = 5;

#[cfg(test)]
mod tests {
    use super::detect_floor;

    /// Heights of a capture: `n` subject points spread evenly over 0–250 mm (a leg cut at
    /// 250 mm), and a floor at z = 0 holding `share` of all the points (±0.1 mm).
    fn capture(n: usize, share: f64) -> Vec<f32> {
        let mut z: Vec<f32> = (0..n).map(|i| 250.0 * i as f32 / n as f32).collect();
        let floor = (share / (1.0 - share) * n as f64) as usize;
        z.extend((0..floor).map(|i| 0.2 * (i as f32 / floor as f32) - 0.1));
        z
    }

    #[test]
    fn a_floor_that_stands_out_is_found_at_its_height() {
        for share in [0.0496, 0.02, 0.3] {
            let f = detect_floor(&mut capture(200_000, share));
            assert!(f.is_some_and(|f| f.abs() <= 0.5), "{share}: {f:?}");
        }
    }

    #[test]
    fn no_floor_under_a_subject_without_one() {
        assert_eq!(detect_floor(&mut capture(200_000, 0.0)), None);
        // a slight excess at the bottom (a subject's rounded underside) is not a floor
        let mut z = capture(200_000, 0.0);
        z.extend((0..3000).map(|i| 2.0 * i as f32 / 3000.0));
        assert_eq!(detect_floor(&mut z), None);
    }
}
