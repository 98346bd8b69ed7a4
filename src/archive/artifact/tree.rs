//! The archive's tree for `inspect`: groups, datasets and their storage, attributes.

use crate::archive::codec::{attr_json, dtype_name};
use crate::archive::Archive;
use crate::error::Result;
use hdf5_metno as hdf5;

impl Archive {
    /// The whole tree as JSON: groups with attributes and children; datasets with
    /// dtype, shape, chunks, filters, units and attributes.
    pub fn tree(&self) -> Result<serde_json::Value> {
        self.tree_of("/")
    }

    pub(crate) fn attrs_json(&self, loc: &hdf5::Location) -> serde_json::Value {
        let mut m = serde_json::Map::new();
        let mut names = loc.attr_names().unwrap_or_default();
        names.sort();
        for n in names {
            if let Ok(a) = loc.attr(&n) {
                let mut v = attr_json(&a);
                // JSON-valued attributes are shown parsed
                if let serde_json::Value::String(s) = &v {
                    if s.starts_with('{') || s.starts_with('[') {
                        if let Ok(p) = serde_json::from_str::<serde_json::Value>(s) {
                            v = p;
                        }
                    }
                }
                m.insert(n, v);
            }
        }
        serde_json::Value::Object(m)
    }

    pub(crate) fn tree_of(&self, path: &str) -> Result<serde_json::Value> {
        let g = self.via(path).group(path).map_err(self.h5(path))?;
        let mut children = serde_json::Map::new();
        let mut names = g.member_names().map_err(self.h5(path))?;
        names.sort();
        for n in names {
            let p = if path == "/" {
                format!("/{n}")
            } else {
                format!("{path}/{n}")
            };
            if let Ok(ds) = self.via(&p).dataset(&p) {
                let filters: Vec<String> = ds.filters().iter().map(|f| format!("{f:?}")).collect();
                children.insert(
                    n,
                    serde_json::json!({
                        "type": "dataset",
                        "dtype": dtype_name(&ds),
                        "shape": ds.shape(),
                        "chunks": ds.chunk(),
                        "filters": filters,
                        "storage_bytes": ds.storage_size(),
                        "attributes": self.attrs_json(&ds),
                    }),
                );
            } else {
                children.insert(n, self.tree_of(&p)?);
            }
        }
        Ok(serde_json::json!({
            "type": "group",
            "attributes": self.attrs_json(&g),
            "children": children,
        }))
    }
}
