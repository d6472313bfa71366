//! One heap, photos → volume: SfM with metric scale → dense cloud → the heap cropped with a ring of ground →
//! surface → volume above the refitted ground, with an interval from the ground fit (bootstrap) and the scale's
//! uncertainty; the outputs and a report of what went well and what photo to add.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use heapscan_meshvol::heap_crop::plane_frame;
use heapscan_meshvol::io::write_mesh;
use heapscan_meshvol::{
    BallPivotingOptions, Completion, CompletionOptions, HeapCrop, HeapCropOptions, PoissonOptions,
    ball_pivoting, bootstrap_ground_volumes, complete_heap, coverage, crop_heap, poisson, topology,
    volume_above,
};
use heapscan_pointcloud::geo::{GeoPoint, enu_to_geo};
use heapscan_pointcloud::nalgebra::{Point3, Vector3};
use heapscan_pointcloud::ops::voxel_downsample;
use heapscan_pointcloud::{ColorImage, PointCloud, TriangleMesh};
use heapscan_sfm::dense::{DenseInput, DenseResult};
use heapscan_sfm::photo::{FocalSource, Photo};
use heapscan_sfm::{SfmOptions, SfmResult, read_photo_dir, reconstruct, write_model};
use serde::Serialize;

use super::super::dense::{DenseSettings, densify_with_progress, write_cloud};
use super::super::mesh::Method;
use super::super::sfm::weak_capture;
use crate::commands::heap_region::{Finder, MethodArg};
use crate::progress::{bar, spinner};

/// Photos spread over less than this around the heap leave its far side to the surface's guess (degrees of the
/// largest empty sector).
pub const MAX_EMPTY_SECTOR_DEG: f64 = 200.0;
/// A share of the volume on the side no photo saw past which the report asks for photos of that side.
pub const MAX_HIDDEN_SHARE: f64 = 0.15;
/// Neighbouring photos farther apart than this (degrees around the heap) overlap too little.
pub const MAX_STEP_DEG: f64 = 50.0;
/// With fewer photos than this, a focal length from the phone sensor table is held in bundle adjustment.
pub const HOLD_TABLE_FOCAL_BELOW: usize = 12;
/// Two-sided 95 % normal quantile for the interval.
const Z95: f64 = 1.959_964;

/// How one heap is measured.
#[derive(Clone)]
pub struct VolumeSettings {
    /// Side (m) of the square marker in the photos, if one was placed.
    pub marker_size_m: Option<f64>,
    /// Surface method.
    pub surface: Method,
    /// Dense stereo.
    pub dense: DenseSettings,
    /// Poisson octree depth.
    pub poisson_depth: u32,
    /// Samples the surface is made from (the cropped cloud is thinned to about this many on a voxel grid).
    pub surface_points: usize,
    /// Bootstrap rounds of the ground fit.
    pub bootstrap: usize,
    /// Complete the side no photo saw (height-field fill under the seen free space).
    pub complete: bool,
    /// The prior of that fill.
    pub fill: heapscan_meshvol::heap_completion::Fill,
    /// Find the heap in each photo first (method, its model, context margin): structure from motion then
    /// detects features only inside the grown box.
    pub region: Option<(MethodArg, Option<PathBuf>, f64)>,
    /// Refine the focal length even when it comes from the sensor table and photos are few.
    pub refine_focal: bool,
    /// Write the outputs (false: only measure).
    pub write: bool,
}

/// The volume's uncertainty, as relative standard deviations and a 95 % interval.
#[derive(Debug, Clone, Serialize)]
pub struct Uncertainty {
    /// From the ground fit (bootstrap of the ring's points).
    pub ground_rel_std: f64,
    /// From the scale (three times the scale's relative standard deviation: volume goes with its cube).
    pub scale_rel_std: f64,
    /// From the completed hidden side: half the difference of its two priors' volumes.
    pub completion_rel_std: f64,
    /// Combined.
    pub total_rel_std: f64,
    /// 95 % interval (m³), log-normal.
    pub interval_m3: [f64; 2],
}

/// Everything measured for one heap.
#[derive(Debug, Clone, Serialize)]
pub struct HeapReport {
    /// The heap's id (folder name or manifest entry).
    pub id: String,
    /// Folder of photos.
    pub images: PathBuf,
    /// Volume above the ground (m³, or cubed model units without a scale).
    pub volume_m3: f64,
    /// Its uncertainty.
    pub uncertainty: Uncertainty,
    /// `marker`, `gps`, or `none`.
    pub scale_source: String,
    /// Units of lengths: `m` or `model units`.
    pub units: String,
    /// Where the heap is (GPS), when the model has a GPS origin.
    pub gps_centre: Option<GeoPoint>,
    /// The heap's footprint and height.
    pub heap: HeapCrop,
    /// The completed hidden side.
    pub completion: Option<Completion>,
    /// Photos given / registered, and those left out.
    pub photos: PhotoCounts,
    /// The heap region found in each photo (`[x, y, w, h]` with the margin), when a finder was used.
    pub regions: Vec<Option<[u32; 4]>>,
    /// Where around the heap the photos are.
    pub coverage: Option<heapscan_meshvol::Coverage>,
    /// Dense cloud points (whole / cropped / surface samples).
    pub points: [usize; 3],
    /// Surface: method, faces, watertight.
    pub surface: SurfaceReport,
    /// Seconds: SfM, dense, surface and volume, total.
    pub seconds: [f64; 4],
    /// What a person should know, and what photo to add.
    pub advice: Vec<String>,
    /// Warnings of the stages.
    pub warnings: Vec<String>,
}

/// Photo counts.
#[derive(Debug, Clone, Serialize)]
pub struct PhotoCounts {
    /// Photos read.
    pub given: usize,
    /// Registered in the model.
    pub registered: usize,
    /// Names of those not registered.
    pub unregistered: Vec<String>,
}

/// The surface made.
#[derive(Debug, Clone, Serialize)]
pub struct SurfaceReport {
    /// `poisson` or `bpa`.
    pub method: String,
    /// Triangles.
    pub faces: usize,
    /// Boundary edges (the open foot of the heap surface has some).
    pub boundary_edges: usize,
}

/// What [`measure_heap`] keeps for the sheet.
pub struct HeapOutcome {
    /// The report.
    pub report: HeapReport,
    /// Photos as read.
    pub photos: Vec<Photo>,
    /// SfM.
    pub sfm: SfmResult,
    /// Dense stereo.
    pub dense: DenseResult,
    /// Cropped cloud.
    pub cropped: PointCloud,
    /// Surface.
    pub mesh: TriangleMesh,
}

fn points_f64(cloud: &PointCloud) -> Vec<Point3<f64>> {
    cloud.positions.iter().map(|p| p.cast::<f64>()).collect()
}

/// Per photo, the heap region grown by a margin as a feature mask, and its box (`[x, y, w, h]`).
struct Regions {
    masks: Vec<Option<Vec<bool>>>,
    boxes: Vec<Option<[u32; 4]>>,
}

/// The heap region of each photo, grown by `margin`.
fn find_regions(
    photos: &[Photo],
    method: MethodArg,
    model: Option<&Path>,
    margin: f64,
    warnings: &mut Vec<String>,
) -> Result<Regions> {
    let finder = Finder::new(method, model)?;
    let pb = bar(photos.len() as u64, "heap region");
    let mut masks = Vec::with_capacity(photos.len());
    let mut boxes = Vec::with_capacity(photos.len());
    for p in photos {
        let pixels: Vec<[u8; 3]> = p.rgb.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let image = ColorImage::from_pixels(p.width, p.height, pixels)?;
        match finder.find(&image)? {
            Some(r) => {
                let [x, y, w, h] = r.with_margin(margin).bbox;
                let mask = (0..p.height)
                    .flat_map(|v| (0..p.width).map(move |u| u >= x && u < x + w && v >= y && v < y + h))
                    .collect();
                masks.push(Some(mask));
                boxes.push(Some([x, y, w, h]));
            }
            None => {
                warnings.push(format!("{}: no heap found; features from the whole photo", p.name));
                masks.push(None);
                boxes.push(None);
            }
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok(Regions { masks, boxes })
}

/// Measures the heap photographed in `images`; writes the outputs into `out` when `settings.write`.
///
/// # Errors
/// No photos, a capture too weak to register, no heap found, or files that cannot be written; each names what
/// to do.
pub fn measure_heap(id: &str, images: &Path, out: &Path, settings: &VolumeSettings) -> Result<HeapOutcome> {
    let start = Instant::now();
    let (photos, mut warnings) =
        read_photo_dir(images).with_context(|| format!("reading photos from {}", images.display()))?;
    if photos.len() < 2 {
        bail!(
            "{}: {} readable photo(s); a heap needs at least 3 overlapping photos around it",
            images.display(),
            photos.len()
        );
    }
    let mut sfm_options = SfmOptions { marker_size_m: settings.marker_size_m, ..SfmOptions::default() };
    // A focal length from the phone sensor table is held with few photos: there bundle adjustment trades focal
    // length against depth (measured on 5 fixture seeds: scale error 2.9 % → 1.9 % mean, 8.1 % → 4.9 % worst).
    let from_table =
        photos.iter().all(|p| p.metadata.focal_px(p.width, p.height).1 == FocalSource::SensorTable);
    if from_table && photos.len() < HOLD_TABLE_FOCAL_BELOW && !settings.refine_focal {
        sfm_options.mapper.refine_focal_from = usize::MAX;
    }
    let (masks, regions) = match &settings.region {
        Some((method, model, margin)) => {
            let r = find_regions(&photos, *method, model.as_deref(), *margin, &mut warnings)?;
            (Some(r.masks), r.boxes)
        }
        None => (None, vec![None; photos.len()]),
    };
    let pb = spinner("structure from motion");
    let sfm = reconstruct(&photos, masks.as_deref(), &sfm_options, &|_, _, _| {});
    pb.finish_and_clear();
    let sfm = sfm.with_context(|| format!("reconstructing from {}", images.display()))?;
    warnings.extend(sfm.warnings.iter().cloned());
    if let Some(why) = weak_capture(&sfm) {
        bail!("{why}");
    }
    let rec = &sfm.reconstruction;
    let t_sfm = start.elapsed().as_secs_f64();

    let t = Instant::now();
    let dense_options = settings.dense.options();
    dense_options.validate()?;
    let input = DenseInput::from_reconstruction(rec, &photos, dense_options.max_image_size)?;
    let dense = densify_with_progress(&input, &dense_options)?;
    warnings.extend(dense.warnings.iter().cloned());
    let t_dense = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let all = points_f64(&dense.cloud);
    let crop = crop_heap(&all, rec.viewing_centre(), &HeapCropOptions::default())
        .with_context(|| format!("finding the heap in the dense cloud of {}", images.display()))?;
    // The side no photo saw, completed as a height field under the free space the photos looked through.
    let completion = if settings.complete {
        Some(complete_heap(
            &all,
            &crop.plane,
            &Point3::from(Vector3::from(crop.centre)),
            crop.equivalent_radius,
            &dense.sight_lines,
            &CompletionOptions { fill: settings.fill, ..CompletionOptions::default() },
        )?)
    } else {
        None
    };
    // The surface's samples: the dense points over the completion's square (the heap and ground around it), thinned
    // to about `surface_points`, and the completed cells.
    let half = completion.as_ref().map_or(1.5 * crop.equivalent_radius, |c| c.half_extent);
    let (e1, e2) = plane_frame(&crop.plane);
    let centre_v = Vector3::from(crop.centre);
    let region: Vec<usize> = (0..all.len())
        .filter(|&i| {
            let d = all[i].coords - centre_v;
            d.dot(&e1).abs() < half && d.dot(&e2).abs() < half
        })
        .collect();
    let cropped = dense.cloud.select(&region);
    let voxel = (4.0 * half * half / settings.surface_points.max(100) as f64).sqrt();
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
    let mesh = match settings.surface {
        Method::Poisson => {
            let options = PoissonOptions {
                depth: settings.poisson_depth,
                trim_min_density: Some(1.0),
                ..PoissonOptions::default()
            };
            poisson(&samples.positions, &normals, &options)?.mesh
        }
        Method::Bpa => ball_pivoting(&samples.positions, &normals, &BallPivotingOptions::default())?.mesh,
    };
    let volume = volume_above(&mesh, &crop.plane);
    let boot = bootstrap_ground_volumes(&mesh, &all, &crop.ground, &crop.plane, settings.bootstrap, 11);
    let ground_rel_std = if boot.len() > 1 && volume > 0.0 {
        let mean = boot.iter().sum::<f64>() / boot.len() as f64;
        (boot.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (boot.len() - 1) as f64).sqrt() / volume
    } else {
        0.0
    };
    let scale_rel_std = if sfm.scale.source == "none" { 0.0 } else { 3.0 * sfm.scale.scale_rel_std };
    // The hidden side's two priors bracket it: half their difference is taken as one standard deviation.
    let completion_rel_std = completion.as_ref().map_or(0.0, |c| {
        0.5 * (c.hidden_volume_priors[0] - c.hidden_volume_priors[1]).abs() / volume.max(1e-12)
    });
    let total = (ground_rel_std.powi(2) + scale_rel_std.powi(2) + completion_rel_std.powi(2)).sqrt();
    let uncertainty = Uncertainty {
        ground_rel_std,
        scale_rel_std,
        completion_rel_std,
        total_rel_std: total,
        interval_m3: [volume * (-Z95 * total).exp(), volume * (Z95 * total).exp()],
    };
    let t_surface = t.elapsed().as_secs_f64();

    // Advice: coverage around the heap, and the scale.
    let mut advice = Vec::new();
    let centre = Point3::from(Vector3::from(crop.centre));
    let registered: Vec<usize> = rec.registered();
    let centres: Vec<Point3<f64>> = registered.iter().filter_map(|&i| rec.images[i].centre()).collect();
    let cov = coverage(&centres, &crop.plane, &centre);
    if let Some(c) = &cov {
        let name = |k: usize| rec.images[registered[k]].name.clone();
        let hidden_share = completion.as_ref().map_or(0.0, |h| h.hidden_volume / volume.max(1e-12));
        if c.largest_gap_deg > MAX_EMPTY_SECTOR_DEG || hidden_share > MAX_HIDDEN_SHARE {
            advice.push(format!(
                "the photos cover {:.0}° around the heap and {:.0} % of the volume lies where none looked (completed \
                 from what was seen); for a closer figure add photos from the side facing azimuth {:.0}° (between \
                 {} and {})",
                360.0 - c.largest_gap_deg,
                100.0 * hidden_share,
                c.gap_centre_deg,
                name(c.gap_between[1]),
                name(c.gap_between[0])
            ));
        }
        let mut az: Vec<(f64, usize)> = c.azimuths_deg.iter().copied().zip(0..).collect();
        az.sort_by(|a, b| a.0.total_cmp(&b.0));
        for w in az.windows(2) {
            let step = w[1].0 - w[0].0;
            if step > MAX_STEP_DEG && step < c.largest_gap_deg {
                advice.push(format!(
                    "{} and {} are {:.0}° apart around the heap: add a photo between them",
                    name(w[0].1),
                    name(w[1].1),
                    step
                ));
            }
        }
    }
    let unregistered: Vec<String> =
        sfm.photos.iter().filter(|p| !p.registered).map(|p| p.name.clone()).collect();
    if !unregistered.is_empty() {
        advice.push(format!(
            "{} did not register: retake them overlapping their neighbours by more than half",
            unregistered.join(", ")
        ));
    }
    let units = if sfm.scale.source == "none" { "model units" } else { "m" };
    match sfm.scale.source.as_str() {
        "none" => advice.push(
            "no metric scale (no marker found and too little GPS): the volume is in cubed model units; place a \
             printed marker of known side (--marker-size) or use photos with GPS"
                .into(),
        ),
        "gps" => advice.push(format!(
            "the scale comes from phone GPS (±{:.0} % on the volume): a printed marker of known side \
             (--marker-size) makes it metric to about a per cent",
            100.0 * scale_rel_std
        )),
        _ => {}
    }
    let gps_centre = sfm
        .scale
        .origin
        .as_ref()
        .filter(|_| sfm.scale.source != "none")
        .map(|o| enu_to_geo(o, &centre.coords));
    let topo = topology(&mesh);
    let report = HeapReport {
        id: id.to_string(),
        images: images.to_path_buf(),
        volume_m3: volume,
        uncertainty,
        scale_source: sfm.scale.source.clone(),
        units: units.into(),
        gps_centre,
        heap: crop,
        completion,
        photos: PhotoCounts { given: photos.len(), registered: sfm.summary.registered, unregistered },
        regions,
        coverage: cov,
        points: [dense.cloud.len(), cropped.len(), samples.len()],
        surface: SurfaceReport {
            method: match settings.surface {
                Method::Poisson => "poisson".into(),
                Method::Bpa => "bpa".into(),
            },
            faces: mesh.faces.len(),
            boundary_edges: topo.boundary_edges,
        },
        seconds: [t_sfm, t_dense, t_surface, start.elapsed().as_secs_f64()],
        advice,
        warnings,
    };
    let outcome = HeapOutcome { report, photos, sfm, dense, cropped, mesh };
    if settings.write {
        write_outputs(&outcome, out)?;
    }
    Ok(outcome)
}

/// mesh.ply, cloud.ply (the crop), dense.ply (everything), the COLMAP model in `sparse/`.
fn write_outputs(o: &HeapOutcome, out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write_model(&o.sfm.reconstruction, &out.join("sparse"))?;
    write_cloud(&o.dense.cloud, &out.join("dense.ply"))?;
    write_cloud(&o.cropped, &out.join("cloud.ply"))?;
    let path = out.join("mesh.ply");
    write_mesh(&path, &o.mesh).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
