//! `run fit`: the anatomy template fitted to the skin net and the fused surface: bones,
//! joints, the calf muscle and its groove, fat springs (`/anatomy`).

use super::params::{Key, Kind, Spec};
use super::{Ctx, Invocation, Job, Stage};
use crate::anatomy::{Anatomy, FitParams, SkinQuery, Template};
use crate::archive::Archive;
use crate::error::{Error, Result};
use crate::skin::SkinNet;
use serde::{Deserialize, Serialize};

pub struct Fit;

/// What `run fit` takes besides its parameters.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Options {
    /// `vhf` (shipped, fitted to the Visible Human bones) or a template JSON file.
    pub template: String,
    /// `NAME:x,y,z` landmarks replacing the found ones (`anatomy::Landmarks`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub landmarks: Vec<String>,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            template: "vhf".into(),
            landmarks: Vec::new(),
        }
    }
}

/// `run fit`'s parameters (the fit's, with the calf's two gains by name).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Params {
    pub min_fat: f64,
    pub iterations: usize,
    pub calf_gain_ml: f64,
    pub calf_gain_ap: f64,
    #[serde(default)]
    pub tissue_priors: bool,
}

impl Default for Params {
    fn default() -> Self {
        let f = FitParams::default();
        Params {
            min_fat: f.min_fat,
            iterations: f.iterations,
            calf_gain_ml: f.calf_gain[0],
            calf_gain_ap: f.calf_gain[1],
            tissue_priors: f.tissue_priors,
        }
    }
}

impl Params {
    fn fit(&self) -> FitParams {
        FitParams {
            min_fat: self.min_fat,
            iterations: self.iterations,
            calf_gain: [self.calf_gain_ml, self.calf_gain_ap],
            tissue_priors: self.tissue_priors,
        }
    }
}

pub struct Input {
    net: SkinNet,
    fused: Option<crate::fuse::SurfaceMesh>,
    template: Template,
    landmarks: crate::anatomy::Landmarks,
}

impl Stage for Fit {
    const NAME: &'static str = "fit";
    const SPEC: Spec = &[
        Key::new(
            "min_fat",
            Kind::Num {
                min: 0.0,
                open: false,
            },
            "fat never thinner than this between a bone or the muscle and the skin (mm)",
        ),
        Key::new(
            "iterations",
            Kind::Int {
                min: 1,
                max: 100_000,
            },
            "ICP iterations",
        ),
        Key::new(
            "calf_gain_ml",
            Kind::Real,
            "the calf's medio-lateral swelling per radian of plantar flexion",
        ),
        Key::new(
            "calf_gain_ap",
            Kind::Real,
            "the calf's antero-posterior swelling per radian of plantar flexion",
        ),
        Key::new(
            "tissue_priors",
            Kind::Bool,
            "keep the bones above the sole by the literature's plantar tissue minima (anatomy::tissue; on by default; off: min_fat everywhere)",
        ),
    ];
    type Options = Options;
    type Params = Params;
    type Input = Input;
    type Work = (Anatomy, &'static str);

    fn jobs(a: &Archive, _: &Invocation, _: &Options) -> Result<Vec<Job>> {
        let mut inputs = a.datasets_under("skin/net");
        inputs.extend(a.datasets_under("fusion"));
        Ok(vec![Job {
            output: "anatomy".into(),
            inputs,
            ..Default::default()
        }])
    }

    fn read(a: &Archive, _: &Job, o: &Options, _: &Params) -> Result<Input> {
        let template = Template::load(&o.template).map_err(Error::Param)?;
        let landmarks = crate::anatomy::Landmarks::parse(&o.landmarks).map_err(Error::Param)?;
        let (net, _) = a.read_skin()?;
        // the envelope the bones must stay inside: the fused surface, or, for a skin
        // imported without a fusion (`import mesh --as skin`), the skin's own faces
        let fused = if a.exists("fusion") {
            Some(a.read_fusion_mesh(None)?)
        } else {
            None
        };
        Ok(Input {
            net,
            fused,
            template,
            landmarks,
        })
    }

    fn compute(i: Input, _: &Options, p: &Params, cx: &Ctx) -> Result<Self::Work> {
        // the two BVHs (with their pseudo-normals) built side by side: a fifth of a foot's
        // fit on one core
        let (net, fused) = rayon::join(
            || SkinQuery::new(&i.net.nodes, &i.net.faces),
            || {
                i.fused
                    .as_ref()
                    .map(|m| SkinQuery::from_f32(&m.vertices, &m.triangles))
            },
        );
        let net = net.map_err(cx.fail())?;
        let (envelope, source) = match fused {
            Some(e) => (Some(e.map_err(cx.fail())?), "/skin/net, /fusion"),
            None => (None, "/skin/net"),
        };
        // the bones kept inside the fused surface and the net, or the net alone
        let (envelope, inner) = match &envelope {
            Some(e) => (e, Some(&net)),
            None => (&net, None),
        };
        let an = crate::anatomy::fit_with(
            &i.net.nodes,
            envelope,
            inner,
            &i.template,
            &p.fit(),
            &i.landmarks,
        )
        .map_err(cx.fail())?;
        cx.bar.inc(1);
        Ok((an, source))
    }

    fn write(
        a: &Archive,
        _: &Job,
        o: &Options,
        p: &Params,
        (an, source): &Self::Work,
    ) -> Result<serde_json::Value> {
        a.write_anatomy(an, source)?;
        Ok(serde_json::json!({ "template": o.template, "parameters": p.fit() }))
    }

    fn summary(_: &Job, _: &Options, _: &Params, (an, _): &Self::Work) -> String {
        let mut rest = an.fat.rest.clone();
        rest.sort_by(f64::total_cmp);
        format!(
            "fit template {}: {} bones, {} joints, calf {}, {} fat springs (median {:.1} mm); missing: {}",
            an.template,
            an.bones.len(),
            an.joints.len(),
            if an.muscle.is_some() { "yes" } else { "no" },
            an.fat.rest.len(),
            rest.get(rest.len() / 2).copied().unwrap_or(0.0),
            if an.missing.is_empty() { "nothing".to_string() } else { an.missing.join("; ") }
        )
    }
}
