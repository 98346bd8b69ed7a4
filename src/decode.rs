//! Decode: per-pixel Gray code → space code (projector column and/or row).
//!
//! Each bit compares its pattern frame with its inverse (or, without inverses, with the
//! mean of the white and black frames). A pixel is *lit* when white − black exceeds the
//! shadow threshold; one bit is *reliable* when |pattern − inverse| exceeds the contrast
//! threshold (OpenCV's defaults: 40 and 5 grey levels for 8-bit frames). An axis is valid
//! at a pixel when the pixel is lit and every bit of that axis is reliable; the pixel
//! needs only the axes that triangulation uses.
//!
//! The work goes band by band (a few image rows, all frames: cache-sized), bit by bit
//! over the band in straight loops the compiler vectorises, bands in parallel (rayon).
//! The result does not depend on the thread count.

use crate::capture::{Axis, Capture, CodeKind, FrameLayout, Frames};
use crate::error::{Error, Result};
use ndarray::Array2;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Decode parameters (grey levels of the stored frames).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DecodeParams {
    /// A pixel is lit when white − black > this (needs white and black frames).
    pub shadow_threshold: f64,
    /// A bit is reliable when |pattern − inverse| > this.
    pub contrast_threshold: f64,
}

impl DecodeParams {
    /// OpenCV's defaults scaled to the bit depth (40 and 5 grey levels at 8 bits).
    pub fn defaults_for(bit_depth: u32) -> Self {
        let s = if bit_depth > 8 { 257.0 } else { 1.0 };
        DecodeParams {
            shadow_threshold: 40.0 * s,
            contrast_threshold: 5.0 * s,
        }
    }
    pub const KEYS: [&'static str; 2] = ["shadow_threshold", "contrast_threshold"];

    /// Applies `KEY=VALUE` settings.
    pub fn set(&mut self, key: &str, value: &str) -> Result<()> {
        let v: f64 = value
            .parse()
            .ok()
            .filter(|v: &f64| v.is_finite() && *v >= 0.0)
            .ok_or_else(|| {
                Error::Param(format!(
                    "decode parameter {key}={value}: expected a number ≥ 0"
                ))
            })?;
        match key {
            "shadow_threshold" => self.shadow_threshold = v,
            "contrast_threshold" => self.contrast_threshold = v,
            _ => {
                return Err(Error::Param(format!(
                    "unknown decode parameter '{key}' (known: {})",
                    Self::KEYS.join(", ")
                )))
            }
        }
        Ok(())
    }
}

/// The decoded code of one axis.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisCode {
    pub axis: Axis,
    /// Binary space code (the stripe index), `[rows, cols]`; 0 where not valid.
    pub code: Array2<u16>,
    /// 1 where every bit of this axis is reliable and the pixel is lit.
    pub valid: Array2<u8>,
}

/// Decode output for one capture.
#[derive(Debug, Clone, PartialEq)]
pub struct Decoded {
    pub axes: Vec<AxisCode>,
    /// 1 where the pixel is lit (white − black > shadow threshold).
    pub lit: Array2<u8>,
    /// white − black (grey levels), or the mean |pattern − inverse| without white/black.
    pub contrast: Array2<f32>,
    /// 1 where the pixel is lit and every decoded axis is valid.
    pub valid: Array2<u8>,
}

impl Decoded {
    pub fn axis(&self, axis: Axis) -> Option<&AxisCode> {
        self.axes.iter().find(|a| a.axis == axis)
    }
    pub fn shape(&self) -> (usize, usize) {
        self.valid.dim()
    }
}

/// Rows per band: all frames of a band stay in L2.
const BAND_ROWS: usize = 8;

struct Band {
    codes: Vec<Vec<u16>>,
    valids: Vec<Vec<u8>>,
    lit: Vec<u8>,
    contrast: Vec<f32>,
    valid: Vec<u8>,
}

trait Px: Copy + Send + Sync + Into<i32> {}
impl Px for u8 {}
impl Px for u16 {}

fn decode_band<T: Px>(
    data: &[T],
    frame_len: usize,
    start: usize,
    n: usize,
    layout: &FrameLayout,
    p: &DecodeParams,
) -> Band {
    let frame = |i: usize| &data[i * frame_len + start..i * frame_len + start + n];
    // white + black, and lit
    let mut lit = vec![1u8; n];
    let mut contrast = vec![0f32; n];
    let mut wb_sum: Option<Vec<i32>> = None;
    if let (Some(w), Some(b)) = (layout.white, layout.black) {
        let (w, b) = (frame(w), frame(b));
        let t = p.shadow_threshold.floor() as i32;
        let mut sum = vec![0i32; n];
        for i in 0..n {
            let (wi, bi): (i32, i32) = (w[i].into(), b[i].into());
            let d = wi - bi;
            lit[i] = (d > t) as u8;
            contrast[i] = d as f32;
            sum[i] = wi + bi;
        }
        wb_sum = Some(sum);
    }
    let t2 = (2.0 * p.contrast_threshold).floor() as i32;
    let mut codes = Vec::new();
    let mut valids = Vec::new();
    let mut margin_sum = vec![0i32; if wb_sum.is_none() { n } else { 0 }];
    let mut valid = lit.clone();
    for a in &layout.axes {
        let mut g = vec![0u16; n];
        let mut ok = lit.clone();
        for k in 0..a.bits as usize {
            let pat = frame(a.pattern[k]);
            match &a.inverse {
                Some(inv) => {
                    let inv = frame(inv[k]);
                    for i in 0..n {
                        let (pv, qv): (i32, i32) = (pat[i].into(), inv[i].into());
                        let d = 2 * (pv - qv);
                        g[i] = (g[i] << 1) | (d > 0) as u16;
                        ok[i] &= (d.abs() > t2) as u8;
                    }
                    if !margin_sum.is_empty() {
                        for i in 0..n {
                            let (pv, qv): (i32, i32) = (pat[i].into(), inv[i].into());
                            margin_sum[i] += (pv - qv).abs();
                        }
                    }
                }
                None => {
                    let r = wb_sum
                        .as_ref()
                        .expect("checked: no inverse needs white+black");
                    for i in 0..n {
                        let pv: i32 = pat[i].into();
                        let d = 2 * pv - r[i];
                        g[i] = (g[i] << 1) | (d > 0) as u16;
                        ok[i] &= (d.abs() > t2) as u8;
                    }
                }
            }
        }
        if a.code == CodeKind::Gray {
            for v in g.iter_mut() {
                let mut b = *v;
                b ^= b >> 1;
                b ^= b >> 2;
                b ^= b >> 4;
                b ^= b >> 8;
                *v = b;
            }
        }
        for i in 0..n {
            g[i] *= ok[i] as u16;
            valid[i] &= ok[i];
        }
        codes.push(g);
        valids.push(ok);
    }
    if !margin_sum.is_empty() {
        let bits: u32 = layout.axes.iter().map(|a| a.bits).sum();
        for i in 0..n {
            contrast[i] = margin_sum[i] as f32 / bits.max(1) as f32;
        }
    }
    Band {
        codes,
        valids,
        lit,
        contrast,
        valid,
    }
}

fn decode_typed<T: Px>(
    data: &[T],
    rows: usize,
    cols: usize,
    layout: &FrameLayout,
    p: &DecodeParams,
) -> Decoded {
    let frame_len = rows * cols;
    let bands: Vec<Band> = (0..rows.div_ceil(BAND_ROWS))
        .into_par_iter()
        .map(|b| {
            let r0 = b * BAND_ROWS;
            let r1 = (r0 + BAND_ROWS).min(rows);
            decode_band(data, frame_len, r0 * cols, (r1 - r0) * cols, layout, p)
        })
        .collect();
    let cat_u8 = |f: &dyn Fn(&Band) -> &Vec<u8>| -> Array2<u8> {
        let mut v = Vec::with_capacity(frame_len);
        for b in &bands {
            v.extend_from_slice(f(b));
        }
        Array2::from_shape_vec((rows, cols), v).expect("band sizes add up")
    };
    let mut axes = Vec::new();
    for (j, a) in layout.axes.iter().enumerate() {
        let mut code = Vec::with_capacity(frame_len);
        for b in &bands {
            code.extend_from_slice(&b.codes[j]);
        }
        axes.push(AxisCode {
            axis: a.axis,
            code: Array2::from_shape_vec((rows, cols), code).expect("band sizes add up"),
            valid: cat_u8(&|b| &b.valids[j]),
        });
    }
    let mut contrast = Vec::with_capacity(frame_len);
    for b in &bands {
        contrast.extend_from_slice(&b.contrast);
    }
    Decoded {
        axes,
        lit: cat_u8(&|b| &b.lit),
        contrast: Array2::from_shape_vec((rows, cols), contrast).expect("band sizes add up"),
        valid: cat_u8(&|b| &b.valid),
    }
}

/// Decodes a capture. The capture must match its layout ([`Capture::check`]).
pub fn decode(capture: &Capture, params: &DecodeParams) -> std::result::Result<Decoded, String> {
    capture.check()?;
    let [_, rows, cols] = capture.frames.shape();
    Ok(match &capture.frames {
        Frames::U8(a) => {
            let owned;
            let s = match a.as_slice() {
                Some(s) => s,
                None => {
                    owned = a.as_standard_layout().to_owned();
                    owned.as_slice().expect("standard layout")
                }
            };
            decode_typed(s, rows, cols, &capture.layout, params)
        }
        Frames::U16(a) => {
            let owned;
            let s = match a.as_slice() {
                Some(s) => s,
                None => {
                    owned = a.as_standard_layout().to_owned();
                    owned.as_slice().expect("standard layout")
                }
            };
            decode_typed(s, rows, cols, &capture.layout, params)
        }
    })
}
