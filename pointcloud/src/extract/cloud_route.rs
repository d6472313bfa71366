//! The registered-cloud route: a mask applied to an organized cloud registered to the image, and the paper's
//! fallback for a cloud that is not: keep the points whose projection falls inside the mask's largest contour.

use nalgebra::Isometry3;

use crate::camera::CameraIntrinsics;
use crate::cloud::PointCloud;
use crate::error::{Error, Result};
use crate::extract::contour::largest_contour;
use crate::extract::frame::{FrameExtraction, InstanceCloud, gather_classes};
use crate::extract::masks::InstanceMask;
use crate::extract::summary::summarize;
use crate::mask::Mask;

/// The finite points of an organized cloud (one point per pixel, row-major, registered to the mask's image)
/// under the mask, with their attributes.
///
/// # Errors
/// [`Error::Inconsistent`] when the cloud is not organized or its size differs from the mask's.
pub fn extract_from_organized(cloud: &PointCloud, mask: &Mask) -> Result<PointCloud> {
    cloud.validate()?;
    let Some((w, h)) = cloud.organized else {
        return Err(Error::inconsistent(
            "cloud",
            "the registered-cloud route needs an organized (width x height) cloud",
        ));
    };
    mask.check_size(w, h, "mask")?;
    let keep: Vec<usize> = mask
        .pixels()
        .map(|(u, v)| (v * w + u) as usize)
        .filter(|&i| cloud.positions[i].coords.iter().all(|c| c.is_finite()))
        .collect();
    Ok(cloud.select(&keep))
}

/// The points of an unregistered cloud that project (through `cam_from_cloud` and the intrinsics) inside the
/// mask's largest closed contour; an empty cloud for an empty mask.
///
/// # Errors
/// [`Error::Inconsistent`] when the mask's size differs from the intrinsics'.
pub fn extract_through_contour(
    cloud: &PointCloud,
    mask: &Mask,
    intrinsics: &CameraIntrinsics,
    cam_from_cloud: &Isometry3<f32>,
) -> Result<PointCloud> {
    cloud.validate()?;
    mask.check_size(intrinsics.width, intrinsics.height, "mask")?;
    let Some(polygon) = largest_contour(mask) else { return Ok(PointCloud::default()) };
    let keep: Vec<usize> = (0..cloud.len())
        .filter(|&i| {
            let p = cam_from_cloud * cloud.positions[i];
            p.coords.iter().all(|c| c.is_finite())
                && intrinsics.project(&p.coords.cast::<f64>()).is_some_and(|px| polygon.contains(px.x, px.y))
        })
        .collect();
    Ok(cloud.select(&keep))
}

/// Runs the registered-cloud route on one frame: with `cam_from_cloud = None` the cloud must be organized and
/// registered to the masks; otherwise each mask's largest contour selects the points (the paper's fallback).
/// Summaries are in the cloud's frame. Points are labelled with their instance id.
///
/// # Errors
/// As [`extract_from_organized`] and [`extract_through_contour`].
pub fn extract_cloud_frame(
    cloud: &PointCloud,
    masks: &[InstanceMask],
    intrinsics: &CameraIntrinsics,
    cam_from_cloud: Option<&Isometry3<f32>>,
    normal_neighbours: usize,
) -> Result<FrameExtraction> {
    let mut instances = Vec::with_capacity(masks.len());
    let mut warnings = Vec::new();
    for m in masks {
        let mut selected = match cam_from_cloud {
            None => extract_from_organized(cloud, &m.mask)?,
            Some(t) => extract_through_contour(cloud, &m.mask, intrinsics, t)?,
        };
        selected.labels = Some(vec![m.id; selected.len()]);
        let summary = summarize(&selected.positions, normal_neighbours);
        if summary.is_none() {
            warnings
                .push(format!("instance {} ({}): no point under the mask, empty cloud", m.id, m.class_name));
        }
        instances.push(InstanceCloud {
            id: m.id,
            class_id: m.class_id,
            class_name: m.class_name.clone(),
            score: m.score,
            mask_pixels: m.mask.count(),
            pixels: Vec::new(),
            cloud: selected,
            summary,
        });
    }
    let classes = gather_classes(&instances, None);
    Ok(FrameExtraction { instances, classes, warnings })
}
