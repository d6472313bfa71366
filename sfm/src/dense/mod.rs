//! Dense multi-view stereo on the CPU (the third paper densifies with PMVS; this is PatchMatch stereo as COLMAP
//! and Gipuma do it): per registered view, source views chosen by baseline and overlap from the sparse points
//! ([`select`]), a depth and normal per pixel by PatchMatch with bilateral NCC ([`patch_match`]), and fusion of
//! the depth maps that agree geometrically into one coloured cloud with normals ([`fusion`]).
//!
//! Views are downscaled (`max_image_size`) and undistorted first ([`view`]); depths are in the model's units
//! (metres once the model is metric).

pub mod fusion;
mod ncc;
pub mod patch_match;
mod propagation;
pub mod select;
pub mod view;

use std::time::Instant;

use heapscan_pointcloud::PointCloud;

pub use fusion::{Fused, FusionOptions, fuse};
pub use patch_match::{DepthMap, PatchMatchOptions, patch_match};
pub use select::ViewSelection;
pub use view::{DenseInput, DenseView, SparsePoint, camera_from_colmap};

use crate::error::{Error, Result};

/// Options of [`densify`].
#[derive(Debug, Clone)]
pub struct DenseOptions {
    /// Longer side of the images stereo works on (px); photos are downscaled to it (never upscaled).
    pub max_image_size: u32,
    /// Source views per reference view.
    pub max_sources: usize,
    /// Triangulation angle (degrees) from which a shared point counts fully toward choosing a source view.
    pub good_angle_deg: f64,
    /// The sparse depth range (2nd–98th percentile) is widened by this fraction on either side.
    pub depth_margin: f64,
    /// PatchMatch.
    pub patch_match: PatchMatchOptions,
    /// Fusion.
    pub fusion: FusionOptions,
}

impl Default for DenseOptions {
    fn default() -> Self {
        Self {
            max_image_size: 480,
            max_sources: 4,
            good_angle_deg: 8.0,
            depth_margin: 0.2,
            patch_match: PatchMatchOptions::default(),
            fusion: FusionOptions::default(),
        }
    }
}

impl DenseOptions {
    /// Rejects nonsense.
    ///
    /// # Errors
    /// [`Error::Option`] naming the option.
    pub fn validate(&self) -> Result<()> {
        if !(32..=8192).contains(&self.max_image_size) {
            return Err(Error::option("max_image_size", "must be in 32..=8192 px"));
        }
        if !(1..=16).contains(&self.max_sources) {
            return Err(Error::option("max_sources", "must be in 1..=16"));
        }
        let pm = &self.patch_match;
        if pm.window_step == 0
            || pm.window_radius == 0
            || 2 * (pm.window_radius / pm.window_step) + 1 > patch_match::MAX_WINDOW_SAMPLES
        {
            return Err(Error::option(
                "window_radius/window_step",
                format!("need step ≥ 1 and at most {} samples across", patch_match::MAX_WINDOW_SAMPLES),
            ));
        }
        if !(pm.sigma_color > 0.0 && pm.sigma_spatial > 0.0) {
            return Err(Error::option("sigma_color/sigma_spatial", "must be positive"));
        }
        if !(1..=20).contains(&pm.iterations) || pm.fine_iterations > 20 {
            return Err(Error::option("iterations/fine_iterations", "must be in 1..=20 and 0..=20"));
        }
        if pm.coarse_levels > 4 {
            return Err(Error::option("coarse_levels", "must be at most 4"));
        }
        if pm.best_sources == 0 {
            return Err(Error::option("best_sources", "must be at least 1"));
        }
        let f = &self.fusion;
        if !(f.max_cost > 0.0 && f.max_cost <= 2.0) {
            return Err(Error::option("max_cost", "must be in (0, 2]"));
        }
        if f.min_views == 0 {
            return Err(Error::option("min_views", "must be at least 1"));
        }
        if !(f.max_depth_rel > 0.0 && f.max_reprojection_px > 0.0) {
            return Err(Error::option("max_depth_rel/max_reprojection_px", "must be positive"));
        }
        if f.voxel.is_some_and(|v| v.is_nan() || v <= 0.0) {
            return Err(Error::option("voxel", "must be a positive length"));
        }
        if !(0.0..1.0).contains(&self.depth_margin) {
            return Err(Error::option("depth_margin", "must be in [0, 1)"));
        }
        Ok(())
    }
}

/// What happened for one view.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DenseViewReport {
    /// Photo name.
    pub name: String,
    /// Size stereo worked at (px).
    pub size: [usize; 2],
    /// Source photos, best first.
    pub sources: Vec<String>,
    /// Depth range searched.
    pub depth_range: [f64; 2],
    /// Fraction of pixels with a cost under the fusion threshold.
    pub matched_fraction: f64,
    /// Points of this view that other views confirmed.
    pub consistent_points: usize,
    /// Seconds of PatchMatch.
    pub seconds: f64,
}

/// The result of [`densify`].
#[derive(Debug, Clone)]
pub struct DenseResult {
    /// The fused cloud (colours, normals).
    pub cloud: PointCloud,
    /// Per view.
    pub views: Vec<DenseViewReport>,
    /// The depth maps (`None` where a view had no source or depth range).
    pub maps: Vec<Option<DepthMap>>,
    /// Voxel side at which views' points merged.
    pub voxel: f64,
    /// Sight lines of the confirmed pixels: (camera centre, point), see [`Fused::sight_lines`].
    pub sight_lines: Vec<(nalgebra::Point3<f64>, nalgebra::Point3<f64>)>,
    /// Seconds of each stage.
    pub seconds: DenseSeconds,
    /// What a user should know.
    pub warnings: Vec<String>,
}

/// Seconds of dense reconstruction's stages.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct DenseSeconds {
    /// PatchMatch over every view.
    pub patch_match: f64,
    /// Fusion of the depth maps.
    pub fusion: f64,
}

/// Dense reconstruction of `input`; `progress(done, total)` after each view's depth map.
///
/// # Errors
/// [`Error::Option`] for bad options; [`Error::Reconstruction`] when no view yields a depth map or fusion keeps
/// no point.
pub fn densify(
    input: &DenseInput,
    options: &DenseOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<DenseResult> {
    options.validate()?;
    let start = Instant::now();
    let n = input.views.len();
    let mut warnings = Vec::new();
    let mut maps = Vec::with_capacity(n);
    let mut reports = Vec::with_capacity(n);
    for r in 0..n {
        let t = Instant::now();
        let sel =
            select::select_views(input, r, options.max_sources, options.good_angle_deg, options.depth_margin);
        let view = &input.views[r];
        let usable = !sel.sources.is_empty()
            && sel.depth_min.is_finite()
            && sel.depth_max > sel.depth_min
            && sel.depth_min > 0.0;
        let map = if usable {
            let mut pm = options.patch_match.clone();
            pm.seed = pm.seed.wrapping_add(r as u64);
            Some(patch_match(&input.views, r, &sel.sources, (sel.depth_min, sel.depth_max), &pm))
        } else {
            warnings.push(format!(
                "{}: no source view or depth range from the sparse points; no depth map",
                view.name
            ));
            None
        };
        let matched = map.as_ref().map_or(0.0, |m| {
            m.cost.iter().filter(|&&c| c <= options.fusion.max_cost).count() as f64
                / m.cost.len().max(1) as f64
        });
        reports.push(DenseViewReport {
            name: view.name.clone(),
            size: [view.width, view.height],
            sources: sel.sources.iter().map(|&s| input.views[s].name.clone()).collect(),
            depth_range: [sel.depth_min, sel.depth_max],
            matched_fraction: matched,
            consistent_points: 0,
            seconds: t.elapsed().as_secs_f64(),
        });
        maps.push(map);
        progress(r + 1, n);
    }
    let matching_s = start.elapsed().as_secs_f64();
    if maps.iter().all(Option::is_none) {
        return Err(Error::reconstruction(
            "no view got a depth map",
            "the photos need overlap and a sparse model with points seen by several photos",
        ));
    }
    let t = Instant::now();
    let fused = fuse(&input.views, &maps, &options.fusion)?;
    for (rep, &c) in reports.iter_mut().zip(&fused.consistent) {
        rep.consistent_points = c;
    }
    if fused.cloud.is_empty() {
        return Err(Error::reconstruction(
            "no depth was confirmed by other views",
            "add photos between the existing ones (more overlap), or lower --min-views",
        ));
    }
    Ok(DenseResult {
        cloud: fused.cloud,
        views: reports,
        maps,
        voxel: fused.voxel,
        sight_lines: fused.sight_lines,
        seconds: DenseSeconds { patch_match: matching_s, fusion: t.elapsed().as_secs_f64() },
        warnings,
    })
}
