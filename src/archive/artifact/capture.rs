//! A capture (`/captures/S/P`): the frames, their layout, calibration marks.

use crate::archive::codec::{dtype_name, join, number_bytes, GZIP_LEVEL};
use crate::archive::Archive;
use crate::capture::{Capture, FrameLayout, Frames};
use crate::error::Result;
use hdf5::H5Type;
use hdf5_metno as hdf5;
use ndarray::{Array2, Array3};
use std::collections::BTreeMap;

impl Archive {
    pub fn write_capture(
        &self,
        station: &str,
        position: &str,
        cap: &Capture,
        source: &str,
    ) -> Result<()> {
        let g = format!("captures/{station}/{position}");
        self.fresh_group(&g, "capture")?;
        match &cap.frames {
            Frames::U8(a) => self.write_frames(&g, a)?,
            Frames::U16(a) => self.write_frames(&g, a)?,
        }
        let table = cap.layout.frame_table();
        let t = Array2::from_shape_fn((table.len(), 3), |(i, j)| table[i][j]);
        self.write_array(&g, "frame_table", t.view(), None)?;
        let layout = serde_json::to_string(&cap.layout).expect("layout serialises");
        self.set_str(&g, "layout", &layout)?;
        self.set_str(&g, "layout_name", &cap.layout.name)?;
        self.set_str(&g, "source", source)
    }

    /// Writes an image stack one frame per chunk, gzip + shuffle (through
    /// [`Archive::write_prefiltered`]).
    pub(crate) fn write_frames<T: H5Type + Clone>(
        &self,
        group: &str,
        frames: &Array3<T>,
    ) -> Result<()> {
        let path = join(group, "frames");
        let g = self.ensure_group(group)?;
        let (nf, rows, cols) = frames.dim();
        let ds = g
            .new_dataset::<T>()
            .shape([nf, rows, cols])
            .chunk([1, rows, cols])
            .shuffle()
            .deflate(GZIP_LEVEL)
            .create("frames")
            .map_err(self.h5(&path))?;
        let frames = frames.as_standard_layout();
        let bytes = frames
            .as_slice()
            .and_then(number_bytes)
            .expect("frames are u8 or u16");
        let row_bytes = rows * cols * std::mem::size_of::<T>();
        self.write_prefiltered(&ds, &path, bytes, std::mem::size_of::<T>(), 1, row_bytes)?;
        drop(ds);
        self.set_str(&path, "units", "DN")
    }

    /// Marks a capture as a calibration capture (of the reference object).
    pub fn mark_calibration_capture(&self, station: &str, position: &str) -> Result<()> {
        self.set_str(
            &format!("captures/{station}/{position}"),
            "purpose",
            "calibration",
        )
    }

    /// Records which stage position a calibration capture was taken at (when its name is
    /// not itself a stage position) and the reference object it shows (JSON).
    pub fn set_calibration_info(
        &self,
        station: &str,
        capture: &str,
        stage_position: &str,
        reference: Option<&str>,
    ) -> Result<()> {
        let g = format!("captures/{station}/{capture}");
        self.set_str(&g, "stage_position", stage_position)?;
        if let Some(r) = reference {
            self.set_str(&g, "reference", r)?;
        }
        Ok(())
    }

    /// The stage position a capture was taken at: its `stage_position` attribute, else its
    /// name.
    pub fn stage_position_of(&self, station: &str, capture: &str) -> String {
        self.get_str(&format!("captures/{station}/{capture}"), "stage_position")
            .unwrap_or_else(|_| capture.to_string())
    }

    /// The reference object a calibration capture says it shows (JSON), if any.
    pub fn reference_of(&self, station: &str, capture: &str) -> Option<String> {
        self.get_str(&format!("captures/{station}/{capture}"), "reference")
            .ok()
    }

    /// Whether a capture is a calibration capture.
    pub fn is_calibration_capture(&self, station: &str, position: &str) -> bool {
        self.get_str(&format!("captures/{station}/{position}"), "purpose")
            .is_ok_and(|p| p == "calibration")
    }

    pub fn read_layout(&self, station: &str, position: &str) -> Result<FrameLayout> {
        let g = format!("captures/{station}/{position}");
        let l: FrameLayout = self.get_json(&g, "layout")?;
        l.check()
            .map_err(|m| self.err(&g, format!("attribute 'layout': {m}")))?;
        Ok(l)
    }

    /// The bit depth of a capture's frames (8 or 16), from its dataset's type.
    pub fn capture_bit_depth(&self, station: &str, position: &str) -> Result<u32> {
        let g = self.capture_group(station, position)?;
        let ds = self.checked(&g, "capture", "frames", &mut BTreeMap::new())?;
        Ok(if dtype_name(&ds) == "uint8" { 8 } else { 16 })
    }

    /// The group of a capture, which must exist.
    pub(crate) fn capture_group(&self, station: &str, position: &str) -> Result<String> {
        let g = format!("captures/{station}/{position}");
        self.require(&g, || "no such capture".into())?;
        Ok(g)
    }

    pub fn read_capture(&self, station: &str, position: &str) -> Result<Capture> {
        let g = self.capture_group(station, position)?;
        let layout = self.read_layout(station, position)?;
        let mut sy = BTreeMap::new();
        let ds = self.checked(&g, "capture", "frames", &mut sy)?;
        let path = format!("{g}/frames");
        let u8s = dtype_name(&ds) == "uint8";
        let frames = match (self.read_streamed(&path), &ds.shape()[..]) {
            (Some(bytes), &[n, h, w]) => {
                let bytes = bytes?;
                let shape = (n, h, w);
                if u8s {
                    Frames::U8(Array3::from_shape_vec(shape, bytes).expect("plan's size"))
                } else {
                    let v = bytes
                        .chunks_exact(2)
                        .map(|b| u16::from_le_bytes([b[0], b[1]]))
                        .collect();
                    Frames::U16(Array3::from_shape_vec(shape, v).expect("plan's size"))
                }
            }
            _ if u8s => Frames::U8(ds.read::<u8, ndarray::Ix3>().map_err(self.h5(&path))?),
            _ => Frames::U16(ds.read::<u16, ndarray::Ix3>().map_err(self.h5(&path))?),
        };
        let _t: Array2<i16> = self.read_checked(&g, "capture", "frame_table", &mut sy)?;
        let cap = Capture { frames, layout };
        cap.check().map_err(|m| self.err(&path, m))?;
        Ok(cap)
    }
}
