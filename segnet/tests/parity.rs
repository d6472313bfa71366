//! Numerical parity with PyTorch: the goldens in `ci/segnet_parity/goldens` were made by `make_goldens.py` there
//! (torchvision's own Mask R-CNN, and a Cascade Mask R-CNN in mmdetection's layout and test path written with
//! torchvision ops), with seeded random weights; the tolerances are in `tolerances.json` beside them.
//!
//! Each stage is checked on the goldens' own input to that stage, so a deviation shows where it arises, and the
//! whole detector end to end on the image.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use candle_core::{Device, Tensor};
use heapscan_pointcloud::ColorImage;
use heapscan_segnet::boxes::{BoxXyxy, iou};
use heapscan_segnet::detector::MASK_SIZE;
use heapscan_segnet::paste::paste_mask;
use heapscan_segnet::resize::{InputTransform, NetworkInput};
use heapscan_segnet::{Detector, DetectorOptions, FeatureMaps, Layout};
use std::collections::HashMap;
use std::path::PathBuf;

fn goldens() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../ci/segnet_parity/goldens")
}

struct Golden {
    t: HashMap<String, Tensor>,
    tol: serde_json::Value,
}

impl Golden {
    fn load(name: &str) -> Self {
        let t = candle_core::safetensors::load(
            goldens().join(format!("{name}_outputs.safetensors")),
            &Device::Cpu,
        )
        .expect("goldens");
        let tol = serde_json::from_str(&std::fs::read_to_string(goldens().join("tolerances.json")).unwrap())
            .unwrap();
        Golden { t, tol }
    }
    fn tol(&self, key: &str) -> f32 {
        self.tol[key].as_f64().unwrap_or_else(|| panic!("tolerance {key}")) as f32
    }
    fn get(&self, key: &str) -> &Tensor {
        self.t.get(key).unwrap_or_else(|| panic!("golden {key}"))
    }
    fn flat(&self, key: &str) -> Vec<f32> {
        self.get(key).flatten_all().unwrap().to_vec1().unwrap()
    }
    fn boxes(&self, key: &str) -> Vec<BoxXyxy> {
        self.flat(key).chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect()
    }
    fn rows(&self, key: &str) -> Vec<Vec<f32>> {
        self.get(key).to_vec2().unwrap()
    }
    fn sizes(&self) -> Vec<usize> {
        self.get("image_sizes").to_vec1::<i64>().unwrap().into_iter().map(|v| v as usize).collect()
    }
    /// The network input as the goldens saw it.
    fn input(&self) -> NetworkInput {
        let s = self.sizes();
        NetworkInput {
            data: self.flat("input"),
            original: (s[0], s[1]),
            resized: (s[2], s[3]),
            padded: (s[4], s[5]),
        }
    }
    fn maps(&self) -> FeatureMaps {
        let p: Vec<Tensor> = (2..=5).map(|l| self.get(&format!("p{l}")).unsqueeze(0).unwrap()).collect();
        FeatureMaps::from_nchw(&p).unwrap()
    }
}

fn options() -> DetectorOptions {
    // The goldens' transform: short side 150 → 192.
    DetectorOptions {
        transform: InputTransform { min_size: 192, max_size: 1000, ..Default::default() },
        ..Default::default()
    }
}

fn detector(name: &str) -> Detector {
    let file = match name {
        "torchvision" => "torchvision_maskrcnn.pth",
        "torchvision_r18" => "torchvision_r18_maskrcnn.pth",
        _ => "mmdet_cascade.pth",
    };
    Detector::load(&goldens().join(file), options()).expect("checkpoint loads")
}

fn image() -> ColorImage {
    ColorImage::read(&goldens().join("image.png")).unwrap()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Largest |a − b| relative to the golden's largest magnitude.
fn max_rel_diff(a: &[f32], golden: &[f32]) -> f32 {
    let scale = golden.iter().map(|v| v.abs()).fold(0.0, f32::max).max(1e-12);
    max_abs_diff(a, golden) / scale
}

fn box_diff(a: &BoxXyxy, b: &BoxXyxy) -> f32 {
    (0..4).map(|k| (a[k] - b[k]).abs()).fold(0.0, f32::max)
}

fn architecture_is_read_from_the_checkpoint(name: &str, layout: Layout, stages: usize, depths: [usize; 4]) {
    let d = detector(name);
    assert_eq!(d.layout(), layout);
    assert_eq!(d.classes(), 3);
    assert_eq!(d.stages(), stages);
    assert!(d.has_masks());
    assert_eq!(d.backbone_depths(), depths.to_vec());
}

fn input_transform_matches(name: &str) {
    let g = Golden::load(name);
    let img = image();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mut rgb = vec![0.0f32; 3 * w * h];
    for (i, p) in img.as_slice().iter().enumerate() {
        for c in 0..3 {
            rgb[c * w * h + i] = p[c] as f32 / 255.0;
        }
    }
    let input = options().transform.apply(&rgb, h, w);
    let golden = g.input();
    assert_eq!((input.resized, input.padded), (golden.resized, golden.padded));
    let d = max_abs_diff(&input.data, &golden.data);
    println!("{name} input: max |Δ| {d:.2e}");
    assert!(d <= g.tol("input_abs"), "{d}");
}

fn backbone_and_fpn_match(name: &str) {
    let g = Golden::load(name);
    let d = detector(name);
    let x = g.get("input").unsqueeze(0).unwrap();
    let (c, p) = d.features(&x).unwrap();
    for (i, t) in c.iter().enumerate() {
        let e = max_rel_diff(&t.flatten_all().unwrap().to_vec1().unwrap(), &g.flat(&format!("c{}", i + 2)));
        println!("{name} C{}: max rel {e:.2e}", i + 2);
        assert!(e <= g.tol("feature_rel"), "C{}: {e}", i + 2);
    }
    for (i, t) in p.iter().enumerate() {
        let e = max_rel_diff(&t.flatten_all().unwrap().to_vec1().unwrap(), &g.flat(&format!("p{}", i + 2)));
        println!("{name} P{}: max rel {e:.2e}", i + 2);
        assert!(e <= g.tol("feature_rel"), "P{}: {e}", i + 2);
    }
}

/// Fraction of `golden` boxes with a counterpart in `ours` within `px` (same rank first, then any).
fn matched_fraction(ours: &[BoxXyxy], golden: &[BoxXyxy], px: f32) -> f32 {
    let hits = golden
        .iter()
        .enumerate()
        .filter(|(i, g)| {
            ours.get(*i).is_some_and(|o| box_diff(o, g) <= px) || ours.iter().any(|o| box_diff(o, g) <= px)
        })
        .count();
    hits as f32 / golden.len().max(1) as f32
}

fn proposals_match(name: &str) {
    let g = Golden::load(name);
    let d = detector(name);
    let p: Vec<Tensor> = (2..=6).map(|l| g.get(&format!("p{l}")).unsqueeze(0).unwrap()).collect();
    let rpn = d.rpn_outputs(&p).unwrap();
    let ours: Vec<BoxXyxy> = d.proposals(&rpn, &g.input()).into_iter().map(|p| p.0).collect();
    let golden = g.boxes("proposals");
    let frac = matched_fraction(&ours, &golden, g.tol("proposal_px"));
    let same_rank =
        ours.iter().zip(&golden).take_while(|(a, b)| box_diff(a, b) <= g.tol("proposal_px")).count();
    println!(
        "{name} proposals: {} ours, {} golden, {:.4} matched, first {same_rank} in the same order",
        ours.len(),
        golden.len(),
        frac
    );
    assert!(frac >= g.tol("proposal_match_fraction"), "{frac}");
    assert!(
        (ours.len() as i64 - golden.len() as i64).abs() as f32
            <= golden.len() as f32 * (1.0 - g.tol("proposal_match_fraction"))
    );
}

fn box_stages_match(name: &str) {
    let g = Golden::load(name);
    let d = detector(name);
    let maps = g.maps();
    for s in 0..d.stages() {
        let rois = g.boxes(&format!("stage{s}_rois"));
        let out = d.box_stage(s, &maps, &rois).unwrap();
        let flat = |r: &Vec<Vec<f32>>| r.iter().flatten().copied().collect::<Vec<f32>>();
        let dl = max_abs_diff(&flat(&out.logits), &flat(&g.rows(&format!("stage{s}_logits"))));
        let dd = max_abs_diff(&flat(&out.deltas), &flat(&g.rows(&format!("stage{s}_deltas"))));
        println!("{name} stage {s}: {} RoIs, max |Δ logit| {dl:.2e}, max |Δ delta| {dd:.2e}", rois.len());
        assert!(dl <= g.tol("logit_abs") && dd <= g.tol("delta_abs"), "stage {s}: {dl} {dd}");
    }
}

fn masks_match(name: &str) {
    let g = Golden::load(name);
    let d = detector(name);
    let maps = g.maps();
    let boxes = g.boxes("det_boxes_resized");
    let labels: Vec<usize> =
        g.get("det_labels").to_vec1::<i64>().unwrap().into_iter().map(|v| v as usize).collect();
    let probs = d.mask_probabilities(&maps, &boxes, &labels).unwrap();
    let ours: Vec<f32> = probs.iter().flatten().copied().collect();
    let e = max_abs_diff(&ours, &g.flat("mask_probs"));
    println!("{name} mask probabilities ({} boxes): max |Δ| {e:.2e}", boxes.len());
    assert!(e <= g.tol("mask_prob_abs"), "{e}");
    // Paste-back of the goldens' own probabilities at the goldens' boxes.
    let golden_probs = g.flat("mask_probs");
    let final_boxes = g.boxes("det_boxes");
    let pasted = g.get("pasted");
    let (k, h, w) = pasted.dims3().unwrap();
    let mut worst = 0.0f32;
    for i in 0..k {
        let m = &golden_probs[i * MASK_SIZE * MASK_SIZE..(i + 1) * MASK_SIZE * MASK_SIZE];
        let soft = paste_mask(m, MASK_SIZE, &final_boxes[i], w, h, d.conventions().paste);
        let want: Vec<f32> = pasted.get(i).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        for v in 0..h {
            for u in 0..w {
                worst = worst.max((soft.get(u, v) - want[v * w + u]).abs());
            }
        }
    }
    println!("{name} pasted masks ({k}): max |Δ| {worst:.2e}");
    assert!(worst <= g.tol("pasted_abs"), "{worst}");
}

fn detections_match_end_to_end(name: &str) {
    let g = Golden::load(name);
    let d = detector(name);
    let dets = d.detect(&image()).unwrap();
    let boxes = g.boxes("det_boxes");
    let scores = g.flat("det_scores");
    let labels: Vec<usize> =
        g.get("det_labels").to_vec1::<i64>().unwrap().into_iter().map(|v| v as usize).collect();
    let (bt, st) = (g.tol("box_px"), g.tol("score_abs"));
    let matched = (0..boxes.len())
        .filter(|&i| {
            dets.iter().any(|o| {
                o.class_index == labels[i]
                    && box_diff(&o.bbox, &boxes[i]) <= bt
                    && (o.score - scores[i]).abs() <= st
            })
        })
        .count();
    let frac = matched as f32 / boxes.len().max(1) as f32;
    let same_rank = dets.iter().zip(&boxes).take_while(|(o, b)| box_diff(&o.bbox, b) <= bt).count();
    println!(
        "{name} detections: {} ours, {} golden, {frac:.3} matched, first {same_rank} in the same order",
        dets.len(),
        boxes.len()
    );
    assert!(frac >= g.tol("detection_match_fraction"), "{frac}");
    assert!(same_rank >= 10, "the best detections come in the same order: {same_rank}");
    // The best detection's mask agrees pixel for pixel with the golden's (probabilities within tolerance).
    let Some(pasted) = g.t.get("pasted") else { return };
    let (_, h, w) = pasted.dims3().unwrap();
    let want: Vec<f32> = pasted.get(0).unwrap().flatten_all().unwrap().to_vec1().unwrap();
    let soft = dets[0].mask.as_ref().expect("mask");
    let worst = (0..h * w).map(|i| (soft.get(i % w, i / w) - want[i]).abs()).fold(0.0, f32::max);
    println!("{name} best mask: max |Δ| {worst:.2e}, IoU of boxes {:.6}", iou(&dets[0].bbox, &boxes[0]));
    assert!(worst <= 10.0 * g.tol("pasted_abs"), "{worst}");
}

#[test]
fn torchvision_architecture() {
    architecture_is_read_from_the_checkpoint("torchvision", Layout::Torchvision, 1, [3, 4, 6, 3]);
}
#[test]
fn cascade_architecture() {
    architecture_is_read_from_the_checkpoint("cascade", Layout::Mmdetection, 3, [3, 4, 6, 3]);
}
#[test]
fn torchvision_input_transform() {
    input_transform_matches("torchvision");
}
#[test]
fn cascade_input_transform() {
    input_transform_matches("cascade");
}
#[test]
fn torchvision_backbone_and_fpn() {
    backbone_and_fpn_match("torchvision");
}
#[test]
fn cascade_backbone_and_fpn() {
    backbone_and_fpn_match("cascade");
}
#[test]
fn torchvision_proposals() {
    proposals_match("torchvision");
}
#[test]
fn cascade_proposals() {
    proposals_match("cascade");
}
#[test]
fn torchvision_box_stage() {
    box_stages_match("torchvision");
}
#[test]
fn cascade_box_stages() {
    box_stages_match("cascade");
}
#[test]
fn torchvision_masks() {
    masks_match("torchvision");
}
#[test]
fn cascade_masks() {
    masks_match("cascade");
}
#[test]
fn torchvision_end_to_end() {
    detections_match_end_to_end("torchvision");
}
#[test]
fn cascade_end_to_end() {
    detections_match_end_to_end("cascade");
}
#[test]
fn resnet18_architecture() {
    architecture_is_read_from_the_checkpoint("torchvision_r18", Layout::Torchvision, 1, [2, 2, 2, 2]);
}
#[test]
fn resnet18_backbone_and_fpn() {
    backbone_and_fpn_match("torchvision_r18");
}
#[test]
fn resnet18_end_to_end() {
    detections_match_end_to_end("torchvision_r18");
}
