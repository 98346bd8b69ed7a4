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

use crate::capture::{Axis, AxisLayout, Capture, CodeKind, FrameLayout, Frames};
use ndarray::Array2;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

mod substripe;

/// Decode parameters (grey levels of the stored frames).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DecodeParams {
    /// A pixel is lit when white − black > this (needs white and black frames).
    pub shadow_threshold: f64,
    /// A bit is reliable when |pattern − inverse| > this.
    pub contrast_threshold: f64,
    /// Spike filter: a code that differs from the median of the valid codes in its 3×3
    /// neighbourhood by more than this many stripes is rejected (decoding errors in
    /// high bits show as isolated spikes). Negative: off.
    #[serde(default = "default_jump")]
    pub max_code_jump: f64,
    /// The spike filter needs at least this many valid neighbours (of 8) to keep a pixel.
    #[serde(default = "default_support")]
    pub min_support: u32,
    /// Code smoothing: each valid code is replaced by the mean of the valid codes within
    /// this many pixels that lie on the same surface (within 2 stripes of it), giving a
    /// fractional code below the stripe quantisation. 0: off.
    #[serde(default)]
    pub smooth_radius: u32,
    /// Along-stripe averaging: each bit's pattern − inverse difference is averaged over
    /// 2·L+1 pixels along the stripes (direction found per axis from a first decode;
    /// off where stripes run diagonally), and the contrast threshold is scaled by
    /// 1/√(samples). Raises the signal-to-noise ratio of the finest bits on dark
    /// surfaces without blurring across stripes. 0: off.
    #[serde(default)]
    pub stripe_smooth: u32,
    /// Sub-stripe decoding: stripe edges located at the sign change of the flipping
    /// bit's pattern − inverse difference between neighbouring pixels, codes interpolated
    /// between edges (see `substripe`). Pixels without bracketing edges get the smoothed
    /// integer code (`smooth_radius`), or none when that is 0.
    #[serde(default)]
    pub sub_stripe: bool,
}

fn default_jump() -> f64 {
    -1.0
}
fn default_support() -> u32 {
    0
}

/// The defaults for 8-bit captures.
impl Default for DecodeParams {
    fn default() -> Self {
        Self::defaults_for(8)
    }
}

impl DecodeParams {
    /// The defaults, scaled to the bit depth (grey levels given for 8 bits). Chosen by
    /// measurement on the real procam-chessboard captures, whose black squares return
    /// only ~8 grey levels between white and black: OpenCV's thresholds (40, 5) reject
    /// every black square, these keep them with along-stripe averaging and reject
    /// decoding spikes instead (see docs/pipeline.md).
    pub fn defaults_for(bit_depth: u32) -> Self {
        let s = if bit_depth > 8 { 257.0 } else { 1.0 };
        DecodeParams {
            shadow_threshold: 4.0 * s,
            contrast_threshold: 1.0 * s,
            max_code_jump: 1.0,
            min_support: 3,
            smooth_radius: 1,
            stripe_smooth: 3,
            sub_stripe: true,
        }
    }

    /// OpenCV `GrayCodePattern`'s decoding: white − black > 40, every bit
    /// |pattern − inverse| > 5 (grey levels at 8 bits), no filtering or smoothing.
    pub fn opencv_for(bit_depth: u32) -> Self {
        let s = if bit_depth > 8 { 257.0 } else { 1.0 };
        DecodeParams {
            shadow_threshold: 40.0 * s,
            contrast_threshold: 5.0 * s,
            max_code_jump: -1.0,
            min_support: 0,
            smooth_radius: 0,
            stripe_smooth: 0,
            sub_stripe: false,
        }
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
    /// Smoothed, fractional code (stripes) where valid, NaN elsewhere; present when
    /// `smooth_radius` > 0. Triangulation prefers it to the integer code.
    pub fine: Option<Array2<f32>>,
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

/// One band's share of the outputs.
struct BandOut<'a> {
    codes: Vec<&'a mut [u16]>,
    valids: Vec<&'a mut [u8]>,
    lit: &'a mut [u8],
    contrast: &'a mut [f32],
}

trait Px: Copy + Send + Sync + Into<i32> {
    /// One bit from pattern vs inverse: shifts it into `g`, clears `ok` where
    /// |pattern − inverse| ≤ t. Straight loops in the narrowest integer type.
    fn bit_step(pat: &[Self], inv: &[Self], t: i32, g: &mut [u16], ok: &mut [u16]);
}
impl Px for u8 {
    #[inline(always)]
    fn bit_step(pat: &[u8], inv: &[u8], t: i32, g: &mut [u16], ok: &mut [u16]) {
        let t = t.clamp(-1, 255) as i16;
        let n = g.len().min(ok.len()).min(pat.len()).min(inv.len());
        let (pat, inv, g, ok) = (&pat[..n], &inv[..n], &mut g[..n], &mut ok[..n]);
        for i in 0..n {
            let d = pat[i] as i16 - inv[i] as i16;
            g[i] = (g[i] << 1) | (d > 0) as u16;
            ok[i] &= (d.abs() > t) as u16;
        }
    }
}
impl Px for u16 {
    #[inline(always)]
    fn bit_step(pat: &[u16], inv: &[u16], t: i32, g: &mut [u16], ok: &mut [u16]) {
        let n = g.len().min(ok.len()).min(pat.len()).min(inv.len());
        let (pat, inv, g, ok) = (&pat[..n], &inv[..n], &mut g[..n], &mut ok[..n]);
        for i in 0..n {
            let d = pat[i] as i32 - inv[i] as i32;
            g[i] = (g[i] << 1) | (d > 0) as u16;
            ok[i] &= (d.abs() > t) as u16;
        }
    }
}

/// Direction along which an axis's stripes run in the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Along {
    None,
    X,
    Y,
}

/// `2·pattern − reference` of bit `k` of axis `a` along image row `row`, into `out`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn raw_diff<T: Px>(
    data: &[T],
    frame_len: usize,
    cols: usize,
    layout: &FrameLayout,
    a: &AxisLayout,
    k: usize,
    row: usize,
    out: &mut [i32],
) {
    let fr = |i: usize| &data[i * frame_len + row * cols..i * frame_len + (row + 1) * cols];
    let pat = fr(a.pattern[k]);
    match &a.inverse {
        Some(inv) => {
            let q = fr(inv[k]);
            for i in 0..cols {
                let (pv, qv): (i32, i32) = (pat[i].into(), q[i].into());
                out[i] = 2 * (pv - qv);
            }
        }
        None => {
            let (w, b) = (
                fr(layout.white.expect("checked")),
                fr(layout.black.expect("checked")),
            );
            for i in 0..cols {
                let (pv, wv, bv): (i32, i32, i32) = (pat[i].into(), w[i].into(), b[i].into());
                out[i] = 2 * pv - wv - bv;
            }
        }
    }
}

/// Decodes one axis over a band with along-stripe averaging of the differences.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn decode_axis_smoothed<T: Px>(
    data: &[T],
    frame_len: usize,
    rows: usize,
    cols: usize,
    r0: usize,
    r1: usize,
    layout: &FrameLayout,
    a: &AxisLayout,
    along: Along,
    half: usize,
    t: f64,
    g: &mut [u16],
    ok: &mut [u8],
) {
    // rows of differences needed: the band, plus `half` above and below when averaging along y
    let (lo, hi) = match along {
        Along::Y => (r0.saturating_sub(half), (r1 + half).min(rows)),
        _ => (r0, r1),
    };
    let mut diff = vec![0i32; (hi - lo) * cols];
    let mut acc = vec![0i32; cols];
    // the threshold on a sum of m samples is 2·t·√m (t per sample; d is 2·(p − q))
    let thr: Vec<i64> = (0..=2 * half + 1)
        .map(|m| (2.0 * t * (m as f64).sqrt()).floor() as i64)
        .collect();
    // along x, the ends of a row average fewer samples
    let thx: Vec<i32> = (0..cols)
        .map(|i| thr[(i.min(half) + (cols - 1 - i).min(half) + 1).min(2 * half + 1)] as i32)
        .collect();
    for k in 0..a.bits as usize {
        for r in lo..hi {
            raw_diff(
                data,
                frame_len,
                cols,
                layout,
                a,
                k,
                r,
                &mut diff[(r - lo) * cols..(r - lo + 1) * cols],
            );
        }
        for r in r0..r1 {
            let base = (r - r0) * cols;
            let full = match along {
                Along::X => {
                    let row = &diff[(r - lo) * cols..(r - lo + 1) * cols];
                    acc.copy_from_slice(row);
                    for s in 1..=half.min(cols - 1) {
                        for (x, &y) in acc[..cols - s].iter_mut().zip(&row[s..]) {
                            *x += y;
                        }
                        for (x, &y) in acc[s..].iter_mut().zip(&row[..cols - s]) {
                            *x += y;
                        }
                    }
                    None
                }
                _ => {
                    // sliding window over rows a0..a1
                    let (a0, a1) = (r.saturating_sub(half), (r + half + 1).min(rows));
                    if r == r0 {
                        acc.copy_from_slice(&diff[(a0 - lo) * cols..(a0 - lo + 1) * cols]);
                        for rr in a0 + 1..a1 {
                            for (x, &y) in acc
                                .iter_mut()
                                .zip(&diff[(rr - lo) * cols..(rr - lo + 1) * cols])
                            {
                                *x += y;
                            }
                        }
                    } else {
                        if r + half < rows {
                            let add = r + half;
                            for (x, &y) in acc
                                .iter_mut()
                                .zip(&diff[(add - lo) * cols..(add - lo + 1) * cols])
                            {
                                *x += y;
                            }
                        }
                        if r > half {
                            let sub = r - half - 1;
                            for (x, &y) in acc
                                .iter_mut()
                                .zip(&diff[(sub - lo) * cols..(sub - lo + 1) * cols])
                            {
                                *x -= y;
                            }
                        }
                    }
                    Some(thr[a1 - a0])
                }
            };
            let gb = &mut g[base..base + cols];
            let ob = &mut ok[base..base + cols];
            match full {
                Some(th) => {
                    let th = th as i32;
                    for i in 0..cols {
                        let d = acc[i];
                        gb[i] = (gb[i] << 1) | (d > 0) as u16;
                        ob[i] &= (d.abs() > th) as u8;
                    }
                }
                None => {
                    for i in 0..cols {
                        let d = acc[i];
                        gb[i] = (gb[i] << 1) | (d > 0) as u16;
                        ob[i] &= (d.abs() > thx[i]) as u8;
                    }
                }
            }
        }
    }
}

/// `decode_band` compiled for AVX2, chosen at run time where the processor has it.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn decode_band_avx2<T: Px>(
    data: &[T],
    frame_len: usize,
    start: usize,
    n: usize,
    layout: &FrameLayout,
    p: &DecodeParams,
    dirs: &[Along],
    geom: (usize, usize, usize, usize),
    out: BandOut<'_>,
) {
    decode_band(data, frame_len, start, n, layout, p, dirs, geom, out)
}

#[allow(clippy::too_many_arguments)]
fn decode_band_best<T: Px>(
    data: &[T],
    frame_len: usize,
    start: usize,
    n: usize,
    layout: &FrameLayout,
    p: &DecodeParams,
    dirs: &[Along],
    geom: (usize, usize, usize, usize),
    out: BandOut<'_>,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the processor supports AVX2 (checked just above).
            return unsafe {
                decode_band_avx2(data, frame_len, start, n, layout, p, dirs, geom, out)
            };
        }
    }
    decode_band(data, frame_len, start, n, layout, p, dirs, geom, out)
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn decode_band<T: Px>(
    data: &[T],
    frame_len: usize,
    start: usize,
    n: usize,
    layout: &FrameLayout,
    p: &DecodeParams,
    dirs: &[Along],
    geom: (usize, usize, usize, usize),
    out: BandOut<'_>,
) {
    let frame = |i: usize| &data[i * frame_len + start..i * frame_len + start + n];
    let BandOut {
        mut codes,
        mut valids,
        lit,
        contrast,
    } = out;
    // white − black: lit mask and contrast; white + black: the reference without inverses
    let mut wb_sum: Option<Vec<i32>> = None;
    if let (Some(w), Some(b)) = (layout.white, layout.black) {
        let (w, b) = (frame(w), frame(b));
        let t = p.shadow_threshold.floor() as i32;
        let need_sum = layout.axes.iter().any(|a| a.inverse.is_none());
        let mut sum = vec![0i32; if need_sum { n } else { 0 }];
        for i in 0..n {
            let (wi, bi): (i32, i32) = (w[i].into(), b[i].into());
            let d = wi - bi;
            lit[i] = (d > t) as u8;
            contrast[i] = d as f32;
        }
        if need_sum {
            for i in 0..n {
                let (wi, bi): (i32, i32) = (w[i].into(), b[i].into());
                sum[i] = wi + bi;
            }
            wb_sum = Some(sum);
        }
    } else {
        lit.iter_mut().for_each(|v| *v = 1);
        contrast.iter_mut().for_each(|v| *v = 0.0);
    }
    let mut margin_sum = vec![
        0i32;
        if layout.white.is_none() || layout.black.is_none() {
            n
        } else {
            0
        }
    ];
    let mut okw = vec![0u16; n];
    for (ai, a) in layout.axes.iter().enumerate() {
        let g = &mut *codes[ai];
        let valid = &mut *valids[ai];
        g.iter_mut().for_each(|v| *v = 0);
        if dirs[ai] != Along::None {
            valid.copy_from_slice(lit);
            let (rows, cols, r0, r1) = geom;
            decode_axis_smoothed(
                data,
                frame_len,
                rows,
                cols,
                r0,
                r1,
                layout,
                a,
                dirs[ai],
                p.stripe_smooth as usize,
                p.contrast_threshold,
                g,
                valid,
            );
            for (v, &o) in okw.iter_mut().zip(valid.iter()) {
                *v = o as u16;
            }
        } else {
            for (v, &l) in okw.iter_mut().zip(lit.iter()) {
                *v = l as u16;
            }
            let t = p.contrast_threshold.floor() as i32;
            let t2 = (2.0 * p.contrast_threshold).floor() as i32;
            for k in 0..a.bits as usize {
                let pat = frame(a.pattern[k]);
                match &a.inverse {
                    Some(inv) => {
                        let inv = frame(inv[k]);
                        T::bit_step(pat, inv, t, g, &mut okw);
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
                            okw[i] &= (d.abs() > t2) as u16;
                        }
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
            g[i] *= okw[i];
            valid[i] = okw[i] as u8;
        }
    }
    if !margin_sum.is_empty() {
        let bits: u32 = layout.axes.iter().map(|a| a.bits).sum();
        for i in 0..n {
            contrast[i] = margin_sum[i] as f32 / bits.max(1) as f32;
        }
    }
}

/// Along which image axis each coded axis's stripes run, from a plain decode: the
/// direction in which the code changes least, if it changes at least 3× less.
fn stripe_directions(d: &Decoded) -> Vec<Along> {
    d.axes
        .iter()
        .map(|a| {
            let (rows, cols) = a.code.dim();
            let (mut gx, mut gy) = (0u64, 0u64);
            for r in 0..rows.saturating_sub(1) {
                for c in 0..cols.saturating_sub(1) {
                    if a.valid[(r, c)] != 0 && a.valid[(r, c + 1)] != 0 && a.valid[(r + 1, c)] != 0
                    {
                        let v = a.code[(r, c)] as i64;
                        gx += (a.code[(r, c + 1)] as i64 - v).unsigned_abs().min(4);
                        gy += (a.code[(r + 1, c)] as i64 - v).unsigned_abs().min(4);
                    }
                }
            }
            if gx * 3 < gy {
                Along::X
            } else if gy * 3 < gx {
                Along::Y
            } else {
                Along::None
            }
        })
        .collect()
}

fn decode_typed<T: Px>(
    data: &[T],
    rows: usize,
    cols: usize,
    layout: &FrameLayout,
    p: &DecodeParams,
) -> Decoded {
    let plain = vec![Along::None; layout.axes.len()];
    if p.stripe_smooth == 0 {
        return decode_pass(data, rows, cols, layout, p, &plain);
    }
    let first = decode_pass(
        data,
        rows,
        cols,
        layout,
        &DecodeParams {
            stripe_smooth: 0,
            smooth_radius: 0,
            sub_stripe: false,
            ..*p
        },
        &plain,
    );
    let dirs = stripe_directions(&first);
    decode_pass(data, rows, cols, layout, p, &dirs)
}

fn decode_pass<T: Px>(
    data: &[T],
    rows: usize,
    cols: usize,
    layout: &FrameLayout,
    p: &DecodeParams,
    dirs: &[Along],
) -> Decoded {
    let frame_len = rows * cols;
    let na = layout.axes.len();
    let mut codes: Vec<Vec<u16>> = (0..na).map(|_| vec![0u16; frame_len]).collect();
    let mut valids: Vec<Vec<u8>> = (0..na).map(|_| vec![0u8; frame_len]).collect();
    let mut lit = vec![0u8; frame_len];
    let mut contrast = vec![0f32; frame_len];
    {
        let band_len = BAND_ROWS * cols;
        let mut code_chunks: Vec<_> = codes.iter_mut().map(|c| c.chunks_mut(band_len)).collect();
        let mut valid_chunks: Vec<_> = valids.iter_mut().map(|c| c.chunks_mut(band_len)).collect();
        let outs: Vec<BandOut> = lit
            .chunks_mut(band_len)
            .zip(contrast.chunks_mut(band_len))
            .map(|(l, c)| BandOut {
                codes: code_chunks
                    .iter_mut()
                    .map(|it| it.next().expect("same length"))
                    .collect(),
                valids: valid_chunks
                    .iter_mut()
                    .map(|it| it.next().expect("same length"))
                    .collect(),
                lit: l,
                contrast: c,
            })
            .collect();
        outs.into_par_iter().enumerate().for_each(|(b, out)| {
            let r0 = b * BAND_ROWS;
            let r1 = (r0 + BAND_ROWS).min(rows);
            decode_band_best(
                data,
                frame_len,
                r0 * cols,
                (r1 - r0) * cols,
                layout,
                p,
                dirs,
                (rows, cols, r0, r1),
                out,
            );
        });
    }
    let mut axes: Vec<AxisCode> = layout
        .axes
        .iter()
        .zip(codes.into_iter().zip(valids))
        .map(|(a, (c, v))| AxisCode {
            axis: a.axis,
            code: Array2::from_shape_vec((rows, cols), c).expect("sizes"),
            valid: Array2::from_shape_vec((rows, cols), v).expect("sizes"),
            fine: None,
        })
        .collect();
    let lit = Array2::from_shape_vec((rows, cols), lit).expect("sizes");
    if p.max_code_jump >= 0.0 || p.min_support > 0 {
        for a in axes.iter_mut() {
            spike_filter(a, p);
        }
    }
    if p.sub_stripe {
        for (a, al) in axes.iter_mut().zip(&layout.axes) {
            a.fine = Some(substripe::sub_stripe_codes(
                data,
                rows,
                cols,
                layout,
                al,
                a,
                p.stripe_smooth as usize,
            ));
        }
    }
    // pixels without sub-stripe edges (or all, with sub_stripe off) get the smoothed
    // integer code; sub-stripe codes are not smoothed further (measured: averaging them
    // over 3×3 made the real board less flat, docs/pipeline.md)
    if p.smooth_radius > 0 {
        for a in axes.iter_mut() {
            let mut smoothed = smooth_codes(a, p.smooth_radius as usize);
            if let Some(sub) = a.fine.take() {
                ndarray::Zip::from(&mut smoothed)
                    .and(&sub)
                    .for_each(|s, &f| {
                        if f.is_finite() {
                            *s = f;
                        }
                    });
            }
            a.fine = Some(smoothed);
        }
    }
    // every axis's mask already includes `lit`
    let mut valid = vec![0u8; rows * cols];
    valid.par_chunks_mut(cols).enumerate().for_each(|(r, out)| {
        out.copy_from_slice(&lit.as_slice().expect("standard")[r * cols..(r + 1) * cols]);
        for a in &axes {
            for (v, &o) in out
                .iter_mut()
                .zip(&a.valid.as_slice().expect("standard")[r * cols..(r + 1) * cols])
            {
                *v &= o;
            }
        }
    });
    let valid = Array2::from_shape_vec((rows, cols), valid).expect("sizes");
    Decoded {
        axes,
        lit,
        contrast: Array2::from_shape_vec((rows, cols), contrast).expect("sizes"),
        valid,
    }
}

/// Rejects codes that disagree with their valid 3×3 neighbourhood: a code is kept when
/// at least half of the valid codes around it (itself included) lie within
/// `max_code_jump` stripes of it, and it has at least `min_support` valid neighbours.
/// Reads the unfiltered codes only, so the result does not depend on the order of work.
fn spike_filter(a: &mut AxisCode, p: &DecodeParams) {
    let (rows, cols) = a.code.dim();
    let code = a.code.as_slice().expect("standard layout");
    let valid = a.valid.as_slice().expect("standard layout");
    let jump = if p.max_code_jump >= 0.0 {
        p.max_code_jump.floor().min(65535.0) as i32
    } else {
        i32::MAX
    };
    let mut keep = vec![0u8; rows * cols];
    let jump = jump.min(65535);
    keep.par_chunks_mut(cols).enumerate().for_each(|(r, out)| {
        let crow = &code[r * cols..(r + 1) * cols];
        let vrow = &valid[r * cols..(r + 1) * cols];
        let mut n = vec![0u8; cols];
        let mut near = vec![0u8; cols];
        for_each_neighbour(rows, cols, r, 1, |rr, c0, c1, dc| {
            let nc = &code[rr * cols..(rr + 1) * cols];
            let nv = &valid[rr * cols..(rr + 1) * cols];
            let sh = |x: usize| (x as isize + dc) as usize;
            for ((((nn, ne), &cc), &v), &q) in n[c0..c1]
                .iter_mut()
                .zip(near[c0..c1].iter_mut())
                .zip(&crow[c0..c1])
                .zip(&nv[sh(c0)..sh(c1)])
                .zip(&nc[sh(c0)..sh(c1)])
            {
                let d = (q as i32 - cc as i32).abs();
                *nn += v;
                *ne += v & (d <= jump) as u8;
            }
        });
        // n and near include the pixel itself
        for c in 0..cols {
            out[c] = (vrow[c] != 0 && n[c] as u32 > p.min_support && 2 * near[c] >= n[c]) as u8;
        }
    });
    let (cs, vs) = (
        a.code.as_slice_mut().expect("standard layout"),
        a.valid.as_slice_mut().expect("standard layout"),
    );
    for (i, k) in keep.into_iter().enumerate() {
        cs[i] *= k as u16;
        vs[i] = k;
    }
}

/// Calls `f(neighbour_row, c0, c1, dc)` for every offset of the (2·rad+1)² window around
/// the pixels of row `r`: pixel `c` in `c0..c1` has its neighbour at column `c + dc` of
/// `neighbour_row` (windows clipped at the image borders).
fn for_each_neighbour(
    rows: usize,
    cols: usize,
    r: usize,
    rad: usize,
    mut f: impl FnMut(usize, usize, usize, isize),
) {
    let (r0, r1) = (r.saturating_sub(rad), (r + rad).min(rows - 1));
    for rr in r0..=r1 {
        for dc in -(rad as isize)..=(rad as isize) {
            let c0 = (-dc).max(0) as usize;
            let c1 = (cols as isize - dc.max(0)).max(c0 as isize) as usize;
            if c0 < c1 {
                f(rr, c0, c1, dc);
            }
        }
    }
}

/// Decodes a capture. The capture must match its layout ([`Capture::check`]).
pub fn decode(capture: &Capture, params: &DecodeParams) -> std::result::Result<Decoded, String> {
    capture.check()?;
    let [_, rows, cols] = capture.frames.shape();
    fn run<T: Px>(
        a: &ndarray::Array3<T>,
        rows: usize,
        cols: usize,
        l: &FrameLayout,
        p: &DecodeParams,
    ) -> Decoded {
        let a = a.as_standard_layout();
        decode_typed(a.as_slice().expect("standard layout"), rows, cols, l, p)
    }
    Ok(match &capture.frames {
        Frames::U8(a) => run(a, rows, cols, &capture.layout, params),
        Frames::U16(a) => run(a, rows, cols, &capture.layout, params),
    })
}

/// Mean of the valid codes within `r` pixels and 2 stripes of each valid code.
fn smooth_codes(a: &AxisCode, r: usize) -> Array2<f32> {
    let (rows, cols) = a.code.dim();
    let code = a.code.as_slice().expect("standard layout");
    let valid = a.valid.as_slice().expect("standard layout");
    let mut out = vec![f32::NAN; rows * cols];
    out.par_chunks_mut(cols).enumerate().for_each(|(y, orow)| {
        let crow = &code[y * cols..(y + 1) * cols];
        let vrow = &valid[y * cols..(y + 1) * cols];
        let mut sum = vec![0i32; cols];
        let mut n = vec![0i32; cols];
        for_each_neighbour(rows, cols, y, r, |rr, c0, c1, dc| {
            let nc = &code[rr * cols..(rr + 1) * cols];
            let nv = &valid[rr * cols..(rr + 1) * cols];
            let sh = |x: usize| (x as isize + dc) as usize;
            for ((((s, nn), &cc), &v), &q) in sum[c0..c1]
                .iter_mut()
                .zip(n[c0..c1].iter_mut())
                .zip(&crow[c0..c1])
                .zip(&nv[sh(c0)..sh(c1)])
                .zip(&nc[sh(c0)..sh(c1)])
            {
                let take = ((v != 0) & ((q as i32 - cc as i32).abs() <= 2)) as i32;
                *s += take * q as i32;
                *nn += take;
            }
        });
        for x in 0..cols {
            if vrow[x] != 0 {
                orow[x] = (sum[x] as f64 / n[x] as f64) as f32;
            }
        }
    });
    Array2::from_shape_vec((rows, cols), out).expect("sizes")
}
