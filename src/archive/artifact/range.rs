//! A range image (`/range/S/P`).

use crate::archive::Archive;
use crate::capture::Axis;
use crate::error::Result;
use crate::range::{RangeImage, TriangulateParams};
use ndarray::{Array2, Array3};
use std::collections::BTreeMap;

impl Archive {
    pub fn write_range(
        &self,
        station: &str,
        position: &str,
        r: &RangeImage,
        params: &TriangulateParams,
    ) -> Result<()> {
        let g = format!("range/{station}/{position}");
        self.fresh_group(&g, "range_image")?;
        self.write_array(&g, "points", r.points.view(), None)?;
        self.write_array(&g, "valid", r.valid.view(), None)?;
        if let Some(n) = &r.normals {
            self.write_array(&g, "normals", n.view(), None)?;
        }
        self.set_str(&g, "frame", "world")?;
        let axes: Vec<&str> = r.axes_used.iter().map(|a| a.name()).collect();
        self.set_str(&g, "axes_used", &axes.join("+"))?;
        self.set_str(
            &g,
            "parameters",
            &serde_json::to_string(params).expect("serialises"),
        )?;
        self.set_str(&g, "input", &format!("/decode/{station}/{position}"))
    }

    pub fn read_range(&self, station: &str, position: &str) -> Result<RangeImage> {
        let g = format!("range/{station}/{position}");
        self.require(&g, || "not triangulated yet".into())?;
        let mut sy = BTreeMap::new();
        let points: Array3<f32> = self.read_checked(&g, "range_image", "points", &mut sy)?;
        let valid: Array2<u8> = self.read_checked(&g, "range_image", "valid", &mut sy)?;
        let normals = if self.exists(&format!("{g}/normals")) {
            Some(self.read_checked(&g, "range_image", "normals", &mut sy)?)
        } else {
            None
        };
        let axes_used = self
            .get_str(&g, "axes_used")
            .unwrap_or_default()
            .split('+')
            .filter_map(|s| match s {
                "column" => Some(Axis::Column),
                "row" => Some(Axis::Row),
                _ => None,
            })
            .collect();
        Ok(RangeImage {
            points,
            valid,
            normals,
            axes_used,
        })
    }
}
