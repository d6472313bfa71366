//! Incremental mapping: the initial pair, then one image after another registered by PnP, new points
//! triangulated along the tracks, local and global bundle adjustment, outlier filtering and retriangulation.
//!
//! Few-view captures are the point: when no pair passes the initial thresholds, they are relaxed step by step
//! ([`MapperOptions::init_angles_deg`], [`MapperOptions::init_min_points`]) rather than giving up, and an
//! image that fails to register is retried with fewer inliers after the others.

use nalgebra::{Isometry3, Point2, Translation3};

use crate::bundle_adjustment::{BundleConfig, BundleOptions, BundleSummary, bundle_adjust};
use crate::error::{Error, Result};
use crate::reconstruction::{Observation, Reconstruction};
use crate::registration::{RegistrationOptions, estimate_pose};
use crate::triangulation::{TriangulationOptions, View, max_angle_deg, triangulate};
use crate::two_view::{TwoViewConfig, TwoViewGeometry, relative_pose};

/// Options of incremental mapping.
#[derive(Debug, Clone)]
pub struct MapperOptions {
    /// Median triangulation angles (degrees) tried in turn for the initial pair (COLMAP: 16 only).
    pub init_angles_deg: Vec<f64>,
    /// Fewest points of the initial pair, tried in turn with each angle (COLMAP: 100).
    pub init_min_points: Vec<usize>,
    /// Absolute-pose estimation.
    pub registration: RegistrationOptions,
    /// Inliers accepted when retrying images that failed to register.
    pub relaxed_min_inliers: usize,
    /// Point triangulation and filtering.
    pub triangulation: TriangulationOptions,
    /// Images whose poses move in a local bundle adjustment (besides the new one).
    pub local_ba_images: usize,
    /// Refine the focal length once this many images are registered.
    pub refine_focal_from: usize,
    /// Refine k1, k2 in the final bundle adjustment.
    pub refine_distortion: bool,
    /// Refine the principal point in the final bundle adjustment (poorly constrained by few views).
    pub refine_principal_point: bool,
    /// After the final adjustment, observations whose reprojection error exceeds this many times the median
    /// error of all observations leave the model and the adjustment runs once more (default 3: with Gaussian
    /// keypoint noise about 1 % of good observations lie beyond 2.6 medians; infinity turns it off).
    pub final_outlier_factor: f64,
    /// The smallest threshold of that last filter (px, default 0.25).
    pub final_outlier_floor_px: f64,
    /// Bundle adjustment.
    pub bundle: BundleOptions,
}

impl Default for MapperOptions {
    fn default() -> Self {
        Self {
            init_angles_deg: vec![16.0, 8.0, 4.0, 2.0],
            init_min_points: vec![100, 50, 30],
            registration: RegistrationOptions::default(),
            relaxed_min_inliers: 10,
            triangulation: TriangulationOptions::default(),
            local_ba_images: 6,
            refine_focal_from: 3,
            refine_distortion: true,
            refine_principal_point: false,
            final_outlier_factor: 3.0,
            final_outlier_floor_px: 0.25,
            bundle: BundleOptions::default(),
        }
    }
}

impl MapperOptions {
    /// Rejects nonsense.
    ///
    /// # Errors
    /// [`Error::Option`] naming the option.
    pub fn validate(&self) -> Result<()> {
        if self.init_angles_deg.is_empty() || self.init_min_points.is_empty() {
            return Err(Error::option("init_angles_deg/init_min_points", "need at least one value"));
        }
        if self.registration.min_inliers < 6 || self.relaxed_min_inliers < 6 {
            return Err(Error::option("min_inliers", "PnP needs at least 6 inliers"));
        }
        let t = &self.triangulation;
        if !(t.max_error_px.is_finite()
            && t.max_error_px > 0.0
            && t.min_angle_deg.is_finite()
            && t.min_angle_deg >= 0.0)
        {
            return Err(Error::option("triangulation", "error must be positive, angle non-negative"));
        }
        if !(self.final_outlier_factor > 0.0 && self.final_outlier_floor_px >= 0.0) {
            return Err(Error::option(
                "final_outlier_factor/final_outlier_floor_px",
                "the factor must be positive, the floor non-negative",
            ));
        }
        self.bundle.validate()
    }
}

/// A verified image pair.
#[derive(Debug, Clone)]
pub struct VerifiedPair {
    /// First image.
    pub i: usize,
    /// Second image.
    pub j: usize,
    /// Its geometry.
    pub geometry: TwoViewGeometry,
}

/// What the mapper did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct MapperSummary {
    /// The initial pair (image indices).
    pub initial_pair: Option<(usize, usize)>,
    /// Median triangulation angle of the initial pair (degrees).
    pub initial_angle_deg: f64,
    /// Images in registration order.
    pub registration_order: Vec<usize>,
    /// Images that could not be registered.
    pub unregistered: Vec<usize>,
    /// Bundle adjustments run.
    pub bundle_adjustments: usize,
    /// The final global bundle adjustment.
    pub final_bundle: Option<BundleSummary>,
    /// Threshold of the last outlier filter (px) and the observations it removed.
    pub final_outliers: (f64, usize),
}

/// Runs incremental mapping on `rec` (cameras and images with keypoints, nothing registered yet).
///
/// # Errors
/// [`Error::Reconstruction`] when no initial pair is found; [`Error::OpenCv`] or [`Error::Option`] otherwise.
pub fn map(
    rec: &mut Reconstruction,
    tracks: &[Vec<Observation>],
    pairs: &[VerifiedPair],
    options: &MapperOptions,
    progress: &dyn Fn(usize, usize),
) -> Result<MapperSummary> {
    options.validate()?;
    let mut mapper = Mapper::new(rec, tracks, options);
    let mut summary = MapperSummary::default();
    let (a, b, angle) = mapper.initialise(pairs)?;
    summary.initial_pair = Some((a, b));
    summary.initial_angle_deg = angle;
    summary.registration_order = vec![a, b];
    summary.bundle_adjustments += 1;
    progress(2, mapper.rec.images.len());

    let mut failed: Vec<usize> = Vec::new();
    let mut relaxed = false;
    loop {
        let candidates = mapper.next_candidates(&failed);
        let mut registered = None;
        for i in candidates {
            let min_inliers =
                if relaxed { options.relaxed_min_inliers } else { options.registration.min_inliers };
            if mapper.register(i, min_inliers)? {
                registered = Some(i);
                break;
            }
            failed.push(i);
        }
        match registered {
            Some(i) => {
                summary.registration_order.push(i);
                failed.clear();
                mapper.triangulate_image(i);
                summary.bundle_adjustments += mapper.adjust_after(i)?;
                progress(summary.registration_order.len(), mapper.rec.images.len());
            }
            None if !relaxed && !failed.is_empty() => {
                relaxed = true;
                failed.clear();
            }
            None => break,
        }
    }
    // Final: retriangulate everything, then a global adjustment with the intrinsics refined.
    mapper.retriangulate();
    let final_bundle = mapper.global(true)?;
    mapper.rec.filter(options.triangulation.max_error_px, options.triangulation.min_angle_deg);
    let mut final_bundle = if mapper.rec.points.is_empty() { final_bundle } else { mapper.global(true)? };
    summary.bundle_adjustments += 2;
    // Observations far out in the tail of the errors (mismatches that the 4-pixel gate let through) pull the
    // cameras more than all the others together once the keypoints agree to a few hundredths of a pixel.
    if let Some(median) = mapper.rec.median_observation_error() {
        let threshold = (options.final_outlier_factor * median)
            .max(options.final_outlier_floor_px)
            .min(options.triangulation.max_error_px);
        let removed = mapper.rec.filter(threshold, options.triangulation.min_angle_deg);
        summary.final_outliers = (threshold, removed);
        if removed > 0 && !mapper.rec.points.is_empty() {
            final_bundle = mapper.global(true)?;
            summary.bundle_adjustments += 1;
        }
    }
    mapper.rec.update_errors();
    summary.final_bundle = Some(final_bundle);
    summary.unregistered =
        (0..mapper.rec.images.len()).filter(|&i| !mapper.rec.images[i].is_registered()).collect();
    Ok(summary)
}

struct Mapper<'a> {
    rec: &'a mut Reconstruction,
    tracks: &'a [Vec<Observation>],
    /// Per image and keypoint: its track.
    track_of: Vec<Vec<Option<u32>>>,
    options: &'a MapperOptions,
}

impl<'a> Mapper<'a> {
    fn new(rec: &'a mut Reconstruction, tracks: &'a [Vec<Observation>], options: &'a MapperOptions) -> Self {
        let mut track_of: Vec<Vec<Option<u32>>> =
            rec.images.iter().map(|im| vec![None; im.keypoints.len()]).collect();
        for (t, track) in tracks.iter().enumerate() {
            for o in track {
                track_of[o.image][o.keypoint] = Some(t as u32);
            }
        }
        Self { rec, tracks, track_of, options }
    }

    fn normalised(&self, o: Observation) -> Point2<f64> {
        let image = &self.rec.images[o.image];
        Point2::from(self.rec.cameras[image.camera].unproject(&image.keypoints[o.keypoint]))
    }

    /// Tries pairs by inlier count under thresholds relaxed step by step.
    fn initialise(&mut self, pairs: &[VerifiedPair]) -> Result<(usize, usize, f64)> {
        let mut order: Vec<&VerifiedPair> =
            pairs.iter().filter(|p| p.geometry.config != TwoViewConfig::Degenerate).collect();
        // Non-planar pairs first, then by inliers.
        order.sort_by_key(|p| {
            (p.geometry.config == TwoViewConfig::Planar, std::cmp::Reverse(p.geometry.inliers.len()))
        });
        if order.is_empty() {
            return Err(Error::reconstruction(
                "no image pair shares enough verified matches",
                "take photos with more overlap (each photo should show most of what the previous one shows)",
            ));
        }
        let mut best_seen = (0usize, 0.0f64);
        for &angle in &self.options.init_angles_deg {
            for &min_points in &self.options.init_min_points {
                for pair in &order {
                    if pair.geometry.inliers.len() < min_points {
                        continue;
                    }
                    if let Some(median) = self.try_pair(pair, angle, min_points)? {
                        return Ok((pair.i, pair.j, median));
                    }
                    let n = self.rec.points.len();
                    if n > best_seen.0 {
                        best_seen.0 = n;
                    }
                    self.reset();
                }
            }
        }
        Err(Error::reconstruction(
            format!("no initial image pair: the best pair triangulated {} points", best_seen.0),
            "add photos from positions between the existing ones, or walk further around the heap between shots",
        ))
    }

    fn reset(&mut self) {
        let ids: Vec<u64> = self.rec.points.keys().copied().collect();
        for id in ids {
            self.rec.delete_point(id);
        }
        for image in &mut self.rec.images {
            image.cam_from_world = None;
        }
    }

    /// Builds the two-view model of a pair; `Some(median angle)` when it passes.
    fn try_pair(&mut self, pair: &VerifiedPair, min_angle: f64, min_points: usize) -> Result<Option<f64>> {
        let (i, j) = (pair.i, pair.j);
        let n1: Vec<Point2<f64>> = pair
            .geometry
            .inliers
            .iter()
            .map(|m| self.normalised(Observation { image: i, keypoint: m.a as usize }))
            .collect();
        let n2: Vec<Point2<f64>> = pair
            .geometry
            .inliers
            .iter()
            .map(|m| self.normalised(Observation { image: j, keypoint: m.b as usize }))
            .collect();
        let focal = self.rec.cameras[self.rec.images[i].camera].focal_px;
        let rel = relative_pose(&n1, &n2, self.options.registration.max_error_px.min(4.0) / focal)?;
        if rel.in_front.iter().filter(|&&b| b).count() < min_points {
            return Ok(None);
        }
        self.rec.images[i].cam_from_world = Some(Isometry3::identity());
        self.rec.images[j].cam_from_world =
            Some(Isometry3::from_parts(Translation3::from(rel.translation), rel.rotation));
        // Triangulate the tracks through both images.
        let mut angles = Vec::new();
        for k in 0..self.rec.images[i].keypoints.len() {
            let Some(t) = self.track_of[i][k] else { continue };
            if !self.tracks[t as usize].iter().any(|o| o.image == j) {
                continue;
            }
            if self.triangulate_track(t as usize).is_some()
                && let Some(id) = self.rec.images[i].point_of[k]
            {
                angles.push(self.rec.triangulation_angle_deg(&self.rec.points[&id]));
            }
        }
        if angles.len() < min_points {
            return Ok(None);
        }
        angles.sort_by(f64::total_cmp);
        let median = angles[angles.len() / 2];
        if median < min_angle {
            return Ok(None);
        }
        self.global(false)?;
        self.rec.filter(self.options.triangulation.max_error_px, self.options.triangulation.min_angle_deg);
        Ok((self.rec.points.len() >= min_points).then_some(median))
    }

    /// Triangulates a track from its registered observations when it has no point yet; returns the point id.
    fn triangulate_track(&mut self, t: usize) -> Option<u64> {
        let track = &self.tracks[t];
        if track.iter().any(|o| self.rec.images[o.image].point_of[o.keypoint].is_some()) {
            return None;
        }
        let obs: Vec<Observation> =
            track.iter().copied().filter(|o| self.rec.images[o.image].is_registered()).collect();
        if obs.len() < 2 {
            return None;
        }
        let views: Vec<View> = obs
            .iter()
            .filter_map(|&o| {
                Some(View {
                    cam_from_world: self.rec.images[o.image].cam_from_world?,
                    normalised: self.normalised(o).coords,
                })
            })
            .collect();
        let x = triangulate(&views)?;
        let opts = &self.options.triangulation;
        let good: Vec<Observation> = obs
            .into_iter()
            .filter(|&o| self.rec.observation_error(&x, o).is_some_and(|e| e <= opts.max_error_px))
            .collect();
        if good.len() < 2 {
            return None;
        }
        let poses: Vec<Isometry3<f64>> =
            good.iter().filter_map(|o| self.rec.images[o.image].cam_from_world).collect();
        if max_angle_deg(&x, &poses) < opts.min_angle_deg {
            return None;
        }
        // Colours come from the photos once mapping is done.
        Some(self.rec.add_point(x, [128, 128, 128], good))
    }

    /// Unregistered images not in `skip`, most visible points first.
    fn next_candidates(&self, skip: &[usize]) -> Vec<usize> {
        let mut scored: Vec<(usize, usize)> = (0..self.rec.images.len())
            .filter(|i| !self.rec.images[*i].is_registered() && !skip.contains(i))
            .map(|i| (self.visible_points(i).len(), i))
            .filter(|(n, _)| *n >= 6)
            .collect();
        scored.sort_by(|a, b| b.cmp(a));
        scored.into_iter().map(|(_, i)| i).collect()
    }

    /// `(keypoint, point id)` of image `i`'s keypoints whose tracks have a point.
    fn visible_points(&self, i: usize) -> Vec<(usize, u64)> {
        let mut out = Vec::new();
        for (k, t) in self.track_of[i].iter().enumerate() {
            let Some(t) = t else { continue };
            if let Some(id) =
                self.tracks[*t as usize].iter().find_map(|o| self.rec.images[o.image].point_of[o.keypoint])
            {
                out.push((k, id));
            }
        }
        out
    }

    fn register(&mut self, i: usize, min_inliers: usize) -> Result<bool> {
        let corr = self.visible_points(i);
        let camera = self.rec.cameras[self.rec.images[i].camera];
        let world: Vec<_> = corr.iter().map(|(_, id)| self.rec.points[id].point_in_world).collect();
        let pixels: Vec<_> = corr.iter().map(|(k, _)| self.rec.images[i].keypoints[*k]).collect();
        let opts = RegistrationOptions { min_inliers, ..self.options.registration.clone() };
        let Some(pose) = estimate_pose(&camera, &world, &pixels, &opts)? else { return Ok(false) };
        self.rec.images[i].cam_from_world = Some(pose.cam_from_world);
        for ((k, id), inlier) in corr.iter().zip(&pose.inliers) {
            if *inlier {
                self.rec.add_observation(*id, Observation { image: i, keypoint: *k });
            }
        }
        bundle_adjust(self.rec, &BundleConfig::pose_only(i), &self.options.bundle)?;
        Ok(true)
    }

    /// Continues the tracks through a newly registered image and triangulates those that now can be.
    fn triangulate_image(&mut self, i: usize) {
        let max_error = self.options.triangulation.max_error_px;
        for k in 0..self.rec.images[i].keypoints.len() {
            if self.rec.images[i].point_of[k].is_some() {
                continue;
            }
            let Some(t) = self.track_of[i][k] else { continue };
            let existing =
                self.tracks[t as usize].iter().find_map(|o| self.rec.images[o.image].point_of[o.keypoint]);
            match existing {
                Some(id) => {
                    let o = Observation { image: i, keypoint: k };
                    let x = self.rec.points[&id].point_in_world;
                    if self.rec.observation_error(&x, o).is_some_and(|e| e <= max_error) {
                        self.rec.add_observation(id, o);
                    }
                }
                None => {
                    self.triangulate_track(t as usize);
                }
            }
        }
    }

    /// Tracks with enough registered observations and no point get one.
    fn retriangulate(&mut self) {
        for t in 0..self.tracks.len() {
            self.triangulate_track(t);
        }
        // Observations of registered images on tracks whose point exists but missed them.
        for i in self.rec.registered() {
            self.triangulate_image(i);
        }
    }

    fn global(&mut self, final_pass: bool) -> Result<BundleSummary> {
        let mut config = BundleConfig::global(self.rec);
        config.refine_focal = config.images.len() >= self.options.refine_focal_from;
        if final_pass {
            config.refine_distortion = self.options.refine_distortion;
            config.refine_principal_point = self.options.refine_principal_point;
        }
        bundle_adjust(self.rec, &config, &self.options.bundle)
    }

    /// Local adjustment around image `i` (or global while the model is small), then filtering; returns the
    /// number of adjustments run.
    fn adjust_after(&mut self, i: usize) -> Result<usize> {
        let registered = self.rec.registered();
        let opts = &self.options.triangulation;
        if registered.len() <= self.options.local_ba_images + 1 {
            self.global(false)?;
        } else {
            // The images sharing most points with `i` move; the rest hold the gauge.
            let mut shared = vec![0usize; self.rec.images.len()];
            for id in self.rec.images[i].point_of.iter().flatten() {
                for o in &self.rec.points[id].track {
                    shared[o.image] += 1;
                }
            }
            let mut neighbours: Vec<usize> =
                registered.iter().copied().filter(|&j| j != i && shared[j] > 0).collect();
            neighbours.sort_by_key(|&j| std::cmp::Reverse(shared[j]));
            neighbours.truncate(self.options.local_ba_images);
            neighbours.push(i);
            let config = BundleConfig { images: neighbours, refine_focal: false, ..Default::default() };
            bundle_adjust(self.rec, &config, &self.options.bundle)?;
        }
        self.rec.filter(opts.max_error_px, opts.min_angle_deg);
        // A global pass every time the model has grown by a fifth keeps drift down.
        let n = registered.len();
        if n > self.options.local_ba_images + 1 && n.is_multiple_of(5) {
            self.global(false)?;
            self.rec.filter(opts.max_error_px, opts.min_angle_deg);
            return Ok(2);
        }
        Ok(1)
    }
}
