//! Train on three `bin` fixture scenes of one class, segment held-out ones, and score against the exact labels.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use heapscan_fixtures::bin_scene::{BinOptions, BinScene, opening_mask, render_scene};
use heapscan_fixtures::items::ItemClass;
use heapscan_geodesic::{
    AnnotatedDepth, EndpointSampler, GeodesicNet, MaskShape, Method, SegmentOptions, TrainOptions, evaluate,
    segment, train,
};
use heapscan_pointcloud::nalgebra::{Point3, Vector3};
use heapscan_pointcloud::{DepthImage, LabelImage, Mask};

type Shade = fn(&BinScene, u16, &Point3<f64>, &Vector3<f64>) -> [f64; 3];

/// The paper's mean IoU on taro is 0.844; ours on 10 held-out taro scenes at 320×240 with the default (accurate)
/// preset (measured 0.935; the fast preset 0.919, the paper's procedure 0.896).
const TARO_MIN_MEAN_IOU: f64 = 0.85;
/// The accurate preset beats the fast one by at least this on the same scenes (measured 0.016).
const ACCURATE_OVER_FAST: f64 = 0.008;
/// The paper's procedure (one round, convex hull) on the same scenes (measured 0.896).
const PAPER_MIN_MEAN_IOU: f64 = 0.80;
/// The systematic sampler (β = 15, ζ = 2°) on the same scenes (measured 0.89 with convex hulls).
const SYSTEMATIC_MIN_MEAN_IOU: f64 = 0.78;

fn scenes(class: ItemClass, seed: u64, range: std::ops::Range<u64>) -> Vec<AnnotatedDepth> {
    let opts = BinOptions {
        width: 320,
        height: 240,
        items_min: 8,
        items_max: 15,
        classes: vec![class],
        ..BinOptions::default()
    };
    range
        .map(|i| {
            let r = render_scene::<Shade>(seed, i, &opts, None).expect("render");
            let roi = Mask::from_bools(320, 240, &opening_mask(&r.scene.camera, &r.scene.bin)).expect("mask");
            AnnotatedDepth::new(format!("{i}"), r.depth, r.labels, Some(r.scene.camera.intrinsics))
                .expect("annotated")
                .with_roi(roi)
                .expect("roi")
        })
        .collect()
}

#[test]
fn taro_from_three_images_beats_the_paper_and_the_baselines() {
    let (train_set, validation, test) = (
        scenes(ItemClass::Taro, 11, 0..3),
        scenes(ItemClass::Taro, 11, 3..4),
        scenes(ItemClass::Taro, 11, 10..20),
    );
    let (net, report) = train(&train_set, &validation, &TrainOptions::default(), |_| {}).unwrap();
    assert!(report.best_validation_accuracy > 0.9, "{report:?}");
    let geodesic = evaluate(Method::Geodesic, Some(&net), &test, &SegmentOptions::default()).unwrap();
    assert!(geodesic.mean_iou >= TARO_MIN_MEAN_IOU, "{geodesic:?}");
    assert_eq!(geodesic.instances, 50, "five instances in each of the ten scenes");
    let fast = evaluate(Method::Geodesic, Some(&net), &test, &SegmentOptions::fast()).unwrap();
    assert!(geodesic.mean_iou >= fast.mean_iou + ACCURATE_OVER_FAST, "{geodesic:?} vs {fast:?}");
    let paper = evaluate(Method::Geodesic, Some(&net), &test, &SegmentOptions::paper()).unwrap();
    assert!(paper.mean_iou >= PAPER_MIN_MEAN_IOU && paper.mean_iou < fast.mean_iou, "{paper:?}");
    for method in [Method::KMeans, Method::Gmm] {
        let baseline = evaluate(method, None, &test, &SegmentOptions::default()).unwrap();
        assert!(
            baseline.mean_iou < geodesic.mean_iou,
            "{method:?}: {} vs {}",
            baseline.mean_iou,
            geodesic.mean_iou
        );
        // COCO mask AP also counts the instances left unfound (five are sought of 8-15): lower, same order.
        assert!(
            baseline.mask_ap.ap < geodesic.mask_ap.ap,
            "{method:?}: {:?} vs {:?}",
            baseline.mask_ap,
            geodesic.mask_ap
        );
    }
    let systematic = SegmentOptions {
        sampler: EndpointSampler::Systematic { radii: 15, step_deg: 2.0 },
        ..SegmentOptions::fast()
    };
    let r = evaluate(Method::Geodesic, Some(&net), &test, &systematic).unwrap();
    assert!(r.mean_iou >= SYSTEMATIC_MIN_MEAN_IOU, "{r:?}");

    // The model file round-trips to the same answers, and keeps its configuration.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("taro.safetensors");
    net.save(&path).unwrap();
    let back = GeodesicNet::load(&path).unwrap();
    assert_eq!(back.config, net.config);
    let a = segment(
        &net,
        &test[0].depth,
        test[0].intrinsics.as_ref(),
        test[0].roi.as_ref(),
        &SegmentOptions::default(),
    )
    .unwrap();
    let b = segment(
        &back,
        &test[0].depth,
        test[0].intrinsics.as_ref(),
        test[0].roi.as_ref(),
        &SegmentOptions::default(),
    )
    .unwrap();
    assert_eq!(a, b);
    // The same rounds made into convex hulls: the star masks (no hull corners) differ from them.
    let hulls = SegmentOptions { mask: MaskShape::Hull, ..SegmentOptions::default() };
    let h = segment(&net, &test[0].depth, test[0].intrinsics.as_ref(), test[0].roi.as_ref(), &hulls).unwrap();
    assert!(a.instances.iter().all(|i| i.hull.is_empty()) && h.instances.iter().all(|i| i.hull.len() >= 3));
    assert_eq!(a.instances[0].seed, h.instances[0].seed);
    assert_ne!(a.instances[0].area_px, h.instances[0].area_px);
    // Training is seeded: the same data and options give the same model.
    let (again, _) = train(&train_set, &validation, &TrainOptions::default(), |_| {}).unwrap();
    let c = segment(
        &again,
        &test[0].depth,
        test[0].intrinsics.as_ref(),
        test[0].roi.as_ref(),
        &SegmentOptions::default(),
    )
    .unwrap();
    assert_eq!(a, c);
}

#[test]
fn bad_files_and_inputs_are_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.safetensors");
    std::fs::write(&junk, b"not a model").unwrap();
    let err = GeodesicNet::load(&junk).err().expect("refused").to_string();
    assert!(err.contains("junk.safetensors") && err.contains("safetensors"), "{err}");
    let truncated = dir.path().join("short.safetensors");
    std::fs::write(&truncated, [8u8, 0, 0, 0, 0, 0, 0, 0, b'{']).unwrap();
    assert!(GeodesicNet::load(&truncated).is_err());

    let depth = DepthImage::from_metres(4, 4, vec![1.0; 16]).unwrap();
    let labels = LabelImage::from_ids(4, 3, vec![1; 12]).unwrap();
    let err = AnnotatedDepth::new("a", depth.clone(), labels, None).unwrap_err().to_string();
    assert!(err.contains("4x4") && err.contains("4x3"), "{err}");
    let empty = LabelImage::from_ids(4, 4, vec![0; 16]).unwrap();
    assert!(AnnotatedDepth::new("b", depth, empty, None).unwrap_err().to_string().contains("no instance"));
    let holes = DepthImage::from_metres(4, 4, vec![f32::NAN; 16]).unwrap();
    let labels = LabelImage::from_ids(4, 4, vec![1; 16]).unwrap();
    assert!(
        AnnotatedDepth::new("c", holes, labels, None).unwrap_err().to_string().contains("no valid pixel")
    );
}
