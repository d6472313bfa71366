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
    top_by_score(scores, indices, usize::MAX)
}

/// The first `k` of [`by_decreasing_score`]'s order, found without sorting the rest.
pub fn top_by_score(scores: &[f32], indices: impl Iterator<Item = usize>, k: usize) -> Vec<usize> {
    let cmp = |a: &usize, b: &usize| scores[*b].total_cmp(&scores[*a]).then(a.cmp(b));
    let mut order: Vec<usize> = indices.collect();
    if k < order.len() {
        // The order is total (ties by index), so the k first are the same set as a full sort's.
        order.select_nth_unstable_by(k, cmp);
        order.truncate(k);
    }
    order.sort_unstable_by(cmp);
    order
}

fn suppress(boxes: &[BoxXyxy], order: &[usize], iou_threshold: f32) -> Vec<usize> {
    // Coordinates in visiting order, one array each, so that the inner loop runs over contiguous values without
    // branches (the compiler vectorises it); a suppressed box is still compared but never kept.
    let coordinate = |k: usize| -> Vec<f32> { order.iter().map(|&i| boxes[i][k]).collect() };
    let (x1, y1, x2, y2) = (coordinate(0), coordinate(1), coordinate(2), coordinate(3));
    let areas: Vec<f32> = (0..order.len()).map(|a| (x2[a] - x1[a]) * (y2[a] - y1[a])).collect();
    let mut suppressed = vec![false; order.len()];
    let mut keep = Vec::new();
    for a in 0..order.len() {
        if suppressed[a] {
            continue;
        }
        keep.push(order[a]);
        let (ax1, ay1, ax2, ay2, area) = (x1[a], y1[a], x2[a], y2[a], areas[a]);
        let rest = a + 1..order.len();
        for ((((s, &bx1), &by1), (&bx2, &by2)), &barea) in suppressed[rest.clone()]
            .iter_mut()
            .zip(&x1[rest.clone()])
            .zip(&y1[rest.clone()])
            .zip(x2[rest.clone()].iter().zip(&y2[rest.clone()]))
            .zip(&areas[rest])
        {
            let w = (ax2.min(bx2) - ax1.max(bx1)).max(0.0);
            let h = (ay2.min(by2) - ay1.max(by1)).max(0.0);
            let inter = w * h;
            *s |= inter / (area + barea - inter) > iou_threshold;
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
    fn top_k_is_the_head_of_the_full_order_ties_included() {
        // Scores with many ties: the first k by score and then by index, whatever k.
        let scores: Vec<f32> = (0..200).map(|i| ((i * 37) % 11) as f32 * 0.1).collect();
        let full = by_decreasing_score(&scores, 0..scores.len());
        let mut sorted: Vec<usize> = (0..scores.len()).collect();
        sorted.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
        assert_eq!(full, sorted);
        for k in [0, 1, 7, 18, 19, 100, 199, 200, 500] {
            assert_eq!(top_by_score(&scores, 0..scores.len(), k), sorted[..k.min(200)], "k = {k}");
        }
    }

    #[test]
    fn suppression_equals_the_pairwise_definition_on_random_boxes() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let boxes: Vec<BoxXyxy> = (0..300)
            .map(|_| {
                let (x, y) = (rng.random_range(0.0..100.0f32), rng.random_range(0.0..100.0f32));
                [x, y, x + rng.random_range(1.0..30.0f32), y + rng.random_range(1.0..30.0f32)]
            })
            .collect();
        let scores: Vec<f32> = (0..300).map(|_| rng.random_range(0.0..1.0f32)).collect();
        let keep = nms(&boxes, &scores, 0.4);
        // Greedy NMS by its definition: a box is kept when no kept box of higher score overlaps it by more than
        // the threshold.
        let area = |b: &BoxXyxy| (b[2] - b[0]) * (b[3] - b[1]);
        let iou = |a: &BoxXyxy, b: &BoxXyxy| {
            let inter =
                (a[2].min(b[2]) - a[0].max(b[0])).max(0.0) * (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
            inter / (area(a) + area(b) - inter)
        };
        let mut want: Vec<usize> = Vec::new();
        for i in by_decreasing_score(&scores, 0..300) {
            if want.iter().all(|&k| iou(&boxes[k], &boxes[i]) <= 0.4) {
                want.push(i);
            }
        }
        assert_eq!(keep, want);
        assert!(keep.len() > 50 && keep.len() < 290, "{}", keep.len());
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
