//! Detections as COCO result entries: what `pycocotools` and [`heapscan_pointcloud::coco_eval`] score.

use heapscan_pointcloud::Mask;
use heapscan_pointcloud::coco::{CocoAnnotation, Segmentation};

use crate::Detection;

/// COCO result entries of one image's detections (category ids 1-based in model order unless a COCO file maps
/// them; masks binarised at `threshold`, a box-only detection's mask its box).
pub fn coco_results(
    image_id: u64,
    dets: &[Detection],
    w: u32,
    h: u32,
    threshold: f32,
    categories: &[u64],
) -> Vec<CocoAnnotation> {
    dets.iter()
        .map(|d| {
            let mask = d.mask.as_ref().map(|m| m.binarise(threshold, w, h)).unwrap_or_else(|| {
                let mut m = Mask::new(w, h);
                let [x0, y0, x1, y1] = d.bbox.map(|v| v.round().max(0.0) as u32);
                for v in y0..y1.min(h) {
                    for u in x0..x1.min(w) {
                        m.set(u, v, true);
                    }
                }
                m
            });
            let category_id = categories.get(d.class_index).copied().unwrap_or(d.class_index as u64 + 1);
            let [x0, y0, x1, y1] = d.bbox;
            CocoAnnotation {
                id: 0,
                image_id,
                category_id,
                segmentation: Segmentation::from_mask(&mask),
                area: mask.count() as f64,
                bbox: [f64::from(x0), f64::from(y0), f64::from(x1 - x0), f64::from(y1 - y0)],
                iscrowd: 0,
                score: Some(f64::from(d.score)),
            }
        })
        .collect()
}
