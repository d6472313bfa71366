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
    let g = roi_grid(roi, o);
    let mut taps = Vec::with_capacity(ph_n * pw_n * g.grid_h * g.grid_w);
    for ph in 0..ph_n {
        for pw in 0..pw_n {
            for iy in 0..g.grid_h {
                let y = sample_at(g.start_h, g.bin_h, g.grid_h, ph, iy);
                for ix in 0..g.grid_w {
                    let x = sample_at(g.start_w, g.bin_w, g.grid_w, pw, ix);
                    taps.push(tap(y, x, height, width));
                }
            }
        }
    }
    (taps, g.grid_h * g.grid_w, g.count)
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

/// As [`roi_align`], for a channel-last map (`data[(y·W + x)·C + c]`), with the channel loop innermost
/// (contiguous). The output is `[K, C, PH, PW]`, or `[K, PH, PW, C]` when `channels_last_output`.
///
/// The bilinear weight of a sample is the product of a row weight and a column weight, and whether a sample
/// counts at all is decided per axis too, so each bin is summed as `Σ_rows Σ_columns w_row · w_col · f`: the
/// rows and columns a bin's samples touch are listed once with their summed weights (a bin of 3 × 3 samples
/// touches about 4 × 4 pixels instead of 9 samples × 4 taps). The values are those of [`roi_align`] up to
/// rounding.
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
        let g = roi_grid(roi, options);
        let rows = axis_weights(g.start_h, g.bin_h, g.grid_h, ph_n, features.height);
        let cols = axis_weights(g.start_w, g.bin_w, g.grid_w, pw_n, features.width);
        let mut acc = vec![0.0f32; c];
        for (ph, row_taps) in rows.iter().enumerate() {
            for (pw, col_taps) in cols.iter().enumerate() {
                acc.fill(0.0);
                for &(y, wy) in row_taps {
                    for &(x, wx) in col_taps {
                        let w = wy * wx;
                        let p = (y * features.width + x) * c;
                        for (a, v) in acc.iter_mut().zip(&features.data[p..p + c]) {
                            *a += w * v;
                        }
                    }
                }
                let bin = ph * pw_n + pw;
                if channels_last_output {
                    for (d, a) in dst[bin * c..(bin + 1) * c].iter_mut().zip(&acc) {
                        *d = a / g.count;
                    }
                } else {
                    for (k, a) in acc.iter().enumerate() {
                        dst[k * bins + bin] = a / g.count;
                    }
                }
            }
        }
    });
    out
}

/// Where a RoI's bins and samples lie on the feature map.
struct RoiGrid {
    start_h: f32,
    start_w: f32,
    bin_h: f32,
    bin_w: f32,
    grid_h: usize,
    grid_w: usize,
    /// The divisor of each bin's sum: samples per bin (at least 1).
    count: f32,
}

fn roi_grid(roi: &BoxXyxy, o: &RoiAlignOptions) -> RoiGrid {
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
    RoiGrid { start_h, start_w, bin_h, bin_w, grid_h, grid_w, count }
}

/// The sample coordinate of sample `i` of `grid` in bin `bin` along one axis.
fn sample_at(start: f32, bin_size: f32, grid: usize, bin: usize, i: usize) -> f32 {
    start + bin as f32 * bin_size + (i as f32 + 0.5) * bin_size / grid as f32
}

/// One sample's two neighbours along an axis of `size` pixels and their weights, clamped at the edges as
/// torchvision's kernel clamps them; `None` when the sample lies more than a pixel outside (it then contributes
/// nothing). A sample's four taps ([`tap`]) are the products of its two axes'.
fn axis_tap(t: f32, size: usize) -> Option<[(usize, f32); 2]> {
    if t < -1.0 || t > size as f32 {
        return None;
    }
    let t = t.max(0.0);
    let low = t as usize;
    if low >= size - 1 {
        return Some([(size - 1, 1.0), (size - 1, 0.0)]);
    }
    let l = t - low as f32;
    Some([(low, 1.0 - l), (low + 1, l)])
}

/// For each of `bins` bins along an axis, the pixels its samples touch with their summed bilinear weights.
fn axis_weights(start: f32, bin_size: f32, grid: usize, bins: usize, size: usize) -> Vec<Vec<(usize, f32)>> {
    (0..bins)
        .map(|b| {
            let mut taps: Vec<(usize, f32)> = Vec::with_capacity(grid + 1);
            for i in 0..grid {
                for (p, w) in axis_tap(sample_at(start, bin_size, grid, b, i), size).into_iter().flatten() {
                    match taps.iter_mut().find(|t| t.0 == p) {
                        Some(t) => t.1 += w,
                        None => taps.push((p, w)),
                    }
                }
            }
            taps
        })
        .collect()
}

fn tap(y: f32, x: f32, height: usize, width: usize) -> Tap {
    match (axis_tap(y, height), axis_tap(x, width)) {
        (Some([(y_low, hy), (y_high, ly)]), Some([(x_low, hx), (x_high, lx)])) => Tap {
            pos: [
                y_low * width + x_low,
                y_low * width + x_high,
                y_high * width + x_low,
                y_high * width + x_high,
            ],
            w: [hy * hx, hy * lx, ly * hx, ly * lx],
        },
        _ => Tap::default(),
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
    fn channel_last_layout_gives_the_same_values() {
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
            assert_eq!(a.len(), b.len());
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() <= ROUNDING * x.abs().max(1.0), "{x} {y}");
            }
            let last =
                roi_align_hwc(FeatureMap { data: &hwc, channels: c, height: h, width: w }, &rois, &o, true);
            let bins = o.output_size.0 * o.output_size.1;
            for (i, v) in last.iter().enumerate() {
                let (r, rest) = (i / (bins * c), i % (bins * c));
                let (bin, ch) = (rest / c, rest % c);
                assert_eq!(*v, b[r * bins * c + ch * bins + bin]);
            }
        }
    }

    /// Relative difference allowed between two summation orders of the same samples (f32).
    const ROUNDING: f32 = 1e-5;

    #[test]
    fn separable_sums_match_the_sample_by_sample_kernel_on_large_and_clipped_rois() {
        // Seeded values on a 64-channel map like P2's; RoIs from sub-pixel to larger than the map, partly and
        // wholly outside it, pooled as the box (7 × 7) and mask (14 × 14) heads pool, adaptive and fixed.
        let (c, h, w) = (64, 23, 31);
        let mut state = 0x2545_f491_u32;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state % 2001) as f32 / 1000.0 - 1.0
        };
        let chw: Vec<f32> = (0..c * h * w).map(|_| next()).collect();
        let mut hwc = vec![0.0; chw.len()];
        for ch in 0..c {
            for p in 0..h * w {
                hwc[p * c + ch] = chw[ch * h * w + p];
            }
        }
        let mut rois =
            vec![[-40.0, -30.0, 150.0, 120.0], [100.0, 70.0, 160.0, 130.0], [200.0, 10.0, 240.0, 30.0]];
        for _ in 0..40 {
            let (x, y) = (next() * 70.0 + 60.0, next() * 50.0 + 45.0);
            let (bw, bh) = ((next() + 1.05) * 40.0, (next() + 1.05) * 30.0);
            rois.push([x, y, x + bw, y + bh]);
        }
        for o in [
            RoiAlignOptions { output_size: (7, 7), spatial_scale: 0.25, sampling_ratio: 0, aligned: true },
            RoiAlignOptions { output_size: (14, 14), spatial_scale: 0.25, sampling_ratio: 0, aligned: true },
            RoiAlignOptions { output_size: (7, 7), spatial_scale: 0.25, sampling_ratio: 2, aligned: false },
        ] {
            let a = roi_align(FeatureMap { data: &chw, channels: c, height: h, width: w }, &rois, &o);
            let b =
                roi_align_hwc(FeatureMap { data: &hwc, channels: c, height: h, width: w }, &rois, &o, false);
            let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
            assert!(worst <= ROUNDING, "{o:?}: worst difference {worst}");
            // Not all zero: the RoIs overlap the map.
            assert!(a.iter().filter(|v| v.abs() > 0.01).count() > a.len() / 2);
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
