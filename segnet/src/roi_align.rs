//! RoIAlign exactly as torchvision's CPU kernel (`roi_align_kernel.cpp`) defines it, which mmcv's kernel matches.

use crate::boxes::BoxXyxy;
use rayon::prelude::*;

/// How RoIAlign samples a region.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoiAlignOptions {
    /// Output height and width in bins (7 for box heads, 14 for mask heads).
    pub output_size: (usize, usize),
    /// Feature-map pixels per image pixel (1/stride).
    pub spatial_scale: f32,
    /// Sample points per bin along each axis; 0 = adaptive, `ceil(roi size / output size)`.
    pub sampling_ratio: usize,
    /// Shift box coordinates by half a pixel (Detectron2's and mmdetection's `aligned=True`); when false, regions
    /// are at least one feature pixel wide, as in the original Mask R-CNN.
    pub aligned: bool,
}

impl Default for RoiAlignOptions {
    fn default() -> Self {
        RoiAlignOptions { output_size: (7, 7), spatial_scale: 1.0, sampling_ratio: 2, aligned: false }
    }
}

/// A feature map of one image, channel-major `[C, H, W]`.
#[derive(Debug, Clone, Copy)]
pub struct FeatureMap<'a> {
    /// Values, `channels · height · width` long.
    pub data: &'a [f32],
    /// Channels.
    pub channels: usize,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
}

/// One sample's four neighbours and bilinear weights.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Tap {
    /// Pixel indices (`y · W + x`) of the four neighbours.
    pub(crate) pos: [usize; 4],
    /// Their bilinear weights.
    pub(crate) w: [f32; 4],
}

/// Pools each RoI (image-pixel box) into `C × PH × PW` values; the output is `[K, C, PH, PW]`, row-major.
pub fn roi_align(features: FeatureMap<'_>, rois: &[BoxXyxy], options: &RoiAlignOptions) -> Vec<f32> {
    let (ph_n, pw_n) = options.output_size;
    let per_roi = features.channels * ph_n * pw_n;
    let mut out = vec![0.0f32; rois.len() * per_roi];
    out.par_chunks_mut(per_roi.max(1)).zip(rois.par_iter()).for_each(|(dst, roi)| {
        roi_align_one(features, roi, options, dst);
    });
    out
}

/// The sample taps of one RoI, bin-major, and the samples per bin and the divisor.
pub(crate) fn roi_taps(
    roi: &BoxXyxy,
    o: &RoiAlignOptions,
    height: usize,
    width: usize,
) -> (Vec<Tap>, usize, f32) {
    let (ph_n, pw_n) = o.output_size;
    let offset = if o.aligned { 0.5 } else { 0.0 };
    let start_w = roi[0] * o.spatial_scale - offset;
    let start_h = roi[1] * o.spatial_scale - offset;
    let end_w = roi[2] * o.spatial_scale - offset;
    let end_h = roi[3] * o.spatial_scale - offset;
    let mut roi_w = end_w - start_w;
    let mut roi_h = end_h - start_h;
    if !o.aligned {
        roi_w = roi_w.max(1.0);
        roi_h = roi_h.max(1.0);
    }
    let bin_h = roi_h / ph_n as f32;
    let bin_w = roi_w / pw_n as f32;
    let grid_h =
        if o.sampling_ratio > 0 { o.sampling_ratio } else { (roi_h / ph_n as f32).ceil().max(0.0) as usize };
    let grid_w =
        if o.sampling_ratio > 0 { o.sampling_ratio } else { (roi_w / pw_n as f32).ceil().max(0.0) as usize };
    let count = (grid_h * grid_w).max(1) as f32;
    let mut taps = Vec::with_capacity(ph_n * pw_n * grid_h * grid_w);
    for ph in 0..ph_n {
        for pw in 0..pw_n {
            for iy in 0..grid_h {
                let y = start_h + ph as f32 * bin_h + (iy as f32 + 0.5) * bin_h / grid_h as f32;
                for ix in 0..grid_w {
                    let x = start_w + pw as f32 * bin_w + (ix as f32 + 0.5) * bin_w / grid_w as f32;
                    taps.push(tap(y, x, height, width));
                }
            }
        }
    }
    (taps, grid_h * grid_w, count)
}

fn roi_align_one(f: FeatureMap<'_>, roi: &BoxXyxy, o: &RoiAlignOptions, dst: &mut [f32]) {
    let (ph_n, pw_n) = o.output_size;
    let (taps, per_bin, count) = roi_taps(roi, o, f.height, f.width);
    let plane = f.height * f.width;
    for c in 0..f.channels {
        let src = &f.data[c * plane..(c + 1) * plane];
        let out = &mut dst[c * ph_n * pw_n..(c + 1) * ph_n * pw_n];
        for (bin, value) in out.iter_mut().enumerate() {
            let mut acc = 0.0f32;
            for t in &taps[bin * per_bin..(bin + 1) * per_bin] {
                acc += t.w[0] * src[t.pos[0]]
                    + t.w[1] * src[t.pos[1]]
                    + t.w[2] * src[t.pos[2]]
                    + t.w[3] * src[t.pos[3]];
            }
            *value = acc / count;
        }
    }
}

/// As [`roi_align`], for a channel-last map (`data[(y·W + x)·C + c]`): the same values, summed in the same order,
/// with the channel loop innermost (contiguous), which is several times faster for wide maps. The output is
/// `[K, C, PH, PW]`, or `[K, PH, PW, C]` when `channels_last_output`.
pub fn roi_align_hwc(
    features: FeatureMap<'_>,
    rois: &[BoxXyxy],
    options: &RoiAlignOptions,
    channels_last_output: bool,
) -> Vec<f32> {
    let (ph_n, pw_n) = options.output_size;
    let c = features.channels;
    let bins = ph_n * pw_n;
    let per_roi = c * bins;
    let mut out = vec![0.0f32; rois.len() * per_roi];
    out.par_chunks_mut(per_roi.max(1)).zip(rois.par_iter()).for_each(|(dst, roi)| {
        let (taps, per_bin, count) = roi_taps(roi, options, features.height, features.width);
        let mut acc = vec![0.0f32; c];
        for bin in 0..bins {
            acc.fill(0.0);
            for t in &taps[bin * per_bin..(bin + 1) * per_bin] {
                let [p0, p1, p2, p3] = t.pos.map(|p| &features.data[p * c..(p + 1) * c]);
                for (k, a) in acc.iter_mut().enumerate() {
                    *a += t.w[0] * p0[k] + t.w[1] * p1[k] + t.w[2] * p2[k] + t.w[3] * p3[k];
                }
            }
            if channels_last_output {
                for (d, a) in dst[bin * c..(bin + 1) * c].iter_mut().zip(&acc) {
                    *d = a / count;
                }
            } else {
                for (k, a) in acc.iter().enumerate() {
                    dst[k * bins + bin] = a / count;
                }
            }
        }
    });
    out
}

fn tap(y: f32, x: f32, height: usize, width: usize) -> Tap {
    if y < -1.0 || y > height as f32 || x < -1.0 || x > width as f32 {
        return Tap::default();
    }
    let mut y = y.max(0.0);
    let mut x = x.max(0.0);
    let mut y_low = y as usize;
    let mut x_low = x as usize;
    let y_high;
    let x_high;
    if y_low >= height - 1 {
        y_low = height - 1;
        y_high = y_low;
        y = y_low as f32;
    } else {
        y_high = y_low + 1;
    }
    if x_low >= width - 1 {
        x_low = width - 1;
        x_high = x_low;
        x = x_low as f32;
    } else {
        x_high = x_low + 1;
    }
    let ly = y - y_low as f32;
    let lx = x - x_low as f32;
    let (hy, hx) = (1.0 - ly, 1.0 - lx);
    Tap {
        pos: [y_low * width + x_low, y_low * width + x_high, y_high * width + x_low, y_high * width + x_high],
        w: [hy * hx, hy * lx, ly * hx, ly * lx],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 4×5 ramp f(y, x) = 10·y + x: bilinear sampling of a linear function is exact, so every bin's value is
    /// the ramp at the bin's mean sample position.
    fn ramp() -> Vec<f32> {
        (0..20).map(|i| (10 * (i / 5) + i % 5) as f32).collect()
    }

    #[test]
    fn linear_ramp_is_sampled_exactly() {
        let data = ramp();
        let f = FeatureMap { data: &data, channels: 1, height: 4, width: 5 };
        // RoI x 1..3, y 0.5..2.5 at scale 1, 2×2 bins of 1×1, 2 samples per axis at bin offsets 0.25 and 0.75:
        // bin centres x = 1.5, 2.5 and y = 1.0, 2.0.
        let o =
            RoiAlignOptions { output_size: (2, 2), spatial_scale: 1.0, sampling_ratio: 2, aligned: false };
        let out = roi_align(f, &[[1.0, 0.5, 3.0, 2.5]], &o);
        assert_eq!(out, vec![11.5, 12.5, 21.5, 22.5]);
        // aligned shifts everything by -0.5.
        let out = roi_align(f, &[[1.0, 0.5, 3.0, 2.5]], &RoiAlignOptions { aligned: true, ..o });
        assert_eq!(out, vec![6.0, 7.0, 16.0, 17.0]);
    }

    #[test]
    fn small_rois_grow_to_one_pixel_unless_aligned_and_scale_applies() {
        let data = ramp();
        let f = FeatureMap { data: &data, channels: 1, height: 4, width: 5 };
        let o =
            RoiAlignOptions { output_size: (1, 1), spatial_scale: 0.5, sampling_ratio: 1, aligned: false };
        // Image box (2, 2)-(2.4, 2.2) → feature (1, 1)-(1.2, 1.1), widened to 1×1: one sample at (1.5, 1.5).
        let out = roi_align(f, &[[2.0, 2.0, 2.4, 2.2]], &o);
        assert!((out[0] - 16.5).abs() < 1e-5, "{out:?}");
    }

    #[test]
    fn borders_clamp_and_far_samples_are_zero() {
        let data = ramp();
        let f = FeatureMap { data: &data, channels: 1, height: 4, width: 5 };
        let o =
            RoiAlignOptions { output_size: (1, 1), spatial_scale: 1.0, sampling_ratio: 1, aligned: false };
        // One sample at (-0.5, -0.5): inside the -1 margin, clamped to the corner value 0.
        assert_eq!(roi_align(f, &[[-1.0, -1.0, 0.0, 0.0]], &o), vec![0.0]);
        // One sample at (x 4.5, y 3.5): past the last pixel but within the margin, clamped to f(3, 4) = 34.
        assert_eq!(roi_align(f, &[[4.0, 3.0, 5.0, 4.0]], &o), vec![34.0]);
        // Beyond the margin: zero.
        assert_eq!(roi_align(f, &[[6.5, 6.5, 7.5, 7.5]], &o), vec![0.0]);
    }

    #[test]
    fn channel_last_layout_gives_identical_values() {
        let (c, h, w) = (5, 9, 11);
        let chw: Vec<f32> = (0..c * h * w).map(|i| ((i * 7919) % 101) as f32 / 10.0).collect();
        let mut hwc = vec![0.0; chw.len()];
        for ch in 0..c {
            for p in 0..h * w {
                hwc[p * c + ch] = chw[ch * h * w + p];
            }
        }
        let rois = [[0.5, 1.0, 7.5, 6.0], [-2.0, 3.0, 30.0, 17.0], [4.0, 4.0, 4.2, 4.1]];
        for o in [
            RoiAlignOptions { output_size: (7, 7), spatial_scale: 0.5, sampling_ratio: 0, aligned: true },
            RoiAlignOptions { output_size: (3, 2), spatial_scale: 1.0, sampling_ratio: 2, aligned: false },
        ] {
            let a = roi_align(FeatureMap { data: &chw, channels: c, height: h, width: w }, &rois, &o);
            let b =
                roi_align_hwc(FeatureMap { data: &hwc, channels: c, height: h, width: w }, &rois, &o, false);
            assert_eq!(a, b);
            let last =
                roi_align_hwc(FeatureMap { data: &hwc, channels: c, height: h, width: w }, &rois, &o, true);
            let bins = o.output_size.0 * o.output_size.1;
            for (i, v) in last.iter().enumerate() {
                let (r, rest) = (i / (bins * c), i % (bins * c));
                let (bin, ch) = (rest / c, rest % c);
                assert_eq!(*v, a[r * bins * c + ch * bins + bin]);
            }
        }
    }

    #[test]
    fn adaptive_sampling_uses_ceil_of_bin_size() {
        // A constant map pools to the constant whatever the sample count, and a ramp to its centre value.
        let data = ramp();
        let f = FeatureMap { data: &data, channels: 1, height: 4, width: 5 };
        let o =
            RoiAlignOptions { output_size: (1, 1), spatial_scale: 1.0, sampling_ratio: 0, aligned: false };
        // RoI 3 × 2.5 → grid 3 × 3 samples; mean position x = 2.5, y = 1.75.
        let out = roi_align(f, &[[1.0, 0.5, 4.0, 3.0]], &o);
        assert!((out[0] - 20.0).abs() < 1e-5, "{out:?}");
    }
}
