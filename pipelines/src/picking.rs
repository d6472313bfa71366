//! The geodesic paper's picking loop as a library call: each depth frame segmented by the few-shot classifier,
//! tallest item first, its labels and instances written, and — to a [`FrameSink`] as soon as they are made — the
//! frame's ROS 2 messages: the items' points (one class, the extraction's default, each point labelled with its instance), their
//! centroid, normal and box markers, the picks in pick order (`/grasp_poses`: the first pose is the item to pick
//! now, at its pick point) and the depth overlay with the instances drawn (`/overlay`).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::mpsc::sync_channel;
use std::time::Instant;

use heapscan_geodesic::{GeodesicNet, Instance, SegmentOptions, segment};
use heapscan_pointcloud::extract::{
    Backprojector, ExtractOptions as CloudOptions, extract_depth_frame, masks_from_labels,
};
use heapscan_pointcloud::nalgebra::{Point3, Translation3};
use heapscan_pointcloud::ros2::stream::{StreamOptions, frame_messages_with};
use heapscan_pointcloud::ros2::{McapRecorder, Pose, RecorderOptions, grasp_pose};
use heapscan_pointcloud::{ColorImage, DepthPngOptions, LabelImage};
use serde::Serialize;

use crate::extract::FrameSource;
use crate::extract::source::{self, LoadedFrame};
use crate::live::{FrameSink, Latency};
use crate::progress::Progress;
use crate::{Error, Result};

/// Frames read ahead of the classifier.
const READ_AHEAD: usize = 2;

/// What the picking loop does.
#[derive(Debug, Clone)]
pub struct PickingOptions {
    /// Model file from `heapscan geodesic train`.
    pub model: PathBuf,
    /// The depth frames (a colour frame is not needed; a recording's is not used).
    pub frames: FrameSource,
    /// Output folder: per frame `labels.png` and `instances.json` (a subfolder per frame when there are
    /// several), and `report.json`.
    pub out: PathBuf,
    /// Inference options.
    pub segment: SegmentOptions,
    /// PNG units per metre of the depth frames (1000).
    pub depth_scale: f32,
    /// Stop after this many frames.
    pub max_frames: Option<u64>,
    /// Frame names of the streamed and recorded messages.
    pub stream: StreamOptions,
    /// Also record the messages to this MCAP file.
    pub mcap: Option<PathBuf>,
}

/// One frame's picks.
#[derive(Debug, Clone, Serialize)]
pub struct PickedFrame {
    /// Frame name.
    pub frame: String,
    /// Items segmented.
    pub instances: usize,
    /// The pick point of the first (tallest) item (m, camera frame).
    pub pick_point_cam: Option<[f64; 3]>,
    /// Milliseconds in the classifier.
    pub segment_ms: f64,
}

/// What the picking loop did.
#[derive(Debug, Clone, Serialize)]
pub struct PickingReport {
    /// Frames segmented.
    pub frames: usize,
    /// Frames per second, end to end.
    pub fps: f64,
    /// Per frame.
    pub per_frame: Vec<PickedFrame>,
    /// Frames a live source skipped because the classifier was busy.
    pub skipped: u64,
    /// From reading a frame to its items segmented (ms).
    pub compute_ms: Latency,
    /// Building a frame's messages (ms per frame).
    pub messages_ms: f64,
    /// From reading a frame to its messages handed to the live stream (ms), when streaming.
    pub read_to_published_ms: Option<Latency>,
}

#[derive(Serialize)]
struct InstancesFile<'a> {
    frame: &'a str,
    seconds: f64,
    instances: &'a [Instance],
}

/// The picks in the segmentation's order (tallest first): at each item's pick point (its centroid where it has
/// none), oriented as [`grasp_pose`] orients the item's grasp.
fn picks(
    instances: &[Instance],
    summaries: &BTreeMap<u32, heapscan_pointcloud::extract::InstanceSummary>,
) -> Vec<Pose> {
    instances
        .iter()
        .filter_map(|i| {
            let mut pose = grasp_pose(summaries.get(&u32::from(i.id))?)?;
            if let Some(p) = i.pick_point_cam {
                pose.translation = Translation3::from(Point3::new(p[0], p[1], p[2]).coords);
            }
            Some(pose)
        })
        .collect()
}

/// Segments every frame, writes its labels and instances, and hands its messages to `sink`.
///
/// # Errors
/// Bad options before any work; a model, frame or output that cannot be read or written, named.
pub fn run_picking(
    options: &PickingOptions,
    progress: &dyn Progress,
    sink: Option<&dyn FrameSink>,
) -> Result<PickingReport> {
    options.frames.validate()?;
    if options.max_frames == Some(0) {
        return Err(Error::option("max_frames", "0: at least one frame"));
    }
    let net = GeodesicNet::load(&options.model)?;
    let depth_options = DepthPngOptions { depth_scale: options.depth_scale, ..DepthPngOptions::default() };
    depth_options.validate()?;
    let (recording, count) = source::check(&options.frames, options.depth_scale, false)?;
    let multi = count != Some(1);
    std::fs::create_dir_all(&options.out).map_err(|e| Error::io(&options.out, e))?;
    let mut recorder = match &options.mcap {
        Some(p) => Some(McapRecorder::create(p, RecorderOptions::default())?),
        None => None,
    };
    // Every item gets the default class: the method is class-agnostic.
    let classes: BTreeMap<u16, (u32, String)> = BTreeMap::new();
    if let Some(s) = sink {
        s.announce(&crate::live::fixed_topics(true));
    }
    progress.begin("pick", count.map(|c| c as u64).or(options.max_frames));
    let started = Instant::now();
    let (mut per_frame, mut compute_ms, mut published_ms, mut messages_s) =
        (Vec::new(), Vec::new(), Vec::new(), 0.0);
    let skipped = std::thread::scope(|scope| -> Result<u64> {
        let (tx, rx) = sync_channel::<Result<LoadedFrame>>(READ_AHEAD);
        let (frames, max) = (&options.frames, options.max_frames);
        let reader =
            scope.spawn(move || source::read_frames(frames, recording, false, &depth_options, max, &tx));
        let mut backprojector: Option<Backprojector> = None;
        let run = (|| -> Result<()> {
            for loaded in rx {
                let LoadedFrame { name, intrinsics_path, k, depth, read_at, time_ns, .. } = loaded?;
                let frame_dir = intrinsics_path.parent().map(std::path::Path::to_path_buf);
                let roi = match &frame_dir {
                    Some(dir) if !matches!(options.frames, FrameSource::Mcap { .. }) => {
                        crate::scenes::workspace(dir, Some(&k), depth.width(), depth.height())?
                    }
                    _ => None,
                };
                let t = Instant::now();
                let seg = segment(&net, &depth, Some(&k), roi.as_ref(), &options.segment)?;
                let segment_s = t.elapsed().as_secs_f64();
                compute_ms.push(read_at.elapsed().as_secs_f64() * 1e3);
                if backprojector.as_ref().is_none_or(|b| b.intrinsics() != &k) {
                    backprojector = Some(
                        Backprojector::new(&k)
                            .map_err(|e| Error::bad_input(&intrinsics_path, e.to_string()))?,
                    );
                }
                let Some(b) = backprojector.as_ref() else { continue };
                let labels = LabelImage::from_ids(seg.width, seg.height, seg.labels.clone())?;
                if sink.is_some() || recorder.is_some() {
                    let t = Instant::now();
                    let masks = masks_from_labels(&labels, &classes);
                    let extraction = extract_depth_frame(&depth, b, None, &masks, &CloudOptions::default())?;
                    let summaries =
                        extraction.instances.iter().filter_map(|i| Some((i.id, i.summary?))).collect();
                    let rgb = heapscan_geodesic::overlay::overlay(&depth, &seg);
                    let overlay = ColorImage::from_pixels(
                        seg.width,
                        seg.height,
                        rgb.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect(),
                    )?;
                    let grasps = picks(&seg.instances, &summaries);
                    let messages =
                        frame_messages_with(&extraction, Some(&overlay), &grasps, time_ns, &options.stream);
                    messages_s += t.elapsed().as_secs_f64();
                    if let Some(r) = &mut recorder {
                        r.add_messages(&messages)?;
                    }
                    if let Some(s) = sink {
                        s.publish(messages, read_at);
                        published_ms.push(read_at.elapsed().as_secs_f64() * 1e3);
                    }
                }
                let dir = if multi { options.out.join(&name) } else { options.out.clone() };
                std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
                labels.write_png(&dir.join("labels.png"))?;
                let file = InstancesFile { frame: &name, seconds: segment_s, instances: &seg.instances };
                crate::volume::write_json(&dir.join("instances.json"), &file)?;
                per_frame.push(PickedFrame {
                    frame: name,
                    instances: seg.instances.len(),
                    pick_point_cam: seg.instances.first().and_then(|i| i.pick_point_cam),
                    segment_ms: 1e3 * segment_s,
                });
                progress.advance(per_frame.len() as u64);
            }
            Ok(())
        })();
        let skipped = reader.join().map_err(|_| Error::option("pick", "the reader thread panicked"))?;
        run?;
        Ok(skipped)
    })?;
    progress.end();
    if let Some(r) = recorder {
        r.finish()?;
    }
    if per_frame.is_empty() {
        return Err(Error::bad_input(&options.out, "no frame was segmented: the source gave none"));
    }
    let n = per_frame.len() as f64;
    let report = PickingReport {
        frames: per_frame.len(),
        fps: n / started.elapsed().as_secs_f64().max(1e-9),
        per_frame,
        skipped,
        compute_ms: Latency::of(&compute_ms),
        messages_ms: 1e3 * messages_s / n,
        read_to_published_ms: sink.map(|_| Latency::of(&published_ms)),
    };
    crate::volume::write_json(&options.out.join("report.json"), &report)?;
    Ok(report)
}
