//! The measurements drawn (`picture ARCHIVE STATE OUT --style measurements`, `preview`):
//! the foot from above (toes up) and from its medial side, each measurement's lines in
//! its colour (a girth's convex loop, a width's span, a height's rise, a distance along
//! the axis), the landmarks as small crosses, and a legend of the values.

use super::Sheet;
use crate::geometry::crop::Mesh;
use crate::render::{Canvas, View};

/// Each drawn measurement's colour and label.
pub const LEGEND: &[(&str, &str, [u8; 3])] = &[
    ("foot_length_mm", "foot length", [0, 0, 0]),
    ("foot_axis", "foot axis (1: 2nd toe)", [130, 130, 130]),
    ("ball_width_mm", "ball width", [214, 39, 40]),
    ("heel_width_mm", "heel width", [31, 119, 180]),
    ("ball_girth_mm", "ball girth", [255, 127, 14]),
    ("instep_girth_mm", "instep girth", [44, 160, 44]),
    ("instep_height_mm", "instep height", [148, 103, 189]),
    ("arch_height_mm", "arch height", [140, 86, 75]),
    ("mtp1_from_heel_mm", "MTP1 from heel", [227, 119, 194]),
    ("mtp5_from_heel_mm", "MTP5 from heel", [160, 160, 20]),
    ("hallux_angle_deg", "hallux angle", [23, 170, 190]),
    ("ankle_height_mm", "ankle height", [100, 0, 100]),
    ("volume_ml", "volume", [0, 0, 0]),
];

const SKIN: [f64; 3] = [0.93, 0.78, 0.66];

/// Draws `mesh` measured as `sheet` says; `title` heads the legend. Returns the picture
/// (width, height, RGB).
pub fn picture(mesh: &Mesh, sheet: &Sheet, title: &str) -> (usize, usize, Vec<u8>) {
    let [o, x, m, u] = sheet.axes;
    let fr = &sheet.frame;
    let l = fr.length;
    let at = |a: f64, b: f64, c: f64| [0, 1, 2].map(|k| o[k] + a * x[k] + b * m[k] + c * u[k]);
    let yc = fr.y(fr.heel_centre);
    // heights in the world: along up from the origin
    let fr_z = |p: [f64; 3]| (0..3).map(|k| (p[k] - o[k]) * u[k]).sum::<f64>();
    let d = 3000.0;
    // the top view: toes up, 1.24 foot lengths high
    let (tw, th) = (420, 640);
    let centre = at(0.5 * l, yc, 0.0);
    let top = View {
        eye: [0, 1, 2].map(|k| centre[k] + d * u[k]),
        target: centre,
        up: x,
        fov: 2.0 * (0.62 * l / d).atan(),
    };
    // the side view from the medial side: 1.2 foot lengths wide
    let (sw, sh) = (640, 400);
    let side_c = at(0.5 * l, yc, 0.28 * l);
    let side = View {
        eye: [0, 1, 2].map(|k| side_c[k] + d * m[k]),
        target: side_c,
        up: u,
        fov: 2.0 * (0.6 * l * sh as f64 / sw as f64 / d).atan(),
    };
    // the top view shows the foot: the skin up to 25 mm above the instep (a leg's would
    // hide it)
    let clip = sheet
        .values
        .iter()
        .find(|v| v.name == "instep_height_mm")
        .map_or(fr.band, |v| v.value)
        .max(fr.band)
        + 25.0;
    let low: Vec<[u32; 3]> = mesh
        .triangles
        .iter()
        .filter(|t| t.iter().all(|&i| fr_z(mesh.vertices[i as usize]) <= clip))
        .copied()
        .collect();
    let draw = |view: &View, w: usize, h: usize, thick: [[f64; 3]; 2], tris: &[[u32; 3]]| {
        let mut cv = Canvas::new(w, h, view, [255, 255, 255]);
        cv.mesh(&mesh.vertices, tris, SKIN);
        let mut ink = Canvas::new(w, h, view, [255, 255, 255]);
        for &(name, _, colour) in LEGEND {
            let Some(ms) = sheet.values.iter().find(|v| v.name == name) else {
                continue;
            };
            let mut v = Vec::new();
            let mut segs = Vec::new();
            for line in &ms.lines {
                for pair in line.windows(2) {
                    let b = v.len() as u32;
                    v.extend([pair[0], pair[1]]);
                    segs.push([b, b + 1]);
                }
            }
            for p in ms.landmarks.iter().map(|l| l.1) {
                for a in [x, m, u] {
                    let b = v.len() as u32;
                    v.push([0, 1, 2].map(|k| p[k] - 3.0 * a[k]));
                    v.push([0, 1, 2].map(|k| p[k] + 3.0 * a[k]));
                    segs.push([b, b + 1]);
                }
            }
            // three strokes a line, 0.4 mm apart: about two pixels wide
            for off in [[0.0; 3], thick[0], thick[1]] {
                let moved: Vec<[f64; 3]> = v
                    .iter()
                    .map(|p| [0, 1, 2].map(|k| p[k] + 0.4 * off[k]))
                    .collect();
                ink.lines(&moved, &segs, colour);
            }
        }
        cv.overlay(&ink, 1.0);
        cv
    };
    let a = draw(&top, tw, th, [x, m], &low);
    let b = draw(&side, sw, sh, [x, u], &mesh.triangles);
    // the legend, under the side view
    let lh = th - sh;
    let mut legend = Canvas::new(sw, lh, &side, [255, 255, 255]);
    legend.text(8, 6, title, [0, 0, 0], 2);
    let mut row = 0;
    for &(name, label, colour) in LEGEND {
        let Some(ms) = sheet.values.iter().find(|v| v.name == name) else {
            continue;
        };
        let units = match ms.units {
            "1" => "",
            u => u,
        };
        let text = format!("{label}: {:.1} {units}", ms.value);
        let (cx, cy) = (8 + 316 * (row % 2), 28 + 16 * (row / 2));
        legend.text(cx, cy, &text, colour, 1);
        row += 1;
    }
    legend.text(
        8,
        lh - 14,
        "top: from above, toes up; right: from the medial side; + landmarks",
        [90, 90, 90],
        1,
    );
    // the top view left; the side view over the legend right
    let (w, h) = (tw + sw, th);
    let mut rgb = vec![255u8; 3 * w * h];
    let mut blit = |c: &Canvas, x0: usize, y0: usize| {
        for y in 0..c.height {
            let src = &c.rgb[3 * y * c.width..3 * (y + 1) * c.width];
            let k = 3 * ((y0 + y) * w + x0);
            rgb[k..k + 3 * c.width].copy_from_slice(src);
        }
    };
    blit(&a, 0, 0);
    blit(&b, tw, 0);
    blit(&legend, tw, sh);
    (w, h, rgb)
}
