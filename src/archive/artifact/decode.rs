//! A decode (`/decode/S/P`): per axis the codes and their masks, lit, contrast, valid.

use crate::archive::Archive;
use crate::capture::Axis;
use crate::decode::{AxisCode, DecodeParams, Decoded};
use crate::error::Result;
use std::collections::BTreeMap;

impl Archive {
    pub fn write_decoded(
        &self,
        station: &str,
        position: &str,
        d: &Decoded,
        params: &DecodeParams,
    ) -> Result<()> {
        let g = format!("decode/{station}/{position}");
        self.fresh_group(&g, "decode")?;
        for a in &d.axes {
            let n = a.axis.name();
            self.write_array(&g, n, a.code.view(), None)?;
            self.write_array(&g, &format!("{n}_valid"), a.valid.view(), None)?;
            if let Some(f) = &a.fine {
                self.write_array(&g, &format!("{n}_fine"), f.view(), None)?;
            }
        }
        self.write_array(&g, "lit", d.lit.view(), None)?;
        self.write_array(&g, "contrast", d.contrast.view(), None)?;
        self.write_array(&g, "valid", d.valid.view(), None)?;
        self.set_str(
            &g,
            "parameters",
            &serde_json::to_string(params).expect("serialises"),
        )?;
        self.set_str(&g, "input", &format!("/captures/{station}/{position}"))
    }

    pub fn read_decoded(&self, station: &str, position: &str) -> Result<Decoded> {
        let g = format!("decode/{station}/{position}");
        self.require(&g, || "not decoded yet".into())?;
        let mut sy = BTreeMap::new();
        let k = "decode";
        let mut axes = Vec::new();
        for axis in [Axis::Column, Axis::Row] {
            let n = axis.name();
            if self.exists(&format!("{g}/{n}")) {
                axes.push(AxisCode {
                    axis,
                    code: self.read_checked(&g, k, n, &mut sy)?,
                    valid: self.read_checked(&g, k, &format!("{n}_valid"), &mut sy)?,
                    fine: if self.exists(&format!("{g}/{n}_fine")) {
                        Some(self.read_checked(&g, k, &format!("{n}_fine"), &mut sy)?)
                    } else {
                        None
                    },
                });
            }
        }
        Ok(Decoded {
            axes,
            lit: self.read_checked(&g, k, "lit", &mut sy)?,
            contrast: self.read_checked(&g, k, "contrast", &mut sy)?,
            valid: self.read_checked(&g, k, "valid", &mut sy)?,
        })
    }
}
