//! # heapscan-geodesic
//!
//! Few-shot instance segmentation of approximately convex items in depth images, after "Discriminative 3D
//! Shape Modeling for Few-Shot Instance Segmentation": from a few annotated depth images, an MLP learns whether
//! the depth profile along the straight image line between two pixels (a "geodesic", [`features`]) stays on one
//! item; at test time the tallest pickable point seeds an instance, endpoints around it are classified, and the
//! convex hull of the inside endpoints is the instance's mask ([`segment`]), one item after another.
//!
//! Conventions: depth in metres (NaN = invalid), pixel (u, v) = column, row; the pick radius is metric when the
//! training images came with intrinsics (then converted to pixels at each seed's depth), in pixels otherwise.
//! Models are safetensors files with their configuration in the header's metadata ([`model`]).
//!
//! ```
//! use heapscan_geodesic::features::{FeatureOptions, Normalisation, profile_into};
//! use heapscan_pointcloud::DepthImage;
//!
//! // A dome 0.1 m above a plane at 1 m: the chord profile across it bulges toward the camera.
//! let (w, h) = (41u32, 41u32);
//! let depth: Vec<f32> = (0..w * h)
//!     .map(|i| {
//!         let (u, v) = ((i % w) as f32 - 20.0, (i / w) as f32 - 20.0);
//!         1.0 - 0.1 * (1.0 - (u * u + v * v) / 400.0).max(0.0)
//!     })
//!     .collect();
//! let depth = DepthImage::from_metres(w, h, depth).unwrap();
//! let mut p = vec![0.0; 5];
//! let options = FeatureOptions { bins: 5, normalisation: Normalisation::Chord };
//! assert!(profile_into(&depth, [0.0, 20.0], [40.0, 20.0], &options, &mut p));
//! assert!(p[2] < -0.09 && p[0].abs() < 1e-6 && p[4].abs() < 1e-6);
//! ```

pub mod ablation;
pub mod baselines;
pub mod dataset;
pub mod eval;
pub mod features;
pub mod hull;
mod inference;
pub mod model;
mod opening;
pub mod overlay;
mod seeds;
pub mod segment;
pub mod star;
pub mod train;
#[cfg(feature = "opencv")]
pub mod watershed;

pub use dataset::{AnnotatedDepth, PairOptions};
pub use eval::{EvalReport, Method, evaluate};
pub use features::{FeatureOptions, Normalisation};
pub use model::{GeodesicNet, ModelConfig};
pub use segment::{EndpointSampler, Instance, MaskShape, SegmentOptions, Segmentation, segment};
pub use train::{EpochReport, TrainOptions, TrainReport, train};

use std::path::PathBuf;

/// Everything that can go wrong in `heapscan-geodesic`.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A data-model error (file reading, sizes).
    #[error(transparent)]
    PointCloud(#[from] heapscan_pointcloud::Error),
    /// An option out of its range.
    #[error("option {option}: {reason}")]
    InvalidOption {
        /// The option.
        option: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// Input an algorithm cannot work with.
    #[error("{what}: {reason}")]
    Input {
        /// The image or set.
        what: String,
        /// What is wrong.
        reason: String,
    },
    /// A model file that is not what it should be.
    #[error("{path}: {reason}")]
    ModelFile {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A tensor operation that failed.
    #[error("model: {0}")]
    Model(String),
}

impl From<candle_core::Error> for Error {
    fn from(e: candle_core::Error) -> Self {
        Error::Model(e.to_string())
    }
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
