//! Masks → point clouds (the second paper, §2.4–2.6): each instance mask cuts the registered depth frame (or a
//! registered organized cloud, or an unregistered cloud through the mask's contour) into a coloured cloud, with
//! what a grasp planner needs; instances of a class are gathered into one cloud per class.
//!
//! The depth route back-projects only masked pixels: z = depth, x = z·(u − cx)/fx, y = z·(v − cy)/fy, after
//! undistorting the pixel when the intrinsics carry distortion. Invalid depth never becomes a point.

mod backproject;
mod cleanup;
mod cloud_route;
mod contour;
mod frame;
mod masks;
mod summary;

pub use backproject::Backprojector;
pub use cleanup::{erode, reject_flying_pixels};
pub use cloud_route::{extract_cloud_frame, extract_from_organized, extract_through_contour};
pub use contour::{Polygon, largest_contour};
pub use frame::{
    CLASS_PALETTE, ClassCloud, ExtractOptions, FrameExtraction, InstanceCloud, InstanceReport, class_colour,
    extract_depth_frame, gather_classes,
};
pub use masks::{InstanceMask, masks_from_coco, masks_from_labels};
pub use summary::{InstanceSummary, OrientedBox, summarize};
