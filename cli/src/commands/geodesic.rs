//! `heapscan geodesic train|segment|eval`: few-shot instance segmentation of convex items in depth images; over
//! frames, the picking loop with its picks streamed live (`heapscan_pipelines::picking::run_picking`).

use heapscan_pointcloud::io::path_json::shown;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use heapscan_geodesic::ablation::{Ablation, ablate};
use heapscan_geodesic::{
    AnnotatedDepth, EndpointSampler, FeatureOptions, GeodesicNet, MaskShape, Method, Normalisation,
    PairOptions, SegmentOptions, TrainOptions, evaluate, segment, train,
};
use heapscan_pipelines::extract::FrameSource;
use heapscan_pipelines::live::FrameSink;
use heapscan_pipelines::picking::{PickingOptions, PickingReport, run_picking};
use heapscan_pointcloud::io::png::write_rgb8;
use heapscan_pointcloud::io::write_atomic;
use heapscan_pointcloud::{CameraIntrinsics, DepthImage, DepthPngOptions, LabelImage, Mask};
use serde_json::json;

use super::live_args::{LiveArgs, SourceArgs, finish, print_live};
use crate::progress::{Bars, bar};

/// `heapscan geodesic` subcommands.
#[derive(Subcommand)]
pub enum GeodesicCommand {
    /// Train the geodesic classifier on a few annotated depth images (depth.png + labels.png folders).
    Train(TrainArgs),
    /// Segment the pickable items of a depth image, tallest first.
    Segment(Box<SegmentArgs>),
    /// Evaluate on annotated depth images: the paper's mean IoU, matched IoU, mask AP, time; baselines alongside.
    Eval(EvalArgs),
    /// The paper's ablations: train and evaluate once per value of bins, training images, β or normalisation
    /// (inference with the fast preset: convex hulls, 1000 endpoints, 2 re-centred rounds).
    Ablate(AblateArgs),
}

/// What an ablation varies.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum AblationArg {
    /// Samples per geodesic (m): 5, 10, 20, 40.
    Bins,
    /// Training images: 1 to 5.
    Images,
    /// Systematic sampler circles (β): 5, 10, 15, 20, 30 (ζ = 2°).
    Beta,
    /// Profile normalisation: raw, start, chord.
    Normalisation,
}

/// Arguments of `heapscan geodesic ablate`.
#[derive(Args)]
pub struct AblateArgs {
    /// Annotated training scenes (at least 5 for `images`), or folders of them.
    #[arg(long, required = true, num_args = 1..)]
    train: Vec<PathBuf>,
    /// Annotated held-out scenes, or folders of them.
    #[arg(long, required = true, num_args = 1..)]
    test: Vec<PathBuf>,
    /// What to vary.
    #[arg(long, value_enum)]
    vary: AblationArg,
    /// Training images when not varied.
    #[arg(long, default_value_t = 3)]
    images: usize,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// Arguments of `heapscan geodesic`.
#[derive(Args)]
pub struct GeodesicArgs {
    #[command(subcommand)]
    command: GeodesicCommand,
}

/// Endpoint samplers.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SamplerArg {
    /// Uniformly random in the pick disc (`--endpoints`).
    Random,
    /// `--beta` circles every `--zeta` degrees.
    Systematic,
}

/// Mask shapes.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MaskArg {
    /// The convex hull of the inside endpoints (the paper).
    Hull,
    /// The union of each round's star: follows concave outlines; wants more endpoints.
    Star,
}

/// Inference presets.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PresetArg {
    /// Star masks, 4000 endpoints, 4 re-centred rounds.
    Accurate,
    /// Convex hulls, 1000 endpoints, 2 re-centred rounds.
    Fast,
    /// The paper's procedure: the convex hull of one round of 1000 endpoints.
    Paper,
}

/// Inference options shared by `segment` and `eval`.
#[derive(Args, Clone)]
pub struct InferenceArgs {
    /// Preset of the endpoint count, re-centred rounds and mask shape; the options below override it.
    #[arg(long, value_enum, default_value = "accurate")]
    preset: PresetArg,
    /// Endpoint sampler.
    #[arg(long, value_enum, default_value = "random")]
    sampler: SamplerArg,
    /// Random endpoints per round [accurate: 4000, fast and paper: 1000].
    #[arg(long)]
    endpoints: Option<usize>,
    /// Systematic sampler: circles (β).
    #[arg(long, default_value_t = 15, value_parser = clap::value_parser!(u32).range(1..=1000))]
    beta: u32,
    /// Systematic sampler: angular step in degrees (ζ).
    #[arg(long, default_value_t = 2.0, value_parser = super::f32_in(0.01, 180.0))]
    zeta: f32,
    /// Most instances per image.
    #[arg(long, default_value_t = 5)]
    max_instances: usize,
    /// Extra rounds from the centre of what was found, 0 for the paper's single round from the seed
    /// [accurate: 4, fast: 2, paper: 0].
    #[arg(long)]
    recentre: Option<usize>,
    /// The mask's shape [accurate: star, fast and paper: hull].
    #[arg(long, value_enum)]
    mask: Option<MaskArg>,
}

impl InferenceArgs {
    fn options(&self) -> SegmentOptions {
        let preset = match self.preset {
            PresetArg::Accurate => SegmentOptions::default(),
            PresetArg::Fast => SegmentOptions::fast(),
            PresetArg::Paper => SegmentOptions::paper(),
        };
        let sampler = match (self.sampler, preset.sampler) {
            (SamplerArg::Systematic, _) => {
                EndpointSampler::Systematic { radii: self.beta as usize, step_deg: self.zeta }
            }
            (SamplerArg::Random, EndpointSampler::Random { count }) => {
                EndpointSampler::Random { count: self.endpoints.unwrap_or(count) }
            }
            (SamplerArg::Random, other) => other,
        };
        SegmentOptions {
            sampler,
            max_instances: self.max_instances,
            recentre: self.recentre.unwrap_or(preset.recentre),
            mask: match self.mask {
                None => preset.mask,
                Some(MaskArg::Hull) => MaskShape::Hull,
                Some(MaskArg::Star) => MaskShape::Star,
            },
            ..preset
        }
    }
}

/// Arguments of `heapscan geodesic train`.
#[derive(Args)]
pub struct TrainArgs {
    /// Annotated scene folders (depth.png, labels.png, optional intrinsics.json), or folders of them.
    #[arg(long, required = true, num_args = 1..)]
    scenes: Vec<PathBuf>,
    /// Use only the first N scenes found (the paper trains on 3).
    #[arg(long)]
    images: Option<usize>,
    /// Annotated scenes for early stopping (default: 10 % of the training geodesics held out).
    #[arg(long, num_args = 1..)]
    validation: Vec<PathBuf>,
    /// Output model (.safetensors).
    #[arg(long)]
    out: PathBuf,
    /// Samples per geodesic (m).
    #[arg(long, default_value_t = 10)]
    bins: usize,
    /// Profile normalisation: raw, start or chord.
    #[arg(long, default_value = "chord")]
    normalisation: String,
    /// Most epochs.
    #[arg(long, default_value_t = 500)]
    epochs: usize,
    /// Random pixels per image (M); all their pairs are geodesics.
    #[arg(long, default_value_t = 200)]
    pixels: usize,
    /// Extra seed-anchored geodesics per instance (0: the paper's random pairs only).
    #[arg(long, default_value_t = 50)]
    seed_pairs: usize,
    /// Class name stored in the model.
    #[arg(long)]
    class: Option<String>,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// Arguments of `heapscan geodesic segment`.
#[derive(Args)]
pub struct SegmentArgs {
    /// Model file from `heapscan geodesic train`.
    #[arg(long)]
    model: PathBuf,
    /// Depth image (16-bit PNG, mm), or use `--frames`, `--watch` or `--replay`.
    #[arg(long, required_unless_present_any = ["frames", "watch", "replay"], conflicts_with_all = ["frames", "watch", "replay"])]
    depth: Option<PathBuf>,
    /// A folder of depth frames `*/` each with depth.png and intrinsics.json (the `bin` fixtures' layout; a
    /// roi.png or scene.json beside sets the workspace): segmented in order, the picks streamed with `--live`.
    #[arg(long, conflicts_with_all = ["watch", "replay"])]
    frames: Option<PathBuf>,
    #[command(flatten)]
    source: SourceArgs,
    #[command(flatten)]
    live: LiveArgs,
    /// With frames: also record the messages `--live` streams to this MCAP file.
    #[arg(long)]
    mcap: Option<PathBuf>,
    /// Intrinsics (ROS YAML or Open3D JSON): metric pick radius, height above the floor, pick points.
    #[arg(long)]
    intrinsics: Option<PathBuf>,
    /// Workspace mask (PNG, non-zero = where items may be picked); default: roi.png beside the depth, or the bin
    /// opening of a `heapscan fixtures bin` scene.json there.
    #[arg(long)]
    roi: Option<PathBuf>,
    /// Output folder: labels.png, instances.json, overlay.png (with frames: labels.png and instances.json per
    /// frame, report.json).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    inference: InferenceArgs,
}

/// Methods for `eval`.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    /// The geodesic classifier.
    Geodesic,
    /// k-means on 3-D points (k = true instances + 1).
    Kmeans,
    /// Gaussian mixture on 3-D points (k = true instances + 1).
    Gmm,
    /// Marker-based watershed on the depth image (OpenCV).
    Watershed,
    /// All of them.
    All,
}

/// Arguments of `heapscan geodesic eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// Model file (needed for the geodesic method).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Annotated scene folders, or folders of them.
    #[arg(long, required = true, num_args = 1..)]
    scenes: Vec<PathBuf>,
    /// Method(s).
    #[arg(long, value_enum, default_value = "all")]
    method: MethodArg,
    #[command(flatten)]
    inference: InferenceArgs,
}

fn read_intrinsics(path: &Path) -> Result<CameraIntrinsics> {
    CameraIntrinsics::read(path).with_context(|| format!("reading intrinsics {}", path.display()))
}

fn load_scenes(paths: &[PathBuf], limit: Option<usize>) -> Result<Vec<AnnotatedDepth>> {
    Ok(heapscan_pipelines::scenes::load_annotated_scenes(paths, limit)?)
}

/// Runs `heapscan geodesic`.
pub fn run(args: &GeodesicArgs, json_out: bool) -> Result<()> {
    match &args.command {
        GeodesicCommand::Train(a) => run_train(a, json_out),
        GeodesicCommand::Segment(a) => run_segment(a, json_out),
        GeodesicCommand::Eval(a) => run_eval(a, json_out),
        GeodesicCommand::Ablate(a) => run_ablate(a, json_out),
    }
}

fn run_train(a: &TrainArgs, json_out: bool) -> Result<()> {
    let images = load_scenes(&a.scenes, a.images)?;
    let validation = if a.validation.is_empty() { Vec::new() } else { load_scenes(&a.validation, None)? };
    let options = TrainOptions {
        features: FeatureOptions { bins: a.bins, normalisation: Normalisation::from_name(&a.normalisation)? },
        pairs: PairOptions {
            pixels_per_image: a.pixels,
            seed_pairs_per_instance: a.seed_pairs,
            seed: a.seed,
            ..PairOptions::default()
        },
        epochs: a.epochs,
        seed: a.seed,
        ..TrainOptions::default()
    };
    let pb = bar(a.epochs as u64, "epochs");
    let t = Instant::now();
    let (mut net, report) = train(&images, &validation, &options, |e| {
        pb.set_position(e.epoch as u64);
        pb.set_message(format!("loss {:.4} val {:.3}", e.loss, e.validation_accuracy));
    })?;
    pb.finish_and_clear();
    let seconds = t.elapsed().as_secs_f64();
    net.config.class = a.class.clone();
    net.save(&a.out)?;
    if json_out {
        outln!(
            "{}",
            serde_json::to_string_pretty(
                &json!({ "model": shown(&a.out), "images": images.len(), "seconds": seconds, "report": report })
            )?
        );
    } else {
        outln!(
            "{}: trained on {} images ({} / {} same / cross-item geodesics) in {seconds:.1} s; epoch {} of {} kept, validation accuracy {:.3}; pick radius {:.1} px{}",
            a.out.display(),
            images.len(),
            report.train_pairs.0,
            report.train_pairs.1,
            report.best_epoch,
            report.epochs,
            report.best_validation_accuracy,
            report.pick_radius.0,
            report.pick_radius.1.map_or(String::new(), |m| format!(" / {m:.3} m"))
        );
    }
    Ok(())
}

fn run_segment(a: &SegmentArgs, json_out: bool) -> Result<()> {
    if a.frames.is_some() || a.source.given() {
        return run_picking_frames(a, json_out);
    }
    let Some(depth_path) = &a.depth else {
        bail!("geodesic segment needs --depth, --frames, --watch or --replay")
    };
    let net = GeodesicNet::load(&a.model)?;
    let depth = DepthImage::read_png(depth_path, &DepthPngOptions::default())?;
    let intrinsics = a.intrinsics.as_deref().map(read_intrinsics).transpose()?;
    // The workspace: --roi, else a roi.png or a fixture's scene.json beside the depth.
    let roi = match &a.roi {
        Some(p) => Some(Mask::read_png(p)?),
        None => match depth_path.parent() {
            Some(dir) => heapscan_pipelines::scenes::workspace(
                dir,
                intrinsics.as_ref(),
                depth.width(),
                depth.height(),
            )?,
            None => None,
        },
    };
    let t = Instant::now();
    let seg = segment(&net, &depth, intrinsics.as_ref(), roi.as_ref(), &a.inference.options())
        .with_context(|| format!("segmenting {}", depth_path.display()))?;
    let seconds = t.elapsed().as_secs_f64();
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    LabelImage::from_ids(seg.width, seg.height, seg.labels.clone())?.write_png(&a.out.join("labels.png"))?;
    let rgb = heapscan_geodesic::overlay::overlay(&depth, &seg);
    write_rgb8(&a.out.join("overlay.png"), seg.width, seg.height, &rgb)?;
    let report = json!({ "depth": shown(depth_path), "seconds": seconds, "instances": seg.instances });
    let text = serde_json::to_string_pretty(&report)?;
    write_atomic(&a.out.join("instances.json"), |w| w.write_all(text.as_bytes()))?;
    if json_out {
        outln!("{text}");
    } else {
        outln!(
            "{}: {} instances in {:.1} ms → {}",
            depth_path.display(),
            seg.instances.len(),
            1e3 * seconds,
            a.out.display()
        );
        outln!("{:>3} {:>10} {:>8} {:>7} {:>6}  pick point (m)", "id", "seed", "depth m", "area", "score");
        for i in &seg.instances {
            let pick =
                i.pick_point_cam.map_or("-".into(), |p| format!("{:.3} {:.3} {:.3}", p[0], p[1], p[2]));
            outln!(
                "{:>3} {:>10} {:>8.3} {:>7} {:>6.3}  {pick}",
                i.id,
                format!("{},{}", i.seed[0], i.seed[1]),
                i.seed_depth_m,
                i.area_px,
                i.score
            );
        }
    }
    Ok(())
}

/// `geodesic segment` over frames: the picking loop, streamed live with `--live`.
fn run_picking_frames(a: &SegmentArgs, json_out: bool) -> Result<()> {
    let frames = match &a.frames {
        Some(dir) => FrameSource::Folder(dir.clone()),
        None => a.source.source()?,
    };
    let options = PickingOptions {
        model: a.model.clone(),
        frames,
        out: a.out.clone(),
        segment: a.inference.options(),
        depth_scale: heapscan_pointcloud::DEFAULT_DEPTH_SCALE,
        max_frames: a.source.max_frames,
        stream: Default::default(),
        mcap: a.mcap.clone(),
    };
    let server = a.live.start()?;
    let report = run_picking(&options, &Bars::default(), server.as_ref().map(|s| s as &dyn FrameSink));
    let stats = server.map(finish);
    let report = report?;
    if json_out {
        #[derive(serde::Serialize)]
        struct Out<'a> {
            #[serde(flatten)]
            report: &'a PickingReport,
            live: Option<&'a heapscan_serve::live::LiveStats>,
        }
        outln!("{}", serde_json::to_string_pretty(&Out { report: &report, live: stats.as_ref() })?);
        return Ok(());
    }
    outln!(
        "{} frame(s): {:.2} frames/s, {:.1} ms per frame in the classifier; labels and instances in {}",
        report.frames,
        report.fps,
        report.per_frame.iter().map(|f| f.segment_ms).sum::<f64>() / report.frames as f64,
        a.out.display()
    );
    if report.skipped > 0 {
        outln!("{} frame(s) of the source skipped while the classifier was busy", report.skipped);
    }
    for f in &report.per_frame {
        let pick = f.pick_point_cam.map_or("-".into(), |p| format!("{:.3} {:.3} {:.3}", p[0], p[1], p[2]));
        outln!("  {}: {} item(s), pick first at {pick} m", f.frame, f.instances);
    }
    if let Some(l) = &stats {
        print_live(l, report.messages_ms);
    }
    Ok(())
}

fn run_eval(a: &EvalArgs, json_out: bool) -> Result<()> {
    let images = load_scenes(&a.scenes, None)?;
    let net = a.model.as_deref().map(GeodesicNet::load).transpose()?;
    let methods: Vec<Method> = match a.method {
        MethodArg::Geodesic => vec![Method::Geodesic],
        MethodArg::Kmeans => vec![Method::KMeans],
        MethodArg::Gmm => vec![Method::Gmm],
        MethodArg::Watershed => vec![Method::Watershed],
        MethodArg::All if net.is_some() => {
            vec![Method::Geodesic, Method::KMeans, Method::Gmm, Method::Watershed]
        }
        MethodArg::All => vec![Method::KMeans, Method::Gmm, Method::Watershed],
    };
    if methods.contains(&Method::Geodesic) && net.is_none() {
        bail!("the geodesic method needs --model");
    }
    let mut reports = Vec::new();
    for m in methods {
        reports.push(evaluate(m, net.as_ref(), &images, &a.inference.options())?);
    }
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&reports)?);
    } else {
        outln!("{} images", images.len());
        outln!(
            "{:<10} {:>10} {:>12} {:>8} {:>8} {:>10} {:>12}",
            "method",
            "mean IoU",
            "matched IoU",
            "mask AP",
            "AP50",
            "instances",
            "ms/instance"
        );
        for r in &reports {
            outln!(
                "{:<10} {:>10.3} {:>12.3} {:>8.3} {:>8.3} {:>10} {:>12.2}",
                r.method.name(),
                r.mean_iou,
                r.matched_iou,
                r.mask_ap.ap,
                r.mask_ap.ap50,
                r.instances,
                r.ms_per_instance
            );
        }
    }
    Ok(())
}

fn run_ablate(a: &AblateArgs, json_out: bool) -> Result<()> {
    let train_all = load_scenes(&a.train, None)?;
    let test = load_scenes(&a.test, None)?;
    let vary = match a.vary {
        AblationArg::Bins => Ablation::Bins,
        AblationArg::Images => Ablation::Images,
        AblationArg::Beta => Ablation::Beta,
        AblationArg::Normalisation => Ablation::Normalisation,
    };
    let pb = bar(0, "ablation");
    let rows = ablate(vary, &train_all, &test, a.images, a.seed, &|done, total| {
        pb.set_length(total as u64);
        pb.set_position(done as u64);
    });
    pb.finish_and_clear();
    let rows = rows?;
    if json_out {
        outln!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        outln!("{} test images", test.len());
        outln!(
            "{:<22} {:>10} {:>12} {:>8} {:>10} {:>9} {:>12}",
            "run",
            "mean IoU",
            "matched IoU",
            "mask AP",
            "instances",
            "train s",
            "ms/instance"
        );
        for r in &rows {
            outln!(
                "{:<22} {:>10.3} {:>12.3} {:>8.3} {:>10} {:>9.1} {:>12.2}",
                r.run,
                r.mean_iou,
                r.matched_iou,
                r.mask_ap,
                r.instances,
                r.train_seconds,
                r.ms_per_instance
            );
        }
    }
    Ok(())
}

impl GeodesicArgs {
    /// What the command writes.
    pub fn outputs(&self) -> super::Outputs<'_> {
        match &self.command {
            GeodesicCommand::Train(a) => super::Outputs::files(&[("--out", Some(&a.out))]),
            GeodesicCommand::Segment(a) => super::Outputs {
                folder: Some((&a.out, "geodesic segment")),
                files: a.mcap.as_deref().map(|m| ("--mcap", m)).into_iter().collect(),
            },
            GeodesicCommand::Eval(_) | GeodesicCommand::Ablate(_) => super::Outputs::default(),
        }
    }
}
