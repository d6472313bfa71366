//! RPN proposal selection, shared by inference and training: per-level top-k by objectness, decoding against the
//! level's anchors, clipping, the small-box rule, NMS per level, the best overall.

use crate::boxes::{self, BoxXyxy};
use crate::conventions::Conventions;
use crate::model::heads::RpnLevelOutput;
use crate::nms::{batched_nms, top_by_score};

/// How many RPN proposals survive, and the NMS between them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProposalLimits {
    /// Kept per level before NMS.
    pub pre_nms_top_n: usize,
    /// Kept after NMS.
    pub post_nms_top_n: usize,
    /// NMS IoU.
    pub nms_threshold: f32,
}

/// Proposals from RPN outputs (any framework's conventions): per-level top-k by objectness, decoding against the
/// level's anchors, clipping to the `resized` image, the small-box rule, NMS per level, the best overall.
/// Anchor grids follow the `padded` input size. Returns boxes with their objectness probabilities.
pub fn select_proposals(
    conventions: &Conventions,
    limits: &ProposalLimits,
    rpn: &[RpnLevelOutput],
    resized: (usize, usize),
    padded: (usize, usize),
) -> Vec<(BoxXyxy, f32)> {
    let (rh, rw) = (resized.0 as f32, resized.1 as f32);
    let mut boxes = Vec::new();
    let mut scores = Vec::new();
    let mut levels = Vec::new();
    for (level, out) in rpn.iter().enumerate() {
        let anchors = conventions.anchors.grid(level, out.height, out.width, padded.0, padded.1);
        for i in top_by_score(&out.objectness, 0..out.objectness.len(), limits.pre_nms_top_n) {
            let b = conventions.rpn_coder.decode(&anchors[i], &out.deltas[i]);
            let b = boxes::clip(&b, rw, rh);
            if !conventions.rpn_min_size.keeps(b[2] - b[0], b[3] - b[1]) {
                continue;
            }
            boxes.push(b);
            scores.push(sigmoid(out.objectness[i]));
            levels.push(level);
        }
    }
    let mut keep = batched_nms(&boxes, &scores, &levels, limits.nms_threshold);
    keep.truncate(limits.post_nms_top_n);
    keep.into_iter().map(|i| (boxes[i], scores[i])).collect()
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}
