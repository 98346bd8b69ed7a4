//! Captures: stacks of pattern frames per station and stage position, and the layout
//! that says which frame is which bit of which axis.

pub mod calibration;
pub mod simulate;

use crate::error::{Error, Result};
use ndarray::Array3;
use serde::{Deserialize, Serialize};

/// A projector axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    Column,
    Row,
}

impl Axis {
    pub fn name(self) -> &'static str {
        match self {
            Axis::Column => "column",
            Axis::Row => "row",
        }
    }
}

/// How codes map to stripes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CodeKind {
    /// Standard reflected Gray code, g = x ^ (x >> 1).
    Gray,
    /// Plain binary.
    Binary,
}

/// The frames coding one projector axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisLayout {
    pub axis: Axis,
    /// Bits, most significant first.
    pub bits: u32,
    /// Frame index of each bit's pattern, most significant first.
    pub pattern: Vec<usize>,
    /// Frame index of each bit's inverse pattern, when projected.
    pub inverse: Option<Vec<usize>>,
    pub code: CodeKind,
    /// Projector pixels per code value.
    pub step: u32,
    /// Projector pixel of code 0's first pixel.
    pub offset: u32,
    /// Projector pixels along this axis.
    pub resolution: u32,
}

impl AxisLayout {
    /// Projector coordinate (pixel-centre convention) of a decoded code value.
    pub fn projector_coordinate(&self, code: f64) -> f64 {
        code * self.step as f64 + self.offset as f64 + (self.step as f64 - 1.0) / 2.0
    }
}

/// Which frame is which: the recorded description of a capture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameLayout {
    /// A name for the layout (`opencv-graycode`, or the user's).
    pub name: String,
    pub frames: usize,
    pub axes: Vec<AxisLayout>,
    pub white: Option<usize>,
    pub black: Option<usize>,
}

/// Role of one frame, for the `frame_table` dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameRole {
    Pattern { axis: Axis, bit: u32 },
    Inverse { axis: Axis, bit: u32 },
    White,
    Black,
    Unused,
}

impl FrameLayout {
    /// OpenCV `GrayCodePattern`'s layout for a projector of `width × height`:
    /// column bits then row bits, most significant first, each bit's pattern at frame 2k
    /// and its inverse at 2k+1; then an all-white and an all-black frame.
    pub fn opencv_graycode(width: u32, height: u32) -> Self {
        let bits = |n: u32| (n.max(2) as f64).log2().ceil() as u32;
        let (cb, rb) = (bits(width), bits(height));
        let mut axes = Vec::new();
        let mut f = 0;
        for (axis, b, res) in [(Axis::Column, cb, width), (Axis::Row, rb, height)] {
            let pattern: Vec<usize> = (0..b as usize).map(|k| f + 2 * k).collect();
            let inverse: Vec<usize> = (0..b as usize).map(|k| f + 2 * k + 1).collect();
            f += 2 * b as usize;
            axes.push(AxisLayout {
                axis,
                bits: b,
                pattern,
                inverse: Some(inverse),
                code: CodeKind::Gray,
                step: 1,
                offset: 0,
                resolution: res,
            });
        }
        FrameLayout {
            name: "opencv-graycode".into(),
            frames: f + 2,
            axes,
            white: Some(f),
            black: Some(f + 1),
        }
    }

    /// Column stripes only (the paper's LCD projector), with inverses, white and black.
    pub fn gray_columns(width: u32) -> Self {
        let mut l = Self::opencv_graycode(width, 2);
        l.axes.truncate(1);
        let f = 2 * l.axes[0].bits as usize;
        l.white = Some(f);
        l.black = Some(f + 1);
        l.frames = f + 2;
        l.name = "gray-columns".into();
        l
    }

    /// Parses a layout name: `opencv-graycode[:WxH]` (default 1024x768) or
    /// `gray-columns:W`.
    pub fn from_name(spec: &str) -> Result<Self> {
        let (name, arg) = spec.split_once(':').unwrap_or((spec, ""));
        let size = |s: &str| -> Option<(u32, u32)> {
            let (w, h) = s.split_once('x')?;
            Some((w.parse().ok()?, h.parse().ok()?))
        };
        match name {
            "opencv-graycode" | "opencv" => {
                let (w, h) = if arg.is_empty() {
                    (1024, 768)
                } else {
                    size(arg).ok_or_else(|| {
                        Error::Param(format!("layout '{spec}': expected opencv-graycode:WIDTHxHEIGHT"))
                    })?
                };
                Ok(Self::opencv_graycode(w, h))
            }
            "gray-columns" => {
                let w = arg
                    .parse()
                    .map_err(|_| Error::Param(format!("layout '{spec}': expected gray-columns:WIDTH")))?;
                Ok(Self::gray_columns(w))
            }
            _ => Err(Error::Param(format!(
                "unknown layout '{spec}': use opencv-graycode[:WxH], gray-columns:W, or a JSON layout file"
            ))),
        }
    }

    /// Checks indices are in range, frames are not used twice, bits fit the resolution.
    pub fn check(&self) -> std::result::Result<(), String> {
        let mut used = vec![false; self.frames];
        let mut mark = |i: usize, what: &str| -> std::result::Result<(), String> {
            if i >= self.frames {
                return Err(format!(
                    "{what} frame {i} is beyond the layout's {} frames",
                    self.frames
                ));
            }
            if std::mem::replace(&mut used[i], true) {
                return Err(format!("frame {i} is used twice"));
            }
            Ok(())
        };
        if self.axes.is_empty() {
            return Err("layout codes no axis".into());
        }
        for a in &self.axes {
            if a.bits == 0 || a.bits > 16 {
                return Err(format!(
                    "{} axis: {} bits (1 to 16 supported)",
                    a.axis.name(),
                    a.bits
                ));
            }
            if a.pattern.len() != a.bits as usize {
                return Err(format!(
                    "{} axis: {} pattern frames for {} bits",
                    a.axis.name(),
                    a.pattern.len(),
                    a.bits
                ));
            }
            for &i in &a.pattern {
                mark(i, "pattern")?;
            }
            if let Some(inv) = &a.inverse {
                if inv.len() != a.bits as usize {
                    return Err(format!(
                        "{} axis: {} inverse frames for {} bits",
                        a.axis.name(),
                        inv.len(),
                        a.bits
                    ));
                }
                for &i in inv {
                    mark(i, "inverse")?;
                }
            } else if self.white.is_none() || self.black.is_none() {
                return Err(format!(
                    "{} axis has no inverse frames, so the layout needs white and black frames",
                    a.axis.name()
                ));
            }
            if a.step == 0 {
                return Err("code step must be at least 1".into());
            }
        }
        if self.axes.iter().filter(|a| a.axis == Axis::Column).count() > 1
            || self.axes.iter().filter(|a| a.axis == Axis::Row).count() > 1
        {
            return Err("an axis is coded twice".into());
        }
        if let Some(w) = self.white {
            mark(w, "white")?;
        }
        if let Some(b) = self.black {
            mark(b, "black")?;
        }
        Ok(())
    }

    pub fn axis(&self, axis: Axis) -> Option<&AxisLayout> {
        self.axes.iter().find(|a| a.axis == axis)
    }

    /// The role of every frame.
    pub fn roles(&self) -> Vec<FrameRole> {
        let mut r = vec![FrameRole::Unused; self.frames];
        for a in &self.axes {
            for (k, &i) in a.pattern.iter().enumerate() {
                r[i] = FrameRole::Pattern {
                    axis: a.axis,
                    bit: k as u32,
                };
            }
            if let Some(inv) = &a.inverse {
                for (k, &i) in inv.iter().enumerate() {
                    r[i] = FrameRole::Inverse {
                        axis: a.axis,
                        bit: k as u32,
                    };
                }
            }
        }
        if let Some(w) = self.white {
            r[w] = FrameRole::White;
        }
        if let Some(b) = self.black {
            r[b] = FrameRole::Black;
        }
        r
    }

    /// The `frame_table` rows: (axis: 0 column, 1 row, −1 none; bit, most significant 0,
    /// or −1; role: 0 pattern, 1 inverse, 2 white, 3 black, −1 unused).
    pub fn frame_table(&self) -> Vec<[i16; 3]> {
        let ax = |a: Axis| if a == Axis::Column { 0 } else { 1 };
        self.roles()
            .into_iter()
            .map(|r| match r {
                FrameRole::Pattern { axis, bit } => [ax(axis), bit as i16, 0],
                FrameRole::Inverse { axis, bit } => [ax(axis), bit as i16, 1],
                FrameRole::White => [-1, -1, 2],
                FrameRole::Black => [-1, -1, 3],
                FrameRole::Unused => [-1, -1, -1],
            })
            .collect()
    }
}

/// Raw frames, 8 or 16 bits, `[frames, rows, cols]`.
#[derive(Debug, Clone, PartialEq)]
pub enum Frames {
    U8(Array3<u8>),
    U16(Array3<u16>),
}

impl Frames {
    pub fn shape(&self) -> [usize; 3] {
        let s = match self {
            Frames::U8(a) => a.shape(),
            Frames::U16(a) => a.shape(),
        };
        [s[0], s[1], s[2]]
    }
    pub fn bit_depth(&self) -> u32 {
        match self {
            Frames::U8(_) => 8,
            Frames::U16(_) => 16,
        }
    }
}

/// One capture: the frames of one station at one stage position, with their layout.
#[derive(Debug, Clone, PartialEq)]
pub struct Capture {
    pub frames: Frames,
    pub layout: FrameLayout,
}

impl Capture {
    pub fn check(&self) -> std::result::Result<(), String> {
        self.layout.check()?;
        let [f, r, c] = self.frames.shape();
        if f != self.layout.frames {
            return Err(format!(
                "{f} frames, the layout '{}' needs {}",
                self.layout.name, self.layout.frames
            ));
        }
        if r == 0 || c == 0 {
            return Err("frames are empty".into());
        }
        Ok(())
    }
}
