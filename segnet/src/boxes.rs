//! Axis-aligned boxes `[x1, y1, x2, y2]` in pixels (continuous coordinates, width `x2 - x1`, no `+1`), the
//! delta encoding of box regression, clipping and IoU.

/// A box as `[x1, y1, x2, y2]`.
pub type BoxXyxy = [f32; 4];

/// Area of a box (0 for an inverted box).
pub fn area(b: &BoxXyxy) -> f32 {
    (b[2] - b[0]).max(0.0) * (b[3] - b[1]).max(0.0)
}

/// Intersection over union as torchvision's `box_iou` computes it (areas without clamping).
pub fn iou(a: &BoxXyxy, b: &BoxXyxy) -> f32 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    let union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// Clamps a box into an image of `width × height` pixels (x in `[0, width]`, y in `[0, height]`).
pub fn clip(b: &BoxXyxy, width: f32, height: f32) -> BoxXyxy {
    [b[0].clamp(0.0, width), b[1].clamp(0.0, height), b[2].clamp(0.0, width), b[3].clamp(0.0, height)]
}

/// Scales x by `sx` and y by `sy`.
pub fn scale(b: &BoxXyxy, sx: f32, sy: f32) -> BoxXyxy {
    [b[0] * sx, b[1] * sy, b[2] * sx, b[3] * sy]
}

/// How regression deltas `(dx, dy, dw, dh)` turn an anchor or proposal into a box.
///
/// Both conventions decode `x = cx + dx·w`, `w' = w·exp(dw)`; they differ in how the deltas are scaled and clamped,
/// and in floating-point order, which matters for bit-level agreement with the framework a checkpoint came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BoxCoder {
    /// torchvision's `BoxCoder`: deltas divided by `weights`, `dw`/`dh` clamped from above at `log(1000/16)`.
    Torchvision {
        /// `(wx, wy, ww, wh)`: `(1, 1, 1, 1)` for the RPN, `(10, 10, 5, 5)` for the box head.
        weights: [f32; 4],
    },
    /// mmdetection's `DeltaXYWHBBoxCoder` (v2): deltas times `stds` plus `means`, `dw`/`dh` clamped to
    /// `±|log(16/1000)|`.
    Mmdetection {
        /// Target means, zero in every released config.
        means: [f32; 4],
        /// Target standard deviations, e.g. `(0.1, 0.1, 0.2, 0.2)` for the first cascade stage.
        stds: [f32; 4],
    },
}

/// `log(1000 / 16)`: the largest `dw`, `dh` either convention lets through.
pub const DELTA_CLAMP: f32 = 4.135_166_6;

impl BoxCoder {
    /// Decodes one box from a reference box and its deltas.
    pub fn decode(&self, reference: &BoxXyxy, delta: &[f32; 4]) -> BoxXyxy {
        match *self {
            BoxCoder::Torchvision { weights } => {
                let w = reference[2] - reference[0];
                let h = reference[3] - reference[1];
                let cx = reference[0] + 0.5 * w;
                let cy = reference[1] + 0.5 * h;
                let dx = delta[0] / weights[0];
                let dy = delta[1] / weights[1];
                let dw = (delta[2] / weights[2]).min(DELTA_CLAMP);
                let dh = (delta[3] / weights[3]).min(DELTA_CLAMP);
                let pcx = dx * w + cx;
                let pcy = dy * h + cy;
                let pw = dw.exp() * w;
                let ph = dh.exp() * h;
                let hw = 0.5 * pw;
                let hh = 0.5 * ph;
                [pcx - hw, pcy - hh, pcx + hw, pcy + hh]
            }
            BoxCoder::Mmdetection { means, stds } => {
                let dx = delta[0] * stds[0] + means[0];
                let dy = delta[1] * stds[1] + means[1];
                let dw = (delta[2] * stds[2] + means[2]).clamp(-DELTA_CLAMP, DELTA_CLAMP);
                let dh = (delta[3] * stds[3] + means[3]).clamp(-DELTA_CLAMP, DELTA_CLAMP);
                let px = (reference[0] + reference[2]) * 0.5;
                let py = (reference[1] + reference[3]) * 0.5;
                let pw = reference[2] - reference[0];
                let ph = reference[3] - reference[1];
                let gw = pw * dw.exp();
                let gh = ph * dh.exp();
                let gx = px + pw * dx;
                let gy = py + ph * dy;
                [gx - gw * 0.5, gy - gh * 0.5, gx + gw * 0.5, gy + gh * 0.5]
            }
        }
    }

    /// Encodes the deltas that take `reference` to `target` (the inverse of [`BoxCoder::decode`] where no clamp acts).
    pub fn encode(&self, reference: &BoxXyxy, target: &BoxXyxy) -> [f32; 4] {
        let (pw, ph) = (reference[2] - reference[0], reference[3] - reference[1]);
        let (px, py) = (reference[0] + 0.5 * pw, reference[1] + 0.5 * ph);
        let (gw, gh) = (target[2] - target[0], target[3] - target[1]);
        let (gx, gy) = (target[0] + 0.5 * gw, target[1] + 0.5 * gh);
        let raw = [(gx - px) / pw, (gy - py) / ph, (gw / pw).ln(), (gh / ph).ln()];
        match *self {
            BoxCoder::Torchvision { weights } => std::array::from_fn(|k| raw[k] * weights[k]),
            BoxCoder::Mmdetection { means, stds } => std::array::from_fn(|k| (raw[k] - means[k]) / stds[k]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_of_hand_computed_boxes() {
        // Two 2×2 squares overlapping in a 1×2 strip: 2 / (4 + 4 - 2).
        assert!((iou(&[0.0, 0.0, 2.0, 2.0], &[1.0, 0.0, 3.0, 2.0]) - 1.0 / 3.0).abs() < 1e-7);
        assert_eq!(iou(&[0.0, 0.0, 1.0, 1.0], &[2.0, 2.0, 3.0, 3.0]), 0.0);
        assert_eq!(iou(&[0.0, 0.0, 1.0, 1.0], &[0.0, 0.0, 1.0, 1.0]), 1.0);
    }

    #[test]
    fn decode_inverts_encode_in_both_conventions() {
        let reference = [10.0, 20.0, 50.0, 40.0];
        let target = [12.0, 18.0, 61.0, 47.0];
        for coder in [
            BoxCoder::Torchvision { weights: [10.0, 10.0, 5.0, 5.0] },
            BoxCoder::Mmdetection { means: [0.0; 4], stds: [0.1, 0.1, 0.2, 0.2] },
        ] {
            let d = coder.encode(&reference, &target);
            let back = coder.decode(&reference, &d);
            for k in 0..4 {
                assert!((back[k] - target[k]).abs() < 1e-4, "{coder:?}: {back:?}");
            }
        }
        // Zero deltas give the reference back; dx = 1 (unscaled) moves the box by its width.
        let coder = BoxCoder::Torchvision { weights: [1.0; 4] };
        assert_eq!(coder.decode(&reference, &[0.0; 4]), reference);
        assert_eq!(coder.decode(&reference, &[1.0, 0.0, 0.0, 0.0]), [50.0, 20.0, 90.0, 40.0]);
    }

    #[test]
    fn huge_size_deltas_are_clamped() {
        let r = [0.0, 0.0, 1.0, 1.0];
        let tv = BoxCoder::Torchvision { weights: [1.0; 4] }.decode(&r, &[0.0, 0.0, 100.0, -100.0]);
        assert!((tv[2] - tv[0] - 1000.0 / 16.0).abs() < 1e-3);
        // torchvision clamps only from above: a huge negative dh shrinks the box to nothing.
        assert!(tv[3] - tv[1] < 1e-6);
        let mm =
            BoxCoder::Mmdetection { means: [0.0; 4], stds: [1.0; 4] }.decode(&r, &[0.0, 0.0, 100.0, -100.0]);
        assert!((mm[3] - mm[1] - 16.0 / 1000.0).abs() < 1e-5);
    }
}
