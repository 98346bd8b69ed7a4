//! Stage parameters as data: each stage lists its keys ([`Spec`]: the field of its serde
//! parameters it sets, the kind of value, the range, a line of help), and one parser turns
//! `KEY=VALUE` strings (from `--param` or from a flag that sets a key, such as `--voxel`)
//! into typed JSON values ([`Overrides`]), which are merged into the stage's defaults and
//! deserialised. Unknown keys, values of the wrong kind and whole numbers given with a
//! fraction are refused with the known keys listed; `--help` and docs/cli.md list the same.

use crate::error::{Error, Result};
use serde::{de::DeserializeOwned, Serialize};
use serde_json::Value;
use std::collections::BTreeMap;

/// The kind of value a key takes.
#[derive(Debug, Clone, Copy)]
pub enum Kind {
    /// A whole number in `min..=max`.
    Int { min: u64, max: u64 },
    /// A finite number ≥ `min` (> `min` when `open`).
    Num { min: f64, open: bool },
    /// Any finite number.
    Real,
    /// `0`/`1` or `false`/`true`.
    Bool,
    /// One of the names (as typed → as the parameters' serde name).
    Choice(&'static [(&'static str, &'static str)]),
    /// One of the names, or a finite number.
    NumOr(&'static [&'static str]),
    /// Any text.
    Text,
}

/// One parameter of a stage.
#[derive(Debug, Clone, Copy)]
pub struct Key {
    /// The name after `--param` (and in the provenance record's invocation).
    pub key: &'static str,
    /// The field of the stage's parameters it sets (`a.b` for a nested field).
    pub field: &'static str,
    pub kind: Kind,
    /// The flag that sets it too (`voxel` for `--voxel`), if any.
    pub flag: Option<&'static str>,
    pub help: &'static str,
}

impl Key {
    pub const fn new(key: &'static str, kind: Kind, help: &'static str) -> Key {
        Key {
            key,
            field: key,
            kind,
            flag: None,
            help,
        }
    }
    /// The same key, setting the field `field`.
    pub const fn at(self, field: &'static str) -> Key {
        Key { field, ..self }
    }
    /// The same key, also set by the flag `--flag`.
    pub const fn flag(self, flag: &'static str) -> Key {
        Key {
            flag: Some(flag),
            ..self
        }
    }

    fn expected(&self) -> String {
        match self.kind {
            Kind::Int { min, max } if max == u64::MAX => format!("a whole number ≥ {min}"),
            Kind::Int { min, max } => format!("a whole number {min} to {max}"),
            Kind::Num { min, open: true } => format!("a number > {min}"),
            Kind::Num { min, open: false } => format!("a number ≥ {min}"),
            Kind::Real => "a number".into(),
            Kind::Bool => "0 or 1".into(),
            Kind::Choice(c) => c.iter().map(|x| x.0).collect::<Vec<_>>().join(" or "),
            Kind::NumOr(n) => format!("{} or a number", n.join(", ")),
            Kind::Text => "text".into(),
        }
    }

    /// The typed value of `text`, or why not.
    fn value(&self, text: &str) -> std::result::Result<Value, String> {
        let t = text.trim();
        let num = || t.parse::<f64>().ok().filter(|v| v.is_finite());
        let v = match self.kind {
            Kind::Int { min, max } => t
                .parse::<u64>()
                .ok()
                .filter(|v| (min..=max).contains(v))
                .map(Value::from),
            Kind::Num { min, open } => num()
                .filter(|&v| if open { v > min } else { v >= min })
                .map(Value::from),
            Kind::Real => num().map(Value::from),
            Kind::Bool => match t {
                "1" | "true" => Some(Value::Bool(true)),
                "0" | "false" => Some(Value::Bool(false)),
                _ => None,
            },
            Kind::Choice(c) => c
                .iter()
                .find(|x| x.0 == t)
                .map(|x| Value::String(x.1.to_string())),
            Kind::NumOr(names) => {
                if names.contains(&t) {
                    Some(Value::String(t.to_string()))
                } else {
                    num().map(Value::from)
                }
            }
            Kind::Text => Some(Value::String(t.to_string())),
        };
        v.ok_or_else(|| format!("expected {}", self.expected()))
    }

    /// The value as typed on a command line (the inverse of parsing).
    pub fn text(&self, v: &Value) -> String {
        match (self.kind, v) {
            (Kind::Choice(c), Value::String(s)) => c
                .iter()
                .find(|x| x.1 == s)
                .map_or(s.clone(), |x| x.0.to_string()),
            (Kind::Bool, Value::Bool(b)) => (if *b { "1" } else { "0" }).into(),
            (_, Value::String(s)) => s.clone(),
            // a whole number of millimetres as typed: `--voxel 2`
            (_, Value::Number(n)) => match n.as_f64() {
                Some(x) if n.is_f64() && x.fract() == 0.0 && x.abs() < 1e15 => format!("{x:.0}"),
                _ => n.to_string(),
            },
            (_, other) => other.to_string(),
        }
    }
}

/// A stage's parameters: its keys, in the order `--help` lists them.
pub type Spec = &'static [Key];

/// Parameter values set on a command line (key → typed value), to merge into defaults.
pub type Overrides = BTreeMap<String, Value>;

/// Where a `KEY=VALUE` came from (for the error's wording).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum From {
    Param,
    Flag,
}

/// Parses settings into typed values: each `(KEY, VALUE, from)` must name a key of
/// `spec` and give a value of its kind. Later settings of a key replace earlier ones.
pub fn parse(stage: &str, spec: Spec, settings: &[(String, String, From)]) -> Result<Overrides> {
    let mut out = Overrides::new();
    for (k, v, from) in settings {
        let Some(key) = spec.iter().find(|x| x.key == k.as_str()) else {
            return Err(Error::Param(format!(
                "unknown {stage} parameter '{k}' (known: {})",
                known(spec)
            )));
        };
        let value = key.value(v).map_err(|why| {
            Error::Param(match (from, key.flag) {
                (From::Flag, Some(f)) => format!("--{f} {v}: {why}"),
                _ => format!("{stage} parameter {k}={v}: {why} (known: {})", known(spec)),
            })
        })?;
        out.insert(k.clone(), value);
    }
    Ok(out)
}

/// `--param KEY=VALUE` strings as settings.
pub fn settings(kvs: &[String]) -> Result<Vec<(String, String, From)>> {
    kvs.iter()
        .map(|kv| {
            kv.split_once('=')
                .map(|(k, v)| (k.trim().to_string(), v.to_string(), From::Param))
                .ok_or_else(|| Error::Param(format!("--param '{kv}': expected KEY=VALUE")))
        })
        .collect()
}

fn known(spec: Spec) -> String {
    spec.iter().map(|k| k.key).collect::<Vec<_>>().join(", ")
}

/// `base` with the overrides merged into its fields (keys `spec` does not name, such as a
/// stage's preset, are left to the caller).
pub fn apply<P: Serialize + DeserializeOwned>(
    stage: &str,
    spec: Spec,
    base: &P,
    o: &Overrides,
) -> Result<P> {
    let mut v = serde_json::to_value(base).expect("parameters serialise");
    for (k, value) in o {
        let Some(key) = spec.iter().find(|x| x.key == k.as_str()) else {
            continue;
        };
        let mut slot = &mut v;
        for part in key.field.split('.') {
            slot = &mut slot[part];
        }
        *slot = value.clone();
    }
    serde_json::from_value(v)
        .map_err(|e| Error::Param(format!("{stage} parameters: {e} (known: {})", known(spec))))
}

/// The value of `key` in `p` (its default, for help).
fn field_of(p: &Value, field: &str) -> Value {
    let mut v = p;
    for part in field.split('.') {
        v = &v[part];
    }
    v.clone()
}

/// Lines of help: each key, its default (from `defaults`), what it takes and does.
pub fn help<P: Serialize>(spec: Spec, defaults: &P) -> String {
    let d = serde_json::to_value(defaults).expect("parameters serialise");
    let mut s = String::from("Parameters (--param KEY=VALUE):\n");
    for k in spec {
        let def = field_of(&d, k.field);
        let def = if def.is_null() {
            String::new()
        } else {
            format!(" (default {})", k.text(&def))
        };
        let flag = k.flag.map_or(String::new(), |f| format!("; also --{f}"));
        s += &format!("  {}: {}{def}; {}{flag}\n", k.key, k.help, k.expected());
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    const SPEC: Spec = &[
        Key::new("n", Kind::Int { min: 1, max: 9 }, "a count"),
        Key::new(
            "x",
            Kind::Num {
                min: 0.0,
                open: true,
            },
            "a size",
        )
        .flag("size"),
        Key::new("m", Kind::Choice(&[("net", "Net")]), "a model").at("inner.m"),
    ];

    #[derive(Serialize, serde::Deserialize, Default, Debug, PartialEq)]
    struct Inner {
        m: String,
    }
    #[derive(Serialize, serde::Deserialize, Default, Debug, PartialEq)]
    struct P {
        n: u32,
        x: f64,
        inner: Inner,
    }

    fn p(kv: &[&str]) -> Result<P> {
        let s = settings(&kv.iter().map(|s| s.to_string()).collect::<Vec<_>>())?;
        apply("t", SPEC, &P::default(), &parse("t", SPEC, &s)?)
    }

    #[test]
    fn whole_numbers_unknown_keys_and_nesting() {
        assert_eq!(
            p(&["n=4", "x=0.5", "m=net"]).unwrap(),
            P {
                n: 4,
                x: 0.5,
                inner: Inner { m: "Net".into() }
            }
        );
        for bad in [
            "n=4.5", "n=0", "n=10", "x=0", "x=nan", "m=cloth", "q=1", "n",
        ] {
            let e = p(&[bad]).unwrap_err().to_string();
            assert!(
                e.contains("n, x, m") || e.contains("KEY=VALUE"),
                "{bad}: {e}"
            );
        }
        let e = parse("t", SPEC, &[("x".into(), "-1".into(), From::Flag)]).unwrap_err();
        assert_eq!(e.to_string(), "--size -1: expected a number > 0");
        assert!(
            help(SPEC, &P::default()).contains("  n: a count (default 0); a whole number 1 to 9")
        );
    }
}
