//! COCO-style average precision over instance masks, as pycocotools computes it for one category, all object
//! sizes and up to 100 detections per image: detections matched greedily in score order to the unmatched ground
//! truth of highest IoU at each threshold 0.50:0.05:0.95, precision made monotone and read at 101 recall points.
//! (Crowd regions and the small / medium / large breakdown are not handled here.)

/// IoU thresholds 0.50, 0.55, …, 0.95.
pub const IOU_THRESHOLDS: [f64; 10] = [0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95];
/// Detections kept per image, highest scores first.
pub const MAX_DETECTIONS: usize = 100;

/// One image's detections and ground truth, as IoUs.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageMatches {
    /// Detection scores.
    pub scores: Vec<f64>,
    /// `ious[d][g]`: IoU of detection `d` with ground-truth instance `g`.
    pub ious: Vec<Vec<f64>>,
    /// Ground-truth instances in the image.
    pub ground_truth: usize,
}

/// Average precision at each IoU threshold and their mean.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct AveragePrecision {
    /// Mean over the ten thresholds (AP@[.5:.95]).
    pub ap: f64,
    /// At IoU 0.5.
    pub ap50: f64,
    /// At IoU 0.75.
    pub ap75: f64,
}

/// AP over images; `-1` everywhere when there is no ground truth at all (pycocotools' convention).
pub fn average_precision(images: &[ImageMatches]) -> AveragePrecision {
    let total_gt: usize = images.iter().map(|i| i.ground_truth).sum();
    if total_gt == 0 {
        return AveragePrecision { ap: -1.0, ap50: -1.0, ap75: -1.0 };
    }
    let per: Vec<f64> = IOU_THRESHOLDS.iter().map(|&t| ap_at(images, t, total_gt)).collect();
    AveragePrecision { ap: per.iter().sum::<f64>() / per.len() as f64, ap50: per[0], ap75: per[5] }
}

fn ap_at(images: &[ImageMatches], threshold: f64, total_gt: usize) -> f64 {
    // (score, is true positive) over all images.
    let mut dets: Vec<(f64, bool)> = Vec::new();
    for img in images {
        let mut order: Vec<usize> = (0..img.scores.len()).collect();
        // pycocotools sorts by score descending with a stable merge sort.
        order.sort_by(|&a, &b| img.scores[b].total_cmp(&img.scores[a]));
        order.truncate(MAX_DETECTIONS);
        let mut taken = vec![false; img.ground_truth];
        for &d in &order {
            let mut best: Option<usize> = None;
            let mut best_iou = threshold.min(1.0 - 1e-10);
            for (g, &done) in taken.iter().enumerate() {
                if done {
                    continue;
                }
                let iou = img.ious[d][g];
                if iou >= best_iou {
                    best_iou = iou;
                    best = Some(g);
                }
            }
            if let Some(g) = best {
                taken[g] = true;
            }
            dets.push((img.scores[d], best.is_some()));
        }
    }
    dets.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (mut tp, mut fp) = (0usize, 0usize);
    let mut recall = Vec::with_capacity(dets.len());
    let mut precision = Vec::with_capacity(dets.len());
    for &(_, hit) in &dets {
        if hit {
            tp += 1
        } else {
            fp += 1
        }
        recall.push(tp as f64 / total_gt as f64);
        precision.push(tp as f64 / (tp + fp) as f64);
    }
    // Monotone precision envelope, read at recall 0, 0.01, …, 1.
    for i in (0..precision.len().saturating_sub(1)).rev() {
        precision[i] = precision[i].max(precision[i + 1]);
    }
    let mut sum = 0.0;
    for k in 0..=100 {
        let r = k as f64 / 100.0;
        let i = recall.partition_point(|&x| x < r);
        if i < precision.len() {
            sum += precision[i];
        }
    }
    sum / 101.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perfect_detections_give_one_and_misses_lower_it() {
        let perfect = ImageMatches {
            scores: vec![0.9, 0.8],
            ious: vec![vec![1.0, 0.0], vec![0.0, 1.0]],
            ground_truth: 2,
        };
        assert_eq!(average_precision(&[perfect]), AveragePrecision { ap: 1.0, ap50: 1.0, ap75: 1.0 });
        // One of two found, at IoU 0.58: AP50 counts it (recall ½ at precision 1 → 51 of 101 points), AP75 not.
        let half = ImageMatches { scores: vec![0.9], ious: vec![vec![0.58, 0.0]], ground_truth: 2 };
        let ap = average_precision(&[half]);
        assert!((ap.ap50 - 51.0 / 101.0).abs() < 1e-12 && ap.ap75 == 0.0, "{ap:?}");
        // Thresholds 0.50 and 0.55 count it: AP = 2 × 51/101 / 10.
        assert!((ap.ap - 2.0 * 51.0 / 101.0 / 10.0).abs() < 1e-12);
    }

    #[test]
    fn a_confident_false_positive_costs_precision() {
        // The false positive outranks the hit: precision ½ at recall 1.
        let img = ImageMatches { scores: vec![0.9, 0.5], ious: vec![vec![0.0], vec![0.9]], ground_truth: 1 };
        let ap = average_precision(&[img]);
        assert!((ap.ap50 - 0.5).abs() < 1e-12, "{ap:?}");
        assert_eq!(average_precision(&[]).ap, -1.0);
    }
}
