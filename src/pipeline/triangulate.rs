//! `run triangulate`: each selected decode into a range image (`/range/S/P`) with its
//! station posed at the capture's stage position.

use super::params::{Key, Kind, Spec};
use super::{select, Ctx, Invocation, Job, NoOptions, Stage};
use crate::archive::Archive;
use crate::capture::FrameLayout;
use crate::decode::Decoded;
use crate::error::{Error, Result};
use crate::range::{self, RangeImage, TriangulateParams};
use crate::rig::Station;

pub struct Triangulate;

impl Stage for Triangulate {
    const NAME: &'static str = "triangulate";
    const SPEC: Spec = &[
        Key::new(
            "axis",
            Kind::Choice(&[
                ("auto", "auto"),
                ("column", "column"),
                ("row", "row"),
                ("both", "both"),
            ]),
            "the decoded axes used (auto: the one across the baseline)",
        ),
        Key::new(
            "min_depth",
            Kind::Num {
                min: 0.0,
                open: false,
            },
            "points nearer the camera are rejected (mm)",
        ),
        Key::new(
            "max_depth",
            Kind::Num {
                min: 0.0,
                open: false,
            },
            "points farther are rejected (mm)",
        ),
        Key::new(
            "normal_step",
            Kind::Int { min: 0, max: 64 },
            "normals from differences this many pixels apart (0: none)",
        ),
        Key::new(
            "normal_max_edge",
            Kind::Num {
                min: 0.0,
                open: false,
            },
            "a longer difference (mm per pixel of step) gives no normal",
        ),
    ];
    const IN_COMMIT: bool = true;
    type Options = NoOptions;
    type Params = TriangulateParams;
    type Input = (Station, FrameLayout, Decoded);
    type Work = RangeImage;

    fn jobs(a: &Archive, inv: &Invocation, _: &NoOptions) -> Result<Vec<Job>> {
        let pairs = select(a, "decode", inv);
        let missing = select(a, "captures", inv)
            .into_iter()
            .find(|c| !pairs.contains(c));
        if let Some((s, p)) = missing {
            return Err(Error::MissingInput {
                file: a.path().to_path_buf(),
                msg: format!("/decode/{s}/{p} does not exist: run decode before triangulate"),
            });
        }
        if pairs.is_empty() {
            return Err(Error::MissingInput {
                file: a.path().to_path_buf(),
                msg: "nothing decoded under /decode: run decode before triangulate".into(),
            });
        }
        Ok(pairs
            .iter()
            .map(|(s, p)| {
                let mut inputs = a.datasets_of(&format!("decode/{s}/{p}"));
                inputs.extend(a.datasets_of(&format!("rig/stations/{s}")));
                Job::capture("range", s, p, inputs)
            })
            .collect())
    }

    fn read(a: &Archive, job: &Job, _: &NoOptions, _: &TriangulateParams) -> Result<Self::Input> {
        let (s, p) = job.pair();
        let station = a.read_station(s)?.at_position(&a.stage_position_of(s, p));
        Ok((station, a.read_layout(s, p)?, a.read_decoded(s, p)?))
    }

    fn compute(
        i: Self::Input,
        _: &NoOptions,
        p: &TriangulateParams,
        cx: &Ctx,
    ) -> Result<RangeImage> {
        let (s, pos) = cx.job.pair();
        let (station, layout, d) = i;
        let r = range::triangulate(&station, &layout, &d, p)
            .map_err(cx.fail_at(format!("/decode/{s}/{pos}")));
        cx.bar.inc(1);
        r
    }

    fn write(
        a: &Archive,
        job: &Job,
        _: &NoOptions,
        p: &TriangulateParams,
        r: &RangeImage,
    ) -> Result<serde_json::Value> {
        let (s, pos) = job.pair();
        a.write_range(s, pos, r, p)?;
        Ok(serde_json::to_value(p).expect("json"))
    }

    fn summary(job: &Job, _: &NoOptions, _: &TriangulateParams, r: &RangeImage) -> String {
        let (s, p) = job.pair();
        format!(
            "triangulated /decode/{s}/{p} ({}): {} points",
            r.axes_used
                .iter()
                .map(|a| a.name())
                .collect::<Vec<_>>()
                .join("+"),
            r.count_valid()
        )
    }
}
