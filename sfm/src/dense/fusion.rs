//! Geometric-consistency filtering and fusion of depth maps into one cloud: a pixel's point counts when other
//! views' depth maps agree with it (forward–backward reprojection within a few pixels, depth within a relative
//! tolerance, normals within an angle); agreeing points are averaged, colour from the reference pixel, and the
//! views' redundant copies merged on a voxel grid.

use heapscan_pointcloud::PointCloud;
use heapscan_pointcloud::ops::voxel::voxel_downsample;
use nalgebra::{Point2, Point3, Vector3};
use rayon::prelude::*;

use super::patch_match::DepthMap;
use super::view::DenseView;
use crate::error::Result;

/// Options of [`fuse`].
#[derive(Debug, Clone)]
pub struct FusionOptions {
    /// Largest aggregated cost (1 − NCC) of a pixel that is fused.
    pub max_cost: f32,
    /// Fewest views (the reference included) that must agree on a point.
    pub min_views: usize,
    /// Largest forward–backward reprojection distance (px).
    pub max_reprojection_px: f64,
    /// Largest relative depth difference.
    pub max_depth_rel: f64,
    /// Largest angle between normals (degrees).
    pub max_normal_deg: f64,
    /// Side of the voxels on which points of several views merge (scene units); `None`: the median footprint of a
    /// pixel at the points' depths.
    pub voxel: Option<f64>,
}

impl Default for FusionOptions {
    fn default() -> Self {
        Self {
            max_cost: 0.5,
            min_views: 3,
            max_reprojection_px: 1.5,
            max_depth_rel: 0.01,
            max_normal_deg: 30.0,
            voxel: None,
        }
    }
}

/// The fused cloud and what fusion kept.
#[derive(Debug, Clone)]
pub struct Fused {
    /// Points with colours and unit normals (facing the cameras that saw them).
    pub cloud: PointCloud,
    /// Points per view that passed the checks, before merging.
    pub consistent: Vec<usize>,
    /// The voxel side used.
    pub voxel: f64,
    /// Every confirmed pixel's sight line before merging: (its camera centre, its point), for free-space
    /// reasoning (what lies between a camera and a point it saw is empty).
    pub sight_lines: Vec<(Point3<f64>, Point3<f64>)>,
}

struct Sample {
    view: usize,
    point: Point3<f64>,
    normal: Vector3<f64>,
    rgb: [u8; 3],
    footprint: f64,
}

/// Fuses the depth maps (`maps[i]` belongs to `views[i]`; `None` for views without one).
///
/// # Errors
/// Propagates voxel-grid errors (a degenerate voxel size).
pub fn fuse(views: &[DenseView], maps: &[Option<DepthMap>], options: &FusionOptions) -> Result<Fused> {
    let cos_normal = options.max_normal_deg.to_radians().cos();
    let per_view: Vec<Vec<Sample>> = (0..views.len())
        .into_par_iter()
        .map(|r| {
            let Some(map) = &maps[r] else { return Vec::new() };
            let view = &views[r];
            let world_from_ref = view.cam_from_world.inverse();
            let mut out = Vec::new();
            for y in 0..map.height {
                for x in 0..map.width {
                    let i = y * map.width + x;
                    let d = map.depth[i] as f64;
                    if d <= 0.0 || map.cost[i] > options.max_cost {
                        continue;
                    }
                    let n_ref = Vector3::from(map.normal[i].map(f64::from));
                    let point = world_from_ref * Point3::from(view.ray(x as f64, y as f64) * d);
                    let normal = world_from_ref.rotation * n_ref;
                    let (mut sum, mut nsum, mut agree) = (point.coords, normal, 1usize);
                    for (s, other) in views.iter().enumerate() {
                        let Some(omap) = maps.get(s).and_then(Option::as_ref).filter(|_| s != r) else {
                            continue;
                        };
                        let in_s = other.cam_from_world * point;
                        let Some(q) = other.project(&in_s) else { continue };
                        let (qx, qy) = (q.x.round(), q.y.round());
                        if qx < 0.0 || qy < 0.0 || qx >= omap.width as f64 || qy >= omap.height as f64 {
                            continue;
                        }
                        let j = qy as usize * omap.width + qx as usize;
                        let ds = omap.depth[j] as f64;
                        if ds <= 0.0 || omap.cost[j] > options.max_cost {
                            continue;
                        }
                        if (in_s.z - ds).abs() > options.max_depth_rel * ds {
                            continue;
                        }
                        let back_world =
                            other.cam_from_world.inverse() * Point3::from(other.ray(qx, qy) * ds);
                        let Some(back) = view.project(&(view.cam_from_world * back_world)) else { continue };
                        if (back - Point2::new(x as f64, y as f64)).norm() > options.max_reprojection_px {
                            continue;
                        }
                        let n_s = other.cam_from_world.inverse().rotation
                            * Vector3::from(omap.normal[j].map(f64::from));
                        if n_s.dot(&normal) < cos_normal {
                            continue;
                        }
                        sum += back_world.coords;
                        nsum += n_s;
                        agree += 1;
                    }
                    if agree >= options.min_views {
                        let c = 3 * i;
                        out.push(Sample {
                            view: r,
                            point: Point3::from(sum / agree as f64),
                            normal: nsum.normalize(),
                            rgb: [view.rgb[c], view.rgb[c + 1], view.rgb[c + 2]],
                            footprint: d / view.focal_px,
                        });
                    }
                }
            }
            out
        })
        .collect();
    let consistent = per_view.iter().map(Vec::len).collect();
    let samples: Vec<Sample> = per_view.into_iter().flatten().collect();
    let centres: Vec<Point3<f64>> = views.iter().map(DenseView::centre).collect();
    let sight_lines = samples.iter().map(|s| (centres[s.view], s.point)).collect();
    let voxel = options.voxel.unwrap_or_else(|| {
        let mut f: Vec<f64> = samples.iter().map(|s| s.footprint).collect();
        f.sort_by(f64::total_cmp);
        f.get(f.len() / 2).copied().unwrap_or(1.0)
    });
    let mut cloud = PointCloud::from_positions(samples.iter().map(|s| s.point.cast::<f32>()).collect());
    cloud.colors = Some(samples.iter().map(|s| s.rgb).collect());
    cloud.normals = Some(samples.iter().map(|s| s.normal.cast::<f32>()).collect());
    let mut cloud = if cloud.is_empty() { cloud } else { voxel_downsample(&cloud, voxel as f32)? };
    if let Some(normals) = &mut cloud.normals {
        for n in normals.iter_mut() {
            *n = n.try_normalize(1e-12).unwrap_or_else(Vector3::z);
        }
    }
    Ok(Fused { cloud, consistent, voxel, sight_lines })
}
