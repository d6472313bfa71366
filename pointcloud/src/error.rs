//! The crate's error type.

use std::path::{Path, PathBuf};

/// Everything that can go wrong in `heapscan-pointcloud`.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The operating system refused to read or write a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// A file's content is not what its format says it must be.
    #[error("{path}: {reason}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// What is wrong, in words.
        reason: String,
    },
    /// A value handed to a function contradicts another one (sizes that differ, a field out of range).
    #[error("{what}: {reason}")]
    Inconsistent {
        /// The value at fault.
        what: String,
        /// What is wrong, in words.
        reason: String,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// A [`Error::Malformed`] for `path`.
    pub fn malformed(path: &Path, reason: impl Into<String>) -> Self {
        Error::Malformed { path: path.to_path_buf(), reason: reason.into() }
    }

    /// A [`Error::Io`] for `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Error::Io { path: path.to_path_buf(), source }
    }

    /// A [`Error::Inconsistent`] about `what`.
    pub fn inconsistent(what: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::Inconsistent { what: what.into(), reason: reason.into() }
    }
}
