//! The pipeline layer: which datasets each stage reads, whether they are fresh, reading
//! them, running the stage, committing its outputs atomically and recording how they were
//! made. The command line, `rerun` and `verify --recompute` all go through
//! [`run_stage`]; the stage modules (`decode`, `fuse`, …) stay free of archives.
//!
//! A stage is a [`Stage`]: its name, its parameters ([`params::Spec`]), the options that
//! are not parameters (deform's pose and joints), the jobs a selection gives (one per
//! capture for decode and triangulate, one per station for calibrate, one for the rest),
//! and per job: read, estimate the memory, compute, write. An [`Invocation`] — the stage,
//! its selection, its options and its parameters — is what provenance records as JSON and
//! what `rerun` replays. Records written before invocations existed hold only a command
//! line; [`Invocation::from_command`] reads those.
//!
//! One file per stage; the sources (imports, simulate) live in [`import`] and
//! [`simulate`]: they bring data from outside and are recorded, not re-run.

pub mod calibrate;
pub mod decode;
pub mod deform;
pub mod fit;
pub mod fuse;
pub mod import;
pub mod measure;
pub mod memory;
pub mod params;
pub mod simulate;
pub mod skin;
pub mod triangulate;

use crate::archive::{self, Archive};
use crate::error::{Error, Result};
use params::{Overrides, Spec};
use serde::{de::DeserializeOwned, Deserialize, Serialize};
use serde_json::Value;
use std::path::Path;

/// The stages `run` offers, in the order the pipeline runs them (the order
/// `verify --recompute` re-runs them in).
pub const PIPELINE: [&str; 8] = [
    "calibrate",
    "decode",
    "triangulate",
    "fuse",
    "skin",
    "fit",
    "deform",
    "measure",
];

/// A stage run as asked: what provenance records and `rerun` replays.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Invocation {
    pub stage: String,
    /// Only this station (captures, range images).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub station: Option<String>,
    /// Only these positions.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub positions: Vec<String>,
    /// The stage's options that are not parameters (deform's pose, joints, …).
    #[serde(default, skip_serializing_if = "is_empty_object")]
    pub options: serde_json::Map<String, Value>,
    /// The parameters set (key → typed value; the rest take their defaults).
    #[serde(default, skip_serializing_if = "Overrides::is_empty")]
    pub params: Overrides,
}

fn is_empty_object(m: &serde_json::Map<String, Value>) -> bool {
    m.is_empty()
}

impl Invocation {
    /// The same invocation narrowed to one job's station and position.
    fn narrowed(&self, job: &Job) -> Invocation {
        Invocation {
            station: job.station.clone().or_else(|| self.station.clone()),
            positions: match &job.position {
                Some(p) => vec![p.clone()],
                None => self.positions.clone(),
            },
            ..self.clone()
        }
    }

    /// The command line that runs it (`run STAGE …`, without the program and the
    /// archive), as `inspect` shows and records written before invocations held.
    pub fn command(&self) -> Vec<String> {
        let spec = spec_of(&self.stage).unwrap_or(&[]);
        let mut v = vec!["run".to_string(), self.stage.clone()];
        if let Some(s) = &self.station {
            v.extend(["--station".into(), s.clone()]);
        }
        for p in &self.positions {
            v.extend(["--position".into(), p.clone()]);
        }
        // `--param`s, then the flags that set parameters, each in the stage's order
        for flags in [false, true] {
            for key in spec.iter().filter(|k| k.flag.is_some() == flags) {
                let Some(value) = self.params.get(key.key) else {
                    continue;
                };
                match key.flag {
                    Some(f) => v.extend([format!("--{f}"), key.text(value)]),
                    None => {
                        v.extend(["--param".into(), format!("{}={}", key.key, key.text(value))])
                    }
                }
            }
        }
        for (k, value) in &self.options {
            let flag = format!("--{}", k.replace('_', "-"));
            match value {
                Value::Array(xs) => {
                    let one = flag.trim_end_matches('s').to_string();
                    for x in xs {
                        v.extend([one.clone(), plain(x)]);
                    }
                }
                Value::Null => {}
                x => v.extend([flag, plain(x)]),
            }
        }
        v
    }

    /// An invocation from a recorded command line (`run STAGE [--station S]
    /// [--position P …] [--param K=V …] [--FLAG VALUE …]`): how records written before
    /// invocations existed are re-run.
    pub fn from_command(c: &[String]) -> std::result::Result<Invocation, String> {
        let [run, stage, rest @ ..] = c else {
            return Err("too short".into());
        };
        let spec = spec_of(stage).ok_or_else(|| format!("no stage '{stage}'"))?;
        if run != "run" {
            return Err(format!("`{run}` is not `run`"));
        }
        let mut inv = Invocation {
            stage: stage.clone(),
            ..Default::default()
        };
        let mut settings = Vec::new();
        let mut it = rest.iter();
        while let Some(flag) = it.next() {
            let name = flag
                .strip_prefix("--")
                .ok_or_else(|| format!("`{flag}` is not an option"))?;
            let value = it
                .next()
                .ok_or_else(|| format!("`{flag}` without a value"))?
                .clone();
            match name {
                "station" => inv.station = Some(value),
                "position" => inv.positions.push(value),
                "param" => settings.extend(params::settings(&[value]).map_err(|e| e.to_string())?),
                f => match spec.iter().find(|k| k.flag == Some(f)) {
                    Some(k) => settings.push((k.key.to_string(), value, params::From::Flag)),
                    None => {
                        let key = f.replace('-', "_");
                        if let Some(Value::Array(xs)) = inv.options.get_mut(&format!("{key}s")) {
                            xs.push(Value::String(value));
                        } else if LIST_OPTIONS.contains(&(stage.as_str(), key.as_str())) {
                            inv.options
                                .insert(format!("{key}s"), Value::Array(vec![value.into()]));
                        } else {
                            inv.options.insert(key, Value::String(value));
                        }
                    }
                },
            }
        }
        inv.params = params::parse(stage, spec, &settings).map_err(|e| e.to_string())?;
        Ok(inv)
    }
}

/// Options given once per value on a command line and kept as a list (stage, option):
/// deform's `--joint`, measure's `--pose`.
const LIST_OPTIONS: [(&str, &str); 2] = [("deform", "joint"), ("measure", "pose")];

fn plain(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        x => x.to_string(),
    }
}

/// The options of a stage that takes none besides its parameters.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct NoOptions {}

/// One unit of a stage's work: the group it writes and the datasets it reads.
#[derive(Debug, Clone, Default)]
pub struct Job {
    pub output: String,
    pub station: Option<String>,
    pub position: Option<String>,
    /// The (station, position) pairs a job over several captures reads (fuse, calibrate).
    pub pairs: Vec<(String, String)>,
    pub inputs: Vec<String>,
}

impl Job {
    /// The job of one capture (`top/S/P` read, `out/S/P` written).
    fn capture(out: &str, s: &str, p: &str, inputs: Vec<String>) -> Job {
        Job {
            output: format!("{out}/{s}/{p}"),
            station: Some(s.to_string()),
            position: Some(p.to_string()),
            pairs: Vec::new(),
            inputs,
        }
    }
    /// Its station and position (the job of one capture).
    fn pair(&self) -> (&str, &str) {
        (
            self.station.as_deref().unwrap_or(""),
            self.position.as_deref().unwrap_or(""),
        )
    }
}

/// How a stage is run: whether stale inputs are refused, the memory it may use, the
/// progress bars.
#[derive(Debug, Clone, Copy)]
pub struct RunOptions {
    pub force: bool,
    pub quiet: bool,
    /// Bytes a stage may estimate it needs (None: what this machine has available).
    pub max_memory: Option<u64>,
}

/// A stage of the pipeline (see the module's documentation).
pub trait Stage {
    const NAME: &'static str;
    const SPEC: Spec;
    /// Read and compute each job inside the commit, one after the other (stages with one
    /// job per capture: one capture's result in memory at a time).
    const IN_COMMIT: bool = false;
    type Options: Serialize + DeserializeOwned + Default;
    /// The parameters the stage runs with (and, by default, records).
    type Params: Serialize + DeserializeOwned + Default;
    type Input;
    type Work;

    /// The jobs of a selection.
    fn jobs(a: &Archive, inv: &Invocation, o: &Self::Options) -> Result<Vec<Job>>;
    /// The job's parameters: the overrides on the defaults.
    fn params(_a: &Archive, _job: &Job, o: &Overrides) -> Result<Self::Params> {
        params::apply(Self::NAME, Self::SPEC, &Self::Params::default(), o)
    }
    fn read(a: &Archive, job: &Job, o: &Self::Options, p: &Self::Params) -> Result<Self::Input>;
    /// The memory computing on this input with these parameters needs (bytes), and what
    /// it is made of; None when it is not worth saying.
    fn estimate(_i: &Self::Input, _p: &Self::Params) -> Option<(u64, String)> {
        None
    }
    fn compute(i: Self::Input, o: &Self::Options, p: &Self::Params, cx: &Ctx)
        -> Result<Self::Work>;
    /// Writes the job's outputs; returns the parameters its record holds.
    fn write(
        a: &Archive,
        job: &Job,
        o: &Self::Options,
        p: &Self::Params,
        w: &Self::Work,
    ) -> Result<Value>;
    /// The summary line of a job.
    fn summary(job: &Job, o: &Self::Options, p: &Self::Params, w: &Self::Work) -> String;
    /// The progress bar's length (units `compute` advances; by default one per job).
    fn units(jobs: &[Job]) -> u64 {
        jobs.len() as u64
    }
}

/// The parameter keys of a stage `run` offers.
pub fn spec_of(stage: &str) -> Option<Spec> {
    Some(match stage {
        "decode" => decode::Decode::SPEC,
        "triangulate" => triangulate::Triangulate::SPEC,
        "calibrate" => calibrate::Calibrate::SPEC,
        "fuse" => fuse::Fuse::SPEC,
        "skin" => skin::Skin::SPEC,
        "fit" => fit::Fit::SPEC,
        "deform" => deform::Deform::SPEC,
        "measure" => measure::Measure::SPEC,
        _ => return None,
    })
}

/// The help of a stage's parameters: each key, its default, what it takes.
pub fn params_help(stage: &str) -> String {
    match stage {
        "decode" => params::help(
            decode::Decode::SPEC,
            &crate::decode::DecodeParams::defaults_for(8),
        ),
        "triangulate" => params::help(
            triangulate::Triangulate::SPEC,
            &crate::range::TriangulateParams::default(),
        ),
        "calibrate" => params::help(
            calibrate::Calibrate::SPEC,
            &crate::calibrate::CalibrateParams::default(),
        ),
        "fuse" => params::help(fuse::Fuse::SPEC, &fuse::Params::default()),
        "skin" => params::help(skin::Skin::SPEC, &crate::skin::SkinParams::default()),
        "fit" => params::help(fit::Fit::SPEC, &fit::Params::default()),
        "deform" => params::help(
            deform::Deform::SPEC,
            &crate::deform::DeformParams::default(),
        ),
        "measure" => params::help(
            measure::Measure::SPEC,
            &crate::measure::MeasureParams::default(),
        ),
        _ => String::new(),
    }
}

/// Runs the stage an invocation names on the archive at `path`; returns its summary lines.
pub fn run(path: &Path, inv: &Invocation, ro: RunOptions) -> Result<Vec<String>> {
    match inv.stage.as_str() {
        "decode" => run_stage::<decode::Decode>(path, inv, ro),
        "triangulate" => run_stage::<triangulate::Triangulate>(path, inv, ro),
        "calibrate" => run_stage::<calibrate::Calibrate>(path, inv, ro),
        "fuse" => run_stage::<fuse::Fuse>(path, inv, ro),
        "skin" => run_stage::<skin::Skin>(path, inv, ro),
        "fit" => run_stage::<fit::Fit>(path, inv, ro),
        "deform" => run_stage::<deform::Deform>(path, inv, ro),
        "measure" => run_stage::<measure::Measure>(path, inv, ro),
        other => Err(Error::Param(format!(
            "no stage '{other}' (stages: {})",
            PIPELINE.join(", ")
        ))),
    }
}

/// Selects the jobs, checks their inputs are fresh, reads, estimates, computes, then
/// commits every output at once with its record (or, for [`Stage::IN_COMMIT`] stages,
/// does it all inside one commit); returns the summary lines.
pub fn run_stage<S: Stage>(path: &Path, inv: &Invocation, ro: RunOptions) -> Result<Vec<String>> {
    let o: S::Options = serde_json::from_value(Value::Object(inv.options.clone()))
        .map_err(|e| Error::Param(format!("{} options: {e}", S::NAME)))?;
    let one =
        |a: &Archive, job: &Job, bar: &indicatif::ProgressBar| -> Result<(S::Params, S::Work)> {
            let t = std::time::Instant::now();
            a.check_fresh(S::NAME, &job.inputs, ro.force)?;
            let p = S::params(a, job, &inv.params)?;
            log::debug!(
                "{} {}: parameters {}",
                S::NAME,
                job.output,
                serde_json::to_string(&p).unwrap_or_default()
            );
            log::debug!(
                "{} {}: inputs {}",
                S::NAME,
                job.output,
                job.inputs.join(" ")
            );
            let input = S::read(a, job, &o, &p)?;
            let read = t.elapsed().as_secs_f64();
            if let Some((bytes, what)) = S::estimate(&input, &p) {
                // what is available now, with the input read
                let limit = ro.max_memory.unwrap_or_else(memory::available);
                log::info!(
                    "{} {}: needs about {:.2} GB ({what}) of {:.2} GB allowed",
                    S::NAME,
                    job.output,
                    bytes as f64 / 1e9,
                    limit as f64 / 1e9
                );
                memory::check(S::NAME, bytes, &what, limit, ro.max_memory.is_some())?;
            }
            let cx = Ctx {
                file: a.path(),
                stage: S::NAME,
                job,
                bar,
            };
            let t = std::time::Instant::now();
            let w = S::compute(input, &o, &p, &cx)?;
            log::info!(
                "{} {}: read {read:.2} s, computed {:.2} s: {}",
                S::NAME,
                job.output,
                t.elapsed().as_secs_f64(),
                S::summary(job, &o, &p, &w)
            );
            Ok((p, w))
        };
    let commit = |a: &Archive, job: &Job, p: &S::Params, w: &S::Work| -> Result<String> {
        let t = std::time::Instant::now();
        let recorded = S::write(a, job, &o, p, w)?;
        log::info!(
            "{} {}: written in {:.2} s",
            S::NAME,
            job.output,
            t.elapsed().as_secs_f64()
        );
        let inv = inv.narrowed(job);
        let replay = archive::Replay {
            command: inv.command(),
            invocation: serde_json::to_value(&inv).expect("json"),
        };
        a.record_provenance(S::NAME, &job.output, recorded, &job.inputs, Some(&replay))?;
        Ok(S::summary(job, &o, p, w))
    };
    let t0 = std::time::Instant::now();
    let selected = |jobs: &[Job]| {
        log::info!(
            "{}: {} job(s) in {}: {}",
            S::NAME,
            jobs.len(),
            path.display(),
            jobs.iter()
                .map(|j| j.output.as_str())
                .collect::<Vec<_>>()
                .join(" ")
        )
    };
    let lines = if S::IN_COMMIT {
        let jobs = S::jobs(&Archive::open(path)?, inv, &o)?;
        selected(&jobs);
        let bar = crate::progress::bar(S::units(&jobs), S::NAME, ro.quiet);
        let r = Archive::modify(path, |a| {
            jobs.iter()
                .map(|job| {
                    let (p, w) = one(a, job, &bar)?;
                    commit(a, job, &p, &w)
                })
                .collect::<Result<Vec<_>>>()
        });
        bar.finish_and_clear();
        r?
    } else {
        let a = Archive::open(path)?;
        let jobs = S::jobs(&a, inv, &o)?;
        selected(&jobs);
        let bar = crate::progress::bar(S::units(&jobs), S::NAME, ro.quiet);
        let done = jobs
            .iter()
            .map(|job| one(&a, job, &bar))
            .collect::<Result<Vec<_>>>();
        bar.finish_and_clear();
        let done = done?;
        drop(a);
        Archive::modify(path, |a| {
            jobs.iter()
                .zip(&done)
                .map(|(job, (p, w))| commit(a, job, p, w))
                .collect::<Result<Vec<_>>>()
        })?
    };
    log::info!(
        "{}: done in {:.2} s (committed)",
        S::NAME,
        t0.elapsed().as_secs_f64()
    );
    Ok(lines)
}

/// The (station, position) pairs under `top` an invocation selects.
fn select(a: &Archive, top: &str, inv: &Invocation) -> Vec<(String, String)> {
    a.pairs(top)
        .into_iter()
        .filter(|(s, p)| {
            inv.station.as_ref().is_none_or(|x| x == s)
                && (inv.positions.is_empty() || inv.positions.contains(p))
        })
        .collect()
}

/// What a stage's computation knows of where it runs: the archive, the job, the bar.
pub struct Ctx<'a> {
    pub file: &'a Path,
    pub stage: &'static str,
    pub job: &'a Job,
    pub bar: &'a indicatif::ProgressBar,
}

impl Ctx<'_> {
    /// A failure in the data at `object` (not in the parameters).
    pub fn fail_at(&self, object: impl Into<String>) -> impl FnOnce(String) -> Error {
        let (file, object) = (self.file.to_path_buf(), object.into());
        move |msg| Error::Archive { file, object, msg }
    }
    /// A failure of the stage on its inputs as a whole.
    pub fn fail(&self) -> impl FnOnce(String) -> Error {
        let (file, stage) = (self.file.to_path_buf(), self.stage);
        move |msg| Error::Failed { file, stage, msg }
    }
}

/// `rangebody rerun`: a stage again from its records (each distinct invocation once, in
/// record order; records of one output with `output`); returns the summary lines and how
/// many ran.
pub fn rerun(
    stage: &str,
    path: &Path,
    output: Option<&str>,
    ro: RunOptions,
) -> Result<(Vec<String>, usize)> {
    let a = Archive::open(path)?;
    let records: Vec<archive::Record> = a
        .records()
        .into_iter()
        .filter(|r| {
            r.stage == stage
                && output.is_none_or(|o| r.output.trim_matches('/') == o.trim_matches('/'))
        })
        .collect();
    if records.is_empty() {
        return Err(Error::MissingInput {
            file: path.to_path_buf(),
            msg: match output {
                Some(o) => format!("no record of stage '{stage}' for {o} to rerun"),
                None => format!(
                    "no records of stage '{stage}' to rerun (stages recorded: {})",
                    a.children("provenance").join(", ")
                ),
            },
        });
    }
    let mut invocations: Vec<Invocation> = Vec::new();
    for r in &records {
        let inv = invocation_of(&a, r)?;
        if !invocations.contains(&inv) {
            invocations.push(inv);
        }
    }
    drop(a);
    let mut lines = Vec::new();
    for inv in &invocations {
        lines.push(format!(
            "rerun: rangebody {} {}",
            inv.command().join(" "),
            path.display()
        ));
        lines.extend(run(path, inv, ro)?);
    }
    Ok((lines, invocations.len()))
}

/// What a record says was run: its invocation, or, for a record written before those,
/// its command line read as one.
fn invocation_of(a: &Archive, r: &archive::Record) -> Result<Invocation> {
    let bad = |msg: String| Error::Archive {
        file: a.path().to_path_buf(),
        object: format!("/provenance/{}", r.stage),
        msg,
    };
    if let Some(v) = &r.invocation {
        let inv: Invocation = serde_json::from_value(v.clone()).map_err(|e| {
            bad(format!(
                "the record of {} holds an invocation that is not valid: {e}",
                r.output
            ))
        })?;
        if inv.stage != r.stage {
            return Err(bad(format!(
                "the record of {} invokes stage '{}'",
                r.output, inv.stage
            )));
        }
        return Ok(inv);
    }
    match &r.command {
        Some(c) => Invocation::from_command(c)
            .ok()
            .filter(|inv| inv.stage == r.stage)
            .ok_or_else(|| {
                bad(format!(
                    "the record of {} holds the command `{}`, not `run {} …`",
                    r.output,
                    c.join(" "),
                    r.stage
                ))
            }),
        None => Err(Error::MissingInput {
            file: a.path().to_path_buf(),
            msg: format!(
                "{} has no recorded command: {}",
                r.output,
                if PIPELINE.contains(&r.stage.as_str()) {
                    "it was written before commands were recorded; run the stage by hand"
                } else {
                    "imports and simulate bring data from outside and are not re-run; run their command again"
                }
            ),
        }),
    }
}

/// Removes an archive and its sidecars when dropped (the copy `verify --recompute` works on).
struct RemoveOnDrop(std::path::PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        archive::remove(&self.0);
    }
}

/// `verify --recompute`: re-runs the recorded stages (or `stage`) on a copy of the archive
/// in pipeline order and adds a `not reproduced` problem for every recorded output whose
/// recomputed bytes differ; returns the summary lines and how many records were re-run.
pub fn recompute(
    path: &Path,
    stage: Option<&str>,
    v: &mut archive::Verification,
    quiet: bool,
) -> Result<(Vec<String>, usize)> {
    if let Some(s) = stage {
        if !PIPELINE.contains(&s) {
            return Err(Error::Param(format!(
                "--recompute --stage {s}: only the stages `run` offers are re-run ({}); imports and simulate are sources",
                PIPELINE.join(", ")
            )));
        }
    }
    let records = Archive::open(path)?.records();
    let chosen = |r: &archive::Record| stage.is_none_or(|s| s == r.stage);
    v.sources = records
        .iter()
        .filter(|r| chosen(r) && !PIPELINE.contains(&r.stage.as_str()))
        .count();
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let copy =
        RemoveOnDrop(path.with_file_name(format!(".{name}.recompute-{}.h5", std::process::id())));
    archive::remove(&copy.0);
    archive::copy(path, &copy.0)?;
    let mut failed = Vec::new();
    let mut lines = Vec::new();
    let ro = RunOptions {
        force: true,
        quiet,
        max_memory: None,
    };
    for st in PIPELINE {
        if !records.iter().any(|r| r.stage == st && chosen(r)) {
            continue;
        }
        lines.push(format!("recomputing {st} on a copy"));
        if let Err(e) = rerun(st, &copy.0, None, ro) {
            failed.push(st);
            v.problems.push(archive::VerifyProblem {
                kind: "not reproduced".into(),
                object: format!("/provenance/{st}"),
                stage: st.into(),
                record: String::new(),
                detail: format!("re-running it failed: {e}"),
            });
        }
    }
    let c = Archive::open(&copy.0)?;
    let mut n = 0;
    for r in records.iter().filter(|r| {
        chosen(r) && PIPELINE.contains(&r.stage.as_str()) && !failed.contains(&r.stage.as_str())
    }) {
        n += 1;
        for (path, want) in &r.outputs {
            let got = archive::dataset_checksum(&c, path.trim_start_matches('/')).ok();
            if got.as_deref() != Some(want.as_str()) {
                v.problems.push(archive::VerifyProblem {
                    kind: "not reproduced".into(),
                    object: path.clone(),
                    stage: r.stage.clone(),
                    record: r.output.clone(),
                    detail: match got {
                        None => "re-running the stage did not write it".into(),
                        Some(g) => format!(
                            "re-running `{}` gives other bytes ({}… instead of {}…)",
                            r.command.as_deref().unwrap_or_default().join(" "),
                            g.get(..19).unwrap_or("?"),
                            want.get(..19).unwrap_or("?")
                        ),
                    },
                });
            }
        }
    }
    Ok((lines, n))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_read_back_as_the_same_invocation() {
        let c = |s: &str| s.split(' ').map(String::from).collect::<Vec<_>>();
        for cmd in [
            "run decode --station station0 --position pos0 --param stripe_smooth=1",
            "run fuse --voxel 1",
            "run skin --spacing 2 --model cloth",
            "run fit --template vhf",
            "run deform --steps 20 --pose fig15 --joint ankle:20 --joint mtp:20",
            "run deform --param fat_shear=2 --param method=relax --steps 3 --from fig15 --pose back --joint ankle:0",
            "run calibrate --station station1 --reference chessboard:9x7:75",
            "run measure --pose bend --pose back --param foot_band=80",
            "run triangulate --param axis=both --param normal_step=3",
        ] {
            let inv = Invocation::from_command(&c(cmd)).unwrap();
            let again = Invocation::from_command(&inv.command()).unwrap();
            assert_eq!(inv, again, "{cmd}");
            let json: Invocation = serde_json::from_value(serde_json::to_value(&inv).unwrap()).unwrap();
            assert_eq!(json, inv);
        }
        // the options a deform names, with its joints as a list
        let inv = Invocation::from_command(&c(
            "run deform --pose a --joint ankle:20 --joint mtp:5 --steps 4",
        ))
        .unwrap();
        assert_eq!(
            inv.options["joints"],
            serde_json::json!(["ankle:20", "mtp:5"])
        );
        assert_eq!(inv.params["steps"], serde_json::json!(4));
        for bad in [
            "run fuse --param smooth_iterations=1.9",
            "run fit --param iterations=40.5",
            "run fuse --param nope=1",
            "run nope",
        ] {
            assert!(Invocation::from_command(&c(bad)).is_err(), "{bad}");
        }
    }

    #[test]
    fn every_key_names_a_field_of_its_parameters() {
        for stage in PIPELINE {
            let help = params_help(stage);
            for k in spec_of(stage).unwrap() {
                assert!(
                    help.contains(&format!("  {}: ", k.key)),
                    "{stage}: {}",
                    k.key
                );
                // a key that sets no field would be silently ignored
                if k.key != "preset" {
                    assert!(
                        help.lines()
                            .any(|l| l.starts_with(&format!("  {}: ", k.key))
                                && l.contains("(default ")),
                        "{stage}: {} has no default: {help}",
                        k.key
                    );
                }
            }
        }
    }
}
