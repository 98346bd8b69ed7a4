//! The commands that write files from an archive: export, preview, template.

use super::{reported, say};
use rangebody::archive::Archive;
use rangebody::error::{Error, Result};
use rangebody::export::{self, ExportOptions};
use std::path::{Path, PathBuf};

/// `rangebody export ARCHIVE ARTIFACT OUT` (`all` for every cell of the table).
pub fn export(
    archive: &Path,
    artifact: &str,
    out: &Path,
    ascii: bool,
    skip: &[String],
    json: bool,
    q: bool,
) -> Result<()> {
    reported(json, "export", None, q, |q| {
        let a = Archive::open(archive)?;
        if artifact == "all" {
            let bar = rangebody::progress::bar(1, "export", q);
            let tick = |i: usize, n: usize, what: &str| {
                bar.set_length(n as u64);
                bar.set_position(i as u64);
                bar.set_message(what.to_string());
            };
            let cells = export::export_all(
                &a,
                out,
                skip,
                &ExportOptions {
                    ascii,
                    ..Default::default()
                },
                &tick,
            );
            bar.finish_and_clear();
            let cells = cells?;
            let files: usize = cells.iter().map(|c| c.files.len()).sum();
            say(
                q,
                format!(
                    "wrote {} artifact × format cells ({files} files) and manifest.json to {}",
                    cells.len(),
                    out.display()
                ),
            );
            return Ok(());
        }
        if !skip.is_empty() {
            return Err(Error::Param(
                "--skip goes with `export ARCHIVE all DIR`".into(),
            ));
        }
        let bar = rangebody::progress::spinner("export", q);
        bar.set_message(artifact.to_string());
        let files = export::export(
            &a,
            artifact,
            out,
            &ExportOptions {
                ascii,
                ..Default::default()
            },
        );
        bar.finish_and_clear();
        for f in files? {
            say(q, format!("wrote {}", f.display()));
        }
        Ok(())
    })
}

/// `rangebody preview`: a PNG per artifact and an index.html.
pub fn preview(archive: &Path, out: &Path, json: bool, q: bool) -> Result<()> {
    let a = Archive::open(archive)?;
    let bar = rangebody::progress::spinner("preview", q || json);
    let p = rangebody::preview::preview(&a, out, |name| bar.set_message(name.to_string()))?;
    bar.finish_and_clear();
    if json {
        println!("{}", serde_json::to_string_pretty(&p).expect("json"));
    } else {
        say(
            q,
            format!(
                "wrote {} pictures and {} to {}",
                p.pictures.len(),
                p.index,
                out.display()
            ),
        );
    }
    Ok(())
}

pub fn template(out: &Path, data: Option<PathBuf>, q: bool) -> Result<()> {
    let data = data
        .or_else(rangebody::phantom::find_data_dir)
        .ok_or_else(|| {
            Error::Param("no data folder: pass --data (holding vhf-lower-limb/)".into())
        })?;
    let bar = rangebody::progress::spinner("template", q);
    let ph = rangebody::phantom::vhf(
        &data.join("vhf-lower-limb"),
        &rangebody::phantom::PhantomParams::default(),
    )?;
    let t = rangebody::anatomy::template_from_phantom(&ph).map_err(Error::Param)?;
    bar.finish_and_clear();
    let text = serde_json::to_string(&t).expect("json");
    std::fs::write(out, text).map_err(rangebody::Error::io(out))?;
    say(
        q,
        format!(
            "template {}: {} bones, {} joints, {} skin points -> {}",
            t.name,
            t.bones.len(),
            t.joints.len(),
            t.skin.len(),
            out.display()
        ),
    );
    Ok(())
}
