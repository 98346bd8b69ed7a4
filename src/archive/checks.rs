//! `validate`: checks a whole archive against the schema.

use super::codec::{attr_string, check_dataset};
use super::Archive;
use crate::schema::{fill, match_path, AttrSpec, Schema};
use std::collections::BTreeMap;

/// One thing wrong with an archive.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Problem {
    /// Group, dataset or attribute path.
    pub object: String,
    pub msg: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.object, self.msg)
    }
}

fn all_groups(a: &Archive, path: &str, out: &mut Vec<String>) {
    for n in a.children(path) {
        let p = if path == "/" {
            n.clone()
        } else {
            format!("{path}/{n}")
        };
        if a.via(&p).group(&p).is_ok() {
            out.push(p.clone());
            all_groups(a, &p, out);
        }
    }
}

fn check_attrs(a: &Archive, object: &str, specs: &[AttrSpec], problems: &mut Vec<Problem>) {
    let Ok(loc) = a.location(object) else { return };
    for s in specs {
        let shown = if object == "/" {
            format!("/@{}", s.name)
        } else {
            format!("/{object}@{}", s.name)
        };
        let Ok(attr) = loc.attr(&s.name) else {
            if s.required {
                problems.push(Problem {
                    object: shown,
                    msg: format!("missing required attribute ({}: {})", s.ty, s.doc),
                });
            }
            continue;
        };
        match s.ty.as_str() {
            "string" | "json" => match attr_string(&attr) {
                None => problems.push(Problem {
                    object: shown,
                    msg: "expected a string attribute".into(),
                }),
                Some(v) => {
                    if let Some(want) = &s.value {
                        if &v != want {
                            problems.push(Problem {
                                object: shown.clone(),
                                msg: format!("is '{v}', expected '{want}'"),
                            });
                        }
                    }
                    if s.ty == "json" && serde_json::from_str::<serde_json::Value>(&v).is_err() {
                        problems.push(Problem {
                            object: shown,
                            msg: "is not valid JSON".into(),
                        });
                    }
                }
            },
            _ => {
                if attr.read_raw::<f64>().is_err() {
                    problems.push(Problem {
                        object: shown,
                        msg: format!("expected a numeric ({}) attribute", s.ty),
                    });
                }
            }
        }
    }
}

/// Checks root attributes, then every group that matches a schema pattern: kind,
/// attributes, required datasets, dtypes, ranks, shapes and their relations, and the
/// `units` attribute of every dataset.
pub fn validate(a: &Archive) -> Vec<Problem> {
    let schema = Schema::get();
    let mut problems = Vec::new();
    check_attrs(a, "/", &schema.root.attributes, &mut problems);
    let mut groups = Vec::new();
    all_groups(a, "/", &mut groups);
    for g in &groups {
        // a group is checked against the patterns it matches; where several match (truth/joints
        // and truth/{name}), the one of its own kind
        let kind = a.get_str(g, "kind").ok();
        let matching: Vec<_> = schema
            .groups
            .iter()
            .filter(|s| match_path(&s.path, g).is_some())
            .collect();
        let own: Vec<_> = matching
            .iter()
            .copied()
            .filter(|s| Some(&s.kind) == kind.as_ref())
            .collect();
        let chosen = if own.is_empty() { matching } else { own };
        for spec in chosen {
            let Some(bind) = match_path(&spec.path, g) else {
                continue;
            };
            check_attrs(a, g, &spec.attributes, &mut problems);
            let mut symbols = BTreeMap::new();
            for ds_spec in &spec.datasets {
                let p = format!("{g}/{}", ds_spec.name);
                let Ok(ds) = a.via(&p).dataset(&p) else {
                    if ds_spec.required {
                        problems.push(Problem {
                            object: format!("/{p}"),
                            msg: format!(
                                "missing dataset (expected {} {})",
                                ds_spec.dtype.list().join(" or "),
                                ds_spec.shape_text()
                            ),
                        });
                    }
                    continue;
                };
                if let Err(m) = check_dataset(&ds, ds_spec, &mut symbols) {
                    problems.push(Problem {
                        object: format!("/{p}"),
                        msg: m,
                    });
                }
                match ds.attr("units").ok().and_then(|u| attr_string(&u)) {
                    None => problems.push(Problem {
                        object: format!("/{p}@units"),
                        msg: format!("missing units attribute (expected '{}')", ds_spec.units),
                    }),
                    Some(u) if u != ds_spec.units => problems.push(Problem {
                        object: format!("/{p}@units"),
                        msg: format!("units are '{u}', expected '{}'", ds_spec.units),
                    }),
                    _ => {}
                }
            }
            // datasets not in the schema still need units when numeric
            for n in a.children(g) {
                let p = format!("{g}/{n}");
                if spec.datasets.iter().any(|d| d.name == n) {
                    continue;
                }
                if let Ok(ds) = a.via(&p).dataset(&p) {
                    if ds.attr("units").is_err() {
                        problems.push(Problem {
                            object: format!("/{p}@units"),
                            msg: "numeric dataset without a units attribute".into(),
                        });
                    }
                }
            }
            for r in &spec.relations {
                let here = format!("{g}/{}", r.dataset);
                let there = fill(&r.other, &bind);
                let (Ok(h), Ok(t)) = (a.via(&here).dataset(&here), a.via(&there).dataset(&there))
                else {
                    continue;
                };
                let (hs, ts) = (h.shape(), t.shape());
                let hv: Option<Vec<usize>> = r.axes.iter().map(|&i| hs.get(i).copied()).collect();
                let tv: Option<Vec<usize>> =
                    r.other_axes.iter().map(|&i| ts.get(i).copied()).collect();
                if hv != tv {
                    problems.push(Problem {
                        object: format!("/{here}"),
                        msg: format!("shape {hs:?} does not match /{there} {ts:?} ({})", r.doc),
                    });
                }
            }
        }
    }
    problems
}
