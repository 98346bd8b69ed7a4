//! `run decode`: each selected capture's Gray codes into space codes (`/decode/S/P`).

use super::params::{Key, Kind, Overrides, Spec};
use super::{select, Ctx, Invocation, Job, NoOptions, Stage};
use crate::archive::Archive;
use crate::capture::Capture;
use crate::decode::{self, DecodeParams, Decoded};
use crate::error::{Error, Result};

pub struct Decode;

impl Stage for Decode {
    const NAME: &'static str = "decode";
    const SPEC: Spec = &[
        Key::new(
            "preset",
            Kind::Choice(&[("default", "default"), ("opencv", "opencv")]),
            "the defaults the other keys change: ours, or OpenCV GrayCodePattern's thresholds (40, 5) without filtering",
        ),
        Key::new("sub_stripe", Kind::Bool, "sub-stripe decoding at the stripe edges"),
        Key::new("stripe_smooth", Kind::Int { min: 0, max: 16 }, "along-stripe averaging half-length (px; 0: off)"),
        Key::new("shadow_threshold", Kind::Num { min: 0.0, open: false }, "a pixel is lit when white − black exceeds it (grey levels)"),
        Key::new("contrast_threshold", Kind::Num { min: 0.0, open: false }, "a bit is reliable when |pattern − inverse| exceeds it (grey levels)"),
        Key::new("max_code_jump", Kind::Real, "spike filter: stripes from the 3×3 median (negative: off)"),
        Key::new("min_support", Kind::Int { min: 0, max: 8 }, "valid neighbours the spike filter needs"),
        Key::new("smooth_radius", Kind::Int { min: 0, max: 8 }, "code smoothing radius (px; 0: off)"),
    ];
    const IN_COMMIT: bool = true;
    type Options = NoOptions;
    type Params = DecodeParams;
    type Input = Capture;
    type Work = Decoded;

    fn jobs(a: &Archive, inv: &Invocation, _: &NoOptions) -> Result<Vec<Job>> {
        let pairs = select(a, "captures", inv);
        if pairs.is_empty() {
            return Err(Error::MissingInput {
                file: a.path().to_path_buf(),
                msg: "no captures to decode under /captures".into(),
            });
        }
        Ok(pairs
            .iter()
            .map(|(s, p)| Job::capture("decode", s, p, a.datasets_of(&format!("captures/{s}/{p}"))))
            .collect())
    }

    /// The defaults for the capture's bit depth (or OpenCV's, `preset=opencv`), changed
    /// by the other keys.
    fn params(a: &Archive, job: &Job, o: &Overrides) -> Result<DecodeParams> {
        let (s, p) = job.pair();
        let depth = a.capture_bit_depth(s, p)?;
        let base = match o.get("preset").and_then(|v| v.as_str()) {
            Some("opencv") => DecodeParams::opencv_for(depth),
            _ => DecodeParams::defaults_for(depth),
        };
        super::params::apply(Self::NAME, Self::SPEC, &base, o)
    }

    fn read(a: &Archive, job: &Job, _: &NoOptions, _: &DecodeParams) -> Result<Capture> {
        let (s, p) = job.pair();
        a.read_capture(s, p)
    }

    fn compute(cap: Capture, _: &NoOptions, p: &DecodeParams, cx: &Ctx) -> Result<Decoded> {
        let (s, pos) = cx.job.pair();
        let d = decode::decode(&cap, p).map_err(cx.fail_at(format!("/captures/{s}/{pos}")));
        cx.bar.inc(1);
        d
    }

    fn write(
        a: &Archive,
        job: &Job,
        _: &NoOptions,
        p: &DecodeParams,
        d: &Decoded,
    ) -> Result<serde_json::Value> {
        let (s, pos) = job.pair();
        a.write_decoded(s, pos, d, p)?;
        Ok(serde_json::to_value(p).expect("json"))
    }

    fn summary(job: &Job, _: &NoOptions, _: &DecodeParams, d: &Decoded) -> String {
        let (s, p) = job.pair();
        let n = d.valid.iter().filter(|&&v| v != 0).count();
        format!(
            "decoded /captures/{s}/{p}: {n} valid pixels ({:.1}%)",
            100.0 * n as f64 / d.valid.len() as f64
        )
    }
}
