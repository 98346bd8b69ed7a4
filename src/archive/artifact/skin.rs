//! The skin's spring net (`/skin/net`).

use crate::archive::Archive;
use crate::error::Result;
use ndarray::{Array1, Array2};
use std::collections::BTreeMap;

impl Archive {
    /// Reads the fused volume.
    /// Writes the skin net under `/skin/net`.
    pub fn write_skin(
        &self,
        net: &crate::skin::SkinNet,
        params: &crate::skin::SkinParams,
        input: &str,
    ) -> Result<()> {
        let g = "skin/net";
        self.ensure_group("skin")?;
        self.fresh_group(g, "skin_net")?;
        self.set_str(
            g,
            "parameters",
            &serde_json::to_string(params).expect("json"),
        )?;
        self.set_str(
            g,
            "model",
            &serde_json::to_string(&params.model)
                .expect("json")
                .replace('"', ""),
        )?;
        self.set_str(g, "input", input)?;
        let v3 = |v: &[[f64; 3]]| Array2::from_shape_fn((v.len(), 3), |(i, j)| v[i][j]);
        self.write_array(g, "nodes", v3(&net.nodes).view(), None)?;
        let nrm = Array2::from_shape_fn((net.normals.len(), 3), |(i, j)| net.normals[i][j]);
        self.write_array(g, "normals", nrm.view(), None)?;
        let sp = Array2::from_shape_fn((net.springs.len(), 2), |(i, j)| net.springs[i][j]);
        self.write_array(g, "springs", sp.view(), None)?;
        self.write_array(g, "rest", Array1::from(net.rest.clone()).view(), None)?;
        self.write_array(
            g,
            "k",
            Array1::from(vec![params.k; net.springs.len()]).view(),
            None,
        )?;
        let fc = Array2::from_shape_fn((net.faces.len(), 3), |(i, j)| net.faces[i][j]);
        self.write_array(g, "faces", fc.view(), None)?;
        self.write_array(g, "degree", Array1::from(net.degrees()).view(), None)?;
        if !net.observed.is_empty() {
            let o: Vec<u8> = net.observed.iter().map(|&b| b as u8).collect();
            self.write_array(g, "observed", Array1::from(o).view(), None)?;
        }
        self.write_array(g, "spacing", Array1::from(vec![net.spacing]).view(), None)
    }

    /// Reads `/skin/net` and its parameters.
    pub fn read_skin(&self) -> Result<(crate::skin::SkinNet, crate::skin::SkinParams)> {
        let g = "skin/net";
        self.require(g, || "no skin yet".into())?;
        let k = "skin_net";
        let mut sy = BTreeMap::new();
        let nodes: Array2<f64> = self.read_checked(g, k, "nodes", &mut sy)?;
        let normals: Array2<f32> = self.read_checked(g, k, "normals", &mut sy)?;
        let springs: Array2<u32> = self.read_checked(g, k, "springs", &mut sy)?;
        let rest: Array1<f64> = self.read_checked(g, k, "rest", &mut sy)?;
        let faces: Array2<u32> = self.read_checked(g, k, "faces", &mut sy)?;
        let spacing: Array1<f64> = self.read_checked(g, k, "spacing", &mut sy)?;
        let observed: Vec<bool> = if self.exists(&format!("{g}/observed")) {
            let o: Array1<u8> = self.read_checked(g, k, "observed", &mut sy)?;
            if o.len() != nodes.nrows() {
                return Err(self.err(
                    format!("/{g}/observed"),
                    format!("{} values for {} nodes", o.len(), nodes.nrows()),
                ));
            }
            o.iter().map(|&v| v != 0).collect()
        } else {
            Vec::new()
        };
        let n = nodes.nrows() as u32;
        if let Some(bad) = springs.iter().chain(faces.iter()).find(|&&i| i >= n) {
            return Err(self.err(
                format!("/{g}"),
                format!("node index {bad} out of range ({n} nodes)"),
            ));
        }
        let params: crate::skin::SkinParams = serde_json::from_str(&self.get_str(g, "parameters")?)
            .map_err(|e| self.err(format!("/{g}"), format!("parameters: {e}")))?;
        Ok((
            crate::skin::SkinNet {
                nodes: nodes.outer_iter().map(|r| [r[0], r[1], r[2]]).collect(),
                normals: normals.outer_iter().map(|r| [r[0], r[1], r[2]]).collect(),
                springs: springs.outer_iter().map(|r| [r[0], r[1]]).collect(),
                rest: rest.to_vec(),
                faces: faces.outer_iter().map(|r| [r[0], r[1], r[2]]).collect(),
                spacing: spacing.first().copied().unwrap_or(params.spacing),
                observed,
            },
            params,
        ))
    }
}
