//! Bilinear resampling of channel-major images as PyTorch's `interpolate(mode="bilinear", align_corners=False)`
//! computes it, and the detectors' input transform (normalise, resize, pad).

/// Resizes `[C, H, W]` values to `[C, out_h, out_w]`.
///
/// The source coordinate of output pixel `d` is `(d + 0.5)·in/out − 0.5`, clamped at 0; the upper neighbour is
/// clamped at the last pixel: PyTorch's definition, so a mask pasted or an image resized here equals PyTorch's.
pub fn resize_bilinear(
    src: &[f32],
    channels: usize,
    h: usize,
    w: usize,
    out_h: usize,
    out_w: usize,
) -> Vec<f32> {
    let ys = axis_taps(h, out_h);
    let xs = axis_taps(w, out_w);
    let mut out = vec![0.0f32; channels * out_h * out_w];
    for c in 0..channels {
        let plane = &src[c * h * w..(c + 1) * h * w];
        let dst = &mut out[c * out_h * out_w..(c + 1) * out_h * out_w];
        for (oy, ty) in ys.iter().enumerate() {
            let r0 = &plane[ty.0 * w..ty.0 * w + w];
            let r1 = &plane[ty.1 * w..ty.1 * w + w];
            for (ox, tx) in xs.iter().enumerate() {
                dst[oy * out_w + ox] =
                    ty.2 * (tx.2 * r0[tx.0] + tx.3 * r0[tx.1]) + ty.3 * (tx.2 * r1[tx.0] + tx.3 * r1[tx.1]);
            }
        }
    }
    out
}

/// Per output index: (low, high, weight of low, weight of high).
fn axis_taps(input: usize, output: usize) -> Vec<(usize, usize, f32, f32)> {
    let scale = input as f32 / output as f32;
    (0..output)
        .map(|d| {
            let s = (scale * (d as f32 + 0.5) - 0.5).max(0.0);
            let lo = (s as usize).min(input - 1);
            let hi = if lo < input - 1 { lo + 1 } else { lo };
            let l1 = s - lo as f32;
            (lo, hi, 1.0 - l1, l1)
        })
        .collect()
}

/// The detector's input transform: normalisation, resizing so the short side is `min_size` (and the long side at
/// most `max_size`), zero padding to a multiple of `size_divisible`.
#[derive(Debug, Clone, PartialEq)]
pub struct InputTransform {
    /// Short side after resizing (800 in torchvision and mmdetection).
    pub min_size: usize,
    /// Longest side allowed after resizing (1333).
    pub max_size: usize,
    /// Channel means of RGB in [0, 1] (ImageNet: 0.485, 0.456, 0.406).
    pub mean: [f32; 3],
    /// Channel standard deviations (ImageNet: 0.229, 0.224, 0.225).
    pub std: [f32; 3],
    /// Padding multiple (32).
    pub size_divisible: usize,
}

impl Default for InputTransform {
    fn default() -> Self {
        InputTransform {
            min_size: 800,
            max_size: 1333,
            mean: [0.485, 0.456, 0.406],
            std: [0.229, 0.224, 0.225],
            size_divisible: 32,
        }
    }
}

/// A transformed image ready for the backbone.
#[derive(Debug, Clone)]
pub struct NetworkInput {
    /// `[3, padded_h, padded_w]`, normalised, zero outside the resized image.
    pub data: Vec<f32>,
    /// Resized image size (boxes are clipped to it).
    pub resized: (usize, usize),
    /// Padded size (anchor strides follow it).
    pub padded: (usize, usize),
    /// Original size (results are reported in it).
    pub original: (usize, usize),
}

impl InputTransform {
    /// The size an `h × w` image is resized to, as torchvision computes it (scale in f64, size floored).
    pub fn resized_size(&self, h: usize, w: usize) -> (usize, usize) {
        let (short, long) = (h.min(w) as f64, h.max(w) as f64);
        let scale = (self.min_size as f64 / short).min(self.max_size as f64 / long);
        ((h as f64 * scale).floor() as usize, (w as f64 * scale).floor() as usize)
    }

    /// Applies the transform to an RGB image, `[3, h, w]` channel-major in [0, 1].
    pub fn apply(&self, rgb: &[f32], h: usize, w: usize) -> NetworkInput {
        let mut normalised = rgb.to_vec();
        for c in 0..3 {
            for v in &mut normalised[c * h * w..(c + 1) * h * w] {
                *v = (*v - self.mean[c]) / self.std[c];
            }
        }
        let (rh, rw) = self.resized_size(h, w);
        let resized =
            if (rh, rw) == (h, w) { normalised } else { resize_bilinear(&normalised, 3, h, w, rh, rw) };
        let d = self.size_divisible.max(1);
        let (ph, pw) = (rh.div_ceil(d) * d, rw.div_ceil(d) * d);
        let mut data = vec![0.0f32; 3 * ph * pw];
        for c in 0..3 {
            for y in 0..rh {
                data[c * ph * pw + y * pw..c * ph * pw + y * pw + rw]
                    .copy_from_slice(&resized[c * rh * rw + y * rw..c * rh * rw + (y + 1) * rw]);
            }
        }
        NetworkInput { data, resized: (rh, rw), padded: (ph, pw), original: (h, w) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_times_upsampling_matches_hand_values() {
        // [0, 1] → 4 samples at source coordinates 0 (clamped), 0.25, 0.75, 1.25 → clamped upper neighbour.
        let out = resize_bilinear(&[0.0, 1.0], 1, 1, 2, 1, 4);
        assert_eq!(out, vec![0.0, 0.25, 0.75, 1.0]);
        // Downsampling 4 → 2 averages neighbours: source 0.5 and 2.5.
        let out = resize_bilinear(&[0.0, 1.0, 2.0, 3.0], 1, 1, 4, 1, 2);
        assert_eq!(out, vec![0.5, 2.5]);
    }

    #[test]
    fn transform_resizes_short_side_and_pads() {
        let t = InputTransform { min_size: 20, max_size: 1000, ..Default::default() };
        assert_eq!(t.resized_size(10, 15), (20, 30));
        let t2 = InputTransform { min_size: 800, max_size: 1333, ..Default::default() };
        // 480×640: scale 1.6667 → 800×1066.
        assert_eq!(t2.resized_size(480, 640), (800, 1066));
        let rgb = vec![0.485f32; 3 * 10 * 15];
        let input = t.apply(&rgb, 10, 15);
        assert_eq!((input.resized, input.padded), ((20, 30), (32, 32)));
        // The mean colour normalises to 0 in the red channel; padding is 0 too.
        assert!(input.data[..32 * 32].iter().all(|v| v.abs() < 1e-6));
    }
}
