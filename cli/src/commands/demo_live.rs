//! The demo's live step: the detector step's held-out frames recorded as a RealSense-style RGB-D MCAP, replayed
//! at its own rate through `extract`, streamed over the Foxglove WebSocket protocol to a client on loopback that
//! subscribes to every channel as it is advertised; what the client received, its clouds against the PLY files
//! of the same frames, and the latency.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use futures_util::{SinkExt, StreamExt};
use heapscan_pipelines::extract::{ExtractOptions, FrameSource, run_extract_to};
use heapscan_pipelines::live::RgbdTopics;
use heapscan_pipelines::progress::Silent;
use heapscan_pointcloud::ros2::decode_pointcloud2;
use heapscan_pointcloud::ros2::rgbd::write_rgbd_mcap;
use heapscan_pointcloud::{CameraIntrinsics, ColorImage, DepthImage, DepthPngOptions, PointCloud};
use heapscan_serve::live::{LiveOptions, LiveServer, LiveStats};
use serde::Serialize;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

/// Passes over the held-out frames in the recording.
const PASSES: usize = 3;
/// Time between recorded frames (ns): a 10 Hz camera.
const PERIOD_NS: u64 = 100_000_000;
/// Detections kept: low, for the demo's briefly trained detector.
const SCORE_THRESHOLD: f32 = 0.05;
/// First stamp of the recording (ns since the epoch).
const START_NS: u64 = 1_700_000_000_000_000_000;

/// What the live step did.
#[derive(Debug, Serialize)]
pub struct LiveSummary {
    /// The RGB-D recording replayed.
    pub recording: PathBuf,
    /// Frames in it.
    pub recorded_frames: usize,
    /// Frames extracted and streamed.
    pub extracted_frames: usize,
    /// Frames skipped because the detector was busy when they came.
    pub skipped_frames: u64,
    /// Messages the client received per topic.
    pub received: BTreeMap<String, usize>,
    /// Frames of which the client received messages.
    pub client_frames: usize,
    /// Points in the clouds it decoded.
    pub points: usize,
    /// Every decoded cloud equals the PLY file of its frame and class.
    pub clouds_equal_files: bool,
    /// Building the messages (ms per frame).
    pub messages_ms: f64,
    /// The server's figures.
    pub stats: LiveStats,
}

/// What the client heard: per frame stamp, per topic, the decoded cloud if it was one.
type Heard = BTreeMap<u64, BTreeMap<String, Option<PointCloud>>>;

async fn listen(addr: SocketAddr) -> Result<Heard> {
    let mut request = format!("ws://{addr}/").into_client_request()?;
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.websocket.v1".parse()?);
    let (mut ws, _) =
        tokio_tungstenite::connect_async(request).await.context("connecting to the live stream")?;
    let mut topics: BTreeMap<u32, (String, String)> = BTreeMap::new();
    let mut heard = Heard::new();
    while let Some(m) = ws.next().await {
        match m {
            Ok(Message::Text(t)) => {
                let v: serde_json::Value = serde_json::from_str(t.as_str())?;
                if v["op"] == "advertise" {
                    let mut subscriptions = Vec::new();
                    for c in v["channels"].as_array().into_iter().flatten() {
                        let (Some(id), Some(topic), Some(schema)) =
                            (c["id"].as_u64(), c["topic"].as_str(), c["schemaName"].as_str())
                        else {
                            continue;
                        };
                        topics.insert(id as u32, (topic.into(), schema.into()));
                        subscriptions.push(serde_json::json!({"id": id, "channelId": id}));
                    }
                    let s = serde_json::json!({"op": "subscribe", "subscriptions": subscriptions});
                    ws.send(Message::Text(s.to_string().into())).await?;
                }
            }
            Ok(Message::Binary(b)) if b.len() >= 13 && b[0] == 1 => {
                let sub = u32::from_le_bytes([b[1], b[2], b[3], b[4]]);
                let time = u64::from_le_bytes([b[5], b[6], b[7], b[8], b[9], b[10], b[11], b[12]]);
                let Some((topic, schema)) = topics.get(&sub) else { continue };
                let cloud = if schema == "sensor_msgs/msg/PointCloud2" {
                    Some(decode_pointcloud2(&b[13..]).map_err(anyhow::Error::msg)?.0)
                } else {
                    None
                };
                heard.entry(time).or_default().insert(topic.clone(), cloud);
            }
            Ok(Message::Close(_)) | Err(_) => break,
            Ok(_) => {}
        }
    }
    Ok(heard)
}

/// Records, replays, streams and listens.
pub fn run(root: &Path) -> Result<LiveSummary> {
    let frames_dir = root.join("detector_test");
    let model = root.join("detector.safetensors");
    let dir = root.join("live");
    std::fs::create_dir_all(&dir)?;
    // The held-out frames as a camera would have recorded them, PASSES times over.
    let mut scenes: Vec<PathBuf> = std::fs::read_dir(&frames_dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("color.png").exists())
        .collect();
    scenes.sort();
    let mut frames = Vec::new();
    for s in &scenes {
        let k = CameraIntrinsics::read(&s.join("intrinsics.json"))?;
        let color = ColorImage::read(&s.join("color.png"))?;
        let depth = DepthImage::read_png_for(&s.join("depth.png"), &DepthPngOptions::default(), &k)?;
        frames.push((k, color, depth));
    }
    let recording = dir.join("rgbd.mcap");
    let sequence: Vec<_> = (0..PASSES * frames.len())
        .map(|i| {
            let (k, c, d) = &frames[i % frames.len()];
            (k, c, d, START_NS + i as u64 * PERIOD_NS)
        })
        .collect();
    let recorded = write_rgbd_mcap(&recording, sequence, 1000.0)? as usize;

    let server =
        LiveServer::start_blocking(LiveOptions { listen: "127.0.0.1:0".parse()?, ..LiveOptions::default() })?;
    let addr = server.addr();
    let client = std::thread::spawn(move || -> Result<Heard> {
        tokio::runtime::Builder::new_current_thread().enable_all().build()?.block_on(listen(addr))
    });
    if !server.wait_for_clients(1, Duration::from_secs(30)) {
        bail!("the demo's live client did not connect");
    }
    let mut options = ExtractOptions::for_frames(model, frames_dir, dir.join("clouds"));
    options.frames =
        FrameSource::Mcap { path: recording.clone(), topics: RgbdTopics::default(), rate: Some(1.0) };
    options.mcap = Some(dir.join("stream.mcap"));
    // The demo's detector is trained briefly; a low threshold leaves it detections to stream.
    options.score_threshold = SCORE_THRESHOLD;
    let report = run_extract_to(&options, &Silent, Some(&server));
    server.wait_until_sent(Duration::from_secs(10));
    let stats = server.stats();
    server.stop_blocking();
    let report = report?;
    let heard = client.join().map_err(|_| anyhow::anyhow!("the live client panicked"))??;

    // Each decoded cloud against its frame's PLY file.
    let mut received: BTreeMap<String, usize> = BTreeMap::new();
    let (mut points, mut equal) = (0, true);
    for (time, topics) in &heard {
        let frame = format!("frame_{:06}", (time - START_NS) / PERIOD_NS);
        for (topic, cloud) in topics {
            *received.entry(topic.clone()).or_default() += 1;
            let Some(cloud) = cloud else { continue };
            points += cloud.len();
            let prefix = format!("class_{}_", topic.rsplit('_').next().unwrap_or_default());
            let file = std::fs::read_dir(dir.join("clouds").join(&frame))
                .ok()
                .into_iter()
                .flatten()
                .filter_map(|e| e.ok().map(|e| e.path()))
                .find(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with(&prefix)));
            let same = file
                .and_then(|f| PointCloud::read(&f).ok())
                .is_some_and(|ply| ply.positions == cloud.positions);
            equal &= same;
        }
    }
    Ok(LiveSummary {
        recording,
        recorded_frames: recorded,
        extracted_frames: report.frames,
        skipped_frames: report.skipped,
        client_frames: heard.len(),
        received,
        points,
        clouds_equal_files: equal && points > 0,
        messages_ms: report.ms_per_frame.messages,
        stats,
    })
}

/// Prints the step.
pub fn print(s: &LiveSummary) {
    outln!(
        "recording {} ({} frames at 10 Hz) replayed at its own rate: {} frames extracted, {} skipped while the \
         detector was busy",
        s.recording.display(),
        s.recorded_frames,
        s.extracted_frames,
        s.skipped_frames
    );
    let topics: Vec<String> = s.received.iter().map(|(t, n)| format!("{t} x{n}")).collect();
    outln!("client received {} frame(s): {}", s.client_frames, topics.join(", "));
    outln!(
        "decoded clouds: {} points, equal to the PLY files of their frames: {}",
        s.points,
        if s.clouds_equal_files { "yes" } else { "NO" }
    );
    outln!(
        "latency read to sent p50 {:.1} ms, p99 {:.1} ms; messages {:.2} ms per frame, publish to sent p50 {:.2} ms",
        s.stats.read_to_sent_ms.p50,
        s.stats.read_to_sent_ms.p99,
        s.messages_ms,
        s.stats.publish_to_sent_ms.p50
    );
}
