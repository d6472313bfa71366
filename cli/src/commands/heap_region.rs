//! `heapscan heap-region`: find the garbage heap in photos (edge density, sliding-window MLP, box-regression CNN),
//! train the learned finders on `heap` data sets, and evaluate by box IoU against the true heap extent.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use heapscan_pointcloud::ColorImage;
use heapscan_segnet::heap_region::{Finder, FinderKind, HeapPhoto, read_heap_set, train_finder};
use serde_json::json;

use crate::progress::bar;
use heapscan_pipelines::detect::list_images;

/// The finders.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum, Debug)]
pub enum FinderArg {
    /// Canny edge density in 100 × 100 windows (no training).
    Edges,
    /// Sliding-window MLP on 32 × 32 patches (needs `--model`).
    Mlp,
    /// Box-regression CNN (needs `--model`).
    Cnn,
    /// The compact Cascade Mask R-CNN trained on the one class `heap` (needs `--model`).
    Detector,
}

/// `heapscan heap-region` subcommands.
#[derive(Subcommand)]
pub enum HeapRegionCommand {
    /// Find the heap in photos; writes one mask PNG per photo (usable as `heapscan sfm --masks`) and boxes.json.
    Find(FindArgs),
    /// Train the MLP or the CNN on `heap` data sets (folders with images/ and truth/heap_masks/).
    Train(TrainArgs),
    /// Box IoU of a finder against the true heap extent of `heap` data sets.
    Eval(EvalArgs),
}

/// Arguments of `heapscan heap-region`.
#[derive(Args)]
pub struct HeapRegionArgs {
    #[command(subcommand)]
    command: HeapRegionCommand,
}

/// Arguments of `heapscan heap-region find`.
#[derive(Args)]
pub struct FindArgs {
    /// A folder of photos, or one photo.
    #[arg(long)]
    images: PathBuf,
    /// Which finder.
    #[arg(long, value_enum, default_value = "cnn")]
    method: FinderArg,
    /// The trained model of `mlp` or `cnn`.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Context kept around the heap, as a share of its size on every side.
    #[arg(long, default_value_t = 0.15)]
    margin: f64,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

/// Arguments of `heapscan heap-region train`.
#[derive(Args)]
pub struct TrainArgs {
    /// `heap` data set folders.
    #[arg(long, required = true, num_args = 1..)]
    sets: Vec<PathBuf>,
    /// What to train.
    #[arg(long, value_enum)]
    method: FinderArg,
    /// Epochs (default: 8 for the MLP, 150 for the CNN); for the detector, training steps (default 1500).
    #[arg(long)]
    epochs: Option<usize>,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Model file to write (.safetensors).
    #[arg(long)]
    out: PathBuf,
}

/// Arguments of `heapscan heap-region eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// `heap` data set folders with true masks.
    #[arg(long, required = true, num_args = 1..)]
    sets: Vec<PathBuf>,
    /// Which finder.
    #[arg(long, value_enum)]
    method: FinderArg,
    /// The trained model of `mlp` or `cnn`.
    #[arg(long)]
    model: Option<PathBuf>,
}

impl From<FinderArg> for FinderKind {
    fn from(f: FinderArg) -> Self {
        match f {
            FinderArg::Edges => FinderKind::Edges,
            FinderArg::Mlp => FinderKind::Mlp,
            FinderArg::Cnn => FinderKind::Cnn,
            FinderArg::Detector => FinderKind::Detector,
        }
    }
}

/// The finder of `--method`, with its `--model`.
fn load_finder(method: FinderArg, model: Option<&std::path::Path>) -> Result<Finder> {
    let kind = FinderKind::from(method);
    if kind.needs_model() && model.is_none() {
        bail!("--method {kind} needs --model (train one with `heapscan heap-region train`)");
    }
    Ok(Finder::load(kind, model)?)
}

fn read_sets(sets: &[PathBuf]) -> Result<Vec<HeapPhoto>> {
    let mut photos = Vec::new();
    for s in sets {
        photos.extend(read_heap_set(s).with_context(|| format!("{}", s.display()))?);
    }
    Ok(photos)
}

/// Runs `heapscan heap-region`.
pub fn run(args: &HeapRegionArgs, json_out: bool) -> Result<()> {
    match &args.command {
        HeapRegionCommand::Find(a) => find(a, json_out),
        HeapRegionCommand::Train(a) => train(a, json_out),
        HeapRegionCommand::Eval(a) => eval(a, json_out),
    }
}

fn find(args: &FindArgs, json_out: bool) -> Result<()> {
    let finder = load_finder(args.method, args.model.as_deref())?;
    let paths = list_images(&args.images)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("{}: cannot create", args.out.display()))?;
    let pb = bar(paths.len() as u64, "heap region");
    let mut boxes = Vec::new();
    for p in &paths {
        let image = ColorImage::read(p)?;
        let stem = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        match finder.find(&image)? {
            Some(r) => {
                let r = r.with_margin(args.margin);
                r.mask.write_png(&args.out.join(format!("{stem}.png")))?;
                boxes.push(json!({"photo": p.display().to_string(), "box": r.bbox}));
            }
            None => {
                pb.suspend(|| eprintln!("warning: {}: no heap found", p.display()));
                boxes.push(json!({"photo": p.display().to_string(), "box": null}));
            }
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    let report =
        json!({"method": FinderKind::from(args.method).name(), "margin": args.margin, "photos": boxes});
    heapscan_pointcloud::io::write_atomic(&args.out.join("boxes.json"), |w| {
        serde_json::to_writer_pretty(w, &report).map_err(std::io::Error::other)
    })?;
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let found = boxes.iter().filter(|b| !b["box"].is_null()).count();
        outln!("heap found in {found} of {} photos; masks in {}", paths.len(), args.out.display());
    }
    Ok(())
}

fn train(args: &TrainArgs, json_out: bool) -> Result<()> {
    let photos = read_sets(&args.sets)?;
    let pb = bar(args.epochs.unwrap_or(FinderKind::from(args.method).default_epochs()) as u64, "train");
    let t = train_finder(args.method.into(), &photos, args.epochs, args.seed, &args.out, &|e, loss| {
        pb.set_position(e as u64);
        pb.set_message(format!("loss {loss:.4}"));
    });
    pb.finish_and_clear();
    let t = t?;
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&t)?);
    } else {
        outln!(
            "trained on {} photos, {} epochs, final loss {:.4}, {:.1} s; wrote {}",
            t.photos,
            t.epochs,
            t.final_loss,
            t.seconds,
            t.model.display()
        );
    }
    Ok(())
}

fn eval(args: &EvalArgs, json_out: bool) -> Result<()> {
    let finder = load_finder(args.method, args.model.as_deref())?;
    let photos = read_sets(&args.sets)?;
    let pb = bar(photos.len() as u64, "eval");
    let e = finder.evaluate(&photos, &|done, _| pb.set_position(done as u64));
    pb.finish_and_clear();
    let e = e?;
    for p in &e.skipped {
        eprintln!("warning: {}: no true heap mask, skipped", p.display());
    }
    if json_out {
        let mut v = serde_json::to_value(&e)?;
        v["method"] = json!(FinderKind::from(args.method).name());
        outln!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        outln!(
            "{:?}: {} photos, box IoU mean {:.3}, median {:.3}",
            args.method,
            e.photos,
            e.mean_iou,
            e.median_iou
        );
    }
    Ok(())
}

impl HeapRegionArgs {
    /// What the command writes.
    pub fn outputs(&self) -> super::Outputs<'_> {
        match &self.command {
            HeapRegionCommand::Find(a) => super::Outputs::folder(&a.out, "heap-region find"),
            HeapRegionCommand::Train(a) => super::Outputs::files(&[("--out", Some(&a.out))]),
            HeapRegionCommand::Eval(_) => super::Outputs::default(),
        }
    }
}
