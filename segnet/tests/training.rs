//! Detector training: a small cascade learns a synthetic scene with exact boxes and masks, the exported model
//! finds its objects through the inference path, and an interrupted run resumes to the very same weights.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use heapscan_pointcloud::{ColorImage, Mask};
use heapscan_segnet::boxes::iou;
use heapscan_segnet::resize::InputTransform;
use heapscan_segnet::training::{Augment, Dataset, ModelConfig, Sample, StepOptions, TrainOptions, Trainer};
use heapscan_segnet::{Detector, DetectorOptions};

/// Box IoU each object's best detection of its class must reach after training on the scene.
const MIN_BOX_IOU: f32 = 0.7;
/// Mask IoU of the same detection.
const MIN_MASK_IOU: f64 = 0.7;

/// Discs (class 0) and squares (class 1) of flat colours on a grey floor with a little texture.
fn scene(
    width: usize,
    height: usize,
    objects: &[(usize, f32, f32, f32)],
) -> (ColorImage, Vec<Mask>, Vec<usize>) {
    let mut rgb: Vec<[u8; 3]> = (0..width * height)
        .map(|i| {
            let t = ((i * 7919) % 23) as u8;
            [110 + t, 110 + t, 105 + t]
        })
        .collect();
    let mut masks = Vec::new();
    let mut classes = Vec::new();
    for &(class, cx, cy, r) in objects {
        let mut m = Mask::new(width as u32, height as u32);
        for y in 0..height {
            for x in 0..width {
                let (dx, dy) = (x as f32 + 0.5 - cx, y as f32 + 0.5 - cy);
                let inside =
                    if class == 0 { dx * dx + dy * dy <= r * r } else { dx.abs() <= r && dy.abs() <= r };
                if inside {
                    m.set(x as u32, y as u32, true);
                    rgb[y * width + x] = if class == 0 { [220, 60, 40] } else { [40, 80, 210] };
                }
            }
        }
        masks.push(m);
        classes.push(class);
    }
    (ColorImage::from_pixels(width as u32, height as u32, rgb).unwrap(), masks, classes)
}

fn dataset() -> (Dataset, ColorImage, Vec<Mask>, Vec<usize>) {
    let (image, masks, classes) =
        scene(128, 96, &[(0, 30.0, 30.0, 15.0), (1, 90.0, 40.0, 14.0), (0, 70.0, 74.0, 13.0)]);
    let boxes = masks
        .iter()
        .map(|m| {
            let b = m.bounding_box().unwrap();
            [b.x0 as f32, b.y0 as f32, b.x1 as f32, b.y1 as f32]
        })
        .collect();
    let sample = Sample {
        rgb: heapscan_segnet::training::data::planes(&image),
        height: 96,
        width: 128,
        boxes,
        classes: classes.clone(),
        masks: masks.clone(),
    };
    (
        Dataset { class_names: vec!["disc".into(), "square".into()], samples: vec![sample] },
        image,
        masks,
        classes,
    )
}

fn tiny() -> ModelConfig {
    ModelConfig {
        classes: 2,
        widths: [8, 16, 16, 16],
        blocks: [1, 1, 1, 1],
        fpn_channels: 16,
        fc_features: 64,
        mask_convs: 1,
        mask_channels: 16,
        stages: 3,
        // Not mmdetection's 32: the exported model must carry its anchors for the detector to decode its RPN.
        anchor_size: 16.0,
    }
}

fn options(iterations: usize) -> TrainOptions {
    TrainOptions {
        iterations,
        learning_rate: 4e-3,
        warmup: 20,
        augment: Augment { flip: true, scale: (0.9, 1.1), colour: 0.1 },
        step: StepOptions {
            rpn_batch: 128,
            rpn_pre_nms_top_n: 300,
            rpn_post_nms_top_n: 300,
            roi_batch: 128,
            mask_rois: 16,
            ..StepOptions::default()
        },
        seed: 5,
        checkpoint_every: 1000,
        ..TrainOptions::default()
    }
}

#[test]
fn a_small_cascade_learns_a_scene_and_the_exported_model_finds_it() {
    let (data, image, masks, classes) = dataset();
    let mut trainer = Trainer::new(tiny(), data.class_names.clone(), options(250)).unwrap();
    let mut first = None;
    let summary = trainer
        .train(&data, None, |r| {
            first.get_or_insert(r.losses.total);
        })
        .unwrap();
    let first = first.unwrap();
    println!("loss {first:.3} → {:.3} in {:.1} s", summary.final_losses.total, summary.seconds);
    assert!(summary.final_losses.total < 0.3 * first, "{first} → {:?}", summary.final_losses);

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.safetensors");
    trainer.export(&path, 96, 128).unwrap();
    let meta = heapscan_segnet::checkpoint::detector_metadata(&path).unwrap().unwrap();
    assert_eq!(meta.class_names, ["disc", "square"]);
    let options = DetectorOptions {
        transform: InputTransform { min_size: 96, max_size: 128, ..Default::default() },
        ..Default::default()
    };
    let detector = Detector::load(&path, options).unwrap();
    assert_eq!(detector.conventions().anchors.sizes, [16.0, 32.0, 64.0, 128.0, 256.0]);
    let detections = detector.detect(&image).unwrap();
    for (k, (mask, class)) in masks.iter().zip(&classes).enumerate() {
        let b = mask.bounding_box().unwrap();
        let truth = [b.x0 as f32, b.y0 as f32, b.x1 as f32, b.y1 as f32];
        let best = detections
            .iter()
            .filter(|d| d.class_index == *class && d.score > 0.5)
            .max_by(|a, b| iou(&a.bbox, &truth).total_cmp(&iou(&b.bbox, &truth)))
            .unwrap_or_else(|| panic!("object {k}: no confident detection of class {class}"));
        let box_iou = iou(&best.bbox, &truth);
        let mask_iou = best.mask.as_ref().unwrap().binarise(0.5, 128, 96).iou(mask).unwrap();
        println!("object {k}: score {:.2}, box IoU {box_iou:.3}, mask IoU {mask_iou:.3}", best.score);
        assert!(box_iou >= MIN_BOX_IOU && mask_iou >= MIN_MASK_IOU, "object {k}: {box_iou} {mask_iou}");
    }
}

#[test]
fn an_interrupted_run_resumes_to_the_same_weights() {
    let (data, ..) = dataset();
    let dir = tempfile::tempdir().unwrap();
    let whole = {
        let mut t = Trainer::new(tiny(), data.class_names.clone(), options(6)).unwrap();
        t.train(&data, None, |_| {}).unwrap();
        t
    };
    let ckpt = dir.path().join("run.ckpt.safetensors");
    let mut first =
        Trainer::new(tiny(), data.class_names.clone(), TrainOptions { checkpoint_every: 3, ..options(6) })
            .unwrap();
    first.train_for(&data, Some(&ckpt), 4, |_| {}).unwrap();
    // "Interrupted" after step 4: the checkpoint holds step 3.
    drop(first);
    let mut resumed = Trainer::resume(&ckpt, None).unwrap();
    assert_eq!(resumed.steps(), 3);
    resumed.train(&data, Some(&ckpt), |_| {}).unwrap();
    assert_eq!(resumed.steps(), 6);
    for (name, var) in whole.model().vars() {
        let other = &resumed.model().vars()[name];
        let a = var.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = other.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(a, b, "{name} differs after resuming");
    }
    // Not a checkpoint: a clear error naming the file.
    let model = dir.path().join("model.safetensors");
    whole.export(&model, 96, 128).unwrap();
    let err = Trainer::resume(&model, None).unwrap_err().to_string();
    assert!(err.contains("model.safetensors") && err.contains("not a heapscan training checkpoint"), "{err}");
}

#[test]
fn bad_training_data_gets_clear_errors() {
    use heapscan_pointcloud::coco::{
        CocoAnnotation, CocoCategory, CocoDataset, CocoImage, RleCounts, Segmentation,
    };
    let dir = tempfile::tempdir().unwrap();
    let (image, masks, classes) = scene(64, 48, &[(0, 20.0, 20.0, 8.0), (1, 44.0, 30.0, 7.0)]);
    image.write_png(&dir.path().join("a.png")).unwrap();
    let good = CocoDataset {
        info: None,
        images: vec![CocoImage { id: 1, file_name: "a.png".into(), width: 64, height: 48 }],
        annotations: masks
            .iter()
            .zip(&classes)
            .enumerate()
            .map(|(i, (m, c))| CocoAnnotation::from_mask(i as u64 + 1, 1, *c as u64 + 1, m))
            .collect(),
        categories: ["disc", "square"]
            .iter()
            .enumerate()
            .map(|(i, n)| CocoCategory {
                id: i as u64 + 1,
                name: n.to_string(),
                supercategory: String::new(),
            })
            .collect(),
    };
    let coco = dir.path().join("coco.json");
    good.write(&coco).unwrap();
    let data = Dataset::from_coco(&coco, dir.path()).unwrap();
    assert_eq!(data.class_names, ["disc", "square"]);
    assert_eq!(data.samples[0].classes, [0, 1]);
    // The boxes are the masks' pixel extents.
    let b = masks[0].bounding_box().unwrap();
    assert_eq!(data.samples[0].boxes[0], [b.x0 as f32, b.y0 as f32, b.x1 as f32, b.y1 as f32]);

    let error_of = |edit: &dyn Fn(&mut CocoDataset)| {
        let mut c = good.clone();
        edit(&mut c);
        let path = dir.path().join("bad.json");
        c.write(&path).unwrap();
        Dataset::from_coco(&path, dir.path()).unwrap_err().to_string()
    };
    let e = error_of(&|c| c.images[0].file_name = "missing.png".into());
    assert!(e.contains("missing.png"), "{e}");
    // An image file of another size than the COCO file says.
    scene(32, 24, &[]).0.write_png(&dir.path().join("small.png")).unwrap();
    let e = error_of(&|c| c.images[0].file_name = "small.png".into());
    assert!(e.contains("small.png") && e.contains("32×24") && e.contains("64×48"), "{e}");
    let e = error_of(&|c| {
        c.annotations[0].segmentation =
            Segmentation::Rle { size: [48, 64], counts: RleCounts::Compressed("\u{7f}".into()) }
    });
    assert!(e.contains("bad.json") && e.contains("annotation 1"), "{e}");
    let e = error_of(&|c| c.categories.truncate(1));
    assert!(e.contains("bad.json"), "{e}");
    // A data set of other classes than the model's.
    let mut trainer = Trainer::new(tiny(), vec!["disc".into(), "cube".into()], options(1)).unwrap();
    let e = trainer.train(&data, None, |_| {}).unwrap_err().to_string();
    assert!(e.contains("square") && e.contains("cube"), "{e}");
}

#[test]
fn fine_tuning_keeps_the_weights_and_renews_the_class_heads() {
    let (data, ..) = dataset();
    let dir = tempfile::tempdir().unwrap();
    let mut base = Trainer::new(tiny(), data.class_names.clone(), options(3)).unwrap();
    base.train(&data, None, |_| {}).unwrap();
    let path = dir.path().join("base.safetensors");
    base.export(&path, 96, 128).unwrap();
    let same = |a: &candle_core::Tensor, b: &candle_core::Tensor| {
        let d = (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap();
        d.to_scalar::<f32>().unwrap() < 1e-6
    };
    // Same classes: every weight comes back (the trunk through its identity BatchNorms).
    let (again, fresh) = Trainer::fine_tune(&path, data.class_names.clone(), options(3)).unwrap();
    assert!(fresh.is_empty(), "{fresh:?}");
    assert_eq!(again.model().config(), base.model().config());
    for (name, var) in base.model().vars() {
        assert!(same(var.as_tensor(), again.model().vars()[name].as_tensor()), "{name}");
    }
    // Three classes: the classifiers and mask logits of the three stages start afresh, the rest is kept.
    let names = vec!["disc".into(), "square".into(), "ring".into()];
    let (tuned, fresh) = Trainer::fine_tune(&path, names, options(3)).unwrap();
    assert_eq!(tuned.model().config().classes, 3);
    assert_eq!(fresh.len(), 12, "{fresh:?}");
    assert!(fresh.iter().all(|n| n.contains(".cls.") || n.contains(".logits.")), "{fresh:?}");
    for (name, var) in base.model().vars().iter().filter(|(n, _)| !fresh.contains(n)) {
        assert!(same(var.as_tensor(), tuned.model().vars()[name].as_tensor()), "{name}");
    }
}
