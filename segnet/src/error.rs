//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong in `heapscan-segnet`.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A data-model error (image or mask files, sizes).
    #[error(transparent)]
    PointCloud(#[from] heapscan_pointcloud::Error),
    /// A tensor operation failed (shapes that do not fit, usually a checkpoint of another width).
    #[error("tensor operation: {0}")]
    Tensor(#[from] candle_core::Error),
    /// A checkpoint file that cannot be read at all.
    #[error("{path}: {reason}")]
    Checkpoint {
        /// The checkpoint file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A checkpoint whose keys do not form a supported detector.
    #[error("{path}: not a supported detector checkpoint ({layout}): {reason}{}{}",
        if missing.is_empty() { String::new() } else { format!("; missing keys: {}", missing.join(", ")) },
        if unexpected.is_empty() { String::new() } else { format!("; unexpected keys: {}", unexpected.join(", ")) })]
    KeyMismatch {
        /// The checkpoint file.
        path: PathBuf,
        /// The key layout that was recognised (or "unknown").
        layout: String,
        /// A short summary.
        reason: String,
        /// Keys the architecture needs that the file lacks (at most the first 20).
        missing: Vec<String>,
        /// Keys in the file that the architecture does not use (at most the first 20).
        unexpected: Vec<String>,
    },
    /// A weight of the wrong shape.
    #[error("weight {name}: expected shape {expected:?}, found {found:?}")]
    WeightShape {
        /// The weight's key (in the checkpoint's own layout).
        name: String,
        /// The shape the architecture needs.
        expected: Vec<usize>,
        /// The shape in the file.
        found: Vec<usize>,
    },
    /// An input image the detector cannot take.
    #[error("image {what}: {reason}")]
    InvalidImage {
        /// Which image (file name or "input").
        what: String,
        /// What is wrong with it.
        reason: String,
    },
    /// An option out of its range.
    #[error("option {option}: {reason}")]
    InvalidOption {
        /// The option's name.
        option: &'static str,
        /// Why the value is refused.
        reason: String,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
}

/// Result with the crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
