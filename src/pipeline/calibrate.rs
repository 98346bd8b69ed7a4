//! `run calibrate`: each station with calibration captures, from their decodes: camera,
//! projector and world frame (`/rig/stations/S`), one job per station.

use super::params::{Key, Kind, Spec};
use super::{select, Ctx, Invocation, Job, Stage};
use crate::archive::Archive;
use crate::calibrate::reference::ReferenceObject;
use crate::calibrate::{self, CalibrateParams, CalibrationView, Reference, StationCalibration};
use crate::capture::{Axis, Capture};
use crate::error::{Error, Result};
use crate::rig::CodedAxes;
use serde::{Deserialize, Serialize};
use std::path::Path;

pub struct Calibrate;

/// What `run calibrate` takes besides its parameters.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Options {
    /// `chessboard:COLSxROWS:SQUARE_MM`, or a JSON file of boards; none: the reference the
    /// captures name.
    #[serde(default)]
    pub reference: Option<String>,
    /// `WIDTHxHEIGHT`, when the capture layout does not give both.
    #[serde(default)]
    pub projector_size: Option<String>,
}

enum Ref {
    Board(Reference),
    Object(ReferenceObject),
}

/// A station's calibration views and what it is calibrated against.
pub struct Input {
    views: Vec<CalibrationView>,
    stage_positions: Vec<String>,
    projector_size: (u32, u32),
    coded: CodedAxes,
    reference: Ref,
}

const TERMS: &[(&str, &str)] = &[
    ("none", "None"),
    ("k1", "K1"),
    ("k1k2", "K1K2"),
    ("k1k2p1p2", "K1K2P1P2"),
    ("full", "Full"),
];

impl Stage for Calibrate {
    const NAME: &'static str = "calibrate";
    type Options = Options;
    type Params = CalibrateParams;
    type Input = Input;
    type Work = StationCalibration;
    const SPEC: Spec = &[
        Key::new(
            "camera_distortion",
            Kind::Choice(TERMS),
            "the camera's distortion terms estimated",
        ),
        Key::new(
            "projector_distortion",
            Kind::Choice(TERMS),
            "the projector's (tangential terms need a row code)",
        ),
        Key::new(
            "window",
            Kind::Int { min: 3, max: 200 },
            "half-size of the decoded window fitted around each corner (px)",
        ),
        Key::new(
            "corner_window",
            Kind::Int { min: 2, max: 30 },
            "half-size of the corners' sub-pixel window (px)",
        )
        .at("corners.window"),
        Key::new(
            "corner_sigma",
            Kind::Num {
                min: 0.3,
                open: true,
            },
            "scale of the corners' saddle response (px)",
        )
        .at("corners.sigma"),
    ];

    fn jobs(a: &Archive, inv: &Invocation, o: &Options) -> Result<Vec<Job>> {
        // a bad reference is refused before anything is read
        given_reference(o)?;
        let pairs: Vec<(String, String)> = select(a, "captures", inv)
            .into_iter()
            .filter(|(s, p)| a.is_calibration_capture(s, p))
            .collect();
        if pairs.is_empty() {
            return Err(Error::MissingInput {
                file: a.path().to_path_buf(),
                msg: "no calibration captures under /captures".into(),
            });
        }
        let mut stations: Vec<String> = pairs.iter().map(|p| p.0.clone()).collect();
        stations.dedup();
        stations
            .into_iter()
            .map(|s| {
                let mut job = Job {
                    output: format!("rig/stations/{s}"),
                    station: Some(s.clone()),
                    ..Default::default()
                };
                for (_, p) in pairs.iter().filter(|x| x.0 == s) {
                    if !a.exists(&format!("decode/{s}/{p}")) {
                        return Err(Error::MissingInput {
                            file: a.path().to_path_buf(),
                            msg: format!(
                                "/decode/{s}/{p} does not exist: run decode before calibrate"
                            ),
                        });
                    }
                    job.inputs
                        .extend(a.datasets_of(&format!("captures/{s}/{p}")));
                    job.inputs.extend(a.datasets_of(&format!("decode/{s}/{p}")));
                    job.pairs.push((s.clone(), p.clone()));
                }
                Ok(job)
            })
            .collect()
    }

    fn read(a: &Archive, job: &Job, o: &Options, _: &CalibrateParams) -> Result<Input> {
        let s = job.station.as_deref().unwrap_or("");
        let mut views = Vec::new();
        let mut stage_positions = Vec::new();
        let mut stored: Option<String> = None;
        let mut size: (Option<u32>, Option<u32>) = (None, None);
        let mut coded = CodedAxes {
            column: false,
            row: false,
        };
        for (_, p) in &job.pairs {
            let cap = a.read_capture(s, p)?;
            let dec = a.read_decoded(s, p)?;
            let white = white_frame(&cap).map_err(|m| a.err(format!("/captures/{s}/{p}"), m))?;
            for al in &cap.layout.axes {
                match al.axis {
                    Axis::Column => {
                        coded.column = true;
                        size.0 = Some(al.resolution);
                    }
                    Axis::Row => {
                        coded.row = true;
                        size.1 = Some(al.resolution);
                    }
                }
            }
            stage_positions.push(a.stage_position_of(s, p));
            if stored.is_none() {
                stored = a.reference_of(s, p);
            }
            views.push(CalibrationView {
                name: format!("/captures/{s}/{p}"),
                white,
                codes: calibrate::projector_codes(&dec, &cap.layout),
            });
        }
        let given = o
            .projector_size
            .as_deref()
            .map(super::import::parse_size)
            .transpose()?;
        let existing = a
            .read_station(s)
            .ok()
            .map(|st| (st.projector.lens.width, st.projector.lens.height));
        let projector_size = match (given, size, existing) {
            (Some(g), _, _) => g,
            (None, (Some(w), Some(h)), _) => (w, h),
            (None, (Some(w), None), Some((_, h))) => (w, h),
            _ => {
                return Err(Error::Param(format!(
                    "station {s}: the capture layout does not give the projector's height; pass --projector-size WIDTHxHEIGHT"
                )))
            }
        };
        let reference = match (given_reference(o)?, stored) {
            (Some(r), _) => r,
            (None, Some(json)) => {
                let bad = |m: String| a.err(format!("/captures/{s}"), m);
                let o: ReferenceObject = serde_json::from_str(&json)
                    .map_err(|e| bad(format!("the stored reference is not valid: {e}")))?;
                o.check().map_err(bad)?;
                Ref::Object(o)
            }
            (None, None) => {
                return Err(Error::Param(format!(
                    "station {s}: no --reference given and its calibration captures name none \
                     (e.g. --reference chessboard:9x7:75)"
                )))
            }
        };
        Ok(Input {
            views,
            stage_positions,
            projector_size,
            coded,
            reference,
        })
    }

    fn compute(i: Input, _: &Options, p: &CalibrateParams, cx: &Ctx) -> Result<StationCalibration> {
        let s = cx.job.station.as_deref().unwrap_or("");
        let cal = match &i.reference {
            Ref::Board(b) => {
                calibrate::calibrate_station(s, &i.views, b, i.projector_size, i.coded, p)?
            }
            Ref::Object(o) => calibrate::rig::calibrate_stage_station(
                s,
                &i.views,
                &i.stage_positions,
                o,
                i.projector_size,
                i.coded,
                p,
            )?,
        };
        cx.bar.inc(1);
        Ok(cal)
    }

    fn write(
        a: &Archive,
        _: &Job,
        _: &Options,
        p: &CalibrateParams,
        cal: &StationCalibration,
    ) -> Result<serde_json::Value> {
        a.write_station(&cal.station, Some("rangebody run calibrate"))?;
        Ok(serde_json::json!({"parameters": p, "result": cal.report}))
    }

    fn summary(_: &Job, _: &Options, _: &CalibrateParams, cal: &StationCalibration) -> String {
        let r = &cal.report;
        format!(
            "calibrated station {} from {} views of {}: camera rms {:.3} px, projector rms {:.3} px",
            cal.station.name,
            r["views"].as_array().map_or(0, |v| v.len()),
            r["reference"].as_str().unwrap_or("the reference"),
            r["camera_rms_px"].as_f64().unwrap_or(f64::NAN),
            r["projector_rms_px"].as_f64().unwrap_or(f64::NAN),
        )
    }
}

/// The reference `--reference` names: a chessboard, or a JSON file of boards.
fn given_reference(o: &Options) -> Result<Option<Ref>> {
    Ok(match o.reference.as_deref() {
        Some(r) if r.starts_with("chessboard:") || !r.contains('.') => {
            Some(Ref::Board(Reference::parse(r)?))
        }
        Some(r) => Some(Ref::Object(ReferenceObject::read(Path::new(r))?)),
        None => None,
    })
}

/// The white frame of a capture as a grey image.
fn white_frame(cap: &Capture) -> std::result::Result<crate::calibrate::corners::Gray, String> {
    let k = cap
        .layout
        .white
        .ok_or("the layout has no white frame: corner detection needs one")?;
    let [_, h, w] = cap.frames.shape();
    let data: Vec<f32> = match &cap.frames {
        crate::capture::Frames::U8(f) => f
            .index_axis(ndarray::Axis(0), k)
            .iter()
            .map(|&v| v as f32)
            .collect(),
        crate::capture::Frames::U16(f) => f
            .index_axis(ndarray::Axis(0), k)
            .iter()
            .map(|&v| v as f32 / 257.0)
            .collect(),
    };
    Ok(crate::calibrate::corners::Gray::new(w, h, data))
}
