//! `heapscan extract`: the food paper's whole frame pipeline — detect instances in the colour frame, cut the
//! registered depth frame with their masks into one cloud per class and per instance with centroids and grasp
//! data, and write PLY/PCD files and an MCAP recording of ROS 2 messages; frames per second reported.

use std::path::PathBuf;
use std::sync::mpsc::sync_channel;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use heapscan_pointcloud::extract::{
    Backprojector, ExtractOptions, FrameExtraction, InstanceMask, extract_depth_frame,
};
use heapscan_pointcloud::ros2::{McapRecorder, RecorderOptions};
use heapscan_pointcloud::{CameraIntrinsics, CloudFormat, ColorImage, DepthImage, DepthPngOptions};
use heapscan_segnet::resize::InputTransform;
use heapscan_segnet::{Detection, Detector, DetectorOptions};
use serde_json::{Value, json};

use crate::commands::cloud::write_clouds;
use crate::progress::bar;

/// RPN proposals `extract` keeps by default (Ren et al. 2015 tested Faster R-CNN with 300).
const EXTRACT_PROPOSALS: usize = 300;

/// Arguments of `heapscan extract`.
#[derive(Args)]
pub struct ExtractArgs {
    /// Detector checkpoint (as `heapscan detect --model`).
    #[arg(long)]
    model: PathBuf,
    /// Colour frame registered to the depth frame (one frame), or use `--frames`.
    #[arg(long, required_unless_present = "frames")]
    color: Option<PathBuf>,
    /// Depth PNG (16-bit) of the same frame.
    #[arg(long, required_unless_present = "frames")]
    depth: Option<PathBuf>,
    /// Intrinsics (.json Open3D or .yaml ROS camera_info) of the depth frame.
    #[arg(long, required_unless_present = "frames")]
    intrinsics: Option<PathBuf>,
    /// A folder of frames `*/` each with color.png, depth.png and intrinsics.json (the `rgbd` fixtures' layout).
    #[arg(long, conflicts_with_all = ["color", "depth", "intrinsics"])]
    frames: Option<PathBuf>,
    /// Output folder: clouds per frame, detections, report.json.
    #[arg(long)]
    out: PathBuf,
    /// Also write an MCAP recording of PointCloud2 per class and markers for the centroids to this file.
    #[arg(long)]
    mcap: Option<PathBuf>,
    /// Class names in the checkpoint's order, comma-separated.
    #[arg(long, value_delimiter = ',')]
    class_names: Vec<String>,
    /// Detections below this score are not turned into clouds.
    #[arg(long, default_value_t = 0.5)]
    score_threshold: f32,
    /// Short side the colour frame is resized to for the detector (the frame's own short side: no resizing).
    #[arg(long)]
    min_size: Option<usize>,
    /// RPN proposals kept after NMS: 300, as Faster R-CNN ran at test time, for the frame rate (`detect` keeps
    /// the frameworks' 1000 for evaluation; on the `rgbd` fixtures 300 cost about 0.01 mask AP).
    #[arg(long, default_value_t = EXTRACT_PROPOSALS)]
    proposals: usize,
    /// PNG units per metre of the depth frame.
    #[arg(long, default_value_t = 1000.0)]
    depth_scale: f32,
    /// Erode masks by this many pixels before back-projection (drops boundary pixels that straddle objects).
    #[arg(long, default_value_t = 0)]
    erode: u32,
    /// Colour points by class instead of by the colour frame.
    #[arg(long)]
    class_colours: bool,
}

/// Frames decoded ahead of the detector, and extracted frames waiting for the writer.
const PIPELINE_DEPTH: usize = 2;

struct Frame {
    name: String,
    color: PathBuf,
    depth: PathBuf,
    intrinsics: PathBuf,
}

/// One frame read and checked: intrinsics, colour and depth.
struct LoadedFrame {
    name: String,
    intrinsics_path: PathBuf,
    k: CameraIntrinsics,
    color: ColorImage,
    depth: DepthImage,
}

impl LoadedFrame {
    fn read(f: &Frame, depth_options: &DepthPngOptions) -> Result<Self> {
        let k = CameraIntrinsics::read(&f.intrinsics)?;
        let color = ColorImage::read(&f.color)?;
        k.check_image_size(color.width(), color.height(), &f.color.display().to_string())?;
        let depth = DepthImage::read_png_for(&f.depth, depth_options, &k)?;
        Ok(LoadedFrame { name: f.name.clone(), intrinsics_path: f.intrinsics.clone(), k, color, depth })
    }
}

/// A frame's clouds on their way to the writer.
struct ExtractedFrame {
    name: String,
    detections: usize,
    extraction: FrameExtraction,
}

fn frames_of(args: &ExtractArgs) -> Result<Vec<Frame>> {
    if let Some(dir) = &args.frames {
        let mut frames = Vec::new();
        let entries = std::fs::read_dir(dir).with_context(|| format!("{}: cannot list", dir.display()))?;
        let mut dirs: Vec<PathBuf> =
            entries.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.is_dir()).collect();
        dirs.sort();
        for d in dirs {
            let (color, depth, intrinsics) =
                (d.join("color.png"), d.join("depth.png"), d.join("intrinsics.json"));
            if color.is_file() && depth.is_file() && intrinsics.is_file() {
                let name = d.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
                frames.push(Frame { name, color, depth, intrinsics });
            }
        }
        if frames.is_empty() {
            bail!("{}: no frame folders with color.png, depth.png and intrinsics.json", dir.display());
        }
        return Ok(frames);
    }
    let (Some(color), Some(depth), Some(intrinsics)) = (&args.color, &args.depth, &args.intrinsics) else {
        bail!("extract needs --color, --depth and --intrinsics, or --frames");
    };
    Ok(vec![Frame {
        name: "frame".into(),
        color: color.clone(),
        depth: depth.clone(),
        intrinsics: intrinsics.clone(),
    }])
}

/// Detections above the threshold as the masks the cloud extraction takes.
fn instance_masks(
    dets: &[Detection],
    names: &[String],
    threshold: f32,
    mask_threshold: f32,
    w: u32,
    h: u32,
) -> Vec<InstanceMask> {
    dets.iter()
        .filter(|d| d.score >= threshold)
        .enumerate()
        .filter_map(|(i, d)| {
            let mask = d.mask.as_ref()?.binarise(mask_threshold, w, h);
            if mask.count() == 0 {
                return None;
            }
            Some(InstanceMask {
                id: i as u32 + 1,
                class_id: d.class_index as u32 + 1,
                class_name: names
                    .get(d.class_index)
                    .cloned()
                    .unwrap_or_else(|| format!("class_{}", d.class_index)),
                score: Some(d.score),
                mask,
            })
        })
        .collect()
}

impl ExtractArgs {
    /// Extraction of every frame of an `rgbd`-style folder with a model and the default settings.
    pub fn for_frames(model: PathBuf, frames: PathBuf, out: PathBuf) -> Self {
        ExtractArgs {
            model,
            color: None,
            depth: None,
            intrinsics: None,
            frames: Some(frames),
            out,
            mcap: None,
            class_names: Vec::new(),
            score_threshold: 0.5,
            min_size: None,
            proposals: EXTRACT_PROPOSALS,
            depth_scale: 1000.0,
            erode: 0,
            class_colours: false,
        }
    }
}

/// Runs `heapscan extract`.
pub fn run(args: &ExtractArgs, json_out: bool) -> Result<()> {
    let report = extract_frames(args)?;
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let frames = report["frames"].as_u64().unwrap_or(0);
        outln!(
            "{} frame{}: {:.2} frames/s (detector {:.0} ms, clouds {:.1} ms per frame); clouds in {}",
            frames,
            if frames == 1 { "" } else { "s" },
            report["fps"].as_f64().unwrap_or(0.0),
            report["ms_per_frame"]["detect"].as_f64().unwrap_or(0.0),
            report["ms_per_frame"]["clouds"].as_f64().unwrap_or(0.0),
            args.out.display()
        );
    }
    Ok(())
}

/// Extracts the clouds of every frame and writes them with report.json; returns the report.
pub fn extract_frames(args: &ExtractArgs) -> Result<Value> {
    let frames = frames_of(args)?;
    let first = ColorImage::read(&frames[0].color)?;
    let short = first.width().min(first.height()) as usize;
    let min_size = args.min_size.unwrap_or(short);
    // The long side scales with the short one: no second limit beyond the frame's own aspect.
    let long = first.width().max(first.height()) as usize;
    let max_size = (long * min_size).div_ceil(short.max(1));
    // Masks are computed only for detections that become clouds.
    let options = DetectorOptions {
        transform: InputTransform { min_size, max_size, ..Default::default() },
        score_threshold: args.score_threshold,
        rpn_post_nms_top_n: args.proposals,
        ..Default::default()
    };
    let detector = Detector::load(&args.model, options)?;
    if !detector.has_masks() {
        bail!("{}: the model has no mask head; extract needs masks", args.model.display());
    }
    let mut names = args.class_names.clone();
    if names.is_empty() {
        names = heapscan_segnet::checkpoint::class_names(&args.model)
            .filter(|n| n.len() == detector.classes())
            .unwrap_or_default();
    }
    if !names.is_empty() && names.len() != detector.classes() {
        bail!("--class-names gives {} names, the model has {} classes", names.len(), detector.classes());
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("{}: cannot create", args.out.display()))?;
    let recorder = match &args.mcap {
        Some(p) => Some(McapRecorder::create(p, RecorderOptions::default())?),
        None => None,
    };
    let extract_options = ExtractOptions {
        erode_px: args.erode,
        colour_by_class: args.class_colours,
        ..ExtractOptions::default()
    };
    let depth_options = DepthPngOptions { depth_scale: args.depth_scale, ..DepthPngOptions::default() };
    let pb = bar(frames.len() as u64, "extract");
    let started = Instant::now();
    // Three stages overlap: frame i + 1 is decoded and frame i − 1 written while frame i is detected, so the
    // frame rate is the detector's where decoding and writing used to add to it.
    let (reports, recorder, detect_s, cloud_s) = std::thread::scope(|scope| -> Result<_> {
        let (load_tx, load_rx) = sync_channel::<Result<LoadedFrame>>(PIPELINE_DEPTH);
        let (write_tx, write_rx) = sync_channel::<ExtractedFrame>(PIPELINE_DEPTH);
        let frames = &frames;
        scope.spawn(move || {
            for f in frames {
                let loaded = LoadedFrame::read(f, &depth_options);
                let failed = loaded.is_err();
                if load_tx.send(loaded).is_err() || failed {
                    break;
                }
            }
        });
        let writer_pb = pb.clone();
        let multi = frames.len() > 1;
        let out = &args.out;
        let writer = scope.spawn(move || -> Result<(Vec<Value>, Option<McapRecorder>)> {
            let mut recorder = recorder;
            let mut reports = Vec::new();
            for e in write_rx {
                let dir = if multi { out.join(&e.name) } else { out.clone() };
                let files = write_clouds(&dir, &e.extraction, CloudFormat::PlyBinary, "ply")?;
                if let Some(r) = &mut recorder {
                    r.add_frame(&e.extraction)?;
                }
                let instances: Vec<Value> = e
                    .extraction
                    .instances
                    .iter()
                    .map(|i| serde_json::to_value(i.report()).unwrap_or(Value::Null))
                    .collect();
                reports.push(
                    json!({"frame": e.name, "detections": e.detections, "instances": instances, "files": files}),
                );
                writer_pb.inc(1);
            }
            Ok((reports, recorder))
        });
        let (mut detect_s, mut cloud_s) = (0.0, 0.0);
        let mut backprojector: Option<Backprojector> = None;
        let detected = (|| -> Result<()> {
            for loaded in load_rx {
                let LoadedFrame { name, intrinsics_path, k, color, depth } = loaded?;
                if backprojector.as_ref().is_none_or(|b| b.intrinsics() != &k) {
                    backprojector = Some(
                        Backprojector::new(&k).with_context(|| format!("{}", intrinsics_path.display()))?,
                    );
                }
                let b = backprojector.as_ref().context("back-projector")?;
                let t = Instant::now();
                let dets = detector.detect(&color).with_context(|| format!("{name}: colour frame"))?;
                detect_s += t.elapsed().as_secs_f64();
                let t = Instant::now();
                let masks = instance_masks(
                    &dets,
                    &names,
                    args.score_threshold,
                    detector.options().mask_threshold,
                    color.width(),
                    color.height(),
                );
                let extraction = extract_depth_frame(&depth, b, Some(&color), &masks, &extract_options)?;
                cloud_s += t.elapsed().as_secs_f64();
                for w in &extraction.warnings {
                    pb.suspend(|| eprintln!("warning: {name}: {w}"));
                }
                if write_tx.send(ExtractedFrame { name, detections: dets.len(), extraction }).is_err() {
                    // The writer stopped on an error, which its join reports.
                    break;
                }
            }
            Ok(())
        })();
        drop(write_tx);
        let written = writer.join().map_err(|_| anyhow::anyhow!("the writer thread panicked"))?;
        detected?;
        let (reports, recorder) = written?;
        Ok((reports, recorder, detect_s, cloud_s))
    })?;
    pb.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    if let Some(r) = recorder {
        r.finish()?;
    }
    let n = frames.len() as f64;
    let report = json!({
        "model": args.model.display().to_string(),
        "frames": frames.len(),
        "fps": n / wall.max(1e-9),
        "ms_per_frame": {"detect": 1e3 * detect_s / n, "clouds": 1e3 * cloud_s / n, "total": 1e3 * wall / n},
        "per_frame": reports,
    });
    heapscan_pointcloud::io::write_atomic(&args.out.join("report.json"), |w| {
        serde_json::to_writer_pretty(w, &report).map_err(std::io::Error::other)
    })?;
    Ok(report)
}
