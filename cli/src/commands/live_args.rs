//! The options `extract` and `geodesic segment` share: where live frames come from (a watched folder, an RGB-D
//! recording) and the live stream (the Foxglove WebSocket server).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Result, bail};
use clap::Args;
use heapscan_pipelines::extract::FrameSource;
use heapscan_pipelines::live::RgbdTopics;
use heapscan_serve::live::{LiveOptions, LiveServer, LiveStats};

/// Frames that come as they are made: a watched folder or a replayed recording.
#[derive(Args)]
pub struct SourceArgs {
    /// A folder watched for new frame folders (the `--frames` layout), each taken once its files read whole.
    #[arg(long, conflicts_with_all = ["replay"])]
    pub watch: Option<PathBuf>,
    /// How often the watched folder is looked at (ms).
    #[arg(long, default_value_t = 50, requires = "watch")]
    pub poll_ms: u64,
    /// Stop watching when no new frame has come for this many seconds (default: run until interrupted).
    #[arg(long, requires = "watch")]
    pub idle_exit: Option<f64>,
    /// An RGB-D MCAP recording to replay: colour and registered depth `sensor_msgs/msg/Image` topics and the
    /// depth's `sensor_msgs/msg/CameraInfo`, as the RealSense ROS 2 driver records them.
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// Replay speed against the recording's clock (1: its own rate, skipping frames that come while the detector
    /// is busy; 0: every frame, as fast as they are processed).
    #[arg(long, default_value_t = 1.0, requires = "replay")]
    pub rate: f64,
    /// Colour topic of the recording (default: the one colour `Image` topic).
    #[arg(long, requires = "replay")]
    pub color_topic: Option<String>,
    /// Depth topic of the recording (default: the one depth `Image` topic).
    #[arg(long, requires = "replay")]
    pub depth_topic: Option<String>,
    /// Camera-info topic of the depth (default: the one beside the depth topic).
    #[arg(long, requires = "replay")]
    pub camera_info_topic: Option<String>,
    /// Stop after this many frames.
    #[arg(long)]
    pub max_frames: Option<u64>,
}

impl SourceArgs {
    /// Whether a watched folder or a recording was named.
    pub fn given(&self) -> bool {
        self.watch.is_some() || self.replay.is_some()
    }

    /// The watched folder or the replayed recording, its options checked.
    pub fn source(&self) -> Result<FrameSource> {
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
        let Some(path) = &self.replay else { bail!("no --watch folder or --replay recording given") };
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

/// The live stream.
#[derive(Args)]
pub struct LiveArgs {
    /// Stream every frame live (Foxglove WebSocket protocol, ROS 2 CDR messages) on this address; without a
    /// value on Foxglove's default, 127.0.0.1:8765.
    #[arg(long, num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub live: Option<SocketAddr>,
    /// Whole frames queued for each live client before its oldest is dropped.
    #[arg(long, default_value_t = 4, requires = "live")]
    pub queue_frames: usize,
    /// Wait for this many live clients to connect before the first frame.
    #[arg(long, default_value_t = 0, requires = "live")]
    pub wait_clients: usize,
    /// Longest wait for them (s).
    #[arg(long, default_value_t = 60.0, requires = "live")]
    pub wait_timeout: f64,
}

impl LiveArgs {
    /// Starts the server when `--live` was given and waits for `--wait-clients`; its address on stderr at once,
    /// so that a program starting heapscan can read the port it was given.
    pub fn start(&self) -> Result<Option<LiveServer>> {
        let Some(listen) = self.live else { return Ok(None) };
        if !(self.wait_timeout.is_finite() && self.wait_timeout > 0.0) {
            bail!("--wait-timeout {}: must be a positive number of seconds", self.wait_timeout);
        }
        let server = LiveServer::start_blocking(LiveOptions {
            listen,
            queue_frames: self.queue_frames,
            ..LiveOptions::default()
        })?;
        eprintln!("live stream on ws://{} (Foxglove: Open connection, Foxglove WebSocket)", server.addr());
        if self.wait_clients > 0
            && !server.wait_for_clients(self.wait_clients, Duration::from_secs_f64(self.wait_timeout))
        {
            server.stop_blocking();
            bail!("{} live client(s) did not connect within {} s", self.wait_clients, self.wait_timeout);
        }
        Ok(Some(server))
    }
}

/// Sends what is still queued (a client that stopped reading is not waited for), stops the server, and returns
/// its figures.
pub fn finish(server: LiveServer) -> LiveStats {
    server.wait_until_sent(Duration::from_secs(5));
    let stats = server.stats();
    server.stop_blocking();
    stats
}

/// Prints the live figures.
pub fn print_live(l: &LiveStats, messages_ms: f64) {
    outln!(
        "live: {} frame(s) published, messages {:.2} ms per frame; read to sent p50 {:.1} ms, p99 {:.1} ms; \
         publish to sent p50 {:.2} ms, p99 {:.2} ms",
        l.frames_published,
        messages_ms,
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
