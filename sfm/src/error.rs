//! The crate's error type.

use std::path::PathBuf;

/// What can go wrong in structure from motion.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A photo could not be decoded.
    #[error("{path}: not a readable image: {reason}")]
    Image {
        /// The photo.
        path: PathBuf,
        /// What the decoder said.
        reason: String,
    },
    /// A photo's EXIF block is present but malformed.
    #[error("{path}: EXIF: {reason}")]
    Exif {
        /// The photo.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// An option is out of its range.
    #[error("option {name}: {reason}")]
    Option {
        /// The option.
        name: &'static str,
        /// What is wrong with its value.
        reason: String,
    },
    /// OpenCV reported an error.
    #[error("OpenCV ({context}): {message}")]
    OpenCv {
        /// What we asked of it.
        context: &'static str,
        /// Its message.
        message: String,
    },
    /// The reconstruction could not be made; `advice` says what to try.
    #[error("reconstruction failed: {reason}; {advice}")]
    Reconstruction {
        /// Why.
        reason: String,
        /// What to try.
        advice: String,
    },
    /// An error from the shared data model (COLMAP model, PLY writer).
    #[error(transparent)]
    PointCloud(#[from] heapscan_pointcloud::Error),
}

/// The crate's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// An [`Error::Option`].
    pub fn option(name: &'static str, reason: impl Into<String>) -> Self {
        Self::Option { name, reason: reason.into() }
    }

    /// An [`Error::Reconstruction`].
    pub fn reconstruction(reason: impl Into<String>, advice: impl Into<String>) -> Self {
        Self::Reconstruction { reason: reason.into(), advice: advice.into() }
    }

    /// Wraps an OpenCV error with what was asked of it.
    pub fn opencv(context: &'static str) -> impl FnOnce(opencv::Error) -> Self {
        move |e| Self::OpenCv { context, message: e.message }
    }
}
