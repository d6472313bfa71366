//! Instance masks → per-class and per-instance point clouds with grasp data (`heapscan cloud`): masks from a
//! label image or a COCO file cut the depth frame (or a registered point cloud) of each frame; PLY/PCD files, a
//! summary per frame and an MCAP recording of ROS 2 PointCloud2 and MarkerArray messages.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use heapscan_pointcloud::coco::CocoDataset;
use heapscan_pointcloud::extract::InstanceSummary;
use heapscan_pointcloud::extract::{
    Backprojector, ExtractOptions as CloudOptions, FrameExtraction, InstanceCloud, InstanceMask,
    extract_cloud_frame, extract_depth_frame, masks_from_coco, masks_from_labels,
};
use heapscan_pointcloud::frames::list_frames;
use heapscan_pointcloud::nalgebra::Isometry3;
use heapscan_pointcloud::ros2::{McapRecorder, RecorderOptions};
use heapscan_pointcloud::{
    CameraIntrinsics, CloudFormat, ColorImage, DepthImage, DepthPngOptions, LabelImage, PointCloud,
};
use serde::{Deserialize, Serialize};

use crate::progress::Progress;
use crate::{Error, Result};

/// Where a frame's instance masks come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MaskSource {
    /// A 16-bit label image, with the class of each label from a JSON `instances` list (a fixture's
    /// `scene.json`) when given.
    Labels {
        /// The label PNG.
        labels: PathBuf,
        /// `{"instances": [{"id", "category_id", "class"}, ...]}`.
        classes: Option<PathBuf>,
    },
    /// COCO annotations with RLE masks; the image by id, else the one named like the frame's folder, else the
    /// only one.
    Coco {
        /// The COCO file.
        coco: PathBuf,
        /// Which image.
        image_id: Option<u64>,
    },
}

/// One frame's inputs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CloudFrame {
    /// Its name (the folder's), for reports and output folders.
    pub name: String,
    /// 16-bit depth PNG (the depth route).
    pub depth: PathBuf,
    /// Instance masks.
    pub masks: MaskSource,
    /// Intrinsics (Open3D JSON or ROS camera_info YAML).
    pub intrinsics: PathBuf,
    /// Registered colour image for true-colour points.
    pub color: Option<PathBuf>,
    /// A fixture's `scene.json`, whose `visible_centroid_cam` per instance gives each centroid's error.
    pub truth: Option<PathBuf>,
}

/// The frames of a folder laid out as the `bin` and `rgbd` fixtures are: each frame folder's `labels.png`
/// (classes from its `scene.json`), or the folder's `coco.json` where a frame has no labels.
///
/// # Errors
/// A folder with no frame, a frame without `intrinsics.json`, named.
pub fn frames_in(dir: &Path) -> Result<Vec<CloudFrame>> {
    let coco = dir.join("coco.json");
    list_frames(&[dir.to_path_buf()])?
        .into_iter()
        .map(|f| {
            let intrinsics = f
                .intrinsics
                .clone()
                .ok_or_else(|| Error::bad_input(&f.dir, "no intrinsics.json beside depth.png"))?;
            let masks = match &f.labels {
                Some(labels) => MaskSource::Labels { labels: labels.clone(), classes: f.scene.clone() },
                None => MaskSource::Coco { coco: coco.clone(), image_id: None },
            };
            Ok(CloudFrame { name: f.name, depth: f.depth, masks, intrinsics, color: f.color, truth: f.scene })
        })
        .collect()
}

/// Which cloud the masks cut.
#[derive(Debug, Clone)]
pub enum Route {
    /// Back-project the masked pixels of each depth frame.
    Depth,
    /// Mask one point cloud: organized and registered to the masks, or placed by `cam_from_cloud` and cut
    /// through each mask's contour.
    Cloud {
        /// The cloud (.pcd or .ply).
        cloud: PathBuf,
        /// Pose of the cloud in the camera frame, for an unregistered cloud.
        cam_from_cloud: Option<Isometry3<f32>>,
    },
}

/// The cloud files written per frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum CloudFileFormat {
    /// Binary PLY per class and per instance.
    Ply,
    /// Binary PCD per class and per instance.
    Pcd,
    /// One MCAP recording of ROS 2 messages for all frames (`clouds.mcap`).
    Mcap,
}

/// How [`run_clouds`] cuts and writes.
#[derive(Debug, Clone)]
pub struct CloudsOptions {
    /// Output folder (a subfolder per frame when there are several).
    pub out: PathBuf,
    /// Depth or point-cloud route.
    pub route: Route,
    /// What to write.
    pub formats: Vec<CloudFileFormat>,
    /// The extraction: erosion, flying pixels, outliers, organized clouds, class colours.
    pub cloud: CloudOptions,
    /// How depth PNGs are read.
    pub depth: DepthPngOptions,
    /// Run each frame's extraction this many times and report the median time (benchmarks; 1).
    pub repeat: u32,
}

impl CloudsOptions {
    /// The depth route over frames into `out`, writing PLY files and an MCAP recording.
    pub fn ply_and_mcap(out: PathBuf) -> Self {
        CloudsOptions {
            out,
            route: Route::Depth,
            formats: vec![CloudFileFormat::Ply, CloudFileFormat::Mcap],
            cloud: CloudOptions::default(),
            depth: DepthPngOptions::default(),
            repeat: 1,
        }
    }
}

/// One instance's cloud, summarised.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct InstanceRecord {
    /// Instance id.
    pub id: u32,
    /// Class id.
    pub class_id: u32,
    /// Class name.
    pub class: String,
    /// Detector score, if a detector made the mask.
    pub score: Option<f32>,
    /// Pixels in the mask as given.
    pub mask_pixels: usize,
    /// Centroid, normal, axes, oriented box; `None` when no point survived.
    pub summary: Option<InstanceSummary>,
    /// Distance of the centroid from the true one (m), when the truth is known.
    pub centroid_error_m: Option<f64>,
}

impl InstanceRecord {
    /// The record of `cloud`, against the true centroid when given.
    pub fn new(cloud: &InstanceCloud, true_centroid: Option<[f64; 3]>) -> Self {
        let centroid_error_m = true_centroid
            .zip(cloud.summary)
            .map(|(t, s)| (0..3).map(|k| (f64::from(s.centroid[k]) - t[k]).powi(2)).sum::<f64>().sqrt());
        InstanceRecord {
            id: cloud.id,
            class_id: cloud.class_id,
            class: cloud.class_name.clone(),
            score: cloud.score,
            mask_pixels: cloud.mask_pixels,
            summary: cloud.summary,
            centroid_error_m,
        }
    }
}

/// One class's cloud in a frame.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ClassRecord {
    /// Class id.
    pub class_id: u32,
    /// Class name.
    pub class: String,
    /// Points.
    pub points: usize,
    /// Its MCAP topic.
    pub topic: String,
}

/// One frame's clouds (also written as the frame's `summary.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CloudFrameReport {
    /// Frame name.
    pub frame: String,
    /// Points over all instances.
    pub points: usize,
    /// Per class.
    pub classes: Vec<ClassRecord>,
    /// Per instance.
    pub instances: Vec<InstanceRecord>,
    /// Non-fatal findings.
    pub warnings: Vec<String>,
    /// Cloud files written.
    pub files: usize,
}

/// The MCAP recording written.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct McapReport {
    /// The file.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub file: PathBuf,
    /// Frames recorded.
    pub frames: u64,
}

/// What [`run_clouds`] did.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CloudsReport {
    /// Output folder.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub out: PathBuf,
    /// Per frame.
    pub frames: Vec<CloudFrameReport>,
    /// The recording, when one was asked for.
    pub mcap: Option<McapReport>,
    /// Median extraction time per frame (ms), files aside.
    pub extract_ms_per_frame: f64,
}

/// A class file's instance: `{"id", "category_id", "class"}`, with a fixture's true visible centroid.
#[derive(Deserialize)]
struct ClassEntry {
    id: u64,
    category_id: u64,
    class: String,
    #[serde(default)]
    visible_centroid_cam: Option<[f64; 3]>,
}

#[derive(Deserialize)]
struct ClassFile {
    instances: Vec<ClassEntry>,
}

fn read_class_file(path: &Path) -> Result<Vec<ClassEntry>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let f: ClassFile = serde_json::from_slice(&bytes).map_err(|e| {
        Error::bad_input(path, format!("not a list of \"instances\" with id, category_id and class: {e}"))
    })?;
    Ok(f.instances)
}

/// The class of each label id, from a class file.
///
/// # Errors
/// A file that is not such a list, an id past 16 bits or given twice, a category id given two class names.
pub fn read_classes(path: &Path) -> Result<BTreeMap<u16, (u32, String)>> {
    let mut map = BTreeMap::new();
    let mut class_of_category: BTreeMap<u64, String> = BTreeMap::new();
    for e in read_class_file(path)? {
        if let Some(other) = class_of_category.insert(e.category_id, e.class.clone())
            && other != e.class
        {
            return Err(Error::bad_input(
                path,
                format!("category id {} is given as both {other:?} and {:?}", e.category_id, e.class),
            ));
        }
        let id = u16::try_from(e.id)
            .map_err(|_| Error::bad_input(path, format!("instance id {} exceeds 16 bits", e.id)))?;
        let category = u32::try_from(e.category_id)
            .map_err(|_| Error::bad_input(path, format!("category id {} exceeds 32 bits", e.category_id)))?;
        if map.insert(id, (category, e.class)).is_some() {
            return Err(Error::bad_input(path, format!("instance id {id} appears twice")));
        }
    }
    Ok(map)
}

/// True centroids by instance id from a fixture's `scene.json` (empty when it has none).
fn truth_centroids(path: Option<&PathBuf>) -> Result<BTreeMap<u32, [f64; 3]>> {
    let Some(path) = path else { return Ok(BTreeMap::new()) };
    Ok(read_class_file(path)?
        .into_iter()
        .filter_map(|e| Some((u32::try_from(e.id).ok()?, e.visible_centroid_cam?)))
        .collect())
}

fn load_masks(
    f: &CloudFrame,
    k: &CameraIntrinsics,
    coco_cache: &mut Option<(PathBuf, CocoDataset)>,
) -> Result<Vec<InstanceMask>> {
    let (masks, path) = match &f.masks {
        MaskSource::Coco { coco: path, image_id } => {
            if coco_cache.as_ref().is_none_or(|(p, _)| p != path) {
                *coco_cache = Some((path.clone(), CocoDataset::read(path)?));
            }
            let Some((_, coco)) = coco_cache.as_ref() else { return Ok(Vec::new()) };
            let image_id = match image_id {
                Some(id) => *id,
                None => {
                    let by_name = coco.images.iter().find(|i| {
                        Path::new(&i.file_name)
                            .parent()
                            .and_then(|p| p.file_name())
                            .is_some_and(|p| p == f.name.as_str())
                    });
                    match (by_name, coco.images.as_slice()) {
                        (Some(i), _) => i.id,
                        (None, [only]) => only.id,
                        _ => return Err(Error::bad_input(path, "several images; say which by its image id")),
                    }
                }
            };
            (masks_from_coco(coco, image_id).map_err(|e| Error::bad_input(path, e.to_string()))?, path)
        }
        MaskSource::Labels { labels, classes } => {
            let image = LabelImage::read_png(labels)?;
            let classes = match classes {
                Some(p) => read_classes(p)?,
                None => BTreeMap::new(),
            };
            (masks_from_labels(&image, &classes), labels)
        }
    };
    if let Some(m) = masks.iter().find(|m| (m.mask.width(), m.mask.height()) != (k.width, k.height)) {
        return Err(Error::bad_input(
            path,
            format!(
                "masks are {}x{} but the intrinsics are for {}x{}",
                m.mask.width(),
                m.mask.height(),
                k.width,
                k.height
            ),
        ));
    }
    Ok(masks)
}

/// Runs `f` `n` times; its last result and the median time in seconds.
pub fn timed<T>(n: u32, mut f: impl FnMut() -> Result<T>) -> Result<(T, f64)> {
    let mut times = Vec::with_capacity(n as usize);
    let mut last = None;
    for _ in 0..n.max(1) {
        let t = Instant::now();
        last = Some(f()?);
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    let out = last.ok_or_else(|| Error::option("repeat", "must be at least 1"))?;
    Ok((out, times[times.len() / 2]))
}

fn slug(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '_' }).collect()
}

/// Writes `class_<id>_<name>.<ext>` per class and `instance_<id>.<ext>` per instance into `dir`; the count.
///
/// # Errors
/// A folder or file that cannot be written, named.
pub fn write_clouds(dir: &Path, frame: &FrameExtraction, format: CloudFormat, ext: &str) -> Result<usize> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut n = 0;
    for c in &frame.classes {
        c.cloud.write(&dir.join(format!("class_{}_{}.{ext}", c.class_id, slug(&c.class_name))), format)?;
        n += 1;
    }
    for i in &frame.instances {
        i.cloud.write(&dir.join(format!("instance_{}.{ext}", i.id)), format)?;
        n += 1;
    }
    Ok(n)
}

/// Cuts every frame's clouds and writes them, a `summary.json` per frame and the recording.
///
/// # Errors
/// [`Error::InvalidOption`] for the cloud route over several frames; frames, masks or outputs that cannot be
/// read or written, named.
pub fn run_clouds(
    frames: &[CloudFrame],
    options: &CloudsOptions,
    progress: &dyn Progress,
) -> Result<CloudsReport> {
    if frames.is_empty() {
        return Err(Error::option("frames", "no frame given"));
    }
    if matches!(options.route, Route::Cloud { .. }) && frames.len() > 1 {
        return Err(Error::option("route", "the cloud route masks one cloud: give one frame"));
    }
    if options.repeat == 0 {
        return Err(Error::option("repeat", "must be at least 1"));
    }
    let out = &options.out;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let mcap_path = out.join("clouds.mcap");
    let mut recorder = if options.formats.contains(&CloudFileFormat::Mcap) {
        Some(McapRecorder::create(&mcap_path, RecorderOptions::default())?)
    } else {
        None
    };
    progress.begin("frames", Some(frames.len() as u64));
    let mut coco_cache = None;
    let mut backprojector: Option<Backprojector> = None;
    let mut reports = Vec::new();
    let mut extract_seconds = 0.0;
    for (n, f) in frames.iter().enumerate() {
        let k = CameraIntrinsics::read(&f.intrinsics)?;
        if backprojector.as_ref().is_none_or(|b| b.intrinsics() != &k) {
            backprojector =
                Some(Backprojector::new(&k).map_err(|e| Error::bad_input(&f.intrinsics, e.to_string()))?);
        }
        let Some(b) = backprojector.as_ref() else { continue };
        let masks = load_masks(f, &k, &mut coco_cache)?;
        let (extraction, secs) = match &options.route {
            Route::Depth => {
                let depth = DepthImage::read_png_for(&f.depth, &options.depth, &k)?;
                let color = match &f.color {
                    Some(p) => {
                        let c = ColorImage::read(p)?;
                        k.check_image_size(c.width(), c.height(), &p.display().to_string())?;
                        Some(c)
                    }
                    None => None,
                };
                timed(options.repeat, || {
                    Ok(extract_depth_frame(&depth, b, color.as_ref(), &masks, &options.cloud)?)
                })?
            }
            Route::Cloud { cloud: path, cam_from_cloud } => {
                let cloud = PointCloud::read(path)?;
                timed(options.repeat, || {
                    extract_cloud_frame(
                        &cloud,
                        &masks,
                        &k,
                        cam_from_cloud.as_ref(),
                        options.cloud.normal_neighbours,
                    )
                    .map_err(|e| Error::bad_input(path, e.to_string()))
                })?
            }
        };
        extract_seconds += secs;
        for w in &extraction.warnings {
            progress.warn(&format!("{}: {w}", f.name));
        }
        let frame_dir = if frames.len() > 1 { out.join(&f.name) } else { out.clone() };
        let mut files = 0;
        for fmt in &options.formats {
            files += match fmt {
                CloudFileFormat::Ply => write_clouds(&frame_dir, &extraction, CloudFormat::PlyBinary, "ply")?,
                CloudFileFormat::Pcd => write_clouds(&frame_dir, &extraction, CloudFormat::PcdBinary, "pcd")?,
                CloudFileFormat::Mcap => 0,
            };
        }
        if let Some(r) = &mut recorder {
            r.add_frame(&extraction)?;
        }
        let truth = truth_centroids(f.truth.as_ref())?;
        let report = CloudFrameReport {
            frame: f.name.clone(),
            points: extraction.point_count(),
            classes: extraction
                .classes
                .iter()
                .map(|c| ClassRecord {
                    class_id: c.class_id,
                    class: c.class_name.clone(),
                    points: c.cloud.dense().len(),
                    topic: format!("/pointcloud_{}", c.class_id),
                })
                .collect(),
            instances: extraction
                .instances
                .iter()
                .map(|i| InstanceRecord::new(i, truth.get(&i.id).copied()))
                .collect(),
            warnings: extraction.warnings.clone(),
            files,
        };
        std::fs::create_dir_all(&frame_dir).map_err(|e| Error::io(&frame_dir, e))?;
        crate::volume::write_json(&frame_dir.join("summary.json"), &report)?;
        reports.push(report);
        progress.advance(n as u64 + 1);
    }
    progress.end();
    let mcap = match recorder {
        Some(r) => Some(McapReport { file: mcap_path, frames: r.finish()? }),
        None => None,
    };
    Ok(CloudsReport {
        out: out.clone(),
        frames: reports,
        mcap,
        extract_ms_per_frame: 1000.0 * extract_seconds / frames.len() as f64,
    })
}
