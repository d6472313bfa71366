//! The food paper's frame pipeline: detect instances in each colour frame, cut the registered depth frame with
//! their masks into one cloud per class and per instance with centroids and grasp data, write PLY files and an
//! MCAP recording of ROS 2 messages, and measure the frame rate. Decoding, detection and writing overlap on three
//! threads, so the frame rate is the detector's.

use std::path::{Path, PathBuf};
use std::sync::mpsc::sync_channel;
use std::time::Instant;

use heapscan_pointcloud::extract::{
    Backprojector, ExtractOptions as CloudOptions, FrameExtraction, InstanceMask, extract_depth_frame,
};
use heapscan_pointcloud::frames::list_frames;
use heapscan_pointcloud::ros2::{McapRecorder, RecorderOptions};
use heapscan_pointcloud::{CameraIntrinsics, CloudFormat, ColorImage, DepthImage, DepthPngOptions};
use heapscan_segnet::resize::InputTransform;
use heapscan_segnet::{Detection, Detector, DetectorOptions};
use serde::Serialize;

use crate::clouds::{InstanceRecord, write_clouds};
use crate::detect::class_names;
use crate::progress::Progress;
use crate::{Error, Result};

/// RPN proposals kept by default (Ren et al. 2015 tested Faster R-CNN with 300; on the `rgbd` fixtures 300 cost
/// about 0.01 mask AP against the frameworks' 1000).
pub const EXTRACT_PROPOSALS: usize = 300;

/// Frames decoded ahead of the detector, and extracted frames waiting for the writer.
const PIPELINE_DEPTH: usize = 2;

/// Where the frames come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FrameSource {
    /// A folder of frame folders, each with `color.png`, `depth.png` and `intrinsics.json` (the `rgbd` fixtures'
    /// layout), in name order.
    Folder(PathBuf),
    /// One frame.
    Files {
        /// Colour frame registered to the depth.
        color: PathBuf,
        /// 16-bit depth PNG.
        depth: PathBuf,
        /// Intrinsics (Open3D JSON or ROS camera_info YAML) of the depth frame.
        intrinsics: PathBuf,
    },
}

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
        Ok(())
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
}

struct Frame {
    name: String,
    color: PathBuf,
    depth: PathBuf,
    intrinsics: PathBuf,
}

/// One frame read and checked: intrinsics, colour and depth.
struct LoadedFrame {
    name: String,
    intrinsics_path: PathBuf,
    k: CameraIntrinsics,
    color: ColorImage,
    depth: DepthImage,
}

impl LoadedFrame {
    fn read(f: &Frame, depth_options: &DepthPngOptions) -> Result<Self> {
        let k = CameraIntrinsics::read(&f.intrinsics)?;
        let color = ColorImage::read(&f.color)?;
        k.check_image_size(color.width(), color.height(), &f.color.display().to_string())?;
        let depth = DepthImage::read_png_for(&f.depth, depth_options, &k)?;
        Ok(LoadedFrame { name: f.name.clone(), intrinsics_path: f.intrinsics.clone(), k, color, depth })
    }
}

/// A frame's clouds on their way to the writer.
struct ExtractedFrame {
    name: String,
    detections: usize,
    extraction: FrameExtraction,
}

fn frames_of(source: &FrameSource) -> Result<Vec<Frame>> {
    match source {
        FrameSource::Folder(dir) => {
            let frames: Vec<Frame> = list_frames(std::slice::from_ref(dir))?
                .into_iter()
                .filter_map(|f| {
                    Some(Frame { name: f.name, color: f.color?, depth: f.depth, intrinsics: f.intrinsics? })
                })
                .collect();
            if frames.is_empty() {
                return Err(Error::bad_input(
                    dir,
                    "no frame folders with color.png, depth.png and intrinsics.json",
                ));
            }
            Ok(frames)
        }
        FrameSource::Files { color, depth, intrinsics } => Ok(vec![Frame {
            name: "frame".into(),
            color: color.clone(),
            depth: depth.clone(),
            intrinsics: intrinsics.clone(),
        }]),
    }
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
fn load_detector(options: &ExtractOptions, first: &Path) -> Result<(Detector, Vec<String>)> {
    let first = ColorImage::read(first)?;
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
    options.validate()?;
    let frames = frames_of(&options.frames)?;
    let (detector, names) = load_detector(options, &frames[0].color)?;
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
    let depth_options = DepthPngOptions { depth_scale: options.depth_scale, ..DepthPngOptions::default() };
    progress.begin("extract", Some(frames.len() as u64));
    let started = Instant::now();
    // Three stages overlap: frame i + 1 is decoded and frame i − 1 written while frame i is detected.
    let (reports, recorder, detect_s, cloud_s) = std::thread::scope(|scope| -> Result<_> {
        let (load_tx, load_rx) = sync_channel::<Result<LoadedFrame>>(PIPELINE_DEPTH);
        let (write_tx, write_rx) = sync_channel::<ExtractedFrame>(PIPELINE_DEPTH);
        let frames = &frames;
        scope.spawn(move || {
            for f in frames {
                let loaded = LoadedFrame::read(f, &depth_options);
                let failed = loaded.is_err();
                if load_tx.send(loaded).is_err() || failed {
                    break;
                }
            }
        });
        let multi = frames.len() > 1;
        let writer = scope.spawn(move || -> Result<(Vec<ExtractedFrameReport>, Option<McapRecorder>)> {
            let mut recorder = recorder;
            let mut reports = Vec::new();
            for e in write_rx {
                let dir = if multi { out.join(&e.name) } else { out.clone() };
                let files = write_clouds(&dir, &e.extraction, CloudFormat::PlyBinary, "ply")?;
                if let Some(r) = &mut recorder {
                    r.add_frame(&e.extraction)?;
                }
                let instances = e.extraction.instances.iter().map(|i| InstanceRecord::new(i, None)).collect();
                reports.push(ExtractedFrameReport {
                    frame: e.name,
                    detections: e.detections,
                    instances,
                    files,
                });
                progress.advance(reports.len() as u64);
            }
            Ok((reports, recorder))
        });
        let (mut detect_s, mut cloud_s) = (0.0, 0.0);
        let mut backprojector: Option<Backprojector> = None;
        let detected = (|| -> Result<()> {
            for loaded in load_rx {
                let LoadedFrame { name, intrinsics_path, k, color, depth } = loaded?;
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
                    &names,
                    options.score_threshold,
                    detector.options().mask_threshold,
                    color.width(),
                    color.height(),
                );
                let extraction = extract_depth_frame(&depth, b, Some(&color), &masks, &cloud_options)?;
                cloud_s += t.elapsed().as_secs_f64();
                for w in &extraction.warnings {
                    progress.warn(&format!("{name}: {w}"));
                }
                if write_tx.send(ExtractedFrame { name, detections: dets.len(), extraction }).is_err() {
                    // The writer stopped on an error, which its join reports.
                    break;
                }
            }
            Ok(())
        })();
        drop(write_tx);
        let written = writer.join().map_err(|_| Error::option("extract", "the writer thread panicked"))?;
        detected?;
        let (reports, recorder) = written?;
        Ok((reports, recorder, detect_s, cloud_s))
    })?;
    progress.end();
    let wall = started.elapsed().as_secs_f64();
    if let Some(r) = recorder {
        r.finish()?;
    }
    let n = frames.len() as f64;
    let report = ExtractReport {
        model: options.model.clone(),
        frames: frames.len(),
        fps: n / wall.max(1e-9),
        ms_per_frame: FrameTimes {
            detect: 1e3 * detect_s / n,
            clouds: 1e3 * cloud_s / n,
            total: 1e3 * wall / n,
        },
        per_frame: reports,
        mcap: options.mcap.clone(),
    };
    crate::volume::write_json(&out.join("report.json"), &report)?;
    Ok(report)
}
