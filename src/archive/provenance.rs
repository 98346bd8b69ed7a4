//! Provenance: what each stage recorded of its parameters, inputs and outputs, and what
//! follows from it: verification against the stored bytes, staleness, re-running.

use super::codec::{dtype_name, join, list_or_none};
use super::Archive;
use crate::error::{Error, Result};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;

/// The (stage, output group) of every record written while a log is kept.
static WRITTEN: std::sync::Mutex<Option<Vec<(String, String)>>> = std::sync::Mutex::new(None);

/// Starts (`on`) or stops keeping a log of the provenance records this process writes, and
/// returns what was logged since it started (for `--json`: which records a command wrote,
/// even where a record was rewritten identically).
pub fn log_records(on: bool) -> Vec<(String, String)> {
    let mut w = WRITTEN.lock().unwrap_or_else(|e| e.into_inner());
    let logged = w.take().unwrap_or_default();
    if on {
        *w = Some(Vec::new());
    }
    logged
}

impl Archive {
    // ---- provenance ----

    /// Records how `output_group` was made: parameters, how to make it again (`replay`;
    /// none for imports and simulate, which bring data from outside and are not re-run),
    /// and checksums of the input and output datasets. Records of other outputs of the
    /// same stage are kept.
    pub fn record_provenance(
        &self,
        stage: &str,
        output_group: &str,
        parameters: serde_json::Value,
        inputs: &[String],
        replay: Option<&Replay>,
    ) -> Result<()> {
        let g = format!("provenance/{stage}");
        self.ensure_group(&g)?;
        let mut records: serde_json::Map<String, serde_json::Value> =
            self.get_json(&g, "records").unwrap_or_default();
        let recorded = self.recorded_outputs();
        let sums = |paths: &[String]| -> Result<serde_json::Value> {
            let mut m = serde_json::Map::new();
            for (p, s) in paths.iter().zip(self.current_checksums(paths, &recorded)) {
                m.insert(
                    format!("/{}", p.trim_start_matches('/')),
                    serde_json::Value::String(s?),
                );
            }
            Ok(serde_json::Value::Object(m))
        };
        let outputs = self.datasets_under(output_group);
        let key = format!("/{}", output_group.trim_matches('/'));
        // the group now belongs to this record: earlier records of it or of a group inside
        // it (by any stage) no longer describe what is stored; a record of a group holding
        // it keeps its other outputs and gives up those inside this group (a mesh imported
        // as /truth/scan leaves simulate's record of the rest of /truth standing)
        let inside = format!("{key}/");
        for other in self.children("provenance") {
            let og = format!("provenance/{other}");
            let Ok(mut m) =
                self.get_json::<serde_json::Map<String, serde_json::Value>>(&og, "records")
            else {
                continue;
            };
            let mut changed = false;
            m.retain(|k, rec| {
                if !overlaps(k, &key) {
                    return true;
                }
                changed = true;
                if *k == key || k.starts_with(&inside) || key == "/" {
                    return false;
                }
                if let Some(outs) = rec.get_mut("outputs").and_then(|o| o.as_object_mut()) {
                    outs.retain(|p, _| !p.starts_with(&inside));
                    !outs.is_empty()
                } else {
                    false
                }
            });
            if changed {
                if other == stage {
                    records = m;
                } else {
                    self.set_str(&og, "records", &serde_json::to_string(&m).expect("json"))?;
                }
            }
        }
        let now = super::now_iso8601();
        if let Some(w) = WRITTEN.lock().unwrap_or_else(|e| e.into_inner()).as_mut() {
            w.push((stage.to_string(), key.clone()));
        }
        records.insert(
            key,
            serde_json::json!({
                "parameters": parameters,
                "inputs": sums(inputs)?,
                "outputs": sums(&outputs)?,
                "tool_version": env!("CARGO_PKG_VERSION"),
                "git_commit": option_env!("RANGEBODY_GIT_COMMIT").unwrap_or("unknown"),
                "time": now,
                "command": replay.map_or(serde_json::Value::Null, |r| serde_json::json!(r.command)),
                "invocation": replay.map_or(serde_json::Value::Null, |r| r.invocation.clone()),
            }),
        );
        self.set_str(&g, "kind", "provenance")?;
        self.set_str(&g, "stage", stage)?;
        self.set_str(&g, "tool_version", env!("CARGO_PKG_VERSION"))?;
        self.set_str(&g, "time", &now)?;
        self.set_str(
            &g,
            "records",
            &serde_json::to_string(&records).expect("serialises"),
        )
    }

    /// Every dataset at or below `group` (paths, sorted; the group itself if it is one).
    pub fn datasets_under(&self, group: &str) -> Vec<String> {
        let g = group.trim_matches('/');
        if !g.is_empty() && self.via(g).dataset(g).is_ok() {
            return vec![g.to_string()];
        }
        let mut out = Vec::new();
        for name in self.children(if g.is_empty() { "/" } else { g }) {
            let p = if g.is_empty() { name } else { join(g, &name) };
            if self.via(&p).dataset(&p).is_ok() {
                out.push(p);
            } else {
                out.extend(self.datasets_under(&p));
            }
        }
        out.sort();
        out
    }

    /// Every provenance record, stage by stage (stages and outputs in name order).
    pub fn records(&self) -> Vec<Record> {
        let mut out = Vec::new();
        for st in self.children("provenance") {
            let records: serde_json::Map<String, serde_json::Value> = self
                .get_json(&format!("provenance/{st}"), "records")
                .unwrap_or_default();
            for (output, rec) in records {
                let sums = |k: &str| -> BTreeMap<String, String> {
                    rec[k]
                        .as_object()
                        .into_iter()
                        .flatten()
                        .map(|(p, v)| (p.clone(), v.as_str().unwrap_or("").to_string()))
                        .collect()
                };
                out.push(Record {
                    stage: st.clone(),
                    inputs: sums("inputs"),
                    outputs: sums("outputs"),
                    command: rec["command"].as_array().map(|c| {
                        c.iter()
                            .map(|x| x.as_str().unwrap_or("").to_string())
                            .collect()
                    }),
                    parameters: rec["parameters"].clone(),
                    invocation: Some(rec["invocation"].clone()).filter(|v| !v.is_null()),
                    output,
                });
            }
        }
        out
    }

    /// The stage records that are stale, with why: a record is stale when one of its
    /// inputs changed (or went) after it ran, or when an input was written by a record that
    /// is itself stale (so staleness runs down the pipeline: new fuse parameters make the
    /// skin, the fit and every pose stale).
    ///
    /// This reads the records only: a dataset's state is what the record that wrote it
    /// recorded (a change made behind the records' back is `verify`'s to find), so it takes
    /// the time of reading the metadata, whatever the size of the data.
    pub fn stale_records(&self) -> Vec<(Record, String)> {
        let mut p = Provenance::new(self);
        p.recorded = true;
        (0..p.records.len())
            .filter_map(|i| p.stale(i).map(|why| (p.records[i].clone(), why)))
            .collect()
    }

    /// Refuses (with what is stale and why) when any of `inputs`, the datasets a stage is
    /// about to read, was written by a stale record, unless `force`.
    pub fn check_fresh(&self, stage: &str, inputs: &[String], force: bool) -> Result<()> {
        if force {
            return Ok(());
        }
        let mut p = Provenance::new(self);
        for input in inputs {
            let key = format!("/{}", input.trim_start_matches('/'));
            let Some(&i) = p.owner.get(&key) else {
                continue;
            };
            if let Some(why) = p.stale(i) {
                let r = &p.records[i];
                return Err(Error::Stale {
                    file: self.path().to_path_buf(),
                    msg: format!(
                        "{stage} would read {key}, written by {} → {}, which is stale: {why}. \
                         Rerun it first (`rangebody rerun {} ARCHIVE`) or pass --force",
                        r.stage, r.output, r.stage
                    ),
                });
            }
        }
        Ok(())
    }

    /// Checks the archive against its provenance (only `stage`'s records with `Some`):
    /// each recorded output's checksum against the dataset now stored (tampered, or
    /// missing), each record's inputs against what is stored now (stale, as in
    /// [`Archive::stale_records`]), and, checking every stage, datasets no record covers
    /// (unrecorded: nothing vouches for them).
    pub fn verify(&self, stage: Option<&str>) -> Result<Verification> {
        let mut v = Verification::default();
        let mut covered = std::collections::BTreeSet::new();
        let stages = self.children("provenance");
        if let Some(s) = stage {
            if !stages.iter().any(|x| x == s) {
                return Err(self.err(
                    "provenance",
                    format!(
                        "no records of stage '{s}' (stages recorded: {})",
                        list_or_none(&stages)
                    ),
                ));
            }
        }
        let mut p = Provenance::new(self);
        p.hash_all = true;
        // every sidecar's bytes against the list, hashed again
        for (object, detail) in super::sidecar::check(self, super::sidecar::Files::Rehash)?.1 {
            v.problems.push(VerifyProblem {
                kind: "tampered".into(),
                object,
                stage: String::new(),
                record: String::new(),
                detail,
            });
        }
        // every checksum needed, at once and in parallel
        let mut wanted: Vec<String> = p
            .records
            .iter()
            .filter(|r| stage.is_none_or(|s| s == r.stage))
            .flat_map(|r| r.outputs.keys().chain(r.inputs.keys()).cloned())
            .collect();
        wanted.sort();
        wanted.dedup();
        p.prefetch(&wanted);
        for i in 0..p.records.len() {
            let rec = p.records[i].clone();
            for (path, want) in &rec.outputs {
                covered.insert(path.trim_start_matches('/').to_string());
                if stage.is_some_and(|s| s != rec.stage) {
                    continue;
                }
                v.datasets += 1;
                let mut why = None;
                let kind = match p.sum(path) {
                    None => match dataset_checksum(self, path.trim_start_matches('/')) {
                        Err(e) if self.exists(path.trim_start_matches('/')) => {
                            why = Some(e.to_string());
                            Some("unreadable")
                        }
                        _ => Some("missing"),
                    },
                    Some(got) if got != *want => Some("tampered"),
                    _ => None,
                };
                if let Some(kind) = kind {
                    v.problems.push(VerifyProblem {
                        kind: kind.into(),
                        object: path.clone(),
                        stage: rec.stage.clone(),
                        record: rec.output.clone(),
                        detail: match kind {
                            "missing" => "recorded as an output, not in the archive".into(),
                            "unreadable" => why.take().unwrap_or_default(),
                            _ => format!(
                                "its bytes differ from what {} wrote (recorded {}…)",
                                rec.stage,
                                want.get(..19).unwrap_or("?")
                            ),
                        },
                    });
                }
            }
            if stage.is_some_and(|s| s != rec.stage) {
                continue;
            }
            v.records += 1;
            if let Some(why) = p.stale(i) {
                v.problems.push(VerifyProblem {
                    kind: "stale".into(),
                    object: rec.output.clone(),
                    stage: rec.stage.clone(),
                    record: rec.output.clone(),
                    detail: why,
                });
            }
        }
        if stage.is_none() {
            for path in self.datasets_under("/") {
                if !covered.contains(&path) {
                    v.problems.push(VerifyProblem {
                        kind: "unrecorded".into(),
                        object: format!("/{path}"),
                        stage: String::new(),
                        record: String::new(),
                        detail: "no stage's record covers it".into(),
                    });
                }
            }
        }
        Ok(v)
    }

    /// Datasets of a group (paths), for provenance inputs.
    pub fn datasets_of(&self, group: &str) -> Vec<String> {
        self.children(group)
            .into_iter()
            .map(|n| join(group, &n))
            .filter(|p| self.via(p).dataset(p).is_ok())
            .collect()
    }
}

/// Whether two archive paths are the same object or one holds the other.
fn overlaps(a: &str, b: &str) -> bool {
    let (a, b) = (a.trim_matches('/'), b.trim_matches('/'));
    a == b
        || a.starts_with(&format!("{b}/"))
        || b.starts_with(&format!("{a}/"))
        || a.is_empty()
        || b.is_empty()
}

/// What [`Archive::verify`] found.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Verification {
    /// Records and recorded output datasets checked.
    pub records: usize,
    pub datasets: usize,
    /// Records re-run by `verify --recompute` (`None`: not asked).
    pub recomputed: Option<usize>,
    /// Records of imports and simulate (sources, not re-run by `--recompute`).
    pub sources: usize,
    pub problems: Vec<VerifyProblem>,
}

/// One finding of [`Archive::verify`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct VerifyProblem {
    /// `tampered`, `missing`, `unreadable` (there, but its read fails: the detail says
    /// why), `stale`, `unrecorded` or `not reproduced`.
    pub kind: String,
    /// The dataset (tampered, missing, unrecorded) or the stale output group.
    pub object: String,
    pub stage: String,
    /// The record's output group.
    pub record: String,
    pub detail: String,
}

/// `sha256:HEX` over the dataset's dtype name, shape and little-endian bytes.
pub fn dataset_checksum(a: &Archive, path: &str) -> Result<String> {
    let ds = a
        .via(path)
        .dataset(path)
        .map_err(|_| a.err(path, "missing dataset"))?;
    a.check_size(&ds, path)?;
    let dt = dtype_name(&ds);
    let mut h = Sha256::new();
    h.update(format!("{dt};{:?};", ds.shape()).as_bytes());
    macro_rules! feed {
        ($t:ty) => {{
            let v: Vec<$t> = ds.read_raw::<$t>().map_err(a.h5(path))?;
            let mut buf = Vec::with_capacity(v.len() * std::mem::size_of::<$t>());
            for x in v {
                buf.extend_from_slice(&x.to_le_bytes());
            }
            h.update(&buf);
        }};
    }
    match dt.as_str() {
        "uint8" => feed!(u8),
        "uint16" => feed!(u16),
        "uint32" => feed!(u32),
        "uint64" => feed!(u64),
        "int8" => feed!(i8),
        "int16" => feed!(i16),
        "int32" => feed!(i32),
        "int64" => feed!(i64),
        "float32" => feed!(f32),
        "float64" => feed!(f64),
        other => return Err(a.err(path, format!("cannot checksum dtype {other}"))),
    }
    let d = h.finalize();
    Ok(format!(
        "sha256:{}",
        d.iter().map(|b| format!("{b:02x}")).collect::<String>()
    ))
}

/// One provenance record: how one output group was made.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Record {
    pub stage: String,
    /// The output group, e.g. `/fusion`.
    pub output: String,
    /// Input datasets and their checksums when the stage ran.
    pub inputs: BTreeMap<String, String>,
    /// Output datasets and their checksums as written.
    pub outputs: BTreeMap<String, String>,
    /// The command line that made it (`run …`, without the program and the archive);
    /// `None` for imports and simulate, and for records written before commands were kept.
    pub command: Option<Vec<String>>,
    pub parameters: serde_json::Value,
    /// What was run, as JSON (the pipeline's invocation: stage, selection, options,
    /// parameters), which `rerun` replays; `None` for sources and records written before
    /// invocations were kept (those are re-run from `command`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub invocation: Option<serde_json::Value>,
}

/// How a record's output can be made again: the invocation (JSON, which `rerun` replays)
/// and the command line that runs it (for people).
#[derive(Debug, Clone)]
pub struct Replay {
    pub command: Vec<String>,
    pub invocation: serde_json::Value,
}

/// The records of an archive with checksums computed on demand (each dataset once) and
/// staleness worked out on demand (each record once).
struct Provenance<'a> {
    a: &'a Archive,
    records: Vec<Record>,
    /// Output dataset → the record that wrote it.
    owner: BTreeMap<String, usize>,
    sums: BTreeMap<String, Option<String>>,
    /// Per record: not yet known, being worked out, or known (stale with why, or fresh).
    stale: Vec<Option<Option<String>>>,
    /// Take a dataset's checksum from the record that wrote it instead of its bytes.
    recorded: bool,
    /// Hash every dataset (`verify`), even those of sidecars hashed at open.
    hash_all: bool,
    /// The recorded checksums [`Archive::current_checksums`] may stand by (made once).
    trusted: Option<BTreeMap<String, String>>,
}

impl<'a> Provenance<'a> {
    fn new(a: &'a Archive) -> Self {
        let records = a.records();
        let mut owner = BTreeMap::new();
        for (i, r) in records.iter().enumerate() {
            for p in r.outputs.keys() {
                owner.insert(p.clone(), i);
            }
        }
        let n = records.len();
        Provenance {
            a,
            records,
            owner,
            sums: BTreeMap::new(),
            stale: vec![None; n],
            recorded: false,
            hash_all: false,
            trusted: None,
        }
    }

    /// Computes the checksums of `paths` together (in parallel where they stream).
    fn prefetch(&mut self, paths: &[String]) {
        let todo: Vec<String> = paths
            .iter()
            .filter(|p| !self.sums.contains_key(*p))
            .cloned()
            .collect();
        for (p, s) in todo.iter().zip(self.a.checksums(&todo)) {
            self.sums.insert(p.clone(), s.ok());
        }
    }

    /// A dataset's checksum now (in recorded mode: as recorded by the record that wrote
    /// it, else `want` when it exists), `None` when it is gone.
    fn current(&mut self, path: &str, want: &str) -> Option<String> {
        if !self.recorded {
            return self.sum(path);
        }
        if let Some(&j) = self.owner.get(path) {
            return self.records[j].outputs.get(path).cloned();
        }
        self.a
            .exists(path.trim_start_matches('/'))
            .then(|| want.to_string())
    }

    fn sum(&mut self, path: &str) -> Option<String> {
        if !self.sums.contains_key(path) {
            if self.trusted.is_none() {
                self.trusted = Some(self.recorded_outputs());
            }
            let recorded = self.trusted.as_ref().expect("just made");
            let s = self.a.current_checksums(&[path.to_string()], recorded);
            self.sums
                .insert(path.to_string(), s.into_iter().next().and_then(|s| s.ok()));
        }
        self.sums[path].clone()
    }

    /// Each recorded output's checksum (the trusted sums of [`Archive::current_checksums`]),
    /// unless this is `verify`'s walk, which hashes every dataset.
    fn recorded_outputs(&self) -> BTreeMap<String, String> {
        if self.hash_all {
            return BTreeMap::new();
        }
        super::checksum::outputs_of(&self.records)
    }

    /// Why record `i` is stale, or `None` when it is fresh.
    fn stale(&mut self, i: usize) -> Option<String> {
        if let Some(known) = &self.stale[i] {
            return known.clone();
        }
        // a cycle (not written by any stage of ours) counts as fresh while it is worked out
        self.stale[i] = Some(None);
        let inputs: Vec<(String, String)> = self.records[i]
            .inputs
            .iter()
            .map(|(p, s)| (p.clone(), s.clone()))
            .collect();
        let mut why = None;
        for (p, want) in &inputs {
            match self.current(p, want) {
                None => why = Some(format!("made from {p}, which is gone")),
                Some(now) if now != *want => {
                    why = Some(format!("made from {p}, which changed since"))
                }
                _ => {}
            }
            if why.is_some() {
                break;
            }
        }
        if why.is_none() {
            for (p, _) in &inputs {
                let Some(&j) = self.owner.get(p) else {
                    continue;
                };
                if j != i && self.stale(j).is_some() {
                    let r = &self.records[j];
                    why = Some(format!(
                        "made from {p}, written by {} → {}, which is stale",
                        r.stage, r.output
                    ));
                    break;
                }
            }
        }
        self.stale[i] = Some(why.clone());
        why
    }
}
