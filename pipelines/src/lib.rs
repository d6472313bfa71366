//! # heapscan-pipelines
//!
//! heapscan's end-to-end pipelines as library calls, each with an options struct, a typed serialisable report
//! and a typed [`Error`] a caller can match; the `heapscan` binary only fills the options from its arguments and
//! prints the reports.
//!
//! - [`volume`]: photos of a garbage heap → its metric volume with a 95 % interval (the third paper's system):
//!   structure from motion with a marker or GPS scale, dense stereo, the heap cropped above a fitted ground, its
//!   unseen side completed, a surface, advice on what photo to add, a one-page sheet.
//! - [`batch`]: many heaps from a manifest, resumable, in an SQLite database and a CSV export.
//! - [`store`]: the heap database that the batch and the service share (SQLite or PostgreSQL, one schema), the
//!   service's durable job queue on it, CSV and GeoJSON exports.
//! - [`detect`]: a (Cascade) Mask R-CNN over images or a COCO data set → COCO results and overlays.
//! - [`extract`]: the food paper's frame loop, detect → masks → per-class clouds with grasp data, PLY and MCAP.
//! - [`clouds`]: instance masks (label images, COCO) → per-class clouds, without a detector.
//! - [`scenes`]: annotated depth scenes for the few-shot segmentation of the first paper.
//! - [`demo`]: every stage and pipeline on scenes made by `heapscan-fixtures`, against their exact truth.
//!
//! The policies that span stages live here: the focal length is held with few photos whose EXIF gives it
//! through the sensor table ([`heapscan_sfm::HOLD_TABLE_FOCAL_BELOW`]); a marker's scale wins over GPS's; a
//! capture in which fewer than half the photos register is refused with what to retake.
//!
//! ```no_run
//! use heapscan_pipelines::progress::Silent;
//! use heapscan_pipelines::volume::{VolumeOptions, measure_heap};
//!
//! let options = VolumeOptions { marker_size_m: Some(0.25), ..VolumeOptions::default() };
//! let m = measure_heap("dump-17/photos".as_ref(), &options, &Silent)?;
//! let i = m.report.uncertainty.interval_m3;
//! println!("{:.2} m³ (95 %: {:.2}–{:.2})", m.report.volume_m3, i.low, i.high);
//! m.write("dump-17/out".as_ref())?;
//! # Ok::<(), heapscan_pipelines::Error>(())
//! ```

pub mod batch;
pub mod clouds;
pub mod demo;
pub mod detect;
mod error;
pub mod extract;
pub mod fixtures;
pub mod live;
pub mod outputs;
pub mod picking;
pub mod progress;
pub mod scenes;
pub mod store;
pub mod volume;

pub use error::{Error, Result};
