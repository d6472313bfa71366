//! The test-time conventions that differ between torchvision and mmdetection, collected in one place so that a
//! checkpoint gives the answers of the framework it was trained in.

use crate::anchors::AnchorOptions;
use crate::boxes::BoxCoder;
use crate::checkpoint::Layout;
use crate::paste::PasteMode;
use crate::roi_align::RoiAlignOptions;

/// How RoIs are assigned to FPN levels P2–P5.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LevelMapping {
    /// torchvision's `LevelMapper` (FPN paper, eq. 1): `floor(4 + log2(√area / 224) + 1e-6)`, clamped to 2–5.
    Torchvision,
    /// mmdetection's `SingleRoIExtractor.map_roi_levels`: `floor(log2(√area / 56 + 1e-6))`, clamped to 0–3.
    Mmdetection,
}

impl LevelMapping {
    /// The level index (0 = P2) of a box with the given area, among `levels` levels.
    pub fn level(&self, area: f32, levels: usize) -> usize {
        let s = area.sqrt();
        let top = levels.saturating_sub(1) as f32;
        let l = match self {
            LevelMapping::Torchvision => ((4.0 + (s / 224.0).log2() + 1e-6).floor() - 2.0).clamp(0.0, top),
            LevelMapping::Mmdetection => (s / 56.0 + 1e-6).log2().floor().clamp(0.0, top),
        };
        if l.is_nan() { 0 } else { l as usize }
    }
}

/// How the RPN drops tiny proposals.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MinSize {
    /// Keep boxes with both sides ≥ the value (torchvision: 1e-3).
    AtLeast(f32),
    /// Keep boxes with both sides > the value (mmdetection: 0).
    GreaterThan(f32),
}

impl MinSize {
    /// Whether a box of width `w` and height `h` stays.
    pub fn keeps(&self, w: f32, h: f32) -> bool {
        match *self {
            MinSize::AtLeast(m) => w >= m && h >= m,
            MinSize::GreaterThan(m) => w > m && h > m,
        }
    }
}

/// Every convention a detector follows at test time.
#[derive(Debug, Clone, PartialEq)]
pub struct Conventions {
    /// RPN anchors.
    pub anchors: AnchorOptions,
    /// RPN delta decoding.
    pub rpn_coder: BoxCoder,
    /// RPN small-box rule.
    pub rpn_min_size: MinSize,
    /// RoIAlign for the box heads (7 × 7).
    pub box_pool: RoiAlignOptions,
    /// RoIAlign for the mask heads (14 × 14).
    pub mask_pool: RoiAlignOptions,
    /// RoI → level assignment.
    pub levels: LevelMapping,
    /// Delta decoding of each box stage (one for Mask R-CNN, three for the cascade).
    pub stage_coders: Vec<BoxCoder>,
    /// Background is the classifier's first output (torchvision) or its last (mmdetection).
    pub background_first: bool,
    /// Mask paste-back.
    pub paste: PasteMode,
    /// Detections smaller than this (either side) are dropped before NMS (torchvision: 1e-2).
    pub min_detection_size: Option<f32>,
    /// Boxes are scaled back to the original image before the final NMS (mmdetection) or after (torchvision).
    pub rescale_before_nms: bool,
}

/// mmdetection's `cascade_mask_rcnn_r50_fpn` target standard deviations per stage.
pub const CASCADE_STDS: [[f32; 4]; 3] =
    [[0.1, 0.1, 0.2, 0.2], [0.05, 0.05, 0.1, 0.1], [0.033, 0.033, 0.067, 0.067]];

impl Conventions {
    /// The conventions of a layout with `stages` box stages.
    pub fn for_layout(layout: Layout, stages: usize) -> Self {
        let pool = |size, sampling_ratio, aligned| RoiAlignOptions {
            output_size: (size, size),
            spatial_scale: 1.0,
            sampling_ratio,
            aligned,
        };
        match layout {
            Layout::Torchvision => Conventions {
                anchors: AnchorOptions::torchvision(),
                rpn_coder: BoxCoder::Torchvision { weights: [1.0; 4] },
                rpn_min_size: MinSize::AtLeast(1e-3),
                box_pool: pool(7, 2, false),
                mask_pool: pool(14, 2, false),
                levels: LevelMapping::Torchvision,
                stage_coders: (0..stages)
                    .map(|s| {
                        let std = CASCADE_STDS[s.min(2)];
                        BoxCoder::Torchvision { weights: std.map(|v| 1.0 / v) }
                    })
                    .collect(),
                background_first: true,
                paste: PasteMode::Torchvision,
                min_detection_size: Some(1e-2),
                rescale_before_nms: false,
            },
            Layout::Mmdetection => Conventions {
                anchors: AnchorOptions::mmdetection(),
                rpn_coder: BoxCoder::Mmdetection { means: [0.0; 4], stds: [1.0; 4] },
                rpn_min_size: MinSize::GreaterThan(0.0),
                box_pool: pool(7, 0, true),
                mask_pool: pool(14, 0, true),
                levels: LevelMapping::Mmdetection,
                stage_coders: (0..stages)
                    .map(|s| BoxCoder::Mmdetection { means: [0.0; 4], stds: CASCADE_STDS[s.min(2)] })
                    .collect(),
                background_first: false,
                paste: PasteMode::Mmdetection,
                min_detection_size: None,
                rescale_before_nms: true,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_mapping_matches_the_papers_formula() {
        let tv = LevelMapping::Torchvision;
        // 224² is the canonical size → P4 (index 2); half the side → P3; 112·√2… stays P3 below 224.
        assert_eq!(tv.level(224.0 * 224.0, 4), 2);
        assert_eq!(tv.level(112.0 * 112.0, 4), 1);
        assert_eq!(tv.level(223.0 * 223.0, 4), 1);
        assert_eq!(tv.level(10.0, 4), 0);
        assert_eq!(tv.level(1e8, 4), 3);
        let mm = LevelMapping::Mmdetection;
        // √area < 112 → level 0; 112..224 → 1; 224..448 → 2; above → 3.
        assert_eq!(mm.level(111.0 * 111.0, 4), 0);
        assert_eq!(mm.level(112.0 * 112.0, 4), 1);
        assert_eq!(mm.level(300.0 * 300.0, 4), 2);
        assert_eq!(mm.level(500.0 * 500.0, 4), 3);
    }

    #[test]
    fn torchvision_box_weights_are_the_inverse_stds() {
        let c = Conventions::for_layout(Layout::Torchvision, 1);
        assert_eq!(c.stage_coders, vec![BoxCoder::Torchvision { weights: [10.0, 10.0, 5.0, 5.0] }]);
    }
}
