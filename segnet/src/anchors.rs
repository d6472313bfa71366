//! Anchor boxes per FPN level, in torchvision's and mmdetection's conventions (which differ only in rounding the
//! base anchors and in how the stride of a level is found).

use crate::boxes::BoxXyxy;

/// Anchors of one detector.
#[derive(Debug, Clone, PartialEq)]
pub struct AnchorOptions {
    /// Anchor size (square side, pixels) of each level, finest first: 32, 64, 128, 256, 512 for P2–P6.
    pub sizes: Vec<f32>,
    /// Height / width ratios, the same on every level: 0.5, 1, 2.
    pub aspect_ratios: Vec<f32>,
    /// Round the base anchors to whole pixels (torchvision) or not (mmdetection).
    pub round_base: bool,
    /// Stride of each level; `None` infers it as torchvision does, `padded image size / feature size` (integer
    /// division, per axis).
    pub strides: Option<Vec<usize>>,
}

impl AnchorOptions {
    /// torchvision's `maskrcnn_resnet50_fpn` anchors.
    pub fn torchvision() -> Self {
        AnchorOptions {
            sizes: vec![32.0, 64.0, 128.0, 256.0, 512.0],
            aspect_ratios: vec![0.5, 1.0, 2.0],
            round_base: true,
            strides: None,
        }
    }

    /// mmdetection's RPN anchors (`scales=[8]`, `strides=[4, 8, 16, 32, 64]`, `ratios=[0.5, 1.0, 2.0]`).
    pub fn mmdetection() -> Self {
        AnchorOptions {
            sizes: vec![32.0, 64.0, 128.0, 256.0, 512.0],
            aspect_ratios: vec![0.5, 1.0, 2.0],
            round_base: false,
            strides: Some(vec![4, 8, 16, 32, 64]),
        }
    }

    /// Anchors per location.
    pub fn per_location(&self) -> usize {
        self.aspect_ratios.len()
    }

    /// The base anchors of a level, centred on the origin, in ratio order.
    pub fn base_anchors(&self, level: usize) -> Vec<BoxXyxy> {
        let size = self.sizes[level];
        self.aspect_ratios
            .iter()
            .map(|&r| {
                let h_ratio = r.sqrt();
                let w_ratio = 1.0 / h_ratio;
                let (ws, hs) = (w_ratio * size, h_ratio * size);
                if self.round_base {
                    // torch.round rounds half to even.
                    [-ws / 2.0, -hs / 2.0, ws / 2.0, hs / 2.0].map(f32::round_ties_even)
                } else {
                    [-0.5 * ws, -0.5 * hs, 0.5 * ws, 0.5 * hs]
                }
            })
            .collect()
    }

    /// All anchors of a level on a `feature_h × feature_w` grid of a `padded_h × padded_w` input: row-major over
    /// locations, the base anchors within each location (the order of the heads' flattened outputs).
    pub fn grid(
        &self,
        level: usize,
        feature_h: usize,
        feature_w: usize,
        padded_h: usize,
        padded_w: usize,
    ) -> Vec<BoxXyxy> {
        let (stride_y, stride_x) = match &self.strides {
            Some(s) => (s[level], s[level]),
            None => (padded_h / feature_h.max(1), padded_w / feature_w.max(1)),
        };
        let base = self.base_anchors(level);
        let mut out = Vec::with_capacity(feature_h * feature_w * base.len());
        for y in 0..feature_h {
            let sy = (y * stride_y) as f32;
            for x in 0..feature_w {
                let sx = (x * stride_x) as f32;
                out.extend(base.iter().map(|b| [b[0] + sx, b[1] + sy, b[2] + sx, b[3] + sy]));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn torchvision_base_anchors_are_rounded() {
        // Size 32, ratio 0.5: w = 32·√2 = 45.25, h = 22.63 → halves 22.63, 11.31 → rounded 23, 11.
        let a = AnchorOptions::torchvision().base_anchors(0);
        assert_eq!(a[0], [-23.0, -11.0, 23.0, 11.0]);
        assert_eq!(a[1], [-16.0, -16.0, 16.0, 16.0]);
        assert_eq!(a[2], [-11.0, -23.0, 11.0, 23.0]);
        let m = AnchorOptions::mmdetection().base_anchors(0);
        assert!((m[0][0] + 16.0 * std::f32::consts::SQRT_2).abs() < 1e-5);
    }

    #[test]
    fn grid_order_is_location_major_and_stride_is_inferred() {
        let o = AnchorOptions::torchvision();
        let g = o.grid(1, 2, 3, 16, 24);
        assert_eq!(g.len(), 2 * 3 * 3);
        // stride 8: location (y 1, x 2) is the sixth; its square anchor is centred at (16, 8).
        assert_eq!(g[5 * 3 + 1], [-16.0, -24.0, 48.0, 40.0]);
        // A 352-pixel input has a 6-cell P6 grid: torchvision's stride is 352 / 6 = 58, not 64.
        let g = o.grid(4, 6, 6, 352, 352);
        assert_eq!(g[3][0] - g[0][0], 58.0);
    }
}
