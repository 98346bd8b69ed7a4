//! The anatomy (`/anatomy`): bones and muscles as swept sections, joints, fat.

use crate::archive::Archive;
use crate::error::Result;
use ndarray::{Array1, Array2};
use std::collections::BTreeMap;

impl Archive {
    /// Writes a list of sweeps (generalized cylinders) into group `g` of `kind`.
    pub(crate) fn write_sweeps(
        &self,
        g: &str,
        kind: &str,
        parts: &[(&str, Option<&str>, &crate::geometry::Sweep)],
    ) -> Result<()> {
        self.fresh_group(g, kind)?;
        let names: Vec<&str> = parts.iter().map(|p| p.0).collect();
        let joints: Vec<Option<&str>> = parts.iter().map(|p| p.1).collect();
        self.set_str(g, "names", &serde_json::to_string(&names).expect("json"))?;
        self.set_str(g, "joints", &serde_json::to_string(&joints).expect("json"))?;
        let (mut control, mut coff, mut up, mut ss, mut soff, mut radii) = (
            Vec::new(),
            vec![0u32],
            Vec::new(),
            Vec::new(),
            vec![0u32],
            Vec::new(),
        );
        let m = parts
            .first()
            .map(|p| p.2.angles())
            .unwrap_or(crate::anatomy::ANGLES);
        for (_, _, s) in parts {
            control.extend_from_slice(&s.control);
            coff.push(control.len() as u32);
            up.push(s.up);
            for sec in &s.sections {
                ss.push(sec.s);
                radii.push(sec.radii.clone());
            }
            soff.push(ss.len() as u32);
        }
        let v3 = |v: &[[f64; 3]]| Array2::from_shape_fn((v.len(), 3), |(i, j)| v[i][j]);
        self.write_array(g, "control", v3(&control).view(), None)?;
        self.write_array(g, "control_offsets", Array1::from(coff).view(), None)?;
        self.write_array(g, "up", v3(&up).view(), None)?;
        self.write_array(g, "section_s", Array1::from(ss).view(), None)?;
        self.write_array(g, "section_offsets", Array1::from(soff).view(), None)?;
        let r = Array2::from_shape_fn((radii.len(), m), |(i, j)| radii[i][j]);
        self.write_array(g, "radii", r.view(), None)
    }

    /// Reads the sweeps of group `g`: (name, joint, sweep).
    pub(crate) fn read_sweeps(
        &self,
        g: &str,
        kind: &str,
    ) -> Result<Vec<(String, Option<String>, crate::geometry::Sweep)>> {
        let mut sy = BTreeMap::new();
        let control: Array2<f64> = self.read_checked(g, kind, "control", &mut sy)?;
        let coff: Array1<u32> = self.read_checked(g, kind, "control_offsets", &mut sy)?;
        let up: Array2<f64> = self.read_checked(g, kind, "up", &mut sy)?;
        let ss: Array1<f64> = self.read_checked(g, kind, "section_s", &mut sy)?;
        let soff: Array1<u32> = self.read_checked(g, kind, "section_offsets", &mut sy)?;
        let radii: Array2<f64> = self.read_checked(g, kind, "radii", &mut sy)?;
        let names: Vec<String> = serde_json::from_str(&self.get_str(g, "names")?)
            .map_err(|e| self.err(format!("/{g}"), format!("names: not a JSON list: {e}")))?;
        let joints: Vec<Option<String>> = serde_json::from_str(&self.get_str(g, "joints")?)
            .map_err(|e| self.err(format!("/{g}"), format!("joints: not a JSON list: {e}")))?;
        let n = names.len();
        let ok = |o: &Array1<u32>, len: usize| {
            o.len() == n + 1
                && o[0] == 0
                && o[n] as usize == len
                && o.windows(2).into_iter().all(|w| w[0] <= w[1])
        };
        if joints.len() != n
            || up.nrows() != n
            || !ok(&coff, control.nrows())
            || !ok(&soff, ss.len())
            || radii.nrows() != ss.len()
        {
            return Err(self.err(
                format!("/{g}"),
                format!("{n} names but offsets, up, joints or radii of other lengths"),
            ));
        }
        let mut out = Vec::with_capacity(n);
        for i in 0..n {
            let c: Vec<[f64; 3]> = (coff[i] as usize..coff[i + 1] as usize)
                .map(|r| [control[(r, 0)], control[(r, 1)], control[(r, 2)]])
                .collect();
            let sections: Vec<crate::geometry::SweepSection> = (soff[i] as usize
                ..soff[i + 1] as usize)
                .map(|r| crate::geometry::SweepSection {
                    s: ss[r],
                    radii: radii.row(r).to_vec(),
                })
                .collect();
            let sw = crate::geometry::Sweep::new(c, sections, [up[(i, 0)], up[(i, 1)], up[(i, 2)]])
                .map_err(|e| self.err(format!("/{g}"), format!("{}: {e}", names[i])))?;
            out.push((names[i].clone(), joints[i].clone(), sw));
        }
        Ok(out)
    }

    /// Writes `/anatomy`: bones, muscles, joints and fat.
    pub fn write_anatomy(&self, an: &crate::anatomy::Anatomy, input: &str) -> Result<()> {
        let g = "anatomy";
        self.fresh_group(g, "anatomy")?;
        self.set_str(g, "template", &an.template)?;
        self.set_str(
            g,
            "parameters",
            &serde_json::to_string(&an.params).expect("json"),
        )?;
        self.set_str(
            g,
            "transform",
            &serde_json::to_string(&an.transform).expect("json"),
        )?;
        self.set_str(
            g,
            "missing",
            &serde_json::to_string(&an.missing).expect("json"),
        )?;
        self.set_str(g, "input", input)?;
        let bones: Vec<(&str, Option<&str>, &crate::geometry::Sweep)> = an
            .bones
            .iter()
            .map(|b| (b.name.as_str(), b.joint.as_deref(), &b.sweep))
            .collect();
        self.write_sweeps("anatomy/bones", "anatomy_bones", &bones)?;
        if let Some(m) = &an.muscle {
            self.write_sweeps(
                "anatomy/muscles",
                "anatomy_muscles",
                &[
                    (m.part.name.as_str(), m.part.joint.as_deref(), &m.part.sweep),
                    ("groove", m.part.joint.as_deref(), &m.groove),
                ],
            )?;
            let st = Array2::from_shape_fn((m.stations.len(), 2), |(i, j)| m.stations[i][j]);
            self.write_array("anatomy/muscles", "stations", st.view(), None)?;
            self.set_str(
                "anatomy/muscles",
                "gain",
                &serde_json::to_string(&m.gain).expect("json"),
            )?;
        }
        let jg = "anatomy/joints";
        self.fresh_group(jg, "anatomy_joints")?;
        let c = Array2::from_shape_fn((an.joints.len(), 3), |(i, j)| an.joints[i].centre[j]);
        let a = Array2::from_shape_fn((an.joints.len(), 3), |(i, j)| an.joints[i].axis[j]);
        self.write_array(jg, "centres", c.view(), None)?;
        self.write_array(jg, "axes", a.view(), None)?;
        let names: Vec<&str> = an.joints.iter().map(|j| j.name.as_str()).collect();
        self.set_str(jg, "names", &serde_json::to_string(&names).expect("json"))?;
        let fg = "anatomy/fat";
        self.fresh_group(fg, "anatomy_fat")?;
        let parts: Vec<&str> = an.surfaces().iter().map(|s| s.0).collect();
        self.set_str(fg, "parts", &serde_json::to_string(&parts).expect("json"))?;
        self.write_array(fg, "node", Array1::from(an.fat.node.clone()).view(), None)?;
        let v = Array2::from_shape_fn((an.fat.anchor.len(), 3), |(i, j)| an.fat.anchor[i][j]);
        self.write_array(fg, "anchor", v.view(), None)?;
        self.write_array(fg, "part", Array1::from(an.fat.part.clone()).view(), None)?;
        self.write_array(fg, "rest", Array1::from(an.fat.rest.clone()).view(), None)
    }

    /// Reads `/anatomy`.
    pub fn read_anatomy(&self) -> Result<crate::anatomy::Anatomy> {
        let g = "anatomy";
        self.require("anatomy/bones", || "not fitted yet".into())?;
        let json = |name: &str| -> Result<serde_json::Value> {
            serde_json::from_str(&self.get_str(g, name)?)
                .map_err(|e| self.err(format!("/{g}"), format!("{name}: {e}")))
        };
        let params: crate::anatomy::FitParams = serde_json::from_value(json("parameters")?)
            .map_err(|e| self.err(format!("/{g}"), format!("parameters: {e}")))?;
        let transform: [[f64; 4]; 3] = serde_json::from_value(json("transform")?)
            .map_err(|e| self.err(format!("/{g}"), format!("transform: {e}")))?;
        let missing: Vec<String> = serde_json::from_value(json("missing")?)
            .map_err(|e| self.err(format!("/{g}"), format!("missing: {e}")))?;
        let bones = self
            .read_sweeps("anatomy/bones", "anatomy_bones")?
            .into_iter()
            .map(|(name, joint, sweep)| crate::anatomy::Part { name, joint, sweep })
            .collect();
        let muscle = if self.exists("anatomy/muscles") {
            let mg = "anatomy/muscles";
            let mut v = self.read_sweeps(mg, "anatomy_muscles")?;
            if v.len() != 2 {
                return Err(self.err(format!("/{mg}"), "expected calf and groove".to_string()));
            }
            let mut sy = BTreeMap::new();
            let st: Array2<f64> = self.read_checked(mg, "anatomy_muscles", "stations", &mut sy)?;
            let gain: [f64; 2] = serde_json::from_str(&self.get_str(mg, "gain")?)
                .map_err(|e| self.err(format!("/{mg}"), format!("gain: {e}")))?;
            let (_, _, groove) = v.pop().expect("two");
            let (name, joint, sweep) = v.pop().expect("two");
            Some(crate::anatomy::Muscle {
                part: crate::anatomy::Part { name, joint, sweep },
                stations: st.outer_iter().map(|r| [r[0], r[1]]).collect(),
                gain,
                groove,
            })
        } else {
            None
        };
        let joints = self.read_joints("anatomy/joints", "anatomy_joints")?;
        let fg = "anatomy/fat";
        let mut sy = BTreeMap::new();
        let node: Array1<u32> = self.read_checked(fg, "anatomy_fat", "node", &mut sy)?;
        let anchor: Array2<f64> = self.read_checked(fg, "anatomy_fat", "anchor", &mut sy)?;
        let part: Array1<u16> = self.read_checked(fg, "anatomy_fat", "part", &mut sy)?;
        let rest: Array1<f64> = self.read_checked(fg, "anatomy_fat", "rest", &mut sy)?;
        let mut an = crate::anatomy::Anatomy {
            template: self.get_str(g, "template")?,
            bones,
            joints,
            muscle,
            fat: crate::anatomy::Fat {
                node: node.to_vec(),
                anchor: anchor.outer_iter().map(|r| [r[0], r[1], r[2]]).collect(),
                part: part.to_vec(),
                rest: rest.to_vec(),
            },
            missing,
            transform,
            params,
        };
        let nparts = an.surfaces().len();
        if let Some(bad) = an.fat.part.iter().find(|&&p| p as usize >= nparts) {
            return Err(self.err(
                format!("/{fg}/part"),
                format!("part {bad} out of range ({nparts} surfaces)"),
            ));
        }
        an.fat.node.shrink_to_fit();
        Ok(an)
    }
}
