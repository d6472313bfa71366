//! Heap finders on `heap` fixture photos with their true heap masks: the sliding-window MLP learns the heap from
//! one set and finds it in another; the box CNN and the MLP survive a save/load round trip unchanged.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use heapscan_fixtures::heap::{HeapOptions, write_heap};
use heapscan_segnet::heap_region::cnn::{BoxCnn, CnnOptions};
use heapscan_segnet::heap_region::mlp::{MlpOptions, PatchMlp};
use heapscan_segnet::heap_region::{box_iou, read_heap_set};

/// Held-out mean box IoU the MLP must reach after 6 epochs on one 8-photo set (0.82 with 80 photos and 8 epochs,
/// BENCHMARKS.md).
const MLP_MIN_IOU: f64 = 0.6;

fn sets() -> (tempfile::TempDir, std::path::PathBuf, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let o = HeapOptions { width: 320, height: 240, ..Default::default() };
    let (a, b) = (dir.path().join("train"), dir.path().join("test"));
    write_heap(&a, 11, &o, &|_| {}).unwrap();
    write_heap(&b, 12, &o, &|_| {}).unwrap();
    (dir, a, b)
}

#[test]
fn mlp_learns_the_heap_and_round_trips() {
    let (dir, train, test) = sets();
    let train = read_heap_set(&train).unwrap();
    let test = read_heap_set(&test).unwrap();
    assert_eq!(train.len(), 8);
    assert!(test.iter().all(|p| p.truth_box().is_some()));
    let o = MlpOptions { epochs: 6, ..Default::default() };
    let mlp = PatchMlp::train(&train, &o, &|_, _| {}).unwrap();
    let ious: Vec<f64> = test
        .iter()
        .map(|p| mlp.find(&p.image).unwrap().map_or(0.0, |r| box_iou(&r.bbox, &p.truth_box().unwrap())))
        .collect();
    let mean = ious.iter().sum::<f64>() / ious.len() as f64;
    println!("held-out mean box IoU {mean:.3}");
    assert!(mean >= MLP_MIN_IOU, "{ious:?}");
    let path = dir.path().join("mlp.safetensors");
    mlp.save(&path).unwrap();
    let back = PatchMlp::load(&path).unwrap();
    assert_eq!(back.window_scores(&test[0].image).unwrap().0, mlp.window_scores(&test[0].image).unwrap().0);
    // A CNN model is not an MLP model, and a detector checkpoint is neither.
    assert!(BoxCnn::load(&path).is_err());
}

#[test]
fn cnn_trains_deterministically_and_round_trips() {
    let (dir, train, _) = sets();
    let train = read_heap_set(&train).unwrap();
    let o = CnnOptions { epochs: 2, batch: 4, ..Default::default() };
    let a = BoxCnn::train(&train, &o, &|_, _| {}).unwrap();
    let b = BoxCnn::train(&train, &o, &|_, _| {}).unwrap();
    let ra = a.find(&train[0].image).unwrap();
    assert_eq!(ra, b.find(&train[0].image).unwrap(), "same seed, same model");
    let path = dir.path().join("cnn.safetensors");
    a.save(&path).unwrap();
    assert_eq!(BoxCnn::load(&path).unwrap().find(&train[0].image).unwrap(), ra);
    assert!(PatchMlp::load(&path).is_err());
}

/// Held-out mean box IoU of a small one-class cascade after 120 steps on one 8-photo set at 128 px (0.96 for the
/// compact cascade on 80 photos, BENCHMARKS.md).
const DETECTOR_MIN_IOU: f64 = 0.6;

#[test]
fn the_cascade_learns_the_heap_class() {
    use heapscan_segnet::heap_region::detector::{DetectorFinderOptions, HeapDetector};
    let (dir, train, test) = sets();
    let train = read_heap_set(&train).unwrap();
    let test = read_heap_set(&test).unwrap();
    let path = dir.path().join("heap_detector.safetensors");
    let model = heapscan_segnet::training::ModelConfig {
        widths: [8, 16, 16, 32],
        fpn_channels: 16,
        fc_features: 64,
        mask_channels: 8,
        ..heapscan_segnet::training::ModelConfig::compact(1)
    };
    let o = DetectorFinderOptions { width: 128, iterations: 120, seed: 3, model };
    HeapDetector::train(&train, &o, &path, &|_, _| {}).unwrap();
    let finder = HeapDetector::load(&path).unwrap();
    let ious: Vec<f64> = test
        .iter()
        .map(|p| finder.find(&p.image).unwrap().map_or(0.0, |r| box_iou(&r.bbox, &p.truth_box().unwrap())))
        .collect();
    let mean = ious.iter().sum::<f64>() / ious.len() as f64;
    println!("held-out mean box IoU {mean:.3}");
    assert!(mean >= DETECTOR_MIN_IOU, "{ious:?}");
    // Another model kind is refused with the reason.
    let mlp_path = dir.path().join("mlp.safetensors");
    PatchMlp::train(&train, &MlpOptions { epochs: 1, ..Default::default() }, &|_, _| {})
        .unwrap()
        .save(&mlp_path)
        .unwrap();
    let err = HeapDetector::load(&mlp_path).unwrap_err().to_string();
    assert!(err.contains("mlp.safetensors") && err.contains("not a heapscan-trained detector"), "{err}");
}
