//! # heapscan-segnet
//!
//! Instance segmentation for the second paper ("Real-time instance segmentation and point cloud extraction for
//! Japanese food"): Mask R-CNN and Cascade Mask R-CNN (ResNet + FPN) in candle, loading the checkpoints people
//! train in PyTorch — torchvision's `maskrcnn_resnet50_fpn` and mmdetection's (cascade) Mask R-CNN key layouts,
//! from `.pth` or safetensors — and reproducing each framework's test-time answers: the same anchors, box coding,
//! RoIAlign ([`roi_align`]), NMS ([`nms`]), level mapping, cascade score averaging and mask paste-back
//! ([`conventions`] lists where the two frameworks differ). Training of a compact cascade of the same architecture
//! on COCO data ([`training`]), on the same fast ops with their backward passes. Also the garbage paper's heap
//! finders ([`heap_region`]: edge density, a sliding-window MLP, a box-regression CNN, the cascade on `heap`).
//!
//! Conventions: boxes `[x1, y1, x2, y2]` in pixels of the original image, widths without `+1`; images RGB; class
//! indices 0-based over the foreground classes. f32 throughout.
//!
//! ```
//! use heapscan_segnet::nms::nms;
//! use heapscan_segnet::roi_align::{FeatureMap, RoiAlignOptions, roi_align};
//!
//! // Two boxes overlapping with IoU 0.81: NMS at 0.5 keeps the better one.
//! assert_eq!(nms(&[[0.0, 0.0, 10.0, 10.0], [1.0, 1.0, 10.0, 10.0]], &[0.9, 0.95], 0.5), vec![1]);
//!
//! // RoIAlign of a linear ramp f(y, x) = x: one 1×1 bin over x 1..3 samples its centre, 2.
//! let ramp: Vec<f32> = (0..16).map(|i| (i % 4) as f32).collect();
//! let map = FeatureMap { data: &ramp, channels: 1, height: 4, width: 4 };
//! let options = RoiAlignOptions { output_size: (1, 1), ..Default::default() };
//! assert_eq!(roi_align(map, &[[1.0, 1.0, 3.0, 3.0]], &options), vec![2.0]);
//! ```

pub mod anchors;
pub mod boxes;
pub mod checkpoint;
pub mod coco_results;
pub mod conventions;
pub mod detector;
mod error;
pub mod feature_maps;
pub mod heap_region;
pub mod model;
pub mod nms;
pub mod overlay;
pub mod paste;
pub mod proposals;
pub mod pth_guard;
pub mod resize;
pub mod roi_align;
pub mod training;

pub use checkpoint::{Layout, Weights};
pub use detector::{Detection, Detector, DetectorOptions, Trace};
pub use error::{Error, Result};
pub use feature_maps::FeatureMaps;
pub use paste::{PasteMode, SoftMask};
