//! `run measure`: the foot's measurements (docs/measurements.md) on the skin at rest and
//! at every step of the poses asked for (`/measurements/rest`, `/measurements/POSE`).

use super::params::{Key, Kind, Spec};
use super::{Ctx, Invocation, Job, Stage};
use crate::anatomy::Anatomy;
use crate::archive::Archive;
use crate::deform::Pose;
use crate::error::{Error, Result};
use crate::geometry::crop::Mesh;
use crate::measure::{MeasureParams, Table};
use crate::skin::SkinNet;
use serde::{Deserialize, Serialize};

pub struct Measure;

/// What `run measure` takes besides its parameters.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Options {
    /// The stored poses to measure at every step (`/poses/NAME`), besides the rest shape.
    #[serde(default)]
    pub poses: Vec<String>,
}

pub struct Input {
    net: SkinNet,
    anatomy: Option<Anatomy>,
    poses: Vec<Pose>,
}

/// The tables, rest first, and the time they took.
pub struct Work {
    pub tables: Vec<Table>,
    seconds: f64,
}

impl Stage for Measure {
    const NAME: &'static str = "measure";
    const SPEC: Spec = &[
        Key::new(
            "foot_band",
            Kind::Num {
                min: 0.0,
                open: true,
            },
            "only the skin this high above the floor is the foot's outline: heel, toes, ball (mm)",
        ),
        Key::new(
            "volume_height",
            Kind::Num {
                min: 0.0,
                open: true,
            },
            "the volume is the skin's below this height above the floor (mm)",
        ),
    ];
    type Options = Options;
    type Params = MeasureParams;
    type Input = Input;
    type Work = Work;

    fn jobs(a: &Archive, _: &Invocation, o: &Options) -> Result<Vec<Job>> {
        if o.poses.iter().any(|n| n == "rest") {
            return Err(Error::Param(
                "--pose rest: `rest` names the rest shape's table; rename the pose".into(),
            ));
        }
        let mut inputs = a.datasets_under("skin/net");
        inputs.extend(a.datasets_under("anatomy"));
        for p in &o.poses {
            inputs.extend(a.datasets_under(&format!("poses/{p}")));
        }
        Ok(vec![Job {
            output: "measurements".into(),
            inputs,
            ..Default::default()
        }])
    }

    fn read(a: &Archive, _: &Job, o: &Options, _: &MeasureParams) -> Result<Input> {
        let (net, _) = a.read_skin()?;
        let anatomy = if a.exists("anatomy") {
            Some(a.read_anatomy()?)
        } else {
            None
        };
        let mut poses = Vec::new();
        for name in &o.poses {
            let Some(an) = &anatomy else {
                return Err(a.err(
                    format!("/poses/{name}"),
                    "no /anatomy to pose the joints with (run fit)",
                ));
            };
            let p = a.read_pose(name)?;
            if p.last().nodes.len() != net.nodes.len()
                || p.steps.iter().any(|s| s.bones.len() != an.bones.len())
            {
                return Err(a.err(
                    format!("/poses/{name}"),
                    "made from another skin or anatomy (node or bone count differs)",
                ));
            }
            poses.push(p);
        }
        Ok(Input {
            net,
            anatomy,
            poses,
        })
    }

    fn compute(i: Input, _: &Options, p: &MeasureParams, cx: &Ctx) -> Result<Work> {
        let t0 = std::time::Instant::now();
        let mesh = Mesh {
            vertices: i.net.nodes.clone(),
            triangles: i.net.faces.clone(),
        };
        let rest =
            crate::measure::rest(&mesh, i.anatomy.as_ref(), p).map_err(cx.fail_at("/skin/net"))?;
        crate::measure::toes_seen(&rest.frame, &i.net.nodes, &i.net.observed)
            .map_err(cx.fail_at("/skin/net"))?;
        let mut tables = vec![Table::new("rest", std::slice::from_ref(&rest)).map_err(cx.fail())?];
        for pose in &i.poses {
            let an = i
                .anatomy
                .as_ref()
                .expect("read refuses poses without anatomy");
            let sheets = crate::measure::pose(&i.net.faces, an, pose, &rest, p)
                .map_err(cx.fail_at(format!("/poses/{}", pose.name)))?;
            let mut t = Table::new(&pose.name, &sheets).map_err(cx.fail())?;
            t.joints = an.joints.iter().map(|j| j.name.clone()).collect();
            t.angles = pose.steps.iter().map(|s| s.angles.clone()).collect();
            tables.push(t);
        }
        Ok(Work {
            tables,
            seconds: t0.elapsed().as_secs_f64(),
        })
    }

    fn write(
        a: &Archive,
        _: &Job,
        o: &Options,
        p: &MeasureParams,
        w: &Work,
    ) -> Result<serde_json::Value> {
        let input = if w.tables.len() > 1 || a.exists("anatomy") {
            "/skin/net, /anatomy"
        } else {
            "/skin/net"
        };
        a.write_measurements(&w.tables, p, input)?;
        Ok(serde_json::json!({ "poses": o.poses, "parameters": p }))
    }

    fn summary(_: &Job, _: &Options, _: &MeasureParams, w: &Work) -> String {
        let rest = &w.tables[0];
        let v = |t: &Table, n: &str, k: usize| t.column(n).map(|c| c[k]).unwrap_or(f64::NAN);
        let mut s = format!(
            "measure: foot length {:.1} mm, ball girth {:.1} mm, ball width {:.1} mm, instep girth {:.1} mm",
            v(rest, "foot_length_mm", 0),
            v(rest, "ball_girth_mm", 0),
            v(rest, "ball_width_mm", 0),
            v(rest, "instep_girth_mm", 0),
        );
        for t in &w.tables[1..] {
            let last = t.values.len() - 1;
            s.push_str(&format!(
                "; {} ({} steps): foot length {:+.1} mm, ball girth {:+.1} mm",
                t.state,
                t.values.len(),
                v(t, "foot_length_mm", last) - v(t, "foot_length_mm", 0),
                v(t, "ball_girth_mm", last) - v(t, "ball_girth_mm", 0),
            ));
        }
        s.push_str(&format!(" ({:.2} s)", w.seconds));
        s
    }
}
