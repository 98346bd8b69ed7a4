//! Reference objects: one or more planar chessboards with known poses in the object's
//! frame (which becomes the world frame when the object is seen by all stations).
//!
//! A single board is `chessboard:COLSxROWS:SQUARE_MM`. A rig reference is a JSON file
//! listing boards (see [`ReferenceObject`]); `rangebody simulate --calibration-captures`
//! writes one for its prism: one column of boards per face, one board per stage
//! position's view, each with its own number of columns, so that whichever boards a view
//! shows, whole or cut by the image border, are told apart by their lattice size.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// One planar chessboard of the reference object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Board {
    pub name: String,
    /// Inner corners along x and along y.
    pub cols: usize,
    pub rows: usize,
    /// Square size (mm).
    pub square: f64,
    /// Inner corner (0, 0) in the object frame (mm).
    pub origin: [f64; 3],
    /// Unit directions of the board's x (increasing i) and y (increasing j) in the object
    /// frame; x × y points into the object, away from a camera that sees the board.
    pub x_axis: [f64; 3],
    pub y_axis: [f64; 3],
}

impl Board {
    /// Corner (i, j) in the object frame.
    pub fn corner(&self, i: usize, j: usize) -> [f64; 3] {
        let (a, b) = (i as f64 * self.square, j as f64 * self.square);
        [0, 1, 2].map(|k| self.origin[k] + a * self.x_axis[k] + b * self.y_axis[k])
    }
    /// Board → object frame: the board's (x, y, x × y) axes and corner (0, 0).
    pub fn to_object(&self) -> crate::rig::Pose {
        let (x, y) = (
            nalgebra::Vector3::from(self.x_axis),
            nalgebra::Vector3::from(self.y_axis),
        );
        crate::rig::Pose {
            r: nalgebra::Matrix3::from_columns(&[x, y, x.cross(&y)]),
            t: nalgebra::Vector3::from(self.origin),
        }
    }
    /// All corners, row by row (j outer), as the detector orders them.
    pub fn corners(&self) -> Vec<[f64; 3]> {
        (0..self.rows)
            .flat_map(|j| (0..self.cols).map(move |i| (i, j)))
            .map(|(i, j)| self.corner(i, j))
            .collect()
    }
    /// Albedo of the printed board at board coordinates (squares) `(u, v)` from corner
    /// (0, 0): the cols+1 × rows+1 squares, a one-square white border, `None` beyond.
    pub fn albedo(&self, u: f64, v: f64, dark: f64, light: f64) -> Option<f64> {
        let (c, r) = (self.cols as f64, self.rows as f64);
        if u < -2.0 || v < -2.0 || u > c + 1.0 || v > r + 1.0 {
            return None;
        }
        if u < -1.0 || v < -1.0 || u > c || v > r {
            return Some(light);
        }
        // ⌊u⌋ by truncation and a step down for negatives (|u| is small here): the
        // simulator asks this for 9 points of every pixel on a board, and `f64::floor` is
        // a call into libm on baseline x86-64
        let floor = |x: f64| {
            let i = x as i64;
            i - ((i as f64) > x) as i64
        };
        let parity = (floor(u) + floor(v)).rem_euclid(2);
        Some(if parity == 0 { dark } else { light })
    }
}

/// A reference object: its boards in its own frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReferenceObject {
    pub name: String,
    /// Boards fixed to the object (poses in its frame).
    pub boards: Vec<Board>,
    /// Boards moved freely in front of each station for its intrinsics (poses unknown;
    /// only their lattice and square are used).
    #[serde(default)]
    pub handheld: Vec<Board>,
}

impl ReferenceObject {
    pub fn check(&self) -> std::result::Result<(), String> {
        if self.boards.is_empty() {
            return Err("the reference object has no boards".into());
        }
        let all: Vec<&Board> = self.boards.iter().chain(&self.handheld).collect();
        for (k, b) in all.iter().enumerate() {
            let finite = b
                .origin
                .iter()
                .chain(&b.x_axis)
                .chain(&b.y_axis)
                .all(|v| v.is_finite());
            if b.cols < 3 || b.rows < 3 || !(b.square > 0.0) || !finite {
                return Err(format!(
                    "board {k} ({}): needs ≥ 3 × 3 corners, a positive square and finite axes",
                    b.name
                ));
            }
            if b.cols == b.rows {
                return Err(format!(
                    "board {k} ({}): a square lattice ({0} × {0}) has no distinct x and y",
                    b.cols
                ));
            }
            let dot: f64 = (0..3).map(|i| b.x_axis[i] * b.y_axis[i]).sum();
            let n = |v: &[f64; 3]| (v.iter().map(|x| x * x).sum::<f64>()).sqrt();
            if dot.abs() > 1e-6
                || (n(&b.x_axis) - 1.0).abs() > 1e-6
                || (n(&b.y_axis) - 1.0).abs() > 1e-6
            {
                return Err(format!(
                    "board {k} ({}): x_axis and y_axis must be orthonormal",
                    b.name
                ));
            }
            for (m, o) in all.iter().enumerate().skip(k + 1) {
                if o.cols == b.cols && o.rows == b.rows {
                    return Err(format!(
                        "boards {k} ({}) and {m} ({}) are both {} × {}: views could not tell them apart",
                        b.name, o.name, b.cols, b.rows
                    ));
                }
            }
        }
        Ok(())
    }

    /// Reads a reference object from a JSON file.
    pub fn read(path: &std::path::Path) -> Result<ReferenceObject> {
        let text = std::fs::read_to_string(path).map_err(Error::io(path))?;
        let r: ReferenceObject = serde_json::from_str(&text)
            .map_err(|e| Error::bad_input(path, format!("not a reference object (JSON): {e}")))?;
        r.check().map_err(|m| Error::bad_input(path, m))?;
        Ok(r)
    }

    /// A regular prism of `faces` faces standing on z = 0 around the z axis, face k's
    /// outward normal at azimuth 2πk/faces, with one board per height in `levels` (mm,
    /// board centres) on each face. Board (k, l) has 4 + k·L + l + … columns (all distinct)
    /// and 4 rows of `square` mm.
    pub fn prism(faces: usize, levels: &[f64], square: f64) -> (ReferenceObject, f64, f64) {
        let nl = levels.len();
        let cols_of = |k: usize, l: usize| 5 + k * nl + l;
        let widest = cols_of(faces - 1, nl - 1);
        let face_width = (widest as f64 + 3.0) * square;
        let inradius = face_width / (2.0 * (std::f64::consts::PI / faces as f64).tan());
        let mut boards = Vec::new();
        for k in 0..faces {
            let az = std::f64::consts::TAU * k as f64 / faces as f64;
            let n = [az.cos(), az.sin(), 0.0];
            // seen from outside: x to the right (z × n), y down (−z); x × y = −n
            let x = [-n[1], n[0], 0.0];
            let y = [0.0, 0.0, -1.0];
            for (l, &h) in levels.iter().enumerate() {
                let (cols, rows) = (cols_of(k, l), 4);
                let (w, t) = ((cols - 1) as f64 * square, (rows - 1) as f64 * square);
                let centre = [n[0] * inradius, n[1] * inradius, h];
                let origin = [0, 1, 2].map(|i| centre[i] - 0.5 * w * x[i] - 0.5 * t * y[i]);
                boards.push(Board {
                    name: format!("face{k}_level{l}"),
                    cols,
                    rows,
                    square,
                    origin,
                    x_axis: x,
                    y_axis: y,
                });
            }
        }
        (
            ReferenceObject {
                name: format!("prism of {faces} faces × {nl} boards"),
                boards,
                handheld: Vec::new(),
            },
            inradius,
            face_width,
        )
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn prism_boards_are_distinct_and_on_their_faces() {
        let (r, inradius, width) = super::ReferenceObject::prism(4, &[100.0, 250.0, 400.0], 15.0);
        r.check().unwrap();
        assert_eq!(r.boards.len(), 12);
        for b in &r.boards {
            for c in b.corners() {
                // on its face plane, within the face
                let k: usize = b.name[4..5].parse().unwrap();
                let az = std::f64::consts::TAU * k as f64 / 4.0;
                let d = c[0] * az.cos() + c[1] * az.sin();
                assert!((d - inradius).abs() < 1e-9);
                let s = -c[0] * az.sin() + c[1] * az.cos();
                assert!(s.abs() < width / 2.0);
            }
        }
    }
}
