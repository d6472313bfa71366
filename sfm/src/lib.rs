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
//! use heapscan_sfm::camera::Camera;
//! use nalgebra::Point3;
//! let camera = Camera::centred(1600, 1200, 1200.0);
//! let px = camera.project(&Point3::new(0.0, 0.0, 2.0)).unwrap();
//! assert_eq!((px.x, px.y), (799.5, 599.5));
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
pub mod reconstruction;
pub mod refine;
pub mod registration;
pub mod report;
pub mod scale;
pub mod synthetic;
pub mod tracks;
pub mod triangulation;
pub mod two_view;

pub use error::{Error, Result};
pub use pipeline::{
    HOLD_TABLE_FOCAL_BELOW, ScaleSource, SfmOptions, SfmResult, WeakCapture, read_photo_dir, reconstruct,
    write_model,
};
