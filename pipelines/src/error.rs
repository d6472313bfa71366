//! The pipelines' error: what went wrong in words a caller can match on, and the stage crates' errors.

use std::path::PathBuf;

/// Everything that can stop a pipeline.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Too few photos registered to measure anything: the capture must be retaken.
    #[error("{images}: {capture}")]
    WeakCapture {
        /// The photo folder.
        images: PathBuf,
        /// Which photos registered and which did not; its `advice()` says what to retake.
        capture: heapscan_sfm::WeakCapture,
    },
    /// The dense cloud holds nothing that stands above a ground plane.
    #[error("{images}: no heap found in the dense cloud: {reason}")]
    NoHeap {
        /// The photo folder.
        images: PathBuf,
        /// What the heap finder saw.
        reason: String,
    },
    /// A metric volume was asked for, and neither a marker nor GPS gave a scale.
    #[error("{images}: no metric scale: {advice}")]
    NoMetricScale {
        /// The photo folder.
        images: PathBuf,
        /// What would give one.
        advice: String,
    },
    /// An input file or folder that cannot be used.
    #[error("{path}: {fault}")]
    BadInput {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong with it.
        fault: String,
    },
    /// An option out of its range, found before any work starts.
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
        /// What the operating system said.
        source: std::io::Error,
    },
    /// The heap database.
    #[error("database {location}: {source}")]
    Database {
        /// The database's file or URL (without its password).
        location: String,
        /// What the database said.
        source: sqlx::Error,
    },
    /// The data model (`heapscan-pointcloud`).
    #[error(transparent)]
    PointCloud(Box<heapscan_pointcloud::Error>),
    /// Structure from motion and dense stereo (`heapscan-sfm`).
    #[error(transparent)]
    Sfm(Box<heapscan_sfm::Error>),
    /// Surfaces and volumes (`heapscan-meshvol`).
    #[error(transparent)]
    Meshvol(Box<heapscan_meshvol::Error>),
    /// Detection, training and heap finding (`heapscan-segnet`).
    #[error(transparent)]
    Segnet(Box<heapscan_segnet::Error>),
    /// Few-shot depth segmentation (`heapscan-geodesic`).
    #[error(transparent)]
    Geodesic(Box<heapscan_geodesic::Error>),
    /// Synthetic scenes (`heapscan-fixtures`).
    #[error(transparent)]
    Fixtures(Box<heapscan_fixtures::Error>),
}

/// The stage crates' errors, boxed: some are large, and a pipeline's `Result` travels far.
macro_rules! from_stage {
    ($($variant:ident($error:ty)),* $(,)?) => {$(
        impl From<$error> for Error {
            fn from(e: $error) -> Self {
                Error::$variant(Box::new(e))
            }
        }
    )*};
}

from_stage!(
    PointCloud(heapscan_pointcloud::Error),
    Sfm(heapscan_sfm::Error),
    Meshvol(heapscan_meshvol::Error),
    Segnet(heapscan_segnet::Error),
    Geodesic(heapscan_geodesic::Error),
    Fixtures(heapscan_fixtures::Error),
);

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An [`Error::BadInput`] about `path`.
    pub fn bad_input(path: impl Into<PathBuf>, fault: impl Into<String>) -> Self {
        Error::BadInput { path: path.into(), fault: fault.into() }
    }

    /// An [`Error::InvalidOption`].
    pub fn option(option: &'static str, reason: impl Into<String>) -> Self {
        Error::InvalidOption { option, reason: reason.into() }
    }

    /// An [`Error::Io`] about `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }
}
