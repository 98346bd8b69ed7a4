//! The foot's measurements (`/measurements/STATE`): one table per state.

use crate::archive::codec::list_or_none;
use crate::archive::Archive;
use crate::error::Result;
use crate::measure::{MeasureParams, Table, DEFINITIONS};
use ndarray::{Array1, Array2, Array3};
use std::collections::BTreeMap;

impl Archive {
    /// Writes `/measurements` anew: its definitions and parameters, and a group per table
    /// (`rest`, then each pose), each measurement a dataset of one value per step.
    pub fn write_measurements(
        &self,
        tables: &[Table],
        params: &MeasureParams,
        input: &str,
    ) -> Result<()> {
        let top = "measurements";
        self.fresh_group(top, "measurements")?;
        self.set_str(
            top,
            "parameters",
            &serde_json::to_string(params).expect("json"),
        )?;
        self.set_str(top, "input", input)?;
        let defs: serde_json::Map<String, serde_json::Value> = DEFINITIONS
            .iter()
            .map(|(n, u, d)| {
                (
                    n.to_string(),
                    serde_json::json!({"units": u, "definition": d}),
                )
            })
            .collect();
        self.set_str(
            top,
            "definitions",
            &serde_json::Value::Object(defs).to_string(),
        )?;
        for t in tables {
            let g = format!("{top}/{}", t.state);
            let g = g.as_str();
            self.fresh_group(g, "measurement_table")?;
            self.set_str(g, "pose", if t.state == "rest" { "" } else { &t.state })?;
            self.set_str(
                g,
                "landmark_names",
                &serde_json::to_string(&t.landmark_names).expect("json"),
            )?;
            let uses: BTreeMap<&str, &Vec<String>> =
                t.uses.iter().map(|(n, l)| (n.as_str(), l)).collect();
            self.set_str(
                g,
                "measurement_landmarks",
                &serde_json::to_string(&uses).expect("json"),
            )?;
            let steps = t.values.len();
            for (i, n) in t.names.iter().enumerate() {
                let col: Array1<f64> = t.values.iter().map(|r| r[i]).collect();
                self.write_array(g, n, col.view(), None)?;
            }
            for (k, name) in ["origin", "axis", "medial", "up"].iter().enumerate() {
                let a = Array2::from_shape_fn((steps, 3), |(s, d)| t.axes[s][k][d]);
                self.write_array(g, name, a.view(), None)?;
            }
            let nl = t.landmark_names.len();
            let l = Array3::from_shape_fn((steps, nl, 3), |(s, k, d)| t.landmarks[s][k][d]);
            self.write_array(g, "landmarks", l.view(), None)?;
            if !t.joints.is_empty() {
                self.set_str(
                    g,
                    "joints",
                    &serde_json::to_string(&t.joints).expect("json"),
                )?;
                let nj = t.joints.len();
                let a = Array2::from_shape_fn((steps, nj), |(s, j)| t.angles[s][j]);
                self.write_array(g, "angles", a.view(), None)?;
            }
        }
        Ok(())
    }

    /// The states measured: `rest` first, then the poses.
    pub fn measured_states(&self) -> Vec<String> {
        let mut v = self.children("measurements");
        if let Some(i) = v.iter().position(|s| s == "rest") {
            let r = v.remove(i);
            v.insert(0, r);
        }
        v
    }

    /// Reads the table of one state (`rest` or a pose's name) from `/measurements`.
    pub fn read_measurements(&self, state: &str) -> Result<Table> {
        self.require("measurements", || {
            "no measurements yet (run measure)".into()
        })?;
        let g = format!("measurements/{state}");
        let g = g.as_str();
        self.require(g, || {
            format!(
                "no such state measured (have: {})",
                list_or_none(&self.measured_states())
            )
        })?;
        let k = "measurement_table";
        let mut sy = BTreeMap::new();
        let names: Vec<String> = DEFINITIONS
            .iter()
            .map(|d| d.0.to_string())
            .filter(|n| self.exists(&format!("{g}/{n}")))
            .collect();
        let mut cols = Vec::new();
        for n in &names {
            let c: Array1<f64> = self.read_checked(g, k, n, &mut sy)?;
            cols.push(c);
        }
        let mut axes = Vec::new();
        for n in ["origin", "axis", "medial", "up"] {
            let a: Array2<f64> = self.read_checked(g, k, n, &mut sy)?;
            axes.push(a);
        }
        let lm: Array3<f64> = self.read_checked(g, k, "landmarks", &mut sy)?;
        let landmark_names: Vec<String> = self.get_json(g, "landmark_names")?;
        if landmark_names.len() != lm.shape()[1] {
            return Err(self.err(
                format!("/{g}/landmarks"),
                format!(
                    "{} landmarks for {} names in landmark_names",
                    lm.shape()[1],
                    landmark_names.len()
                ),
            ));
        }
        let uses: BTreeMap<String, Vec<String>> = self.get_json(g, "measurement_landmarks")?;
        let steps = axes[0].nrows();
        let (joints, angles) = if self.exists(&format!("{g}/angles")) {
            let j: Vec<String> = self.get_json(g, "joints")?;
            let a: Array2<f64> = self.read_checked(g, k, "angles", &mut sy)?;
            if a.ncols() != j.len() {
                return Err(self.err(
                    format!("/{g}/angles"),
                    format!("{} columns for {} joints", a.ncols(), j.len()),
                ));
            }
            (j, a.outer_iter().map(|r| r.to_vec()).collect())
        } else {
            (Vec::new(), Vec::new())
        };
        let v3 = |a: &Array2<f64>, s: usize| [a[[s, 0]], a[[s, 1]], a[[s, 2]]];
        Ok(Table {
            state: state.to_string(),
            values: (0..steps)
                .map(|s| cols.iter().map(|c| c[s]).collect())
                .collect(),
            uses: names
                .iter()
                .map(|n| (n.clone(), uses.get(n).cloned().unwrap_or_default()))
                .collect(),
            names,
            landmarks: (0..steps)
                .map(|s| {
                    (0..landmark_names.len())
                        .map(|l| [lm[[s, l, 0]], lm[[s, l, 1]], lm[[s, l, 2]]])
                        .collect()
                })
                .collect(),
            landmark_names,
            axes: (0..steps)
                .map(|s| [0, 1, 2, 3].map(|k| v3(&axes[k], s)))
                .collect(),
            joints,
            angles,
        })
    }
}
