//! The heap's points in the dense cloud: the ground held near the cameras' up, a wall the heap stands against
//! found and cut away with what lies behind it, and the heap cropped with a ring of ground.

use std::path::Path;

use heapscan_meshvol::{GroundOptions, HeapCrop, HeapCropOptions, Wall, WallOptions, crop_heap, find_wall};
use heapscan_pointcloud::nalgebra::{Point3, Vector3};
use heapscan_sfm::reconstruction::Reconstruction;

use super::camera_height::up_from_cameras;
use crate::{Error, Result};

/// Largest angle (degrees) between the ground's normal and up as the cameras say it: a slope of a few degrees
/// and a walk that rises a little stay well inside; a wall (90°) does not.
pub const MAX_GROUND_TILT_DEG: f64 = 30.0;

/// What [`heap_cloud`] found.
pub(super) struct HeapCloud {
    /// The points the heap is measured from (those not on or behind a wall).
    pub points: Vec<Point3<f64>>,
    /// Their indices in the dense cloud.
    pub kept: Vec<usize>,
    /// The heap and its ring of ground in `points`.
    pub crop: HeapCrop,
    /// The wall, when the heap stands against one.
    pub wall: Option<Wall>,
}

/// Finds the heap among the dense `cloud`'s points. The ground is fitted only among planes within
/// [`MAX_GROUND_TILT_DEG`] of the cameras' up when their centres span a plane; a wall standing on that ground
/// ([`find_wall`], its front towards the cameras) and every point on or behind it are left out, and the heap
/// cropped again from the rest.
///
/// # Errors
/// [`Error::NoHeap`] naming `images` when no ground or nothing on it is found.
pub(super) fn heap_cloud(cloud: &[Point3<f64>], rec: &Reconstruction, images: &Path) -> Result<HeapCloud> {
    let no_heap =
        |e: heapscan_meshvol::Error| Error::NoHeap { images: images.to_path_buf(), reason: e.to_string() };
    let centres: Vec<Point3<f64>> = rec.registered().iter().filter_map(|&i| rec.images[i].centre()).collect();
    let hint = rec.viewing_centre();
    let up = hint.and_then(|h| up_from_cameras(&centres, &h));
    let options = HeapCropOptions {
        ground: GroundOptions {
            up: up.map(Into::into),
            max_tilt_deg: MAX_GROUND_TILT_DEG,
            ..GroundOptions::default()
        },
        ..HeapCropOptions::default()
    };
    let crop = crop_heap(cloud, hint, &options).map_err(no_heap)?;
    let viewpoint = (!centres.is_empty()).then(|| {
        Point3::from(centres.iter().fold(Vector3::zeros(), |s, c| s + c.coords) / centres.len() as f64)
    });
    let wall = viewpoint
        .and_then(|v| find_wall(cloud, &crop.plane, &v, crop.inlier_distance, &WallOptions::default()));
    let Some(wall) = wall else {
        return Ok(HeapCloud { points: cloud.to_vec(), kept: (0..cloud.len()).collect(), crop, wall: None });
    };
    let kept: Vec<usize> = (0..cloud.len()).filter(|&i| !wall.hides(&cloud[i])).collect();
    let points: Vec<Point3<f64>> = kept.iter().map(|&i| cloud[i]).collect();
    let crop = crop_heap(&points, hint, &options).map_err(no_heap)?;
    Ok(HeapCloud { points, kept, crop, wall: Some(wall) })
}
