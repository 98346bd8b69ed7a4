//! `rangebody preview`: pictures a user checks at a glance, one PNG per artifact, and an
//! `index.html` that lays them out with the archive's summary. Everything is drawn by our
//! own renderer ([`crate::render`]) or mapped pixel by pixel: no display, no GPU.
//!
//! - each capture's white frame (grey, stretched to its own range);
//! - each decode's code maps (colour map, black where not valid) and its valid mask;
//! - each range image: depth along its mean viewing direction (colour map);
//! - the fused surface, the skin and the anatomy shaded, from the lateral side and from
//!   the front;
//! - each pose: its start and last step side by side.

use crate::archive::Archive;
use crate::error::{Error, Result};
use crate::export::{self, turbo, AnatomyParts};
use crate::render::{Canvas, View};
use std::path::Path;

/// One picture written.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Picture {
    /// The file name inside the output folder.
    pub file: String,
    /// The archive path it shows.
    pub object: String,
    pub caption: String,
    pub width: usize,
    pub height: usize,
}

/// Everything `preview` wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Preview {
    pub pictures: Vec<Picture>,
    pub index: String,
    /// The page's first screen: each stage present and its key figures.
    pub glance: Vec<(String, String)>,
}

/// Writes the pictures of every artifact in `a` to `out` (created if missing) and the
/// `index.html`; `progress` is told each picture's name as it is drawn.
pub fn preview(a: &Archive, out: &Path, mut progress: impl FnMut(&str)) -> Result<Preview> {
    std::fs::create_dir_all(out).map_err(Error::io(out))?;
    let mut pics: Vec<Picture> = Vec::new();
    let mut glance: Vec<(String, String)> = Vec::new();
    let captures = a.pairs("captures");
    if !captures.is_empty() {
        let stations: std::collections::BTreeSet<&str> =
            captures.iter().map(|(s, _)| s.as_str()).collect();
        glance.push((
            "captures".into(),
            format!(
                "{} captures from {} station{}",
                captures.len(),
                stations.len(),
                if stations.len() == 1 { "" } else { "s" }
            ),
        ));
    }
    let mut save = |file: String, object: String, caption: String, (w, h, rgb): Image| {
        progress(&file);
        let p = out.join(&file);
        image::RgbImage::from_raw(w as u32, h as u32, rgb)
            .expect("buffer size")
            .save_with_format(&p, image::ImageFormat::Png)
            .map_err(|e| Error::bad_input(&p, format!("cannot write PNG: {e}")))?;
        pics.push(Picture {
            file,
            object,
            caption,
            width: w,
            height: h,
        });
        Ok::<(), Error>(())
    };
    for (s, p) in a.pairs("captures") {
        let cap = a.read_capture(&s, &p)?;
        let (img, which) = white_frame(&cap);
        save(
            format!("capture_{s}_{p}.png"),
            format!("/captures/{s}/{p}"),
            format!("{s} {p}: {which}"),
            img,
        )?;
    }
    for (s, p) in a.pairs("decode") {
        let d = a.read_decoded(&s, &p)?;
        for (name, img) in decode_maps(&d) {
            save(
                format!("decode_{s}_{p}_{name}.png"),
                format!("/decode/{s}/{p}"),
                format!("{s} {p}: {name}"),
                img,
            )?;
        }
    }
    let ranges = a.pairs("range");
    let mut points = 0usize;
    for (s, p) in ranges.iter().map(|(s, p)| (s.as_str(), p.as_str())) {
        let r = a.read_range(s, p)?;
        points += r.count_valid();
        // the camera's centre at that stage position, when the rig knows the station
        let eye = a
            .read_station(s)
            .ok()
            .map(|st| st.at_position(p).station_to_world.t)
            .map(|t| [t.x, t.y, t.z]);
        let (img, span) = range_depth(&r, eye);
        save(
            format!("range_{s}_{p}.png"),
            format!("/range/{s}/{p}"),
            format!(
                "{s} {p}: {} points, depth over {span:.0} mm",
                r.count_valid()
            ),
            img,
        )?;
    }
    if !ranges.is_empty() {
        glance.push((
            "range images".into(),
            format!("{} images, {} points", ranges.len(), thousands(points)),
        ));
    }
    if a.exists("fusion") {
        let f = a.read_fusion()?;
        let crate::fuse::SurfaceMesh {
            vertices: v,
            triangles: t,
            ..
        } = a.read_fusion_mesh(Some(&f))?;
        glance.push((
            "fusion".into(),
            format!(
                "{} mm voxels, {} surface points; the closed surface holds {:.0} ml",
                f.voxel,
                thousands(f.surface.len()),
                crate::geometry::volume(&v, &t) / 1000.0
            ),
        ));
        let v: Vec<[f64; 3]> = v.iter().map(|p| p.map(|c| c as f64)).collect();
        save(
            "fusion.png".into(),
            "/fusion".into(),
            format!(
                "fused surface ({} mm voxels): {} triangles",
                f.voxel,
                t.len()
            ),
            two_views(&[(&v, &t, SKIN)]),
        )?;
    }
    let skin = if a.exists("skin/net") {
        Some(a.read_skin()?)
    } else {
        None
    };
    if let Some((net, params)) = &skin {
        glance.push((
            "skin".into(),
            format!(
                "{} net, {} mm: {} nodes, {} springs; {:.0} ml inside",
                format!("{:?}", params.model).to_lowercase(),
                net.spacing,
                thousands(net.nodes.len()),
                thousands(net.springs.len()),
                crate::deform::volume(&net.nodes, &net.faces) / 1000.0
            ),
        ));
        save(
            "skin.png".into(),
            "/skin/net".into(),
            format!(
                "skin ({}, {} mm): {} nodes, {} faces",
                format!("{:?}", params.model).to_lowercase(),
                net.spacing,
                net.nodes.len(),
                net.faces.len()
            ),
            two_views(&[(&net.nodes, &net.faces, SKIN)]),
        )?;
    }
    if a.exists("anatomy") {
        let an = a.read_anatomy()?;
        let part = |w| {
            let m = export::anatomy_mesh(&an, w);
            let v: Vec<[f64; 3]> = m
                .points
                .positions
                .iter()
                .map(|p| p.map(|c| c as f64))
                .collect();
            (v, m.triangles)
        };
        let (bv, bt) = part(AnatomyParts::Bones);
        let (mv, mt) = part(AnatomyParts::Muscles);
        glance.push((
            "anatomy".into(),
            format!(
                "{} bones, joints {}{}; {}",
                an.bones.len(),
                an.joints
                    .iter()
                    .map(|j| j.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                if an.muscle.is_some() {
                    ", calf muscle"
                } else {
                    ""
                },
                if an.missing.is_empty() {
                    "nothing missing".to_string()
                } else {
                    format!("{} missing (see /anatomy)", an.missing.len())
                }
            ),
        ));
        save(
            "anatomy.png".into(),
            "/anatomy".into(),
            format!(
                "anatomy: {} bones, {} joints, {} fat springs",
                an.bones.len(),
                an.joints.len(),
                an.fat.node.len()
            ),
            two_views(&[(&bv, &bt, BONE), (&mv, &mt, MUSCLE)]),
        )?;
        if let Some((net, params)) = &skin {
            for name in a.poses() {
                let pose = a.read_pose(&name)?;
                if pose.last().nodes.len() != net.nodes.len() {
                    continue;
                }
                let img =
                    export::pose_picture(net, params, &an, &pose, export::PictureStyle::Surface)
                        .map_err(Error::Param)?;
                let deg: Vec<String> = an
                    .joints
                    .iter()
                    .zip(&pose.last().angles)
                    .filter(|(_, &t)| t != 0.0)
                    .map(|(j, t)| format!("{} {:.0}°", j.name, t.to_degrees()))
                    .collect();
                let v0 = crate::deform::volume(&pose.steps[0].nodes, &net.faces);
                let v1 = crate::deform::volume(&pose.last().nodes, &net.faces);
                glance.push((
                    format!("pose {name}"),
                    format!(
                        "{}; {} steps; volume {:+.2} %",
                        deg.join(", "),
                        pose.steps.len() - 1,
                        100.0 * (v1 - v0) / v0
                    ),
                ));
                save(
                    format!("pose_{name}.png"),
                    format!("/poses/{name}"),
                    format!("pose {name}: {} (rest left)", deg.join(", ")),
                    img,
                )?;
            }
        }
    }
    for state in a.measured_states() {
        let t = a.read_measurements(&state)?;
        let last = t.values.len() - 1;
        let v = |n: &str| t.column(n).map_or(f64::NAN, |c| c[last]);
        if state == "rest" {
            glance.push((
                "foot".into(),
                format!(
                    "length {:.1} mm, ball girth {:.1} mm, ball width {:.1} mm, instep girth {:.1} mm",
                    v("foot_length_mm"),
                    v("ball_girth_mm"),
                    v("ball_width_mm"),
                    v("instep_girth_mm")
                ),
            ));
        }
        let caption = format!(
            "measurements {state}{}: foot length {:.1} mm, ball girth {:.1} mm, ball width {:.1} mm, instep girth {:.1} mm (from above and from the medial side)",
            if last > 0 { format!(" (step {last})") } else { String::new() },
            v("foot_length_mm"),
            v("ball_girth_mm"),
            v("ball_width_mm"),
            v("instep_girth_mm"),
        );
        save(
            format!("measurements_{state}.png"),
            format!("/measurements/{state}"),
            caption,
            measurements_picture(a, &state)?,
        )?;
    }
    let html = index_html(a, &pics, &glance)?;
    let index = out.join("index.html");
    std::fs::write(&index, html).map_err(Error::io(&index))?;
    Ok(Preview {
        pictures: pics,
        index: "index.html".into(),
        glance,
    })
}

/// `n` with thin spaces between thousands (12 345 678).
fn thousands(n: usize) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i) % 3 == 0 {
            out.push('\u{2009}');
        }
        out.push(c);
    }
    out
}

type Image = (usize, usize, Vec<u8>);

const SKIN: [f64; 3] = [0.93, 0.78, 0.66];
const BONE: [f64; 3] = [0.92, 0.90, 0.82];
const MUSCLE: [f64; 3] = [0.80, 0.30, 0.28];

/// The capture's white frame (or, without one, its brightest frame), stretched to its
/// range: what the camera saw under full light.
fn white_frame(cap: &crate::capture::Capture) -> (Image, &'static str) {
    use crate::capture::{FrameRole, Frames};
    let [n, h, w] = cap.frames.shape();
    let roles = cap.layout.roles();
    let white = roles.iter().position(|r| matches!(r, FrameRole::White));
    let frame = |k: usize| -> Vec<f64> {
        match &cap.frames {
            Frames::U8(f) => f
                .index_axis(ndarray::Axis(0), k)
                .iter()
                .map(|&v| v as f64)
                .collect(),
            Frames::U16(f) => f
                .index_axis(ndarray::Axis(0), k)
                .iter()
                .map(|&v| v as f64)
                .collect(),
        }
    };
    let (pixels, which) = match white {
        Some(k) => (frame(k), "white frame"),
        None => {
            let sums: Vec<f64> = (0..n).map(|k| frame(k).iter().sum()).collect();
            // the first of the brightest
            let best = (0..n)
                .max_by(|&i, &j| sums[i].total_cmp(&sums[j]).then(j.cmp(&i)))
                .unwrap_or(0);
            (
                frame(best),
                "brightest frame (no white frame in the layout)",
            )
        }
    };
    let max = pixels.iter().copied().fold(1.0, f64::max);
    let rgb = pixels
        .iter()
        .flat_map(|&v| [(v / max * 255.0).round() as u8; 3])
        .collect();
    ((w, h, rgb), which)
}

/// Each axis's code map and the decode's valid mask, from the export's decode pictures.
fn decode_maps(d: &crate::decode::Decoded) -> Vec<(String, Image)> {
    let (h, w) = d.shape();
    let axes: Vec<&str> = d.axes.iter().map(|a| a.axis.name()).collect();
    export::decode_images(d)
        .into_iter()
        .filter_map(|(name, rgb)| {
            let name = if axes.contains(&name.as_str()) {
                format!("{name}_code")
            } else if name == "valid" {
                name
            } else {
                return None;
            };
            Some((name, (w, h, rgb)))
        })
        .collect()
}

/// Range: each point's distance from the camera's centre `eye` (without one, depth along
/// the image's mean viewing direction, against its normals, which face the camera), near
/// red to far blue over the 1st–99th percentile; black where nothing was measured.
/// Returns the picture and the range's span (mm).
fn range_depth(r: &crate::range::RangeImage, eye: Option<[f64; 3]>) -> (Image, f64) {
    let (h, w) = r.shape();
    let mut dir = [0.0f64; 3];
    if let (None, Some(n)) = (eye, &r.normals) {
        for y in 0..h {
            for x in 0..w {
                if r.valid[[y, x]] != 0 && n[[y, x, 0]].is_finite() {
                    for k in 0..3 {
                        dir[k] -= n[[y, x, k]] as f64;
                    }
                }
            }
        }
    }
    let l = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
    let dir = if l > 0.0 {
        dir.map(|v| v / l)
    } else {
        [0.0, 0.0, -1.0]
    };
    let depth = |y: usize, x: usize| -> f64 {
        let p = [0, 1, 2].map(|k| r.points[[y, x, k]] as f64);
        match eye {
            Some(e) => {
                ((p[0] - e[0]).powi(2) + (p[1] - e[1]).powi(2) + (p[2] - e[2]).powi(2)).sqrt()
            }
            None => (0..3).map(|k| p[k] * dir[k]).sum(),
        }
    };
    let mut ds: Vec<f64> = (0..h * w)
        .filter(|&i| r.valid[[i / w, i % w]] != 0)
        .map(|i| depth(i / w, i % w))
        .filter(|d| d.is_finite())
        .collect();
    ds.sort_by(f64::total_cmp);
    let q = |f: f64| {
        if ds.is_empty() {
            0.0
        } else {
            ds[((ds.len() - 1) as f64 * f).round() as usize]
        }
    };
    let (lo, hi) = (q(0.01), q(0.99));
    let span = (hi - lo).max(1e-9);
    let rgb = (0..h * w)
        .flat_map(|i| {
            let (y, x) = (i / w, i % w);
            let d = depth(y, x);
            if r.valid[[y, x]] != 0 && d.is_finite() {
                turbo(1.0 - (d - lo) / span)
            } else {
                [0, 0, 0]
            }
        })
        .collect();
    ((w, h, rgb), hi - lo)
}

/// Meshes shaded from the side (along the bounding box's shorter horizontal axis: across
/// a foot) and from the front or back (along the longer), side by side.
fn two_views(meshes: &[(&Vec<[f64; 3]>, &Vec<[u32; 3]>, [f64; 3])]) -> Image {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for (v, _, _) in meshes {
        for p in v.iter() {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
    }
    if !lo[0].is_finite() {
        lo = [0.0; 3];
        hi = [1.0; 3];
    }
    let c = [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]));
    let size = [0, 1, 2].map(|k| hi[k] - lo[k]);
    let fov = 30f64.to_radians();
    let (w, h) = (480, 640);
    // the side view looks along the box's shorter horizontal axis (across the foot)
    let across = if size[0] < size[1] { 0 } else { 1 };
    let along = 1 - across;
    let view = |axis: usize, sign: f64| {
        // far enough that the box's extent across the picture fits
        let extent = size[2].max(size[1 - axis] * h as f64 / w as f64).max(1e-6);
        let dist = 0.5 * extent / (0.5 * fov).tan() * 1.15 + 0.5 * size[axis];
        let mut eye = c;
        eye[axis] += sign * dist;
        View {
            eye,
            target: c,
            up: [0.0, 0.0, 1.0],
            fov,
        }
    };
    let draw = |v: &View| {
        let mut cv = Canvas::new(w, h, v, [255, 255, 255]);
        for (p, t, col) in meshes {
            cv.mesh(p, t, *col);
        }
        cv
    };
    let a = draw(&view(across, 1.0));
    let b = draw(&view(along, -1.0));
    a.beside(&b)
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The page. Its first screen tells the subject at a glance: the stages present with their
/// key figures, and one picture per stage; then every picture by stage; the archive's root
/// attributes and contents table last, collapsed.
fn index_html(a: &Archive, pics: &[Picture], glance: &[(String, String)]) -> Result<String> {
    let tree = a.tree()?;
    let mut h = String::new();
    let subject = a.get_str("/", "subject").unwrap_or_default();
    let title = format!("{subject}: rangebody preview");
    h.push_str(&format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n\
         <style>body{{font-family:sans-serif;margin:1em 1.5em;color:#222}}\
         h1{{margin:0 0 0.1em 0;font-size:1.6em}}.path{{color:#666;margin:0 0 0.6em 0;font-size:0.9em}}\
         .glance{{display:flex;gap:1.5em;align-items:flex-start;flex-wrap:wrap}}\
         .glance table{{font-size:0.95em}}.glance th{{white-space:nowrap}}\
         .strip{{display:flex;gap:0.5em;flex-wrap:wrap}}\
         .strip figure{{margin:0}}.strip img{{height:230px;max-width:420px}}\
         figure{{display:inline-block;margin:0.5em;vertical-align:top}}\
         img{{max-width:560px;max-height:420px;width:auto;height:auto;border:1px solid #ccc}}\
         figcaption{{font-size:0.85em;max-width:560px}}\
         table{{border-collapse:collapse;font-size:0.85em}}td,th{{border:1px solid #ccc;padding:2px 6px;text-align:left;vertical-align:top}}\
         details{{margin-top:1.5em}}summary{{cursor:pointer;font-weight:bold}}\
         </style>\n</head>\n<body>\n<h1>{}</h1>\n<p class=\"path\"><code>{}</code></p>\n",
        escape(&title),
        escape(&subject),
        escape(&a.path().display().to_string())
    ));
    // the first screen: the key figures, and the first picture of each stage
    h.push_str("<div class=\"glance\">\n<table>\n");
    if glance.is_empty() {
        h.push_str("<tr><td>nothing measured yet (rangebody import captures, rangebody simulate)</td></tr>\n");
    }
    for (stage, figures) in glance {
        h.push_str(&format!(
            "<tr><th>{}</th><td>{}</td></tr>\n",
            escape(stage),
            escape(figures)
        ));
    }
    h.push_str("</table>\n<div class=\"strip\">\n");
    let firsts = [
        "skin",
        "pose_",
        "anatomy",
        "fusion",
        "measurements_rest",
        "range_",
        "capture_",
    ];
    for prefix in firsts {
        if let Some(p) = pics.iter().find(|p| p.file.starts_with(prefix)) {
            h.push_str(&format!(
                "<figure><a href=\"#{f}\"><img src=\"{f}\" alt=\"{o}\" title=\"{c}\"></a></figure>\n",
                f = escape(&p.file),
                o = escape(&p.object),
                c = escape(&p.caption)
            ));
        }
    }
    h.push_str("</div>\n</div>\n");
    let sections = [
        ("capture_", "Captures (white frames)"),
        ("decode_", "Decoded code maps and masks"),
        ("range_", "Range images (depth)"),
        ("fusion", "Fused surface"),
        ("skin", "Skin"),
        ("anatomy", "Anatomy"),
        ("pose_", "Poses"),
    ];
    for (prefix, heading) in sections {
        let these: Vec<&Picture> = pics.iter().filter(|p| p.file.starts_with(prefix)).collect();
        if these.is_empty() {
            continue;
        }
        h.push_str(&format!("<h2>{}</h2>\n", escape(heading)));
        for p in these {
            h.push_str(&format!(
                "<figure id=\"{f}\"><a href=\"{f}\"><img src=\"{f}\" alt=\"{o}\"></a>\
                 <figcaption>{c} ({w}×{hh}) <code>{o}</code></figcaption></figure>\n",
                f = escape(&p.file),
                o = escape(&p.object),
                c = escape(&p.caption),
                w = p.width,
                hh = p.height
            ));
        }
    }
    // the archive itself, collapsed: root attributes and contents
    let mut rows = Vec::new();
    summary_rows(&tree, &mut rows, 0);
    h.push_str(&format!(
        "<details>\n<summary>The archive: root attributes and contents ({} objects)</summary>\n<table>\n",
        rows.len()
    ));
    if let Some(attrs) = tree.get("attributes").and_then(|a| a.as_object()) {
        for (k, v) in attrs {
            let v = v
                .as_str()
                .map(str::to_string)
                .unwrap_or_else(|| v.to_string());
            h.push_str(&format!(
                "<tr><th>{}</th><td>{}</td></tr>\n",
                escape(k),
                escape(&v)
            ));
        }
    }
    h.push_str(
        "</table>\n<table>\n<tr><th>object</th><th>shape</th><th>dtype</th><th>units</th></tr>\n",
    );
    for r in rows.iter().take(400) {
        h.push_str(r);
    }
    if rows.len() > 400 {
        h.push_str(&format!(
            "<tr><td colspan=4>… {} more (rangebody inspect)</td></tr>\n",
            rows.len() - 400
        ));
    }
    h.push_str("</table>\n</details>\n</body>\n</html>\n");
    Ok(h)
}

/// Rows of the summary table from `Archive::tree`'s JSON (groups with `children` by
/// name, datasets with `shape`, `dtype` and `attributes.units`).
fn summary_rows(node: &serde_json::Value, rows: &mut Vec<String>, depth: usize) {
    let Some(children) = node.get("children").and_then(|c| c.as_object()) else {
        return;
    };
    let pad = "&nbsp;".repeat(3 * depth);
    for (name, c) in children {
        if let Some(shape) = c.get("shape") {
            let dtype = c.get("dtype").and_then(|v| v.as_str()).unwrap_or("");
            let units = c
                .get("attributes")
                .and_then(|a| a.get("units"))
                .map(|u| {
                    u.as_str()
                        .map(str::to_string)
                        .unwrap_or_else(|| u.to_string())
                })
                .unwrap_or_default();
            rows.push(format!(
                "<tr><td>{pad}{}</td><td>{}</td><td>{}</td><td>{}</td></tr>\n",
                escape(name),
                escape(&shape.to_string()),
                escape(dtype),
                escape(&units)
            ));
        } else {
            rows.push(format!(
                "<tr><td>{pad}<b>{}/</b></td><td></td><td></td><td></td></tr>\n",
                escape(name)
            ));
            summary_rows(c, rows, depth + 1);
        }
    }
}

/// `rangebody picture`: a pose's start and last step side by side, as a PNG.
pub fn picture(archive: &Path, pose: &str, out: &Path, style: &str, q: bool) -> Result<()> {
    let style = match style {
        "surface" => export::PictureStyle::Surface,
        "anatomy" => export::PictureStyle::Anatomy,
        "xray" => export::PictureStyle::Xray,
        "measurements" => {
            let bar = crate::progress::spinner("picture", q);
            let a = Archive::open(archive)?;
            let (w, h, rgb) = measurements_picture(&a, pose)?;
            bar.finish_and_clear();
            return save_png(out, w, h, rgb);
        }
        _ => {
            return Err(Error::Param(format!(
                "--style {style}: expected surface, anatomy, xray or measurements"
            )))
        }
    };
    let bar = crate::progress::spinner("picture", q);
    let a = Archive::open(archive)?;
    let (net, skin) = a.read_skin()?;
    let an = a.read_anatomy()?;
    let p = a.read_pose(pose)?;
    if p.last().nodes.len() != net.nodes.len() {
        return Err(Error::Archive {
            file: archive.to_path_buf(),
            object: format!("/poses/{pose}"),
            msg: "made from another skin than the archive now holds".into(),
        });
    }
    let (w, h, rgb) = export::pose_picture(&net, &skin, &an, &p, style).map_err(Error::Param)?;
    bar.finish_and_clear();
    save_png(out, w, h, rgb)
}

fn save_png(out: &Path, w: usize, h: usize, rgb: Vec<u8>) -> Result<()> {
    image::RgbImage::from_raw(w as u32, h as u32, rgb)
        .expect("buffer size")
        .save_with_format(out, image::ImageFormat::Png)
        .map_err(|e| Error::bad_input(out, format!("cannot write PNG: {e}")))
}

/// The measurements of `state` (`rest`, or a pose: its last step) drawn on the skin
/// ([`crate::measure::picture`]): measured again as `run measure` did, with the parameters
/// /measurements records.
pub fn measurements_picture(a: &Archive, state: &str) -> Result<(usize, usize, Vec<u8>)> {
    let table = a.read_measurements(state)?;
    let params: crate::measure::MeasureParams = a.get_json("measurements", "parameters")?;
    let (net, _) = a.read_skin()?;
    let an = if a.exists("anatomy") {
        Some(a.read_anatomy()?)
    } else {
        None
    };
    let rest_mesh = crate::geometry::crop::Mesh {
        vertices: net.nodes.clone(),
        triangles: net.faces.clone(),
    };
    let fail = |object: String| {
        let file = a.path().to_path_buf();
        move |msg: String| Error::Archive { file, object, msg }
    };
    let rest =
        crate::measure::rest(&rest_mesh, an.as_ref(), &params).map_err(fail("/skin/net".into()))?;
    let (mesh, sheet) = if state == "rest" {
        (rest_mesh, rest)
    } else {
        let an = an.as_ref().ok_or_else(|| {
            a.err(
                format!("/poses/{state}"),
                "no /anatomy to pose the joints with",
            )
        })?;
        let mut p = a.read_pose(state)?;
        if p.last().nodes.len() != net.nodes.len() {
            return Err(a.err(
                format!("/poses/{state}"),
                "made from another skin than the archive now holds",
            ));
        }
        p.steps = vec![p.last().clone()];
        let sheet = crate::measure::pose(&net.faces, an, &p, &rest, &params)
            .map_err(fail(format!("/poses/{state}")))?
            .remove(0);
        let mesh = crate::geometry::crop::Mesh {
            vertices: p.steps[0].nodes.clone(),
            triangles: net.faces.clone(),
        };
        (mesh, sheet)
    };
    let steps = table.values.len();
    let title = if state == "rest" {
        "rest".to_string()
    } else {
        format!("{state}: step {} of {}", steps - 1, steps - 1)
    };
    Ok(crate::measure::picture::picture(&mesh, &sheet, &title))
}

/// A shaded picture of the truth skin from a three-quarter view (our own ray caster).
pub fn write_phantom_picture(a: &Archive, out: &Path) -> Result<()> {
    use crate::rig::{Station, StationDesign};
    let skin = a.read_truth_mesh("skin")?;
    let scene = crate::capture::simulate::Scene::from_mesh(
        &skin.points.positions,
        &skin.triangles,
        Some(-1e-3),
    )
    .map_err(Error::Param)?;
    let zmax = skin
        .points
        .positions
        .iter()
        .map(|p| p[2])
        .fold(f32::MIN, f32::max) as f64;
    let target = nalgebra::Vector3::new(0.0, 0.0, zmax * 0.45);
    let eye = nalgebra::Vector3::new(-650.0, 750.0, zmax * 0.85);
    let design = StationDesign {
        camera_size: (720, 960),
        camera_focal: 1250.0,
        ..StationDesign::default()
    };
    let st = Station::designed("view", eye, target, &design);
    let save = |img: Vec<u8>, (w, h): (u32, u32), out: &Path| {
        image::GrayImage::from_raw(w, h, img)
            .expect("size")
            .save_with_format(out, image::ImageFormat::Png)
            .map_err(|e| Error::bad_input(out, format!("cannot write PNG: {e}")))
    };
    save(
        crate::capture::simulate::shaded_view(&scene, &st),
        (720, 960),
        out,
    )?;
    // a close-up of the toes, when the subject has them
    let tips: Vec<[f64; 3]> = a
        .read_truth_landmarks()?
        .into_iter()
        .filter(|l| l.0.starts_with("toe"))
        .map(|l| l.1)
        .collect();
    if !tips.is_empty() {
        let c = [0, 1, 2].map(|k| tips.iter().map(|t| t[k]).sum::<f64>() / tips.len() as f64);
        let l = c[0].hypot(c[1]).max(1e-9);
        let d = [c[0] / l, c[1] / l];
        let target = nalgebra::Vector3::new(c[0] - 20.0 * d[0], c[1] - 20.0 * d[1], 12.0);
        let eye = nalgebra::Vector3::new(c[0] + 110.0 * d[0], c[1] + 110.0 * d[1], 60.0);
        let design = StationDesign {
            camera_size: (800, 600),
            camera_focal: 900.0,
            ..StationDesign::default()
        };
        let st = Station::designed("toes", eye, target, &design);
        let toes = out.with_file_name(format!(
            "{}_toes.png",
            out.file_stem().unwrap_or_default().to_string_lossy()
        ));
        save(
            crate::capture::simulate::shaded_view(&scene, &st),
            (800, 600),
            &toes,
        )?;
    }
    Ok(())
}
