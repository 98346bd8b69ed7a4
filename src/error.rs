//! The one error type of the library. Every variant names what it is about (file,
//! dataset, parameter) so the CLI can print a single clear line.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Input that is not what was expected (file content, shapes, values).
    #[error("{path}: {msg}")]
    BadInput { path: PathBuf, msg: String },
    /// A problem with one dataset or group of an archive.
    #[error("{file}: {object}: {msg}")]
    Archive {
        file: PathBuf,
        object: String,
        msg: String,
    },
    /// A file of the archive whose bytes are not the ones it recorded (a sidecar).
    #[error("{file}: {object}: {msg}")]
    Tampered {
        file: PathBuf,
        object: String,
        msg: String,
    },
    /// A stage run before its inputs exist.
    #[error("{file}: {msg}")]
    MissingInput { file: PathBuf, msg: String },
    /// A stage asked to read what was made from data that changed since.
    #[error("{file}: {msg}")]
    Stale { file: PathBuf, msg: String },
    /// Another process holds the archive's writer lock (and waiting was turned off).
    #[error("{file}: {msg}")]
    Locked { file: PathBuf, msg: String },
    /// A stage that could not do its work on the inputs it was given (the data's fault,
    /// not the parameters').
    #[error("{file}: {stage}: {msg}")]
    Failed {
        file: PathBuf,
        stage: &'static str,
        msg: String,
    },
    /// A bad parameter or option.
    #[error("{0}")]
    Param(String),
    /// A file-format error from the converters crate.
    #[error(transparent)]
    Convert(#[from] converters::Error),
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub fn bad_input(path: impl Into<PathBuf>, msg: impl Into<String>) -> Self {
        Error::BadInput {
            path: path.into(),
            msg: msg.into(),
        }
    }
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Error {
        let path = path.into();
        move |source| Error::Io { path, source }
    }
}
