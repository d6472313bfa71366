//! Non-maximum suppression, as torchvision's `nms` and `batched_nms` define it.

use crate::boxes::BoxXyxy;

/// Indices of the boxes kept by greedy NMS, in decreasing score order.
///
/// Boxes are visited by decreasing score (ties by index); a box is dropped when its IoU with a kept box is
/// strictly greater than `iou_threshold`. IoU is computed as torchvision's CPU kernel does: `inter / (area_i +
/// area_j - inter)` with areas `(x2 - x1)·(y2 - y1)`.
pub fn nms(boxes: &[BoxXyxy], scores: &[f32], iou_threshold: f32) -> Vec<usize> {
    let order = by_decreasing_score(scores, 0..boxes.len());
    suppress(boxes, &order, iou_threshold)
}

/// NMS within each class (or level, or image): boxes of different `groups` never suppress each other.
/// Returns the kept indices in decreasing score order.
pub fn batched_nms(boxes: &[BoxXyxy], scores: &[f32], groups: &[usize], iou_threshold: f32) -> Vec<usize> {
    let Some(&max_group) = groups.iter().max() else {
        return Vec::new();
    };
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); max_group + 1];
    for (i, &g) in groups.iter().enumerate() {
        members[g].push(i);
    }
    let mut keep = Vec::new();
    for m in members.into_iter().filter(|m| !m.is_empty()) {
        let order = by_decreasing_score(scores, m.into_iter());
        keep.extend(suppress(boxes, &order, iou_threshold));
    }
    by_decreasing_score(scores, keep.into_iter())
}

/// The given indices sorted by decreasing score, ties by increasing index.
pub fn by_decreasing_score(scores: &[f32], indices: impl Iterator<Item = usize>) -> Vec<usize> {
    let mut order: Vec<usize> = indices.collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    order
}

fn suppress(boxes: &[BoxXyxy], order: &[usize], iou_threshold: f32) -> Vec<usize> {
    let areas: Vec<f32> =
        order.iter().map(|&i| (boxes[i][2] - boxes[i][0]) * (boxes[i][3] - boxes[i][1])).collect();
    let mut suppressed = vec![false; order.len()];
    let mut keep = Vec::new();
    for a in 0..order.len() {
        if suppressed[a] {
            continue;
        }
        let i = order[a];
        keep.push(i);
        let bi = &boxes[i];
        for b in a + 1..order.len() {
            if suppressed[b] {
                continue;
            }
            let bj = &boxes[order[b]];
            let w = (bi[2].min(bj[2]) - bi[0].max(bj[0])).max(0.0);
            let h = (bi[3].min(bj[3]) - bi[1].max(bj[1])).max(0.0);
            let inter = w * h;
            let ovr = inter / (areas[a] + areas[b] - inter);
            if ovr > iou_threshold {
                suppressed[b] = true;
            }
        }
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_suppression() {
        // Box 1 overlaps box 0 with IoU 81/119 = 0.68; box 2 is apart; box 3 overlaps box 1 only.
        let boxes = [
            [0.0, 0.0, 10.0, 10.0],
            [1.0, 1.0, 10.0, 10.0],
            [20.0, 20.0, 30.0, 30.0],
            [5.0, 5.0, 14.0, 14.0],
        ];
        let scores = [0.9, 0.95, 0.5, 0.6];
        // At 0.5: 1 (0.95) keeps, suppresses 0 (IoU 0.81) ; 3 vs 1: inter 25, union 81+81-25=137 → 0.18 kept.
        assert_eq!(nms(&boxes, &scores, 0.5), vec![1, 3, 2]);
        // At 0.9 nothing overlaps enough.
        assert_eq!(nms(&boxes, &scores, 0.9), vec![1, 0, 3, 2]);
        // IoU exactly at the threshold is kept (strictly greater suppresses).
        let squares = [[0.0, 0.0, 2.0, 2.0], [1.0, 0.0, 3.0, 2.0]];
        assert_eq!(nms(&squares, &[1.0, 0.5], 1.0 / 3.0), vec![0, 1]);
        assert_eq!(nms(&squares, &[1.0, 0.5], 0.33), vec![0]);
    }

    #[test]
    fn groups_do_not_suppress_each_other() {
        let boxes = [[0.0, 0.0, 10.0, 10.0], [0.0, 0.0, 10.0, 10.0], [0.0, 0.0, 10.0, 10.0]];
        let scores = [0.2, 0.9, 0.5];
        assert_eq!(batched_nms(&boxes, &scores, &[0, 1, 0], 0.5), vec![1, 2]);
        assert_eq!(batched_nms(&boxes, &scores, &[0, 0, 0], 0.5), vec![1]);
        assert!(batched_nms(&[], &[], &[], 0.5).is_empty());
    }
}
