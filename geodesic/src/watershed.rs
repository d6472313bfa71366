//! The paper's Watershed baseline on the depth image (OpenCV's marker-based watershed; the optional `opencv`
//! feature): items are the pixels standing above the workspace's plane (the bin floor, found by RANSAC as the
//! geodesic method finds it), markers are the peaks of their distance transform (one per item, as the usual
//! OpenCV / scikit-image recipe has it), and the flooding runs on the height image, so that regions meet at the
//! depth steps between touching items. Instances are returned tallest first.

use heapscan_pointcloud::{CameraIntrinsics, DepthImage, Mask};
use opencv::core::{Mat, Point, Scalar};
use opencv::prelude::*;

use crate::segment::{Instance, Segmentation, lowness};
use crate::{Error, Result};

/// Options of the watershed baseline.
#[derive(Debug, Clone, PartialEq)]
pub struct WatershedOptions {
    /// Pixels at least this far above the workspace plane are items (m; 0.008). Without intrinsics the plane is
    /// the deepest valid depth.
    pub min_height_m: f32,
    /// Markers are distance-transform peaks that are the largest within this radius (pixels; 6).
    pub peak_radius_px: i32,
    /// ... and at least this far from the items' outline (pixels; 3).
    pub min_peak_px: f32,
}

impl Default for WatershedOptions {
    fn default() -> Self {
        WatershedOptions { min_height_m: 0.008, peak_radius_px: 6, min_peak_px: 3.0 }
    }
}

/// Segments a depth image by marker-based watershed.
///
/// # Errors
/// No valid pixel, a workspace mask of another size, or an OpenCV failure.
pub fn watershed(
    depth: &DepthImage,
    intrinsics: Option<&CameraIntrinsics>,
    roi: Option<&Mask>,
    options: &WatershedOptions,
    max_instances: usize,
    seed: u64,
) -> Result<Segmentation> {
    let (w, h) = (depth.width(), depth.height());
    if depth.valid_count() == 0 {
        return Err(Error::Input { what: "depth".into(), reason: "no valid pixel".into() });
    }
    if let Some(r) = roi {
        r.check_size(w, h, "workspace mask")?;
    }
    let fail = |e: opencv::Error| Error::Input { what: "watershed".into(), reason: e.to_string() };
    let (rows, cols) = (h as i32, w as i32);
    let n = (w * h) as usize;
    let (low, above_plane) = lowness(depth, intrinsics, roi.map(Mask::to_bools).as_deref(), None, seed);
    // Height above the plane (or above the deepest pixel), NaN where invalid.
    let deepest = low.iter().copied().filter(|v| v.is_finite()).fold(f32::NEG_INFINITY, f32::max);
    let height: Vec<f32> = low.iter().map(|&l| if above_plane { -l } else { deepest - l }).collect();
    let in_roi = |i: usize| roi.is_none_or(|r| r.get(i as u32 % w, i as u32 / w));
    let item: Vec<u8> = (0..n)
        .map(|i| u8::from(in_roi(i) && height[i].is_finite() && height[i] >= options.min_height_m))
        .collect();

    // Distance to the items' outline, and its peaks.
    let item_mat =
        Mat::new_rows_cols_with_data(rows, cols, &item).map_err(fail)?.try_clone().map_err(fail)?;
    let mut dist = Mat::default();
    opencv::imgproc::distance_transform(
        &item_mat,
        &mut dist,
        opencv::imgproc::DIST_L2,
        5,
        opencv::core::CV_32F,
    )
    .map_err(fail)?;
    let r = options.peak_radius_px.max(1);
    let kernel = opencv::imgproc::get_structuring_element(
        opencv::imgproc::MORPH_ELLIPSE,
        opencv::core::Size::new(2 * r + 1, 2 * r + 1),
        Point::new(-1, -1),
    )
    .map_err(fail)?;
    let mut dilated = Mat::default();
    opencv::imgproc::dilate(
        &dist,
        &mut dilated,
        &kernel,
        Point::new(-1, -1),
        1,
        opencv::core::BORDER_CONSTANT,
        Scalar::all(0.0),
    )
    .map_err(fail)?;
    let dv: &[f32] = dist.data_typed().map_err(fail)?;
    let mv: &[f32] = dilated.data_typed().map_err(fail)?;
    let peaks: Vec<u8> = (0..n).map(|i| u8::from(dv[i] >= options.min_peak_px && dv[i] >= mv[i])).collect();
    let peaks_mat =
        Mat::new_rows_cols_with_data(rows, cols, &peaks).map_err(fail)?.try_clone().map_err(fail)?;
    let mut markers = Mat::default();
    let count = opencv::imgproc::connected_components(&peaks_mat, &mut markers, 8, opencv::core::CV_32S)
        .map_err(fail)?;
    // Markers 1..count−1 are items; the sure background (not an item) gets `count`; the rest is flooded.
    let background = count;
    {
        let m: &mut [i32] = markers.data_typed_mut().map_err(fail)?;
        for (i, v) in m.iter_mut().enumerate() {
            if item[i] == 0 {
                *v = background;
            }
        }
    }
    // The image flooded: height scaled to 8 bits, in three channels as OpenCV's watershed wants.
    let top = height.iter().copied().filter(|v| v.is_finite()).fold(0.0f32, f32::max).max(1e-6);
    let grey: Vec<u8> = height
        .iter()
        .map(|&v| if v.is_finite() { (v.max(0.0) / top * 255.0).round().clamp(0.0, 255.0) as u8 } else { 0 })
        .collect();
    let grey_mat =
        Mat::new_rows_cols_with_data(rows, cols, &grey).map_err(fail)?.try_clone().map_err(fail)?;
    let mut colour = Mat::default();
    opencv::imgproc::cvt_color_def(&grey_mat, &mut colour, opencv::imgproc::COLOR_GRAY2BGR).map_err(fail)?;
    opencv::imgproc::watershed(&colour, &mut markers).map_err(fail)?;
    let flooded: &[i32] = markers.data_typed().map_err(fail)?;

    // Regions, tallest first.
    let regions = (count - 1).max(0) as usize;
    let mut top_px: Vec<Option<usize>> = vec![None; regions];
    let mut area = vec![0usize; regions];
    for i in 0..n {
        let m = flooded[i];
        if m >= 1 && m < background && item[i] == 1 {
            let k = (m - 1) as usize;
            area[k] += 1;
            if top_px[k].is_none_or(|t| height[i] > height[t]) {
                top_px[k] = Some(i);
            }
        }
    }
    let mut order: Vec<usize> = (0..regions).filter(|&k| top_px[k].is_some()).collect();
    order.sort_by(|&a, &b| {
        let ha = top_px[a].map_or(f32::NEG_INFINITY, |t| height[t]);
        let hb = top_px[b].map_or(f32::NEG_INFINITY, |t| height[t]);
        hb.total_cmp(&ha)
    });
    order.truncate(max_instances);
    let mut labels = vec![0u16; n];
    let mut instances = Vec::with_capacity(order.len());
    let d = depth.as_slice();
    for (rank, &k) in order.iter().enumerate() {
        let id = rank as u16 + 1;
        for i in 0..n {
            if flooded[i] == k as i32 + 1 && item[i] == 1 {
                labels[i] = id;
            }
        }
        let t = top_px[k].unwrap_or(0);
        instances.push(Instance {
            id,
            seed: [t as u32 % w, t as u32 / w],
            seed_depth_m: d[t],
            radius_px: 0.0,
            area_px: area[k],
            score: 1.0,
            pick_point_cam: intrinsics.map(|k| {
                let p = k.unproject(f64::from(t as u32 % w), f64::from(t as u32 / w), f64::from(d[t]));
                [p.x, p.y, p.z]
            }),
            hull: Vec::new(),
            endpoints: Vec::new(),
        });
    }
    Ok(Segmentation { labels, instances, width: w, height: h })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_touching_domes_on_a_floor_become_two_items() {
        // Orthographic view (no intrinsics): a floor at 1 m and two domes of radius 20 px that touch at x = 60.
        let (w, h) = (120u32, 60u32);
        let centres = [(40.0f32, 30.0f32), (80.0, 30.0)];
        let mut depth = vec![1.0f32; (w * h) as usize];
        let mut truth = vec![0usize; (w * h) as usize];
        for y in 0..h {
            for x in 0..w {
                for (k, (cx, cy)) in centres.iter().enumerate() {
                    let r2 = (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2);
                    if r2 < 400.0 {
                        let i = (y * w + x) as usize;
                        depth[i] = 1.0 - 0.03 * (1.0 - r2 / 400.0).sqrt();
                        truth[i] = k + 1;
                    }
                }
            }
        }
        let depth = DepthImage::from_metres(w, h, depth).unwrap();
        let seg = watershed(&depth, None, None, &WatershedOptions::default(), 5, 1).unwrap();
        assert_eq!(seg.instances.len(), 2, "{:?}", seg.instances);
        for inst in &seg.instances {
            // The seed is a dome's top; the region is that dome (IoU with its true disc).
            let i = (inst.seed[1] * w + inst.seed[0]) as usize;
            let k = truth[i];
            assert!(k > 0, "seed on the floor");
            let (mut both, mut either) = (0, 0);
            for (j, &t) in truth.iter().enumerate() {
                let ours = seg.labels[j] == inst.id;
                both += usize::from(ours && t == k);
                either += usize::from(ours || t == k);
            }
            let iou = both as f64 / either as f64;
            assert!(iou > 0.8, "dome {k}: IoU {iou}");
        }
    }
}
