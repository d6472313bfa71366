//! `heapscan cloud`: instance masks → per-class and per-instance point clouds with grasp data, as PLY/PCD files,
//! a JSON summary per frame, and an MCAP recording of ROS 2 PointCloud2 and MarkerArray messages (the library
//! call is `heapscan_pipelines::clouds::run_clouds`).

use heapscan_pointcloud::io::path_json::shown;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use heapscan_pipelines::clouds::{
    CloudFileFormat, CloudFrame, CloudsOptions, CloudsReport, MaskSource, Route as CloudRoute, frames_in,
    run_clouds, timed,
};
use heapscan_pointcloud::extract::{Backprojector, ExtractOptions};
use heapscan_pointcloud::nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use heapscan_pointcloud::ops::OutlierOptions;
use heapscan_pointcloud::{
    CameraIntrinsics, CloudFormat, ColorImage, DepthEncoding, DepthImage, DepthPngOptions, PointCloud,
};
use serde_json::json;

use crate::progress::Bars;

/// Which cloud the masks cut.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum Route {
    /// Back-project the masked pixels of the depth frame.
    Depth,
    /// Mask a point cloud: organized and registered, or through the mask's contour with `--cam-from-cloud`.
    Cloud,
}

/// Output formats.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
pub enum Format {
    /// Binary PLY per class and per instance.
    Ply,
    /// Binary PCD per class and per instance.
    Pcd,
    /// One MCAP recording of ROS 2 messages.
    Mcap,
}

/// Arguments of `heapscan cloud`.
#[derive(Args)]
pub struct CloudArgs {
    /// Depth PNG (16-bit); not needed with `--route cloud`.
    #[arg(long)]
    depth: Option<PathBuf>,
    /// Instance masks: a 16-bit label PNG or a COCO JSON with RLE masks. Without masks the whole frame is
    /// back-projected into `frame.<format>`.
    #[arg(long)]
    masks: Option<PathBuf>,
    /// Intrinsics (.json Open3D or .yaml ROS camera_info).
    #[arg(long, required_unless_present = "frames")]
    intrinsics: Option<PathBuf>,
    /// Registered colour image (PNG/JPEG) for true-colour points.
    #[arg(long)]
    color: Option<PathBuf>,
    /// Class of each label: a JSON with an `instances` list of {id, category_id, class} (the fixtures' scene.json).
    #[arg(long)]
    classes: Option<PathBuf>,
    /// COCO image id whose annotations to use (default: the only image, or the one named like the depth's folder).
    #[arg(long)]
    image_id: Option<u64>,
    /// A folder of frames `scene_NNNN/` (depth.png, intrinsics.json, labels.png, color.png, scene.json), or with a
    /// `coco.json` beside them.
    #[arg(long, conflicts_with_all = ["depth", "masks"])]
    frames: Option<PathBuf>,
    /// Route: depth frame or point cloud.
    #[arg(long, value_enum, default_value = "depth")]
    route: Route,
    /// Point cloud for `--route cloud` (.pcd or .ply).
    #[arg(long)]
    cloud: Option<PathBuf>,
    /// Pose of the cloud in the camera frame, `qw qx qy qz tx ty tz`, for an unregistered cloud.
    #[arg(long, num_args = 7, allow_hyphen_values = true)]
    cam_from_cloud: Option<Vec<f32>>,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Output formats (repeatable).
    #[arg(long, value_enum, default_values = ["ply"])]
    format: Vec<Format>,
    /// Organized clouds (one point per pixel, NaN elsewhere) instead of dense ones.
    #[arg(long)]
    organized: bool,
    /// Erode masks by this many pixels.
    #[arg(long, default_value_t = 0)]
    erode: u32,
    /// Reject pixels whose depth jumps by more than this from a neighbour (m).
    #[arg(long, value_parser = super::f32_in(1e-6, 100.0))]
    flying: Option<f32>,
    /// Statistical outlier removal per instance with this std ratio (20 neighbours).
    #[arg(long, value_parser = super::f32_in(0.01, 100.0))]
    outliers: Option<f32>,
    /// Colour points by class instead of by the colour image.
    #[arg(long)]
    class_colours: bool,
    /// PNG units per metre.
    #[arg(long, default_value_t = 1000.0, value_parser = super::f32_in(1e-3, 1e6))]
    depth_scale: f32,
    /// Depth beyond this (m) is invalid.
    #[arg(long, value_parser = super::f32_in(1e-3, 1e4))]
    truncation: Option<f32>,
    /// How the depth image encodes depth.
    #[arg(long, value_enum, default_value = "linear")]
    encoding: Encoding,
    /// Run each frame's extraction this many times and report the median time (for benchmarks).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    repeat: u32,
}

/// Depth encodings (see `heapscan_pointcloud::DepthEncoding`).
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum Encoding {
    /// metres = value / depth-scale.
    Linear,
    /// SUN RGB-D's bit-rotated millimetres.
    Sun,
    /// NYU Depth v2 raw Kinect PGM.
    Nyu,
}

impl From<Encoding> for DepthEncoding {
    fn from(e: Encoding) -> Self {
        match e {
            Encoding::Linear => DepthEncoding::Linear,
            Encoding::Sun => DepthEncoding::SunRgbd,
            Encoding::Nyu => DepthEncoding::NyuKinectRaw,
        }
    }
}

impl From<Format> for CloudFileFormat {
    fn from(f: Format) -> Self {
        match f {
            Format::Ply => CloudFileFormat::Ply,
            Format::Pcd => CloudFileFormat::Pcd,
            Format::Mcap => CloudFileFormat::Mcap,
        }
    }
}

impl CloudArgs {
    fn depth_options(&self) -> DepthPngOptions {
        DepthPngOptions {
            depth_scale: self.depth_scale,
            truncation_m: self.truncation,
            encoding: self.encoding.into(),
        }
    }

    /// The frames: a folder's, or the one given by its files.
    fn frames(&self) -> Result<Vec<CloudFrame>> {
        if let Some(dir) = &self.frames {
            return Ok(frames_in(dir)?);
        }
        // The depth route needs the depth image; the cloud route only masks and intrinsics (the frame is named
        // after the cloud's folder then).
        let source = match self.route {
            Route::Depth => self.depth.as_ref(),
            Route::Cloud => self.cloud.as_ref(),
        };
        let (Some(source), Some(masks), Some(intrinsics)) = (source, &self.masks, &self.intrinsics) else {
            bail!("give --depth (or --cloud with --route cloud), --intrinsics and --masks, or --frames DIR");
        };
        let is_json =
            masks.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("json"));
        let masks = if is_json {
            MaskSource::Coco { coco: masks.clone(), image_id: self.image_id }
        } else {
            MaskSource::Labels { labels: masks.clone(), classes: self.classes.clone() }
        };
        let name = source
            .parent()
            .and_then(|p| p.file_name())
            .map_or_else(|| "frame".into(), |n| n.to_string_lossy().into_owned());
        Ok(vec![CloudFrame {
            name,
            depth: self.depth.clone().unwrap_or_default(),
            masks,
            intrinsics: intrinsics.clone(),
            color: self.color.clone(),
            truth: self.classes.clone(),
        }])
    }

    fn options(&self) -> Result<CloudsOptions> {
        let route = match self.route {
            Route::Depth => CloudRoute::Depth,
            Route::Cloud => {
                let (Some(cloud), None) = (&self.cloud, &self.frames) else {
                    bail!("--route cloud needs --cloud FILE (and one frame, not --frames)");
                };
                let cam_from_cloud = self.cam_from_cloud.as_ref().map(|v| {
                    let q = UnitQuaternion::from_quaternion(Quaternion::new(v[0], v[1], v[2], v[3]));
                    Isometry3::from_parts(Translation3::new(v[4], v[5], v[6]), q)
                });
                CloudRoute::Cloud { cloud: cloud.clone(), cam_from_cloud }
            }
        };
        Ok(CloudsOptions {
            out: self.out.clone(),
            route,
            formats: self.format.iter().map(|&f| f.into()).collect(),
            cloud: ExtractOptions {
                erode_px: self.erode,
                flying_jump_m: self.flying,
                outliers: self.outliers.map(|r| OutlierOptions { k: 20, std_ratio: r }),
                organized: self.organized,
                colour_by_class: self.class_colours,
                ..ExtractOptions::default()
            },
            depth: self.depth_options(),
            repeat: self.repeat,
        })
    }
}

/// Back-projects a whole depth frame (no masks) into `frame.<format>` for each PLY/PCD format asked for.
fn full_frame(args: &CloudArgs, json_out: bool) -> Result<()> {
    let depth_options = &args.depth_options();
    let (Some(depth_path), Some(k_path)) = (&args.depth, &args.intrinsics) else {
        bail!("give --depth and --intrinsics");
    };
    let k = CameraIntrinsics::read(k_path)?;
    let depth = DepthImage::read_png_for(depth_path, depth_options, &k)?;
    let color = match &args.color {
        Some(p) => Some(ColorImage::read(p)?),
        None => None,
    };
    let b = Backprojector::new(&k)?;
    // Repeats reuse one output buffer, as a stream of frames would.
    let mut cloud = PointCloud::default();
    let ((), secs) =
        timed(args.repeat, || Ok(b.frame_cloud_into(&depth, color.as_ref(), args.organized, &mut cloud)?))?;
    let ms = 1000.0 * secs;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut files = Vec::new();
    for fmt in &args.format {
        let (format, ext) = match fmt {
            Format::Ply => (CloudFormat::PlyBinary, "ply"),
            Format::Pcd => (CloudFormat::PcdBinary, "pcd"),
            Format::Mcap => bail!("--format mcap needs masks (one topic per class)"),
        };
        let path = args.out.join(format!("frame.{ext}"));
        cloud.write(&path, format)?;
        files.push(path);
    }
    let report = json!({
        "out": shown(&args.out), "full_frame": { "points": cloud.dense().len(), "files": files.iter().map(|f| shown(f)).collect::<Vec<_>>(), "is_dense": cloud.is_dense() },
        "extract_ms_per_frame": ms,
    });
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        outln!("full frame: {} points -> {:?}; {ms:.3} ms", cloud.dense().len(), files);
    }
    Ok(())
}

/// Prints the report as a table.
pub fn print_report(report: &CloudsReport) {
    for f in &report.frames {
        outln!("{}: {} points", f.frame, f.points);
        outln!("  {:>4} {:<12} {:>7} {:>22} {:>9}", "id", "class", "points", "centroid (m)", "err mm");
        for i in &f.instances {
            let (points, c) = i.summary.map_or((0, [f32::NAN; 3]), |s| (s.points, s.centroid));
            let err = i.centroid_error_m.map_or("-".to_string(), |e| format!("{:.2}", 1000.0 * e));
            outln!(
                "  {:>4} {:<12} {:>7} {:>7.3} {:>6.3} {:>6.3} {:>9}",
                i.id,
                i.class,
                points,
                c[0],
                c[1],
                c[2],
                err
            );
        }
    }
    if let Some(m) = &report.mcap {
        outln!("MCAP: {} ({} frames)", m.file.display(), m.frames);
    }
    outln!("extraction: {:.3} ms per frame", report.extract_ms_per_frame);
}

/// Runs `heapscan cloud`.
pub fn run(args: &CloudArgs, json_out: bool) -> Result<()> {
    if args.frames.is_none() && args.masks.is_none() {
        return full_frame(args, json_out);
    }
    let report = run_clouds(&args.frames()?, &args.options()?, &Bars::default())?;
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_report(&report);
    }
    Ok(())
}

impl CloudArgs {
    /// What the command writes.
    pub fn outputs(&self) -> super::Outputs<'_> {
        super::Outputs::folder(&self.out, "cloud")
    }
}
