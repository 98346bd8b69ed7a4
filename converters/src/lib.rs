//! Neutral geometry types and their file formats.
//!
//! This crate knows nothing about feet, rigs or archives: it moves point clouds,
//! triangle meshes, polylines and image grids in and out of common files.
//! One module per format, each with its reader and writer side by side (as in meshio):
//!
//! | module        | format                         | read | write |
//! |---------------|--------------------------------|------|-------|
//! | [`ply`]       | PLY (ASCII, binary LE/BE)      | yes  | yes   |
//! | [`obj`]       | Wavefront OBJ                  | yes  | yes   |
//! | [`stl`]       | STL (binary, ASCII read)       | yes  | yes   |
//! | [`vtk_legacy`]| legacy VTK (`.vtk`, binary)    | —    | yes   |
//! | [`vtk_xml`]   | VTK XML (`.vtp`, `.vtu`, `.vti`)| —   | yes   |
//! | [`vtkhdf`]    | VTKHDF (ImageData, PolyData, UnstructuredGrid) | — | yes |

pub mod h5chunks;
pub mod obj;
pub mod ply;
pub mod stl;
mod types;
pub mod vtk_legacy;
pub mod vtk_xml;
pub mod vtkhdf;

pub use types::*;

use std::path::{Path, PathBuf};

/// Errors from reading or writing a file; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {msg}")]
    Format { path: PathBuf, msg: String },
    #[error("{path}: HDF5: {msg}")]
    Hdf5 { path: PathBuf, msg: String },
    #[error("invalid data: {0}")]
    Invalid(String),
}

pub type Result<T> = std::result::Result<T, Error>;

pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

pub(crate) fn format_err(path: &Path, msg: impl Into<String>) -> Error {
    Error::Format {
        path: path.to_path_buf(),
        msg: msg.into(),
    }
}
