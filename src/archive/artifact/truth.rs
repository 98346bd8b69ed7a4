//! The truth (`/truth`): meshes, joints, landmarks.

use crate::archive::Archive;
use crate::error::Result;
use ndarray::Array2;
use std::collections::BTreeMap;

impl Archive {
    /// Writes a ground-truth mesh under `/truth/<name>`.
    pub fn write_truth_mesh(
        &self,
        name: &str,
        m: &converters::TriMesh,
        source: &str,
        attribution: &str,
    ) -> Result<()> {
        let g = format!("truth/{name}");
        self.fresh_group(&g, "mesh")?;
        let v = Array2::from_shape_fn((m.points.positions.len(), 3), |(i, j)| {
            m.points.positions[i][j]
        });
        let t = Array2::from_shape_fn((m.triangles.len(), 3), |(i, j)| m.triangles[i][j]);
        self.write_array(&g, "vertices", v.view(), None)?;
        self.write_array(&g, "triangles", t.view(), None)?;
        self.set_str(&g, "source", source)?;
        self.set_str(&g, "attribution", attribution)
    }

    /// Writes ground-truth joints under `/truth/joints`.
    pub fn write_truth_joints(&self, joints: &[crate::phantom::Joint]) -> Result<()> {
        let g = "truth/joints";
        self.fresh_group(g, "joints")?;
        let c = Array2::from_shape_fn((joints.len(), 3), |(i, j)| joints[i].centre[j]);
        let a = Array2::from_shape_fn((joints.len(), 3), |(i, j)| joints[i].axis[j]);
        self.write_array(g, "centres", c.view(), None)?;
        self.write_array(g, "axes", a.view(), None)?;
        let names: Vec<&str> = joints.iter().map(|j| j.name.as_str()).collect();
        self.set_str(g, "names", &serde_json::to_string(&names).expect("json"))
    }

    /// Writes ground-truth landmarks (named points) under `/truth/landmarks`.
    pub fn write_truth_landmarks(&self, landmarks: &[(String, [f64; 3])]) -> Result<()> {
        let g = "truth/landmarks";
        self.fresh_group(g, "landmarks")?;
        let c = Array2::from_shape_fn((landmarks.len(), 3), |(i, j)| landmarks[i].1[j]);
        self.write_array(g, "positions", c.view(), None)?;
        let names: Vec<&str> = landmarks.iter().map(|l| l.0.as_str()).collect();
        self.set_str(g, "names", &serde_json::to_string(&names).expect("json"))
    }

    /// Reads `/truth/joints` (empty when the subject has none).
    pub fn read_truth_joints(&self) -> Result<Vec<crate::phantom::Joint>> {
        let g = "truth/joints";
        if !self.exists(g) {
            return Ok(Vec::new());
        }
        self.read_joints(g, "joints")
    }

    /// Joints stored as `centres`, `axes` and their `names` (`/truth/joints`, and
    /// `/anatomy/joints` of schema kind `anatomy_joints`).
    pub(crate) fn read_joints(&self, g: &str, kind: &str) -> Result<Vec<crate::phantom::Joint>> {
        let mut sy = BTreeMap::new();
        let c: Array2<f64> = self.read_checked(g, kind, "centres", &mut sy)?;
        let a: Array2<f64> = self.read_checked(g, kind, "axes", &mut sy)?;
        let names = self.read_names(g, "centres", c.nrows())?;
        Ok(names
            .into_iter()
            .zip(c.outer_iter().zip(a.outer_iter()))
            .map(|(name, (c, a))| crate::phantom::Joint {
                name,
                centre: [c[0], c[1], c[2]],
                axis: [a[0], a[1], a[2]],
            })
            .collect())
    }

    /// Reads `/truth/landmarks` (empty when the subject has none).
    pub fn read_truth_landmarks(&self) -> Result<Vec<(String, [f64; 3])>> {
        let g = "truth/landmarks";
        if !self.exists(g) {
            return Ok(Vec::new());
        }
        let mut sy = BTreeMap::new();
        let c: Array2<f64> = self.read_checked(g, "landmarks", "positions", &mut sy)?;
        let names = self.read_names(g, "positions", c.nrows())?;
        Ok(names
            .into_iter()
            .zip(c.outer_iter())
            .map(|(n, r)| (n, [r[0], r[1], r[2]]))
            .collect())
    }

    pub fn read_truth_mesh(&self, name: &str) -> Result<converters::TriMesh> {
        let g = format!("truth/{name}");
        self.require(&g, || "no such truth mesh".into())?;
        let mut sy = BTreeMap::new();
        let v: Array2<f32> = self.read_checked(&g, "mesh", "vertices", &mut sy)?;
        let t: Array2<u32> = self.read_checked(&g, "mesh", "triangles", &mut sy)?;
        let n = v.nrows() as u32;
        if let Some(bad) = t.iter().find(|&&i| i >= n) {
            return Err(self.err(
                format!("/{g}/triangles"),
                format!("vertex index {bad} out of range ({n} vertices)"),
            ));
        }
        Ok(converters::TriMesh {
            points: converters::PointCloud {
                positions: v.outer_iter().map(|r| [r[0], r[1], r[2]]).collect(),
                ..Default::default()
            },
            triangles: t.outer_iter().map(|r| [r[0], r[1], r[2]]).collect(),
            cell_data: Vec::new(),
        })
    }
}
