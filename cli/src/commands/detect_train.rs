//! `heapscan detect train`: trains the compact Cascade Mask R-CNN on a COCO data set, with checkpoints that an
//! interrupted run resumes from, and writes a model that `heapscan detect` and `heapscan extract` load.

use heapscan_pointcloud::io::path_json::shown;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use heapscan_segnet::training::{Dataset, ModelConfig, TrainOptions, Trainer};

use crate::progress::bar;

/// Arguments of `heapscan detect train`.
#[derive(Args)]
pub struct TrainArgs {
    /// Training annotations: a COCO instances file with RLE masks.
    #[arg(long)]
    coco: PathBuf,
    /// Folder the COCO file's image paths are relative to (default: the COCO file's folder).
    #[arg(long)]
    images: Option<PathBuf>,
    /// The trained model (safetensors, mmdetection layout, class names and input size in its metadata).
    #[arg(long)]
    out: PathBuf,
    /// Training checkpoint (weights, optimiser state, step), written every `--checkpoint-every` steps
    /// (default: `<out>.ckpt.safetensors`).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Continue from the checkpoint when it exists (its options win, except --iterations).
    #[arg(long)]
    resume: bool,
    /// Fine-tune: start from this model's weights (a model of this family, e.g. one `detect train` wrote; its
    /// architecture is read off it); class heads start afresh when the data set has other classes.
    #[arg(long, conflicts_with_all = ["widths", "fpn_channels", "anchor_size"])]
    init: Option<PathBuf>,
    /// Training steps, one image each.
    #[arg(long, default_value_t = 3000)]
    iterations: usize,
    /// Peak learning rate (AdamW, linear warm-up, cosine decay).
    #[arg(long, default_value_t = 2e-3)]
    lr: f64,
    /// Warm-up steps.
    #[arg(long, default_value_t = 100)]
    warmup: usize,
    /// Short side the images are scaled to before augmentation (their own size when absent).
    #[arg(long)]
    min_size: Option<usize>,
    /// Scale jitter: factors drawn from [1 − s, 1 + s] around --min-size.
    #[arg(long, default_value_t = 0.2)]
    scale_jitter: f32,
    /// Colour jitter (brightness, contrast, saturation within 1 ± this).
    #[arg(long, default_value_t = 0.2)]
    colour_jitter: f32,
    /// No horizontal flips.
    #[arg(long)]
    no_flip: bool,
    /// Positives per stage that train the mask heads (0: all).
    #[arg(long, default_value_t = 64)]
    mask_rois: usize,
    /// Seed of the weights, the order and the augmentation.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Steps between checkpoints.
    #[arg(long, default_value_t = 100)]
    checkpoint_every: usize,
    /// Channels of the trunk's stem/stages, comma-separated (four values; the defaults are the food preset's,
    /// `16,32,64,128` the lighter compact cascade's).
    #[arg(long, value_delimiter = ',', default_values_t = [32, 64, 96, 128])]
    widths: Vec<usize>,
    /// FPN channels.
    #[arg(long, default_value_t = 64)]
    fpn_channels: usize,
    /// Side of the RPN's square anchors on P2 in pixels, doubled on each coarser level (32: mmdetection's 32–512);
    /// smaller anchors give small items positive anchors to learn from (the food preset: 16).
    #[arg(long, default_value_t = 16.0)]
    anchor_size: f32,
    /// When stderr is not a terminal (no progress bar), print the losses every this many steps.
    #[arg(long, default_value_t = 50)]
    log_every: usize,
}

/// Runs `heapscan detect train`.
pub fn run(args: &TrainArgs, json_out: bool) -> Result<()> {
    let images =
        args.images.clone().unwrap_or_else(|| args.coco.parent().unwrap_or(Path::new(".")).to_path_buf());
    let data = Dataset::from_coco(&args.coco, &images)?;
    let (h, w) = (data.samples[0].height, data.samples[0].width);
    let min_size = args.min_size.unwrap_or(h.min(w));
    let max_size = (h.max(w) * min_size).div_ceil(h.min(w).max(1));
    let checkpoint = args.checkpoint.clone().unwrap_or_else(|| {
        let mut name = args.out.file_name().map(|n| n.to_os_string()).unwrap_or_default();
        name.push(".ckpt.safetensors");
        args.out.with_file_name(name)
    });
    let mut trainer = if args.resume && checkpoint.is_file() {
        let t = Trainer::resume(&checkpoint, Some(args.iterations))?;
        eprintln!("resuming {} at step {}", checkpoint.display(), t.steps());
        t
    } else {
        let [a, b, c, d] = args.widths[..] else {
            bail!("--widths needs four values, got {}", args.widths.len());
        };
        let config = ModelConfig {
            widths: [a, b, c, d],
            fpn_channels: args.fpn_channels,
            anchor_size: args.anchor_size,
            ..ModelConfig::food(data.class_names.len())
        };
        let mut options = TrainOptions {
            iterations: args.iterations,
            learning_rate: args.lr,
            warmup: args.warmup,
            min_size: args.min_size.unwrap_or(0),
            seed: args.seed,
            checkpoint_every: args.checkpoint_every,
            ..TrainOptions::default()
        };
        options.augment.flip = !args.no_flip;
        options.augment.scale = (1.0 - args.scale_jitter, 1.0 + args.scale_jitter);
        options.augment.colour = args.colour_jitter;
        options.step.mask_rois = args.mask_rois;
        match &args.init {
            Some(init) => {
                let (t, fresh) = Trainer::fine_tune(init, data.class_names.clone(), options)
                    .with_context(|| format!("starting from {}", init.display()))?;
                if !fresh.is_empty() {
                    eprintln!("new class heads (the data set has other classes): {}", fresh.join(", "));
                }
                t
            }
            None => Trainer::new(config, data.class_names.clone(), options)?,
        }
    };
    let pb = bar(args.iterations as u64, "train");
    pb.set_position(trainer.steps() as u64);
    let summary = trainer.train(&data, Some(&checkpoint), |r| {
        pb.set_position(r.step as u64);
        let l = &r.losses;
        let line = format!(
            "loss {:.3} (rpn {:.3}/{:.3}, cls {:.3}, box {:.3}, mask {:.3})",
            l.total,
            l.rpn_cls,
            l.rpn_box,
            l.cls.first().copied().unwrap_or(0.0),
            l.boxes.first().copied().unwrap_or(0.0),
            l.masks.first().copied().unwrap_or(0.0)
        );
        if pb.is_hidden() && args.log_every > 0 && r.step % args.log_every == 0 {
            eprintln!("step {}/{} lr {:.2e} grad {:.2}: {line}", r.step, r.of, r.learning_rate, r.grad_norm);
        }
        pb.set_message(line);
    });
    pb.finish_and_clear();
    let summary = summary.with_context(|| format!("training on {}", args.coco.display()))?;
    trainer.export(&args.out, min_size, max_size)?;
    let report = serde_json::json!({
        "model": shown(&args.out),
        "checkpoint": checkpoint,
        "classes": data.class_names,
        "images": data.samples.len(),
        "min_size": min_size,
        "max_size": max_size,
        "summary": summary,
    });
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let l = &summary.final_losses;
        outln!(
            "trained {} steps ({} this run) on {} images in {:.0} s",
            summary.steps,
            summary.steps - summary.resumed_from,
            data.samples.len(),
            summary.seconds
        );
        outln!(
            "final losses: total {:.3}, rpn {:.3} / {:.3}, cls {:?}, box {:?}, mask {:?}",
            l.total,
            l.rpn_cls,
            l.rpn_box,
            l.cls,
            l.boxes,
            l.masks
        );
        outln!("model: {} (checkpoint {})", args.out.display(), checkpoint.display());
    }
    Ok(())
}

impl TrainArgs {
    /// What the command writes.
    pub fn outputs(&self) -> super::Outputs<'_> {
        super::Outputs::files(&[("--out", Some(&self.out)), ("--checkpoint", self.checkpoint.as_deref())])
    }
}
