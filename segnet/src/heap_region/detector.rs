//! The fourth heap finder: the compact Cascade Mask R-CNN of [`crate::training`] trained on one class, `heap`,
//! from the photos' true heap masks; the photo's best-scoring detection is the heap. Photos are reduced to
//! [`DetectorFinderOptions::width`] pixels across for training and finding, and boxes scaled back.

use super::{HeapPhoto, HeapRegion, box_mask, downscale};
use crate::training::data::resample;
use crate::training::{Augment, Dataset, ModelConfig, Sample, TrainOptions, TrainSummary, Trainer};
use crate::{Detector, DetectorOptions, Error, Result};
use heapscan_pointcloud::ColorImage;
use std::path::Path;

/// Options of the detector heap finder.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectorFinderOptions {
    /// Width photos are reduced to (320).
    pub width: usize,
    /// Training steps, one photo each (1500).
    pub iterations: usize,
    /// Seed of the weights, order and augmentation.
    pub seed: u64,
    /// The architecture (the compact cascade, one class).
    pub model: ModelConfig,
}

impl Default for DetectorFinderOptions {
    fn default() -> Self {
        DetectorFinderOptions { width: 320, iterations: 1500, seed: 1, model: ModelConfig::compact(1) }
    }
}

/// A trained heap detector.
#[derive(Debug)]
pub struct HeapDetector {
    detector: Detector,
    width: usize,
}

impl HeapDetector {
    /// Trains on photos with true heap masks and writes the model to `path`; `progress` sees each step.
    ///
    /// # Errors
    /// No photo with a heap mask, invalid options, or training and file failures.
    pub fn train(
        photos: &[HeapPhoto],
        o: &DetectorFinderOptions,
        path: &Path,
        progress: &dyn Fn(usize, f32),
    ) -> Result<TrainSummary> {
        let mut samples = Vec::new();
        for p in photos {
            let Some(truth) = &p.truth else { continue };
            let (rgb, w, h) = downscale(&p.image, o.width);
            let mask = resample(truth, w, h, false);
            let Some(b) = mask.bounding_box() else { continue };
            let bbox = [b.x0 as f32, b.y0 as f32, b.x1 as f32, b.y1 as f32];
            samples.push(Sample {
                rgb,
                height: h,
                width: w,
                boxes: vec![bbox],
                classes: vec![0],
                masks: vec![mask],
            });
        }
        let Some(first) = samples.first() else {
            return Err(Error::InvalidOption {
                option: "photos",
                reason: "no photo has a true heap mask".into(),
            });
        };
        let (h, w) = (first.height, first.width);
        let data = Dataset { class_names: vec!["heap".into()], samples };
        let options = TrainOptions {
            iterations: o.iterations,
            warmup: (o.iterations / 20).max(1),
            seed: o.seed,
            checkpoint_every: o.iterations,
            augment: Augment { flip: true, scale: (0.8, 1.2), colour: 0.2 },
            ..TrainOptions::default()
        };
        let config = ModelConfig { classes: 1, ..o.model.clone() };
        let mut trainer = Trainer::new(config, data.class_names.clone(), options)?;
        let summary = trainer.train(&data, None, |r| progress(r.step, r.losses.total))?;
        trainer.export(path, h.min(w), h.max(w))?;
        Ok(summary)
    }

    /// Loads a model written by [`HeapDetector::train`].
    ///
    /// # Errors
    /// A file that is not a one-class heapscan detector.
    pub fn load(path: &Path) -> Result<Self> {
        let meta = crate::checkpoint::detector_metadata(path)?.ok_or_else(|| Error::Checkpoint {
            path: path.to_path_buf(),
            reason: "not a heapscan-trained detector (no heapscan.detector metadata)".into(),
        })?;
        if meta.class_names != ["heap"] {
            return Err(Error::Checkpoint {
                path: path.to_path_buf(),
                reason: format!("a heap finder has the one class `heap`, this model {:?}", meta.class_names),
            });
        }
        let options = DetectorOptions {
            transform: crate::resize::InputTransform {
                min_size: meta.min_size,
                max_size: meta.max_size,
                ..Default::default()
            },
            max_detections: 10,
            ..Default::default()
        };
        let width = meta.min_size.max(meta.max_size);
        Ok(HeapDetector { detector: Detector::load(path, options)?, width })
    }

    /// The heap's box (the best-scoring detection) in the photo's pixels, or `None` when nothing is detected.
    ///
    /// # Errors
    /// Tensor failures.
    pub fn find(&self, image: &ColorImage) -> Result<Option<HeapRegion>> {
        let (rgb, w, h) = downscale(image, self.width);
        let (detections, _) = self.detector.detect_normalised(&rgb, h, w)?;
        let Some(best) = detections.iter().max_by(|a, b| a.score.total_cmp(&b.score)) else {
            return Ok(None);
        };
        let (sx, sy) = (image.width() as f32 / w as f32, image.height() as f32 / h as f32);
        let [x0, y0, x1, y1] = best.bbox;
        let (x0, y0) = ((x0 * sx).floor().max(0.0) as u32, (y0 * sy).floor().max(0.0) as u32);
        let x1 = ((x1 * sx).ceil() as u32).min(image.width());
        let y1 = ((y1 * sy).ceil() as u32).min(image.height());
        if x1 <= x0 || y1 <= y0 {
            return Ok(None);
        }
        let bbox = [x0, y0, x1 - x0, y1 - y0];
        Ok(Some(HeapRegion { bbox, mask: box_mask(bbox, image.width(), image.height()) }))
    }
}
