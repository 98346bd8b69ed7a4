//! Simulated calibration captures: what a user of a real rig records before measuring.
//!
//! * **Handheld boards** (intrinsics): per station, eight views of a 9 × 7 board of
//!   20 mm squares held 0.6–0.7 m in front of the camera at the first stage position,
//!   tilted 35° up, down, left and right and 25° + 25° diagonally.
//! * **The reference prism** (world frame and stage axes): a regular prism with one face
//!   towards each station, standing on the floor at the origin; on each face one board per
//!   stage position, centred where the camera looks at that position, each with its own
//!   number of columns. Every station records it at every stage position; a stage with
//!   fewer than three positions gets extra calibration positions (`cal0`, …) so that its
//!   axis is over-determined.

use super::simulate::Scene;
use crate::calibrate::reference::{Board, ReferenceObject};
use crate::rig::{RigDesign, Station};
use nalgebra::{Rotation3, Vector3};

/// One calibration capture to render.
pub struct Shot {
    pub station: usize,
    /// Capture name under /captures/<station>/.
    pub name: String,
    /// Stage position it is taken at.
    pub stage_position: String,
    /// Index into [`Plan::scenes`].
    pub scene: usize,
}

/// Everything to render for a rig's calibration.
pub struct Plan {
    pub reference: ReferenceObject,
    pub scenes: Vec<Scene>,
    pub shots: Vec<Shot>,
    /// Stage positions added for calibration: (name, angle), for every station.
    pub extra_positions: Vec<(String, f64)>,
}

fn quad(b: &Board, border: f64) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let (w, h) = (
        (b.cols - 1) as f64 * b.square,
        (b.rows - 1) as f64 * b.square,
    );
    let m = border * b.square;
    let p = |a: f64, c: f64| -> [f32; 3] {
        [0, 1, 2].map(|k| (b.origin[k] + a * b.x_axis[k] + c * b.y_axis[k]) as f32)
    };
    (
        vec![p(-m, -m), p(w + m, -m), p(w + m, h + m), p(-m, h + m)],
        vec![[0, 1, 2], [0, 2, 3]],
    )
}

/// A closed regular prism around the z axis from z = 0 to `height`, face k's outward
/// normal at azimuth 2πk/faces.
fn prism_mesh(faces: usize, inradius: f64, height: f64) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let r = inradius / (std::f64::consts::PI / faces as f64).cos();
    let mut v = Vec::new();
    for z in [0.0, height] {
        for k in 0..faces {
            let a = std::f64::consts::TAU * (k as f64 + 0.5) / faces as f64;
            v.push([(r * a.cos()) as f32, (r * a.sin()) as f32, z as f32]);
        }
    }
    let n = faces as u32;
    let mut t = Vec::new();
    for k in 0..n {
        let (a, b) = (k, (k + 1) % n);
        // side between corner k−½ … k+½ lies between vertices k−1 and k: any consistent
        // outward winding
        t.push([a, b, b + n]);
        t.push([a, b + n, a + n]);
    }
    for k in 1..n - 1 {
        t.push([0, k + 1, k]);
        t.push([n, n + k, n + k + 1]);
    }
    (v, t)
}

/// Plans the calibration captures of `stations` (a ring designed by `design` around
/// `centre`; their stages already hold the measurement positions).
pub fn plan(
    stations: &[Station],
    design: &RigDesign,
    centre: Vector3<f64>,
    floor: Option<f64>,
) -> Result<Plan, String> {
    let faces = stations.len();
    if faces < 3 {
        return Err(format!(
            "a calibration prism needs at least 3 stations around it, the rig has {faces}"
        ));
    }
    let first = stations[0]
        .stage
        .as_ref()
        .ok_or("simulated stations stand on stages")?;
    let mut angles: Vec<(String, f64)> = first.positions.clone();
    let mut extra = Vec::new();
    while angles.len() < 3 {
        let k = extra.len();
        let a = match angles.len() {
            1 => angles[0].1 + if k == 0 { design.step } else { -design.step },
            _ => {
                let mut s: Vec<f64> = angles.iter().map(|p| p.1).collect();
                s.sort_by(f64::total_cmp);
                0.5 * (s[0] + s[1])
            }
        };
        let name = format!("cal{k}");
        extra.push((name.clone(), a));
        angles.push((name, a));
    }
    let square = 15.0;
    let (probe, inradius, _) = ReferenceObject::prism(faces, &vec![0.0; angles.len()], square);
    let _ = probe;
    let reach = design.distance - inradius;
    let levels: Vec<f64> = angles
        .iter()
        .map(|p| centre.z + reach * p.1.tan())
        .collect();
    let (mut reference, inradius, _) = ReferenceObject::prism(faces, &levels, square);
    let top = levels.iter().copied().fold(f64::MIN, f64::max) + 4.0 * square;
    let handheld = Board {
        name: "handheld".into(),
        cols: 9,
        rows: 7,
        square: 20.0,
        origin: [0.0; 3],
        x_axis: [1.0, 0.0, 0.0],
        y_axis: [0.0, 1.0, 0.0],
    };
    reference.handheld = vec![handheld.clone()];
    reference.check()?;
    let mut scenes = Vec::new();
    let (pv, pt) = prism_mesh(faces, inradius, top.max(centre.z * 2.0));
    let mut prism = Scene::from_mesh(&pv, &pt, floor)?;
    prism.boards = reference.boards.clone();
    scenes.push(prism);
    let mut shots = Vec::new();
    for (si, st) in stations.iter().enumerate() {
        for (pos, _) in &angles {
            shots.push(Shot {
                station: si,
                name: format!("calib-{pos}"),
                stage_position: pos.clone(),
                scene: 0,
            });
        }
        // handheld boards in front of the camera at the first position
        let cam = st.at_position(&angles[0].0);
        let w = cam.station_to_world;
        let tilts = [
            (35.0, 0.0, 600.0),
            (-35.0, 0.0, 700.0),
            (0.0, 35.0, 700.0),
            (0.0, -35.0, 600.0),
            (25.0, 25.0, 650.0),
            (-25.0, 25.0, 600.0),
            (25.0, -25.0, 700.0),
            (-25.0, -25.0, 650.0),
        ];
        for (b, &(ax, ay, dist)) in tilts.iter().enumerate() {
            let r = Rotation3::from_euler_angles(f64::to_radians(ax), f64::to_radians(ay), 0.0);
            // board frame in camera coordinates: centred on the optical axis at 650 mm
            let (bx, by) = (r * Vector3::x(), r * Vector3::y());
            let (wd, ht) = (
                (handheld.cols - 1) as f64 * handheld.square,
                (handheld.rows - 1) as f64 * handheld.square,
            );
            let c = Vector3::new(0.0, 0.0, dist);
            let o = c - bx * (wd / 2.0) - by * (ht / 2.0);
            let to_w = |v: Vector3<f64>| w.r * v;
            let board = Board {
                origin: w.apply(&o).into(),
                x_axis: to_w(bx).into(),
                y_axis: to_w(by).into(),
                ..handheld.clone()
            };
            let (qv, qt) = quad(&board, 1.5);
            let mut sc = Scene::from_mesh(&qv, &qt, None)?;
            sc.boards = vec![board];
            scenes.push(sc);
            shots.push(Shot {
                station: si,
                name: format!("calib-board{b}"),
                stage_position: angles[0].0.clone(),
                scene: scenes.len() - 1,
            });
        }
    }
    Ok(Plan {
        reference,
        scenes,
        shots,
        extra_positions: extra,
    })
}
