//! A small software renderer for pictures a user checks at a glance: shaded triangle
//! meshes (Gouraud, two-sided Lambert with a head light and a fill light) and lines, both
//! depth-tested, through a pinhole camera. No display or GPU needed.

use crate::geometry::vec3::{add, scale, unit_recip as unit};
use crate::geometry::{cross, dot, sub};

/// A pinhole camera looking from `eye` at `target`, `up` roughly up in the picture.
#[derive(Debug, Clone, Copy)]
pub struct View {
    pub eye: [f64; 3],
    pub target: [f64; 3],
    pub up: [f64; 3],
    /// Vertical field of view (radians).
    pub fov: f64,
}

/// An RGB picture with a depth buffer.
pub struct Canvas {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
    depth: Vec<f32>,
    /// Camera axes: right, down, forward, and the focal length in pixels.
    axes: [[f64; 3]; 3],
    eye: [f64; 3],
    focal: f64,
}

impl Canvas {
    pub fn new(width: usize, height: usize, view: &View, background: [u8; 3]) -> Canvas {
        let f = unit(sub(view.target, view.eye));
        let r = unit(cross(f, view.up));
        let d = cross(f, r);
        Canvas {
            width,
            height,
            rgb: background
                .iter()
                .copied()
                .cycle()
                .take(3 * width * height)
                .collect(),
            depth: vec![f32::INFINITY; width * height],
            axes: [r, d, f],
            eye: view.eye,
            focal: 0.5 * height as f64 / (0.5 * view.fov).tan(),
        }
    }

    /// Pixel coordinates and depth of a world point (depth ≤ 0: behind the camera).
    fn project(&self, p: [f64; 3]) -> [f64; 3] {
        let q = sub(p, self.eye);
        let z = dot(q, self.axes[2]);
        let zi = if z > 1e-9 { 1.0 / z } else { 0.0 };
        [
            0.5 * self.width as f64 + self.focal * dot(q, self.axes[0]) * zi,
            0.5 * self.height as f64 + self.focal * dot(q, self.axes[1]) * zi,
            z,
        ]
    }

    /// Draws a triangle mesh in `colour`, shaded by its vertex normals.
    pub fn mesh(&mut self, v: &[[f64; 3]], tris: &[[u32; 3]], colour: [f64; 3]) {
        let mut normal = vec![[0.0; 3]; v.len()];
        for t in tris {
            let (a, b, c) = (v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]);
            let n = cross(sub(b, a), sub(c, a));
            for &i in t {
                normal[i as usize] = add(normal[i as usize], n);
            }
        }
        let light = [
            unit(add(scale(self.axes[2], -1.0), scale(self.axes[1], -0.4))),
            unit(add(self.axes[0], scale(self.axes[2], -0.3))),
        ];
        let shade: Vec<[f64; 3]> = normal
            .iter()
            .map(|n| {
                let n = unit(*n);
                let l = 0.25 + 0.65 * dot(n, light[0]).abs() + 0.2 * dot(n, light[1]).abs();
                colour.map(|c| (c * l).min(1.0))
            })
            .collect();
        let p: Vec<[f64; 3]> = v.iter().map(|&q| self.project(q)).collect();
        for t in tris {
            let [a, b, c] = t.map(|i| i as usize);
            if p[a][2] <= 0.0 || p[b][2] <= 0.0 || p[c][2] <= 0.0 {
                continue;
            }
            self.triangle([p[a], p[b], p[c]], [shade[a], shade[b], shade[c]]);
        }
    }

    fn triangle(&mut self, p: [[f64; 3]; 3], col: [[f64; 3]; 3]) {
        let area =
            (p[1][0] - p[0][0]) * (p[2][1] - p[0][1]) - (p[2][0] - p[0][0]) * (p[1][1] - p[0][1]);
        if area.abs() < 1e-12 {
            return;
        }
        let xmin = p
            .iter()
            .map(|q| q[0])
            .fold(f64::INFINITY, f64::min)
            .floor()
            .max(0.0) as usize;
        let ymin = p
            .iter()
            .map(|q| q[1])
            .fold(f64::INFINITY, f64::min)
            .floor()
            .max(0.0) as usize;
        let xmax = (p
            .iter()
            .map(|q| q[0])
            .fold(f64::NEG_INFINITY, f64::max)
            .ceil() as isize)
            .min(self.width as isize - 1);
        let ymax = (p
            .iter()
            .map(|q| q[1])
            .fold(f64::NEG_INFINITY, f64::max)
            .ceil() as isize)
            .min(self.height as isize - 1);
        if xmax < 0 || ymax < 0 {
            return;
        }
        for y in ymin..=ymax as usize {
            for x in xmin..=xmax as usize {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let w0 = ((p[1][0] - px) * (p[2][1] - py) - (p[2][0] - px) * (p[1][1] - py)) / area;
                let w1 = ((p[2][0] - px) * (p[0][1] - py) - (p[0][0] - px) * (p[2][1] - py)) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                // perspective-correct depth: interpolate 1/z
                let iz = w0 / p[0][2] + w1 / p[1][2] + w2 / p[2][2];
                let z = (1.0 / iz) as f32;
                let k = y * self.width + x;
                if z >= self.depth[k] {
                    continue;
                }
                self.depth[k] = z;
                for c in 0..3 {
                    let v = w0 * col[0][c] + w1 * col[1][c] + w2 * col[2][c];
                    self.rgb[3 * k + c] = (v.clamp(0.0, 1.0) * 255.0).round() as u8;
                }
            }
        }
    }

    /// Draws line segments in `colour`, depth-tested (a small bias keeps lines on a
    /// surface visible).
    pub fn lines(&mut self, v: &[[f64; 3]], segs: &[[u32; 2]], colour: [u8; 3]) {
        for s in segs {
            let (a, b) = (
                self.project(v[s[0] as usize]),
                self.project(v[s[1] as usize]),
            );
            if a[2] <= 0.0 || b[2] <= 0.0 {
                continue;
            }
            let n = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).clamp(1, 4096);
            for i in 0..=n {
                let t = i as f64 / n as f64;
                let (x, y) = (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]));
                let z = (1.0 / ((1.0 - t) / a[2] + t / b[2])) as f32;
                if x < 0.0 || y < 0.0 {
                    continue;
                }
                let (xi, yi) = (x as usize, y as usize);
                if xi >= self.width || yi >= self.height {
                    continue;
                }
                let k = yi * self.width + xi;
                if z > self.depth[k] * 1.002 {
                    continue;
                }
                self.depth[k] = self.depth[k].min(z);
                self.rgb[3 * k..3 * k + 3].copy_from_slice(&colour);
            }
        }
    }

    /// Writes `text` (ASCII; others as `?`) with its top left corner at pixel (x, y), each
    /// pixel of the 8 × 8 font (font8x8) `scale` pixels wide, over whatever is there.
    pub fn text(&mut self, x: usize, y: usize, text: &str, colour: [u8; 3], scale: usize) {
        use font8x8::UnicodeFonts;
        for (i, ch) in text.chars().enumerate() {
            let glyph = font8x8::BASIC_FONTS
                .get(ch)
                .or_else(|| font8x8::BASIC_FONTS.get('?'))
                .unwrap_or([0; 8]);
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits >> col & 1 == 0 {
                        continue;
                    }
                    for dy in 0..scale {
                        for dx in 0..scale {
                            let px = x + (8 * i + col) * scale + dx;
                            let py = y + row * scale + dy;
                            if px < self.width && py < self.height {
                                let k = 3 * (py * self.width + px);
                                self.rgb[k..k + 3].copy_from_slice(&colour);
                            }
                        }
                    }
                }
            }
        }
    }

    /// Lays `top` over this picture wherever it drew something, `opacity` of it showing (0:
    /// none, 1: all): a translucent layer over whatever lies behind it or in front of it.
    pub fn overlay(&mut self, top: &Canvas, opacity: f64) {
        assert_eq!((self.width, self.height), (top.width, top.height));
        for k in 0..self.width * self.height {
            if top.depth[k].is_finite() {
                for c in 3 * k..3 * k + 3 {
                    let (a, b) = (f64::from(self.rgb[c]), f64::from(top.rgb[c]));
                    self.rgb[c] = ((1.0 - opacity) * a + opacity * b).round() as u8;
                }
                self.depth[k] = self.depth[k].min(top.depth[k]);
            }
        }
    }

    /// Places `other` to the right of this picture (same height).
    pub fn beside(&self, other: &Canvas) -> (usize, usize, Vec<u8>) {
        Canvas::row(&[self, other])
    }

    /// The pictures side by side, left to right, on white (width, height, RGB).
    pub fn row(pictures: &[&Canvas]) -> (usize, usize, Vec<u8>) {
        let w: usize = pictures.iter().map(|c| c.width).sum();
        let h = pictures.iter().map(|c| c.height).max().unwrap_or(0);
        let mut out = vec![255u8; 3 * w * h];
        for y in 0..h {
            let mut x0 = 0;
            for c in pictures {
                if y < c.height {
                    let row = &c.rgb[3 * y * c.width..3 * (y + 1) * c.width];
                    out[3 * (y * w + x0)..3 * (y * w + x0 + c.width)].copy_from_slice(row);
                }
                x0 += c.width;
            }
        }
        (w, h, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A translucent layer blends its colour into the pixels it covers and no others.
    #[test]
    fn an_overlay_blends_only_where_it_drew() {
        let view = View {
            eye: [0.0, 0.0, -10.0],
            target: [0.0; 3],
            up: [0.0, 1.0, 0.0],
            fov: 0.5,
        };
        let mut base = Canvas::new(40, 40, &view, [0, 0, 0]);
        let mut top = Canvas::new(40, 40, &view, [9, 9, 9]);
        let sq = [
            [-1.0, -1.0, 0.0],
            [1.0, -1.0, 0.0],
            [1.0, 1.0, 0.0],
            [-1.0, 1.0, 0.0],
        ];
        top.mesh(&sq, &[[0, 1, 2], [0, 2, 3]], [1.0, 1.0, 1.0]);
        let lit = top.rgb[3 * (20 * 40 + 20)];
        assert!(lit > 100, "the square is lit ({lit})");
        base.overlay(&top, 0.25);
        let centre = base.rgb[3 * (20 * 40 + 20)];
        assert_eq!(centre, (0.25 * f64::from(lit)).round() as u8);
        assert_eq!(
            base.rgb[0], 0,
            "a corner the square does not cover keeps its colour"
        );
    }

    /// A unit square facing the camera fills the pixels it should, nearer surfaces win.
    #[test]
    fn a_square_in_front_of_the_camera() {
        let view = View {
            eye: [0.0, 0.0, -10.0],
            target: [0.0; 3],
            up: [0.0, -1.0, 0.0],
            fov: 2.0 * (0.5f64).atan(), // a 10-wide window at distance 10
        };
        let mut c = Canvas::new(100, 100, &view, [0, 0, 0]);
        let v = [
            [-2.5, -2.5, 0.0],
            [2.5, -2.5, 0.0],
            [2.5, 2.5, 0.0],
            [-2.5, 2.5, 0.0],
        ];
        c.mesh(&v, &[[0, 1, 2], [0, 2, 3]], [1.0, 0.0, 0.0]);
        let lit = (0..100 * 100).filter(|&k| c.rgb[3 * k] > 0).count();
        // 5 × 5 of a 10 × 10 window: a quarter of the pixels
        assert!((lit as i64 - 2500).abs() < 150, "{lit}");
        // a nearer green square over the left half hides the red there
        let w = [
            [-2.5, -2.5, -1.0],
            [0.0, -2.5, -1.0],
            [0.0, 2.5, -1.0],
            [-2.5, 2.5, -1.0],
        ];
        c.mesh(&w, &[[0, 1, 2], [0, 2, 3]], [0.0, 1.0, 0.0]);
        let k = 50 * 100 + 40;
        assert!(c.rgb[3 * k + 1] > 0 && c.rgb[3 * k] == 0);
        // a line behind the red square is hidden, one in front is drawn
        c.lines(&[[1.0, -1.0, 1.0], [1.0, 1.0, 1.0]], &[[0, 1]], [0, 0, 255]);
        assert!(c.rgb[3 * (50 * 100 + 61) + 2] == 0);
        c.lines(
            &[[1.0, -1.0, -2.0], [1.0, 1.0, -2.0]],
            &[[0, 1]],
            [0, 0, 255],
        );
        let col = (0..100)
            .filter(|&x| c.rgb[3 * (50 * 100 + x) + 2] == 255)
            .count();
        assert!(col >= 1);
    }
}
