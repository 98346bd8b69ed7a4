//! The fusion (`/fusion`): the extended octree's blocks and labels, the surface points.

use crate::archive::Archive;
use crate::error::Result;
use ndarray::{Array1, Array2};
use std::collections::BTreeMap;

impl Archive {
    /// Writes the fused volume under `/fusion`.
    pub fn write_fusion(
        &self,
        f: &crate::fuse::Fused,
        params: &crate::fuse::FuseParams,
        inputs: &[String],
    ) -> Result<()> {
        let g = "fusion";
        self.fresh_group(g, "fusion")?;
        self.set_str(
            g,
            "parameters",
            &serde_json::to_string(params).expect("json"),
        )?;
        self.set_str(g, "input", &serde_json::to_string(inputs).expect("json"))?;
        self.write_array(g, "origin", Array1::from(f.origin.to_vec()).view(), None)?;
        self.write_array(g, "voxel", Array1::from(vec![f.voxel]).view(), None)?;
        self.write_array(
            g,
            "block_grid",
            Array1::from(f.blocks.iter().map(|&b| b as u32).collect::<Vec<_>>()).view(),
            None,
        )?;
        let keys = |v: Vec<[i32; 3]>| Array2::from_shape_fn((v.len(), 3), |(i, j)| v[i][j]);
        self.write_array(
            g,
            "coarse_keys",
            keys(f.coarse.iter().map(|c| c.0).collect()).view(),
            None,
        )?;
        self.write_array(
            g,
            "coarse_labels",
            Array1::from(f.coarse.iter().map(|c| c.1 as u8).collect::<Vec<_>>()).view(),
            None,
        )?;
        self.write_array(
            g,
            "leaf_keys",
            keys(f.leaves.iter().map(|c| c.0).collect()).view(),
            None,
        )?;
        let b = crate::fuse::B;
        let mut flat = Vec::with_capacity(f.leaves.len() * b * b * b);
        for (_, l) in &f.leaves {
            flat.extend_from_slice(l);
        }
        let labels =
            ndarray::Array4::from_shape_vec((f.leaves.len(), b, b, b), flat).expect("sizes");
        self.write_array(g, "leaf_labels", labels.view(), None)?;
        let s = &f.surface;
        self.write_array(
            g,
            "surface_voxels",
            keys(s.iter().map(|p| p.voxel).collect()).view(),
            None,
        )?;
        let v3 = |get: &dyn Fn(&crate::fuse::SurfacePoint) -> [f32; 3]| {
            Array2::from_shape_fn((s.len(), 3), |(i, j)| get(&s[i])[j])
        };
        self.write_array(g, "surface_points", v3(&|p| p.point).view(), None)?;
        self.write_array(g, "surface_normals", v3(&|p| p.normal).view(), None)?;
        self.write_array(
            g,
            "surface_counts",
            Array1::from(s.iter().map(|p| p.count).collect::<Vec<_>>()).view(),
            None,
        )?;
        self.write_array(
            g,
            "surface_spread",
            Array1::from(s.iter().map(|p| p.spread).collect::<Vec<_>>()).view(),
            None,
        )
    }

    pub fn read_fusion(&self) -> Result<crate::fuse::Fused> {
        let g = "fusion";
        self.require(g, || "not fused yet".into())?;
        let k = "fusion";
        let mut sy = BTreeMap::new();
        let origin: Array1<f64> = self.read_checked(g, k, "origin", &mut sy)?;
        let voxel: Array1<f64> = self.read_checked(g, k, "voxel", &mut sy)?;
        let grid: Array1<u32> = self.read_checked(g, k, "block_grid", &mut sy)?;
        let ck: Array2<i32> = self.read_checked(g, k, "coarse_keys", &mut sy)?;
        let cl: Array1<u8> = self.read_checked(g, k, "coarse_labels", &mut sy)?;
        let lk: Array2<i32> = self.read_checked(g, k, "leaf_keys", &mut sy)?;
        let ll: ndarray::Array4<u8> = self.read_checked(g, k, "leaf_labels", &mut sy)?;
        let sv: Array2<i32> = self.read_checked(g, k, "surface_voxels", &mut sy)?;
        let sp: Array2<f32> = self.read_checked(g, k, "surface_points", &mut sy)?;
        let sn: Array2<f32> = self.read_checked(g, k, "surface_normals", &mut sy)?;
        let sc: Array1<u32> = self.read_checked(g, k, "surface_counts", &mut sy)?;
        let ss: Array1<f32> = self.read_checked(g, k, "surface_spread", &mut sy)?;
        let bad = |m: String| self.err(format!("/{g}"), m);
        let label = |v: u8| {
            crate::fuse::Label::from_u8(v).ok_or_else(|| bad(format!("label {v} is not 0–3")))
        };
        let row = |a: &Array2<i32>, i: usize| [a[(i, 0)], a[(i, 1)], a[(i, 2)]];
        Ok(crate::fuse::Fused {
            origin: [origin[0], origin[1], origin[2]],
            voxel: voxel[0],
            blocks: [grid[0] as usize, grid[1] as usize, grid[2] as usize],
            coarse: (0..ck.nrows())
                .map(|i| Ok((row(&ck, i), label(cl[i])?)))
                .collect::<Result<_>>()?,
            leaves: (0..lk.nrows())
                .map(|i| {
                    (
                        row(&lk, i),
                        ll.index_axis(ndarray::Axis(0), i).iter().copied().collect(),
                    )
                })
                .collect(),
            surface: (0..sv.nrows())
                .map(|i| crate::fuse::SurfacePoint {
                    voxel: row(&sv, i),
                    point: [sp[(i, 0)], sp[(i, 1)], sp[(i, 2)]],
                    normal: [sn[(i, 0)], sn[(i, 1)], sn[(i, 2)]],
                    count: sc[i],
                    spread: ss[i],
                })
                .collect(),
        })
    }

    /// Writes the fused solid's closed surface under `/fusion/mesh` (after
    /// [`Archive::write_fusion`], which replaces `/fusion` with all it holds).
    pub fn write_fusion_mesh(&self, m: &crate::fuse::SurfaceMesh) -> Result<()> {
        let g = "fusion/mesh";
        self.fresh_group(g, "fusion_mesh")?;
        let v = &m.vertices;
        let t = &m.triangles;
        self.write_array(
            g,
            "vertices",
            Array2::from_shape_fn((v.len(), 3), |(i, j)| v[i][j]).view(),
            None,
        )?;
        self.write_array(
            g,
            "faces",
            Array2::from_shape_fn((t.len(), 3), |(i, j)| t[i][j]).view(),
            None,
        )?;
        self.write_array(
            g,
            "observed",
            Array1::from(m.observed.iter().map(|&o| o as u8).collect::<Vec<_>>()).view(),
            None,
        )
    }

    /// The fused solid's closed surface: `/fusion/mesh` as `run fuse` stored it, or, in an
    /// archive fused before it was stored, computed from the fusion (the same mesh; `f`
    /// when the caller has read it already).
    pub fn read_fusion_mesh(
        &self,
        f: Option<&crate::fuse::Fused>,
    ) -> Result<crate::fuse::SurfaceMesh> {
        let g = "fusion/mesh";
        if !self.exists(g) {
            return Ok(match f {
                Some(f) => crate::fuse::SurfaceMesh::of(f),
                None => crate::fuse::SurfaceMesh::of(&self.read_fusion()?),
            });
        }
        let k = "fusion_mesh";
        let mut sy = BTreeMap::new();
        let v: Array2<f32> = self.read_checked(g, k, "vertices", &mut sy)?;
        let t: Array2<u32> = self.read_checked(g, k, "faces", &mut sy)?;
        let o: Array1<u8> = self.read_checked(g, k, "observed", &mut sy)?;
        let n = v.nrows();
        if let Some(bad) = t.iter().find(|&&i| i as usize >= n) {
            return Err(self.err(
                format!("/{g}/faces"),
                format!("vertex index {bad}: expected below the {n} vertices"),
            ));
        }
        Ok(crate::fuse::SurfaceMesh {
            vertices: (0..n).map(|i| [v[(i, 0)], v[(i, 1)], v[(i, 2)]]).collect(),
            triangles: (0..t.nrows())
                .map(|i| [t[(i, 0)], t[(i, 1)], t[(i, 2)]])
                .collect(),
            observed: o.iter().map(|&b| b != 0).collect(),
        })
    }
}
