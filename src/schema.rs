//! The archive's schema as data: `schema/rangebody.schema.json`, compiled in. The
//! archive layer checks files against it (`validate`, and every typed read), and
//! `docs/format.md` is generated from it ([`Schema::markdown`]).

use serde::Deserialize;

/// The schema text, as shipped in `schema/`.
pub const SCHEMA_JSON: &str = include_str!("../schema/rangebody.schema.json");

#[derive(Debug, Clone, Deserialize)]
pub struct Schema {
    pub name: String,
    pub version: String,
    pub description: String,
    /// How the sidecar groups are stored (docs/format.md, "Sidecars").
    pub sidecars: String,
    pub root: RootSpec,
    pub groups: Vec<GroupSpec>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct RootSpec {
    pub attributes: Vec<AttrSpec>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct GroupSpec {
    /// Path pattern; `{name}` segments match any child name.
    pub path: String,
    pub kind: String,
    pub doc: String,
    pub attributes: Vec<AttrSpec>,
    pub datasets: Vec<DatasetSpec>,
    #[serde(default)]
    pub relations: Vec<Relation>,
    /// Takes the attributes, datasets and relations of the group with this path.
    #[serde(default)]
    pub like: Option<String>,
    /// Stored in a file of its own beside the archive, joined by an external link.
    #[serde(default)]
    pub sidecar: bool,
}

#[derive(Debug, Clone, Deserialize)]
pub struct AttrSpec {
    pub name: String,
    /// `string`, `json` (a UTF-8 string holding JSON), `int` or `float`.
    #[serde(rename = "type")]
    pub ty: String,
    /// Required exact value.
    #[serde(default)]
    pub value: Option<String>,
    #[serde(default = "yes")]
    pub required: bool,
    pub doc: String,
}

fn yes() -> bool {
    true
}

#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum DTypes {
    One(String),
    Any(Vec<String>),
}

impl DTypes {
    pub fn list(&self) -> Vec<&str> {
        match self {
            DTypes::One(s) => vec![s.as_str()],
            DTypes::Any(v) => v.iter().map(|s| s.as_str()).collect(),
        }
    }
}

/// One dimension: a fixed size, or a symbol that must agree across the group.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum Dim {
    Fixed(usize),
    Symbol(String),
}

impl std::fmt::Display for Dim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Dim::Fixed(n) => write!(f, "{n}"),
            Dim::Symbol(s) => write!(f, "{s}"),
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
pub struct DatasetSpec {
    pub name: String,
    pub dtype: DTypes,
    pub shape: Vec<Dim>,
    pub units: String,
    #[serde(default = "yes")]
    pub required: bool,
    #[serde(default)]
    pub chunks: Option<String>,
    pub doc: String,
}

impl DatasetSpec {
    pub fn shape_text(&self) -> String {
        let d: Vec<String> = self.shape.iter().map(|d| d.to_string()).collect();
        format!("[{}]", d.join(", "))
    }
}

/// Dimensions of one dataset that must equal dimensions of a dataset in another group.
#[derive(Debug, Clone, Deserialize)]
pub struct Relation {
    pub dataset: String,
    pub axes: Vec<usize>,
    /// Pattern of the other dataset; `{name}` filled from this group's match.
    pub other: String,
    pub other_axes: Vec<usize>,
    pub doc: String,
}

impl Schema {
    /// The compiled-in schema.
    pub fn get() -> &'static Schema {
        static S: std::sync::OnceLock<Schema> = std::sync::OnceLock::new();
        S.get_or_init(|| {
            let mut s: Schema = serde_json::from_str(SCHEMA_JSON)
                .expect("schema/rangebody.schema.json is valid (tested)");
            // `like`: the group takes the other group's attributes, datasets, relations
            let copy = s.groups.clone();
            for g in s.groups.iter_mut() {
                if let Some(other) = &g.like {
                    let o = copy
                        .iter()
                        .find(|x| &x.path == other)
                        .expect("a schema `like` names a group of the schema (tested)");
                    g.attributes = o.attributes.clone();
                    g.datasets = o.datasets.clone();
                    g.relations = o.relations.clone();
                }
            }
            s
        })
    }

    /// The group (a concrete path) that holds `object` and is stored in a sidecar, if any.
    pub fn sidecar_group(&self, object: &str) -> Option<String> {
        let parts: Vec<&str> = object
            .trim_matches('/')
            .split('/')
            .filter(|s| !s.is_empty())
            .collect();
        self.groups.iter().filter(|g| g.sidecar).find_map(|g| {
            let n = g.path.split('/').count();
            let head = parts.get(..n)?.join("/");
            match_path(&g.path, &head).map(|_| head)
        })
    }

    /// The schema's dataset `name` of the group at the concrete path `group` (the first
    /// group whose path pattern matches and that has such a dataset).
    pub fn dataset_at(&self, group: &str, name: &str) -> Option<&DatasetSpec> {
        self.groups
            .iter()
            .filter(|g| match_path(&g.path, group).is_some())
            .find_map(|g| g.datasets.iter().find(|d| d.name == name))
    }

    pub fn group(&self, kind: &str) -> &GroupSpec {
        self.groups
            .iter()
            .find(|g| g.kind == kind)
            .unwrap_or_else(|| panic!("schema has no group of kind '{kind}'"))
    }

    /// The format document (docs/format.md).
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        s.push_str(&format!(
            "# Archive format — `{}` schema {}\n\n<!-- Generated from schema/rangebody.schema.json by `rangebody schema --markdown`. Do not edit by hand; a test fails when this file is stale. -->\n\n{}\n\n",
            self.name, self.version, self.description
        ));
        s.push_str(&format!("## Sidecars\n\n{}\n\n", self.sidecars));
        s.push_str("## Root attributes\n\n| attribute | type | value | doc |\n|---|---|---|---|\n");
        for a in &self.root.attributes {
            s.push_str(&attr_row(a));
        }
        for g in &self.groups {
            s.push_str(&format!(
                "\n## `/{}` — kind `{}`\n\n{}{}\n\n",
                g.path,
                g.kind,
                g.doc,
                if g.sidecar {
                    " *Sidecar*: stored in a file of its own (see Sidecars)."
                } else {
                    ""
                }
            ));
            s.push_str("| attribute | type | value | required | doc |\n|---|---|---|---|---|\n");
            for a in &g.attributes {
                s.push_str(&format!(
                    "| `{}` | {} | {} | {} | {} |\n",
                    a.name,
                    a.ty,
                    a.value
                        .as_deref()
                        .map(|v| format!("`{v}`"))
                        .unwrap_or_default(),
                    if a.required { "yes" } else { "no" },
                    a.doc
                ));
            }
            if !g.datasets.is_empty() {
                s.push_str("\n| dataset | dtype | shape | units | required | doc |\n|---|---|---|---|---|---|\n");
                for d in &g.datasets {
                    let mut doc = d.doc.clone();
                    if let Some(c) = &d.chunks {
                        doc.push_str(&format!(" Chunks: {c}."));
                    }
                    s.push_str(&format!(
                        "| `{}` | {} | `{}` | `{}` | {} | {} |\n",
                        d.name,
                        d.dtype.list().join(" or "),
                        d.shape_text(),
                        d.units,
                        if d.required { "yes" } else { "no" },
                        doc
                    ));
                }
            }
            for r in &g.relations {
                s.push_str(&format!(
                    "\nRelation: axes {:?} of `{}` equal axes {:?} of `/{}` ({})\n",
                    r.axes, r.dataset, r.other_axes, r.other, r.doc
                ));
            }
        }
        s.push_str("\n## Conventions\n\n- Shapes name their dimensions; a name used twice in a group must have one size.\n- Datasets larger than a few kB are chunked and compressed with gzip + shuffle (no LZF: VTK cannot read it).\n- Writes are atomic: a stage writes a copy of the archive's root file (and new sidecars for the groups it writes) and renames the copy over the original only when complete.\n");
        s
    }
}

fn attr_row(a: &AttrSpec) -> String {
    format!(
        "| `{}` | {} | {} | {} |\n",
        a.name,
        a.ty,
        a.value
            .as_deref()
            .map(|v| format!("`{v}`"))
            .unwrap_or_default(),
        a.doc
    )
}

/// Matches a concrete group path against a pattern, returning the bindings.
pub fn match_path(pattern: &str, path: &str) -> Option<Vec<(String, String)>> {
    let p: Vec<&str> = pattern.trim_matches('/').split('/').collect();
    let q: Vec<&str> = path.trim_matches('/').split('/').collect();
    if p.len() != q.len() {
        return None;
    }
    let mut b = Vec::new();
    for (a, c) in p.iter().zip(&q) {
        if a.starts_with('{') && a.ends_with('}') {
            b.push((a[1..a.len() - 1].to_string(), c.to_string()));
        } else if a != c {
            return None;
        }
    }
    Some(b)
}

/// Fills `{name}` segments of a pattern.
pub fn fill(pattern: &str, bindings: &[(String, String)]) -> String {
    let mut s = pattern.to_string();
    for (k, v) in bindings {
        s = s.replace(&format!("{{{k}}}"), v);
    }
    s
}
