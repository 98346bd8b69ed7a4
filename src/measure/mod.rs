//! Foot measurements on a closed skin (docs/measurements.md defines each, with its source).
//!
//! The frame: the floor is the skin's lowest height, z up. The foot axis runs, on the
//! floor plane, from the *heel centre* (the middle of the heel's breadth at 15 % of the
//! foot's length) to the tip of the *second toe* (the second peak, medial to lateral, of
//! the toes' front outline), as ISO 20685-1 scanners and footwear practice take it; where
//! the toes do not part in the outline, to the most anterior point, and the record says
//! so. `x` is the distance along the axis from the pternion (the heel's most posterior
//! point), `y` across it, positive towards the medial side (the hallux's: from the fitted
//! MTP joints, else the side whose midfoot sole stands off the floor, the arch's), `z`
//! the height above the floor.
//!
//! Lengths come from exact plane sections of the mesh ([`section`]); girths are the
//! perimeters of their convex hulls, as a tape spans the sole's concavities.
//!
//! A pose's steps are measured in the rest shape's frame carried by the hindfoot (the bone
//! on the ankle joint), at the rest shape's ball points carried by the skin: the numbers
//! follow the foot, not the floor (`pose`; `rest` for the rest shape; `picture` draws a
//! state).

use crate::geometry::crop::Mesh;
use crate::geometry::plane::{convex_hull, perimeter, section, section_pieces};
use crate::geometry::vec3::{cross, dot, norm, sub, unit};

pub mod picture;

/// Points of the skin higher than this above the floor take no part in the foot's outline
/// (heel, toes, ball) by default: above it a leg's calf and Achilles would (mm).
pub const FOOT_BAND: f64 = 60.0;

/// The volume is the skin's below this height by default (mm): foot scanners cut at about
/// 100 mm.
pub const VOLUME_HEIGHT: f64 = 100.0;

/// Every measurement: its name in the archive and the exports, its units, its definition
/// (docs/measurements.md gives the sources; the schema's datasets carry the same words).
pub const DEFINITIONS: &[(&str, &str, &str)] = &[
    ("foot_length_mm", "mm", "Pternion to the most anterior toe point (acropodion), along the foot axis."),
    ("foot_axis", "1", "Which foot axis: 1 the heel centre (mid-breadth at 15 % of the length) to the second toe's tip; 0 the heel centre to the most anterior point (the toes do not part in the outline)."),
    ("ball_width_mm", "mm", "Metatarsale tibiale to metatarsale fibulare, on the floor plane."),
    ("heel_width_mm", "mm", "The heel's largest breadth across the axis, in the sections at 1-25 % of the length from the pternion, below 12 % of the length."),
    ("ball_girth_mm", "mm", "Around the foot in the vertical plane through metatarsale tibiale and fibulare: the perimeter of the section's convex hull (a tape spans the sole's concavities)."),
    ("instep_girth_mm", "mm", "Around the foot in the vertical plane across the axis at 50 % of the length (the convex hull's perimeter)."),
    ("instep_height_mm", "mm", "The dorsum's height above the floor at 50 % of the length (Jurca et al. 2019)."),
    ("arch_height_mm", "mm", "The height of the sole's medial edge (where the section across the axis, followed medially from its lowest point, steepens past 45 degrees), highest over 30-60 % of the length."),
    ("mtp1_from_heel_mm", "mm", "Metatarsale tibiale's distance from the pternion along the axis."),
    ("mtp5_from_heel_mm", "mm", "Metatarsale fibulare's distance from the pternion along the axis."),
    ("hallux_angle_deg", "degree", "Between the footprint's medial tangents (its convex hull's edges) across 45 % and across 85 % of the length; positive when the hallux turns towards the lateral side."),
    ("volume_ml", "ml", "The closed skin's volume below volume_height (100 mm by default) above the floor: the foot's, comparable between a whole leg and a scan cut higher."),
    ("ankle_height_mm", "mm", "The fitted ankle joint centre's height above the floor (anatomy fitted)."),
    ("mtp1_joint_from_heel_mm", "mm", "The fitted MTP1 joint centre's distance from the pternion along the axis (anatomy fitted)."),
    ("mtp2_joint_from_heel_mm", "mm", "The fitted MTP2 joint centre's distance from the pternion along the axis (anatomy fitted)."),
    ("mtp3_joint_from_heel_mm", "mm", "The fitted MTP3 joint centre's distance from the pternion along the axis (anatomy fitted)."),
    ("mtp4_joint_from_heel_mm", "mm", "The fitted MTP4 joint centre's distance from the pternion along the axis (anatomy fitted)."),
    ("mtp5_joint_from_heel_mm", "mm", "The fitted MTP5 joint centre's distance from the pternion along the axis (anatomy fitted)."),
];

/// The metatarsal points sit at the centroid of the cap the footprint's outline makes
/// within this of its most medial (lateral) point (mm).
pub const PLATEAU: f64 = 1.0;

/// The parameters of `run measure`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct MeasureParams {
    /// Only the skin within this height of the floor is the foot (mm).
    pub foot_band: f64,
    /// The volume is the skin's below this height above the floor (mm).
    pub volume_height: f64,
}

impl Default for MeasureParams {
    fn default() -> Self {
        MeasureParams {
            foot_band: FOOT_BAND,
            volume_height: VOLUME_HEIGHT,
        }
    }
}

/// One measurement: its name in the archive and the exports, the value in `units`, how it
/// was taken ([`DEFINITIONS`]), and the landmarks it was taken from.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Measurement {
    pub name: &'static str,
    pub value: f64,
    pub units: &'static str,
    pub definition: &'static str,
    pub landmarks: Vec<(&'static str, [f64; 3])>,
    /// How to draw it: polylines (a girth's convex loop, a width's span, a height's rise).
    #[serde(skip)]
    pub lines: Vec<Vec<[f64; 3]>>,
}

impl Measurement {
    fn new(name: &'static str, value: f64, landmarks: Vec<(&'static str, [f64; 3])>) -> Self {
        let &(name, units, definition) = DEFINITIONS
            .iter()
            .find(|d| d.0 == name)
            .expect("every measurement is defined");
        Measurement {
            name,
            value,
            units,
            definition,
            lines: Vec::new(),
            landmarks,
        }
    }
    fn drawn(mut self, lines: Vec<Vec<[f64; 3]>>) -> Self {
        self.lines = lines;
        self
    }
}

/// The measuring frame of a foot (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    pub floor: f64,
    /// Horizontal unit vector along the foot axis, heel to toes.
    pub fwd: [f64; 3],
    /// Horizontal unit vector across it, towards the medial side.
    pub medial: [f64; 3],
    /// The pternion: the heel's most posterior point.
    pub pternion: [f64; 3],
    /// The foot length along the axis (mm).
    pub length: f64,
    /// The heel centre and the toe tip the axis runs through.
    pub heel_centre: [f64; 3],
    pub toe: [f64; 3],
    /// Whether `toe` is the second toe's tip (else the most anterior point).
    pub second_toe: bool,
    /// Only the skin up to this height above the floor is the foot (mm).
    pub band: f64,
}

impl Frame {
    /// Along the axis from the pternion (mm).
    pub fn x(&self, p: [f64; 3]) -> f64 {
        dot(sub(p, self.pternion), self.fwd)
    }
    /// Across the axis, medial positive (mm).
    pub fn y(&self, p: [f64; 3]) -> f64 {
        dot(sub(p, self.pternion), self.medial)
    }
    /// Above the floor (mm).
    pub fn z(&self, p: [f64; 3]) -> f64 {
        p[2] - self.floor
    }
    /// The frame's origin: the pternion's foot on the floor.
    pub fn origin(&self) -> [f64; 3] {
        self.point(0.0, 0.0, 0.0)
    }
    /// The world point at frame coordinates (x, y, z).
    pub fn point(&self, x: f64, y: f64, z: f64) -> [f64; 3] {
        let o = self.pternion;
        [
            o[0] + x * self.fwd[0] + y * self.medial[0],
            o[1] + x * self.fwd[1] + y * self.medial[1],
            self.floor + z,
        ]
    }
}

/// What the measuring needs besides the skin.
#[derive(Debug, Clone)]
pub struct Inputs<'a> {
    /// Fitted joints by name (`ankle`, `mtp1` … `mtp5`), where the anatomy is fitted.
    pub joints: &'a [(String, [f64; 3])],
    /// The foot axis, heel → toes, when the user gives it (its horizontal part is used as
    /// is); else it is found from the skin and refined through the heel centre and the
    /// toe.
    pub forward: Option<[f64; 3]>,
    /// A frame to keep: its floor, axis and medial side (a pose's steps are measured in
    /// the rest shape's); the pternion, the length and the toe are found again.
    pub fixed: Option<Frame>,
    /// Only the skin up to this height above the floor is the foot (mm).
    pub band: f64,
    /// The volume is the skin's below this height above the floor (mm).
    pub volume_height: f64,
    /// The points to take as metatarsale tibiale and fibulare, each a vertex and an offset
    /// from it (a pose's steps take the rest shape's), else found.
    pub ball: Option<[(usize, [f64; 3]); 2]>,
}

impl Default for Inputs<'_> {
    fn default() -> Self {
        Inputs {
            joints: &[],
            forward: None,
            fixed: None,
            ball: None,
            band: FOOT_BAND,
            volume_height: VOLUME_HEIGHT,
        }
    }
}

/// The girth of the foot in the vertical plane through `a` and `b`: the perimeter of the
/// convex hull (a tape spans the sole's concavities) of the section's piece that passes
/// nearest `a` (a leg or another piece the plane cuts takes no part), and that hull as a
/// closed loop.
fn vertical_girth(mesh: &Mesh, a: [f64; 3], b: [f64; 3]) -> Option<(f64, Vec<[f64; 3]>)> {
    let along = unit([b[0] - a[0], b[1] - a[1], 0.0]);
    let n = cross(along, [0.0, 0.0, 1.0]);
    let piece = nearest_piece(section_pieces(mesh, n, dot(n, a)), |p| norm(sub(p, a)))?;
    let pts: Vec<[f64; 2]> = piece
        .iter()
        .map(|p| [dot(sub(*p, a), along), p[2]])
        .collect();
    let h = convex_hull(&pts);
    if h.len() < 3 {
        return None;
    }
    let ring = h
        .iter()
        .chain(h.first())
        .map(|q| [a[0] + q[0] * along[0], a[1] + q[0] * along[1], q[1]])
        .collect();
    Some((perimeter(&h), ring))
}

/// The foot's piece of a section across the axis: the longest of those reaching into the
/// foot band (not a leg's, higher up; not a small closed bubble a fused surface may hold
/// under the arch: the demo's phantom has one at 22-28 mm at half its length).
fn foot_piece(pieces: Vec<Vec<[f64; 3]>>, fr: &Frame) -> Option<Vec<[f64; 3]>> {
    let length = |p: &[[f64; 3]]| p.windows(2).map(|w| norm(sub(w[1], w[0]))).sum::<f64>();
    pieces
        .into_iter()
        .filter(|p| p.iter().any(|q| fr.z(*q) <= fr.band))
        .map(|p| (length(&p), p))
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, p)| p)
}

/// The piece whose point scores lowest by `score`.
fn nearest_piece(
    pieces: Vec<Vec<[f64; 3]>>,
    score: impl Fn([f64; 3]) -> f64,
) -> Option<Vec<[f64; 3]>> {
    pieces
        .into_iter()
        .map(|p| (p.iter().map(|q| score(*q)).fold(f64::INFINITY, f64::min), p))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, p)| p)
}

/// The vertical section across the axis at `x` (frame coordinates: y, z of its points).
fn across(mesh: &Mesh, fr: &Frame, x: f64) -> Vec<[f64; 2]> {
    let d = dot(fr.pternion, fr.fwd) + x;
    section(mesh, fr.fwd, d)
        .iter()
        .flatten()
        .filter(|p| fr.z(**p) <= fr.band)
        .map(|p| [fr.y(*p), fr.z(*p)])
        .collect()
}

/// Finds the measuring frame of a foot's closed skin (see the module docs).
pub fn frame(mesh: &Mesh, inp: &Inputs) -> Result<Frame, String> {
    let v = &mesh.vertices;
    if v.len() < 4 || mesh.triangles.len() < 4 {
        return Err(format!(
            "the skin has {} vertices and {} triangles: too few to measure",
            v.len(),
            mesh.triangles.len()
        ));
    }
    if !(inp.band > 0.0) {
        return Err(format!(
            "foot_band {}: a height above the floor > 0 mm expected",
            inp.band
        ));
    }
    let floor = match &inp.fixed {
        Some(f) => f.floor,
        None => v.iter().map(|p| p[2]).fold(f64::INFINITY, f64::min),
    };
    let foot: Vec<[f64; 3]> = v
        .iter()
        .filter(|p| p[2] - floor <= inp.band)
        .copied()
        .collect();
    let mut fwd = match (&inp.fixed, inp.forward) {
        (Some(f), _) => f.fwd,
        (None, Some(f)) => unit([f[0], f[1], 0.0]),
        (None, None) => {
            let top = v.iter().map(|p| p[2]).fold(f64::MIN, f64::max);
            crate::anatomy::register::FootLandmarks::find(v, top)?.fwd
        }
    };
    let mut fr = None;
    // up to three times: the axis through the heel centre and the toe found along the last one
    for _ in 0..3 {
        let left = cross([0.0, 0.0, 1.0], fwd);
        let xs = |p: &[f64; 3]| dot(*p, fwd);
        let pternion = *foot
            .iter()
            .min_by(|a, b| xs(a).total_cmp(&xs(b)))
            .ok_or_else(|| format!("no skin within {} mm of the floor", inp.band))?;
        let tip = *foot.iter().max_by(|a, b| xs(a).total_cmp(&xs(b))).unwrap();
        let length = xs(&tip) - xs(&pternion);
        if !(length > 20.0) {
            return Err(format!(
                "the foot is {length:.1} mm long along its axis: no foot to measure"
            ));
        }
        // the medial side: the hallux's
        let medial = match &inp.fixed {
            Some(f) => f.medial,
            None if medial_side(&foot, &fwd, &left, xs(&pternion), length, inp) > 0.0 => left,
            None => [-left[0], -left[1], 0.0],
        };
        let mut f = Frame {
            floor,
            fwd,
            medial,
            pternion,
            length,
            heel_centre: pternion,
            toe: tip,
            second_toe: false,
            band: inp.band,
        };
        if inp.fixed.is_none() {
            // the heel and the ball stand on the floor (the skin's lowest height)
            let low = |lo: f64, hi: f64| {
                foot.iter()
                    .filter(|p| (lo..=hi).contains(&(f.x(**p) / length)))
                    .map(|p| f.z(*p))
                    .fold(f64::INFINITY, f64::min)
            };
            let (heel, ball) = (low(0.0, 0.25), low(0.55, 0.85));
            if !(heel <= 10.0 && ball <= 10.0) {
                return Err(format!(
                    "no floor plane: the heel's lowest point stands {heel:.1} mm and the ball's {ball:.1} mm above the skin's lowest height (a foot standing flat, heel and ball on the floor, expected; measure a bent foot as a pose of the rest shape)"
                ));
            }
        }
        // the heel centre: the middle of the breadth at 15 % of the length
        let heel = across(mesh, &f, 0.15 * length);
        if heel.len() < 2 {
            return Err("no section of the heel at 15 % of the foot's length".into());
        }
        let (lo, hi) = heel
            .iter()
            .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p[0]), a.1.max(p[0])));
        f.heel_centre = f.point(0.15 * length, 0.5 * (lo + hi), 0.0);
        let (toe, second) = match second_toe(&front_surface(mesh, &f), &f) {
            Some(t) => (t, true),
            None => (tip, false),
        };
        f.toe = toe;
        f.second_toe = second;
        let d = sub(toe, f.heel_centre);
        let new = unit([d[0], d[1], 0.0]);
        let turn = dot(new, fwd).clamp(-1.0, 1.0).acos();
        fr = Some(f);
        if turn < 1e-4 || inp.forward.is_some() || inp.fixed.is_some() {
            break;
        }
        fwd = new;
    }
    Ok(fr.unwrap())
}

/// Refuses a skin whose toes no view saw: where `observed` is known (a fused skin's nodes),
/// a tenth at least of the nodes below the foot band within 5 mm of the foot's front (along
/// the axis) must lie where a range image saw the surface.
pub fn toes_seen(fr: &Frame, nodes: &[[f64; 3]], observed: &[bool]) -> Result<(), String> {
    if observed.len() != nodes.len() {
        return Ok(());
    }
    let front: Vec<bool> = nodes
        .iter()
        .zip(observed)
        .filter(|(p, _)| fr.z(**p) <= fr.band && fr.x(**p) >= fr.length - 5.0)
        .map(|(_, &o)| o)
        .collect();
    let seen = front.iter().filter(|&&o| o).count();
    if front.is_empty() || 10 * seen >= front.len() {
        Ok(())
    } else {
        Err(format!(
            "no toes in view: {seen} of the {} skin nodes at the foot's front (within 5 mm of its tip) were seen by a range image; the foot length and the toes' measurements would be of the fusion's fill",
            front.len()
        ))
    }
}

/// +1 when the medial side is `left` of `fwd`, −1 when right: from the fitted MTP joints
/// (the first's side), else the side of the midfoot (35–60 % of the length) with fewer
/// skin points within 3 mm of the midfoot's lowest point (the arch stands off it, the
/// lateral border is lowest). Not of the floor: the VHF foot's midfoot stands 17.6 mm
/// above its heel and ball, no point was within 3 mm of the floor, and every foot was
/// taken for a right one (its mirror image, a left foot, had MTP1 and MTP5 swapped).
fn medial_side(
    foot: &[[f64; 3]],
    fwd: &[f64; 3],
    left: &[f64; 3],
    x0: f64,
    length: f64,
    inp: &Inputs,
) -> f64 {
    let joint = |n: &str| inp.joints.iter().find(|(k, _)| k == n).map(|(_, c)| *c);
    if let (Some(a), Some(b)) = (joint("mtp1"), joint("mtp5")) {
        return dot(sub(a, b), *left).signum();
    }
    let mid: Vec<&[f64; 3]> = foot
        .iter()
        .filter(|p| {
            let x = dot(**p, *fwd) - x0;
            x > 0.35 * length && x < 0.6 * length
        })
        .collect();
    if mid.is_empty() {
        return 1.0;
    }
    let c = mid.iter().map(|p| dot(**p, *left)).sum::<f64>() / mid.len() as f64;
    let low = mid.iter().map(|p| p[2]).fold(f64::INFINITY, f64::min);
    let (mut l, mut r) = (0usize, 0usize);
    for p in mid.iter().filter(|p| p[2] - low < 3.0) {
        if dot(**p, *left) > c {
            l += 1;
        } else {
            r += 1;
        }
    }
    if l <= r {
        1.0
    } else {
        -1.0
    }
}

/// The skin's surface in the front 25 % of the length and below the foot band, as points:
/// the vertices and points along every edge at most [`OUTLINE_STEP`] apart. The toes'
/// outline is the surface's, not its vertices': a net's nodes stand in columns about 2 mm
/// apart across the axis, and a 1 mm bin between two columns holds only nodes on a toe's
/// top and underside, 4 mm behind its tip (on the VHF phantom simulated at seed 3 that
/// made a hallux of three peaks, took the hallux for the second toe and turned the foot
/// axis 5°).
fn front_surface(mesh: &Mesh, fr: &Frame) -> Vec<[f64; 3]> {
    let v = &mesh.vertices;
    let keep = |p: [f64; 3]| fr.x(p) > 0.75 * fr.length && fr.z(p) <= fr.band;
    let mut out: Vec<[f64; 3]> = v.iter().copied().filter(|p| keep(*p)).collect();
    for t in &mesh.triangles {
        for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
            // both ends in the band (an edge shared by two faces is sampled twice: the
            // same points, and an open mesh's border edges are not missed)
            let (a, b) = (a as usize, b as usize);
            if a >= v.len() || b >= v.len() {
                continue;
            }
            let (p, q) = (v[a], v[b]);
            if fr.z(p) > fr.band || fr.z(q) > fr.band || !(keep(p) || keep(q)) {
                continue;
            }
            let n = (norm(sub(q, p)) / OUTLINE_STEP).ceil() as usize;
            out.extend((1..n).map(|k| {
                let t = k as f64 / n as f64;
                [0, 1, 2].map(|c| p[c] + t * (q[c] - p[c]))
            }));
        }
    }
    out
}

/// The most apart two points along an edge of [`front_surface`] stand (mm).
const OUTLINE_STEP: f64 = 0.25;

/// The second toe's tip: the toes' front outline (the most anterior point of `front`, the
/// skin's surface sampled by [`front_surface`], per 1 mm across the axis, in the front 25 %
/// of the length) has a peak per toe standing at least 1.5 mm proud of the valleys either
/// side; the second from the medial side.
fn second_toe(foot: &[[f64; 3]], fr: &Frame) -> Option<[f64; 3]> {
    let front: Vec<&[f64; 3]> = foot
        .iter()
        .filter(|p| fr.x(**p) > 0.75 * fr.length)
        .collect();
    let (lo, hi) = front.iter().fold((f64::MAX, f64::MIN), |a, p| {
        (a.0.min(fr.y(**p)), a.1.max(fr.y(**p)))
    });
    if !(hi > lo) {
        return None;
    }
    let n = ((hi - lo) / 1.0).ceil() as usize + 1;
    let mut best: Vec<Option<[f64; 3]>> = vec![None; n];
    for p in &front {
        let k = ((fr.y(**p) - lo) / 1.0) as usize;
        if best[k].is_none_or(|b| fr.x(b) < fr.x(**p)) {
            best[k] = Some(**p);
        }
    }
    let ext: Vec<f64> = best
        .iter()
        .map(|b| b.map_or(f64::NEG_INFINITY, |p| fr.x(p)))
        .collect();
    // peaks: local maxima whose drop to the lower of the two sides' minima (up to the
    // next higher point, or the end) is ≥ 1.5 mm; medial (high y) first
    let mut peaks = Vec::new();
    for i in 0..n {
        if !ext[i].is_finite()
            || (i > 0 && ext[i - 1] > ext[i])
            || (i + 1 < n && ext[i + 1] > ext[i])
        {
            continue;
        }
        let side = |it: &mut dyn Iterator<Item = usize>| {
            let mut m = ext[i];
            for j in it {
                if ext[j] > ext[i] {
                    break;
                }
                if ext[j].is_finite() {
                    m = m.min(ext[j]);
                }
            }
            ext[i] - m
        };
        let up = side(&mut (i + 1..n));
        let down = side(&mut (0..i).rev());
        if up.min(down) >= 1.5 {
            peaks.push(i);
        }
    }
    peaks.dedup_by(|a, b| *a == *b + 1);
    peaks.sort_by(|a, b| b.cmp(a));
    peaks.get(1).and_then(|&i| best[i])
}

/// Measures a foot's closed skin: every measurement of docs/measurements.md that the skin
/// (and, where fitted, the joints) allows, in the frame returned with them.
pub fn measure(mesh: &Mesh, inp: &Inputs) -> Result<(Frame, Vec<Measurement>), String> {
    measure_with_ball(mesh, inp).map(|(f, m, _)| (f, m))
}

/// [`measure`], and the points taken as metatarsale tibiale and fibulare (each a vertex
/// and an offset from it).
#[allow(clippy::type_complexity)]
pub fn measure_with_ball(
    mesh: &Mesh,
    inp: &Inputs,
) -> Result<(Frame, Vec<Measurement>, [(usize, [f64; 3]); 2]), String> {
    let fr = frame(mesh, inp)?;
    let l = fr.length;
    let foot: Vec<[f64; 3]> = mesh
        .vertices
        .iter()
        .filter(|p| fr.z(**p) <= fr.band)
        .copied()
        .collect();
    let mut out = Vec::new();
    let mut put = |name, value, landmarks, lines| {
        out.push(Measurement::new(name, value, landmarks).drawn(lines))
    };
    let floor = |p: [f64; 3]| fr.point(fr.x(p), fr.y(p), 0.0);
    let yc = fr.y(fr.heel_centre);
    put(
        "foot_length_mm",
        l,
        vec![
            ("pternion", fr.pternion),
            ("acropodion", acropodion(&foot, &fr)),
        ],
        vec![vec![fr.point(0.0, yc, 0.0), fr.point(l, yc, 0.0)]],
    );
    put(
        "foot_axis",
        f64::from(u8::from(fr.second_toe)),
        vec![("heel_centre", fr.heel_centre), ("toe", fr.toe)],
        vec![vec![floor(fr.heel_centre), floor(fr.toe)]],
    );
    // the ball: the metatarsal heads' most medial and lateral skin points
    let joint = |n: &str| inp.joints.iter().find(|(k, _)| k == n).map(|(_, c)| *c);
    // the most medial (lateral) point: on a nearly straight border the extreme slides
    // along it with the noise, so the middle (along the axis) of the stretch within
    // PLATEAU of the extreme
    let v = &mesh.vertices;
    // in a pose, the rest shape's points: the tape stays where it was laid on the skin
    let ball_at = match inp.ball {
        Some(b) if b.iter().all(|(i, _)| *i < v.len()) => b,
        Some(b) => {
            return Err(format!(
                "ball points on nodes {} and {} of a skin of {} nodes",
                b[0].0,
                b[1].0,
                v.len()
            ))
        }
        None => [
            ball_point(mesh, &fr, (0.55, 0.85), 1.0).ok_or("no skin where the ball should be")?,
            ball_point(mesh, &fr, (0.50, 0.80), -1.0).ok_or("no skin where the ball should be")?,
        ],
    };
    let at = |(i, d): (usize, [f64; 3])| [v[i][0] + d[0], v[i][1] + d[1], v[i][2] + d[2]];
    let (mt1, mt5) = (at(ball_at[0]), at(ball_at[1]));
    let flat = |p: [f64; 3]| [p[0], p[1], 0.0];
    let ball = vec![("metatarsale_tibiale", mt1), ("metatarsale_fibulare", mt5)];
    put(
        "ball_width_mm",
        norm(sub(flat(mt1), flat(mt5))),
        ball.clone(),
        vec![vec![floor(mt1), floor(mt5)]],
    );
    let heel = (1..=25)
        .map(|k| {
            let x = 0.01 * k as f64 * l;
            let s = across(mesh, &fr, x);
            let (lo, hi) = s
                .iter()
                .filter(|p| p[1] <= 0.12 * l)
                .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p[0]), a.1.max(p[0])));
            (hi - lo, x, lo, hi)
        })
        .filter(|w| w.0.is_finite() && w.0 > 0.0)
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .ok_or("no section of the heel")?;
    let (hm, hl) = (fr.point(heel.1, heel.3, 0.0), fr.point(heel.1, heel.2, 0.0));
    put(
        "heel_width_mm",
        heel.0,
        vec![("heel_medial", hm), ("heel_lateral", hl)],
        vec![vec![hm, hl]],
    );
    let (girth, ring) = vertical_girth(mesh, mt1, mt5).ok_or("no section through the ball")?;
    put("ball_girth_mm", girth, ball.clone(), vec![ring]);
    // the instep: the foot's piece of the section at half the length, whole: the dorsum
    // may stand above the foot band
    let mid: Vec<[f64; 2]> = foot_piece(
        section_pieces(mesh, fr.fwd, dot(fr.pternion, fr.fwd) + 0.5 * l),
        &fr,
    )
    .unwrap_or_default()
    .iter()
    .map(|p| [fr.y(*p), fr.z(*p)])
    .collect();
    if mid.len() < 3 {
        return Err("no section at half the foot's length".into());
    }
    let top = mid
        .iter()
        .copied()
        .max_by(|a, b| a[1].total_cmp(&b[1]))
        .unwrap();
    let instep = fr.point(0.5 * l, top[0], top[1]);
    let hull = convex_hull(&mid);
    let ring = hull
        .iter()
        .chain(hull.first())
        .map(|q| fr.point(0.5 * l, q[0], q[1]))
        .collect();
    put(
        "instep_girth_mm",
        perimeter(&hull),
        vec![("instep", instep)],
        vec![ring],
    );
    put(
        "instep_height_mm",
        top[1],
        vec![("instep", instep)],
        vec![vec![floor(instep), instep]],
    );
    // the arch: the height of the sole's medial edge (where the section's lower outline,
    // followed medially from its lowest point, steepens past 45°), highest over 30-60 %
    let (h, arch_x, arch_y) = (30..=60)
        .filter_map(|k| {
            let x = 0.01 * k as f64 * l;
            let piece = foot_piece(
                section_pieces(mesh, fr.fwd, dot(fr.pternion, fr.fwd) + x),
                &fr,
            )?;
            let yz: Vec<[f64; 2]> = piece.iter().map(|p| [fr.y(*p), fr.z(*p)]).collect();
            sole_edge(&yz).map(|e| (e[1], x, e[0]))
        })
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .ok_or("no sole under the arch")?;
    let arch = fr.point(arch_x, arch_y, h);
    put(
        "arch_height_mm",
        h,
        vec![("arch", arch)],
        vec![vec![floor(arch), arch]],
    );
    let from_heel = |p: [f64; 3]| vec![vec![fr.point(0.0, fr.y(p), 0.0), floor(p)]];
    put(
        "mtp1_from_heel_mm",
        fr.x(mt1),
        vec![("metatarsale_tibiale", mt1)],
        from_heel(mt1),
    );
    put(
        "mtp5_from_heel_mm",
        fr.x(mt5),
        vec![("metatarsale_fibulare", mt5)],
        from_heel(mt5),
    );
    let (angle, a, b, edges) = hallux_angle(&foot, &fr).ok_or("no medial outline of the foot")?;
    put(
        "hallux_angle_deg",
        angle,
        vec![("medial_arch_tangent", a), ("medial_hallux_tangent", b)],
        edges,
    );
    put(
        "volume_ml",
        volume_below(mesh, fr.floor + inp.volume_height) / 1000.0,
        vec![],
        vec![],
    );
    if let Some(a) = joint("ankle") {
        put(
            "ankle_height_mm",
            fr.z(a),
            vec![("ankle", a)],
            vec![vec![floor(a), a]],
        );
    }
    for (k, name, lm) in [
        (1, "mtp1_joint_from_heel_mm", "mtp1"),
        (2, "mtp2_joint_from_heel_mm", "mtp2"),
        (3, "mtp3_joint_from_heel_mm", "mtp3"),
        (4, "mtp4_joint_from_heel_mm", "mtp4"),
        (5, "mtp5_joint_from_heel_mm", "mtp5"),
    ] {
        if let Some(j) = joint(&format!("mtp{k}")) {
            put(name, fr.x(j), vec![(lm, j)], vec![]);
        }
    }
    Ok((fr, out, ball_at))
}

/// A metatarsal point: on the outline's most medial (`sign` +1) or lateral (−1) stretch
/// in the window (`lo`–`hi` of the length; the same with or without a fitted anatomy, so
/// that a foot measures the same either way), the point of the outline at the centroid, along the axis, of the cap the
/// outline makes within [`PLATEAU`] of its extreme (each 0.5 mm section across the axis
/// its breadth's extreme; the centroid of that cap is steady where the extreme itself
/// slides along a nearly straight border with the noise); as the nearest vertex and the
/// offset from it.
fn ball_point(
    mesh: &Mesh,
    fr: &Frame,
    (lo, hi): (f64, f64),
    sign: f64,
) -> Option<(usize, [f64; 3])> {
    let (x0, x1) = (lo * fr.length, hi * fr.length);
    let n = ((x1 - x0) / 0.5).round() as usize;
    let outline: Vec<(f64, [f64; 3])> = (0..=n)
        .filter_map(|k| {
            let x = x0 + (x1 - x0) * k as f64 / n.max(1) as f64;
            section(mesh, fr.fwd, dot(fr.pternion, fr.fwd) + x)
                .iter()
                .flatten()
                .filter(|p| fr.z(**p) <= fr.band)
                .max_by(|a, b| (sign * fr.y(**a)).total_cmp(&(sign * fr.y(**b))))
                .map(|p| (x, *p))
        })
        .collect();
    let top = outline
        .iter()
        .map(|(_, p)| sign * fr.y(*p))
        .fold(f64::NEG_INFINITY, f64::max);
    let (mut sw, mut sx) = (0.0, 0.0);
    for (x, p) in &outline {
        let w = sign * fr.y(*p) - (top - PLATEAU);
        if w > 0.0 {
            sw += w;
            sx += w * x;
        }
    }
    if !(sw > 0.0) {
        return None;
    }
    let xc = sx / sw;
    // the outline's point at xc: between its two sections
    let k = outline.iter().position(|(x, _)| *x >= xc)?;
    let p = if k == 0 {
        outline[0].1
    } else {
        let ((xa, a), (xb, b)) = (outline[k - 1], outline[k]);
        let t = if xb > xa { (xc - xa) / (xb - xa) } else { 0.0 };
        [0, 1, 2].map(|c| a[c] + t * (b[c] - a[c]))
    };
    let i = (0..mesh.vertices.len()).min_by(|&a, &b| {
        norm(sub(mesh.vertices[a], p)).total_cmp(&norm(sub(mesh.vertices[b], p)))
    })?;
    Some((i, sub(p, mesh.vertices[i])))
}

/// Every landmark a measurement may name, in the order of the archive's `landmarks`.
pub const LANDMARKS: &[&str] = &[
    "pternion",
    "acropodion",
    "heel_centre",
    "toe",
    "metatarsale_tibiale",
    "metatarsale_fibulare",
    "heel_medial",
    "heel_lateral",
    "instep",
    "arch",
    "medial_arch_tangent",
    "medial_hallux_tangent",
    "ankle",
    "mtp1",
    "mtp2",
    "mtp3",
    "mtp4",
    "mtp5",
];

/// A foot measured where a rigid motion `t` has carried it (a pose's step: `t` is the
/// hindfoot's transform from rest), as a [`Sheet`] in world coordinates: the skin and the
/// joints are taken back by `t`'s inverse and measured there, in the rest shape's frame
/// when `rest` is given, so that the measurements follow the foot, not the floor.
pub fn measure_moved(
    mesh: &Mesh,
    t: &nalgebra::Isometry3<f64>,
    joints: &[(String, [f64; 3])],
    rest: Option<&Sheet>,
    p: &MeasureParams,
) -> Result<Sheet, String> {
    let back = |p: &[f64; 3]| {
        let q = t.inverse_transform_point(&nalgebra::Point3::from(*p));
        [q.x, q.y, q.z]
    };
    let out = |p: [f64; 3]| {
        let q = t.transform_point(&nalgebra::Point3::from(p));
        [q.x, q.y, q.z]
    };
    let dir = |d: [f64; 3]| {
        let q = t.transform_vector(&nalgebra::Vector3::from(d));
        [q.x, q.y, q.z]
    };
    let local = Mesh {
        vertices: mesh.vertices.iter().map(back).collect(),
        triangles: mesh.triangles.clone(),
    };
    let joints: Vec<(String, [f64; 3])> =
        joints.iter().map(|(n, c)| (n.clone(), back(c))).collect();
    let (fr, mut values, ball) = measure_with_ball(
        &local,
        &Inputs {
            joints: &joints,
            forward: None,
            fixed: rest.map(|r| r.frame),
            band: p.foot_band,
            volume_height: p.volume_height,
            ball: rest.map(|r| r.ball),
        },
    )?;
    for m in &mut values {
        for l in &mut m.landmarks {
            l.1 = out(l.1);
        }
        for p in m.lines.iter_mut().flatten() {
            *p = out(*p);
        }
    }
    Ok(Sheet {
        frame: fr,
        ball,
        axes: [
            out(fr.origin()),
            dir(fr.fwd),
            dir(fr.medial),
            dir([0.0, 0.0, 1.0]),
        ],
        values,
    })
}

/// The rest shape measured: the skin `mesh` as it stands, with the anatomy's joints where
/// it is fitted.
pub fn rest(
    mesh: &Mesh,
    anatomy: Option<&crate::anatomy::Anatomy>,
    p: &MeasureParams,
) -> Result<Sheet, String> {
    let joints = anatomy.map(|a| joint_points(&a.joints)).unwrap_or_default();
    measure_moved(mesh, &nalgebra::Isometry3::identity(), &joints, None, p)
}

/// Every step of a pose measured in the rest shape's frame carried by the hindfoot (the
/// bone on the ankle joint: the foot's body), at the rest shape's ball points (the same
/// skin nodes), the joints posed; `faces` the skin net's. In parallel over the steps; the sheets in step order.
pub fn pose(
    faces: &[[u32; 3]],
    an: &crate::anatomy::Anatomy,
    pose: &crate::deform::Pose,
    rest: &Sheet,
    p: &MeasureParams,
) -> Result<Vec<Sheet>, String> {
    use rayon::prelude::*;
    let hind = an
        .bones
        .iter()
        .position(|b| b.joint.as_deref() == Some("ankle"));
    pose.steps
        .par_iter()
        .enumerate()
        .map(|(k, s)| {
            if s.bones.len() != an.bones.len() {
                return Err(format!(
                    "step {k}: {} bone transforms for {} bones",
                    s.bones.len(),
                    an.bones.len()
                ));
            }
            let t = hind
                .map(|b| crate::deform::isometry(&s.bones[b]))
                .unwrap_or_else(nalgebra::Isometry3::identity);
            let m = Mesh {
                vertices: s.nodes.clone(),
                triangles: faces.to_vec(),
            };
            let joints = joint_points(&crate::deform::posed_joints(an, s));
            measure_moved(&m, &t, &joints, Some(rest), p).map_err(|e| format!("step {k}: {e}"))
        })
        .collect()
}

fn joint_points(js: &[crate::phantom::Joint]) -> Vec<(String, [f64; 3])> {
    js.iter().map(|j| (j.name.clone(), j.centre)).collect()
}

/// One state's measurements (a step of a pose, or the rest shape): the frame they were
/// taken in (its own coordinates) and, in world coordinates, its axes and the landmarks.
#[derive(Debug, Clone)]
pub struct Sheet {
    pub frame: Frame,
    /// The frame's origin (the pternion's foot on the floor), the foot axis, the medial
    /// direction and up, in the world.
    pub axes: [[f64; 3]; 4],
    pub values: Vec<Measurement>,
    /// The points taken as metatarsale tibiale and fibulare: a skin vertex each and the
    /// offset from it (in the measuring frame's coordinates).
    pub ball: [(usize, [f64; 3]); 2],
}

/// The measurements of one state as a table: `rest` (one row), or a pose (a row per
/// step) — what the archive's `/measurements/STATE` holds and the exports write.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Table {
    pub state: String,
    /// The measurements' names, in [`DEFINITIONS`] order.
    pub names: Vec<String>,
    /// Per step, a value per name.
    pub values: Vec<Vec<f64>>,
    /// The landmarks' names, in [`LANDMARKS`] order, and per step their world points.
    pub landmark_names: Vec<String>,
    pub landmarks: Vec<Vec<[f64; 3]>>,
    /// The landmarks each measurement was taken from.
    pub uses: Vec<(String, Vec<String>)>,
    /// Per step the frame's origin, axis, medial direction and up (world).
    pub axes: Vec<[[f64; 3]; 4]>,
    /// The pose's joints and, per step, their angles (radians); empty for `rest`.
    pub joints: Vec<String>,
    pub angles: Vec<Vec<f64>>,
}

impl Table {
    /// The table of `sheets` (one per step, each with the same measurements).
    pub fn new(state: &str, sheets: &[Sheet]) -> Result<Table, String> {
        let first = sheets.first().ok_or("no steps to tabulate")?;
        let names: Vec<String> = first.values.iter().map(|m| m.name.to_string()).collect();
        let mut landmark_names: Vec<String> = Vec::new();
        for &l in LANDMARKS {
            if first
                .values
                .iter()
                .any(|m| m.landmarks.iter().any(|x| x.0 == l))
            {
                landmark_names.push(l.to_string());
            }
        }
        let mut t = Table {
            state: state.to_string(),
            uses: first
                .values
                .iter()
                .map(|m| {
                    (
                        m.name.to_string(),
                        m.landmarks.iter().map(|l| l.0.to_string()).collect(),
                    )
                })
                .collect(),
            names,
            landmark_names,
            ..Default::default()
        };
        for (k, s) in sheets.iter().enumerate() {
            let here: Vec<&str> = s.values.iter().map(|m| m.name).collect();
            if here != t.names.iter().map(String::as_str).collect::<Vec<_>>() {
                return Err(format!(
                    "step {k} gives the measurements {here:?}, step 0 {:?}",
                    t.names
                ));
            }
            t.values.push(s.values.iter().map(|m| m.value).collect());
            let mut pts = Vec::new();
            for l in &t.landmark_names {
                let p = s
                    .values
                    .iter()
                    .flat_map(|m| &m.landmarks)
                    .find(|x| x.0 == l)
                    .ok_or_else(|| format!("step {k} has no landmark {l}"))?;
                pts.push(p.1);
            }
            t.landmarks.push(pts);
            t.axes.push(s.axes);
        }
        Ok(t)
    }

    /// A measurement's value at every step.
    pub fn column(&self, name: &str) -> Option<Vec<f64>> {
        let i = self.names.iter().position(|n| n == name)?;
        Some(self.values.iter().map(|r| r[i]).collect())
    }

    /// A landmark's world point at every step.
    pub fn landmark(&self, name: &str) -> Option<Vec<[f64; 3]>> {
        let i = self.landmark_names.iter().position(|n| n == name)?;
        Some(self.landmarks.iter().map(|r| r[i]).collect())
    }
}

/// The medial edge of a section's sole: following the closed outline `yz` (across, medial
/// positive; height) from its lowest point towards the medial side, resampled every
/// 0.5 mm of arc, the point where its slope first reaches 45° within the first 5 mm of arc
/// that rise at 45° on average (a shorter bump of the sole does not count); where none
/// does before the outline turns back, its most medial point.
fn sole_edge(yz: &[[f64; 2]]) -> Option<[f64; 2]> {
    let n = yz.len().checked_sub(1).filter(|&n| n >= 3)?;
    let i0 = (0..n).min_by(|&a, &b| yz[a][1].total_cmp(&yz[b][1]))?;
    let step = if yz[(i0 + 1) % n][0] >= yz[(i0 + n - 1) % n][0] {
        1
    } else {
        n - 1
    };
    // the path, resampled at 0.5 mm of arc, until it turns back laterally
    let mut path = vec![yz[i0]];
    let (mut i, mut carry) = (i0, 0.0);
    for _ in 0..n {
        let j = (i + step) % n;
        let (a, b) = (yz[i], yz[j]);
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let mut t = 0.5 - carry;
        while t <= len {
            path.push([
                a[0] + t / len * (b[0] - a[0]),
                a[1] + t / len * (b[1] - a[1]),
            ]);
            t += 0.5;
        }
        carry = len - (t - 0.5);
        if b[0] < a[0] - 1e-9 || j == i0 {
            break;
        }
        i = j;
    }
    // the first 5 mm of arc (10 samples) that rise at 45° on average (a bump of the sole
    // shorter than that does not count), and in it the first point where the outline's
    // own slope (over 1 mm) reaches 45°: a smooth outline's tangent point, a corner's
    // corner
    const SPAN: usize = 10;
    let rise = |k: usize| path[k + SPAN][1] - path[k][1];
    let need = 0.5 * SPAN as f64 * std::f64::consts::FRAC_1_SQRT_2;
    let slope = |k: usize| {
        let (a, b) = (path[k - 1], path[k + 1]);
        (b[1] - a[1]) / (b[0] - a[0]).abs().max(1e-9)
    };
    if let Some(k) = (0..path.len().saturating_sub(SPAN)).find(|&k| rise(k) >= need) {
        for j in k.max(2)..k + SPAN {
            let (s0, s1) = (slope(j - 1), slope(j));
            if s1 >= 1.0 {
                let t = if s0 < 1.0 {
                    (1.0 - s0) / (s1 - s0)
                } else {
                    0.0
                };
                let (a, b) = (path[j - 1], path[j]);
                return Some([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]);
            }
        }
        return Some(path[k + SPAN / 2]);
    }
    path.into_iter().max_by(|a, b| a[0].total_cmp(&b[0]))
}

/// The volume (mm³) of a closed mesh below the height `h`: each triangle clipped to the
/// half-space z ≤ h and its signed tetrahedron summed with the apex on the plane z = h, so
/// that the cut's cap, which lies in that plane, adds nothing.
pub fn volume_below(mesh: &Mesh, h: f64) -> f64 {
    let apex = [0.0, 0.0, h];
    let mut v = 0.0;
    for t in &mesh.triangles {
        let p = t.map(|i| mesh.vertices[i as usize]);
        let mut poly: Vec<[f64; 3]> = Vec::with_capacity(4);
        for k in 0..3 {
            let (a, b) = (p[k], p[(k + 1) % 3]);
            if a[2] <= h {
                poly.push(a);
            }
            if (a[2] <= h) != (b[2] <= h) {
                let f = (h - a[2]) / (b[2] - a[2]);
                poly.push([0, 1, 2].map(|c| a[c] + f * (b[c] - a[c])));
            }
        }
        for k in 1..poly.len().saturating_sub(1) {
            let (a, b, c) = (
                sub(poly[0], apex),
                sub(poly[k], apex),
                sub(poly[k + 1], apex),
            );
            v += dot(a, cross(b, c)) / 6.0;
        }
    }
    v
}

/// The most anterior point of the foot along the axis.
fn acropodion(foot: &[[f64; 3]], fr: &Frame) -> [f64; 3] {
    *foot
        .iter()
        .max_by(|a, b| fr.x(**a).total_cmp(&fr.x(**b)))
        .unwrap()
}

/// The hallux angle (degrees) from the footprint's convex hull: the medial hull edges
/// over 45 % and 85 % of the length; and a point on each.
#[allow(clippy::type_complexity)]
fn hallux_angle(
    foot: &[[f64; 3]],
    fr: &Frame,
) -> Option<(f64, [f64; 3], [f64; 3], Vec<Vec<[f64; 3]>>)> {
    let pts: Vec<[f64; 2]> = foot.iter().map(|p| [fr.x(*p), fr.y(*p)]).collect();
    let h = convex_hull(&pts);
    // the medial edge spanning x: the hull edge with y above the centre line crossing x
    let edge = |x: f64| {
        (0..h.len())
            .map(|i| (h[i], h[(i + 1) % h.len()]))
            .filter(|(a, b)| (a[0] - x) * (b[0] - x) <= 0.0 && a[0] != b[0])
            .max_by(|(a, b), (c, d)| {
                let y =
                    |p: [f64; 2], q: [f64; 2]| p[1] + (x - p[0]) / (q[0] - p[0]) * (q[1] - p[1]);
                y(*a, *b).total_cmp(&y(*c, *d))
            })
    };
    let (a0, a1) = edge(0.45 * fr.length)?;
    let (b0, b1) = edge(0.85 * fr.length)?;
    let dir = |p: [f64; 2], q: [f64; 2]| {
        let (p, q) = if p[0] <= q[0] { (p, q) } else { (q, p) };
        (q[1] - p[1]).atan2(q[0] - p[0])
    };
    // the front tangent turned towards the lateral side (−y) is a valgus hallux
    let angle = (dir(a0, a1) - dir(b0, b1)).to_degrees();
    let on = |p: [f64; 2], q: [f64; 2], x: f64| {
        let t = (x - p[0]) / (q[0] - p[0]);
        fr.point(x, p[1] + t * (q[1] - p[1]), 0.0)
    };
    let edge =
        |p: [f64; 2], q: [f64; 2]| vec![fr.point(p[0], p[1], 0.0), fr.point(q[0], q[1], 0.0)];
    Some((
        angle,
        on(a0, a1, 0.45 * fr.length),
        on(b0, b1, 0.85 * fr.length),
        vec![edge(a0, a1), edge(b0, b1)],
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn get(m: &[Measurement], n: &str) -> f64 {
        m.iter()
            .find(|x| x.name == n)
            .unwrap_or_else(|| panic!("no {n}"))
            .value
    }

    /// An ellipsoid "foot" of half-axes a (x), b (y), c (z) standing on z = 0.
    fn ellipsoid(a: f64, b: f64, c: f64) -> Mesh {
        let mut m = Mesh::icosphere([0.0; 3], 1.0, 6);
        for v in &mut m.vertices {
            *v = [a * v[0], b * v[1], c * v[2] + c];
        }
        m
    }

    #[test]
    fn an_ellipsoid_measures_as_its_formulae_say() {
        let (a, b, c) = (120.0, 45.0, 28.0);
        let m = measure(
            &ellipsoid(a, b, c),
            &Inputs {
                forward: Some([1.0, 0.0, 0.0]),
                ..Default::default()
            },
        )
        .unwrap()
        .1;
        let l = 2.0 * a;
        let near = |n: &str, want: f64, tol: f64| {
            let v = get(&m, n);
            assert!((v - want).abs() <= tol, "{n}: {v:.3}, want {want:.3}");
        };
        near("foot_length_mm", l, 0.5);
        // smooth toes: the axis ends at the most anterior point
        near("foot_axis", 0.0, 0.0);
        near("instep_height_mm", 2.0 * c, 0.5);
        // the central section: an ellipse of half-axes b, c (Ramanujan's second formula)
        let h = ((b - c) / (b + c)).powi(2);
        let ell =
            std::f64::consts::PI * (b + c) * (1.0 + 3.0 * h / (10.0 + (4.0 - 3.0 * h).sqrt()));
        near("instep_girth_mm", ell, 0.5);
        // the heel's breadth is largest at 25 % of the length (X = -a/2)
        near("heel_width_mm", 2.0 * b * 0.75f64.sqrt(), 0.5);
        // metatarsale tibiale: the centroid of the outline's cap within PLATEAU of the
        // window's most medial point (its rear edge, 55 %: X = 0.1 a); fibulare likewise
        // from the widest (X = 0, the window's rear edge at 50 %)
        let y = |x: f64| b * (1.0 - (x / a).powi(2)).sqrt();
        let centroid = |x0: f64| {
            let (mut sw, mut sx) = (0.0, 0.0);
            for k in 0..=100_000 {
                let x = x0 + 0.7 * a * k as f64 / 100_000.0;
                let w = (y(x) - (y(x0) - PLATEAU)).max(0.0);
                sw += w;
                sx += w * x;
            }
            sx / sw
        };
        let (x1, x5) = (centroid(0.1 * a), centroid(0.0));
        let y1 = y(x1);
        near(
            "ball_width_mm",
            ((x1 - x5).powi(2) + (y1 + y(x5)).powi(2)).sqrt(),
            0.5,
        );
        near("mtp1_from_heel_mm", a + x1, 0.5);
        near("mtp5_from_heel_mm", a + x5, 0.5);
        // the ball girth: the vertical section through the two landmarks, sampled
        let lms = &m
            .iter()
            .find(|x| x.name == "ball_girth_mm")
            .unwrap()
            .landmarks;
        let (p, q) = (lms[0].1, lms[1].1);
        let mut upper = Vec::new();
        let mut lower = Vec::new();
        let span = ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2)).sqrt();
        for i in 0..=4000 {
            let t = i as f64 / 4000.0;
            let (x, y) = (p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]));
            let r = 1.0 - (x / a).powi(2) - (y / b).powi(2);
            let z = c * r.max(0.0).sqrt();
            upper.push([t * span, c + z]);
            lower.push([t * span, c - z]);
        }
        lower.reverse();
        upper.extend(lower);
        // the landmarks are mesh vertices, inside the ellipsoid by its chords' sag
        near("ball_girth_mm", perimeter(&convex_hull(&upper)), 0.5);
        // the arch: the sections' ellipses (half-axes b s, c s) reach 45° at the height
        // c - c² s / √(b² + c²), highest where s is least: the window's rear end (X = -0.4 a)
        let s = (1.0f64 - 0.16).sqrt();
        near(
            "arch_height_mm",
            c - c * c * s / (b * b + c * c).sqrt(),
            0.5,
        );
        // the medial tangents at X = -0.1 a and X = 0.7 a
        let slope = |x: f64| (-b * x / (a * a * (1.0 - (x / a).powi(2)).sqrt())).atan();
        near(
            "hallux_angle_deg",
            (slope(-0.1 * a) - slope(0.7 * a)).to_degrees(),
            0.5,
        );
        let vol = 4.0 / 3.0 * std::f64::consts::PI * a * b * c / 1000.0;
        near("volume_ml", vol, 0.002 * vol);
    }

    /// A box 250 × 90 × 80 mm with a notch under its sole across the whole width, 12 mm
    /// high at 45 % of its length, from 30 % to 60 %.
    fn notched_box() -> Mesh {
        let outline = [
            [0.0, 0.0],
            [75.0, 0.0],
            [112.5, 12.0],
            [150.0, 0.0],
            [250.0, 0.0],
            [250.0, 80.0],
            [0.0, 80.0],
        ];
        let n = outline.len() as u32;
        let mut m = Mesh::default();
        for y in [0.0, 90.0] {
            for p in outline {
                m.vertices.push([p[0], y, p[1]]);
            }
        }
        // the two side walls (fans from the last corner), the walls between them
        for k in 0..n - 2 {
            m.triangles.push([n - 1, k, k + 1]);
            m.triangles.push([n + n - 1, n + k + 1, n + k]);
        }
        for k in 0..n {
            let j = (k + 1) % n;
            m.triangles.push([k, n + k, n + j]);
            m.triangles.push([k, n + j, j]);
        }
        if crate::deform::volume(&m.vertices, &m.triangles) < 0.0 {
            for t in &mut m.triangles {
                t.swap(1, 2);
            }
        }
        m
    }

    #[test]
    fn a_notched_box_measures_as_built() {
        let m = measure(
            &notched_box(),
            &Inputs {
                forward: Some([1.0, 0.0, 0.0]),
                ..Default::default()
            },
        )
        .unwrap()
        .1;
        let near = |n: &str, want: f64| {
            let v = get(&m, n);
            assert!((v - want).abs() <= 1e-6, "{n}: {v}, want {want}");
        };
        near("foot_length_mm", 250.0);
        near("heel_width_mm", 90.0);
        // straight sides: the metatarsal points at their windows' middles (70 %, 65 %)
        let ball = (12.5f64 * 12.5 + 90.0 * 90.0).sqrt();
        near("ball_width_mm", ball);
        // girths and the instep whole, above the 60 mm foot band too
        near("ball_girth_mm", 2.0 * (ball + 80.0));
        // at 125 mm the sole is 8 mm up the notch
        near("instep_girth_mm", 2.0 * (90.0 + 72.0));
        near("instep_height_mm", 80.0);
        near("arch_height_mm", 12.0);
        near("mtp1_from_heel_mm", 175.0);
        near("mtp5_from_heel_mm", 162.5);
        near("hallux_angle_deg", 0.0);
        near(
            "volume_ml",
            (250.0 * 90.0 * 80.0 - 0.5 * 75.0 * 12.0 * 90.0) / 1000.0,
        );
    }

    /// The front of a 200 mm slab at `y` (0–80 mm, medial +y): five bumps (toes), the
    /// second from +y (at y 58, reaching x 198) 2 mm behind the first.
    fn slab_toes(y: f64) -> f64 {
        let toe = |c: f64, len: f64| {
            if (y - c).abs() < 6.0 {
                len * (1.0 - ((y - c) / 6.0).powi(2))
            } else {
                0.0
            }
        };
        180.0
            + toe(72.0, 20.0)
            + toe(58.0, 18.0)
            + toe(44.0, 14.0)
            + toe(30.0, 10.0)
            + toe(16.0, 6.0)
    }

    /// The slab's measuring frame: x along the axis from the heel at y 40, medial +y.
    fn slab_frame() -> Frame {
        Frame {
            floor: 0.0,
            fwd: [1.0, 0.0, 0.0],
            medial: [0.0, 1.0, 0.0],
            pternion: [0.0, 40.0, 0.0],
            length: 200.0,
            heel_centre: [0.0, 40.0, 0.0],
            toe: [0.0; 3],
            second_toe: false,
            band: FOOT_BAND,
        }
    }

    #[test]
    fn toes_parting_in_the_outline_give_the_second_toe() {
        // the slab filled with points 1 mm apart
        let mut pts = Vec::new();
        for i in 0..=200 {
            for j in 0..=80 {
                let (x, y) = (i as f64, j as f64);
                if x <= slab_toes(y) {
                    pts.push([x, y, 0.0]);
                }
            }
        }
        let fr = slab_frame();
        let t = second_toe(&pts, &fr).unwrap();
        assert!(
            (t[1] - 58.0).abs() <= 1.0 && (t[0] - 198.0).abs() <= 1.0,
            "{t:?}"
        );
    }

    #[test]
    fn the_toes_outline_is_the_surfaces_not_its_vertices() {
        // the slab's five toes as a mesh whose nodes stand in columns 2 mm apart across
        // the axis: the sole's columns (z 0) at even y reach the toes' front, the top's (z 8)
        // at odd y stand 4 mm behind it, as a net's nodes on a toe's top do; by the vertices
        // alone every odd 1 mm bin dips 4 mm and each toe is many peaks
        let front = slab_toes;
        let mut m = Mesh::default();
        for (first, z, back) in [(0.0, 0.0, 0.0), (1.0, 8.0, 4.0)] {
            let cols: Vec<f64> = (0..40).map(|j| first + 2.0 * j as f64).collect();
            let base = m.vertices.len() as u32;
            for &y in &cols {
                let x = front(y) - back;
                m.vertices
                    .extend([[0.0, y, z], [0.5 * x, y, z], [0.9 * x, y, z], [x, y, z]]);
            }
            for j in 0..cols.len() as u32 - 1 {
                for r in 0..3 {
                    let (a, b) = (base + 4 * j + r, base + 4 * (j + 1) + r);
                    m.triangles.extend([[a, b, a + 1], [a + 1, b, b + 1]]);
                }
            }
        }
        let fr = slab_frame();
        let t = second_toe(&front_surface(&m, &fr), &fr).unwrap();
        assert!(
            (t[1] - 58.0).abs() <= 1.0 && (t[0] - 198.0).abs() <= 1.0,
            "{t:?}"
        );
        let by_vertices = second_toe(&m.vertices, &fr).unwrap();
        assert!((by_vertices[1] - 58.0).abs() > 1.0, "{by_vertices:?}");
    }

    #[test]
    fn the_volume_below_a_height_is_the_cut_solids() {
        let m = notched_box();
        let notch = 0.5 * 75.0 * 12.0 * 90.0;
        for h in [30.0f64, 80.0, 200.0] {
            let want = 250.0 * 90.0 * h.min(80.0) - notch;
            let got = volume_below(&m, h);
            assert!((got - want).abs() < 1e-6 * want, "{h}: {got} {want}");
        }
        // through the notch: the solid below 6 mm lacks the notch's lower half
        let want = 250.0 * 90.0 * 6.0 - 0.5 * 37.5 * 6.0 * 90.0 - 6.0 * 37.5 * 90.0;
        assert!((volume_below(&m, 6.0) - want).abs() < 1e-6 * want);
    }

    #[test]
    fn a_foot_not_standing_and_toes_not_seen_are_refused() {
        // the ellipsoid tilted 20° nose down: its heel stands off the lowest height
        let mut m = ellipsoid(120.0, 45.0, 28.0);
        let (s, c) = 20f64.to_radians().sin_cos();
        for v in &mut m.vertices {
            *v = [c * v[0] + s * v[2], v[1], -s * v[0] + c * v[2]];
        }
        let e = measure(&m, &Inputs::default()).unwrap_err();
        assert!(e.contains("no floor plane"), "{e}");
        // a fused skin whose front nodes no range image saw
        let m = ellipsoid(120.0, 45.0, 28.0);
        let inp = Inputs {
            forward: Some([1.0, 0.0, 0.0]),
            ..Default::default()
        };
        let (fr, _) = measure(&m, &inp).unwrap();
        let seen: Vec<bool> = m.vertices.iter().map(|p| p[0] < 110.0).collect();
        let e = toes_seen(&fr, &m.vertices, &seen).unwrap_err();
        assert!(e.contains("no toes in view"), "{e}");
        assert!(toes_seen(&fr, &m.vertices, &vec![true; m.vertices.len()]).is_ok());
        assert!(toes_seen(&fr, &m.vertices, &[]).is_ok());
    }

    /// The archive's datasets carry each measurement's units and definition as written
    /// here (the schema is the archive's documentation).
    #[test]
    fn the_schema_holds_every_definition() {
        let schema = crate::schema::Schema::get();
        let g = schema.group("measurement_table");
        for (name, units, doc) in DEFINITIONS {
            let d = g
                .datasets
                .iter()
                .find(|d| d.name == *name)
                .unwrap_or_else(|| panic!("no dataset {name} in the schema"));
            assert_eq!((d.units.as_str(), d.doc.as_str()), (*units, *doc), "{name}");
        }
        for (l, _, _) in picture::LEGEND {
            assert!(DEFINITIONS.iter().any(|d| d.0 == *l), "{l}");
        }
    }

    #[test]
    fn what_is_no_foot_is_refused() {
        let tiny = Mesh::icosphere([0.0; 3], 5.0, 2);
        let e = measure(
            &tiny,
            &Inputs {
                forward: Some([1.0, 0.0, 0.0]),
                ..Default::default()
            },
        )
        .unwrap_err();
        assert!(e.contains("long"), "{e}");
        assert!(measure(&Mesh::default(), &Inputs::default())
            .unwrap_err()
            .contains("too few"));
    }
}
