//! Described layouts (the JSON example of docs/cli.md) and exact decoding of synthetic
//! patterns: every pixel's decoded code equals the projector column it sees.

mod common;
use common::*;
use rangebody::archive::Archive;
use rangebody::capture::Axis;

fn example_from_docs() -> String {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/cli.md")).unwrap();
    let start = doc.find("```json\n").expect("json example in docs/cli.md") + 8;
    let end = start + doc[start..].find("```").unwrap();
    doc[start..end].to_string()
}

#[test]
fn docs_layout_example_decodes_exactly() {
    let d = tempfile::tempdir().unwrap();
    let layout = d.path().join("my-rig.json");
    std::fs::write(&layout, example_from_docs()).unwrap();
    let cap = d.path().join("cap");
    std::fs::create_dir_all(&cap).unwrap();
    let (w, h) = (1024u32, 16u32);
    let mut i = 0;
    let mut save = |img: image::GrayImage| {
        img.save(cap.join(format!("f{i}.png"))).unwrap();
        i += 1;
    };
    for k in 0..10 {
        let bit = |x: u32| ((x ^ (x >> 1)) >> (9 - k)) & 1 == 1;
        save(image::GrayImage::from_fn(w, h, |x, _| {
            image::Luma([if bit(x) { 180 } else { 30 }])
        }));
        save(image::GrayImage::from_fn(w, h, |x, _| {
            image::Luma([if bit(x) { 30 } else { 180 }])
        }));
    }
    save(image::GrayImage::from_pixel(w, h, image::Luma([200])));
    save(image::GrayImage::from_pixel(w, h, image::Luma([15])));
    let a = d.path().join("a.h5");
    ok(&[&"new", &a, &"--subject", &"s"]);
    ok(&[
        &"import",
        &"captures",
        &a,
        &cap,
        &"--station",
        &"s0",
        &"--layout",
        &layout,
    ]);
    for params in [vec![], vec!["--param", "preset=opencv"]] {
        let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"run", &"decode", &a];
        for p in &params {
            args.push(p);
        }
        ok(&args);
        let ar = Archive::open(&a).unwrap();
        let dec = ar.read_decoded("s0", "pos0").unwrap();
        assert!(dec.axis(Axis::Row).is_none());
        let col = dec.axis(Axis::Column).unwrap();
        for ((r, c), &v) in col.code.indexed_iter() {
            assert_eq!(
                col.valid[(r, c)],
                1,
                "pixel ({r}, {c}) invalid with {params:?}"
            );
            assert_eq!(v as usize, c, "pixel ({r}, {c}) with {params:?}");
        }
        assert_eq!(ar.read_layout("s0", "pos0").unwrap().name, "my-rig");
    }
    ok(&[&"validate", &a]);
}

#[test]
fn sixteen_bit_frames_decode_like_eight_bit() {
    let d = tempfile::tempdir().unwrap();
    let cap8 = d.path().join("cap8");
    let n = synthetic_capture(&cap8, 64, 48);
    let cap16 = d.path().join("cap16");
    std::fs::create_dir_all(&cap16).unwrap();
    for i in 0..n {
        let img = image::open(cap8.join(format!("frame_{i:02}.png")))
            .unwrap()
            .to_luma8();
        let wide = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(64, 48, |x, y| {
            image::Luma([img.get_pixel(x, y)[0] as u16 * 257])
        });
        wide.save(cap16.join(format!("frame_{i:02}.png"))).unwrap();
    }
    let a = d.path().join("a.h5");
    ok(&[&"new", &a, &"--subject", &"s"]);
    for (cap, pos) in [(&cap8, "p8"), (&cap16, "p16")] {
        ok(&[
            &"import",
            &"captures",
            &a,
            cap,
            &"--station",
            &"s0",
            &"--position",
            &pos,
            &"--layout",
            &"opencv-graycode:64x48",
        ]);
    }
    ok(&[&"run", &"decode", &a]);
    let ar = Archive::open(&a).unwrap();
    assert!(matches!(
        ar.read_capture("s0", "p16").unwrap().frames,
        rangebody::capture::Frames::U16(_)
    ));
    let (d8, d16) = (
        ar.read_decoded("s0", "p8").unwrap(),
        ar.read_decoded("s0", "p16").unwrap(),
    );
    for axis in [Axis::Column, Axis::Row] {
        let (a8, a16) = (d8.axis(axis).unwrap(), d16.axis(axis).unwrap());
        assert_eq!(a8.code, a16.code);
        assert_eq!(a8.valid, a16.valid);
        assert!(a8.valid.iter().all(|&v| v == 1));
        for ((r, c), &v) in a8.code.indexed_iter() {
            assert_eq!(v as usize, if axis == Axis::Column { c } else { r });
        }
    }
    ok(&[&"validate", &a]);
}

#[test]
#[allow(clippy::excessive_precision)] // the digits as the calibration file writes them
fn yaml_calibration_equals_xml() {
    // the same calibration written as OpenCV FileStorage YAML
    let xml = std::fs::read_to_string(board().join("calibration_result.xml")).unwrap();
    let mut yaml = String::from("%YAML:1.0\n---\n");
    let mut rest = xml.as_str();
    while let Some(i) = rest.find("type_id=\"opencv-matrix\">") {
        let name_start = rest[..i].rfind('<').unwrap() + 1;
        let name = rest[name_start..i].trim();
        let body = &rest[i..];
        let get = |t: &str| {
            let s = body.find(&format!("<{t}>")).unwrap() + t.len() + 2;
            let e = body.find(&format!("</{t}>")).unwrap();
            body[s..e].trim().to_string()
        };
        let data: Vec<String> = get("data")
            .split_whitespace()
            .map(|s| s.to_string())
            .collect();
        yaml.push_str(&format!(
            "{name}: !!opencv-matrix\n   rows: {}\n   cols: {}\n   dt: d\n   data: [ {},\n       {} ]\n",
            get("rows"),
            get("cols"),
            data[..data.len() / 2].join(", "),
            data[data.len() / 2..].join(", ")
        ));
        rest = &body[body.find("</data>").unwrap()..];
    }
    yaml.push_str("rms: 8.5657309970713724e-01\n");
    let d = tempfile::tempdir().unwrap();
    let y = d.path().join("calib.yml");
    std::fs::write(&y, &yaml).unwrap();
    let a = d.path().join("a.h5");
    ok(&[&"new", &a, &"--subject", &"s"]);
    ok(&[
        &"import",
        &"calibration",
        &a,
        &board().join("calibration_result.xml"),
        &"--station",
        &"x",
    ]);
    ok(&[&"import", &"calibration", &a, &y, &"--station", &"y"]);
    let ar = Archive::open(&a).unwrap();
    let (sx, mut sy) = (ar.read_station("x").unwrap(), ar.read_station("y").unwrap());
    sy.name = "x".into();
    assert_eq!(sx, sy);
    assert_eq!(sx.cam_to_proj.t.y, -6.3045718819563251e+02);
}

#[test]
fn stored_frames_equal_the_pngs() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("a.h5");
    ok(&[&"new", &a, &"--subject", &"s"]);
    ok(&[
        &"import",
        &"captures",
        &a,
        &board().join("capture_1"),
        &"--station",
        &"s0",
    ]);
    // 16-bit with values using both bytes
    let cap16 = d.path().join("cap16");
    let n = synthetic_capture(&cap16, 64, 48);
    for i in 0..n {
        let p = cap16.join(format!("frame_{i:02}.png"));
        let img = image::open(&p).unwrap().to_luma8();
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(64, 48, |x, y| {
            image::Luma([img.get_pixel(x, y)[0] as u16 * 251 + x as u16])
        })
        .save(&p)
        .unwrap();
    }
    ok(&[
        &"import",
        &"captures",
        &a,
        &cap16,
        &"--station",
        &"s1",
        &"--layout",
        &"opencv-graycode:64x48",
    ]);
    let ar = Archive::open(&a).unwrap();
    let rangebody::capture::Frames::U8(f8) = ar.read_capture("s0", "pos0").unwrap().frames else {
        panic!("8-bit")
    };
    for i in [0usize, 17, 41] {
        let png = image::open(board().join(format!("capture_1/graycode_{i:02}.png")))
            .unwrap()
            .to_luma8();
        assert_eq!(
            f8.index_axis(ndarray::Axis(0), i)
                .iter()
                .copied()
                .collect::<Vec<u8>>(),
            png.into_raw(),
            "frame {i}"
        );
    }
    let rangebody::capture::Frames::U16(f16) = ar.read_capture("s1", "pos0").unwrap().frames else {
        panic!("16-bit")
    };
    for i in 0..n {
        let png = image::open(cap16.join(format!("frame_{i:02}.png")))
            .unwrap()
            .to_luma16();
        assert_eq!(
            f16.index_axis(ndarray::Axis(0), i)
                .iter()
                .copied()
                .collect::<Vec<u16>>(),
            png.into_raw(),
            "frame {i}"
        );
    }
}
