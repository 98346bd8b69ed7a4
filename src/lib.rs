//! rangebody: structured-light measurements of a human body part → a movable model,
//! every stage kept in one typed HDF5 archive.
//!
//! Stages are plain functions from typed inputs and parameters to typed outputs
//! ([`decode::decode`], [`range::triangulate`]); they never open files. The
//! [`pipeline`] layer runs them on an archive (selection, freshness, reading, the commit,
//! provenance); the [`archive`] module is the only code that touches HDF5; [`import`] and
//! [`export`] sit at the edge with the neutral formats of the `converters` crate. The
//! command line (`src/main.rs`, `src/cli/`) parses, dispatches and reports. See
//! docs/architecture.md.

pub mod anatomy;
pub mod archive;
pub mod calibrate;
pub mod capture;
pub mod decode;
pub mod deform;
pub mod error;
pub mod export;
pub mod fuse;
pub mod geometry;
pub mod import;
pub mod measure;
pub mod phantom;
pub mod pipeline;
pub mod preview;
pub mod progress;
pub mod range;
pub mod render;
pub mod rig;
pub mod schema;
pub mod skin;
pub mod solver;

pub use error::{Error, Result};
