//! Finding the garbage heap in a photo (the third paper, §4), so that structure from motion can work on the heap
//! and a margin of context around it: the paper's three methods — Canny edge density in 100 × 100 windows
//! ([`edges`], with the `opencv` feature), a sliding-window MLP on 32 × 32 patches ([`mlp`]) and a small CNN that
//! regresses the heap's box ([`cnn`]) — each returning a box (and, for the window methods, the union of the
//! windows kept as a mask), evaluated by box IoU against the heap's true projected extent.

pub mod cnn;
pub mod detector;
#[cfg(feature = "opencv")]
pub mod edges;
pub mod finder;
pub mod mlp;

pub use finder::{Finder, FinderEvaluation, FinderKind, FinderTraining, train_finder};

use crate::resize::resize_bilinear;
use crate::{Error, Result};
use heapscan_pointcloud::{ColorImage, Mask};
use std::path::{Path, PathBuf};

/// A box `[x, y, w, h]` in pixels of the photo.
pub type PixelBox = [u32; 4];

/// A heap region found in a photo.
#[derive(Debug, Clone, PartialEq)]
pub struct HeapRegion {
    /// The heap's box in the photo's pixels.
    pub bbox: PixelBox,
    /// The pixels the method marked as heap (the box itself for the box regressor).
    pub mask: Mask,
}

impl HeapRegion {
    /// The region grown by `margin` of its size on every side (the context SfM keeps), clipped to the photo.
    pub fn with_margin(&self, margin: f64) -> HeapRegion {
        let (w, h) = (self.mask.width(), self.mask.height());
        let [x, y, bw, bh] = self.bbox;
        let (mx, my) = ((bw as f64 * margin).round() as i64, (bh as f64 * margin).round() as i64);
        let x0 = (x as i64 - mx).max(0) as u32;
        let y0 = (y as i64 - my).max(0) as u32;
        let x1 = ((x + bw) as i64 + mx).min(w as i64) as u32;
        let y1 = ((y + bh) as i64 + my).min(h as i64) as u32;
        let bbox = [x0, y0, x1 - x0, y1 - y0];
        HeapRegion { bbox, mask: box_mask(bbox, w, h) }
    }
}

/// A mask that is the box.
pub fn box_mask([x, y, w, h]: PixelBox, width: u32, height: u32) -> Mask {
    let mut m = Mask::new(width, height);
    for v in y..(y + h).min(height) {
        for u in x..(x + w).min(width) {
            m.set(u, v, true);
        }
    }
    m
}

/// IoU of two boxes `[x, y, w, h]` (the COCO box IoU).
pub fn box_iou(a: &PixelBox, b: &PixelBox) -> f64 {
    heapscan_pointcloud::coco_eval::box_iou(&a.map(f64::from), &b.map(f64::from), false)
}

/// A photo reduced to `width` pixels across (aspect kept): 2 × 2 averaging while more than twice too large, then
/// bilinear. Returns `[3, h, w]` in [0, 1] and the size.
pub fn downscale(image: &ColorImage, width: usize) -> (Vec<f32>, usize, usize) {
    let (mut w, mut h) = (image.width() as usize, image.height() as usize);
    let mut data: Vec<f32> =
        (0..3).flat_map(|c| image.as_slice().iter().map(move |p| f32::from(p[c]) / 255.0)).collect();
    while w >= 4 * width {
        let (nw, nh) = (w / 2, h / 2);
        let mut next = vec![0.0f32; 3 * nw * nh];
        for c in 0..3 {
            for y in 0..nh {
                for x in 0..nw {
                    let at = |yy: usize, xx: usize| data[c * w * h + yy * w + xx];
                    next[c * nw * nh + y * nw + x] = 0.25
                        * (at(2 * y, 2 * x)
                            + at(2 * y, 2 * x + 1)
                            + at(2 * y + 1, 2 * x)
                            + at(2 * y + 1, 2 * x + 1));
                }
            }
        }
        (data, w, h) = (next, nw, nh);
    }
    let height = (h * width).div_ceil(w).max(1);
    (resize_bilinear(&data, 3, h, w, height, width), width, height)
}

/// The grey level (mean of R, G, B) of a `[3, h, w]` image.
pub fn grey(chw: &[f32], w: usize, h: usize) -> Vec<f32> {
    (0..w * h).map(|i| (chw[i] + chw[w * h + i] + chw[2 * w * h + i]) / 3.0).collect()
}

/// One training or evaluation photo: the image and, when known, the heap's true mask.
#[derive(Debug, Clone)]
pub struct HeapPhoto {
    /// Where it came from.
    pub path: PathBuf,
    /// The photo.
    pub image: ColorImage,
    /// The heap's pixels (the `heap` fixtures' `truth/heap_masks/`).
    pub truth: Option<Mask>,
}

impl HeapPhoto {
    /// The true box, from the mask.
    pub fn truth_box(&self) -> Option<PixelBox> {
        self.truth.as_ref()?.bounding_box().map(|b| [b.x0, b.y0, b.width(), b.height()])
    }
}

/// Reads a `heap` data set's photos (`images/*.jpg`) with their masks (`truth/heap_masks/*.png`) when present.
///
/// # Errors
/// A folder without photos, unreadable photos, masks of another size (naming the file).
pub fn read_heap_set(dir: &Path) -> Result<Vec<HeapPhoto>> {
    let images = dir.join("images");
    let listing = std::fs::read_dir(&images).map_err(|e| Error::Io { path: images.clone(), source: e })?;
    let mut paths: Vec<PathBuf> = listing
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png"))
        })
        .collect();
    paths.sort();
    if paths.is_empty() {
        return Err(Error::InvalidImage { what: images.display().to_string(), reason: "no photos".into() });
    }
    paths
        .into_iter()
        .map(|path| {
            let image = ColorImage::read(&path)?;
            let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            let mask_path = dir.join("truth").join("heap_masks").join(format!("{stem}.png"));
            let truth = if mask_path.is_file() {
                let m = Mask::read_png(&mask_path)?;
                m.check_size(image.width(), image.height(), &mask_path.display().to_string())?;
                Some(m)
            } else {
                None
            };
            Ok(HeapPhoto { path, image, truth })
        })
        .collect()
}

/// The largest 8-connected group of kept cells of a `gw × gh` grid (cell-index list), or `None` if none is kept.
pub(crate) fn largest_component(kept: &[bool], gw: usize, gh: usize) -> Option<Vec<usize>> {
    let mut label = vec![usize::MAX; kept.len()];
    let mut best: Option<Vec<usize>> = None;
    for start in 0..kept.len() {
        if !kept[start] || label[start] != usize::MAX {
            continue;
        }
        let mut comp = vec![start];
        label[start] = start;
        let mut i = 0;
        while i < comp.len() {
            let c = comp[i];
            let (cx, cy) = ((c % gw) as i64, (c / gw) as i64);
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let (nx, ny) = (cx + dx, cy + dy);
                    if nx < 0 || ny < 0 || nx >= gw as i64 || ny >= gh as i64 {
                        continue;
                    }
                    let n = ny as usize * gw + nx as usize;
                    if kept[n] && label[n] == usize::MAX {
                        label[n] = start;
                        comp.push(n);
                    }
                }
            }
            i += 1;
        }
        if best.as_ref().is_none_or(|b| comp.len() > b.len()) {
            best = Some(comp);
        }
    }
    best
}

/// The region covered by the windows of the largest connected group of kept grid cells: window `(gx, gy)` spans
/// `[gx·stride, gx·stride + window)` (and likewise in y) at the working scale, mapped back by `scale`.
pub(crate) fn region_from_windows(
    kept: &[bool],
    (gw, gh): (usize, usize),
    stride: usize,
    window: usize,
    scale: f64,
    (width, height): (u32, u32),
) -> Option<HeapRegion> {
    let comp = largest_component(kept, gw, gh)?;
    let mut mask = Mask::new(width, height);
    let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0u32, 0u32);
    for c in comp {
        let (gx, gy) = (c % gw, c / gw);
        let wx0 = ((gx * stride) as f64 * scale).floor() as u32;
        let wy0 = ((gy * stride) as f64 * scale).floor() as u32;
        let wx1 = (((gx * stride + window) as f64 * scale).ceil() as u32).min(width);
        let wy1 = (((gy * stride + window) as f64 * scale).ceil() as u32).min(height);
        for v in wy0..wy1 {
            for u in wx0..wx1 {
                mask.set(u, v, true);
            }
        }
        (x0, y0, x1, y1) = (x0.min(wx0), y0.min(wy0), x1.max(wx1), y1.max(wy1));
    }
    Some(HeapRegion { bbox: [x0, y0, x1 - x0, y1 - y0], mask })
}

/// The metadata key under which a heap-region model keeps its configuration.
pub const CONFIG_KEY: &str = "heapscan.heap_region";

/// Writes a heap-region model (safetensors with its configuration in the metadata), atomically.
///
/// # Errors
/// [`Error::Checkpoint`] or [`Error::Io`] naming the file.
pub(crate) fn save_model(
    path: &Path,
    tensors: &[(String, candle_core::Tensor)],
    config: &serde_json::Value,
) -> Result<()> {
    crate::checkpoint::write_safetensors(path, tensors, CONFIG_KEY, config)
}

/// Reads a heap-region model: its configuration and tensors.
///
/// # Errors
/// [`Error::Checkpoint`] naming the file when it is not such a model.
pub(crate) fn load_model(
    path: &Path,
) -> Result<(serde_json::Value, std::collections::HashMap<String, candle_core::Tensor>)> {
    crate::checkpoint::read_safetensors(path, CONFIG_KEY, "a heapscan heap-region model")
}

/// Seeded initial weights for a variable map (candle's CPU generator cannot be seeded): uniform in `±1/√fan_in`,
/// PyTorch's default for linear and convolution layers.
pub(crate) fn seeded_init(varmap: &candle_nn::VarMap, seed: u64) -> Result<()> {
    use rand::{Rng, SeedableRng};
    let data = varmap
        .data()
        .lock()
        .map_err(|_| Error::InvalidOption { option: "model", reason: "variable map lock poisoned".into() })?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    for name in names {
        let var = &data[name];
        let dims = var.dims().to_vec();
        let fan_in: usize = if dims.len() >= 2 {
            dims[1..].iter().product()
        } else {
            data.get(&name.replace(".bias", ".weight")).map_or(dims[0], |w| w.dims()[1..].iter().product())
        };
        let bound = 1.0 / (fan_in.max(1) as f32).sqrt();
        let values: Vec<f32> = (0..var.elem_count()).map(|_| rng.random_range(-bound..bound)).collect();
        var.set(&candle_core::Tensor::from_vec(values, dims, var.device())?)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_iou_and_margin() {
        assert_eq!(box_iou(&[0, 0, 10, 10], &[0, 0, 10, 10]), 1.0);
        assert!((box_iou(&[0, 0, 10, 10], &[5, 0, 10, 10]) - 50.0 / 150.0).abs() < 1e-12);
        let r = HeapRegion { bbox: [10, 10, 20, 10], mask: box_mask([10, 10, 20, 10], 40, 25) };
        // 0.25 of 20 × 10 is 5 and 2.5 → 3 pixels.
        assert_eq!(r.with_margin(0.25).bbox, [5, 7, 30, 16]);
        assert_eq!(r.with_margin(10.0).bbox, [0, 0, 40, 25]);
    }

    #[test]
    fn largest_component_is_eight_connected() {
        // Two groups on a 4×3 grid: a diagonal pair (connected) and a single cell.
        let kept = [true, false, false, true, false, true, false, false, false, false, false, false];
        let comp = largest_component(&kept, 4, 3).unwrap();
        assert_eq!(comp.len(), 2);
        assert!(largest_component(&[false; 4], 2, 2).is_none());
    }
}
