//! `heapscan cloud`: instance masks → per-class and per-instance point clouds with grasp data, as PLY/PCD files,
//! a JSON summary per frame, and an MCAP recording of ROS 2 PointCloud2 and MarkerArray messages.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use heapscan_pointcloud::coco::CocoDataset;
use heapscan_pointcloud::extract::{
    Backprojector, ExtractOptions, FrameExtraction, InstanceMask, extract_cloud_frame, extract_depth_frame,
    masks_from_coco, masks_from_labels,
};
use heapscan_pointcloud::nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use heapscan_pointcloud::ops::OutlierOptions;
use heapscan_pointcloud::ros2::{McapRecorder, RecorderOptions};
use heapscan_pointcloud::{
    CameraIntrinsics, CloudFormat, ColorImage, DepthEncoding, DepthImage, DepthPngOptions, LabelImage,
    PointCloud,
};
use serde_json::{Value, json};

use crate::progress::bar;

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
    #[arg(long)]
    flying: Option<f32>,
    /// Statistical outlier removal per instance with this std ratio (20 neighbours).
    #[arg(long)]
    outliers: Option<f32>,
    /// Colour points by class instead of by the colour image.
    #[arg(long)]
    class_colours: bool,
    /// PNG units per metre.
    #[arg(long, default_value_t = 1000.0)]
    depth_scale: f32,
    /// Depth beyond this (m) is invalid.
    #[arg(long)]
    truncation: Option<f32>,
    /// How the depth image encodes depth.
    #[arg(long, value_enum, default_value = "linear")]
    encoding: Encoding,
    /// Run each frame's extraction this many times and report the median time (for benchmarks).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    repeat: u32,
}

/// Runs `f` `n` times; its last result and the median time in seconds.
fn timed<T>(n: u32, mut f: impl FnMut() -> Result<T>) -> Result<(T, f64)> {
    let mut times = Vec::with_capacity(n as usize);
    let mut last = None;
    for _ in 0..n {
        let t = Instant::now();
        last = Some(f()?);
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    let out = last.context("no run")?;
    Ok((out, times[times.len() / 2]))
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

impl CloudArgs {
    /// Arguments that run the depth route over a folder of frames, writing PLY files and an MCAP recording.
    pub fn for_frames(frames: PathBuf, out: PathBuf) -> Self {
        Self {
            depth: None,
            masks: None,
            intrinsics: None,
            color: None,
            classes: None,
            image_id: None,
            frames: Some(frames),
            route: Route::Depth,
            cloud: None,
            cam_from_cloud: None,
            out,
            format: vec![Format::Ply, Format::Mcap],
            organized: false,
            erode: 0,
            flying: None,
            outliers: None,
            class_colours: false,
            depth_scale: 1000.0,
            truncation: None,
            encoding: Encoding::Linear,
            repeat: 1,
        }
    }
}

/// One frame's inputs, resolved.
struct FrameInput {
    name: String,
    depth: PathBuf,
    masks: PathBuf,
    intrinsics: PathBuf,
    color: Option<PathBuf>,
    classes: Option<PathBuf>,
    image_id: Option<u64>,
}

fn read_classes(path: &Path) -> Result<BTreeMap<u16, (u32, String)>> {
    let text = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let v: Value = serde_json::from_slice(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let Some(list) = v["instances"].as_array() else {
        bail!("{}: no \"instances\" list of {{id, category_id, class}}", path.display());
    };
    let mut map = BTreeMap::new();
    for (k, i) in list.iter().enumerate() {
        let (Some(id), Some(cat), Some(name)) =
            (i["id"].as_u64(), i["category_id"].as_u64(), i["class"].as_str())
        else {
            bail!("{}: instance {k} lacks id, category_id or class", path.display());
        };
        let id = u16::try_from(id)
            .with_context(|| format!("{}: instance id {id} exceeds 16 bits", path.display()))?;
        map.insert(id, (cat as u32, name.to_string()));
    }
    Ok(map)
}

fn load_masks(
    f: &FrameInput,
    k: &CameraIntrinsics,
    coco_cache: &mut Option<(PathBuf, CocoDataset)>,
) -> Result<Vec<InstanceMask>> {
    let is_json =
        f.masks.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("json"));
    let masks = if is_json {
        if coco_cache.as_ref().is_none_or(|(p, _)| p != &f.masks) {
            *coco_cache = Some((f.masks.clone(), CocoDataset::read(&f.masks)?));
        }
        let coco = &coco_cache.as_ref().map(|c| &c.1).context("COCO cache")?;
        let image_id = match f.image_id {
            Some(id) => id,
            None => {
                let by_name = coco.images.iter().find(|i| {
                    Path::new(&i.file_name)
                        .parent()
                        .and_then(|p| p.file_name())
                        .is_some_and(|p| p == f.name.as_str())
                });
                match (by_name, coco.images.as_slice()) {
                    (Some(i), _) => i.id,
                    (None, [only]) => only.id,
                    _ => bail!("{}: several images; say which with --image-id", f.masks.display()),
                }
            }
        };
        masks_from_coco(coco, image_id).with_context(|| format!("{}", f.masks.display()))?
    } else {
        let labels = LabelImage::read_png(&f.masks)?;
        let classes = match &f.classes {
            Some(p) => read_classes(p)?,
            None => BTreeMap::new(),
        };
        masks_from_labels(&labels, &classes)
    };
    for m in &masks {
        if (m.mask.width(), m.mask.height()) != (k.width, k.height) {
            bail!(
                "{}: masks are {}x{} but the intrinsics are for {}x{}",
                f.masks.display(),
                m.mask.width(),
                m.mask.height(),
                k.width,
                k.height
            );
        }
    }
    Ok(masks)
}

fn frames_of(args: &CloudArgs) -> Result<Vec<FrameInput>> {
    if let Some(dir) = &args.frames {
        let mut scenes: Vec<PathBuf> = std::fs::read_dir(dir)
            .with_context(|| format!("reading {}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir() && p.join("depth.png").exists())
            .collect();
        scenes.sort();
        if scenes.is_empty() {
            bail!("{}: no frame folders with a depth.png", dir.display());
        }
        let coco = dir.join("coco.json");
        return Ok(scenes
            .into_iter()
            .map(|s| {
                let name = s.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
                let labels = s.join("labels.png");
                FrameInput {
                    masks: if labels.exists() { labels } else { coco.clone() },
                    depth: s.join("depth.png"),
                    intrinsics: s.join("intrinsics.json"),
                    color: Some(s.join("color.png")).filter(|p| p.exists()),
                    classes: Some(s.join("scene.json")).filter(|p| p.exists()),
                    image_id: None,
                    name,
                }
            })
            .collect());
    }
    // The depth route needs the depth image; the cloud route only masks and intrinsics (the frame is named after
    // the cloud's folder then).
    let source = match args.route {
        Route::Depth => args.depth.as_ref(),
        Route::Cloud => args.cloud.as_ref(),
    };
    let (Some(source), Some(masks), Some(intrinsics)) = (source, &args.masks, &args.intrinsics) else {
        bail!("give --depth (or --cloud with --route cloud), --intrinsics and --masks, or --frames DIR");
    };
    let depth = args.depth.clone().unwrap_or_default();
    let name = source
        .parent()
        .and_then(|p| p.file_name())
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_else(|| "frame".into());
    Ok(vec![FrameInput {
        name,
        depth,
        masks: masks.clone(),
        intrinsics: intrinsics.clone(),
        color: args.color.clone(),
        classes: args.classes.clone(),
        image_id: args.image_id,
    }])
}

fn slug(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '_' }).collect()
}

pub(crate) fn write_clouds(
    dir: &Path,
    frame: &FrameExtraction,
    format: CloudFormat,
    ext: &str,
) -> Result<usize> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut n = 0;
    for c in &frame.classes {
        c.cloud.write(&dir.join(format!("class_{}_{}.{ext}", c.class_id, slug(&c.class_name))), format)?;
        n += 1;
    }
    for i in &frame.instances {
        i.cloud.write(&dir.join(format!("instance_{}.{ext}", i.id)), format)?;
        n += 1;
    }
    Ok(n)
}

/// Truth centroids from a fixture's scene.json (`visible_centroid_cam` per instance id), when present.
fn truth_centroids(path: Option<&PathBuf>) -> BTreeMap<u32, [f64; 3]> {
    let Some(v) =
        path.and_then(|p| std::fs::read(p).ok()).and_then(|b| serde_json::from_slice::<Value>(&b).ok())
    else {
        return BTreeMap::new();
    };
    v["instances"]
        .as_array()
        .map(|list| {
            list.iter()
                .filter_map(|i| {
                    let c = i["visible_centroid_cam"].as_array()?;
                    Some((
                        i["id"].as_u64()? as u32,
                        [c.first()?.as_f64()?, c.get(1)?.as_f64()?, c.get(2)?.as_f64()?],
                    ))
                })
                .collect()
        })
        .unwrap_or_default()
}

/// Runs the extraction and returns the report (also used by `heapscan demo`).
pub fn extract(args: &CloudArgs) -> Result<Value> {
    let depth_options = DepthPngOptions {
        depth_scale: args.depth_scale,
        truncation_m: args.truncation,
        encoding: args.encoding.into(),
    };
    if args.frames.is_none() && args.masks.is_none() {
        return full_frame(args, &depth_options);
    }
    let frames = frames_of(args)?;
    let options = ExtractOptions {
        erode_px: args.erode,
        flying_jump_m: args.flying,
        outliers: args.outliers.map(|r| OutlierOptions { k: 20, std_ratio: r }),
        organized: args.organized,
        colour_by_class: args.class_colours,
        ..ExtractOptions::default()
    };
    let cam_from_cloud = match &args.cam_from_cloud {
        Some(v) => {
            let q = UnitQuaternion::from_quaternion(Quaternion::new(v[0], v[1], v[2], v[3]));
            Some(Isometry3::from_parts(Translation3::new(v[4], v[5], v[6]), q))
        }
        None => None,
    };
    if args.route == Route::Cloud && (args.cloud.is_none() || args.frames.is_some()) {
        bail!("--route cloud needs --cloud FILE (and one frame, not --frames)");
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut recorder = if args.format.contains(&Format::Mcap) {
        Some(McapRecorder::create(&args.out.join("clouds.mcap"), RecorderOptions::default())?)
    } else {
        None
    };
    let pb = bar(frames.len() as u64, "frames");
    let mut coco_cache = None;
    let mut backprojector: Option<Backprojector> = None;
    let mut reports = Vec::new();
    let mut extract_seconds = 0.0;
    for (n, f) in frames.iter().enumerate() {
        let k = CameraIntrinsics::read(&f.intrinsics)?;
        if backprojector.as_ref().is_none_or(|b| b.intrinsics() != &k) {
            backprojector =
                Some(Backprojector::new(&k).with_context(|| format!("{}", f.intrinsics.display()))?);
        }
        let b = backprojector.as_ref().context("back-projector")?;
        let masks = load_masks(f, &k, &mut coco_cache)?;
        let extraction = match args.route {
            Route::Depth => {
                let depth = DepthImage::read_png_for(&f.depth, &depth_options, &k)?;
                let color = match &f.color {
                    Some(p) => {
                        let c = ColorImage::read(p)?;
                        k.check_image_size(c.width(), c.height(), &p.display().to_string())?;
                        Some(c)
                    }
                    None => None,
                };
                let (e, secs) = timed(args.repeat, || {
                    Ok(extract_depth_frame(&depth, b, color.as_ref(), &masks, &options)?)
                })?;
                extract_seconds += secs;
                e
            }
            Route::Cloud => {
                let path = args.cloud.as_ref().context("--cloud")?;
                let cloud = PointCloud::read(path)?;
                let (e, secs) = timed(args.repeat, || {
                    extract_cloud_frame(
                        &cloud,
                        &masks,
                        &k,
                        cam_from_cloud.as_ref(),
                        options.normal_neighbours,
                    )
                    .with_context(|| format!("{}", path.display()))
                })?;
                extract_seconds += secs;
                e
            }
        };
        for w in &extraction.warnings {
            pb.suspend(|| eprintln!("warning: {}: {w}", f.name));
        }
        let frame_dir = if frames.len() > 1 { args.out.join(&f.name) } else { args.out.clone() };
        let mut files = 0;
        for fmt in &args.format {
            files += match fmt {
                Format::Ply => write_clouds(&frame_dir, &extraction, CloudFormat::PlyBinary, "ply")?,
                Format::Pcd => write_clouds(&frame_dir, &extraction, CloudFormat::PcdBinary, "pcd")?,
                Format::Mcap => 0,
            };
        }
        if let Some(r) = &mut recorder {
            r.add_frame(&extraction)?;
        }
        let truth = truth_centroids(f.classes.as_ref());
        let instances: Vec<Value> = extraction
            .instances
            .iter()
            .map(|i| {
                let mut v = serde_json::to_value(i.report()).unwrap_or(Value::Null);
                if let (Some(t), Some(s)) = (truth.get(&i.id), i.summary) {
                    let e = ((s.centroid[0] as f64 - t[0]).powi(2)
                        + (s.centroid[1] as f64 - t[1]).powi(2)
                        + (s.centroid[2] as f64 - t[2]).powi(2))
                    .sqrt();
                    v["centroid_error_m"] = json!(e);
                }
                v
            })
            .collect();
        let report = json!({
            "frame": f.name,
            "points": extraction.point_count(),
            "classes": extraction.classes.iter().map(|c| json!({"class_id": c.class_id, "class": c.class_name, "points": c.cloud.dense().len(), "topic": format!("/pointcloud_{}", c.class_id)})).collect::<Vec<_>>(),
            "instances": instances,
            "warnings": extraction.warnings,
            "files": files,
        });
        let text = serde_json::to_vec_pretty(&report)?;
        std::fs::create_dir_all(&frame_dir).with_context(|| format!("creating {}", frame_dir.display()))?;
        heapscan_pointcloud::io::write_atomic(&frame_dir.join("summary.json"), |w| w.write_all(&text))?;
        reports.push(report);
        pb.set_position(n as u64 + 1);
    }
    pb.finish_and_clear();
    let recorded = match recorder {
        Some(r) => Some(r.finish()?),
        None => None,
    };
    Ok(json!({
        "kind": "cloud",
        "out": args.out,
        "frames": reports,
        "mcap": recorded.map(|n| json!({"file": args.out.join("clouds.mcap"), "frames": n})),
        "extract_ms_per_frame": 1000.0 * extract_seconds / frames.len().max(1) as f64,
    }))
}

/// Back-projects a whole depth frame (no masks) into `frame.<format>` for each PLY/PCD format asked for.
fn full_frame(args: &CloudArgs, depth_options: &DepthPngOptions) -> Result<Value> {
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
    let ((), secs) = timed(args.repeat, || {
        b.frame_cloud_into(&depth, color.as_ref(), args.organized, &mut cloud)
            .with_context(|| format!("{}", depth_path.display()))
    })?;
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
    Ok(json!({
        "kind": "cloud", "out": args.out, "frames": [], "full_frame": { "points": cloud.dense().len(), "files": files, "is_dense": cloud.is_dense() },
        "extract_ms_per_frame": ms,
    }))
}

/// Prints the report as a table.
pub fn print_report(report: &Value) {
    if let Some(f) = report["full_frame"].as_object() {
        outln!("full frame: {} points -> {}", f["points"], f["files"]);
    }
    for f in report["frames"].as_array().map(Vec::as_slice).unwrap_or_default() {
        outln!("{}: {} points", f["frame"].as_str().unwrap_or("?"), f["points"]);
        outln!("  {:>4} {:<12} {:>7} {:>22} {:>9}", "id", "class", "points", "centroid (m)", "err mm");
        for i in f["instances"].as_array().map(Vec::as_slice).unwrap_or_default() {
            let s = &i["summary"];
            let c = |k: usize| s["centroid"][k].as_f64().unwrap_or(f64::NAN);
            let err =
                i["centroid_error_m"].as_f64().map_or("-".to_string(), |e| format!("{:.2}", 1000.0 * e));
            outln!(
                "  {:>4} {:<12} {:>7} {:>7.3} {:>6.3} {:>6.3} {:>9}",
                i["id"].as_u64().unwrap_or(0),
                i["class"].as_str().unwrap_or("?"),
                s["points"].as_u64().unwrap_or(0),
                c(0),
                c(1),
                c(2),
                err
            );
        }
    }
    if let Some(m) = report["mcap"].as_object() {
        outln!("MCAP: {} ({} frames)", m["file"].as_str().unwrap_or("?"), m["frames"]);
    }
    outln!("extraction: {:.3} ms per frame", report["extract_ms_per_frame"].as_f64().unwrap_or(0.0));
}

/// Runs `heapscan cloud`.
pub fn run(args: &CloudArgs, json_out: bool) -> Result<()> {
    let report = extract(args)?;
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_report(&report);
    }
    Ok(())
}
