//! Instance segmentation of RGB images with a (Cascade) Mask R-CNN checkpoint (`heapscan detect`): every image
//! of a folder or a COCO data set → COCO results with RLE masks (`detections.json`, what pycocotools scores),
//! an overlay per image and a report with the time per image.

use std::path::{Path, PathBuf};
use std::time::Instant;

use heapscan_pointcloud::ColorImage;
use heapscan_pointcloud::coco::{CocoAnnotation, CocoDataset};
use heapscan_segnet::coco_results::coco_results;
use heapscan_segnet::overlay::overlay;
use heapscan_segnet::resize::InputTransform;
use heapscan_segnet::{Detection, Detector, DetectorOptions};
use serde::Serialize;

use crate::progress::Progress;
use crate::volume::write_json;
use crate::{Error, Result};

/// The image extensions read from a folder.
pub const IMAGE_EXTENSIONS: [&str; 6] = ["png", "jpg", "jpeg", "ppm", "pgm", "pnm"];

/// The image itself, or the PNG, JPEG and PNM images of a folder in name order.
///
/// # Errors
/// [`Error::BadInput`] for a path that is neither, or a folder without images.
pub fn list_images(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    if !path.is_dir() {
        return Err(Error::bad_input(path, "no such image or folder"));
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(path)
        .map_err(|e| Error::io(path, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(Error::bad_input(path, "no PNG, JPEG or PNM images"));
    }
    Ok(files)
}

/// The class names of `detector` loaded from `model`: `given` when not empty, else those the checkpoint carries
/// (mmdetection's `meta.CLASSES`, a heapscan model's metadata) when they match its classes, else none.
///
/// # Errors
/// [`Error::InvalidOption`] when `given` names another number of classes than the model has, or one name twice.
pub fn class_names(detector: &Detector, model: &Path, given: Vec<String>) -> Result<Vec<String>> {
    let names = if given.is_empty() {
        heapscan_segnet::checkpoint::class_names(model)
            .filter(|n| n.len() == detector.classes())
            .unwrap_or_default()
    } else {
        given
    };
    if !names.is_empty() && names.len() != detector.classes() {
        return Err(Error::option(
            "class_names",
            format!("{} names given, the model has {} classes", names.len(), detector.classes()),
        ));
    }
    if let Some((i, j)) = heapscan_pointcloud::io::first_duplicate(&names) {
        return Err(Error::option(
            "class_names",
            format!("class {i} and class {j} are both named {:?}: each class needs its own name", names[j]),
        ));
    }
    Ok(names)
}

/// Median of a list (0 when empty).
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => 0.0,
        _ if n % 2 == 1 => v[n / 2],
        _ => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// What `detect` runs and writes.
#[derive(Debug, Clone)]
pub struct DetectOptions {
    /// Checkpoint: torchvision or mmdetection (cascade) Mask R-CNN, `.pth` or safetensors.
    pub model: PathBuf,
    /// An image or a folder of them; with `coco`, the folder its image paths are relative to.
    pub images: PathBuf,
    /// Output folder: `detections.json`, `report.json`, `<image>_overlay.png`.
    pub out: PathBuf,
    /// A COCO file listing the images: its image and category ids go into the results.
    pub coco: Option<PathBuf>,
    /// Class names in the checkpoint's order (empty: the COCO file's, else the checkpoint's own).
    pub class_names: Vec<String>,
    /// Short side the image is resized to (`None`: the size a heapscan-trained model was trained at, else 800).
    pub min_size: Option<usize>,
    /// Longest side after resizing (`None`: the trained model's, else 1333).
    pub max_size: Option<usize>,
    /// The detector's thresholds and limits (its `transform` is set from the sizes above).
    pub detector: DetectorOptions,
    /// Overlays draw detections scoring at least this; `None`: no overlays.
    pub overlay_score: Option<f32>,
    /// Run each image this many times and report the median time (benchmarks; 1).
    pub repeat: usize,
}

/// One image's detections.
#[derive(Debug, Clone, Serialize)]
pub struct ImageDetections {
    /// The file.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub file: PathBuf,
    /// Its COCO image id.
    pub image_id: u64,
    /// Median milliseconds of the detector.
    pub ms: f64,
    /// Detections.
    pub detections: usize,
    /// Detections the overlay shows.
    pub above_overlay_score: usize,
}

/// What `detect` did.
#[derive(Debug, Clone, Serialize)]
pub struct DetectReport {
    /// The checkpoint.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub model: PathBuf,
    /// Its layout (torchvision or mmdetection).
    pub layout: String,
    /// Box stages (3 for a cascade).
    pub stages: usize,
    /// Classes.
    pub classes: usize,
    /// Their names.
    pub class_names: Vec<String>,
    /// Residual blocks per stage of the backbone.
    pub backbone_blocks: Vec<usize>,
    /// Seconds to load the checkpoint.
    pub load_s: f64,
    /// Per image.
    pub images: Vec<ImageDetections>,
    /// Median milliseconds per image.
    pub median_ms: f64,
    /// Detections over all images.
    pub detections: usize,
    /// The COCO results file.
    #[serde(serialize_with = "heapscan_pointcloud::io::path_json::lossy")]
    pub results: PathBuf,
}

/// The COCO image id of `path`: the entry whose file name is the longest trailing part of the path (so that
/// `scene_0001/color.png` and `scene_0002/color.png` stay apart).
fn image_id(coco: &CocoDataset, path: &Path) -> Option<u64> {
    coco.images
        .iter()
        .filter(|im| path.ends_with(Path::new(&im.file_name)))
        .max_by_key(|im| Path::new(&im.file_name).components().count())
        .map(|im| im.id)
}

/// Detects instances in every image, writing the COCO results, overlays and the report.
///
/// # Errors
/// A model, image or COCO file that cannot be read or does not match the model, named; outputs that cannot be
/// written.
pub fn run_detect(options: &DetectOptions, progress: &dyn Progress) -> Result<DetectReport> {
    let model = &options.model;
    let trained = heapscan_segnet::checkpoint::detector_metadata(model)?;
    let min_size = options.min_size.or(trained.as_ref().map(|m| m.min_size)).unwrap_or(800);
    let max_size = options.max_size.or(trained.as_ref().map(|m| m.max_size)).unwrap_or(1333);
    let detector_options = DetectorOptions {
        transform: InputTransform { min_size, max_size, ..options.detector.transform },
        ..options.detector.clone()
    };
    let started = Instant::now();
    let detector = Detector::load(model, detector_options)?;
    let load_s = started.elapsed().as_secs_f64();
    let coco = options.coco.as_deref().map(CocoDataset::read).transpose()?;
    let coco_path = options.coco.clone().unwrap_or_default();
    // A folder with a COCO file: the images the file lists, relative to the folder (as a data set is laid out).
    let images = match &coco {
        Some(c) if options.images.is_dir() => {
            let listed: Vec<PathBuf> = c.images.iter().map(|im| options.images.join(&im.file_name)).collect();
            if let Some(missing) = listed.iter().find(|p| !p.is_file()) {
                return Err(Error::bad_input(
                    &coco_path,
                    format!("lists {}, which is not in {}", missing.display(), options.images.display()),
                ));
            }
            listed
        }
        _ => list_images(&options.images)?,
    };
    let mut names = options.class_names.clone();
    let mut categories: Vec<u64> = Vec::new();
    if let Some(c) = &coco {
        if names.is_empty() {
            names = c.categories.iter().map(|k| k.name.clone()).collect();
        }
        categories = c.categories.iter().map(|k| k.id).collect();
        if categories.len() != detector.classes() {
            return Err(Error::bad_input(
                &coco_path,
                format!(
                    "lists {} categories, the model has {} classes",
                    categories.len(),
                    detector.classes()
                ),
            ));
        }
    }
    let names = class_names(&detector, model, names)?;
    let out = &options.out;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let mask_threshold = options.detector.mask_threshold;
    progress.begin("detect", Some(images.len() as u64));
    let mut all: Vec<CocoAnnotation> = Vec::new();
    let mut per_image = Vec::new();
    for (i, path) in images.iter().enumerate() {
        let image = ColorImage::read(path)?;
        let image_id = match &coco {
            Some(c) => image_id(c, path)
                .ok_or_else(|| Error::bad_input(path, "image not listed in the COCO file"))?,
            None => i as u64 + 1,
        };
        let mut runs = Vec::with_capacity(options.repeat.max(1));
        let mut dets = Vec::new();
        for _ in 0..options.repeat.max(1) {
            let t = Instant::now();
            dets = detector.detect(&image)?;
            runs.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let shown_score = options.overlay_score.unwrap_or(f32::INFINITY);
        if options.overlay_score.is_some() {
            let shown: Vec<Detection> = dets.iter().filter(|d| d.score >= shown_score).cloned().collect();
            let pic = overlay(&image, &shown, &names, mask_threshold)?;
            let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            pic.write_png(&out.join(format!("{stem}_overlay.png")))?;
        }
        per_image.push(ImageDetections {
            file: path.clone(),
            image_id,
            ms: median(runs),
            detections: dets.len(),
            above_overlay_score: dets.iter().filter(|d| d.score >= shown_score).count(),
        });
        all.extend(coco_results(image_id, &dets, image.width(), image.height(), mask_threshold, &categories));
        progress.advance(i as u64 + 1);
    }
    progress.end();
    for (k, a) in all.iter_mut().enumerate() {
        a.id = k as u64 + 1;
    }
    let results = out.join("detections.json");
    heapscan_pointcloud::io::write_atomic(&results, |w| {
        serde_json::to_writer(w, &all).map_err(std::io::Error::other)
    })?;
    let report = DetectReport {
        model: model.clone(),
        layout: detector.layout().to_string(),
        stages: detector.stages(),
        classes: detector.classes(),
        class_names: names,
        backbone_blocks: detector.backbone_depths(),
        load_s,
        median_ms: median(per_image.iter().map(|p| p.ms).collect()),
        images: per_image,
        detections: all.len(),
        results,
    };
    write_json(&out.join("report.json"), &report)?;
    Ok(report)
}
