//! Poses (`/poses/NAME`): every step of a deformation.

use crate::archive::codec::list_or_none;
use crate::archive::Archive;
use crate::error::{Error, Result};
use ndarray::{Array1, Array2};
use std::collections::BTreeMap;

impl Archive {
    /// Writes `/poses/<name>`: every step's joint angles, bone transforms, calf scales and
    /// sections (`muscles`, one posed calf per step) and skin nodes, with its solves.
    pub fn write_pose(
        &self,
        pose: &crate::deform::Pose,
        joints: &[String],
        muscles: &[crate::geometry::Sweep],
        input: &str,
    ) -> Result<()> {
        if pose.name.is_empty() || pose.name.contains('/') {
            return Err(Error::Param(format!(
                "pose name '{}': expected a name without '/'",
                pose.name
            )));
        }
        self.ensure_group("poses")?;
        self.set_str("poses", "kind", "poses")?;
        let g = format!("poses/{}", pose.name);
        let g = g.as_str();
        self.fresh_group(g, "pose")?;
        self.set_str(g, "joints", &serde_json::to_string(joints).expect("json"))?;
        self.set_str(
            g,
            "parameters",
            &serde_json::to_string(&pose.params).expect("json"),
        )?;
        self.set_str(g, "from", &pose.from)?;
        self.set_str(g, "input", input)?;
        let st = &pose.steps;
        let (ns, nj) = (st.len(), joints.len());
        let nb = st[0].bones.len();
        let nn = st[0].nodes.len();
        let ang = Array2::from_shape_fn((ns, nj), |(i, j)| st[i].angles[j]);
        self.write_array(g, "angles", ang.view(), None)?;
        let b = ndarray::Array4::from_shape_fn((ns, nb, 3, 4), |(i, k, r, c)| st[i].bones[k][r][c]);
        self.write_array(g, "bones", b.view(), None)?;
        let c = Array2::from_shape_fn((ns, 3), |(i, k)| st[i].calf[k]);
        self.write_array(g, "calf", c.view(), None)?;
        let nodes = ndarray::Array3::from_shape_fn((ns, nn, 3), |(i, k, d)| st[i].nodes[k][d]);
        self.write_array(g, "nodes", nodes.view(), Some(vec![1, nn, 3]))?;
        let rep = |f: &dyn Fn(&crate::solver::Report) -> f64| -> Array1<f64> {
            st.iter()
                .map(|s| s.report.as_ref().map(f).unwrap_or(0.0))
                .collect()
        };
        let its: Array1<u32> = st
            .iter()
            .map(|s| s.report.map(|r| r.iterations as u32).unwrap_or(0))
            .collect();
        self.write_array(g, "iterations", its.view(), None)?;
        self.write_array(g, "residual", rep(&|r| r.residual).view(), None)?;
        self.write_array(g, "energy", rep(&|r| r.energy).view(), None)?;
        if !muscles.is_empty() {
            if muscles.len() != ns
                || muscles.iter().any(|m| {
                    m.control.len() != muscles[0].control.len()
                        || m.sections.len() != muscles[0].sections.len()
                        || m.angles() != muscles[0].angles()
                })
            {
                return Err(Error::Param(
                    "pose: one calf of the same shape per step".into(),
                ));
            }
            let (nc, nsec, m) = (
                muscles[0].control.len(),
                muscles[0].sections.len(),
                muscles[0].angles(),
            );
            let ctl =
                ndarray::Array3::from_shape_fn((ns, nc, 3), |(i, k, d)| muscles[i].control[k][d]);
            self.write_array(g, "muscle_control", ctl.view(), None)?;
            let s = Array2::from_shape_fn((ns, nsec), |(i, k)| muscles[i].sections[k].s);
            self.write_array(g, "muscle_s", s.view(), None)?;
            let r = ndarray::Array3::from_shape_fn((ns, nsec, m), |(i, k, j)| {
                muscles[i].sections[k].radii[j]
            });
            self.write_array(g, "muscle_radii", r.view(), None)?;
            let up = Array2::from_shape_fn((ns, 3), |(i, d)| muscles[i].up[d]);
            self.write_array(g, "muscle_up", up.view(), None)?;
        }
        Ok(())
    }

    /// The names of the stored poses.
    pub fn poses(&self) -> Vec<String> {
        self.children("poses")
    }

    /// Reads `/poses/<name>` (its steps; the calf's sections are rebuilt from the rest calf
    /// and the stored scales by [`crate::deform::posed_anatomy`]).
    pub fn read_pose(&self, name: &str) -> Result<crate::deform::Pose> {
        let g = format!("poses/{name}");
        let g = g.as_str();
        self.require(g, || {
            format!("no such pose (have: {})", list_or_none(&self.poses()))
        })?;
        let k = "pose";
        let mut sy = BTreeMap::new();
        let ang: Array2<f64> = self.read_checked(g, k, "angles", &mut sy)?;
        let bones: ndarray::Array4<f64> = self.read_checked(g, k, "bones", &mut sy)?;
        let calf: Array2<f64> = self.read_checked(g, k, "calf", &mut sy)?;
        let nodes: ndarray::Array3<f64> = self.read_checked(g, k, "nodes", &mut sy)?;
        let its: Array1<u32> = self.read_checked(g, k, "iterations", &mut sy)?;
        let res: Array1<f64> = self.read_checked(g, k, "residual", &mut sy)?;
        let en: Array1<f64> = self.read_checked(g, k, "energy", &mut sy)?;
        let params: crate::deform::DeformParams =
            serde_json::from_str(&self.get_str(g, "parameters")?)
                .map_err(|e| self.err(format!("/{g}"), format!("parameters: {e}")))?;
        if let Some(bad) = nodes
            .iter()
            .chain(bones.iter())
            .chain(ang.iter())
            .find(|v| !v.is_finite())
        {
            return Err(self.err(format!("/{g}"), format!("a non-finite value ({bad})")));
        }
        let steps = (0..ang.nrows())
            .map(|i| crate::deform::Step {
                angles: ang.row(i).to_vec(),
                bones: (0..bones.shape()[1])
                    .map(|b| [0, 1, 2].map(|r| [0, 1, 2, 3].map(|c| bones[[i, b, r, c]])))
                    .collect(),
                calf: [calf[[i, 0]], calf[[i, 1]], calf[[i, 2]]],
                nodes: (0..nodes.shape()[1])
                    .map(|n| [nodes[[i, n, 0]], nodes[[i, n, 1]], nodes[[i, n, 2]]])
                    .collect(),
                report: (i > 0).then(|| crate::solver::Report {
                    method: params.method,
                    iterations: its[i] as usize,
                    residual: res[i],
                    energy: en[i],
                    converged: res[i] <= params.tol.max(params.step_tol),
                }),
            })
            .collect::<Vec<_>>();
        if steps.is_empty() {
            return Err(self.err(format!("/{g}"), "no steps".to_string()));
        }
        Ok(crate::deform::Pose {
            name: name.to_string(),
            from: self.get_str(g, "from")?,
            params,
            steps,
        })
    }
}
