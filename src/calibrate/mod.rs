//! Calibration from a reference object: chessboard corners, cameras (Zhang), stripe
//! projectors (Moreno & Taubin's local homographies), stage axes and one world frame.

pub mod corners;
pub mod lm;
pub mod projector;
pub mod reference;
pub mod rig;
pub mod zhang;

use crate::capture::{Axis, FrameLayout};
use crate::decode::Decoded;
use crate::error::{Error, Result};
use crate::rig::{CodedAxes, Pose, Projector, Station};
use corners::{CornerParams, Gray};
use nalgebra::{Matrix3, Vector3};
use projector::{ProcamView, ProjectorCodes};
use serde::{Deserialize, Serialize};
use zhang::{DistortionTerms, PlanarView};

/// A reference object: what the calibration captures show.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Reference {
    /// A planar chessboard of `cols × rows` inner corners, `square` mm apart.
    Chessboard {
        cols: usize,
        rows: usize,
        square: f64,
    },
}

impl Reference {
    /// Parses `chessboard:COLSxROWS:SQUARE_MM`.
    pub fn parse(spec: &str) -> Result<Reference> {
        let bad = |why: &str| {
            Error::Param(format!(
                "--reference {spec}: {why} (expected chessboard:COLSxROWS:SQUARE_MM, e.g. chessboard:9x7:75)"
            ))
        };
        let parts: Vec<&str> = spec.split(':').collect();
        match parts.as_slice() {
            ["chessboard", size, square] => {
                let (c, r) = size
                    .split_once(['x', 'X'])
                    .ok_or_else(|| bad("no COLSxROWS"))?;
                let cols: usize = c.parse().map_err(|_| bad("COLS is not a number"))?;
                let rows: usize = r.parse().map_err(|_| bad("ROWS is not a number"))?;
                let square: f64 = square
                    .parse()
                    .map_err(|_| bad("SQUARE_MM is not a number"))?;
                if cols < 3 || rows < 3 || !(square > 0.0 && square.is_finite()) {
                    return Err(bad(
                        "needs at least 3 × 3 inner corners and a positive square",
                    ));
                }
                Ok(Reference::Chessboard { cols, rows, square })
            }
            _ => Err(bad("unknown reference")),
        }
    }

    pub fn spec(&self) -> String {
        match self {
            Reference::Chessboard { cols, rows, square } => {
                format!("chessboard:{cols}x{rows}:{square}")
            }
        }
    }

    /// The corners in the object's frame (mm, z = 0), row by row.
    pub fn points(&self) -> Vec<[f64; 2]> {
        match *self {
            Reference::Chessboard { cols, rows, square } => (0..rows)
                .flat_map(|j| (0..cols).map(move |i| [i as f64 * square, j as f64 * square]))
                .collect(),
        }
    }
}

/// Calibration parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CalibrateParams {
    /// Camera distortion terms estimated.
    pub camera_distortion: DistortionTerms,
    /// Projector distortion terms estimated (tangential terms need a row code).
    pub projector_distortion: DistortionTerms,
    /// Half-size of the window of decoded pixels fitted around each corner (px).
    pub window: usize,
    pub corners: CornerParams,
}

impl Default for CalibrateParams {
    fn default() -> Self {
        CalibrateParams {
            camera_distortion: DistortionTerms::K1K2P1P2,
            projector_distortion: DistortionTerms::K1K2P1P2,
            window: 20,
            corners: CornerParams::default(),
        }
    }
}

impl CalibrateParams {}

/// One calibration capture of a station: its name (for errors and reports), the white
/// frame and the decoded projector coordinates.
#[derive(Debug, Clone)]
pub struct CalibrationView {
    pub name: String,
    pub white: Gray,
    pub codes: ProjectorCodes,
}

/// A calibrated station and the per-view report.
#[derive(Debug, Clone)]
pub struct StationCalibration {
    pub station: Station,
    pub report: serde_json::Value,
}

/// Calibrates one station (camera + projector) from its calibration captures of a
/// chessboard. The world frame is the board of the first view: origin at corner (0, 0),
/// x along its rows of corners, z out of the board towards the camera.
pub fn calibrate_station(
    name: &str,
    views: &[CalibrationView],
    reference: &Reference,
    projector_size: (u32, u32),
    coded: CodedAxes,
    params: &CalibrateParams,
) -> Result<StationCalibration> {
    let Reference::Chessboard { cols, rows, .. } = *reference;
    let mut pv = Vec::new();
    for v in views {
        let c = corners::find_chessboard(&v.white, cols, rows, &params.corners)
            .map_err(|e| Error::Param(format!("{}: {e}", v.name)))?;
        let projector = projector::corners_in_projector(&v.codes, &c.points, params.window);
        pv.push(ProcamView {
            board: PlanarView {
                object: reference.points(),
                image: c.points,
            },
            projector,
        });
    }
    let names: Vec<&str> = views.iter().map(|v| v.name.as_str()).collect();
    let c = projector::calibrate_procam(
        &pv,
        projector_size,
        coded,
        params.camera_distortion,
        params.projector_distortion,
    )
    .map_err(|e| Error::Param(format!("{name} ({}): {e}", names.join(", "))))?;
    let (w, h) = (views[0].white.width as u32, views[0].white.height as u32);
    let p0 = c.poses[0];
    let flip = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    let rw = flip * p0.r.transpose();
    let station = Station {
        name: name.to_string(),
        camera: zhang::camera_of(&c.camera, w, h),
        projector: Projector {
            lens: zhang::camera_of(&c.projector, projector_size.0, projector_size.1),
            coded,
        },
        cam_to_proj: c.cam_to_proj,
        station_to_world: Pose {
            r: rw,
            t: -(rw * p0.t),
        },
        stage: None,
    };
    station
        .check()
        .map_err(|e| Error::Param(format!("{name}: calibration gave an invalid station: {e}")))?;
    let report = serde_json::json!({
        "reference": reference.spec(),
        "camera_rms_px": c.camera_rms,
        "projector_rms_px": c.projector_rms,
        "world": format!("board of {}", views[0].name),
        "views": views.iter().enumerate().map(|(i, v)| serde_json::json!({
            "capture": v.name,
            "corners": pv[i].board.image.len(),
            "projector_corners": c.projector_corners[i],
            "camera_rms_px": c.view_rms[i][0],
            "projector_rms_px": c.view_rms[i][1],
        })).collect::<Vec<_>>(),
    });
    Ok(StationCalibration { station, report })
}

/// The projector coordinates (pixels) a decode gives each camera pixel: the fractional
/// code where the decode made one, else the stripe centre; `NaN` where not valid.
pub fn projector_codes(decoded: &Decoded, layout: &FrameLayout) -> ProjectorCodes {
    let (h, w) = decoded.shape();
    let coords = |axis: Axis| -> Option<Vec<f32>> {
        let code = decoded.axis(axis)?;
        let al = layout.axis(axis)?;
        Some(
            (0..h * w)
                .map(|i| {
                    let (y, x) = (i / w, i % w);
                    if code.valid[(y, x)] == 0 {
                        return f32::NAN;
                    }
                    let c = match &code.fine {
                        Some(f) if f[(y, x)].is_finite() => f[(y, x)] as f64,
                        _ => code.code[(y, x)] as f64,
                    };
                    al.projector_coordinate(c) as f32
                })
                .collect(),
        )
    };
    ProjectorCodes {
        width: w,
        height: h,
        column: coords(Axis::Column),
        row: coords(Axis::Row),
    }
}
