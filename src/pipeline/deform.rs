//! `run deform`: the model bent at its joints in steps by the paper's loop, skin and fat
//! relaxed at each (`/poses/NAME`).

use super::params::{Key, Kind, Spec};
use super::{Ctx, Invocation, Job, Stage};
use crate::anatomy::Anatomy;
use crate::archive::Archive;
use crate::deform::{DeformParams, Pose, Step};
use crate::error::{Error, Result};
use crate::geometry::Sweep;
use crate::skin::{SkinNet, SkinParams};
use serde::{Deserialize, Serialize};

pub struct Deform;

/// What `run deform` takes besides its parameters.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Options {
    /// The pose's name (`/poses/NAME`; replaced if it exists).
    pub pose: String,
    /// `JOINT:DEGREES`, flexion positive (`mtp` for all five toe joints).
    pub joints: Vec<String>,
    /// Start from this stored pose's last step instead of the rest shape.
    #[serde(default)]
    pub from: Option<String>,
}

pub struct Input {
    net: SkinNet,
    skin: SkinParams,
    anatomy: Anatomy,
    start: Option<Step>,
}

/// The pose and what the summary reports of it.
pub struct Work {
    pose: Pose,
    names: Vec<String>,
    muscles: Vec<Sweep>,
    seconds: f64,
    iterations: usize,
    converged: bool,
    volume_change: f64,
    inverted: usize,
    contacts: usize,
}

impl Stage for Deform {
    const NAME: &'static str = "deform";
    const SPEC: Spec = &[
        Key::new(
            "steps",
            Kind::Int {
                min: 1,
                max: 100_000,
            },
            "steps from the start to the angles",
        )
        .flag("steps"),
        Key::new(
            "fat_stiffness",
            Kind::Num {
                min: 0.0,
                open: true,
            },
            "fat spring constant (× the skin's)",
        ),
        Key::new(
            "fat_shear",
            Kind::Num {
                min: 0.0,
                open: false,
            },
            "the fat's shear stiffness (× the fat's)",
        ),
        Key::new(
            "blend",
            Kind::Num {
                min: 0.0,
                open: false,
            },
            "width of the band blending two parts' motions (mm)",
        ),
        Key::new(
            "regularisation",
            Kind::Num {
                min: 0.0,
                open: false,
            },
            "the Laplacian regularisation's weight (× the skin's k)",
        ),
        Key::new(
            "tol",
            Kind::Num {
                min: 0.0,
                open: true,
            },
            "tolerance of the last step",
        ),
        Key::new(
            "step_tol",
            Kind::Num {
                min: 0.0,
                open: true,
            },
            "tolerance of the steps before it",
        ),
        Key::new(
            "method",
            Kind::Choice(&[("lbfgs", "lbfgs"), ("relax", "relax")]),
            "the solver: L-BFGS, or the paper's relaxation",
        ),
    ];
    type Options = Options;
    type Params = DeformParams;
    type Input = Input;
    type Work = Work;

    fn jobs(a: &Archive, _: &Invocation, o: &Options) -> Result<Vec<Job>> {
        if o.joints.is_empty() {
            return Err(Error::Param(
                "give at least one --joint JOINT:DEGREES".into(),
            ));
        }
        let mut inputs = a.datasets_under("skin/net");
        inputs.extend(a.datasets_under("anatomy"));
        if let Some(f) = &o.from {
            inputs.extend(a.datasets_under(&format!("poses/{f}")));
        }
        Ok(vec![Job {
            output: format!("poses/{}", o.pose),
            inputs,
            ..Default::default()
        }])
    }

    fn read(a: &Archive, _: &Job, o: &Options, _: &DeformParams) -> Result<Input> {
        let (net, skin) = a.read_skin()?;
        let anatomy = a.read_anatomy()?;
        let start = match &o.from {
            Some(f) => {
                let s = a.read_pose(f)?.last().clone();
                if s.nodes.len() != net.nodes.len() || s.angles.len() != anatomy.joints.len() {
                    return Err(a.err(
                        format!("/poses/{f}"),
                        "made from another skin or anatomy (node or joint count differs)",
                    ));
                }
                Some(s)
            }
            None => None,
        };
        Ok(Input {
            net,
            skin,
            anatomy,
            start,
        })
    }

    fn estimate(i: &Input, p: &DeformParams) -> Option<(u64, String)> {
        // per step its nodes, rotations and forces (≈ 150 B a node); the solver's matrix
        // and factor (≈ 4 KB a node)
        let n = i.net.nodes.len() as f64;
        let bytes = n * (150.0 * (p.steps as f64 + 1.0) + 4096.0);
        Some((
            bytes as u64,
            format!("{} steps of {} nodes", p.steps, i.net.nodes.len()),
        ))
    }

    fn compute(i: Input, o: &Options, p: &DeformParams, cx: &Ctx) -> Result<Work> {
        use rayon::prelude::*;
        let Input {
            net,
            skin,
            anatomy: an,
            start,
        } = i;
        let names: Vec<String> = an.joints.iter().map(|j| j.name.clone()).collect();
        let mut body = crate::deform::Body::new(&net, &skin, &an, p).map_err(cx.fail())?;
        let start = start.unwrap_or_else(|| body.rest_step());
        let target = target_angles(&o.joints, &names, &start.angles)?;
        cx.bar.set_length(p.steps as u64);
        let t0 = std::time::Instant::now();
        let pose = body
            .pose(
                &o.pose,
                o.from.as_deref().unwrap_or(""),
                &start,
                &target,
                |k| cx.bar.set_position(k as u64),
            )
            .map_err(cx.fail())?;
        let seconds = t0.elapsed().as_secs_f64();
        let muscles: Vec<Sweep> = if an.muscle.is_some() {
            pose.steps
                .par_iter()
                .map(|s| crate::deform::posed_calf(&an, s).map_err(cx.fail()))
                .collect::<Result<Vec<_>>>()?
        } else {
            Vec::new()
        };
        let last = pose.last();
        let rest = body.rest_step();
        let v0 = crate::deform::volume(&rest.nodes, &net.faces);
        let v1 = crate::deform::volume(&last.nodes, &net.faces);
        let inverted = crate::deform::inverted_faces(
            &rest.nodes,
            &last.nodes,
            &net.faces,
            &body.node_rotations(last),
        );
        let iterations = pose
            .steps
            .iter()
            .filter_map(|s| s.report.map(|r| r.iterations))
            .sum();
        let converged = pose
            .steps
            .iter()
            .all(|s| s.report.map(|r| r.converged).unwrap_or(true));
        Ok(Work {
            pose,
            names,
            muscles,
            seconds,
            iterations,
            converged,
            volume_change: v1 / v0 - 1.0,
            inverted,
            contacts: body.contacts,
        })
    }

    fn write(
        a: &Archive,
        _: &Job,
        o: &Options,
        p: &DeformParams,
        w: &Work,
    ) -> Result<serde_json::Value> {
        a.write_pose(&w.pose, &w.names, &w.muscles, "/skin/net, /anatomy")?;
        Ok(serde_json::json!({
            "pose": o.pose,
            "joints": o.joints,
            "from": o.from,
            "parameters": p,
        }))
    }

    fn summary(_: &Job, o: &Options, p: &DeformParams, w: &Work) -> String {
        format!(
            "deform {}: {} steps, {} solver iterations in {:.2} s{}; volume {:+.2} %, {} inverted faces, {} skin nodes held out of a bone",
            o.pose,
            p.steps,
            w.iterations,
            w.seconds,
            if w.converged { "" } else { " (some steps NOT converged)" },
            100.0 * w.volume_change,
            w.inverted,
            w.contacts
        )
    }
}

/// The angles `--joint JOINT:DEGREES` ask for (radians; `mtp` names all five toe
/// joints), the others kept from `start`.
fn target_angles(joints: &[String], names: &[String], start: &[f64]) -> Result<Vec<f64>> {
    let mut target = start.to_vec();
    for j in joints {
        let (name, deg) = j.split_once(':').ok_or_else(|| {
            Error::Param(format!(
                "--joint {j}: expected JOINT:DEGREES, e.g. ankle:20"
            ))
        })?;
        let deg: f64 = deg
            .trim()
            .parse()
            .ok()
            .filter(|d: &f64| d.is_finite() && d.abs() <= 90.0)
            .ok_or_else(|| {
                Error::Param(format!("--joint {j}: degrees between −90 and 90 expected"))
            })?;
        let hit: Vec<usize> = names
            .iter()
            .enumerate()
            .filter(|(_, n)| n.as_str() == name || (name == "mtp" && n.starts_with("mtp")))
            .map(|(i, _)| i)
            .collect();
        if hit.is_empty() {
            return Err(Error::Param(format!(
                "--joint {j}: no joint '{name}' in the anatomy (have: {}, mtp)",
                names.join(", ")
            )));
        }
        for i in hit {
            target[i] = deg.to_radians();
        }
    }
    Ok(target)
}
