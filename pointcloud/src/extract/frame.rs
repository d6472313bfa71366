//! One frame through the depth route: every instance mask to a cloud and a summary, then one cloud per class.

use std::collections::BTreeMap;

use nalgebra::Point3;
use rayon::prelude::*;
use serde::Serialize;

use crate::cloud::PointCloud;
use crate::color::ColorImage;
use crate::depth::DepthImage;
use crate::error::{Error, Result};
use crate::extract::backproject::Backprojector;
use crate::extract::cleanup::{erode, reject_flying_pixels};
use crate::extract::masks::InstanceMask;
use crate::extract::summary::{InstanceSummary, summarize};
use crate::ops::outliers::{OutlierOptions, statistical_outlier_indices};

/// Fixed colours per class (class id 1 takes the first), for `colour_by_class`.
pub const CLASS_PALETTE: [[u8; 3]; 10] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
    [23, 190, 207],
];

/// Options of the depth route.
#[derive(Debug, Clone, Copy)]
pub struct ExtractOptions {
    /// Erode each mask by this many pixels first (drops the mixed pixels along its edge).
    pub erode_px: u32,
    /// Reject pixels whose depth jumps from a 4-neighbour's by more than this (m); `None` keeps them.
    pub flying_jump_m: Option<f32>,
    /// Relative part of the flying-pixel threshold: `max(flying_jump_m, flying_relative · depth)`.
    pub flying_relative: f32,
    /// Statistical outlier removal per instance; `None` to skip.
    pub outliers: Option<OutlierOptions>,
    /// Organized output (one point per pixel, NaN elsewhere, `is_dense = false`) instead of dense.
    pub organized: bool,
    /// Colour points by class (fixed palette) instead of the RGB frame.
    pub colour_by_class: bool,
    /// Points nearest the centroid used for the surface normal.
    pub normal_neighbours: usize,
}

impl Default for ExtractOptions {
    fn default() -> Self {
        Self {
            erode_px: 0,
            flying_jump_m: None,
            flying_relative: 0.0,
            outliers: None,
            organized: false,
            colour_by_class: false,
            normal_neighbours: 30,
        }
    }
}

/// One instance's cloud (camera frame) and summary.
#[derive(Debug, Clone)]
pub struct InstanceCloud {
    /// Instance id.
    pub id: u32,
    /// Class id.
    pub class_id: u32,
    /// Class name.
    pub class_name: String,
    /// Detector score, if any.
    pub score: Option<f32>,
    /// Pixels in the mask as given.
    pub mask_pixels: usize,
    /// Pixel index (v·width + u) of each point (depth route; empty for the cloud route).
    pub pixels: Vec<u32>,
    /// The points, coloured, labelled with the instance id; organized when asked for.
    pub cloud: PointCloud,
    /// Grasp summary; `None` when no point survived.
    pub summary: Option<InstanceSummary>,
}

/// The cloud of one class: its instances' points together, labelled by instance id.
#[derive(Debug, Clone)]
pub struct ClassCloud {
    /// Class id.
    pub class_id: u32,
    /// Class name.
    pub class_name: String,
    /// The points.
    pub cloud: PointCloud,
}

/// A frame's extraction.
#[derive(Debug, Clone)]
pub struct FrameExtraction {
    /// Per instance, in mask order.
    pub instances: Vec<InstanceCloud>,
    /// Per class, ascending class id.
    pub classes: Vec<ClassCloud>,
    /// Non-fatal findings (empty masks, masks without valid depth).
    pub warnings: Vec<String>,
}

/// Per-frame JSON summary of one instance.
#[derive(Debug, Clone, Serialize)]
pub struct InstanceReport<'a> {
    /// Instance id.
    pub id: u32,
    /// Class id.
    pub class_id: u32,
    /// Class name.
    pub class: &'a str,
    /// Detector score.
    pub score: Option<f32>,
    /// Mask pixels.
    pub mask_pixels: usize,
    /// Summary.
    pub summary: Option<InstanceSummary>,
}

impl InstanceCloud {
    /// The JSON-ready report of this instance.
    pub fn report(&self) -> InstanceReport<'_> {
        InstanceReport {
            id: self.id,
            class_id: self.class_id,
            class: &self.class_name,
            score: self.score,
            mask_pixels: self.mask_pixels,
            summary: self.summary,
        }
    }
}

/// The palette colour of a class id (1-based; 0 is taken as 1).
pub fn class_colour(class_id: u32) -> [u8; 3] {
    CLASS_PALETTE[(class_id.max(1) as usize - 1) % CLASS_PALETTE.len()]
}

/// Runs the depth route on one frame.
///
/// # Errors
/// [`Error::Inconsistent`] when the depth, a mask or the colour image differs in size from the intrinsics.
pub fn extract_depth_frame(
    depth: &DepthImage,
    backprojector: &Backprojector,
    color: Option<&ColorImage>,
    masks: &[InstanceMask],
    options: &ExtractOptions,
) -> Result<FrameExtraction> {
    let k = backprojector.intrinsics();
    k.check_image_size(depth.width(), depth.height(), "depth")?;
    if let Some(c) = color {
        k.check_image_size(c.width(), c.height(), "colour")?;
    }
    for m in masks {
        m.mask.check_size(k.width, k.height, &format!("mask of instance {}", m.id))?;
    }
    let (w, h) = (k.width, k.height);
    let results: Vec<Result<(InstanceCloud, Option<String>)>> = masks
        .par_iter()
        .map(|m| {
            let mut mask = erode(&m.mask, options.erode_px);
            if let Some(jump) = options.flying_jump_m {
                mask = reject_flying_pixels(&mask, depth, jump, options.flying_relative);
            }
            let mut pixels = Vec::with_capacity(mask.count());
            let mut points = Vec::with_capacity(mask.count());
            for (u, v) in mask.pixels() {
                if let Some(d) = depth.get(u, v) {
                    pixels.push(v * w + u);
                    points.push(backprojector.point(u, v, d));
                }
            }
            if let Some(o) = &options.outliers {
                let keep = statistical_outlier_indices(&points, o)?;
                pixels = keep.iter().map(|&i| pixels[i]).collect();
                points = keep.iter().map(|&i| points[i]).collect();
            }
            let summary = summarize(&points, options.normal_neighbours);
            let colours: Vec<[u8; 3]> = pixels
                .iter()
                .map(|&p| match (color, options.colour_by_class) {
                    (Some(c), false) => c.as_slice()[p as usize],
                    _ => class_colour(m.class_id),
                })
                .collect();
            let cloud = if options.organized {
                let nan = Point3::new(f32::NAN, f32::NAN, f32::NAN);
                let n = w as usize * h as usize;
                let mut cloud = PointCloud {
                    positions: vec![nan; n],
                    colors: Some(vec![[0; 3]; n]),
                    labels: Some(vec![0; n]),
                    organized: Some((w, h)),
                    ..PointCloud::default()
                };
                for ((&p, q), c) in pixels.iter().zip(&points).zip(&colours) {
                    cloud.positions[p as usize] = *q;
                    if let Some(cs) = &mut cloud.colors {
                        cs[p as usize] = *c;
                    }
                    if let Some(ls) = &mut cloud.labels {
                        ls[p as usize] = m.id;
                    }
                }
                cloud
            } else {
                PointCloud {
                    labels: Some(vec![m.id; points.len()]),
                    colors: Some(colours),
                    positions: points,
                    ..PointCloud::default()
                }
            };
            let warning = if m.mask.count() == 0 {
                Some(format!("instance {} ({}): empty mask, empty cloud", m.id, m.class_name))
            } else if summary.is_none() {
                Some(format!(
                    "instance {} ({}): no valid depth under the mask, empty cloud",
                    m.id, m.class_name
                ))
            } else {
                None
            };
            let instance = InstanceCloud {
                id: m.id,
                class_id: m.class_id,
                class_name: m.class_name.clone(),
                score: m.score,
                mask_pixels: m.mask.count(),
                pixels,
                cloud,
                summary,
            };
            Ok((instance, warning))
        })
        .collect();
    let mut instances = Vec::with_capacity(results.len());
    let mut warnings = Vec::new();
    for r in results {
        let (inst, warn) = r?;
        instances.push(inst);
        warnings.extend(warn);
    }
    let classes = gather_classes(&instances, options.organized.then_some((w, h)));
    Ok(FrameExtraction { instances, classes, warnings })
}

/// One cloud per class from instance clouds; organized clouds are merged pixel by pixel.
pub fn gather_classes(instances: &[InstanceCloud], organized: Option<(u32, u32)>) -> Vec<ClassCloud> {
    let mut by_class: BTreeMap<u32, (String, Vec<&InstanceCloud>)> = BTreeMap::new();
    for inst in instances {
        by_class.entry(inst.class_id).or_insert_with(|| (inst.class_name.clone(), Vec::new())).1.push(inst);
    }
    by_class
        .into_iter()
        .map(|(class_id, (class_name, members))| {
            let cloud = match organized {
                Some((w, h)) => {
                    let n = w as usize * h as usize;
                    let mut cloud = PointCloud {
                        positions: vec![Point3::new(f32::NAN, f32::NAN, f32::NAN); n],
                        colors: Some(vec![[0; 3]; n]),
                        labels: Some(vec![0; n]),
                        organized: Some((w, h)),
                        ..PointCloud::default()
                    };
                    for m in members {
                        for &p in &m.pixels {
                            let p = p as usize;
                            cloud.positions[p] = m.cloud.positions[p];
                            if let (Some(dst), Some(src)) = (&mut cloud.colors, &m.cloud.colors) {
                                dst[p] = src[p];
                            }
                            if let Some(l) = &mut cloud.labels {
                                l[p] = m.id;
                            }
                        }
                    }
                    cloud
                }
                None => {
                    // Attributes only when every member has them.
                    let all_coloured = members.iter().all(|m| m.cloud.colors.is_some());
                    let all_labelled = members.iter().all(|m| m.cloud.labels.is_some());
                    let mut cloud = PointCloud {
                        colors: all_coloured.then(Vec::new),
                        labels: all_labelled.then(Vec::new),
                        ..PointCloud::default()
                    };
                    for m in members {
                        cloud.positions.extend_from_slice(&m.cloud.positions);
                        if let (Some(dst), Some(src)) = (&mut cloud.colors, &m.cloud.colors) {
                            dst.extend_from_slice(src);
                        }
                        if let (Some(dst), Some(src)) = (&mut cloud.labels, &m.cloud.labels) {
                            dst.extend_from_slice(src);
                        }
                    }
                    cloud
                }
            };
            ClassCloud { class_id, class_name, cloud }
        })
        .collect()
}

impl FrameExtraction {
    /// Total points over all instances.
    pub fn point_count(&self) -> usize {
        self.instances.iter().map(|i| i.summary.map_or(0, |s| s.points)).sum()
    }

    /// Fails when any instance's cloud is inconsistent (a guard for writers).
    ///
    /// # Errors
    /// [`Error::Inconsistent`] naming the instance.
    pub fn validate(&self) -> Result<()> {
        for i in &self.instances {
            i.cloud
                .validate()
                .map_err(|e| Error::inconsistent(format!("instance {}", i.id), e.to_string()))?;
        }
        Ok(())
    }
}
