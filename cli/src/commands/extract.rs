//! `heapscan extract`: the food paper's whole frame pipeline — detect instances in the colour frame, cut the
//! registered depth frame with their masks into one cloud per class and per instance with centroids and grasp
//! data, write PLY files and an MCAP recording of ROS 2 messages, and with `--live` stream the same messages to
//! Foxglove or a robot over the Foxglove WebSocket protocol; frames per second and latency reported (the library
//! calls are `heapscan_pipelines::extract::run_extract_to` and `heapscan_serve::live::LiveServer`).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Result, bail};
use clap::Args;
use heapscan_pipelines::extract::{
    EXTRACT_PROPOSALS, ExtractOptions, ExtractReport, FrameSource, run_extract_to,
};
use heapscan_pipelines::live::RgbdTopics;
use heapscan_serve::live::{LiveOptions, LiveServer, LiveStats};

use crate::progress::Bars;

/// Arguments of `heapscan extract`.
#[derive(Args)]
pub struct ExtractArgs {
    /// Detector checkpoint (as `heapscan detect --model`).
    #[arg(long)]
    model: PathBuf,
    /// Colour frame registered to the depth frame (one frame), or use `--frames`, `--watch` or `--replay`.
    #[arg(long, required_unless_present_any = ["frames", "watch", "replay"])]
    color: Option<PathBuf>,
    /// Depth PNG (16-bit) of the same frame.
    #[arg(long, required_unless_present_any = ["frames", "watch", "replay"])]
    depth: Option<PathBuf>,
    /// Intrinsics (.json Open3D or .yaml ROS camera_info) of the depth frame.
    #[arg(long, required_unless_present_any = ["frames", "watch", "replay"])]
    intrinsics: Option<PathBuf>,
    /// A folder of frames `*/` each with color.png, depth.png and intrinsics.json (the `rgbd` fixtures' layout).
    #[arg(long, conflicts_with_all = ["color", "depth", "intrinsics", "watch", "replay"])]
    frames: Option<PathBuf>,
    /// A folder watched for new frame folders (the `--frames` layout), each taken once its files read whole.
    #[arg(long, conflicts_with_all = ["color", "depth", "intrinsics", "replay"])]
    watch: Option<PathBuf>,
    /// How often the watched folder is looked at (ms).
    #[arg(long, default_value_t = 50, requires = "watch")]
    poll_ms: u64,
    /// Stop watching when no new frame has come for this many seconds (default: run until interrupted).
    #[arg(long, requires = "watch")]
    idle_exit: Option<f64>,
    /// An RGB-D MCAP recording to replay: colour and registered depth `sensor_msgs/msg/Image` topics and the
    /// depth's `sensor_msgs/msg/CameraInfo`, as the RealSense ROS 2 driver records them.
    #[arg(long, conflicts_with_all = ["color", "depth", "intrinsics"])]
    replay: Option<PathBuf>,
    /// Replay speed against the recording's clock (1: its own rate, skipping frames that come while the detector
    /// is busy; 0: every frame, as fast as they are processed).
    #[arg(long, default_value_t = 1.0, requires = "replay")]
    rate: f64,
    /// Colour topic of the recording (default: the one colour `Image` topic).
    #[arg(long, requires = "replay")]
    color_topic: Option<String>,
    /// Depth topic of the recording (default: the one depth `Image` topic).
    #[arg(long, requires = "replay")]
    depth_topic: Option<String>,
    /// Camera-info topic of the depth (default: the one beside the depth topic).
    #[arg(long, requires = "replay")]
    camera_info_topic: Option<String>,
    /// Stop after this many frames.
    #[arg(long)]
    max_frames: Option<u64>,
    /// Stream every frame live (Foxglove WebSocket protocol, ROS 2 CDR messages) on this address; without a
    /// value on Foxglove's default, 127.0.0.1:8765.
    #[arg(long, num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    live: Option<SocketAddr>,
    /// Whole frames queued for each live client before its oldest is dropped.
    #[arg(long, default_value_t = 4, requires = "live")]
    queue_frames: usize,
    /// Wait for this many live clients to connect before the first frame.
    #[arg(long, default_value_t = 0, requires = "live")]
    wait_clients: usize,
    /// Longest wait for them (s).
    #[arg(long, default_value_t = 60.0, requires = "live")]
    wait_timeout: f64,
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

impl ExtractArgs {
    fn options(&self) -> Result<ExtractOptions> {
        let frames = match (&self.frames, &self.color, &self.depth, &self.intrinsics) {
            _ if self.watch.is_some() || self.replay.is_some() => self.live_source()?,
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
            max_frames: self.max_frames,
            stream: Default::default(),
        })
    }

    /// A watched folder or a replayed recording, its options checked.
    fn live_source(&self) -> Result<FrameSource> {
        let seconds = |what: &str, s: f64| -> Result<Duration> {
            if !(s.is_finite() && s > 0.0 && s <= 86_400.0) {
                bail!("--{what} {s}: must be a number of seconds in (0, 86400]");
            }
            Ok(Duration::from_secs_f64(s))
        };
        if let Some(dir) = &self.watch {
            if !(1..=60_000).contains(&self.poll_ms) {
                bail!("--poll-ms {}: must be in 1..=60000", self.poll_ms);
            }
            let idle_exit = self.idle_exit.map(|s| seconds("idle-exit", s)).transpose()?;
            return Ok(FrameSource::Watch {
                dir: dir.clone(),
                poll: Duration::from_millis(self.poll_ms),
                idle_exit,
            });
        }
        let Some(path) = &self.replay else { bail!("extract needs --frames, --watch or --replay") };
        if !(self.rate.is_finite() && (0.0..=1000.0).contains(&self.rate)) {
            bail!("--rate {}: must be a speed in [0, 1000] (0: as fast as frames are processed)", self.rate);
        }
        let topics = RgbdTopics {
            color: self.color_topic.clone(),
            depth: self.depth_topic.clone(),
            camera_info: self.camera_info_topic.clone(),
        };
        Ok(FrameSource::Mcap { path: path.clone(), topics, rate: (self.rate > 0.0).then_some(self.rate) })
    }
}

/// Runs `heapscan extract`.
pub fn run(args: &ExtractArgs, json_out: bool) -> Result<()> {
    let options = args.options()?;
    options.validate()?;
    let Some(listen) = args.live else {
        let report = run_extract_to(&options, &Bars::default(), None)?;
        return print(&report, None, json_out, args);
    };
    let live = LiveOptions { listen, queue_frames: args.queue_frames, ..LiveOptions::default() };
    if !(args.wait_timeout.is_finite() && args.wait_timeout > 0.0) {
        bail!("--wait-timeout {}: must be a positive number of seconds", args.wait_timeout);
    }
    let server = LiveServer::start_blocking(live)?;
    // On stderr at once, so that a program starting heapscan can read the port it was given.
    eprintln!("live stream on ws://{} (Foxglove: Open connection, Foxglove WebSocket)", server.addr());
    if args.wait_clients > 0
        && !server.wait_for_clients(args.wait_clients, Duration::from_secs_f64(args.wait_timeout))
    {
        server.stop_blocking();
        bail!("{} live client(s) did not connect within {} s", args.wait_clients, args.wait_timeout);
    }
    let report = run_extract_to(&options, &Bars::default(), Some(&server));
    // Frames still queued go out before the server stops (a client that stopped reading is not waited for).
    server.wait_until_sent(Duration::from_secs(5));
    let stats = server.stats();
    server.stop_blocking();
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
        outln!(
            "live: {} frame(s) published, messages {:.2} ms per frame; read to sent p50 {:.1} ms, p99 {:.1} ms; \
             publish to sent p50 {:.2} ms, p99 {:.2} ms",
            l.frames_published,
            t.messages,
            l.read_to_sent_ms.p50,
            l.read_to_sent_ms.p99,
            l.publish_to_sent_ms.p50,
            l.publish_to_sent_ms.p99
        );
        for c in &l.clients {
            outln!(
                "  client {} ({}): {} frame(s) sent, {} dropped{}",
                c.id,
                c.addr,
                c.frames_sent,
                c.frames_dropped,
                if c.connected { "" } else { ", left" }
            );
        }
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
