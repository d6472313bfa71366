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

use std::f32::consts::TAU;

use heapscan_pointcloud::mask::PixelBox;
use heapscan_pointcloud::nalgebra::Point3;
use heapscan_pointcloud::ops::ransac_plane;
use heapscan_pointcloud::{CameraIntrinsics, DepthImage, Mask};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::Serialize;

use crate::dataset::radius_px;
use crate::features::{depth_at, profiles_lanes};
use crate::hull::{contains, convex_hull};
use crate::inference::{LANES, LaneBlock, Scratch};
use crate::model::GeodesicNet;
use crate::opening::{opened, opened_in};
use crate::seeds::SeedFinder;
use crate::star::{Star, star_pixels};
use crate::{Error, Result};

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
        let mut v: Vec<f32> = d.iter().step_by(TYPICAL_STRIDE).copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            v = d.iter().copied().filter(|x| x.is_finite()).collect();
        }
        let mid = v.len() / 2;
        *v.select_nth_unstable_by(mid, f32::total_cmp).1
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
    let mut rng = StdRng::seed_from_u64(options.seed);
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
            classify_around(net, depth, seed_px, r, w, h, options, &mut rng)?;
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
                classify_around(net, depth, c, r, w, h, options, &mut rng)?;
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

/// Classifies the geodesics from `centre` to endpoints around it; returns them with their probabilities, the
/// inside ones kept by the robust cut, and those ones' mean probability.
///
/// The robust cut keeps, in each sector, the inside endpoints nearer than the sector's nearest outside one; so
/// each sector's endpoints are classified nearest first, [`LANES`] at a time, and the sector stops at the
/// first block with an outside endpoint: the endpoints beyond it could not be kept nor move the cut, and are
/// not classified (on a typical item most of the pick disc lies beyond its outline). Sectors run in parallel;
/// a geodesic's probability does not depend on the lanes beside it, so the answers are those of classifying
/// every endpoint, on any number of threads.
#[allow(clippy::too_many_arguments)]
fn classify_around(
    net: &GeodesicNet,
    depth: &DepthImage,
    centre: [f32; 2],
    r: f32,
    w: u32,
    h: u32,
    options: &SegmentOptions,
    rng: &mut StdRng,
) -> Result<Round> {
    let by_sector = draw_endpoints(&options.sampler, options.sectors, rng);
    let in_image =
        |p: &[f32; 2]| p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= (w - 1) as f32 && p[1] <= (h - 1) as f32;
    let centre_depth = depth_at(depth, centre[0], centre[1]);
    let sectors: Vec<Vec<Classified>> = by_sector
        .into_par_iter()
        .enumerate()
        .map_init(
            || SectorWork::new(net.config.features.bins),
            |work, (sector, draws)| {
                let mut draws = Nearest::new(&draws).map(|(area, turn)| {
                    let dist = r * area.sqrt();
                    let (sin, cos) = (turn * TAU).sin_cos();
                    ([centre[0] + dist * cos, centre[1] + dist * sin], dist)
                });
                let mut out: Vec<Classified> = Vec::new();
                loop {
                    // The next endpoints in the image, one per lane; those whose line has too few valid
                    // samples are left out of the block's answers.
                    let mut ends = [centre; LANES];
                    let mut dists = [0.0f32; LANES];
                    let mut filled = 0;
                    for (e, dist) in draws.by_ref() {
                        if in_image(&e) {
                            (ends[filled], dists[filled]) = (e, dist);
                            filled += 1;
                            if filled == LANES {
                                break;
                            }
                        }
                    }
                    if filled == 0 {
                        return Ok(out);
                    }
                    let features = &net.config.features;
                    let ok =
                        profiles_lanes(depth, centre, centre_depth, &ends, filled, features, &mut work.block);
                    if !ok.contains(&true) {
                        continue;
                    }
                    let probs = net.inside_probability_lanes(&work.block, &mut work.scratch)?;
                    let mut outside = false;
                    for lane in (0..filled).filter(|&l| ok[l]) {
                        outside |= probs[lane] < options.threshold;
                        out.push((ends[lane], probs[lane], (sector, dists[lane])));
                    }
                    if outside {
                        return Ok(out);
                    }
                }
            },
        )
        .collect::<Result<_>>()?;
    let all: Vec<Classified> = sectors.into_iter().flatten().collect();
    let (kept, score) = robust_inside(&all, options);
    Ok(Round {
        inside: kept.iter().map(|k| k.0).collect(),
        inside_polar: kept.iter().map(|k| k.2).collect(),
        classified: all.into_iter().map(|(e, prob, _)| (e, prob)).collect(),
        score,
    })
}

/// Distance buckets of [`Nearest`].
const NEAREST_BUCKETS: usize = 16;

/// A sector's draws nearest first, sorted a bucket at a time as they are reached: bucketed by their share of
/// the pick disc's area (so about equal counts for random endpoints), and a sector usually stops in an early
/// bucket, so most of them are never sorted.
struct Nearest {
    /// The draws (area share, turn), bucket after bucket.
    draws: Vec<(f32, f32)>,
    /// Where each bucket starts in `draws`, and the end.
    starts: [usize; NEAREST_BUCKETS + 1],
    /// The next draw and the next bucket to sort.
    next: usize,
    bucket: usize,
}

impl Nearest {
    fn new(draws: &[(f32, f32)]) -> Self {
        let bucket_of = |area: f32| ((area * NEAREST_BUCKETS as f32) as usize).min(NEAREST_BUCKETS - 1);
        let mut starts = [0usize; NEAREST_BUCKETS + 1];
        for &(area, _) in draws {
            starts[bucket_of(area) + 1] += 1;
        }
        for b in 0..NEAREST_BUCKETS {
            starts[b + 1] += starts[b];
        }
        let mut fill = starts;
        let mut sorted = vec![(0.0f32, 0.0f32); draws.len()];
        for &draw in draws {
            let b = bucket_of(draw.0);
            sorted[fill[b]] = draw;
            fill[b] += 1;
        }
        Self { draws: sorted, starts, next: 0, bucket: 0 }
    }
}

impl Iterator for Nearest {
    type Item = (f32, f32);

    fn next(&mut self) -> Option<(f32, f32)> {
        while self.bucket < NEAREST_BUCKETS && self.next == self.starts[self.bucket] {
            // Entering a bucket: sort it (area shares are in [0, 1]: their bits sort as they do).
            let (a, b) = (self.starts[self.bucket], self.starts[self.bucket + 1]);
            self.draws[a..b].sort_unstable_by_key(|d| d.0.to_bits());
            self.bucket += 1;
        }
        let d = self.draws.get(self.next).copied();
        self.next += 1;
        d
    }
}

/// A thread's buffers for classifying sectors.
struct SectorWork {
    /// The profiles of a block, by feature.
    block: LaneBlock,
    /// The forward pass's activations.
    scratch: Scratch,
}

impl SectorWork {
    fn new(bins: usize) -> Self {
        Self { block: vec![[0.0; LANES]; bins], scratch: Scratch::default() }
    }
}

/// An endpoint, its inside probability, and its sector and distance about the round's centre.
type Classified = ([f32; 2], f32, (usize, f32));

/// One round of classification around a centre.
struct Round {
    /// Endpoints classified, with their inside probabilities.
    classified: Vec<([f32; 2], f32)>,
    /// The inside endpoints the robust cut keeps.
    inside: Vec<[f32; 2]>,
    /// Their sectors and distances about the round's centre.
    inside_polar: Vec<(usize, f32)>,
    /// Their mean probability.
    score: f32,
}

/// The endpoints of a round about its centre, per angular sector (of `sectors` equal ones, counter-clockwise
/// in image coordinates from the +u axis, as [`crate::star::polar`]): each as its share of the pick disc's
/// area (its distance is `r · √share`) and its direction in turns (of 2π, in [0, 1)).
fn draw_endpoints(sampler: &EndpointSampler, sectors: usize, rng: &mut StdRng) -> Vec<Vec<(f32, f32)>> {
    let total = match *sampler {
        EndpointSampler::Random { count } => count,
        EndpointSampler::Systematic { radii, step_deg } => {
            radii * (360.0 / step_deg).round().max(1.0) as usize
        }
    };
    let mut out: Vec<Vec<(f32, f32)>> =
        (0..sectors).map(|_| Vec::with_capacity(total / sectors * 5 / 4 + 8)).collect();
    let sector_of = |turn: f32| ((turn * sectors as f32) as usize).min(sectors - 1);
    match *sampler {
        EndpointSampler::Random { count } => {
            for _ in 0..count {
                let area = rng.random::<f32>();
                let turn = rng.random::<f32>();
                out[sector_of(turn)].push((area, turn));
            }
        }
        EndpointSampler::Systematic { radii, step_deg } => {
            let angles = (360.0 / step_deg).round().max(1.0) as usize;
            for k in 0..angles {
                let turn = (k as f32 * step_deg / 360.0).rem_euclid(1.0);
                for j in 1..=radii {
                    out[sector_of(turn)].push(((j as f32 / radii as f32).powi(2), turn));
                }
            }
        }
    }
    out
}

/// The inside endpoints (with their sector and distance about the round's centre), cut per angular sector at
/// the nearest outside endpoint, and their mean probability.
fn robust_inside(classified: &[Classified], options: &SegmentOptions) -> (Vec<Classified>, f32) {
    let mut nearest_out = vec![f32::INFINITY; options.sectors];
    for &(_, prob, (s, d)) in classified {
        if prob < options.threshold {
            nearest_out[s] = nearest_out[s].min(d);
        }
    }
    let kept: Vec<_> = classified
        .iter()
        .filter(|&&(_, prob, (s, d))| prob >= options.threshold && d < nearest_out[s])
        .copied()
        .collect();
    let score = if kept.is_empty() { 0.0 } else { kept.iter().map(|k| k.1).sum::<f32>() / kept.len() as f32 };
    (kept, score)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::profile_into;
    use crate::star::polar;

    #[test]
    fn the_robust_hull_stops_at_the_first_outside_endpoint() {
        let c = [50.0, 50.0];
        let along = |r: f32, p: f32| {
            let e = [50.0 + r, 50.0];
            (e, p, polar(c, e, 36).unwrap())
        };
        let classified = [along(5.0, 0.9), along(10.0, 0.2), along(15.0, 0.9)];
        let (kept, score) = robust_inside(&classified, &SegmentOptions::fast());
        assert_eq!(kept.iter().map(|k| k.0).collect::<Vec<_>>(), vec![[55.0, 50.0]]);
        assert!((score - 0.9).abs() < 1e-6);
    }

    #[test]
    fn systematic_endpoints_are_beta_times_angles_in_their_sectors() {
        let mut rng = StdRng::seed_from_u64(0);
        let by_sector =
            draw_endpoints(&EndpointSampler::Systematic { radii: 15, step_deg: 2.0 }, 36, &mut rng);
        assert_eq!(by_sector.iter().map(Vec::len).sum::<usize>(), 15 * 180);
        for (s, draws) in by_sector.iter().enumerate() {
            for &(area, turn) in draws {
                let dist = 20.0 * area.sqrt();
                let (sin, cos) = (turn * TAU).sin_cos();
                let e = [100.0 + dist * cos, 100.0 + dist * sin];
                let (sector, d) = polar([100.0, 100.0], e, 36).unwrap();
                // A direction on a sector's edge may round into its neighbour.
                assert!(sector == s || (sector + 1) % 36 == s || (s + 1) % 36 == sector, "{s} {sector}");
                assert!((d - dist).abs() < 1e-4);
            }
        }
    }

    /// A random network (any classifier will do) and a depth image of a few domes on a plane.
    fn random_net_and_domes() -> (GeodesicNet, DepthImage) {
        let net = crate::model::tests::random_net(
            &mut StdRng::seed_from_u64(3),
            (1.0, (-0.2, 0.4)),
            vec![0.0; 10],
            vec![0.005; 10],
        );
        let (w, h) = (120u32, 90u32);
        let domes = [(40.0f32, 40.0f32, 18.0f32), (80.0, 50.0, 14.0), (60.0, 70.0, 10.0)];
        let depth: Vec<f32> = (0..w * h)
            .map(|i| {
                let (u, v) = ((i % w) as f32, (i / w) as f32);
                let bulge = domes
                    .iter()
                    .map(|&(cu, cv, r)| {
                        let q = 1.0 - ((u - cu).powi(2) + (v - cv).powi(2)) / (r * r);
                        0.03 * q.max(0.0).sqrt()
                    })
                    .fold(0.0, f32::max);
                if i % 97 == 0 { f32::NAN } else { 1.0 - bulge }
            })
            .collect();
        (net, DepthImage::from_metres(w, h, depth).unwrap())
    }

    #[test]
    fn stopping_each_sector_at_its_first_outside_block_keeps_what_classifying_everything_keeps() {
        let (net, depth) = random_net_and_domes();
        for (centre, sampler) in [
            ([40.0, 40.0], EndpointSampler::Random { count: 3000 }),
            ([81.5, 49.0], EndpointSampler::Random { count: 1000 }),
            ([60.0, 70.0], EndpointSampler::Systematic { radii: 15, step_deg: 2.0 }),
        ] {
            let options = SegmentOptions { sampler, ..SegmentOptions::default() };
            let r = 30.0;
            let round =
                classify_around(&net, &depth, centre, r, 120, 90, &options, &mut StdRng::seed_from_u64(5))
                    .unwrap();
            // Every endpoint of the same draw classified, then cut.
            let mut all: Vec<Classified> = Vec::new();
            let draws = draw_endpoints(&sampler, options.sectors, &mut StdRng::seed_from_u64(5));
            for (sector, draws) in draws.into_iter().enumerate() {
                for (area, turn) in draws {
                    let dist = r * area.sqrt();
                    let (sin, cos) = (turn * TAU).sin_cos();
                    let e = [centre[0] + dist * cos, centre[1] + dist * sin];
                    let mut buf = vec![0.0; 10];
                    if e[0] >= 0.0
                        && e[1] >= 0.0
                        && e[0] <= 119.0
                        && e[1] <= 89.0
                        && profile_into(&depth, centre, e, &net.config.features, &mut buf)
                    {
                        let p = net.inside_probability(&buf).unwrap()[0];
                        all.push((e, p, (sector, dist)));
                    }
                }
            }
            let (kept, score) = robust_inside(&all, &options);
            let sorted = |mut v: Vec<[f32; 2]>| {
                v.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
                v
            };
            assert!(!kept.is_empty() && kept.len() < all.len(), "{} of {}", kept.len(), all.len());
            assert_eq!(sorted(round.inside.clone()), sorted(kept.iter().map(|k| k.0).collect()));
            assert!((round.score - score).abs() < 1e-5, "{} {score}", round.score);
            // Fewer geodesics than endpoints were classified.
            assert!(round.classified.len() < all.len(), "{} of {}", round.classified.len(), all.len());
        }
    }
}
