//! Sub-stripe decoding: stripe edges located to a fraction of a camera pixel.
//!
//! Between two neighbouring camera pixels whose codes are `n` and `n + 1`, the projector
//! edge between stripes `n` and `n + 1` is imaged. With a Gray code exactly one bit
//! flips there (with a binary code the least significant one always does), so that
//! bit's pattern − inverse difference changes sign between the two pixels; its linear
//! zero crossing places the edge at a sub-pixel position, with the exact code
//! `n + ½`. Every valid pixel between two such edges on the same surface gets its code
//! by linear interpolation between them. Edges are searched along image rows and along
//! image columns; each pixel takes the direction in which the edges lie closer (the one
//! that runs across the stripes). The differences are averaged along the stripe over
//! symmetric pairs of valid pixels (`stripe_smooth` on each side). Pixels without a bracketing pair of edges (where the
//! camera undersamples the stripes, or at the ends of a surface) get `NaN`.

use super::{AxisCode, Px};
use crate::capture::{AxisLayout, CodeKind, FrameLayout};
use ndarray::Array2;
use rayon::prelude::*;

/// Longest distance between two bracketing edges (camera pixels per stripe).
const MAX_GAP: f32 = 12.0;

#[derive(Clone, Copy)]
struct Edge {
    pos: f32,
    coord: f32,
}

/// The bit (0 = most significant) that changes between stripes `n` and `n + 1`.
fn flipping_bit(a: &AxisLayout, n: u32) -> usize {
    let bits = a.bits as usize;
    let diff = match a.code {
        CodeKind::Gray => (n ^ (n >> 1)) ^ ((n + 1) ^ ((n + 1) >> 1)),
        CodeKind::Binary => 1,
    };
    let lsb = diff.trailing_zeros() as usize;
    bits - 1 - lsb.min(bits - 1)
}

/// Interpolated codes along one line of `len` pixels; `at(i)` is the pixel's flat index.
#[allow(clippy::too_many_arguments)]
fn line<T: Px>(
    data: &[T],
    frame_len: usize,
    layout: &FrameLayout,
    a: &AxisLayout,
    code: &[u16],
    valid: &[u8],
    len: usize,
    at: impl Fn(usize) -> usize,
    perp: impl Fn(usize, isize) -> Option<usize>,
    along: usize,
    out: &mut [(f32, f32)],
) {
    let diff = |bit: usize, p: usize| -> f32 {
        let pat: i32 = data[a.pattern[bit] * frame_len + p].into();
        match &a.inverse {
            Some(inv) => (pat - Into::<i32>::into(data[inv[bit] * frame_len + p])) as f32,
            None => {
                let w: i32 = data[layout.white.expect("checked") * frame_len + p].into();
                let b: i32 = data[layout.black.expect("checked") * frame_len + p].into();
                (2 * pat - w - b) as f32
            }
        }
    };
    // the difference averaged along the stripe (across the scan) over symmetric pairs of
    // valid pixels: the finest bits on dark surfaces barely clear the noise, and pairs
    // keep the zero crossing of a slanted stripe where it is
    let avg = |bit: usize, p: usize| -> f32 {
        let (mut s, mut n) = (diff(bit, p), 1.0f32);
        for j in 1..=along as isize {
            if let (Some(q), Some(r)) = (perp(p, j), perp(p, -j)) {
                if valid[q] != 0 && valid[r] != 0 {
                    s += diff(bit, q) + diff(bit, r);
                    n += 2.0;
                }
            }
        }
        s / n
    };
    let mut edges: Vec<Edge> = Vec::new();
    for i in 0..len.saturating_sub(1) {
        let (p, q) = (at(i), at(i + 1));
        if valid[p] == 0 || valid[q] == 0 {
            continue;
        }
        let (cp, cq) = (code[p] as i32, code[q] as i32);
        if (cp - cq).abs() != 1 {
            continue;
        }
        let n = cp.min(cq) as u32;
        let bit = flipping_bit(a, n);
        let (dp, dq) = (avg(bit, p), avg(bit, q));
        if dp * dq >= 0.0 {
            continue;
        }
        let t = dp / (dp - dq);
        edges.push(Edge {
            pos: i as f32 + t,
            coord: n as f32 + 0.5,
        });
    }
    let mut k = 0usize; // first edge right of pixel i
    for (i, o) in out.iter_mut().enumerate().take(len) {
        *o = (f32::NAN, f32::INFINITY);
        while k < edges.len() && edges[k].pos <= i as f32 {
            k += 1;
        }
        if k == 0 || k == edges.len() || valid[at(i)] == 0 {
            continue;
        }
        let (l, r) = (edges[k - 1], edges[k]);
        let (gap, dc) = (r.pos - l.pos, r.coord - l.coord);
        if gap > MAX_GAP || dc.abs() != 1.0 {
            continue;
        }
        let f = l.coord + (i as f32 - l.pos) * dc / gap;
        if (f - code[at(i)] as f32).abs() > 1.0 {
            continue;
        }
        *o = (f, gap);
    }
}

/// Sub-stripe codes of one decoded axis (stripes; `NaN` where no edges bracket the pixel).
pub(super) fn sub_stripe_codes<T: Px>(
    data: &[T],
    rows: usize,
    cols: usize,
    layout: &FrameLayout,
    a: &AxisLayout,
    axis: &AxisCode,
    along: usize,
) -> Array2<f32> {
    let frame_len = rows * cols;
    let code = axis.code.as_slice().expect("standard layout");
    let valid = axis.valid.as_slice().expect("standard layout");
    let mut by_row = vec![(f32::NAN, f32::INFINITY); frame_len];
    by_row
        .par_chunks_mut(cols)
        .enumerate()
        .for_each(|(y, out)| {
            line(
                data,
                frame_len,
                layout,
                a,
                code,
                valid,
                cols,
                |x| y * cols + x,
                |i: usize, j: isize| {
                    let yy = (i / cols) as isize + j;
                    (0..rows as isize)
                        .contains(&yy)
                        .then(|| (i as isize + j * cols as isize) as usize)
                },
                along,
                out,
            );
        });
    let by_col: Vec<Vec<(f32, f32)>> = (0..cols)
        .into_par_iter()
        .map(|x| {
            let mut out = vec![(f32::NAN, f32::INFINITY); rows];
            line(
                data,
                frame_len,
                layout,
                a,
                code,
                valid,
                rows,
                |y| y * cols + x,
                |i: usize, j: isize| {
                    let xx = (i % cols) as isize + j;
                    (0..cols as isize)
                        .contains(&xx)
                        .then(|| (i as isize + j) as usize)
                },
                along,
                &mut out,
            );
            out
        })
        .collect();
    let mut fine = vec![f32::NAN; frame_len];
    fine.par_chunks_mut(cols).enumerate().for_each(|(y, out)| {
        for (x, o) in out.iter_mut().enumerate() {
            let (r, c) = (by_row[y * cols + x], by_col[x][y]);
            *o = if c.1 < r.1 { c.0 } else { r.0 };
        }
    });
    Array2::from_shape_vec((rows, cols), fine).expect("sizes")
}
