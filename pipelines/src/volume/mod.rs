//! Photos of one heap → its metric volume (the garbage paper's whole pipeline): structure from motion with a
//! metric scale → dense stereo → the heap cropped with a ring of ground → its unseen side completed → a surface →
//! the volume above the refitted ground, with a 95 % interval from the ground fit (bootstrap), the scale and the
//! completion; advice on what photo to add; the outputs and a one-page sheet.

mod advice;
mod camera_height;
mod heap_cloud;
mod report;
pub mod scale_cues;
mod set_scale;
pub mod sheet;

use std::path::{Path, PathBuf};
use std::time::Instant;

use heapscan_meshvol::heap_completion::Fill;
use heapscan_meshvol::heap_crop::plane_frame;
use heapscan_meshvol::io::write_mesh;
use heapscan_meshvol::{
    BallPivotingOptions, CompletionOptions, PoissonOptions, SurfaceMethod, bootstrap_ground_volumes,
    complete_heap_within, coverage, crop_heap, reconstruct_surface, topology, volume_above,
};
use heapscan_pointcloud::geo::enu_to_geo;
use heapscan_pointcloud::io::write_atomic;
use heapscan_pointcloud::nalgebra::{Point3, Vector3};
use heapscan_pointcloud::ops::voxel_downsample;
use heapscan_pointcloud::{CloudFormat, ColorImage, PointCloud, TriangleMesh};
use heapscan_segnet::heap_region::{Finder, FinderKind};
use heapscan_sfm::dense::{DenseInput, DenseOptions, DenseResult, densify};
use heapscan_sfm::photo::Photo;
use heapscan_sfm::{HOLD_TABLE_FOCAL_BELOW, SfmOptions, SfmResult, read_photo_dir, reconstruct, write_model};

pub use heapscan_sfm::sheet::{FLAT_OBJECTS, FlatObject};
pub use scale_cues::{CameraHeightPrior, CueKind, FusedScale, ScaleCue};

pub use report::{
    HeapReport, Interval, PhotoBox, PhotoCounts, PointCounts, SfmSection, StageSeconds, SurfaceReport,
    TruthComparison, Uncertainty, Units,
};

use crate::progress::Progress;
use crate::{Error, Result};

/// Two-sided 95 % normal quantile for the interval.
pub(crate) const Z95: f64 = 1.959_964;
/// Relative standard deviation of the completed (hidden) side's volume beyond its priors' disagreement: the
/// completion guesses what no photo saw. Calibrated with [`SURFACE_REL_STD`] on 20 `heap` captures measured with
/// the marker, whose errors are the completion's and the surface's (BENCHMARKS.md, "Scale without a marker"):
/// the log errors over the interval's standard deviation have an RMS of 0.9 there.
pub const HIDDEN_VOLUME_REL_STD: f64 = 0.10;
/// [`HIDDEN_VOLUME_REL_STD`] for a heap against a wall: what lies between the seen front and the wall is less
/// bound by the seen foot, and the fill comes out low there (on ten `heap --wall` captures measured with the
/// marker, seeds 101–110 of `ci/scale_modes.sh`'s wall mode, every error negative, −2 to −17 %, median −9 %).
/// Chosen on those ten, the intervals recomputed from their reports' parts by hand: the log errors over the
/// interval's standard deviation have an RMS of 1.17 at 0.2 and 0.86 at 0.3 (1.65 with
/// [`HIDDEN_VOLUME_REL_STD`], 7 of 10 covered); seeds 111–120 with it: 10 of 10 covered, RMS 0.69.
pub const WALL_HIDDEN_VOLUME_REL_STD: f64 = 0.25;
/// Relative standard deviation of the volume from dense stereo and the surface, calibrated with
/// [`HIDDEN_VOLUME_REL_STD`].
pub const SURFACE_REL_STD: f64 = 0.02;

/// Find the heap in each photo before structure from motion, which then detects features only in the grown box.
#[derive(Debug, Clone, PartialEq)]
pub struct RegionOptions {
    /// Which finder.
    pub finder: FinderKind,
    /// Its trained model (every finder but edge density has one).
    pub model: Option<PathBuf>,
    /// Context kept around the heap region, as a share of its size on every side.
    pub margin: f64,
}

/// How one heap is measured. `Default` is `heapscan volume`'s defaults.
#[derive(Debug, Clone)]
pub struct VolumeOptions {
    /// Side (m) of the printed square marker placed by the heap, if one was: it sets the scale (otherwise GPS
    /// does).
    pub marker_size_m: Option<f64>,
    /// Surface method (screened Poisson by default).
    pub surface: SurfaceMethod,
    /// Poisson octree depth (8).
    pub poisson_depth: u32,
    /// Samples the surface is made from: the cropped dense cloud is thinned to about this many (40 000).
    pub surface_points: usize,
    /// Bootstrap rounds of the ground fit for the interval (100).
    pub bootstrap: usize,
    /// The prior that completes the side no photo saw; `None` counts only what the photos show (smooth).
    pub completion: Option<Fill>,
    /// Dense stereo (its defaults: 480 px, 5 iterations, 4 sources).
    pub dense: DenseOptions,
    /// The heap finder before structure from motion (none by default).
    pub region: Option<RegionOptions>,
    /// Refine the focal length in bundle adjustment even with fewer than [`HOLD_TABLE_FOCAL_BELOW`] photos
    /// whose EXIF gives it through the sensor table (held by default).
    pub refine_focal: bool,
    /// Fail with [`Error::NoMetricScale`] instead of reporting a volume in cubed model units.
    pub require_metric_scale: bool,
    /// The photographer's camera height, a scale cue; `None` leaves it out.
    pub camera_height: Option<CameraHeightPrior>,
    /// Flat objects of known size searched for on the ground by the heap (all of them by default; empty: none).
    pub objects: Vec<FlatObject>,
}

impl Default for VolumeOptions {
    fn default() -> Self {
        Self {
            marker_size_m: None,
            surface: SurfaceMethod::Poisson,
            poisson_depth: 8,
            surface_points: 40_000,
            bootstrap: 100,
            completion: Some(Fill::Smooth),
            dense: DenseOptions::default(),
            region: None,
            refine_focal: false,
            require_metric_scale: false,
            camera_height: Some(CameraHeightPrior::default()),
            objects: FLAT_OBJECTS.to_vec(),
        }
    }
}

impl VolumeOptions {
    /// Rejects nonsense before any work starts.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] naming the option; the dense options' own errors.
    pub fn validate(&self) -> Result<()> {
        if let Some(m) = self.marker_size_m
            && !(m > 0.01 && m < 5.0)
        {
            return Err(Error::option(
                "marker_size_m",
                format!("{m}: a marker's side must be between 0.01 and 5 m"),
            ));
        }
        if !(4..=12).contains(&self.poisson_depth) {
            return Err(Error::option("poisson_depth", format!("{}: must be in 4..=12", self.poisson_depth)));
        }
        if !(100..=10_000_000).contains(&self.surface_points) {
            return Err(Error::option(
                "surface_points",
                format!("{}: must be in 100..=10000000", self.surface_points),
            ));
        }
        if !(10..=100_000).contains(&self.bootstrap) {
            return Err(Error::option(
                "bootstrap",
                format!(
                    "{}: must be in 10..=100000 rounds (fewer cannot bound a 95 % interval)",
                    self.bootstrap
                ),
            ));
        }
        if let Some(r) = &self.region {
            if !(r.margin.is_finite() && (0.0..=2.0).contains(&r.margin)) {
                return Err(Error::option("region margin", format!("{}: must be in 0..=2", r.margin)));
            }
            if r.finder.needs_model() && r.model.is_none() {
                return Err(Error::option(
                    "region model",
                    format!("the {} finder needs a trained model (`heapscan heap-region train`)", r.finder),
                ));
            }
        }
        if let Some(h) = &self.camera_height {
            h.validate()?;
        }
        self.dense.validate()?;
        Ok(())
    }

    /// Structure from motion's options: the marker, and the focal-length policy.
    pub fn sfm_options(&self) -> SfmOptions {
        SfmOptions {
            marker_size_m: self.marker_size_m,
            hold_table_focal_below: if self.refine_focal { 0 } else { HOLD_TABLE_FOCAL_BELOW },
            ..SfmOptions::default()
        }
    }
}

/// What [`measure_heap`] gives: the report, and what the outputs and the sheet are made of.
pub struct HeapMeasurement {
    /// The report.
    pub report: HeapReport,
    /// Photos as read.
    pub photos: Vec<Photo>,
    /// Structure from motion.
    pub sfm: SfmResult,
    /// Dense stereo.
    pub dense: DenseResult,
    /// The dense points over the heap and its ring of ground.
    pub cropped: PointCloud,
    /// The surface.
    pub mesh: TriangleMesh,
}

/// The id of the heap photographed in `images`: the folder's name, or its parent's when the folder is called
/// `images` (a fixture's `<heap>/images`).
pub fn heap_id(images: &Path) -> String {
    let p = images.canonicalize().unwrap_or_else(|_| images.to_path_buf());
    let name = |p: &Path| p.file_name().map(|n| n.to_string_lossy().into_owned());
    match name(&p) {
        Some(n) if n == "images" => p.parent().and_then(name).unwrap_or(n),
        Some(n) => n,
        None => "heap".into(),
    }
}

/// Per photo, the heap region grown by the margin as a feature mask, and its box.
struct Regions {
    masks: Vec<Option<Vec<bool>>>,
    boxes: Vec<Option<PhotoBox>>,
}

/// The heap region of each photo grown by the margin.
fn find_regions(
    photos: &[Photo],
    options: &RegionOptions,
    warnings: &mut Vec<String>,
    progress: &dyn Progress,
) -> Result<Regions> {
    let finder = Finder::load(options.finder, options.model.as_deref())?;
    progress.begin("heap region", Some(photos.len() as u64));
    let mut masks = Vec::with_capacity(photos.len());
    let mut boxes = Vec::with_capacity(photos.len());
    for (k, p) in photos.iter().enumerate() {
        let pixels: Vec<[u8; 3]> = p.rgb.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let image = ColorImage::from_pixels(p.width, p.height, pixels)?;
        match finder.find(&image)? {
            Some(r) => {
                let [x, y, w, h] = r.with_margin(options.margin).bbox;
                let mask = (0..p.height)
                    .flat_map(|v| (0..p.width).map(move |u| u >= x && u < x + w && v >= y && v < y + h))
                    .collect();
                masks.push(Some(mask));
                boxes.push(Some(PhotoBox { x, y, width: w, height: h }));
            }
            None => {
                let w = format!("{}: no heap found; features from the whole photo", p.name);
                progress.warn(&w);
                warnings.push(w);
                masks.push(None);
                boxes.push(None);
            }
        }
        progress.advance(k as u64 + 1);
    }
    progress.end();
    Ok(Regions { masks, boxes })
}

fn points_f64(cloud: &PointCloud) -> Vec<Point3<f64>> {
    cloud.positions.iter().map(|p| p.cast::<f64>()).collect()
}

/// Measures the heap photographed in `images` (a folder of photos in capture order by name).
///
/// # Errors
/// [`Error::InvalidOption`] before any work; [`Error::BadInput`] for fewer than two readable photos;
/// [`Error::WeakCapture`] when too few register; [`Error::NoHeap`] when the dense cloud holds no heap;
/// [`Error::NoMetricScale`] when one is required and none was found; the stages' errors.
pub fn measure_heap(
    images: &Path,
    options: &VolumeOptions,
    progress: &dyn Progress,
) -> Result<HeapMeasurement> {
    options.validate()?;
    let start = Instant::now();
    let (photos, mut warnings) = read_photo_dir(images)?;
    if photos.len() < 2 {
        return Err(Error::bad_input(
            images,
            format!(
                "{} readable photo(s); a heap needs at least 3 overlapping photos around it",
                photos.len()
            ),
        ));
    }
    let (masks, regions) = match &options.region {
        Some(r) => {
            let found = find_regions(&photos, r, &mut warnings, progress)?;
            (Some(found.masks), found.boxes)
        }
        None => (None, vec![None; photos.len()]),
    };
    progress.begin("structure from motion", None);
    let sfm = reconstruct(&photos, masks.as_deref(), &options.sfm_options(), &|_, _, _| {});
    progress.end();
    let mut sfm = sfm?;
    warnings.extend(sfm.warnings.iter().cloned());
    if let Some(capture) = sfm.weak_capture() {
        return Err(Error::WeakCapture { images: images.to_path_buf(), capture });
    }
    progress.begin("scale", None);
    let t_scale = Instant::now();
    let scale_cues = set_scale::set_scale(&mut sfm, &photos, options);
    let t_scale = t_scale.elapsed().as_secs_f64();
    progress.end();
    let scale_cues = scale_cues?;
    for w in &scale_cues.warnings {
        progress.warn(w);
    }
    warnings.extend(scale_cues.warnings.iter().cloned());
    if options.require_metric_scale && !sfm.scale.source.is_metric() {
        return Err(Error::NoMetricScale { images: images.to_path_buf(), advice: advice::NO_SCALE.into() });
    }
    let rec = &sfm.reconstruction;
    let t_sfm = start.elapsed().as_secs_f64();

    let t = Instant::now();
    let input = DenseInput::from_reconstruction(rec, &photos, options.dense.max_image_size)?;
    progress.begin("depth maps", Some(input.views.len() as u64));
    let dense = densify(&input, &options.dense, &|done, _| progress.advance(done as u64));
    progress.end();
    let dense = dense?;
    warnings.extend(dense.warnings.iter().cloned());
    let t_dense = t.elapsed().as_secs_f64();

    let t = Instant::now();
    progress.begin("surface and volume", None);
    let heap_cloud::HeapCloud { points: all, kept, crop, wall } =
        heap_cloud::heap_cloud(&points_f64(&dense.cloud), rec, images)?;
    if let Some(w) = &wall {
        let warning = format!(
            "a wall stands behind the heap ({} dense points, {:.0} % of what stands on the ground, {:.2} {} \
             high): the heap is taken to end at it, and what lies on it or behind it is left out",
            w.points,
            100.0 * w.share,
            w.height_span,
            if sfm.scale.source.is_metric() { "m" } else { "model units" }
        );
        progress.warn(&warning);
        warnings.push(warning);
    }
    // The side no photo saw, completed as a height field under the free space the photos looked through, up to
    // the wall when there is one.
    let walls: Vec<heapscan_meshvol::Plane> = wall.iter().map(|w| w.plane).collect();
    let completion = match options.completion {
        Some(fill) => Some(complete_heap_within(
            &all,
            &crop.plane,
            &Point3::from(Vector3::from(crop.centre)),
            crop.equivalent_radius,
            &dense.sight_lines,
            &walls,
            &CompletionOptions { fill, ..CompletionOptions::default() },
        )?),
        None => None,
    };
    // The surface's samples: the dense points over the completion's square (the heap and ground around it),
    // thinned to about `surface_points`, and the completed cells.
    let half = completion.as_ref().map_or(1.5 * crop.equivalent_radius, |c| c.half_extent);
    let (e1, e2) = plane_frame(&crop.plane);
    let centre_v = Vector3::from(crop.centre);
    let region: Vec<usize> = (0..all.len())
        .filter(|&i| {
            let d = all[i].coords - centre_v;
            d.dot(&e1).abs() < half && d.dot(&e2).abs() < half
        })
        .map(|i| kept[i])
        .collect();
    let cropped = dense.cloud.select(&region);
    let voxel = (4.0 * half * half / options.surface_points as f64).sqrt();
    let mut samples = voxel_downsample(&cropped, voxel as f32)?;
    if let Some(c) = &completion {
        samples.positions.extend(c.samples.iter().map(|p| p.cast::<f32>()));
        if let Some(n) = &mut samples.normals {
            n.extend(c.normals.iter().map(|v| v.cast::<f32>()));
        }
        if let Some(col) = &mut samples.colors {
            col.extend(std::iter::repeat_n([255, 0, 255], c.samples.len()));
        }
    }
    let normals = samples.normals.clone().unwrap_or_default();
    let poisson_options = PoissonOptions {
        depth: options.poisson_depth,
        trim_min_density: Some(1.0),
        ..PoissonOptions::default()
    };
    let mesh = reconstruct_surface(
        &samples.positions,
        &normals,
        options.surface,
        &poisson_options,
        &BallPivotingOptions::default(),
    )?;
    let volume = volume_above(&mesh, &crop.plane);
    let boot = bootstrap_ground_volumes(&mesh, &all, &crop.ground, &crop.plane, options.bootstrap, 11);
    let ground_rel_std = if boot.len() > 1 && volume > 0.0 {
        let mean = boot.iter().sum::<f64>() / boot.len() as f64;
        (boot.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (boot.len() - 1) as f64).sqrt() / volume
    } else {
        0.0
    };
    let metric = sfm.scale.source.is_metric();
    let scale_rel_std = if metric { 3.0 * sfm.scale.scale_rel_std } else { 0.0 };
    // The hidden side's two priors bracket it (half their difference), and the guess itself is uncertain in
    // proportion to how much of the heap it makes.
    let completion_rel_std = completion.as_ref().map_or(0.0, |c| {
        let priors = 0.5 * (c.hidden_volume_priors[0] - c.hidden_volume_priors[1]).abs();
        let hidden = if wall.is_some() { WALL_HIDDEN_VOLUME_REL_STD } else { HIDDEN_VOLUME_REL_STD };
        priors.hypot(hidden * c.hidden_volume) / volume.max(1e-12)
    });
    let total = (ground_rel_std.powi(2)
        + scale_rel_std.powi(2)
        + completion_rel_std.powi(2)
        + SURFACE_REL_STD.powi(2))
    .sqrt();
    let uncertainty = Uncertainty {
        ground_rel_std,
        scale_rel_std,
        completion_rel_std,
        surface_rel_std: SURFACE_REL_STD,
        total_rel_std: total,
        interval_m3: Interval { low: volume * (-Z95 * total).exp(), high: volume * (Z95 * total).exp() },
    };
    let t_surface = t.elapsed().as_secs_f64();
    progress.end();

    let centre = Point3::from(Vector3::from(crop.centre));
    let registered = rec.registered();
    let centres: Vec<Point3<f64>> = registered.iter().filter_map(|&i| rec.images[i].centre()).collect();
    let cov = coverage(&centres, &crop.plane, &centre);
    let unregistered: Vec<String> =
        sfm.photos.iter().filter(|p| !p.registered).map(|p| p.name.clone()).collect();
    let hidden_share = completion.as_ref().map_or(0.0, |h| h.hidden_volume / volume.max(1e-12));
    let names: Vec<String> = registered.iter().map(|&i| rec.images[i].name.clone()).collect();
    let advice = advice::advice(
        cov.as_ref(),
        &names,
        hidden_share,
        &unregistered,
        sfm.scale.source,
        [scale_rel_std, completion_rel_std],
        wall.is_some(),
    );
    let gps_centre = sfm.scale.origin.as_ref().filter(|_| metric).map(|o| enu_to_geo(o, &centre.coords));
    let topo = topology(&mesh);
    let report = HeapReport {
        id: heap_id(images),
        images: images.to_path_buf(),
        volume_m3: volume,
        uncertainty,
        scale_source: sfm.scale.source,
        scale_cues,
        units: if metric { Units::Metres } else { Units::ModelUnits },
        gps_centre,
        heap: crop,
        wall,
        completion,
        photos: PhotoCounts { given: photos.len(), registered: sfm.summary.registered, unregistered },
        regions,
        coverage: cov,
        points: PointCounts {
            dense: dense.cloud.len(),
            cropped: cropped.len(),
            surface_samples: samples.len(),
        },
        surface: SurfaceReport {
            method: options.surface,
            faces: mesh.faces.len(),
            boundary_edges: topo.boundary_edges,
        },
        seconds: StageSeconds {
            sfm: t_sfm,
            scale: t_scale,
            dense: t_dense,
            surface: t_surface,
            total: start.elapsed().as_secs_f64(),
        },
        sfm: SfmSection { summary: sfm.summary.clone(), scale: sfm.scale.clone() },
        dense_views: dense.views.clone(),
        advice,
        warnings,
        truth: None,
    };
    Ok(HeapMeasurement { report, photos, sfm, dense, cropped, mesh })
}

/// The files [`HeapMeasurement::write`] writes into its folder.
pub const OUTPUT_FILES: [&str; 6] =
    ["report.json", "sheet.png", "mesh.ply", "cloud.ply", "dense.ply", "sparse/"];

impl HeapMeasurement {
    /// Writes `report.json`, `sheet.png`, `mesh.ply`, `cloud.ply` (the heap and its ring of ground), `dense.ply`
    /// (every fused point) and the COLMAP model in `sparse/` into `dir`, each file atomically.
    ///
    /// # Errors
    /// [`Error::Io`] and the writers' errors, naming the file.
    pub fn write(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        write_model(&self.sfm.reconstruction, &dir.join("sparse"))?;
        for (cloud, name) in [(&self.dense.cloud, "dense.ply"), (&self.cropped, "cloud.ply")] {
            let path = dir.join(name);
            cloud.write(&path, CloudFormat::binary_for(&path)?)?;
        }
        write_mesh(&dir.join("mesh.ply"), &self.mesh)?;
        write_json(&dir.join("report.json"), &self.report)?;
        sheet::sheet(self)?.write_png(&dir.join("sheet.png"))?;
        Ok(())
    }
}

/// Writes `value` as pretty JSON to `path`, atomically.
///
/// # Errors
/// [`Error::Io`] naming the file.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    write_atomic(path, |w| serde_json::to_writer_pretty(&mut *w, value).map_err(std::io::Error::other))
        .map_err(Error::from)
}

/// The true volume from a JSON file with a `volume_m3` field (a fixture's `truth/scene.json`).
///
/// # Errors
/// [`Error::Io`] or [`Error::BadInput`] naming the file.
pub fn read_true_volume(path: &Path) -> Result<f64> {
    #[derive(serde::Deserialize)]
    struct Truth {
        volume_m3: f64,
    }
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let t: Truth = serde_json::from_str(&text)
        .map_err(|e| Error::bad_input(path, format!("no number volume_m3: {e}")))?;
    if !(t.volume_m3.is_finite() && t.volume_m3 > 0.0) {
        return Err(Error::bad_input(path, format!("volume_m3 {} is not a positive volume", t.volume_m3)));
    }
    Ok(t.volume_m3)
}

/// The printed marker's side (m) a fixture's `truth/scene.json` records, if it placed one.
///
/// # Errors
/// [`Error::Io`] or [`Error::BadInput`] naming the file.
pub fn read_marker_size(path: &Path) -> Result<Option<f64>> {
    #[derive(serde::Deserialize)]
    struct Marker {
        size_m: f64,
    }
    #[derive(serde::Deserialize)]
    struct Scene {
        marker: Option<Marker>,
    }
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let s: Scene =
        serde_json::from_str(&text).map_err(|e| Error::bad_input(path, format!("not a heap scene: {e}")))?;
    Ok(s.marker.map(|m| m.size_m))
}
