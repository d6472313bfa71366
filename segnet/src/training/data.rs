//! Training data: a COCO instance file and its image folder, decoded once into RGB planes, boxes, classes and
//! masks; and the augmentations (horizontal flip, scale jitter, colour jitter) drawn per step.

use crate::boxes::BoxXyxy;
use crate::resize::resize_bilinear;
use crate::{Error, Result};
use heapscan_pointcloud::coco::CocoDataset;
use heapscan_pointcloud::{ColorImage, Mask};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// One annotated image.
#[derive(Debug, Clone)]
pub struct Sample {
    /// RGB planes `[3, h, w]` in [0, 1].
    pub rgb: Vec<f32>,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// Instance boxes (pixels, `[x1, y1, x2, y2]`).
    pub boxes: Vec<BoxXyxy>,
    /// Instance classes, 0-based in the data set's category order.
    pub classes: Vec<usize>,
    /// Instance masks on the image grid.
    pub masks: Vec<Mask>,
}

/// Images and annotations ready for training.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Category names in id order (class index = position).
    pub class_names: Vec<String>,
    /// The images with at least one instance.
    pub samples: Vec<Sample>,
}

impl Dataset {
    /// Reads a COCO file's images (paths relative to `images`) with their RLE masks; crowd regions are left out.
    ///
    /// # Errors
    /// The COCO file unreadable or inconsistent, an image missing or of another size than the file says, a mask
    /// that does not decode or does not fit its image — each naming the file; no image with an instance.
    pub fn from_coco(coco_path: &Path, images: &Path) -> Result<Self> {
        let coco = CocoDataset::read(coco_path)?;
        let bad = |reason: String| Error::InvalidImage { what: coco_path.display().to_string(), reason };
        coco.validate().map_err(|e| bad(e.to_string()))?;
        let mut categories: Vec<_> = coco.categories.iter().collect();
        categories.sort_by_key(|c| c.id);
        let class_of: BTreeMap<u64, usize> = categories.iter().enumerate().map(|(i, c)| (c.id, i)).collect();
        let mut samples = Vec::new();
        for image in &coco.images {
            let path = images.join(&image.file_name);
            let picture = ColorImage::read(&path)?;
            if (picture.width(), picture.height()) != (image.width, image.height) {
                return Err(Error::InvalidImage {
                    what: path.display().to_string(),
                    reason: format!(
                        "{}×{} pixels, but {} says {}×{}",
                        picture.width(),
                        picture.height(),
                        coco_path.display(),
                        image.width,
                        image.height
                    ),
                });
            }
            let (w, h) = (image.width as usize, image.height as usize);
            let mut sample = Sample {
                rgb: planes(&picture),
                height: h,
                width: w,
                boxes: Vec::new(),
                classes: Vec::new(),
                masks: Vec::new(),
            };
            for a in coco.annotations_of(image.id).filter(|a| a.iscrowd == 0) {
                let class = *class_of.get(&a.category_id).ok_or_else(|| {
                    bad(format!("annotation {} has category {}, which is not listed", a.id, a.category_id))
                })?;
                let mask = a.segmentation.to_mask().map_err(|e| bad(format!("annotation {}: {e}", a.id)))?;
                mask.check_size(image.width, image.height, &format!("annotation {} mask", a.id))?;
                let Some(b) = mask_box(&mask) else { continue };
                sample.boxes.push(b);
                sample.classes.push(class);
                sample.masks.push(mask);
            }
            if !sample.boxes.is_empty() {
                samples.push(sample);
            }
        }
        if samples.is_empty() {
            return Err(bad("no image has an annotated instance".into()));
        }
        Ok(Dataset { class_names: categories.iter().map(|c| c.name.clone()).collect(), samples })
    }
}

/// `[3, h, w]` planes in [0, 1] of an RGB image.
pub fn planes(image: &ColorImage) -> Vec<f32> {
    let n = image.as_slice().len();
    let mut rgb = vec![0.0f32; 3 * n];
    for (i, p) in image.as_slice().iter().enumerate() {
        for c in 0..3 {
            rgb[c * n + i] = f32::from(p[c]) / 255.0;
        }
    }
    rgb
}

/// The tight box of a mask's pixels (pixel edges: a single pixel at (u, v) is `[u, v, u+1, v+1]`).
fn mask_box(mask: &Mask) -> Option<BoxXyxy> {
    let b = mask.bounding_box()?;
    Some([b.x0 as f32, b.y0 as f32, b.x1 as f32, b.y1 as f32])
}

/// Augmentation settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Augment {
    /// Mirror left–right with probability ½.
    pub flip: bool,
    /// Scale factors drawn uniformly from this range (1, 1: none).
    pub scale: (f32, f32),
    /// Brightness, contrast and saturation factors drawn from `1 ± colour`.
    pub colour: f32,
}

impl Default for Augment {
    fn default() -> Self {
        Augment { flip: true, scale: (0.8, 1.25), colour: 0.2 }
    }
}

impl Augment {
    /// Rejects settings that make no sense.
    ///
    /// # Errors
    /// [`Error::InvalidOption`].
    pub fn validate(&self) -> Result<()> {
        if !(self.scale.0 > 0.0 && self.scale.0 <= self.scale.1 && self.scale.1 <= 4.0) {
            return Err(Error::InvalidOption {
                option: "scale",
                reason: "the range must satisfy 0 < low ≤ high ≤ 4".into(),
            });
        }
        if !(0.0..1.0).contains(&self.colour) {
            return Err(Error::InvalidOption { option: "colour", reason: "must lie in [0, 1)".into() });
        }
        Ok(())
    }

    /// An augmented copy of `s`, with `base` times a random factor as its scale.
    pub fn apply<R: Rng>(&self, s: &Sample, base: f32, rng: &mut R) -> Sample {
        let factor =
            if self.scale.1 > self.scale.0 { rng.random_range(self.scale.0..=self.scale.1) } else { 1.0 };
        let scale = base * factor;
        let flip = self.flip && rng.random_bool(0.5);
        let colour = if self.colour > 0.0 {
            let mut f = || rng.random_range(1.0 - self.colour..=1.0 + self.colour);
            Some((f(), f(), f()))
        } else {
            None
        };
        let (h, w) = (s.height, s.width);
        let (rh, rw) =
            (((h as f32 * scale).round() as usize).max(8), ((w as f32 * scale).round() as usize).max(8));
        let (sx, sy) = (rw as f32 / w as f32, rh as f32 / h as f32);
        let mut rgb =
            if (rh, rw) == (h, w) { s.rgb.clone() } else { resize_bilinear(&s.rgb, 3, h, w, rh, rw) };
        let mut masks: Vec<Mask> = s.masks.iter().map(|m| resample(m, rw, rh, flip)).collect();
        let mut boxes: Vec<BoxXyxy> = s
            .boxes
            .iter()
            .map(|b| {
                let b = [b[0] * sx, b[1] * sy, b[2] * sx, b[3] * sy];
                if flip { [rw as f32 - b[2], b[1], rw as f32 - b[0], b[3]] } else { b }
            })
            .collect();
        if flip {
            for plane in rgb.chunks_exact_mut(rh * rw) {
                for row in plane.chunks_exact_mut(rw) {
                    row.reverse();
                }
            }
        }
        if let Some((brightness, contrast, saturation)) = colour {
            jitter(&mut rgb, rh * rw, brightness, contrast, saturation);
        }
        // Instances that shrank to nothing at this scale are dropped.
        let mut classes = s.classes.clone();
        let mut i = 0;
        while i < boxes.len() {
            if masks[i].count() == 0 || boxes[i][2] - boxes[i][0] < 1.0 || boxes[i][3] - boxes[i][1] < 1.0 {
                boxes.remove(i);
                classes.remove(i);
                masks.remove(i);
            } else {
                i += 1;
            }
        }
        Sample { rgb, height: rh, width: rw, boxes, classes, masks }
    }
}

/// Nearest-neighbour resampling of a mask to `w × h`, optionally mirrored.
pub(crate) fn resample(m: &Mask, w: usize, h: usize, flip: bool) -> Mask {
    let (mw, mh) = (m.width() as usize, m.height() as usize);
    let mut out = Mask::new(w as u32, h as u32);
    for y in 0..h {
        let sy = (((y as f32 + 0.5) * mh as f32 / h as f32) as usize).min(mh - 1);
        for x in 0..w {
            let sx = (((x as f32 + 0.5) * mw as f32 / w as f32) as usize).min(mw - 1);
            if m.get(sx as u32, sy as u32) {
                let ox = if flip { w - 1 - x } else { x };
                out.set(ox as u32, y as u32, true);
            }
        }
    }
    out
}

/// Brightness (a factor), contrast (about the mean grey) and saturation (about each pixel's grey), clamped to
/// [0, 1], as torchvision's `ColorJitter` defines them.
fn jitter(rgb: &mut [f32], n: usize, brightness: f32, contrast: f32, saturation: f32) {
    let grey = |r: f32, g: f32, b: f32| 0.299 * r + 0.587 * g + 0.114 * b;
    for v in rgb.iter_mut() {
        *v = (*v * brightness).clamp(0.0, 1.0);
    }
    let mean = (0..n).map(|i| grey(rgb[i], rgb[n + i], rgb[2 * n + i])).sum::<f32>() / n.max(1) as f32;
    for v in rgb.iter_mut() {
        *v = (mean + (*v - mean) * contrast).clamp(0.0, 1.0);
    }
    for i in 0..n {
        let g = grey(rgb[i], rgb[n + i], rgb[2 * n + i]);
        for c in 0..3 {
            let v = &mut rgb[c * n + i];
            *v = (g + (*v - g) * saturation).clamp(0.0, 1.0);
        }
    }
}
