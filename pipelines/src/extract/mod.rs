//! The food paper's frame pipeline: detect instances in each colour frame, cut the registered depth frame with
//! their masks into one cloud per class and per instance with centroids and grasp data, write PLY files and an
//! MCAP recording of ROS 2 messages, stream the same messages live ([`crate::live`]), and measure the frame rate
//! and the latency. Reading, detection and writing overlap on three threads, so the frame rate is the
//! detector's.

pub(crate) mod source;

pub use source::FrameSource;

use std::path::PathBuf;
use std::sync::mpsc::sync_channel;
use std::time::Instant;

use heapscan_pointcloud::extract::{
    Backprojector, ExtractOptions as CloudOptions, FrameExtraction, InstanceMask, extract_depth_frame,
};
use heapscan_pointcloud::ros2::stream::{StreamOptions, frame_messages};
use heapscan_pointcloud::ros2::{McapRecorder, RecorderOptions};
use heapscan_pointcloud::{CloudFormat, ColorImage, DepthPngOptions};
use heapscan_segnet::resize::InputTransform;
use heapscan_segnet::{Detection, Detector, DetectorOptions};
use serde::Serialize;

use crate::clouds::{InstanceRecord, write_clouds};
use crate::detect::class_names;
use crate::live::FrameSink;
pub use crate::live::Latency;
use crate::progress::Progress;
use crate::{Error, Result};
use source::LoadedFrame;

/// RPN proposals kept by default (Ren et al. 2015 tested Faster R-CNN with 300; on the `rgbd` fixtures 300 cost
/// about 0.01 mask AP against the frameworks' 1000).
pub const EXTRACT_PROPOSALS: usize = 300;

/// Frames decoded ahead of the detector, and extracted frames waiting for the writer.
const PIPELINE_DEPTH: usize = 2;

/// What `extract` does.
#[derive(Debug, Clone)]
pub struct ExtractOptions {
    /// Detector checkpoint (safetensors or `.pth`).
    pub model: PathBuf,
    /// The frames.
    pub frames: FrameSource,
    /// Output folder: clouds per frame (a subfolder per frame when there are several) and `report.json`.
    pub out: PathBuf,
    /// Also record PointCloud2 per class and centroid markers to this MCAP file.
    pub mcap: Option<PathBuf>,
    /// Class names in the model's order (empty: the names the checkpoint carries).
    pub class_names: Vec<String>,
    /// Detections below this score are not turned into clouds (0.5).
    pub score_threshold: f32,
    /// Short side the colour frame is resized to for the detector (`None`: the frame's own, no resizing).
    pub min_size: Option<usize>,
    /// RPN proposals kept after NMS ([`EXTRACT_PROPOSALS`]).
    pub proposals: usize,
    /// PNG units per metre of the depth frames (1000).
    pub depth_scale: f32,
    /// Erode masks by this many pixels before back-projection (0).
    pub erode_px: u32,
    /// Colour points by class instead of by the colour frame.
    pub class_colours: bool,
    /// Stop after this many frames (`None`: when the source ends).
    pub max_frames: Option<u64>,
    /// Frame names of the streamed and recorded messages.
    pub stream: StreamOptions,
}

impl ExtractOptions {
    /// Every frame of an `rgbd`-style folder with `model` and the defaults.
    pub fn for_frames(model: PathBuf, frames: PathBuf, out: PathBuf) -> Self {
        ExtractOptions {
            model,
            frames: FrameSource::Folder(frames),
            out,
            mcap: None,
            class_names: Vec::new(),
            score_threshold: 0.5,
            min_size: None,
            proposals: EXTRACT_PROPOSALS,
            depth_scale: 1000.0,
            erode_px: 0,
            class_colours: false,
            max_frames: None,
            stream: StreamOptions::default(),
        }
    }

    /// Rejects nonsense before any work starts.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] naming the option.
    pub fn validate(&self) -> Result<()> {
        if !(0.0..=1.0).contains(&self.score_threshold) {
            return Err(Error::option(
                "score_threshold",
                format!("{}: must be in 0..=1", self.score_threshold),
            ));
        }
        if let Some(m) = self.min_size
            && !(16..=4096).contains(&m)
        {
            return Err(Error::option("min_size", format!("{m}: must be in 16..=4096 px")));
        }
        if !(1..=10_000).contains(&self.proposals) {
            return Err(Error::option("proposals", format!("{}: must be in 1..=10000", self.proposals)));
        }
        if !(self.depth_scale.is_finite() && self.depth_scale > 0.0) {
            return Err(Error::option("depth_scale", format!("{}: must be positive", self.depth_scale)));
        }
        if self.erode_px > 64 {
            return Err(Error::option("erode_px", format!("{}: at most 64 px", self.erode_px)));
        }
        if self.max_frames == Some(0) {
            return Err(Error::option("max_frames", "0: at least one frame"));
        }
        self.frames.validate()
    }
}

/// Milliseconds per frame.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct FrameTimes {
    /// In the detector.
    pub detect: f64,
    /// Masks to clouds.
    pub clouds: f64,
    /// Wall time over the frames (reading and writing overlapped).
    pub total: f64,
    /// Building the frame's ROS 2 messages (overlay included) when they are streamed or recorded.
    pub messages: f64,
}

/// One frame's clouds.
#[derive(Debug, Clone, Serialize)]
pub struct ExtractedFrameReport {
    /// Frame name.
    pub frame: String,
    /// Detections (before the score threshold).
    pub detections: usize,
    /// The instances turned into clouds.
    pub instances: Vec<InstanceRecord>,
    /// Cloud files written.
    pub files: usize,
}

/// What `extract` did.
#[derive(Debug, Clone, Serialize)]
pub struct ExtractReport {
    /// The model.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub model: PathBuf,
    /// Frames extracted.
    pub frames: usize,
    /// Frames per second, end to end.
    pub fps: f64,
    /// Milliseconds per frame.
    pub ms_per_frame: FrameTimes,
    /// Per frame.
    pub per_frame: Vec<ExtractedFrameReport>,
    /// The MCAP recording, when one was asked for.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy_option")]
    pub mcap: Option<PathBuf>,
    /// Frames a live source (a watched folder, a timed replay) skipped because the detector was still busy.
    pub skipped: u64,
    /// From reading a frame to its clouds being made (ms).
    pub compute_ms: Latency,
    /// From reading a frame to its messages handed to the live stream (ms), when streaming.
    pub read_to_published_ms: Option<Latency>,
}

/// A frame's clouds on their way to the writer.
struct ExtractedFrame {
    name: String,
    detections: usize,
    extraction: FrameExtraction,
    color: ColorImage,
    read_at: Instant,
    time_ns: u64,
}

/// Detections above the threshold as the masks the cloud extraction takes.
fn instance_masks(
    dets: &[Detection],
    names: &[String],
    threshold: f32,
    mask_threshold: f32,
    w: u32,
    h: u32,
) -> Vec<InstanceMask> {
    dets.iter()
        .filter(|d| d.score >= threshold)
        .enumerate()
        .filter_map(|(i, d)| {
            let mask = d.mask.as_ref()?.binarise(mask_threshold, w, h);
            if mask.count() == 0 {
                return None;
            }
            Some(InstanceMask {
                id: i as u32 + 1,
                class_id: d.class_index as u32 + 1,
                class_name: names
                    .get(d.class_index)
                    .cloned()
                    .unwrap_or_else(|| format!("class_{}", d.class_index)),
                score: Some(d.score),
                mask,
            })
        })
        .collect()
}

/// The detector for frames shaped like `first`, with the options' resizing and proposals.
fn load_detector(options: &ExtractOptions, first: &ColorImage) -> Result<(Detector, Vec<String>)> {
    let short = first.width().min(first.height()) as usize;
    let min_size = options.min_size.unwrap_or(short);
    // The long side scales with the short one: no second limit beyond the frame's own aspect.
    let long = first.width().max(first.height()) as usize;
    let max_size = (long * min_size).div_ceil(short.max(1));
    // Masks are computed only for detections that become clouds.
    let detector_options = DetectorOptions {
        transform: InputTransform { min_size, max_size, ..Default::default() },
        score_threshold: options.score_threshold,
        rpn_post_nms_top_n: options.proposals,
        ..Default::default()
    };
    let detector = Detector::load(&options.model, detector_options)?;
    if !detector.has_masks() {
        return Err(Error::bad_input(&options.model, "the model has no mask head; extract needs masks"));
    }
    let names = class_names(&detector, &options.model, options.class_names.clone())?;
    Ok((detector, names))
}

/// Extracts the clouds of every frame and writes them with `report.json` into `options.out`.
///
/// # Errors
/// [`Error::InvalidOption`] before any work; a model, frame or output that cannot be read or written, named.
/// Frames before a broken one are written; the report is not.
pub fn run_extract(options: &ExtractOptions, progress: &dyn Progress) -> Result<ExtractReport> {
    run_extract_to(options, progress, None)
}

/// As [`run_extract`], and each frame's ROS 2 messages ([`heapscan_pointcloud::ros2::stream`], the overlay
/// included) handed to `sink` as soon as they are made, before the frame's files are written. The same messages
/// go to the MCAP recording when one is asked for.
///
/// # Errors
/// As [`run_extract`].
pub fn run_extract_to(
    options: &ExtractOptions,
    progress: &dyn Progress,
    sink: Option<&dyn FrameSink>,
) -> Result<ExtractReport> {
    options.validate()?;
    let depth_options = DepthPngOptions { depth_scale: options.depth_scale, ..DepthPngOptions::default() };
    let (recording, count) = source::check(&options.frames, options.depth_scale, true)?;
    let count = match (count, options.max_frames) {
        (Some(c), Some(m)) => Some((c as u64).min(m)),
        (c, m) => c.map(|c| c as u64).or(m),
    };
    // One folder per frame unless there is a single frame.
    let multi = count != Some(1);
    let out = &options.out;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let recorder = match &options.mcap {
        Some(p) => Some(McapRecorder::create(p, RecorderOptions::default())?),
        None => None,
    };
    let cloud_options = CloudOptions {
        erode_px: options.erode_px,
        colour_by_class: options.class_colours,
        ..CloudOptions::default()
    };
    if let Some(s) = sink {
        s.announce(&crate::live::fixed_topics(true));
    }
    progress.begin("extract", count);
    let started = Instant::now();
    // Three stages overlap: frame i + 1 is read and frame i − 1 sent and written while frame i is detected.
    let done = std::thread::scope(|scope| -> Result<_> {
        let (load_tx, load_rx) = sync_channel::<Result<LoadedFrame>>(PIPELINE_DEPTH);
        let (write_tx, write_rx) = sync_channel::<ExtractedFrame>(PIPELINE_DEPTH);
        let (frames, max_frames) = (&options.frames, options.max_frames);
        let reader = scope.spawn(move || {
            source::read_frames(frames, recording, true, &depth_options, max_frames, &load_tx)
        });
        let stream = &options.stream;
        let writer = scope.spawn(move || -> Result<Written> {
            let mut recorder = recorder;
            let mut w = Written::default();
            for e in write_rx {
                if sink.is_some() || recorder.is_some() {
                    let t = Instant::now();
                    let messages = frame_messages(&e.extraction, Some(&e.color), e.time_ns, stream);
                    w.messages_s += t.elapsed().as_secs_f64();
                    if let Some(r) = &mut recorder {
                        r.add_messages(&messages)?;
                    }
                    if let Some(s) = sink {
                        s.publish(messages, e.read_at);
                        w.published_ms.push(e.read_at.elapsed().as_secs_f64() * 1e3);
                    }
                }
                let dir = if multi { out.join(&e.name) } else { out.clone() };
                let files = write_clouds(&dir, &e.extraction, CloudFormat::PlyBinary, "ply")?;
                let instances = e.extraction.instances.iter().map(|i| InstanceRecord::new(i, None)).collect();
                w.reports.push(ExtractedFrameReport {
                    frame: e.name,
                    detections: e.detections,
                    instances,
                    files,
                });
                progress.advance(w.reports.len() as u64);
            }
            w.recorder = recorder;
            Ok(w)
        });
        let (mut detect_s, mut cloud_s) = (0.0, 0.0);
        let mut compute_ms = Vec::new();
        let mut detector: Option<(Detector, Vec<String>)> = None;
        let mut backprojector: Option<Backprojector> = None;
        let detected = (|| -> Result<()> {
            for loaded in load_rx {
                let LoadedFrame { name, intrinsics_path, k, color, depth, read_at, time_ns } = loaded?;
                // Colour frames are asked of the source.
                let Some(color) = color else { continue };
                if detector.is_none() {
                    detector = Some(load_detector(options, &color)?);
                }
                let Some((detector, names)) = detector.as_ref() else { continue };
                if backprojector.as_ref().is_none_or(|b| b.intrinsics() != &k) {
                    backprojector = Some(
                        Backprojector::new(&k)
                            .map_err(|e| Error::bad_input(&intrinsics_path, e.to_string()))?,
                    );
                }
                let Some(b) = backprojector.as_ref() else { continue };
                let t = Instant::now();
                let dets = detector.detect(&color)?;
                detect_s += t.elapsed().as_secs_f64();
                let t = Instant::now();
                let masks = instance_masks(
                    &dets,
                    names,
                    options.score_threshold,
                    detector.options().mask_threshold,
                    color.width(),
                    color.height(),
                );
                let extraction = extract_depth_frame(&depth, b, Some(&color), &masks, &cloud_options)?;
                cloud_s += t.elapsed().as_secs_f64();
                compute_ms.push(read_at.elapsed().as_secs_f64() * 1e3);
                for w in &extraction.warnings {
                    progress.warn(&format!("{name}: {w}"));
                }
                let e = ExtractedFrame { name, detections: dets.len(), extraction, color, read_at, time_ns };
                if write_tx.send(e).is_err() {
                    // The writer stopped on an error, which its join reports.
                    break;
                }
            }
            Ok(())
        })();
        drop(write_tx);
        let written = writer.join().map_err(|_| Error::option("extract", "the writer thread panicked"))?;
        let skipped = reader.join().map_err(|_| Error::option("extract", "the reader thread panicked"))?;
        detected?;
        Ok((written?, skipped, detect_s, cloud_s, compute_ms))
    })?;
    let (written, skipped, detect_s, cloud_s, compute_ms) = done;
    progress.end();
    let wall = started.elapsed().as_secs_f64();
    if let Some(r) = written.recorder {
        r.finish()?;
    }
    let frames = written.reports.len();
    if frames == 0 {
        return Err(Error::bad_input(&options.out, "no frame was extracted: the source gave none"));
    }
    let n = frames as f64;
    let report = ExtractReport {
        model: options.model.clone(),
        frames,
        fps: n / wall.max(1e-9),
        ms_per_frame: FrameTimes {
            detect: 1e3 * detect_s / n,
            clouds: 1e3 * cloud_s / n,
            total: 1e3 * wall / n,
            messages: 1e3 * written.messages_s / n,
        },
        per_frame: written.reports,
        mcap: options.mcap.clone(),
        skipped,
        compute_ms: Latency::of(&compute_ms),
        read_to_published_ms: sink.map(|_| Latency::of(&written.published_ms)),
    };
    crate::volume::write_json(&out.join("report.json"), &report)?;
    Ok(report)
}

/// What the writer thread did.
#[derive(Default)]
struct Written {
    reports: Vec<ExtractedFrameReport>,
    recorder: Option<McapRecorder>,
    messages_s: f64,
    published_ms: Vec<f64>,
}
