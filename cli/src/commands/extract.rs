//! `heapscan extract`: the food paper's whole frame pipeline — detect instances in the colour frame, cut the
//! registered depth frame with their masks into one cloud per class and per instance with centroids and grasp
//! data, write PLY files and an MCAP recording of ROS 2 messages, and with `--live` stream the same messages to
//! Foxglove or a robot over the Foxglove WebSocket protocol; frames per second and latency reported (the library
//! calls are `heapscan_pipelines::extract::run_extract_to` and `heapscan_serve::live::LiveServer`).

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;
use heapscan_pipelines::extract::{
    EXTRACT_PROPOSALS, ExtractOptions, ExtractReport, FrameSource, run_extract_to,
};
use heapscan_serve::live::LiveStats;

use super::live_args::{LiveArgs, SourceArgs, finish, print_live};
use crate::progress::Bars;

/// Arguments of `heapscan extract`.
#[derive(Args)]
pub struct ExtractArgs {
    /// Detector checkpoint (as `heapscan detect --model`).
    #[arg(long)]
    model: PathBuf,
    /// Colour frame registered to the depth frame (one frame), or use `--frames`, `--watch` or `--replay`.
    #[arg(long, required_unless_present_any = ["frames", "watch", "replay"], conflicts_with_all = ["watch", "replay"])]
    color: Option<PathBuf>,
    /// Depth PNG (16-bit) of the same frame.
    #[arg(long, required_unless_present_any = ["frames", "watch", "replay"], conflicts_with_all = ["watch", "replay"])]
    depth: Option<PathBuf>,
    /// Intrinsics (.json Open3D or .yaml ROS camera_info) of the depth frame.
    #[arg(long, required_unless_present_any = ["frames", "watch", "replay"], conflicts_with_all = ["watch", "replay"])]
    intrinsics: Option<PathBuf>,
    /// A folder of frames `*/` each with color.png, depth.png and intrinsics.json (the `rgbd` fixtures' layout).
    #[arg(long, conflicts_with_all = ["color", "depth", "intrinsics", "watch", "replay"])]
    frames: Option<PathBuf>,
    #[command(flatten)]
    source: SourceArgs,
    #[command(flatten)]
    live: LiveArgs,
    /// Output folder: clouds per frame, detections, report.json.
    #[arg(long)]
    out: PathBuf,
    /// Also write an MCAP recording of the frames' ROS 2 messages (the ones `--live` streams) to this file.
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

impl ExtractArgs {
    fn options(&self) -> Result<ExtractOptions> {
        let frames = match (&self.frames, &self.color, &self.depth, &self.intrinsics) {
            _ if self.source.given() => self.source.source()?,
            (Some(dir), ..) => FrameSource::Folder(dir.clone()),
            (None, Some(color), Some(depth), Some(intrinsics)) => FrameSource::Files {
                color: color.clone(),
                depth: depth.clone(),
                intrinsics: intrinsics.clone(),
            },
            _ => bail!("extract needs --color, --depth and --intrinsics, or --frames"),
        };
        Ok(ExtractOptions {
            model: self.model.clone(),
            frames,
            out: self.out.clone(),
            mcap: self.mcap.clone(),
            class_names: self.class_names.clone(),
            score_threshold: self.score_threshold,
            min_size: self.min_size,
            proposals: self.proposals,
            depth_scale: self.depth_scale,
            erode_px: self.erode,
            class_colours: self.class_colours,
            max_frames: self.source.max_frames,
            stream: Default::default(),
        })
    }
}

/// Runs `heapscan extract`.
pub fn run(args: &ExtractArgs, json_out: bool) -> Result<()> {
    let options = args.options()?;
    options.validate()?;
    let Some(server) = args.live.start()? else {
        let report = run_extract_to(&options, &Bars::default(), None)?;
        return print(&report, None, json_out, args);
    };
    let report = run_extract_to(&options, &Bars::default(), Some(&server));
    let stats = finish(server);
    print(&report?, Some(&stats), json_out, args)
}

fn print(report: &ExtractReport, live: Option<&LiveStats>, json_out: bool, args: &ExtractArgs) -> Result<()> {
    if json_out {
        #[derive(serde::Serialize)]
        struct Out<'a> {
            #[serde(flatten)]
            report: &'a ExtractReport,
            live: Option<&'a LiveStats>,
        }
        outln!("{}", serde_json::to_string_pretty(&Out { report, live })?);
        return Ok(());
    }
    let t = &report.ms_per_frame;
    outln!(
        "{} frame{}: {:.2} frames/s (detector {:.0} ms, clouds {:.1} ms per frame); clouds in {}",
        report.frames,
        if report.frames == 1 { "" } else { "s" },
        report.fps,
        t.detect,
        t.clouds,
        args.out.display()
    );
    if report.skipped > 0 {
        outln!("{} frame(s) of the source skipped while the detector was busy", report.skipped);
    }
    if let Some(l) = live {
        print_live(l, t.messages);
    }
    Ok(())
}

impl ExtractArgs {
    /// What the command writes.
    pub fn outputs(&self) -> super::Outputs<'_> {
        super::Outputs {
            folder: Some((&self.out, "extract")),
            files: self.mcap.as_deref().map(|m| ("--mcap", m)).into_iter().collect(),
        }
    }
}
