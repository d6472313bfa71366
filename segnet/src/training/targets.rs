//! Target assignment: torchvision's `Matcher` (IoU thresholds, low-quality matches), its
//! `BalancedPositiveNegativeSampler`, and `project_masks_on_boxes` (RoIAlign of the ground-truth mask).

use crate::boxes::{BoxXyxy, iou};
use crate::roi_align::{FeatureMap, RoiAlignOptions, roi_align};
use heapscan_pointcloud::Mask;
use rand::Rng;
use rand::seq::SliceRandom;

/// What a predicted box (anchor or proposal) is assigned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Assignment {
    /// Matched to ground-truth box `i`: a positive.
    Object(usize),
    /// Below the low threshold: a negative.
    Background,
    /// Between the thresholds: neither (not sampled).
    Ignore,
}

/// IoU thresholds of a matcher.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatcherOptions {
    /// At or above: positive (RPN 0.7; box heads 0.5, 0.6, 0.7 for the cascade stages).
    pub high: f32,
    /// Below: negative (RPN 0.3; box heads = `high`).
    pub low: f32,
    /// Also keep, for each ground truth, the predictions of highest IoU with it even below `high` (RPN: true).
    pub allow_low_quality: bool,
}

impl MatcherOptions {
    /// torchvision's RPN matcher.
    pub fn rpn() -> Self {
        MatcherOptions { high: 0.7, low: 0.3, allow_low_quality: true }
    }

    /// A box-head matcher at one IoU (0.5 in Mask R-CNN; 0.5, 0.6, 0.7 in the cascade).
    pub fn heads(threshold: f32) -> Self {
        MatcherOptions { high: threshold, low: threshold, allow_low_quality: false }
    }
}

/// Assigns each prediction to its ground truth of highest IoU, as torchvision's `Matcher`.
pub fn match_boxes(gt: &[BoxXyxy], predictions: &[BoxXyxy], o: &MatcherOptions) -> Vec<Assignment> {
    if gt.is_empty() {
        return vec![Assignment::Background; predictions.len()];
    }
    // iou[g][p]
    let ious: Vec<Vec<f32>> = gt.iter().map(|g| predictions.iter().map(|p| iou(g, p)).collect()).collect();
    let mut out = Vec::with_capacity(predictions.len());
    let mut best_gt = Vec::with_capacity(predictions.len());
    for p in 0..predictions.len() {
        // The first ground truth of highest IoU (torch.max returns the first maximum).
        let (mut g_best, mut v_best) = (0, ious[0][p]);
        for (g, row) in ious.iter().enumerate().skip(1) {
            if row[p] > v_best {
                (g_best, v_best) = (g, row[p]);
            }
        }
        best_gt.push(g_best);
        out.push(if v_best < o.low {
            Assignment::Background
        } else if v_best < o.high {
            Assignment::Ignore
        } else {
            Assignment::Object(g_best)
        });
    }
    if o.allow_low_quality {
        for row in &ious {
            let top = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            for (p, &v) in row.iter().enumerate() {
                if v == top {
                    out[p] = Assignment::Object(best_gt[p]);
                }
            }
        }
    }
    out
}

/// Indices of the sampled positives and negatives: at most `batch · positive_fraction` positives, the rest of the
/// batch negatives, each drawn without replacement (torchvision's `BalancedPositiveNegativeSampler`).
pub fn sample_balanced<R: Rng>(
    assignments: &[Assignment],
    batch: usize,
    positive_fraction: f64,
    rng: &mut R,
) -> (Vec<usize>, Vec<usize>) {
    let mut pos: Vec<usize> = assignments
        .iter()
        .enumerate()
        .filter(|(_, a)| matches!(a, Assignment::Object(_)))
        .map(|(i, _)| i)
        .collect();
    let mut neg: Vec<usize> = assignments
        .iter()
        .enumerate()
        .filter(|(_, a)| **a == Assignment::Background)
        .map(|(i, _)| i)
        .collect();
    let num_pos = ((batch as f64 * positive_fraction) as usize).min(pos.len());
    let num_neg = (batch - num_pos).min(neg.len());
    pos.shuffle(rng);
    neg.shuffle(rng);
    pos.truncate(num_pos);
    neg.truncate(num_neg);
    pos.sort_unstable();
    neg.sort_unstable();
    (pos, neg)
}

/// The `size × size` mask target of a proposal: RoIAlign of the ground-truth mask (0/1) over the proposal's box,
/// as mmdetection's `BitmapMasks.crop_and_resize` (scale 1, adaptive sampling, aligned: cell `i` holds the mask
/// around `x1 + (i + ½)·w/size` with pixel `u` covering `[u, u + 1)`).
///
/// The alignment is the one the exported model's mask paste (mmdetection's, [`crate::paste::PasteMode`]) inverts.
/// torchvision's `project_masks_on_boxes` samples without it, half a pixel right of and below the box; targets
/// made that way come back shifted by half a pixel up and left, which costs small items most (on the `rgbd`
/// fixtures, mask AP 0.660 against 0.681 with the paste shifted back — BENCHMARKS.md).
pub fn mask_target(gt: &Mask, roi: &BoxXyxy, size: usize) -> Vec<f32> {
    let (w, h) = (gt.width() as usize, gt.height() as usize);
    let data: Vec<f32> =
        (0..w * h).map(|i| f32::from(u8::from(gt.get((i % w) as u32, (i / w) as u32)))).collect();
    let o =
        RoiAlignOptions { output_size: (size, size), spatial_scale: 1.0, sampling_ratio: 0, aligned: true };
    roi_align(FeatureMap { data: &data, channels: 1, height: h, width: w }, &[*roi], &o)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn matcher_thresholds_and_low_quality_matches() {
        let gt = [[0.0, 0.0, 10.0, 10.0], [20.0, 20.0, 30.0, 30.0]];
        let preds = [
            [0.0, 0.0, 10.0, 10.0],   // IoU 1 with gt 0
            [0.0, 0.0, 10.0, 6.0],    // IoU 0.6 with gt 0: ignored by the RPN matcher
            [50.0, 50.0, 60.0, 60.0], // nothing: background
            [20.0, 20.0, 30.0, 25.0], // IoU 0.5 with gt 1, its best: a low-quality match
        ];
        let m = match_boxes(&gt, &preds, &MatcherOptions::rpn());
        assert_eq!(
            m,
            vec![Assignment::Object(0), Assignment::Ignore, Assignment::Background, Assignment::Object(1)]
        );
        let strict = MatcherOptions { allow_low_quality: false, ..MatcherOptions::rpn() };
        assert_eq!(match_boxes(&gt, &preds, &strict)[3], Assignment::Ignore);
        // Heads at 0.5: ≥ 0.5 positive, below negative.
        let heads = match_boxes(&gt, &preds, &MatcherOptions::heads(0.5));
        assert_eq!(
            heads,
            vec![Assignment::Object(0), Assignment::Object(0), Assignment::Background, Assignment::Object(1)]
        );
        assert_eq!(match_boxes(&[], &preds, &MatcherOptions::rpn()), vec![Assignment::Background; 4]);
    }

    #[test]
    fn sampler_caps_positives_and_fills_with_negatives() {
        let mut a = vec![Assignment::Background; 100];
        for (i, v) in a.iter_mut().enumerate().take(10) {
            *v = Assignment::Object(i % 2);
        }
        a[50] = Assignment::Ignore;
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let (pos, neg) = sample_balanced(&a, 16, 0.25, &mut rng);
        assert_eq!((pos.len(), neg.len()), (4, 12));
        assert!(pos.iter().all(|&i| i < 10) && neg.iter().all(|&i| i >= 10 && i != 50));
        // Few positives: the rest of the batch is negatives.
        let (pos, neg) = sample_balanced(&a, 64, 0.5, &mut rng);
        assert_eq!((pos.len(), neg.len()), (10, 54));
    }

    /// A `width × height` mask with the pixels of columns `us` and rows `vs` set.
    fn rectangle(width: u32, height: u32, us: std::ops::Range<u32>, vs: std::ops::Range<u32>) -> Mask {
        let mut m = Mask::new(width, height);
        for v in vs {
            for u in us.clone() {
                m.set(u, v, true);
            }
        }
        m
    }

    #[test]
    fn mask_target_of_a_half_covered_box() {
        // The left half of a 20 × 20 box is object: the 28 × 28 target is 1 on the left, 0 on the right.
        let m = rectangle(40, 40, 10..20, 10..30);
        let t = mask_target(&m, &[10.0, 10.0, 30.0, 30.0], 28);
        assert_eq!(t.len(), 28 * 28);
        assert!(t[14 * 28 + 3] > 0.99 && t[14 * 28 + 24] < 0.01, "{} {}", t[14 * 28 + 3], t[14 * 28 + 24]);
        let mean: f32 = t.iter().sum::<f32>() / t.len() as f32;
        assert!((mean - 0.5).abs() < 0.05, "{mean}");
    }

    #[test]
    fn a_mask_target_pasted_back_over_its_box_is_the_mask() {
        // A 9 × 6 item at (12, 7): its box in COCO's convention is [12, 7, 21, 13]. The target over that box,
        // pasted back the way the exported detector pastes its predictions, must give the same pixels (a
        // half-pixel shift changes the edge pixels).
        let gt = rectangle(40, 30, 12..21, 7..13);
        let bbox = [12.0, 7.0, 21.0, 13.0];
        let t = mask_target(&gt, &bbox, 28);
        let pasted = crate::paste::paste_mask(&t, 28, &bbox, 40, 30, crate::paste::PasteMode::Mmdetection)
            .binarise(0.5, 40, 30);
        assert_eq!(pasted, gt);
        // The target itself is symmetric about the box's centre, as the item is.
        for r in 0..28 {
            for c in 0..28 {
                assert!((t[r * 28 + c] - t[(27 - r) * 28 + (27 - c)]).abs() < 1e-5, "cell {r} {c}");
            }
        }
    }
}
