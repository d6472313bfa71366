//! `heapscan detect train` on a small `rgbd` fixture: a model that `detect` loads with its own classes and input
//! size, a checkpoint that `--resume` continues from, and clear errors for a COCO file naming a missing image.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use std::path::Path;

use common::heapscan;

fn s(p: &Path) -> String {
    p.to_str().expect("utf-8").to_string()
}

#[test]
fn train_writes_a_loadable_model_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("rgbd");
    let o = heapscan(&[
        "fixtures",
        "rgbd",
        "--out",
        &s(&data),
        "--seed",
        "3",
        "--count",
        "2",
        "--width",
        "160",
        "--height",
        "120",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let coco = s(&data.join("coco.json"));
    let model = tmp.path().join("model.safetensors");
    let train = |iterations: &str, resume: bool| {
        let mut args = vec![
            "--json",
            "detect",
            "train",
            "--coco",
            &coco,
            "--out",
            model.to_str().unwrap(),
            "--iterations",
            iterations,
            "--checkpoint-every",
            "2",
            "--widths",
            "8,8,8,8",
            "--fpn-channels",
            "16",
        ];
        if resume {
            args.push("--resume");
        }
        let o = heapscan(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()
    };
    let first = train("3", false);
    assert_eq!(first["summary"]["steps"], 3);
    assert_eq!(first["classes"], serde_json::json!(["carrot", "taro", "chicken", "fried_food"]));
    assert_eq!((first["min_size"].as_u64(), first["max_size"].as_u64()), (Some(120), Some(160)));
    let again = train("5", true);
    assert_eq!(again["summary"]["resumed_from"], 3);
    assert_eq!(again["summary"]["steps"], 5);

    // detect takes the classes and the input size from the model.
    let out = tmp.path().join("det");
    let o = heapscan(&[
        "--json",
        "detect",
        "--model",
        model.to_str().unwrap(),
        "--image",
        &s(&data),
        "--coco",
        &coco,
        "--out",
        &s(&out),
        "--no-overlay",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["classes"], 4);
    assert_eq!(report["images"].as_array().unwrap().len(), 2);
    assert!(out.join("detections.json").is_file());

    // A COCO file naming an image that is not there.
    let bad = tmp.path().join("bad.json");
    let text =
        std::fs::read_to_string(data.join("coco.json")).unwrap().replace("scene_0002/color.png", "gone.png");
    std::fs::write(&bad, text).unwrap();
    let o = heapscan(&["detect", "train", "--coco", &s(&bad), "--images", &s(&data), "--out", &s(&model)]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("gone.png"), "{err}");
}
