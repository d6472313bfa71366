//! Inference: seeded, one pickable item after another.
//!
//! The seed is the tallest point of the image that is broad enough to pick (the least "opened" depth: a pixel
//! counts only as tall as the farthest valid depth within `top_radius_frac` pick radii of it, so thin rims such
//! as a bin's walls do not win); endpoints are drawn within the pick radius around it; the seed → endpoint
//! geodesics are classified; the endpoints classified inside are cut per angular sector at the first outside
//! one (robust: a stray "inside" beyond an outside endpoint does not stretch the mask; each sector is classified
//! nearest first and stops there, since nothing beyond the cut counts); `recentre` more rounds
//! classify again from the centre of the inside endpoints found so far (the tallest point of a tilted item lies
//! near its rim; 0 rounds is the paper's procedure). The mask is the convex hull of every round's kept endpoints
//! (the paper) or the union of each round's star ([`MaskShape`]). The next seed is the tallest point outside
//! the squares of side 2r around the earlier seeds and outside the earlier masks, up to `max_instances`, or
//! until the tallest point left lies on the workspace's plane. With intrinsics, "tall" is the height above the
//! workspace's dominant plane (fitted by RANSAC), so that a tilted camera does not favour the near side of the
//! floor; without, it is the depth.

mod round;

use heapscan_pointcloud::mask::PixelBox;
use heapscan_pointcloud::nalgebra::Point3;
use heapscan_pointcloud::ops::ransac_plane;
use heapscan_pointcloud::{CameraIntrinsics, DepthImage, Mask};
use rayon::prelude::*;
use serde::Serialize;

use crate::dataset::radius_px;
use crate::hull::{contains, convex_hull};
use crate::model::GeodesicNet;
use crate::opening::{opened, opened_in};
use crate::seeds::{SeedFinder, from_total_key, total_key};
use crate::star::{Star, star_pixels};
use crate::{Error, Result};
use round::{EndpointStream, Round, classify_around};

/// Points the workspace's plane is fitted on.
const PLANE_POINTS: usize = 2_000;
/// Inlier distance of the plane fit (m).
const PLANE_THRESHOLD_M: f64 = 0.004;
/// RANSAC tries of the plane fit.
const PLANE_ITERATIONS: usize = 200;
/// The typical depth (for the radius of the pickable-top test) is the median of every this many pixels.
const TYPICAL_STRIDE: usize = 7;

/// How endpoints are placed around a seed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum EndpointSampler {
    /// Uniformly at random in the pick disc (the paper: 1000).
    Random {
        /// Endpoints per seed.
        count: usize,
    },
    /// On `radii` circles (β) evenly spaced out to the pick radius, every `step_deg` degrees (ζ); the paper
    /// settles on β = 15, ζ = 2.
    Systematic {
        /// Circles (β).
        radii: usize,
        /// Angular step (degrees, ζ).
        step_deg: f32,
    },
}

/// What an instance's mask is made of, from the inside endpoints the robust cut keeps in every round.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum MaskShape {
    /// Their convex hull, with the seed (the paper).
    Hull,
    /// The union of each round's star about its centre: in each of `sectors` angular sectors out to the
    /// farthest kept endpoint, interpolated between sector middles ([`crate::star`]). Follows concave
    /// outlines that the hull fills; wants denser endpoints (a sector's reach is its farthest sample).
    Star,
}

/// Options of [`segment`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SegmentOptions {
    /// Endpoint placement (default 4000 random endpoints).
    pub sampler: EndpointSampler,
    /// Most instances per image (default 5).
    pub max_instances: usize,
    /// Probability above which a geodesic is "inside" (default 0.5).
    pub threshold: f32,
    /// Radius of the pickable-top test as a share of the pick radius (default 0.25).
    pub top_radius_frac: f32,
    /// Angular sectors of the robust cut and of the star mask (default 36).
    pub sectors: usize,
    /// The mask's shape (default [`MaskShape::Star`]).
    pub mask: MaskShape,
    /// Extra rounds that classify again from the centre of the inside endpoints found so far, for items whose
    /// tallest point lies near their rim (default 4; 0 is the paper's single round from the seed).
    pub recentre: usize,
    /// Instances with fewer mask pixels than this are dropped and their seed skipped (default 20).
    pub min_area_px: usize,
    /// With intrinsics: the search stops when the tallest seed left is less than this far above the workspace's
    /// plane (m, default 0.005): only the floor is left.
    pub min_height_m: f32,
    /// Seed of the random sampler.
    pub seed: u64,
}

impl Default for SegmentOptions {
    /// The accurate preset: star masks from 4000 random endpoints per round, 4 re-centred rounds (20,000
    /// geodesics per instance; at or above the paper's mean IoU on all four `bin` fixture classes).
    fn default() -> Self {
        Self {
            sampler: EndpointSampler::Random { count: 4000 },
            max_instances: 5,
            threshold: 0.5,
            top_radius_frac: 0.25,
            sectors: 36,
            mask: MaskShape::Star,
            recentre: 4,
            min_area_px: 20,
            min_height_m: 0.005,
            seed: 1,
        }
    }
}

impl SegmentOptions {
    /// The fast preset: convex hulls from 1000 random endpoints per round, 2 re-centred rounds (3,000 geodesics
    /// per instance; a few points of mean IoU below the accurate preset on large or concave items).
    pub fn fast() -> Self {
        Self {
            sampler: EndpointSampler::Random { count: 1000 },
            mask: MaskShape::Hull,
            recentre: 2,
            ..Self::default()
        }
    }

    /// The paper's procedure: the convex hull of one round of 1000 random endpoints from the seed.
    pub fn paper() -> Self {
        Self { recentre: 0, ..Self::fast() }
    }

    /// Checks the options.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for an empty sampler, a threshold outside (0, 1) or no instances.
    pub fn validate(&self) -> Result<()> {
        let bad = |option: &'static str, reason: String| Err(Error::InvalidOption { option, reason });
        match self.sampler {
            EndpointSampler::Random { count: 0 } => {
                return bad("endpoints", "zero endpoints".into());
            }
            EndpointSampler::Systematic { radii, step_deg }
                if radii == 0 || !(step_deg > 0.0 && step_deg <= 180.0) =>
            {
                return bad("sampler", format!("{radii} radii every {step_deg} degrees"));
            }
            _ => {}
        }
        if !(self.threshold > 0.0 && self.threshold < 1.0) {
            return bad("threshold", format!("{} is outside (0, 1)", self.threshold));
        }
        if self.max_instances == 0 || self.sectors < 3 {
            return bad("max_instances", "need at least one instance and three sectors".into());
        }
        Ok(())
    }
}

/// One segmented instance.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Instance {
    /// Instance id in the label image (1, 2, … in the order found).
    pub id: u16,
    /// Seed pixel (u, v): the tallest pickable point.
    pub seed: [u32; 2],
    /// Depth at the seed (m).
    pub seed_depth_m: f32,
    /// Pick radius used (px).
    pub radius_px: f32,
    /// Mask pixels.
    pub area_px: usize,
    /// Mean inside probability of the endpoints that made the hull.
    pub score: f32,
    /// The seed in camera coordinates (m), when intrinsics are given: where to pick.
    pub pick_point_cam: Option<[f64; 3]>,
    /// Hull corners (u, v) when the mask is the convex hull ([`MaskShape::Hull`]); empty otherwise.
    pub hull: Vec<[f32; 2]>,
    /// The endpoints classified, (u, v), and whether each was inside (for the overlay); those beyond a
    /// sector's first outside endpoint are not classified.
    #[serde(skip)]
    pub endpoints: Vec<([f32; 2], bool)>,
}

/// What [`segment`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Segmentation {
    /// Instance id per pixel (0 = none), row-major.
    pub labels: Vec<u16>,
    /// The instances in the order found.
    pub instances: Vec<Instance>,
    /// Width of the image.
    pub width: u32,
    /// Height of the image.
    pub height: u32,
}

/// Segments up to `max_instances` items, tallest first.
///
/// # Errors
/// [`Error::InvalidOption`] for bad options; [`Error::Input`] when the depth has no valid pixel or the model
/// needs intrinsics that are not given; [`Error::Model`] for tensor errors.
pub fn segment(
    net: &GeodesicNet,
    depth: &DepthImage,
    intrinsics: Option<&CameraIntrinsics>,
    roi: Option<&Mask>,
    options: &SegmentOptions,
) -> Result<Segmentation> {
    // On one of the pool's threads, so that each round's parallel classification is split from inside the pool
    // rather than handed to it by a caller that then sleeps until the round is done.
    rayon::scope(|_| segment_in_pool(net, depth, intrinsics, roi, options))
}

fn segment_in_pool(
    net: &GeodesicNet,
    depth: &DepthImage,
    intrinsics: Option<&CameraIntrinsics>,
    roi: Option<&Mask>,
    options: &SegmentOptions,
) -> Result<Segmentation> {
    options.validate()?;
    let (w, h) = (depth.width(), depth.height());
    if !depth.as_slice().iter().any(|z| z.is_finite()) {
        return Err(Error::Input { what: "depth".into(), reason: "no valid pixel".into() });
    }
    if let Some(k) = intrinsics {
        k.check_image_size(w, h, "depth")?;
    }
    if let Some(r) = roi {
        r.check_size(w, h, "workspace mask")?;
    }
    let roi_px = roi.map(Mask::to_bools);
    let in_roi = |i: usize| roi_px.as_ref().is_none_or(|r| r[i]);
    let cfg = &net.config;
    let d = depth.as_slice();
    // The radius of the pickable-top test, at the typical depth.
    let typical = {
        // Selected by keys that order as `f32::total_cmp` does (integer comparisons are cheaper).
        let keys = |step: usize| -> Vec<u32> {
            d.iter().step_by(step).filter(|x| x.is_finite()).map(|&x| total_key(x)).collect()
        };
        let mut v = keys(TYPICAL_STRIDE);
        if v.is_empty() {
            v = keys(1);
        }
        let mid = v.len() / 2;
        from_total_key(*v.select_nth_unstable(mid).1)
    };
    let top_r = (options.top_radius_frac
        * radius_px(cfg.pick_radius_px, cfg.pick_radius_m, intrinsics, typical))
    .round()
    .max(1.0) as i64;
    // Seeds lie in the workspace: heights and the opening are needed only within top_r of its bounding box.
    let region = roi.and_then(Mask::bounding_box).map(|b| PixelBox {
        x0: b.x0.saturating_sub(top_r as u32),
        y0: b.y0.saturating_sub(top_r as u32),
        x1: (b.x1 + top_r as u32).min(w),
        y1: (b.y1 + top_r as u32).min(h),
    });
    let (tallness, above_plane) = lowness(depth, intrinsics, roi_px.as_deref(), region, options.seed);
    let opened = match region {
        Some(b) => opened_in(&tallness, w, b, top_r),
        None => opened(&tallness, w, h, top_r),
    };
    let excluded = match &roi_px {
        Some(r) => r.iter().map(|&inside| !inside).collect(),
        None => vec![false; d.len()],
    };
    let mut seeds = SeedFinder::new(&opened, &tallness, w as usize, excluded, region);
    let mut labels = vec![0u16; d.len()];
    let mut instances = Vec::new();
    let mut endpoints = EndpointStream::new(options);
    while instances.len() < options.max_instances {
        let Some(seed) = seeds.next() else {
            break;
        };
        // A seed on the workspace's plane is the floor: no item is left to pick.
        if above_plane && -tallness[seed] < options.min_height_m {
            break;
        }
        let (su, sv) = (seed as u32 % w, seed as u32 / w);
        let sd = d[seed];
        let r = radius_px(cfg.pick_radius_px, cfg.pick_radius_m, intrinsics, sd);
        // Exclude the square of side 2r around the seed from later seeds, whatever this one gives.
        let ri = r.ceil() as i64;
        for v in (i64::from(sv) - ri).max(0)..=(i64::from(sv) + ri).min(i64::from(h) - 1) {
            for u in (i64::from(su) - ri).max(0)..=(i64::from(su) + ri).min(i64::from(w) - 1) {
                seeds.exclude((v * i64::from(w) + u) as usize);
            }
        }
        let seed_px = [su as f32, sv as f32];
        let Round { mut classified, inside: mut kept, inside_polar, mut score } =
            classify_around(net, depth, seed_px, r, w, h, options, &mut endpoints)?;
        // Each round's star, when the mask is made of them.
        let star = |c: [f32; 2], pts: Vec<(usize, f32)>| {
            (options.mask == MaskShape::Star).then(|| Star::from_polar(c, pts, options.sectors))
        };
        let mut stars: Vec<Star> = star(seed_px, inside_polar).into_iter().collect();
        // The tallest point of a tilted item lies near its rim: look again from the middle of what was found.
        for _ in 0..options.recentre {
            if kept.is_empty() {
                break;
            }
            let n = kept.len() as f32;
            let c = [kept.iter().map(|p| p[0]).sum::<f32>() / n, kept.iter().map(|p| p[1]).sum::<f32>() / n];
            let Round { classified: more, inside: more_points, inside_polar, score: more_score } =
                classify_around(net, depth, c, r, w, h, options, &mut endpoints)?;
            let total = (kept.len() + more_points.len()).max(1) as f32;
            score = (score * kept.len() as f32 + more_score * more_points.len() as f32) / total;
            stars.extend(star(c, inside_polar));
            classified.extend(more);
            kept.extend(more_points);
        }
        let free = |i: &usize| labels[*i] == 0 && in_roi(*i);
        let (hull, pixels): (Vec<[f32; 2]>, Vec<usize>) = match options.mask {
            MaskShape::Hull => {
                kept.push(seed_px);
                let hull = convex_hull(&kept);
                let pixels = hull_pixels(&hull, w, h).filter(free).collect();
                (hull, pixels)
            }
            MaskShape::Star => (Vec::new(), star_pixels(&stars, w, h).filter(free).collect()),
        };
        let area = pixels.len();
        if area < options.min_area_px {
            continue;
        }
        let id = instances.len() as u16 + 1;
        for &i in &pixels {
            labels[i] = id;
            seeds.exclude(i);
        }
        instances.push(Instance {
            id,
            seed: [su, sv],
            seed_depth_m: sd,
            radius_px: r,
            area_px: area,
            score,
            pick_point_cam: intrinsics.map(|k| {
                let p = k.unproject(f64::from(su), f64::from(sv), f64::from(sd));
                [p.x, p.y, p.z]
            }),
            hull,
            endpoints: classified.iter().map(|(e, p)| (*e, *p >= options.threshold)).collect(),
        });
    }
    Ok(Segmentation { labels, instances, width: w, height: h })
}

/// How low each pixel is (smaller = taller; `roi` one flag per pixel, row-major), NaN where invalid (and, with intrinsics, outside `region` when
/// one is given). With intrinsics, minus the height above the
/// dominant plane of the workspace (RANSAC: the bin floor or table), so that a tilted camera does not make the
/// near side of the floor look taller than the items on the far side; without, the depth itself (the paper's
/// orthographic view).
pub(crate) fn lowness(
    depth: &DepthImage,
    intrinsics: Option<&CameraIntrinsics>,
    roi: Option<&[bool]>,
    region: Option<PixelBox>,
    seed: u64,
) -> (Vec<f32>, bool) {
    let d = depth.as_slice();
    let Some(k) = intrinsics else { return (d.to_vec(), false) };
    let w = depth.width();
    let eligible = |i: usize| d[i].is_finite() && roi.is_none_or(|r| r[i]);
    let point = |i: usize| {
        let p = k.unproject(f64::from(i as u32 % w), f64::from(i as u32 / w), f64::from(d[i]));
        Point3::new(p.x, p.y, p.z)
    };
    // Every `step`-th eligible pixel in row-major order, about PLANE_POINTS of them (eligible pixels lie in
    // `region` when one is given).
    let b = region.unwrap_or(PixelBox { x0: 0, y0: 0, x1: w, y1: depth.height() });
    let candidates = || {
        (b.y0 as usize..b.y1 as usize)
            .flat_map(move |v| v * w as usize + b.x0 as usize..v * w as usize + b.x1 as usize)
            .filter(|&i| eligible(i))
    };
    let step = (candidates().count() / PLANE_POINTS).max(1);
    let sample: Vec<Point3<f64>> = candidates().step_by(step).map(point).collect();
    let Some(fit) = ransac_plane(&sample, PLANE_THRESHOLD_M, PLANE_ITERATIONS, seed) else {
        return (d.to_vec(), false);
    };
    // Toward the camera (the origin) is up.
    let (n, off) = if fit.offset > 0.0 { (-fit.normal, -fit.offset) } else { (fit.normal, fit.offset) };
    // Height above the plane = depth · (n · ray) − offset, with ray = (x, y, 1) the pixel's normalised
    // coordinates: separable in u and v without distortion, undistorted per pixel with it.
    let mut low = vec![f32::NAN; d.len()];
    let distorted = k.active_distortion().is_some();
    let along_u: Vec<f64> = (0..w).map(|u| n.x * (f64::from(u) - k.cx) / k.fx).collect();
    low.par_chunks_mut(w as usize).enumerate().for_each(|(v, row)| {
        let v = v as u32;
        if v < b.y0 || v >= b.y1 {
            return;
        }
        let along_v = n.y * (f64::from(v) - k.cy) / k.fy + n.z;
        for (u, out) in (b.x0..b.x1).zip(row[b.x0 as usize..b.x1 as usize].iter_mut()) {
            let z = d[(v * w + u) as usize];
            if z.is_finite() {
                let dot = if distorted {
                    let r = k.pixel_to_normalized(f64::from(u), f64::from(v));
                    n.x * r.x + n.y * r.y + n.z
                } else {
                    along_u[u as usize] + along_v
                };
                *out = -((f64::from(z) * dot - off) as f32);
            }
        }
    });
    (low, true)
}

/// The pixels (row-major indices) inside a convex hull, visiting only its bounding box.
fn hull_pixels(hull: &[[f32; 2]], w: u32, h: u32) -> impl Iterator<Item = usize> + '_ {
    let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
    for p in hull {
        for a in 0..2 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let empty = hull.len() < 3;
    let u0 = lo[0].floor().max(0.0) as u32;
    let v0 = lo[1].floor().max(0.0) as u32;
    let u1 = if empty { 0 } else { (hi[0].ceil().max(0.0) as u32).min(w - 1) + 1 };
    let v1 = if empty { 0 } else { (hi[1].ceil().max(0.0) as u32).min(h - 1) + 1 };
    (v0.min(v1)..v1)
        .flat_map(move |v| (u0.min(u1)..u1).map(move |u| (u, v)))
        .filter(move |&(u, v)| contains(hull, u as f32, v as f32))
        .map(move |(u, v)| (v * w + u) as usize)
}
