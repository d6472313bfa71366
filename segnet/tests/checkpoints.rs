//! Checkpoint reading: safetensors and both torchvision key generations give the same detector; files that do
//! not fit give errors that name the file and the keys.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use candle_core::Tensor;
use heapscan_pointcloud::ColorImage;
use heapscan_segnet::resize::InputTransform;
use heapscan_segnet::{Detector, DetectorOptions, Error};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

fn goldens() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../ci/segnet_parity/goldens")
}

fn options() -> DetectorOptions {
    DetectorOptions {
        transform: InputTransform { min_size: 192, max_size: 1000, ..Default::default() },
        ..Default::default()
    }
}

fn torchvision_tensors() -> HashMap<String, Tensor> {
    candle_core::pickle::read_all(goldens().join("torchvision_maskrcnn.pth")).unwrap().into_iter().collect()
}

fn save(dir: &Path, name: &str, tensors: &HashMap<String, Tensor>) -> PathBuf {
    let path = dir.join(name);
    candle_core::safetensors::save(tensors, &path).unwrap();
    path
}

fn image() -> ColorImage {
    ColorImage::read(&goldens().join("image.png")).unwrap()
}

fn summary(d: &Detector) -> Vec<(usize, [f32; 4], f32)> {
    d.detect(&image()).unwrap().into_iter().map(|x| (x.class_index, x.bbox, x.score)).collect()
}

#[test]
fn safetensors_and_old_torchvision_keys_give_the_same_detections() {
    let dir = tempfile::tempdir().unwrap();
    let reference = summary(&Detector::load(&goldens().join("torchvision_maskrcnn.pth"), options()).unwrap());
    assert_eq!(reference.len(), 100);
    let tensors = torchvision_tensors();
    let st = save(dir.path(), "model.safetensors", &tensors);
    assert_eq!(summary(&Detector::load(&st, options()).unwrap()), reference);
    // torchvision before 0.13 named the RPN conv and the mask convs differently, and the FPN blocks without `.0`.
    let renamed: HashMap<String, Tensor> = tensors
        .into_iter()
        .map(|(k, t)| {
            let k = k
                .replace("rpn.head.conv.0.0.", "rpn.head.conv.")
                .replace("backbone.fpn.inner_blocks.0.0.", "backbone.fpn.inner_blocks.0.");
            let k = match k.strip_prefix("roi_heads.mask_head.") {
                Some(rest) => {
                    let (i, tail) = rest.split_once('.').unwrap();
                    let i: usize = i.parse().unwrap();
                    format!("roi_heads.mask_head.mask_fcn{}.{}", i + 1, tail.strip_prefix("0.").unwrap())
                }
                None => k,
            };
            (k, t)
        })
        .collect();
    assert!(renamed.contains_key("roi_heads.mask_head.mask_fcn4.weight"));
    let old = save(dir.path(), "old.safetensors", &renamed);
    assert_eq!(summary(&Detector::load(&old, options()).unwrap()), reference);
}

#[test]
fn missing_unexpected_and_misshaped_weights_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let mut tensors = torchvision_tensors();
    tensors.remove("roi_heads.box_head.fc6.weight");
    let path = save(dir.path(), "missing.safetensors", &tensors);
    let err = Detector::load(&path, options()).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, Error::KeyMismatch { .. }), "{msg}");
    assert!(msg.contains("missing.safetensors") && msg.contains("roi_heads.box_head.fc6.weight"), "{msg}");

    let mut tensors = torchvision_tensors();
    tensors.insert(
        "roi_heads.keypoint_head.0.weight".into(),
        Tensor::zeros(3, candle_core::DType::F32, &candle_core::Device::Cpu).unwrap(),
    );
    let path = save(dir.path(), "extra.safetensors", &tensors);
    let msg = Detector::load(&path, options()).unwrap_err().to_string();
    assert!(msg.contains("unexpected keys") && msg.contains("roi_heads.keypoint_head.0.weight"), "{msg}");

    let mut tensors = torchvision_tensors();
    let key = "backbone.body.layer2.0.bn1.running_var";
    tensors.insert(key.into(), Tensor::ones(5, candle_core::DType::F32, &candle_core::Device::Cpu).unwrap());
    let path = save(dir.path(), "shape.safetensors", &tensors);
    let err = Detector::load(&path, options()).unwrap_err();
    assert!(matches!(&err, Error::WeightShape { name, .. } if name == key), "{err}");
}

#[test]
fn other_architectures_truncated_and_wrong_type_files_fail_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    // A classifier's state dict.
    let mut other = HashMap::new();
    other.insert(
        "encoder.layer.0.weight".to_string(),
        Tensor::zeros((4, 4), candle_core::DType::F32, &candle_core::Device::Cpu).unwrap(),
    );
    let path = save(dir.path(), "bert.safetensors", &other);
    let msg = Detector::load(&path, options()).unwrap_err().to_string();
    assert!(msg.contains("bert.safetensors") && msg.contains("neither torchvision"), "{msg}");
    // Truncated checkpoints, both formats.
    for (name, src) in [
        ("cut.pth", goldens().join("torchvision_maskrcnn.pth")),
        ("cut.safetensors", save(dir.path(), "full.safetensors", &torchvision_tensors())),
    ] {
        let bytes = std::fs::read(src).unwrap();
        let cut = dir.path().join(name);
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let err = Detector::load(&cut, options()).unwrap_err();
        assert!(matches!(err, Error::Checkpoint { .. }), "{name}: {err}");
        assert!(err.to_string().contains(name));
    }
    // A PNG named like a checkpoint; a missing file.
    let fake = dir.path().join("model.pth");
    std::fs::copy(goldens().join("image.png"), &fake).unwrap();
    assert!(matches!(Detector::load(&fake, options()), Err(Error::Checkpoint { .. })));
    assert!(matches!(Detector::load(&dir.path().join("none.pth"), options()), Err(Error::Checkpoint { .. })));
}

#[test]
fn zero_detections_bad_images_and_bad_options() {
    let path = goldens().join("mmdet_cascade.pth");
    let strict = DetectorOptions { score_threshold: 1.0, ..options() };
    let d = Detector::load(&path, strict).unwrap();
    assert!(d.detect(&image()).unwrap().is_empty());
    let tiny = ColorImage::from_pixels(1, 1, vec![[0, 0, 0]]).unwrap();
    assert!(matches!(d.detect(&tiny), Err(Error::InvalidImage { .. })));
    let bad = DetectorOptions { nms_threshold: 1.5, ..options() };
    assert!(matches!(Detector::load(&path, bad), Err(Error::InvalidOption { .. })));
}

#[test]
fn mmdetection_class_names_come_from_the_checkpoint_meta() {
    let names = heapscan_segnet::checkpoint::class_names(&goldens().join("mmdet_cascade.pth"));
    assert_eq!(names, Some(vec!["egg".to_string(), "rice".into(), "fish".into()]));
    assert_eq!(heapscan_segnet::checkpoint::class_names(&goldens().join("torchvision_maskrcnn.pth")), None);
    assert_eq!(heapscan_segnet::checkpoint::class_names(&goldens().join("image.png")), None);
}

#[test]
fn anchor_sizes_in_a_models_metadata_are_applied_and_checked() {
    let tensors: HashMap<String, Tensor> =
        candle_core::pickle::read_all_with_key(goldens().join("mmdet_cascade.pth"), Some("state_dict"))
            .unwrap()
            .into_iter()
            .collect();
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, sizes: serde_json::Value| {
        let meta = serde_json::json!({"class_names": ["egg", "rice", "fish"], "min_size": 192, "max_size": 1000,
                                      "anchor_sizes": sizes});
        let meta = HashMap::from([(heapscan_segnet::checkpoint::DETECTOR_KEY.to_string(), meta.to_string())]);
        let path = dir.path().join(name);
        let bytes = safetensors::serialize(tensors.iter().map(|(n, t)| (n.as_str(), t)), Some(meta)).unwrap();
        std::fs::write(&path, bytes).unwrap();
        path
    };
    let plain = save(dir.path(), "plain.safetensors", &tensors);
    let default = Detector::load(&plain, options()).unwrap();
    assert_eq!(default.conventions().anchors.sizes, [32.0, 64.0, 128.0, 256.0, 512.0]);
    let small =
        Detector::load(&write("small.safetensors", serde_json::json!([16, 32, 64, 128, 256])), options())
            .unwrap();
    assert_eq!(small.conventions().anchors.sizes, [16.0, 32.0, 64.0, 128.0, 256.0]);
    // Other anchors decode the same RPN outputs into other proposals, hence other detections.
    assert_ne!(summary(&small), summary(&default));
    for (name, sizes) in [
        ("two.safetensors", serde_json::json!([16, 32])),
        ("neg.safetensors", serde_json::json!([-1, 2, 4, 8, 16])),
    ] {
        let path = write(name, sizes);
        let e = Detector::load(&path, options()).unwrap_err().to_string();
        assert!(e.contains(name) && e.contains("anchor"), "{e}");
    }
}

/// A PyTorch zip checkpoint holding `pickle` as its `data.pkl` and `storage` as tensor storage `0`.
fn write_pth(path: &Path, pickle: &[u8], storage: &[u8]) {
    use std::io::Write;
    let mut zip = zip::ZipWriter::new(std::fs::File::create(path).unwrap());
    let stored = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    zip.start_file("archive/data.pkl", stored).unwrap();
    zip.write_all(pickle).unwrap();
    zip.start_file("archive/data/0", stored).unwrap();
    zip.write_all(storage).unwrap();
    zip.finish().unwrap();
}

/// The pickle of `{"w": tensor}` whose shape is `rows × cols` over a float storage `0` of `numel` elements.
fn one_tensor_pickle(rows: u32, cols: u32, numel: u8) -> Vec<u8> {
    let mut p = vec![0x80, 2, b'}', b'(', b'X', 1, 0, 0, 0, b'w'];
    p.extend(b"ctorch._utils\n_rebuild_tensor_v2\n(");
    p.extend(b"(X\x07\x00\x00\x00storagectorch\nFloatStorage\nX\x01\x00\x00\x000X\x03\x00\x00\x00cpuK");
    p.extend([numel, b't', b'Q', b'K', 0, b'J']);
    p.extend(rows.to_le_bytes());
    p.push(b'J');
    p.extend(cols.to_le_bytes());
    p.extend([0x86, b'J']);
    p.extend(cols.to_le_bytes());
    p.extend([b'K', 1, 0x86, 0x89]);
    p.extend(b"ccollections\nOrderedDict\n)R");
    p.extend([b't', b'R', b'u', b'.']);
    p
}

#[test]
fn hostile_pytorch_pickles_are_refused_before_they_are_built() {
    let dir = tempfile::tempdir().unwrap();
    // Lists nested 200,000 deep: candle's recursive reader used to overflow the stack.
    let mut deep = vec![0x80, 2];
    deep.extend(std::iter::repeat_n(b']', 200_000));
    deep.extend(std::iter::repeat_n(b'a', 199_999));
    deep.push(b'.');
    let path = dir.path().join("deep.pth");
    write_pth(&path, &deep, &[]);
    let e = Detector::load(&path, options()).unwrap_err().to_string();
    assert!(e.contains("deep.pth") && e.contains("256 deep"), "{e}");
    assert_eq!(heapscan_segnet::checkpoint::class_names(&path), None);

    // A tensor whose shape claims 10^10 floats over a storage of 4: refused before the allocation.
    let path = dir.path().join("huge.pth");
    write_pth(&path, &one_tensor_pickle(100_000, 100_000, 4), &[0; 16]);
    let e = heapscan_segnet::Weights::read(&path).unwrap_err().to_string();
    assert!(e.contains("huge.pth") && e.contains("overruns"), "{e}");
    // The same file with a 2 × 2 shape reads: the check does not refuse honest tensors.
    let path = dir.path().join("fine.pth");
    write_pth(&path, &one_tensor_pickle(2, 2, 4), &[0; 16]);
    let e = heapscan_segnet::Weights::read(&path).unwrap_err().to_string();
    assert!(e.contains("neither torchvision"), "read, then refused for its keys only: {e}");
}

#[test]
fn a_models_metadata_that_cannot_be_read_or_asks_for_huge_inputs_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let tensors = torchvision_tensors();
    let write = |name: &str, meta: &str| {
        let meta = HashMap::from([(heapscan_segnet::checkpoint::DETECTOR_KEY.to_string(), meta.to_string())]);
        let path = dir.path().join(name);
        let bytes = safetensors::serialize(tensors.iter().map(|(n, t)| (n.as_str(), t)), Some(meta)).unwrap();
        std::fs::write(&path, bytes).unwrap();
        path
    };
    let good = r#"{"class_names": ["a", "b"], "min_size": 240, "max_size": 320}"#;
    let meta = heapscan_segnet::checkpoint::detector_metadata(&write("good.safetensors", good)).unwrap();
    assert_eq!(meta.map(|m| m.min_size), Some(240));
    for (name, meta, needle) in [
        ("huge.safetensors", r#"{"class_names": ["a"], "min_size": 100000, "max_size": 100000}"#, "4096"),
        ("inverted.safetensors", r#"{"class_names": ["a"], "min_size": 400, "max_size": 300}"#, "min_size"),
        (
            "twice.safetensors",
            r#"{"class_names": ["a", "a"], "min_size": 240, "max_size": 320}"#,
            "both named",
        ),
        ("broken.safetensors", r#"{"class_names": ["a"], "min_size": 2"#, "heapscan.detector"),
    ] {
        let path = write(name, meta);
        let e = heapscan_segnet::checkpoint::detector_metadata(&path).unwrap_err().to_string();
        assert!(e.contains(name) && e.contains(needle), "{e}");
        let e = Detector::load(&path, options()).unwrap_err().to_string();
        assert!(e.contains(name) && e.contains(needle), "{e}");
    }
    // A safetensors file from elsewhere has no metadata, which is not an error.
    let plain = save(dir.path(), "plain.safetensors", &tensors);
    assert_eq!(heapscan_segnet::checkpoint::detector_metadata(&plain).unwrap(), None);
}
