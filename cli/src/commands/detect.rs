//! `heapscan detect`: instance segmentation of RGB images with a Mask R-CNN or Cascade Mask R-CNN checkpoint
//! (torchvision or mmdetection layout, `.pth` or safetensors); COCO results JSON with RLE masks and overlays.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use heapscan_pointcloud::ColorImage;
use heapscan_pointcloud::coco::CocoDataset;
use heapscan_pointcloud::coco_eval::{IouType, evaluate, read_results};
use heapscan_pointcloud::io::write_atomic;
use heapscan_segnet::coco_results::coco_results;
use heapscan_segnet::overlay::overlay;
use heapscan_segnet::resize::InputTransform;
use heapscan_segnet::{Detection, Detector, DetectorOptions};
use serde_json::json;

use crate::progress::bar;

/// Arguments of `heapscan detect`: detection itself, or one of its subcommands.
#[derive(Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct DetectArgs {
    #[command(subcommand)]
    command: Option<DetectCommand>,
    #[command(flatten)]
    run: RunArgs,
}

/// `heapscan detect` subcommands.
#[derive(Subcommand)]
pub enum DetectCommand {
    /// COCO evaluation of a results file against ground truth, as pycocotools computes it.
    Eval(EvalArgs),
    /// Trains the compact Cascade Mask R-CNN on a COCO data set (checkpoints, resume).
    Train(super::detect_train::TrainArgs),
}

/// Arguments of `heapscan detect eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// Ground truth: a COCO instances file.
    #[arg(long)]
    coco: PathBuf,
    /// Detections: a COCO results file (e.g. `detections.json` of `heapscan detect`).
    #[arg(long)]
    results: PathBuf,
    /// What to evaluate: masks, boxes, or both.
    #[arg(long, value_enum, default_value = "both")]
    iou: IouArg,
}

/// Which IoU the evaluation uses.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum IouArg {
    /// Mask IoU.
    Segm,
    /// Box IoU.
    Bbox,
    /// Both, masks first.
    Both,
}

/// Arguments of detection.
#[derive(Args)]
pub struct RunArgs {
    /// Checkpoint: torchvision `maskrcnn_resnet50_fpn` or mmdetection (cascade) Mask R-CNN, `.pth` or
    /// `.safetensors`.
    #[arg(long, required = true)]
    model: Option<PathBuf>,
    /// An image (PNG, JPEG, PNM) or a folder of them; with --coco, a folder the COCO file's image paths are
    /// relative to.
    #[arg(long, required = true)]
    image: Option<PathBuf>,
    /// Output folder: detections.json (COCO results, RLE masks), report.json, `<image>_overlay.png`.
    #[arg(long, required = true)]
    out: Option<PathBuf>,
    /// Class names in the checkpoint's order, comma-separated (else `class 0`, `class 1`, …).
    #[arg(long, value_delimiter = ',')]
    class_names: Vec<String>,
    /// A COCO file listing the images: its image ids and category ids are used in detections.json.
    #[arg(long)]
    coco: Option<PathBuf>,
    /// Short side the image is resized to (default: the size a heapscan-trained model was trained at, else 800
    /// as in both frameworks' test configs).
    #[arg(long)]
    min_size: Option<usize>,
    /// Longest side allowed after resizing (default: the trained model's, else 1333).
    #[arg(long)]
    max_size: Option<usize>,
    /// Detections need a score above this.
    #[arg(long, default_value_t = 0.05)]
    score_threshold: f32,
    /// RPN proposals kept after NMS (1000 as in the frameworks' test configs; fewer is faster).
    #[arg(long, default_value_t = 1000)]
    proposals: usize,
    /// Per-class NMS IoU.
    #[arg(long, default_value_t = 0.5)]
    nms: f32,
    /// Detections kept per image.
    #[arg(long, default_value_t = 100)]
    max_detections: usize,
    /// Mask probability threshold.
    #[arg(long, default_value_t = 0.5)]
    mask_threshold: f32,
    /// Overlays draw detections scoring at least this.
    #[arg(long, default_value_t = 0.3)]
    overlay_score: f32,
    /// Run each image this many times and report the median time (benchmarking).
    #[arg(long, default_value_t = 1)]
    repeat: usize,
    /// No overlay pictures.
    #[arg(long)]
    no_overlay: bool,
}

const IMAGE_EXTENSIONS: [&str; 6] = ["png", "jpg", "jpeg", "ppm", "pgm", "pnm"];

/// The image itself, or the PNG, JPEG and PNM images of a folder in name order.
pub(crate) fn list_images(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    if !path.is_dir() {
        bail!("{}: no such image or folder", path.display());
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(path)
        .with_context(|| format!("{}: cannot list", path.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{}: no PNG, JPEG or PNM images", path.display());
    }
    Ok(files)
}

/// Median of a non-empty list.
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        0.0
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Runs `heapscan detect`.
pub fn run(args: &DetectArgs, json_out: bool) -> Result<()> {
    match &args.command {
        Some(DetectCommand::Eval(e)) => eval(e, json_out),
        Some(DetectCommand::Train(t)) => super::detect_train::run(t, json_out),
        None => detect(&args.run, json_out),
    }
}

/// `heapscan detect eval`.
fn eval(args: &EvalArgs, json_out: bool) -> Result<()> {
    let gt = CocoDataset::read(&args.coco)?;
    let results = read_results(&args.results)?;
    let kinds: &[IouType] = match args.iou {
        IouArg::Segm => &[IouType::Segm],
        IouArg::Bbox => &[IouType::Bbox],
        IouArg::Both => &[IouType::Segm, IouType::Bbox],
    };
    let mut report = serde_json::Map::new();
    for &kind in kinds {
        let stats = evaluate(&gt, &results, kind).with_context(|| format!("{}", args.results.display()))?;
        let name = if kind == IouType::Segm { "segm" } else { "bbox" };
        report.insert(name.into(), serde_json::to_value(stats)?);
        if !json_out {
            outln!("{name}:");
            let labels = [
                "AP @[.50:.95] all  100",
                "AP @ .50      all  100",
                "AP @ .75      all  100",
                "AP @[.50:.95] small  100",
                "AP @[.50:.95] medium 100",
                "AP @[.50:.95] large  100",
                "AR @[.50:.95] all    1",
                "AR @[.50:.95] all   10",
                "AR @[.50:.95] all  100",
                "AR @[.50:.95] small  100",
                "AR @[.50:.95] medium 100",
                "AR @[.50:.95] large  100",
            ];
            for (label, v) in labels.iter().zip(stats.as_array()) {
                outln!("  {label:<26} {v:.3}");
            }
        }
    }
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&serde_json::Value::Object(report))?);
    }
    Ok(())
}

fn detect(args: &RunArgs, json_out: bool) -> Result<()> {
    let (Some(model), Some(image), Some(out)) = (&args.model, &args.image, &args.out) else {
        bail!("detect needs --model, --image and --out");
    };
    let trained = heapscan_segnet::checkpoint::detector_metadata(model);
    let min_size = args.min_size.or(trained.as_ref().map(|m| m.min_size)).unwrap_or(800);
    let max_size = args.max_size.or(trained.as_ref().map(|m| m.max_size)).unwrap_or(1333);
    let options = DetectorOptions {
        transform: InputTransform { min_size, max_size, ..Default::default() },
        score_threshold: args.score_threshold,
        rpn_post_nms_top_n: args.proposals,
        nms_threshold: args.nms,
        max_detections: args.max_detections,
        mask_threshold: args.mask_threshold,
        ..Default::default()
    };
    let started = Instant::now();
    let detector = Detector::load(model, options)?;
    let load_s = started.elapsed().as_secs_f64();
    let coco = args.coco.as_deref().map(CocoDataset::read).transpose()?;
    // A folder with a COCO file: the images the file lists, relative to the folder (as a data set is laid out).
    let images = match &coco {
        Some(c) if image.is_dir() => {
            let listed: Vec<PathBuf> = c.images.iter().map(|im| image.join(&im.file_name)).collect();
            if let Some(missing) = listed.iter().find(|p| !p.is_file()) {
                bail!(
                    "{}: lists {}, which is not in {}",
                    args.coco.as_deref().unwrap_or(Path::new("")).display(),
                    missing.display(),
                    image.display()
                );
            }
            listed
        }
        _ => list_images(image)?,
    };
    let mut names = args.class_names.clone();
    let mut categories: Vec<u64> = Vec::new();
    if let Some(c) = &coco {
        if names.is_empty() {
            names = c.categories.iter().map(|k| k.name.clone()).collect();
        }
        categories = c.categories.iter().map(|k| k.id).collect();
        if categories.len() != detector.classes() {
            bail!(
                "{}: lists {} categories, the model has {} classes",
                args.coco.as_deref().unwrap_or(Path::new("")).display(),
                categories.len(),
                detector.classes()
            );
        }
    }
    if names.is_empty() {
        // mmdetection checkpoints name their classes in `meta.CLASSES`.
        names = heapscan_segnet::checkpoint::class_names(model)
            .filter(|n| n.len() == detector.classes())
            .unwrap_or_default();
    }
    if !names.is_empty() && names.len() != detector.classes() {
        bail!("--class-names gives {} names, the model has {} classes", names.len(), detector.classes());
    }
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    let pb = bar(images.len() as u64, "detect");
    let mut all = Vec::new();
    let mut per_image = Vec::new();
    let mut times = Vec::new();
    for (i, path) in images.iter().enumerate() {
        let image = ColorImage::read(path)?;
        let image_id = match &coco {
            // The COCO entry whose file name is the longest trailing part of the image's path (so that
            // `scene_0001/color.png` and `scene_0002/color.png` stay apart).
            Some(c) => c
                .images
                .iter()
                .filter(|im| path.ends_with(Path::new(&im.file_name)))
                .max_by_key(|im| Path::new(&im.file_name).components().count())
                .map(|im| im.id)
                .with_context(|| format!("{}: image not listed in the COCO file", path.display()))?,
            None => i as u64 + 1,
        };
        let mut runs = Vec::with_capacity(args.repeat.max(1));
        let mut dets = Vec::new();
        for _ in 0..args.repeat.max(1) {
            let t = Instant::now();
            dets = detector.detect(&image).with_context(|| format!("{}", path.display()))?;
            runs.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let ms = median(runs);
        times.push(ms);
        let entries =
            coco_results(image_id, &dets, image.width(), image.height(), args.mask_threshold, &categories);
        if !args.no_overlay {
            let shown: Vec<Detection> =
                dets.iter().filter(|d| d.score >= args.overlay_score).cloned().collect();
            let pic = overlay(&image, &shown, &names, args.mask_threshold)?;
            let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            pic.write_png(&out.join(format!("{stem}_overlay.png")))?;
        }
        per_image.push(json!({
            "file": path.display().to_string(), "image_id": image_id, "ms": ms,
            "detections": dets.len(),
            "above_overlay_score": dets.iter().filter(|d| d.score >= args.overlay_score).count(),
        }));
        all.extend(entries);
        pb.inc(1);
    }
    pb.finish_and_clear();
    for (k, a) in all.iter_mut().enumerate() {
        a.id = k as u64 + 1;
    }
    let det_path = out.join("detections.json");
    write_atomic(&det_path, |w| serde_json::to_writer(w, &all).map_err(std::io::Error::other))?;
    let report = json!({
        "model": model.display().to_string(),
        "layout": detector.layout().to_string(),
        "stages": detector.stages(),
        "classes": detector.classes(),
        "class_names": names,
        "backbone_blocks": detector.backbone_depths(),
        "load_s": load_s,
        "images": per_image,
        "median_ms": median(times.clone()),
        "detections": all.len(),
    });
    write_atomic(&out.join("report.json"), |w| {
        serde_json::to_writer_pretty(w, &report).map_err(std::io::Error::other)
    })?;
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        outln!(
            "{} ({}, {} stage{}, {} classes): {} image{}, {} detections, median {:.1} ms per image",
            model.display(),
            detector.layout(),
            detector.stages(),
            if detector.stages() == 1 { "" } else { "s" },
            detector.classes(),
            images.len(),
            if images.len() == 1 { "" } else { "s" },
            all.len(),
            median(times)
        );
        outln!("wrote {}", det_path.display());
    }
    Ok(())
}
