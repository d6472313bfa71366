//! `heapscan sfm`: cameras and sparse points from overlapping photos (incremental SfM with our own bundle
//! adjustment), written as a COLMAP text model.

use heapscan_pointcloud::io::path_json::shown;
use std::path::PathBuf;
use std::sync::Mutex;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use heapscan_pointcloud::colmap::ColmapModel;
use heapscan_pointcloud::io::write_atomic;
use heapscan_sfm::bundle_adjustment::Loss;
use heapscan_sfm::evaluate::compare;
use heapscan_sfm::features::TiltDirections;
use heapscan_sfm::matching::PairSelection;
use heapscan_sfm::photo::read_feature_masks;
use heapscan_sfm::pipeline::Stage;
use heapscan_sfm::{ScaleSource, SfmOptions, read_photo_dir, reconstruct, write_model};
use indicatif::ProgressBar;
use serde_json::json;

use crate::progress::bar;

/// Which image pairs are matched.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Matcher {
    /// Capture order with a window and loop closure: O(n) pairs (the paper's choice).
    Sequential,
    /// Every pair: O(n²).
    Exhaustive,
}

/// Which directions the affine simulation compresses.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TiltArg {
    /// Along the image rows only, one view per tilt: upright photos taken walking around the heap.
    Rows,
    /// ASIFT's rotations (⌈180 t / 72⌉ views per tilt t): photos turned in any direction.
    All,
}

/// Robust loss of bundle adjustment.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LossArg {
    /// Plain least squares.
    Trivial,
    /// Huber.
    Huber,
    /// Cauchy.
    Cauchy,
    /// Soft L1.
    SoftL1,
}

/// Arguments of `heapscan sfm`.
#[derive(Args)]
pub struct SfmArgs {
    /// Folder of photos (JPEG, PNG, TIFF), taken in name order.
    #[arg(long)]
    images: PathBuf,
    /// Output folder: cameras.txt, images.txt, points3D.txt (COLMAP), points3D.ply, report.json.
    #[arg(long)]
    out: PathBuf,
    /// Which pairs to match.
    #[arg(long, value_enum, default_value = "sequential")]
    matcher: Matcher,
    /// Sequential matcher: neighbours ahead of each photo.
    #[arg(long, default_value_t = 3)]
    window: usize,
    /// Sequential matcher: photos at each end matched with the other end (a closed walk).
    #[arg(long, default_value_t = 2)]
    loop_closure: usize,
    /// Folder of detection masks, `<photo stem>.png`, non-zero where features may be found (e.g. the heap
    /// region with a margin).
    #[arg(long)]
    masks: Option<PathBuf>,
    /// Most SIFT keypoints per photo.
    #[arg(long, default_value_t = 8192)]
    max_features: usize,
    /// SIFT contrast threshold.
    #[arg(long, default_value_t = 0.02)]
    contrast_threshold: f64,
    /// Affine simulation (ASIFT): SIFT also on the photo tilted by √2^k, k from `--affine-min-tilt` up to this;
    /// 0 for plain SIFT only (faster, but views more than ~30° apart stop matching).
    #[arg(long, default_value_t = 0)]
    affine_tilt: u32,
    /// With plain SIFT: when photos stay unregistered, add the keypoints of affine-simulated views up to this
    /// tilt and map again (0: never).
    #[arg(long, default_value_t = 2)]
    affine_fallback: u32,
    /// Directions the affine simulation compresses.
    #[arg(long, value_enum, default_value = "rows")]
    affine_directions: TiltArg,
    /// Smallest k of the affine simulation's tilts √2^k (2: tilt 2 only, with `--affine-fallback 2`).
    #[arg(long, default_value_t = 2)]
    affine_min_tilt: u32,
    /// Most SIFT keypoints per affine-simulated view.
    #[arg(long, default_value_t = 4096)]
    affine_view_features: usize,
    /// Match verified pairs again along their epipolar lines, in a band of this many pixels (off by default).
    #[arg(long, value_parser = super::f64_in(0.01, 1000.0))]
    guided: Option<f64>,
    /// Plain SIFT descriptors instead of RootSIFT.
    #[arg(long)]
    no_root_sift: bool,
    /// Lowe's ratio test threshold.
    #[arg(long, default_value_t = 0.8)]
    ratio: f32,
    /// Robust loss of bundle adjustment.
    #[arg(long, value_enum, default_value = "soft-l1")]
    loss: LossArg,
    /// Scale of the robust loss (px).
    #[arg(long, default_value_t = 1.0, value_parser = super::f64_in(1e-3, 1000.0))]
    loss_scale: f64,
    /// Side (m) of the printed square marker (6 × 6 cells: a 4 × 4 pattern in a black border) placed in the
    /// scene; it sets the scale, GPS then only orients the model.
    #[arg(long)]
    marker_size: Option<f64>,
    /// Known intrinsics (Open3D JSON or ROS camera_info YAML) for photos of their size, held fixed.
    #[arg(long)]
    intrinsics: Option<PathBuf>,
    /// Largest reprojection error (px) of an observation kept in the model.
    #[arg(long, default_value_t = 4.0, value_parser = super::f64_in(0.01, 1000.0))]
    max_error: f64,
    /// Hold the focal length from EXIF.
    #[arg(long)]
    fix_focal: bool,
    /// Hold the radial distortion at zero.
    #[arg(long)]
    no_distortion: bool,
    /// Map the keypoints where SIFT put them, without first bringing each track's keypoints into sub-pixel
    /// agreement by patch alignment (faster by a second or so, and 3–10 times less accurate on 8 photos).
    #[arg(long)]
    no_refine: bool,
    /// Refine the principal point too (needs many photos).
    #[arg(long)]
    refine_principal_point: bool,
    /// A COLMAP model of the true cameras to compare with (prints rotation and centre errors).
    #[arg(long)]
    truth: Option<PathBuf>,
}

/// Runs `heapscan sfm`.
pub fn run(args: &SfmArgs, json_out: bool) -> Result<()> {
    let (photos, mut warnings) = read_photo_dir(&args.images)?;
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    let n_read_warnings = warnings.len();
    let masks = args.masks.as_deref().map(|dir| read_feature_masks(dir, &photos)).transpose()?;
    let pairs = match args.matcher {
        Matcher::Sequential => {
            PairSelection::Sequential { window: args.window, loop_closure: args.loop_closure }
        }
        Matcher::Exhaustive => PairSelection::Exhaustive,
    };
    let mut options = SfmOptions { pairs, ..SfmOptions::default() };
    options.features.max_features = args.max_features;
    options.features.contrast_threshold = args.contrast_threshold;
    options.features.root_sift = !args.no_root_sift;
    options.features.affine_max_tilt = args.affine_tilt;
    options.features.affine_directions = match args.affine_directions {
        TiltArg::Rows => TiltDirections::Rows,
        TiltArg::All => TiltDirections::All,
    };
    options.features.affine_view_features = args.affine_view_features;
    options.features.affine_min_tilt = args.affine_min_tilt;
    options.matching.ratio = args.ratio;
    let s = args.loss_scale;
    options.mapper.bundle.loss = match args.loss {
        LossArg::Trivial => Loss::Trivial,
        LossArg::Huber => Loss::Huber(s),
        LossArg::Cauchy => Loss::Cauchy(s),
        LossArg::SoftL1 => Loss::SoftL1(s),
    };
    if args.fix_focal {
        options.mapper.refine_focal_from = usize::MAX;
    }
    options.mapper.refine_distortion = !args.no_distortion;
    if args.no_refine {
        options.refine = None;
    }
    options.mapper.refine_principal_point = args.refine_principal_point;
    options.marker_size_m = args.marker_size;
    options.guided_epipolar_px = args.guided;
    options.affine_fallback_tilt = args.affine_fallback;
    options.mapper.triangulation.max_error_px = args.max_error;
    if let Some(path) = &args.intrinsics {
        options.known_intrinsics = Some(heapscan_pointcloud::CameraIntrinsics::read(path)?);
    }

    let current: Mutex<Option<(Stage, ProgressBar)>> = Mutex::new(None);
    let progress = |stage: Stage, done: usize, total: usize| {
        let Ok(mut cur) = current.lock() else { return };
        if cur.as_ref().is_none_or(|(s, _)| *s != stage) {
            if let Some((_, pb)) = cur.take() {
                pb.finish_and_clear();
            }
            let label = match stage {
                Stage::Features => "features",
                Stage::Matching => "matching",
                Stage::Mapping => "registered",
            };
            *cur = Some((stage, bar(total as u64, label)));
        }
        if let Some((_, pb)) = cur.as_ref() {
            pb.set_position(done as u64);
        }
    };
    let result = reconstruct(&photos, masks.as_deref(), &options, &progress);
    if let Ok(mut cur) = current.lock()
        && let Some((_, pb)) = cur.take()
    {
        pb.finish_and_clear();
    }
    let result = result.with_context(|| format!("reconstructing from {}", args.images.display()))?;
    write_model(&result.reconstruction, &args.out)?;
    warnings.extend(result.warnings.iter().cloned());
    let comparison = match &args.truth {
        Some(dir) => {
            let truth = ColmapModel::read_text(dir)?;
            let c = compare(&result.reconstruction, &truth);
            if c.is_none() {
                warnings
                    .push(format!("fewer than 3 registered photos are in {}: no comparison", dir.display()));
            }
            c
        }
        None => None,
    };
    let report = json!({
        "images": shown(&args.images), "out": shown(&args.out),
        "summary": result.summary, "scale": result.scale, "mapper": result.mapper,
        "photos": result.photos, "pairs": result.pairs, "comparison": comparison, "warnings": warnings,
    });
    let report_path = args.out.join("report.json");
    write_atomic(&report_path, |w| {
        serde_json::to_writer_pretty(&mut *w, &report).map_err(std::io::Error::other)
    })
    .with_context(|| format!("writing {}", report_path.display()))?;
    for w in &warnings[n_read_warnings..] {
        eprintln!("warning: {w}");
    }
    let s = &result.summary;
    if let Some(why) = result.weak_capture() {
        bail!("{why}; the partial model and report.json are in {}", args.out.display());
    }
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    outln!(
        "{}: {}/{} photos registered, {} points, mean track length {:.2}, mean reprojection error {:.3} px",
        args.images.display(),
        s.registered,
        s.images,
        s.points,
        s.mean_track_length,
        s.mean_reprojection_error_px
    );
    outln!(
        "seconds: features {:.2}, matching {:.2}, mapping {:.2}",
        s.seconds.features,
        s.seconds.matching,
        s.seconds.mapping
    );
    let sc = &result.scale;
    if sc.source == ScaleSource::Gps {
        outln!(
            "scale from GPS: ×{:.4} (±{:.1} %), {} photos fit, camera–GPS rms {:.2} m",
            sc.scale,
            100.0 * sc.scale_rel_std,
            sc.inliers,
            sc.rms_m
        );
    } else if let Some(m) = &sc.marker {
        outln!(
            "scale from the marker: seen in {} photos, side {:.4} model units → ×{:.4} (±{:.2} %){}",
            m.views,
            m.side,
            sc.scale,
            100.0 * sc.scale_rel_std,
            sc.gps_scale.map_or(String::new(), |g| format!("; GPS alone gave ×{g:.4}"))
        );
    } else {
        outln!("scale: none (arbitrary units)");
    }
    if let Some(c) = comparison {
        outln!(
            "against {}: rotation error mean {:.4}° max {:.4}°, centre error mean {:.4} max {:.4} ({:.3} % of the \
             scene); the model's scale is {:+.2} % off the reference's",
            args.truth.as_ref().map_or(String::new(), |p| p.display().to_string()),
            c.rotation_error_mean_deg,
            c.rotation_error_max_deg,
            c.centre_error_mean,
            c.centre_error_max,
            100.0 * c.centre_error_mean / c.scene_size,
            100.0 * (1.0 / c.scale - 1.0)
        );
    }
    outln!("model written to {}", args.out.display());
    Ok(())
}

impl SfmArgs {
    /// What the command writes.
    pub fn outputs(&self) -> super::Outputs<'_> {
        super::Outputs::folder(&self.out, "sfm")
    }
}
