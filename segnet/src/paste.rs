//! Pasting a fixed-size mask prediction (28 × 28) into the image at its box, in the two ways the frameworks do it.

use crate::boxes::BoxXyxy;
use crate::resize::resize_bilinear;
use heapscan_pointcloud::Mask;

/// How a mask prediction is stretched over its box.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PasteMode {
    /// torchvision's `paste_masks_in_image`: a one-cell zero border, the box expanded to match and truncated to
    /// whole pixels, then a bilinear resize of the whole mask to the box.
    Torchvision,
    /// mmdetection's `_do_paste_mask`: every image pixel samples the mask at its centre's relative position in the
    /// box (`grid_sample`, bilinear, zeros outside).
    Mmdetection,
}

/// A pasted soft mask: probabilities over a window of the image.
#[derive(Debug, Clone, PartialEq)]
pub struct SoftMask {
    /// Window's left column in the image.
    pub x0: usize,
    /// Window's top row.
    pub y0: usize,
    /// Window width.
    pub width: usize,
    /// Window height.
    pub height: usize,
    /// Row-major probabilities, `width · height`.
    pub values: Vec<f32>,
}

impl SoftMask {
    /// The probability at image pixel `(u, v)` (0 outside the window).
    pub fn get(&self, u: usize, v: usize) -> f32 {
        if u < self.x0 || v < self.y0 || u >= self.x0 + self.width || v >= self.y0 + self.height {
            return 0.0;
        }
        self.values[(v - self.y0) * self.width + (u - self.x0)]
    }

    /// The binary mask of pixels with probability ≥ `threshold`, on an `image_w × image_h` grid.
    pub fn binarise(&self, threshold: f32, image_w: u32, image_h: u32) -> Mask {
        let mut m = Mask::new(image_w, image_h);
        for r in 0..self.height {
            for c in 0..self.width {
                if self.values[r * self.width + c] >= threshold {
                    m.set((self.x0 + c) as u32, (self.y0 + r) as u32, true);
                }
            }
        }
        m
    }
}

/// Pastes `mask` (`m × m` probabilities) at `bbox` into an `image_w × image_h` image.
pub fn paste_mask(
    mask: &[f32],
    m: usize,
    bbox: &BoxXyxy,
    image_w: usize,
    image_h: usize,
    mode: PasteMode,
) -> SoftMask {
    match mode {
        PasteMode::Torchvision => paste_torchvision(mask, m, bbox, image_w, image_h),
        PasteMode::Mmdetection => paste_mmdetection(mask, m, bbox, image_w, image_h),
    }
}

fn paste_torchvision(mask: &[f32], m: usize, bbox: &BoxXyxy, image_w: usize, image_h: usize) -> SoftMask {
    let mp = m + 2;
    let mut padded = vec![0.0f32; mp * mp];
    for r in 0..m {
        padded[(r + 1) * mp + 1..(r + 1) * mp + 1 + m].copy_from_slice(&mask[r * m..(r + 1) * m]);
    }
    let scale = mp as f32 / m as f32;
    let w_half = (bbox[2] - bbox[0]) * 0.5 * scale;
    let h_half = (bbox[3] - bbox[1]) * 0.5 * scale;
    let x_c = (bbox[2] + bbox[0]) * 0.5;
    let y_c = (bbox[3] + bbox[1]) * 0.5;
    // `.to(torch.int64)` truncates toward zero.
    let b = [(x_c - w_half) as i64, (y_c - h_half) as i64, (x_c + w_half) as i64, (y_c + h_half) as i64];
    let w = (b[2] - b[0] + 1).max(1) as usize;
    let h = (b[3] - b[1] + 1).max(1) as usize;
    let resized = resize_bilinear(&padded, 1, mp, mp, h, w);
    let x_0 = b[0].max(0);
    let x_1 = (b[2] + 1).min(image_w as i64);
    let y_0 = b[1].max(0);
    let y_1 = (b[3] + 1).min(image_h as i64);
    let (ww, wh) = ((x_1 - x_0).max(0) as usize, (y_1 - y_0).max(0) as usize);
    let mut values = vec![0.0f32; ww * wh];
    for r in 0..wh {
        let src_r = (y_0 + r as i64 - b[1]) as usize;
        for c in 0..ww {
            let src_c = (x_0 + c as i64 - b[0]) as usize;
            values[r * ww + c] = resized[src_r * w + src_c];
        }
    }
    SoftMask { x0: x_0.max(0) as usize, y0: y_0.max(0) as usize, width: ww, height: wh, values }
}

fn paste_mmdetection(mask: &[f32], m: usize, bbox: &BoxXyxy, image_w: usize, image_h: usize) -> SoftMask {
    let (bx0, by0, bx1, by1) = (bbox[0], bbox[1], bbox[2], bbox[3]);
    let (bw, bh) = (bx1 - bx0, by1 - by0);
    // Pixels whose sample coordinate lies in (-1, m) can get a non-zero value; outside, all four taps are zero.
    let cell_w = bw / m as f32;
    let cell_h = bh / m as f32;
    let x_lo = ((bx0 - cell_w).floor() - 1.0).max(0.0) as usize;
    let y_lo = ((by0 - cell_h).floor() - 1.0).max(0.0) as usize;
    let x_hi = ((bx1 + cell_w).ceil() + 1.0).clamp(0.0, image_w as f32) as usize;
    let y_hi = ((by1 + cell_h).ceil() + 1.0).clamp(0.0, image_h as f32) as usize;
    let (ww, wh) = (x_hi.saturating_sub(x_lo), y_hi.saturating_sub(y_lo));
    let mut values = vec![0.0f32; ww * wh];
    let taps = |p: usize, b0: f32, size: f32| -> (i64, f32) {
        // grid = (p + 0.5 - b0) / size * 2 - 1; grid_sample (align_corners=False): s = ((grid + 1)·m - 1) / 2.
        let g = ((p as f32 + 0.5) - b0) / size * 2.0 - 1.0;
        let s = ((g + 1.0) * m as f32 - 1.0) / 2.0;
        let lo = s.floor();
        (lo as i64, s - lo)
    };
    let at = |r: i64, c: i64| -> f32 {
        if r < 0 || c < 0 || r >= m as i64 || c >= m as i64 { 0.0 } else { mask[r as usize * m + c as usize] }
    };
    for r in 0..wh {
        let (ry, fy) = taps(y_lo + r, by0, bh);
        for c in 0..ww {
            let (cx, fx) = taps(x_lo + c, bx0, bw);
            values[r * ww + c] = at(ry, cx) * (1.0 - fx) * (1.0 - fy)
                + at(ry, cx + 1) * fx * (1.0 - fy)
                + at(ry + 1, cx) * (1.0 - fx) * fy
                + at(ry + 1, cx + 1) * fx * fy;
        }
    }
    SoftMask { x0: x_lo, y0: y_lo, width: ww, height: wh, values }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_mask_covers_its_box() {
        let mask = vec![1.0f32; 28 * 28];
        for mode in [PasteMode::Torchvision, PasteMode::Mmdetection] {
            let s = paste_mask(&mask, 28, &[10.0, 20.0, 66.0, 48.0], 100, 80, mode);
            let b = s.binarise(0.5, 100, 80);
            let bb = b.bounding_box().unwrap();
            // Pixels 10..=65 × 20..=47, give or take the framework's one-pixel rounding.
            assert!(bb.x0.abs_diff(10) <= 1 && bb.x1.abs_diff(66) <= 1, "{mode:?} {bb:?}");
            assert!(bb.y0.abs_diff(20) <= 1 && bb.y1.abs_diff(48) <= 1, "{mode:?} {bb:?}");
            assert!(b.get(38, 34));
            assert!(!b.get(5, 5) && !b.get(80, 60));
        }
    }

    #[test]
    fn mmdetection_paste_samples_pixel_centres() {
        // A 2×2 mask over the box (0,0)-(4,4): pixel u has sample coordinate (u + 0.5)/4·2 - 0.5 = u/2 - 0.25.
        let mask = [0.0, 1.0, 0.0, 1.0];
        let s = paste_mask(&mask, 2, &[0.0, 0.0, 4.0, 4.0], 4, 4, PasteMode::Mmdetection);
        // u = 0 → s = -0.25: 0.75·m[0] + 0.25·m[-1 → 0] ... lo = -1 (zero, weight 0.25), m[0] = 0 (weight 0.75).
        assert!((s.get(0, 1) - 0.0).abs() < 1e-6);
        // u = 1 → s = 0.25: 0.75·0 + 0.25·1.
        assert!((s.get(1, 1) - 0.25).abs() < 1e-6);
        // u = 3 → s = 1.25: 0.75·1 + 0.25·0 (outside).
        assert!((s.get(3, 1) - 0.75).abs() < 1e-6);
        // Row 0: s_y = -0.25 → only 0.75 of the row weight.
        assert!((s.get(1, 0) - 0.25 * 0.75).abs() < 1e-6);
    }

    #[test]
    fn torchvision_paste_truncates_the_expanded_box() {
        // A 1×1 mask of 1 over the box (2, 2)-(5, 5): padded to 3×3, the box expands by 3 → (-1, -1)-(8, 8) →
        // truncated toward zero (-1 → -1 as i64 of -1.0, exact) and resized to 10×10.
        let s = paste_mask(&[1.0], 1, &[2.0, 2.0, 5.0, 5.0], 20, 20, PasteMode::Torchvision);
        assert_eq!((s.x0, s.y0, s.width, s.height), (0, 0, 9, 9));
        // The centre of the box is at full strength; the padded corner far less.
        // Pixel 4 is resized column 5: source 0.3·5.5 − 0.5 = 1.15 → weight 0.85 on the 1 per axis.
        assert!((s.get(4, 4) - 0.85 * 0.85).abs() < 1e-5, "{}", s.get(4, 4));
        assert!(s.get(0, 0) < 0.1);
    }
}
