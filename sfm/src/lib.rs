//! Incremental structure from motion for a handful of phone photos (the garbage-heap paper, §5).
//!
//! Photos → cameras from EXIF ([`photo`]) → SIFT features ([`features`], OpenCV; affine-simulated views for
//! photos far apart, [`affine_simulation`]) → matches in capture order or
//! exhaustively ([`matching`]) → geometric verification ([`two_view`]) → tracks ([`tracks`]) → sub-pixel
//! agreement of each track's keypoints ([`refine`]) → incremental mapping ([`mapper`]: initial pair, registration by PnP, triangulation, our own [`bundle_adjustment`]) →
//! metric scale from GPS or a marker ([`scale`]) → COLMAP text model ([`reconstruction`]).
//!
//! Conventions: OpenCV camera frame (x right, y down, z forward), pixel centres at integer coordinates (the
//! COLMAP export adds 0.5), poses `cam_from_world` as COLMAP stores them, f64 throughout.
//!
//! ```
//! use heapscan_sfm::bundle_adjustment::{BundleConfig, BundleOptions, bundle_adjust};
//! use heapscan_sfm::synthetic::{SyntheticOptions, synthetic_problem};
//!
//! // Bundle adjustment (§5.3) of a synthetic ring of 6 cameras around 300 points, started half a degree and a
//! // few centimetres off the exact poses: it comes back to the observations to a thousandth of a pixel.
//! let options = SyntheticOptions { cameras: 6, points: 300, ..SyntheticOptions::default() };
//! let (mut start, _truth) = synthetic_problem(&options);
//! let config = BundleConfig::global(&start);
//! let summary = bundle_adjust(&mut start, &config, &BundleOptions::default())?;
//! assert!(summary.initial_rms_px > 1.0, "{}", summary.initial_rms_px);
//! assert!(summary.final_rms_px < 1e-3, "{}", summary.final_rms_px);
//! # Ok::<(), heapscan_sfm::Error>(())
//! ```

pub mod affine_simulation;
pub mod bundle_adjustment;
pub mod camera;
pub mod dense;
pub mod error;
pub mod evaluate;
pub mod features;
pub mod mapper;
pub mod marker;
pub mod matching;
pub mod photo;
pub mod pipeline;
mod quad_edges;
pub mod reconstruction;
pub mod refine;
pub mod registration;
pub mod report;
pub mod scale;
pub mod sheet;
pub mod synthetic;
pub mod tracks;
pub mod triangulation;
pub mod two_view;

pub use error::{Error, Result};
pub use pipeline::{
    HOLD_TABLE_FOCAL_BELOW, ScaleSource, SfmOptions, SfmResult, WeakCapture, read_photo_dir, reconstruct,
    write_model,
};
