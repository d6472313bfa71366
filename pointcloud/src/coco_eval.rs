//! COCO detection evaluation as pycocotools' `COCOeval` computes it, for masks (`segm`) and boxes (`bbox`): per
//! image and category, detections sorted by score (stable) and cut at 100; greedy matching at each IoU threshold
//! 0.50:0.05:0.95 to the unmatched ground truth of highest IoU, crowd regions matched any number of times with IoU
//! = intersection / detection area, and ground truth outside the area range (or crowd) ignored together with the
//! detections matched to it; precision made monotone and read at 101 recall points; the twelve summary numbers
//! (AP, AP50, AP75, AP small/medium/large, AR at 1/10/100 detections, AR small/medium/large).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::coco::CocoDataset;
pub use crate::coco::{CocoResult, read_results};
use crate::error::{Error, Result};
use crate::mask::Mask;

/// IoU thresholds 0.50, 0.55, …, 0.95, bit for bit as pycocotools' `np.linspace(.5, .95, 10)` gives them (its
/// ninth is 0.8999999999999999, which decides detections whose IoU is exactly 0.9).
#[allow(clippy::excessive_precision)]
pub const IOU_THRESHOLDS: [f64; 10] = [0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.8999999999999999, 0.95];
/// Detections kept per image, highest scores first (the largest of pycocotools' `maxDets`).
pub const MAX_DETECTIONS: usize = 100;
/// pycocotools' `maxDets`.
pub const MAX_DETS: [usize; 3] = [1, 10, 100];
/// pycocotools' area ranges in pixels: all, small (< 32²), medium (32²–96²), large (> 96²).
pub const AREA_RANGES: [(f64, f64); 4] = [(0.0, 1e10), (0.0, 1024.0), (1024.0, 9216.0), (9216.0, 1e10)];
const RECALL_POINTS: usize = 101;

/// What is compared: masks or boxes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum IouType {
    /// Mask IoU (pycocotools `iouType='segm'`).
    Segm,
    /// Box IoU (`iouType='bbox'`).
    Bbox,
}

/// The twelve numbers pycocotools' `summarize()` prints (−1 where no ground truth exists).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CocoStats {
    /// AP@[.5:.95], all areas, 100 detections.
    pub ap: f64,
    /// AP at IoU 0.5.
    pub ap50: f64,
    /// AP at IoU 0.75.
    pub ap75: f64,
    /// AP of small objects (area < 32²).
    pub ap_small: f64,
    /// AP of medium objects.
    pub ap_medium: f64,
    /// AP of large objects (area > 96²).
    pub ap_large: f64,
    /// AR with 1 detection per image.
    pub ar1: f64,
    /// AR with 10.
    pub ar10: f64,
    /// AR with 100.
    pub ar100: f64,
    /// AR of small objects.
    pub ar_small: f64,
    /// AR of medium objects.
    pub ar_medium: f64,
    /// AR of large objects.
    pub ar_large: f64,
}

impl CocoStats {
    /// The numbers in pycocotools' order (`COCOeval.stats`).
    pub fn as_array(&self) -> [f64; 12] {
        [
            self.ap,
            self.ap50,
            self.ap75,
            self.ap_small,
            self.ap_medium,
            self.ap_large,
            self.ar1,
            self.ar10,
            self.ar100,
            self.ar_small,
            self.ar_medium,
            self.ar_large,
        ]
    }
}

/// One image and category: detections (already sorted by score and cut to 100) and ground truth.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EvalUnit {
    /// Detection scores, decreasing.
    pub dt_scores: Vec<f64>,
    /// Detection areas (pixels).
    pub dt_areas: Vec<f64>,
    /// Ground-truth areas (the annotations' `area`).
    pub gt_areas: Vec<f64>,
    /// Ground-truth crowd flags.
    pub gt_crowd: Vec<bool>,
    /// `ious[d][g]` (crowd: intersection over the detection's area).
    pub ious: Vec<Vec<f64>>,
}

/// `evaluateImg` at one area range: per threshold, which detections matched and which are ignored.
struct ImageEval {
    scores: Vec<f64>,
    matched: Vec<Vec<bool>>,
    ignored: Vec<Vec<bool>>,
    gt_not_ignored: usize,
}

fn evaluate_unit(u: &EvalUnit, (lo, hi): (f64, f64), max_det: usize) -> Option<ImageEval> {
    if u.gt_areas.is_empty() && u.dt_scores.is_empty() {
        return None;
    }
    let gt_ignore: Vec<bool> =
        u.gt_areas.iter().zip(&u.gt_crowd).map(|(&a, &crowd)| crowd || a < lo || a > hi).collect();
    // Ground truth not ignored first (stable).
    let mut gt_order: Vec<usize> = (0..u.gt_areas.len()).collect();
    gt_order.sort_by_key(|&g| gt_ignore[g]);
    let nd = u.dt_scores.len().min(max_det);
    let mut matched = vec![vec![false; nd]; IOU_THRESHOLDS.len()];
    let mut ignored = vec![vec![false; nd]; IOU_THRESHOLDS.len()];
    for (t, &thr) in IOU_THRESHOLDS.iter().enumerate() {
        let mut gt_taken = vec![false; gt_order.len()];
        for d in 0..nd {
            let mut best_iou = thr.min(1.0 - 1e-10);
            let mut m: Option<usize> = None;
            for (gi, &g) in gt_order.iter().enumerate() {
                if gt_taken[gi] && !u.gt_crowd[g] {
                    continue;
                }
                // Once matched to a regular object, stop at the first ignored one.
                if let Some(mi) = m
                    && !gt_ignore[gt_order[mi]]
                    && gt_ignore[g]
                {
                    break;
                }
                let iou = u.ious[d][g];
                if iou < best_iou {
                    continue;
                }
                best_iou = iou;
                m = Some(gi);
            }
            if let Some(mi) = m {
                ignored[t][d] = gt_ignore[gt_order[mi]];
                matched[t][d] = true;
                gt_taken[mi] = true;
            }
        }
        // Unmatched detections outside the area range are ignored.
        for d in 0..nd {
            if !matched[t][d] && (u.dt_areas[d] < lo || u.dt_areas[d] > hi) {
                ignored[t][d] = true;
            }
        }
    }
    Some(ImageEval {
        scores: u.dt_scores[..nd].to_vec(),
        matched,
        ignored,
        gt_not_ignored: gt_ignore.iter().filter(|i| !**i).count(),
    })
}

/// Precision at 101 recall points and final recall of one category, area range and detection limit; `None`
/// when no ground truth counts (pycocotools leaves −1 there).
fn accumulate(evals: &[ImageEval], max_det: usize) -> Option<(Vec<[f64; RECALL_POINTS]>, Vec<f64>)> {
    let npig: usize = evals.iter().map(|e| e.gt_not_ignored).sum();
    if npig == 0 {
        return None;
    }
    // (score, image, detection) over all images, stable by score descending.
    let mut dets: Vec<(f64, usize, usize)> = Vec::new();
    for (i, e) in evals.iter().enumerate() {
        for d in 0..e.scores.len().min(max_det) {
            dets.push((e.scores[d], i, d));
        }
    }
    dets.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut precision = Vec::with_capacity(IOU_THRESHOLDS.len());
    let mut recall = Vec::with_capacity(IOU_THRESHOLDS.len());
    for t in 0..IOU_THRESHOLDS.len() {
        let (mut tp, mut fp) = (0.0f64, 0.0f64);
        let mut rc = Vec::with_capacity(dets.len());
        let mut pr = Vec::with_capacity(dets.len());
        for &(_, i, d) in &dets {
            let e = &evals[i];
            if !e.ignored[t][d] {
                if e.matched[t][d] {
                    tp += 1.0;
                } else {
                    fp += 1.0;
                }
            }
            rc.push(tp / npig as f64);
            pr.push(tp / (fp + tp + f64::EPSILON));
        }
        recall.push(rc.last().copied().unwrap_or(0.0));
        for i in (1..pr.len()).rev() {
            if pr[i] > pr[i - 1] {
                pr[i - 1] = pr[i];
            }
        }
        let mut q = [0.0f64; RECALL_POINTS];
        for (r, slot) in q.iter_mut().enumerate() {
            // np.linspace(0, 1, 101): i · 0.01 (0.35000000000000003 and the like), the last exactly 1.
            let thr = if r == RECALL_POINTS - 1 { 1.0 } else { r as f64 * 0.01 };
            // searchsorted(rc, thr, side='left'); past the end, this and all further points stay 0.
            let i = rc.partition_point(|&x| x < thr);
            if i >= pr.len() {
                break;
            }
            *slot = pr[i];
        }
        precision.push(q);
    }
    Some((precision, recall))
}

/// Evaluation over units grouped by category: `units[k]` holds category k's (image, category) units.
pub fn evaluate_units(units: &[Vec<EvalUnit>]) -> CocoStats {
    // precision[a][m] and recall[a][m] gathered over categories (only where defined).
    let mut ap: BTreeMap<(usize, usize), Vec<[f64; RECALL_POINTS]>> = BTreeMap::new();
    let mut ar: BTreeMap<(usize, usize), Vec<f64>> = BTreeMap::new();
    let mut ap_t: BTreeMap<(usize, usize, usize), Vec<[f64; RECALL_POINTS]>> = BTreeMap::new();
    for cat_units in units {
        for (a, &range) in AREA_RANGES.iter().enumerate() {
            let evals: Vec<ImageEval> =
                cat_units.iter().filter_map(|u| evaluate_unit(u, range, MAX_DETECTIONS)).collect();
            if evals.is_empty() {
                continue;
            }
            for (m, &max_det) in MAX_DETS.iter().enumerate() {
                if let Some((p, r)) = accumulate(&evals, max_det) {
                    for (t, q) in p.iter().enumerate() {
                        ap_t.entry((a, m, t)).or_default().push(*q);
                    }
                    ap.entry((a, m)).or_default().extend(p);
                    ar.entry((a, m)).or_default().extend(r);
                }
            }
        }
    }
    let mean = |v: Option<&Vec<[f64; RECALL_POINTS]>>| match v {
        Some(v) if !v.is_empty() => v.iter().flatten().sum::<f64>() / (v.len() * RECALL_POINTS) as f64,
        _ => -1.0,
    };
    let mean_r = |v: Option<&Vec<f64>>| match v {
        Some(v) if !v.is_empty() => v.iter().sum::<f64>() / v.len() as f64,
        _ => -1.0,
    };
    CocoStats {
        ap: mean(ap.get(&(0, 2))),
        ap50: mean(ap_t.get(&(0, 2, 0))),
        ap75: mean(ap_t.get(&(0, 2, 5))),
        ap_small: mean(ap.get(&(1, 2))),
        ap_medium: mean(ap.get(&(2, 2))),
        ap_large: mean(ap.get(&(3, 2))),
        ar1: mean_r(ar.get(&(0, 0))),
        ar10: mean_r(ar.get(&(0, 1))),
        ar100: mean_r(ar.get(&(0, 2))),
        ar_small: mean_r(ar.get(&(1, 2))),
        ar_medium: mean_r(ar.get(&(2, 2))),
        ar_large: mean_r(ar.get(&(3, 2))),
    }
}

/// IoU of boxes `[x, y, w, h]` as pycocotools computes it; for a crowd `g`, intersection over `d`'s area.
pub fn box_iou(d: &[f64; 4], g: &[f64; 4], crowd: bool) -> f64 {
    let iw = ((d[0] + d[2]).min(g[0] + g[2]) - d[0].max(g[0])).max(0.0);
    let ih = ((d[1] + d[3]).min(g[1] + g[3]) - d[1].max(g[1])).max(0.0);
    let inter = iw * ih;
    let union = if crowd { d[2] * d[3] } else { d[2] * d[3] + g[2] * g[3] - inter };
    if union > 0.0 { inter / union } else { 0.0 }
}

fn mask_iou(d: &Mask, g: &Mask, crowd: bool) -> f64 {
    let inter = d.pixels().filter(|&(u, v)| g.get(u, v)).count() as f64;
    let (da, ga) = (d.count() as f64, g.count() as f64);
    let union = if crowd { da } else { da + ga - inter };
    if union > 0.0 { inter / union } else { 0.0 }
}

fn mask_box(m: &Mask) -> [f64; 4] {
    m.bounding_box()
        .map(|b| [b.x0 as f64, b.y0 as f64, b.width() as f64, b.height() as f64])
        .unwrap_or([0.0; 4])
}

/// COCOeval over a ground-truth data set and a results list (all its images and categories, as pycocotools
/// evaluates by default).
///
/// # Errors
/// [`Error::Inconsistent`] for a result on an unknown image or category, a `segm` evaluation of results without
/// masks, or masks of the wrong size.
pub fn evaluate(gt: &CocoDataset, results: &[CocoResult], iou_type: IouType) -> Result<CocoStats> {
    let image_ids: Vec<u64> = {
        let mut v: Vec<u64> = gt.images.iter().map(|i| i.id).collect();
        v.sort_unstable();
        v
    };
    let mut cat_ids: Vec<u64> = gt.categories.iter().map(|c| c.id).collect();
    cat_ids.sort_unstable();
    for (i, r) in results.iter().enumerate() {
        if image_ids.binary_search(&r.image_id).is_err() {
            return Err(Error::inconsistent(
                format!("result {i}"),
                format!("image_id {} is not in the ground truth", r.image_id),
            ));
        }
        if cat_ids.binary_search(&r.category_id).is_err() {
            return Err(Error::inconsistent(
                format!("result {i}"),
                format!("category_id {} is not in the ground truth", r.category_id),
            ));
        }
        if iou_type == IouType::Segm && r.segmentation.is_none() {
            return Err(Error::inconsistent(
                format!("result {i}"),
                "a segm evaluation needs a segmentation per result",
            ));
        }
        if iou_type == IouType::Bbox && r.bbox.is_none() && r.segmentation.is_none() {
            return Err(Error::inconsistent(
                format!("result {i}"),
                "a bbox evaluation needs a bbox or a segmentation",
            ));
        }
    }
    let mut units = vec![Vec::new(); cat_ids.len()];
    for &img in &image_ids {
        for (k, &cat) in cat_ids.iter().enumerate() {
            let gts: Vec<_> =
                gt.annotations.iter().filter(|a| a.image_id == img && a.category_id == cat).collect();
            let mut dts: Vec<&CocoResult> =
                results.iter().filter(|r| r.image_id == img && r.category_id == cat).collect();
            if gts.is_empty() && dts.is_empty() {
                continue;
            }
            dts.sort_by(|a, b| b.score.total_cmp(&a.score));
            dts.truncate(MAX_DETECTIONS);
            let mut unit = EvalUnit {
                dt_scores: dts.iter().map(|d| d.score).collect(),
                gt_areas: gts.iter().map(|g| g.area).collect(),
                gt_crowd: gts.iter().map(|g| g.iscrowd != 0).collect(),
                ..Default::default()
            };
            match iou_type {
                IouType::Segm => {
                    let gm: Vec<Mask> =
                        gts.iter().map(|g| g.segmentation.to_mask()).collect::<Result<_>>()?;
                    let mut dm = Vec::with_capacity(dts.len());
                    for d in &dts {
                        if let Some(s) = &d.segmentation {
                            dm.push(s.to_mask()?);
                        }
                    }
                    if let (Some(a), Some(b)) = (gm.first(), dm.first())
                        && (a.width(), a.height()) != (b.width(), b.height())
                    {
                        return Err(Error::inconsistent(
                            format!("image {img}"),
                            "result masks differ in size from the ground truth",
                        ));
                    }
                    // pycocotools' loadRes takes a result's area from its bbox when it has one, even for `segm`.
                    unit.dt_areas = dm
                        .iter()
                        .zip(&dts)
                        .map(|(m, d)| d.bbox.map_or(m.count() as f64, |b| b[2] * b[3]))
                        .collect();
                    unit.ious = dm
                        .iter()
                        .map(|d| gm.iter().zip(&unit.gt_crowd).map(|(g, &c)| mask_iou(d, g, c)).collect())
                        .collect();
                }
                IouType::Bbox => {
                    let dboxes: Vec<[f64; 4]> = dts
                        .iter()
                        .map(|d| match (&d.bbox, &d.segmentation) {
                            (Some(b), _) => Ok(*b),
                            (None, Some(s)) => Ok(mask_box(&s.to_mask()?)),
                            (None, None) => Ok([0.0; 4]),
                        })
                        .collect::<Result<_>>()?;
                    unit.dt_areas = dboxes.iter().map(|b| b[2] * b[3]).collect();
                    unit.ious = dboxes
                        .iter()
                        .map(|d| {
                            gts.iter().zip(&unit.gt_crowd).map(|(g, &c)| box_iou(d, &g.bbox, c)).collect()
                        })
                        .collect();
                }
            }
            units[k].push(unit);
        }
    }
    Ok(evaluate_units(&units))
}

/// One image's detections and ground truth of a single category, as IoUs (no crowd, areas not used).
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

/// Mask AP of one category over images given as IoU matrices: [`evaluate_units`] with every object in the
/// "all" area range; `-1` everywhere when there is no ground truth at all (pycocotools' convention).
pub fn average_precision(images: &[ImageMatches]) -> AveragePrecision {
    let units: Vec<EvalUnit> = images
        .iter()
        .map(|img| {
            let mut order: Vec<usize> = (0..img.scores.len()).collect();
            order.sort_by(|&a, &b| img.scores[b].total_cmp(&img.scores[a]));
            order.truncate(MAX_DETECTIONS);
            EvalUnit {
                dt_scores: order.iter().map(|&d| img.scores[d]).collect(),
                dt_areas: vec![1.0; order.len()],
                gt_areas: vec![1.0; img.ground_truth],
                gt_crowd: vec![false; img.ground_truth],
                ious: order.iter().map(|&d| img.ious[d].clone()).collect(),
            }
        })
        .collect();
    let s = evaluate_units(&[units]);
    AveragePrecision { ap: s.ap, ap50: s.ap50, ap75: s.ap75 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::coco::{CocoAnnotation, CocoCategory, CocoImage, Segmentation};

    #[test]
    fn thresholds_are_numpys_linspace() {
        let step = (0.95f64 - 0.5) / 9.0;
        for (i, t) in IOU_THRESHOLDS.iter().enumerate().take(9) {
            assert_eq!(*t, 0.5 + i as f64 * step);
        }
    }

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
        assert!((ap.ap50 - 0.5).abs() < 1e-9, "{ap:?}");
        assert_eq!(average_precision(&[]).ap, -1.0);
    }

    fn square(x: u32, y: u32, side: u32, w: u32, h: u32) -> Mask {
        let mut m = Mask::new(w, h);
        for v in y..y + side {
            for u in x..x + side {
                m.set(u, v, true);
            }
        }
        m
    }

    /// Two images: a large object found exactly, a small one found at IoU 0.64, a crowd region that soaks up a
    /// detection without cost, and a false positive.
    fn scene() -> (CocoDataset, Vec<CocoResult>) {
        let (w, h) = (200, 120);
        let big = square(10, 10, 100, w, h);
        let small = square(150, 20, 20, w, h);
        let crowd = square(150, 80, 30, w, h);
        let mut crowd_ann = CocoAnnotation::from_mask(3, 1, 1, &crowd);
        crowd_ann.iscrowd = 1;
        let gt = CocoDataset {
            info: None,
            images: vec![
                CocoImage { id: 1, file_name: "a.png".into(), width: w, height: h },
                CocoImage { id: 2, file_name: "b.png".into(), width: w, height: h },
            ],
            annotations: vec![
                CocoAnnotation::from_mask(1, 1, 1, &big),
                CocoAnnotation::from_mask(2, 2, 1, &small),
                crowd_ann,
            ],
            categories: vec![CocoCategory { id: 1, name: "item".into(), supercategory: String::new() }],
        };
        let det = |img: u64, m: &Mask, score: f64| CocoResult {
            image_id: img,
            category_id: 1,
            score,
            bbox: Some(mask_box(m)),
            segmentation: Some(Segmentation::from_mask(m)),
        };
        // 16×16 inside the 20×20 small object: IoU 256/400 = 0.64.
        let results = vec![
            det(1, &big, 0.9),
            det(2, &square(152, 22, 16, w, h), 0.8),
            det(1, &square(155, 85, 10, w, h), 0.7),
            det(1, &square(60, 60, 10, w, h), 0.6),
        ];
        (gt, results)
    }

    #[test]
    fn crowd_areas_and_thresholds_as_pycocotools() {
        let (gt, results) = scene();
        let s = evaluate(&gt, &results, IouType::Segm).unwrap();
        // Detections in score order: big (TP at every threshold), small (TP up to 0.60), crowd (ignored), false
        // positive. At thresholds ≤ 0.60: precision 1 up to recall 1 → AP 1; above: recall ½ at precision 1 then
        // the false positive → 51/101.
        let low = 1.0;
        let high = 51.0 / 101.0;
        let want_ap = (3.0 * low + 7.0 * high) / 10.0;
        assert!((s.ap - want_ap).abs() < 1e-12, "{s:?}");
        assert!((s.ap50 - 1.0).abs() < 1e-12 && (s.ap75 - high).abs() < 1e-12);
        // Small objects: only the 20×20 one (area 400); the 10×10 false positive (area 100) is small too and counts.
        // Large: the 100×100 one, found exactly; the false positive is not large → ignored.
        assert!((s.ap_large - 1.0).abs() < 1e-12, "{s:?}");
        assert_eq!(s.ap_medium, -1.0);
        // AR: recall at 1 detection per image: image 1's best is the big one, image 2's the small: recall 1 at
        // low thresholds, ½ above → (3·1 + 7·½)/10.
        assert!((s.ar1 - 0.65).abs() < 1e-12 && (s.ar100 - 0.65).abs() < 1e-12, "{s:?}");
        // Boxes: the same geometry, the same answer.
        let b = evaluate(&gt, &results, IouType::Bbox).unwrap();
        assert!((b.ap - s.ap).abs() < 1e-12, "{b:?}");
    }

    #[test]
    fn results_on_unknown_images_or_without_masks_are_refused() {
        let (gt, mut results) = scene();
        results[0].image_id = 9;
        assert!(evaluate(&gt, &results, IouType::Segm).is_err());
        let (gt, mut results) = scene();
        results[1].segmentation = None;
        assert!(evaluate(&gt, &results, IouType::Segm).is_err());
        assert!(evaluate(&gt, &results, IouType::Bbox).is_ok());
    }
}
