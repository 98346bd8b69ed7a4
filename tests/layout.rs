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
