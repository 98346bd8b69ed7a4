//! The rig: stations, each a camera and a stripe projector on one rigid mount.
//!
//! Conventions: millimetres, pixels, radians. Camera and projector frames are OpenCV's
//! (x right, y down, z forward); pixel centres at integer coordinates. The distortion
//! model is OpenCV's five-parameter one (k1 k2 p1 p2 k3). The camera→projector transform
//! maps a point in camera coordinates to projector coordinates: `Xp = R·Xc + T`
//! (cv2.stereoCalibrate). The station→world pose maps camera coordinates to the world
//! frame (right-handed, z up): `Xw = Rw·Xc + tw`.

use crate::error::{Error, Result};
use nalgebra::{Matrix3, Matrix4, Vector2, Vector3};

/// OpenCV's radial-tangential distortion (k1, k2, p1, p2, k3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Distortion(pub [f64; 5]);

impl Distortion {
    pub fn none() -> Self {
        Distortion([0.0; 5])
    }
    /// Distorts normalised coordinates.
    pub fn apply(&self, p: Vector2<f64>) -> Vector2<f64> {
        let [k1, k2, p1, p2, k3] = self.0;
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        Vector2::new(
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }
    /// Jacobian of [`apply`](Self::apply) at `p`.
    fn jacobian(&self, p: Vector2<f64>) -> nalgebra::Matrix2<f64> {
        let [k1, k2, p1, p2, k3] = self.0;
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let dradial = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3); // d radial / d r2
        let dxdx = radial + x * dradial * 2.0 * x + 2.0 * p1 * y + p2 * 6.0 * x;
        let dxdy = x * dradial * 2.0 * y + 2.0 * p1 * x + p2 * 2.0 * y;
        let dydx = y * dradial * 2.0 * x + p1 * 2.0 * x + 2.0 * p2 * y;
        let dydy = radial + y * dradial * 2.0 * y + p1 * 6.0 * y + 2.0 * p2 * x;
        nalgebra::Matrix2::new(dxdx, dxdy, dydx, dydy)
    }
    /// Undistorts normalised coordinates by Newton's method (to ~1e-12).
    pub fn remove(&self, d: Vector2<f64>) -> Vector2<f64> {
        if self.0.iter().all(|&c| c == 0.0) {
            return d;
        }
        let mut p = d;
        for _ in 0..20 {
            let r = self.apply(p) - d;
            if r.norm_squared() < 1e-26 {
                break;
            }
            let Some(inv) = self.jacobian(p).try_inverse() else {
                break;
            };
            p -= inv * r;
        }
        p
    }
}

/// A pinhole camera with distortion.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Intrinsic matrix K (pixels).
    pub k: Matrix3<f64>,
    pub distortion: Distortion,
    /// Image size in pixels.
    pub width: u32,
    pub height: u32,
}

impl Camera {
    /// Normalised, undistorted coordinates of a pixel.
    pub fn normalize(&self, u: f64, v: f64) -> Vector2<f64> {
        let k = &self.k;
        let y = (v - k[(1, 2)]) / k[(1, 1)];
        let x = (u - k[(0, 2)] - k[(0, 1)] * y) / k[(0, 0)];
        self.distortion.remove(Vector2::new(x, y))
    }
    /// Projects a point in this device's frame to pixels (with distortion).
    pub fn project(&self, p: &Vector3<f64>) -> Vector2<f64> {
        let d = self.distortion.apply(Vector2::new(p.x / p.z, p.y / p.z));
        let k = &self.k;
        Vector2::new(
            k[(0, 0)] * d.x + k[(0, 1)] * d.y + k[(0, 2)],
            k[(1, 1)] * d.y + k[(1, 2)],
        )
    }
}

/// Which projector axes a stripe code covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CodedAxes {
    pub column: bool,
    pub row: bool,
}

/// A stripe projector: a pinhole with distortion, like the camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Projector {
    pub lens: Camera,
    pub coded: CodedAxes,
}

/// A rigid transform `X' = R·X + t` (millimetres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub r: Matrix3<f64>,
    pub t: Vector3<f64>,
}

impl Pose {
    pub fn identity() -> Self {
        Pose {
            r: Matrix3::identity(),
            t: Vector3::zeros(),
        }
    }
    /// Camera looking horizontally along world +y, image x to world +x, image down to
    /// world −z: the frame used when a calibration gives no world pose.
    pub fn upright_camera() -> Self {
        Pose {
            r: Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0),
            t: Vector3::zeros(),
        }
    }
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.r * p + self.t
    }
    pub fn to_matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.r);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.t);
        m
    }
    pub fn from_matrix(m: &Matrix4<f64>) -> Self {
        Pose {
            r: m.fixed_view::<3, 3>(0, 0).into_owned(),
            t: m.fixed_view::<3, 1>(0, 3).into_owned(),
        }
    }
}

/// One range finder: camera + projector on a rigid mount, placed in the world.
#[derive(Debug, Clone, PartialEq)]
pub struct Station {
    pub name: String,
    pub camera: Camera,
    pub projector: Projector,
    /// Camera → projector: `Xp = R·Xc + T`.
    pub cam_to_proj: Pose,
    /// Camera → world, at the stage's zero angle.
    pub station_to_world: Pose,
    /// The motor-driven rotation stage the mount sits on, if any.
    pub stage: Option<Stage>,
}

/// A rotation stage: the mount turns about an axis; each named position is an angle.
#[derive(Debug, Clone, PartialEq)]
pub struct Stage {
    /// A point on the axis, world mm.
    pub point: Vector3<f64>,
    /// Unit direction of the axis (right-handed rotation), world.
    pub direction: Vector3<f64>,
    /// Position names and their angles (radians).
    pub positions: Vec<(String, f64)>,
}

impl Stage {
    pub fn angle(&self, position: &str) -> Option<f64> {
        self.positions
            .iter()
            .find(|(n, _)| n == position)
            .map(|p| p.1)
    }
    /// The world transform that turns the mount by `angle` about the axis.
    pub fn rotation(&self, angle: f64) -> Pose {
        let r = *nalgebra::Rotation3::from_axis_angle(
            &nalgebra::Unit::new_normalize(self.direction),
            angle,
        )
        .matrix();
        Pose {
            r,
            t: self.point - r * self.point,
        }
    }
}

fn check_intrinsics(what: &str, c: &Camera) -> std::result::Result<(), String> {
    let k = &c.k;
    if k.iter().any(|v| !v.is_finite()) || c.distortion.0.iter().any(|v| !v.is_finite()) {
        return Err(format!(
            "{what}: intrinsics or distortion contain NaN or infinity"
        ));
    }
    if k[(0, 0)] <= 0.0
        || k[(1, 1)] <= 0.0
        || k.determinant().abs() < 1e-9
        || k[(2, 2)] != 1.0
        || k[(1, 0)] != 0.0
        || k[(2, 0)] != 0.0
        || k[(2, 1)] != 0.0
    {
        return Err(format!(
            "{what}: K must be upper triangular with fx, fy > 0 and K[2][2] = 1 (it is singular or malformed): {:?}",
            k.as_slice()
        ));
    }
    if c.width == 0 || c.height == 0 {
        return Err(format!("{what}: image size must be positive"));
    }
    Ok(())
}

impl Station {
    /// Checks every number is finite, K is a proper intrinsic matrix, R is a rotation.
    pub fn check(&self) -> std::result::Result<(), String> {
        check_intrinsics("camera", &self.camera)?;
        check_intrinsics("projector", &self.projector.lens)?;
        for (what, p) in [
            ("camera→projector", &self.cam_to_proj),
            ("station→world", &self.station_to_world),
        ] {
            if p.r.iter().chain(p.t.iter()).any(|v| !v.is_finite()) {
                return Err(format!("{what} transform contains NaN or infinity"));
            }
            let orth = (p.r.transpose() * p.r - Matrix3::identity()).abs().max();
            if orth > 1e-6 || (p.r.determinant() - 1.0).abs() > 1e-6 {
                return Err(format!(
                    "{what} rotation is not a rotation (|RᵀR − I| = {orth:.2e}, det = {:.6})",
                    p.r.determinant()
                ));
            }
        }
        if let Some(st) = &self.stage {
            if st
                .point
                .iter()
                .chain(st.direction.iter())
                .any(|v| !v.is_finite())
                || st.direction.norm() < 1e-9
            {
                return Err("stage axis is not finite or has no direction".into());
            }
            if st.positions.iter().any(|p| !p.1.is_finite()) {
                return Err("a stage angle is not finite".into());
            }
        }
        if !self.projector.coded.column && !self.projector.coded.row {
            return Err("projector codes neither columns nor rows".into());
        }
        Ok(())
    }

    /// The station as it stands at a stage position: its camera → world pose turned by
    /// the stage. Without a stage, or for a position the stage does not name (an imported
    /// capture), the station's own pose.
    pub fn at_position(&self, position: &str) -> Station {
        let mut s = self.clone();
        if let Some(stage) = &self.stage {
            if let Some(a) = stage.angle(position) {
                let turn = stage.rotation(a);
                s.station_to_world = Pose {
                    r: turn.r * self.station_to_world.r,
                    t: turn.apply(&self.station_to_world.t),
                };
            }
        }
        s
    }

    /// The station, or an error naming `source`.
    pub fn checked(self, source: &std::path::Path) -> Result<Self> {
        self.check().map_err(|m| Error::bad_input(source, m))?;
        Ok(self)
    }
}

/// The optics and mount of a simulated station.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StationDesign {
    /// Camera image width, height (pixels).
    pub camera_size: (u32, u32),
    /// Camera focal length (pixels).
    pub camera_focal: f64,
    /// Projector width, height (pixels).
    pub projector_size: (u32, u32),
    /// Projector focal length (pixels).
    pub projector_focal: f64,
    /// Projector centre to the camera's right, along the camera's x axis (mm).
    pub baseline: f64,
    pub coded: CodedAxes,
}

impl Default for StationDesign {
    /// A 1280×1024 camera and a 1024×768 stripe projector, 300 mm apart side by side, both
    /// with about a 30° horizontal field; column stripes only, as the paper's LCD projector.
    fn default() -> Self {
        StationDesign {
            camera_size: (1280, 1024),
            camera_focal: 2400.0,
            projector_size: (1024, 768),
            projector_focal: 1900.0,
            baseline: 300.0,
            coded: CodedAxes {
                column: true,
                row: false,
            },
        }
    }
}

/// Rotation whose rows are the axes of a device at `eye` looking at `target` (z forward,
/// x horizontal to the right, y down), expressed in the world (z up).
fn look_rows(eye: &Vector3<f64>, target: &Vector3<f64>) -> Matrix3<f64> {
    let z = (target - eye).normalize();
    let up = Vector3::new(0.0, 0.0, 1.0);
    let mut x = z.cross(&up);
    if x.norm() < 1e-9 {
        x = Vector3::new(1.0, 0.0, 0.0);
    }
    let x = x.normalize();
    let y = z.cross(&x);
    Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()])
}

impl Station {
    /// A station whose camera sits at `eye` looking at `target`, with the projector
    /// `design.baseline` to its right looking at the same target (no lens distortion).
    pub fn designed(
        name: &str,
        eye: Vector3<f64>,
        target: Vector3<f64>,
        design: &StationDesign,
    ) -> Station {
        let intr = |f: f64, (w, h): (u32, u32)| {
            Matrix3::new(
                f,
                0.0,
                (w as f64 - 1.0) / 2.0,
                0.0,
                f,
                (h as f64 - 1.0) / 2.0,
                0.0,
                0.0,
                1.0,
            )
        };
        let cam_rows = look_rows(&eye, &target);
        let cam_to_world = cam_rows.transpose();
        let proj_c = eye + cam_to_world.column(0) * design.baseline;
        let proj_rows = look_rows(&proj_c, &target);
        Station {
            name: name.to_string(),
            camera: Camera {
                k: intr(design.camera_focal, design.camera_size),
                distortion: Distortion::none(),
                width: design.camera_size.0,
                height: design.camera_size.1,
            },
            projector: Projector {
                lens: Camera {
                    k: intr(design.projector_focal, design.projector_size),
                    distortion: Distortion::none(),
                    width: design.projector_size.0,
                    height: design.projector_size.1,
                },
                coded: design.coded,
            },
            cam_to_proj: Pose {
                r: proj_rows * cam_to_world,
                t: proj_rows * (eye - proj_c),
            },
            station_to_world: Pose {
                r: cam_to_world,
                t: eye,
            },
            stage: None,
        }
    }
}

/// A ring of stations around a standing subject, each on a tilting stage.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RigDesign {
    /// Stations, evenly around the subject's vertical axis, the first in front (+x).
    pub stations: usize,
    /// Camera distance from the subject's axis (mm).
    pub distance: f64,
    /// Stage positions per station.
    pub positions: usize,
    /// Angle between neighbouring stage positions (radians); the stage tilts the mount
    /// about the camera's horizontal axis, symmetric about level.
    pub step: f64,
    pub station: StationDesign,
}

impl Default for RigDesign {
    /// The paper's subject-B set-up: four stations (front, left, back, right), two stage
    /// positions each (eight range images), 0.8 m from the axis, positions 20° apart.
    fn default() -> Self {
        RigDesign {
            stations: 4,
            distance: 800.0,
            positions: 2,
            step: 20f64.to_radians(),
            station: StationDesign::default(),
        }
    }
}

/// The stations of `design` looking at `centre` (world mm; z up) from its height.
pub fn ring(design: &RigDesign, centre: Vector3<f64>) -> Vec<Station> {
    let names4 = ["front", "left", "back", "right"];
    (0..design.stations)
        .map(|i| {
            let az = std::f64::consts::TAU * i as f64 / design.stations as f64;
            let eye = centre + Vector3::new(az.cos(), az.sin(), 0.0) * design.distance;
            let name = if design.stations == 4 {
                names4[i].to_string()
            } else {
                format!("station{i}")
            };
            let mut s = Station::designed(&name, eye, centre, &design.station);
            let x_axis = s.station_to_world.r.column(0).into_owned();
            let positions = (0..design.positions)
                .map(|k| {
                    (
                        format!("pos{k}"),
                        (k as f64 - (design.positions as f64 - 1.0) / 2.0) * design.step,
                    )
                })
                .collect();
            s.stage = Some(Stage {
                point: eye,
                direction: x_axis,
                positions,
            });
            s
        })
        .collect()
}
