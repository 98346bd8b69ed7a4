//! A station of the rig (`/rig/stations/S`, and the true rig under `/truth/rig`): camera,
//! projector, their relation, the stage.

use crate::archive::codec::list_or_none;
use crate::archive::Archive;
use crate::error::Result;
use crate::rig::{Camera, CodedAxes, Distortion, Pose, Projector, Station};
use nalgebra::{Matrix3, Matrix4, Vector3};
use ndarray::{Array1, Array2};
use std::collections::BTreeMap;

impl Archive {
    pub fn write_station(&self, s: &Station, source: Option<&str>) -> Result<()> {
        self.write_station_in("rig", s, source)
    }

    /// Writes the rig a simulation rendered with under `/truth/rig`: the truth a
    /// calibration is judged against.
    pub fn write_truth_station(&self, s: &Station) -> Result<()> {
        if !self.exists("truth/rig") {
            self.ensure_group("truth/rig")?;
            self.set_str("truth/rig", "kind", "truth_rig")?;
        }
        self.write_station_in("truth/rig", s, Some("rangebody simulate"))
    }

    /// Reads a station of the simulated truth rig.
    pub fn read_truth_station(&self, name: &str) -> Result<Station> {
        self.read_station_in("truth/rig", name)
    }

    pub(crate) fn write_station_in(
        &self,
        base: &str,
        s: &Station,
        source: Option<&str>,
    ) -> Result<()> {
        let g = format!("{base}/stations/{}", s.name);
        self.fresh_group(&g, "station")?;
        if let Some(src) = source {
            self.set_str(&g, "source", src)?;
        }
        let m3 = |m: &Matrix3<f64>| Array2::from_shape_fn((3, 3), |(i, j)| m[(i, j)]);
        self.write_array(&g, "camera_matrix", m3(&s.camera.k).view(), None)?;
        self.write_array(
            &g,
            "camera_distortion",
            Array1::from(s.camera.distortion.0.to_vec()).view(),
            None,
        )?;
        self.write_array(
            &g,
            "camera_image_size",
            Array1::from(vec![s.camera.width, s.camera.height]).view(),
            None,
        )?;
        let pl = &s.projector.lens;
        self.write_array(&g, "projector_matrix", m3(&pl.k).view(), None)?;
        self.write_array(
            &g,
            "projector_distortion",
            Array1::from(pl.distortion.0.to_vec()).view(),
            None,
        )?;
        self.write_array(
            &g,
            "projector_resolution",
            Array1::from(vec![pl.width, pl.height]).view(),
            None,
        )?;
        let c = s.projector.coded;
        self.write_array(
            &g,
            "projector_coded_axes",
            Array1::from(vec![c.column as u8, c.row as u8]).view(),
            None,
        )?;
        self.write_array(
            &g,
            "cam_to_proj_rotation",
            m3(&s.cam_to_proj.r).view(),
            None,
        )?;
        self.write_array(
            &g,
            "cam_to_proj_translation",
            Array1::from(s.cam_to_proj.t.as_slice().to_vec()).view(),
            None,
        )?;
        if let Some(st) = &s.stage {
            self.write_array(
                &g,
                "stage_axis_point",
                Array1::from(st.point.as_slice().to_vec()).view(),
                None,
            )?;
            self.write_array(
                &g,
                "stage_axis_direction",
                Array1::from(st.direction.as_slice().to_vec()).view(),
                None,
            )?;
            let angles: Vec<f64> = st.positions.iter().map(|p| p.1).collect();
            self.write_array(&g, "stage_angles", Array1::from(angles).view(), None)?;
            let names: Vec<&str> = st.positions.iter().map(|p| p.0.as_str()).collect();
            self.set_str(
                &g,
                "stage_positions",
                &serde_json::to_string(&names).expect("json"),
            )?;
        }
        let w = s.station_to_world.to_matrix();
        self.write_array(
            &g,
            "station_to_world",
            Array2::from_shape_fn((4, 4), |(i, j)| w[(i, j)]).view(),
            None,
        )
    }

    pub fn stations(&self) -> Vec<String> {
        self.children("rig/stations")
    }

    pub fn read_station(&self, name: &str) -> Result<Station> {
        self.read_station_in("rig", name)
    }

    pub(crate) fn read_station_in(&self, base: &str, name: &str) -> Result<Station> {
        let g = format!("{base}/stations/{name}");
        self.require(&g, || {
            format!(
                "no such station (stations: {})",
                list_or_none(&self.stations())
            )
        })?;
        let mut sy = BTreeMap::new();
        let k = "station";
        let m3 = |a: Array2<f64>| Matrix3::from_fn(|i, j| a[(i, j)]);
        let d5 = |a: Array1<f64>| Distortion([a[0], a[1], a[2], a[3], a[4]]);
        let cam_k = m3(self.read_checked(&g, k, "camera_matrix", &mut sy)?);
        let cam_d = d5(self.read_checked(&g, k, "camera_distortion", &mut sy)?);
        let size: Array1<u32> = self.read_checked(&g, k, "camera_image_size", &mut sy)?;
        let pk = m3(self.read_checked(&g, k, "projector_matrix", &mut sy)?);
        let pd = d5(self.read_checked(&g, k, "projector_distortion", &mut sy)?);
        let pres: Array1<u32> = self.read_checked(&g, k, "projector_resolution", &mut sy)?;
        let coded: Array1<u8> = self.read_checked(&g, k, "projector_coded_axes", &mut sy)?;
        let r = m3(self.read_checked(&g, k, "cam_to_proj_rotation", &mut sy)?);
        let t: Array1<f64> = self.read_checked(&g, k, "cam_to_proj_translation", &mut sy)?;
        let w: Array2<f64> = self.read_checked(&g, k, "station_to_world", &mut sy)?;
        let stage = if self.exists(&format!("{g}/stage_angles")) {
            let pt: Array1<f64> = self.read_checked(&g, k, "stage_axis_point", &mut sy)?;
            let dir: Array1<f64> = self.read_checked(&g, k, "stage_axis_direction", &mut sy)?;
            let angles: Array1<f64> = self.read_checked(&g, k, "stage_angles", &mut sy)?;
            let names: Vec<String> = self.get_json(&g, "stage_positions")?;
            if names.len() != angles.len() {
                return Err(self.err(
                    &g,
                    format!(
                        "{} stage_positions for {} stage_angles",
                        names.len(),
                        angles.len()
                    ),
                ));
            }
            Some(crate::rig::Stage {
                point: Vector3::new(pt[0], pt[1], pt[2]),
                direction: Vector3::new(dir[0], dir[1], dir[2]),
                positions: names.into_iter().zip(angles.iter().copied()).collect(),
            })
        } else {
            None
        };
        let s = Station {
            name: name.to_string(),
            camera: Camera {
                k: cam_k,
                distortion: cam_d,
                width: size[0],
                height: size[1],
            },
            projector: Projector {
                lens: Camera {
                    k: pk,
                    distortion: pd,
                    width: pres[0],
                    height: pres[1],
                },
                coded: CodedAxes {
                    column: coded[0] != 0,
                    row: coded[1] != 0,
                },
            },
            cam_to_proj: Pose {
                r,
                t: Vector3::new(t[0], t[1], t[2]),
            },
            station_to_world: Pose::from_matrix(&Matrix4::from_fn(|i, j| w[(i, j)])),
            stage,
        };
        s.check().map_err(|m| self.err(&g, m))?;
        Ok(s)
    }
}
