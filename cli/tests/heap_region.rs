//! `heapscan heap-region` end to end on a small `heap` fixture: find (edge density), train and use the MLP,
//! evaluate, and clear errors for a missing or wrong model.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use std::path::Path;

use common::heapscan;

fn s(p: &Path) -> String {
    p.to_str().expect("utf-8").to_string()
}

#[test]
fn heap_region_finds_trains_and_evaluates() {
    let tmp = tempfile::tempdir().unwrap();
    let set = tmp.path().join("heap");
    let o = heapscan(&[
        "fixtures",
        "heap",
        "--out",
        &s(&set),
        "--seed",
        "3",
        "--width",
        "320",
        "--height",
        "240",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(set.join("truth/heap_masks/IMG_0001.png").exists());
    let found = tmp.path().join("found");
    let o = heapscan(&[
        "--json",
        "heap-region",
        "find",
        "--images",
        &s(&set.join("images")),
        "--method",
        "edges",
        "--out",
        &s(&found),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["photos"].as_array().unwrap().len(), 8);
    assert!(found.join("boxes.json").exists());
    let model = tmp.path().join("mlp.safetensors");
    let o = heapscan(&[
        "--json",
        "heap-region",
        "train",
        "--sets",
        &s(&set),
        "--method",
        "mlp",
        "--epochs",
        "2",
        "--out",
        &s(&model),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = heapscan(&[
        "--json",
        "heap-region",
        "eval",
        "--sets",
        &s(&set),
        "--method",
        "mlp",
        "--model",
        &s(&model),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["photos"], 8);
    let iou = v["mean_iou"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&iou));
    // No model for a learned finder; a model of the other kind.
    let o = heapscan(&[
        "heap-region",
        "find",
        "--images",
        &s(&set.join("images")),
        "--method",
        "cnn",
        "--out",
        &s(&found),
    ]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--model"));
    let o = heapscan(&[
        "heap-region",
        "find",
        "--images",
        &s(&set.join("images")),
        "--method",
        "cnn",
        "--model",
        &s(&model),
        "--out",
        &s(&found),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("mlp.safetensors") && err.contains("not a box-regression CNN"),
        "{err}"
    );
}
