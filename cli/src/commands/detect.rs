//! `heapscan detect`: instance segmentation of RGB images with a Mask R-CNN or Cascade Mask R-CNN checkpoint
//! (torchvision or mmdetection layout, `.pth` or safetensors); COCO results JSON with RLE masks and overlays.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use heapscan_pipelines::detect::{DetectOptions, run_detect};
use heapscan_pointcloud::coco::CocoDataset;
use heapscan_pointcloud::coco_eval::{IouType, evaluate, read_results};
use heapscan_segnet::DetectorOptions;

use crate::progress::Bars;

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
    let (Some(model), Some(images), Some(out)) = (&args.model, &args.image, &args.out) else {
        bail!("detect needs --model, --image and --out");
    };
    let options = DetectOptions {
        model: model.clone(),
        images: images.clone(),
        out: out.clone(),
        coco: args.coco.clone(),
        class_names: args.class_names.clone(),
        min_size: args.min_size,
        max_size: args.max_size,
        detector: DetectorOptions {
            score_threshold: args.score_threshold,
            rpn_post_nms_top_n: args.proposals,
            nms_threshold: args.nms,
            max_detections: args.max_detections,
            mask_threshold: args.mask_threshold,
            ..Default::default()
        },
        overlay_score: (!args.no_overlay).then_some(args.overlay_score),
        repeat: args.repeat,
    };
    let r = run_detect(&options, &Bars::default())?;
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        let plural = |n: usize| if n == 1 { "" } else { "s" };
        outln!(
            "{} ({}, {} stage{}, {} classes): {} image{}, {} detections, median {:.1} ms per image",
            model.display(),
            r.layout,
            r.stages,
            plural(r.stages),
            r.classes,
            r.images.len(),
            plural(r.images.len()),
            r.detections,
            r.median_ms
        );
        outln!("wrote {}", r.results.display());
    }
    Ok(())
}

impl DetectArgs {
    /// What the command writes.
    pub fn outputs(&self) -> super::Outputs<'_> {
        match &self.command {
            Some(DetectCommand::Eval(_)) => super::Outputs::default(),
            Some(DetectCommand::Train(t)) => t.outputs(),
            None => self.run.out.as_deref().map(|d| super::Outputs::folder(d, "detect")).unwrap_or_default(),
        }
    }
}
