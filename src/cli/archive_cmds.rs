//! The commands on whole archives: new, inspect, validate, verify, pack, unpack, copy,
//! move, schema.

use super::{say, Command};
use rangebody::archive::{self, Archive};
use rangebody::error::Result;
use std::process::ExitCode;

/// Runs one of them (the others are dispatched in `cli::run`).
pub fn run(cmd: Command, q: bool) -> Result<ExitCode> {
    match cmd {
        Command::New {
            archive,
            subject,
            force,
        } => {
            Archive::create(&archive, &subject, force)?;
            say(
                q,
                format!("created {} (subject {subject})", archive.display()),
            );
        }
        Command::Pack { archive, out } => {
            archive::pack(&archive, &out)?;
            say(
                q,
                format!("packed {} into {}", archive.display(), out.display()),
            );
        }
        Command::Unpack { packed, archive } => {
            archive::unpack(&packed, &archive)?;
            say(
                q,
                format!(
                    "unpacked {} into {} and {}/",
                    packed.display(),
                    archive.display(),
                    archive::sidecar::folder(&archive).display()
                ),
            );
        }
        Command::Move { archive, out } => {
            archive::rename(&archive, &out)?;
            say(
                q,
                format!("moved {} to {}", archive.display(), out.display()),
            );
        }
        Command::Copy { archive, out } => {
            archive::copy(&archive, &out)?;
            say(
                q,
                format!("copied {} to {}", archive.display(), out.display()),
            );
        }
        Command::Inspect { archive, json } => {
            let a = Archive::open(&archive)?;
            let mut t = a.tree()?;
            let stale: std::collections::BTreeMap<(String, String), String> = a
                .stale_records()
                .into_iter()
                .map(|(r, why)| ((r.stage, r.output), why))
                .collect();
            if json {
                t["stale"] = stale
                    .iter()
                    .map(|((stage, output), why)| {
                        serde_json::json!({"stage": stage, "output": output, "why": why})
                    })
                    .collect();
                println!("{}", serde_json::to_string_pretty(&t).expect("json"));
            } else {
                print!("{}", render_tree("/", &t, 0));
                print!("{}", render_provenance(&t, &stale));
            }
        }
        Command::Verify {
            archive,
            stage,
            recompute,
            json,
        } => {
            let bar = rangebody::progress::spinner("verify", q || json);
            let a = Archive::open_to_verify(&archive)?;
            let mut v = a.verify(stage.as_deref())?;
            drop(a);
            bar.finish_and_clear();
            if recompute {
                let (lines, n) =
                    rangebody::pipeline::recompute(&archive, stage.as_deref(), &mut v, q || json)?;
                if !json {
                    super::say_all(q, &lines);
                }
                v.recomputed = Some(n);
            }
            if json {
                println!(
                    "{}",
                    serde_json::json!({"file": archive, "verified": v.problems.is_empty(), "records": v.records, "datasets": v.datasets, "recomputed": v.recomputed, "sources": v.sources, "problems": v.problems})
                );
            } else if v.problems.is_empty() {
                say(
                    q,
                    format!(
                        "{}: verified: {} datasets of {} records match their checksums{}{}",
                        archive.display(),
                        v.datasets,
                        v.records,
                        if stage.is_none() {
                            "; every dataset is recorded"
                        } else {
                            ""
                        },
                        match v.recomputed {
                            Some(n) => format!(
                                "; re-running {n} records gave the same bytes{}",
                                if v.sources > 0 {
                                    format!(
                                        " ({} records of imports and simulate are sources, not re-run)",
                                        v.sources
                                    )
                                } else {
                                    String::new()
                                }
                            ),
                            None => String::new(),
                        }
                    ),
                );
            } else {
                for p in &v.problems {
                    let by = if p.stage.is_empty() {
                        String::new()
                    } else {
                        format!(" ({} → {})", p.stage, p.record)
                    };
                    eprintln!(
                        "{}: {} {}{by}: {}",
                        archive.display(),
                        p.kind,
                        p.object,
                        p.detail
                    );
                }
                eprintln!("{}: {} problem(s)", archive.display(), v.problems.len());
            }
            if !v.problems.is_empty() {
                return Ok(ExitCode::from(super::EXIT_FOUND));
            }
        }
        Command::Validate { archive, json } => {
            let a = Archive::open(&archive)?;
            let problems = archive::validate(&a);
            if json {
                println!(
                    "{}",
                    serde_json::json!({"file": archive, "valid": problems.is_empty(), "problems": problems})
                );
            } else if problems.is_empty() {
                say(
                    q,
                    format!(
                        "{}: valid ({} schema {})",
                        archive.display(),
                        rangebody::schema::Schema::get().name,
                        rangebody::schema::Schema::get().version
                    ),
                );
            } else {
                for p in &problems {
                    eprintln!("{}: {p}", archive.display());
                }
                eprintln!("{}: {} problem(s)", archive.display(), problems.len());
            }
            if !problems.is_empty() {
                return Ok(ExitCode::from(super::EXIT_FOUND));
            }
        }
        Command::Schema { markdown } => {
            if markdown {
                print!("{}", rangebody::schema::Schema::get().markdown());
            } else {
                print!("{}", rangebody::schema::SCHEMA_JSON);
            }
        }
        _ => unreachable!("dispatched in cli::run"),
    }
    Ok(ExitCode::SUCCESS)
}

/// A readable summary of `/provenance`: per output, the stage, its parameters and inputs.
/// With each record whose output is stale (`stale`: output group → why) marked STALE.
fn render_provenance(
    t: &serde_json::Value,
    stale: &std::collections::BTreeMap<(String, String), String>,
) -> String {
    let mut s = String::new();
    let Some(stages) = t["children"]["provenance"]["children"].as_object() else {
        return s;
    };
    s.push_str("\nprovenance:\n");
    for (stage, g) in stages {
        let Some(records) = g["attributes"]["records"].as_object() else {
            continue;
        };
        for (output, r) in records {
            let inputs = r["inputs"].as_object().map(|m| m.len()).unwrap_or(0);
            let outputs = r["outputs"].as_object().map(|m| m.len()).unwrap_or(0);
            s.push_str(&format!(
                "  {output}  ← {stage} (rangebody {}, {})  parameters {}  {inputs} input / {outputs} output datasets checksummed\n",
                r["tool_version"].as_str().unwrap_or("?"),
                r["time"].as_str().unwrap_or("?"),
                r["parameters"]
            ));
            if let Some(why) = stale.get(&(stage.clone(), output.clone())) {
                s.push_str(&format!(
                    "    STALE: {why} (`rangebody rerun {stage} ARCHIVE`)\n"
                ));
            }
        }
    }
    s
}

fn render_tree(name: &str, v: &serde_json::Value, depth: usize) -> String {
    let pad = "  ".repeat(depth);
    let mut s = String::new();
    let attrs = v.get("attributes").and_then(|a| a.as_object());
    if v.get("type").and_then(|t| t.as_str()) == Some("dataset") {
        let units = attrs
            .and_then(|a| a.get("units"))
            .and_then(|u| u.as_str())
            .unwrap_or("?");
        s.push_str(&format!(
            "{pad}{name}  {} {}  [{}]  chunks {}  {} bytes stored\n",
            v["dtype"].as_str().unwrap_or(""),
            v["shape"],
            units,
            v["chunks"],
            v["storage_bytes"]
        ));
    } else {
        s.push_str(&format!("{pad}{name}/\n"));
    }
    if let Some(a) = attrs {
        for (k, val) in a {
            if k == "units" {
                continue;
            }
            let text = match val {
                serde_json::Value::String(t) => t.clone(),
                other => other.to_string(),
            };
            let text = if text.len() > 160 {
                format!(
                    "{}…",
                    &text[..text
                        .char_indices()
                        .nth(160)
                        .map(|c| c.0)
                        .unwrap_or(text.len())]
                )
            } else {
                text
            };
            s.push_str(&format!("{pad}  @{k} = {text}\n"));
        }
    }
    if let Some(c) = v.get("children").and_then(|c| c.as_object()) {
        for (k, child) in c {
            s.push_str(&render_tree(k, child, depth + 1));
        }
    }
    s
}
