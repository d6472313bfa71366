//! The `heapscan` binary end to end on the stage commands: surface reconstruction and few-shot segmentation.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use std::path::Path;

use common::{heapscan, small_rgbd};

#[test]
fn mesh_reconstructs_clouds_and_refuses_clouds_without_normals() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let shapes = tmp.path().join("shapes");
    let s = |p: &Path| p.to_str().expect("utf-8").to_string();
    assert!(heapscan(&["fixtures", "shapes", "--out", &s(&shapes), "--points", "3000"]).status.success());
    let cloud = s(&shapes.join("sphere_cloud.ply"));
    let (poisson, png) = (tmp.path().join("sphere.obj"), tmp.path().join("sphere.png"));
    let o = heapscan(&[
        "--json",
        "mesh",
        "--cloud",
        &cloud,
        "--method",
        "poisson",
        "--depth",
        "6",
        "--out",
        &s(&poisson),
        "--render",
        &s(&png),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(v["report"]["topology"]["watertight"], true, "{v}");
    let volume = v["report"]["volume_m3"].as_f64().expect("volume");
    let exact = 4.0 / 3.0 * std::f64::consts::PI * 0.125;
    assert!((volume / exact - 1.0).abs() < 0.01, "{volume} vs {exact}");
    // The file holds what was reported, and the picture is a PNG.
    let o = heapscan(&["--json", "measure", "--mesh", &s(&poisson)]);
    let m: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert!((m[0]["report"]["volume_m3"].as_f64().expect("volume") / volume - 1.0).abs() < 1e-6);
    assert_eq!(&std::fs::read(&png).expect("png")[1..4], b"PNG");
    let bpa = tmp.path().join("sphere_bpa.ply");
    let o = heapscan(&["--json", "mesh", "--cloud", &cloud, "--method", "bpa", "--out", &s(&bpa)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert!(v["report"]["topology"]["faces"].as_u64().expect("faces") > 4000, "{v}");
    // A cloud without normals (the mesh's own vertices) is refused, and nothing is written.
    let bare = tmp.path().join("bare.ply");
    let o = heapscan(&["convert", &s(&shapes.join("sphere.ply")), &s(&bare)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let never = tmp.path().join("never.ply");
    let o = heapscan(&["mesh", "--cloud", &s(&bare), "--out", &s(&never)]);
    assert!(!o.status.success() && !never.exists());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("no normals"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let o = heapscan(&["mesh", "--cloud", &cloud, "--depth", "0", "--out", &s(&never)]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("depth"));
}

#[test]
fn geodesic_trains_segments_evaluates_and_names_bad_files() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let s = |p: &Path| p.to_str().expect("utf-8").to_string();
    let scenes = tmp.path().join("taro");
    let args = [
        "fixtures",
        "bin",
        "--out",
        &s(&scenes),
        "--class",
        "taro",
        "--count",
        "3",
        "--width",
        "320",
        "--height",
        "240",
        "--items-min",
        "8",
        "--items-max",
        "12",
    ];
    assert!(heapscan(&args).status.success());
    let model = tmp.path().join("taro.safetensors");
    let o = heapscan(&[
        "--json",
        "geodesic",
        "train",
        "--scenes",
        &s(&scenes),
        "--images",
        "2",
        "--epochs",
        "40",
        "--out",
        &s(&model),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(v["images"], 2);
    let scene = scenes.join("scene_0003");
    let out = tmp.path().join("seg");
    let o = heapscan(&[
        "--json",
        "geodesic",
        "segment",
        "--model",
        &s(&model),
        "--depth",
        &s(&scene.join("depth.png")),
        "--intrinsics",
        &s(&scene.join("intrinsics.json")),
        "--out",
        &s(&out),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let instances = v["instances"].as_array().expect("instances");
    assert!(!instances.is_empty() && instances[0]["pick_point_cam"].is_array(), "{v}");
    for f in ["labels.png", "instances.json", "overlay.png"] {
        assert!(out.join(f).exists(), "{f}");
    }
    let o = heapscan(&["--json", "geodesic", "eval", "--model", &s(&model), "--scenes", &s(&scene)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let methods: Vec<&str> =
        v.as_array().expect("reports").iter().filter_map(|r| r["method"].as_str()).collect();
    assert_eq!(methods, ["geodesic", "kmeans", "gmm"]);
    // One ablation: a run per normalisation, each trained on one image.
    let o = heapscan(&[
        "--json",
        "geodesic",
        "ablate",
        "--train",
        &s(&scenes),
        "--test",
        &s(&scene),
        "--vary",
        "normalisation",
        "--images",
        "1",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let runs: Vec<&str> = v.as_array().expect("runs").iter().filter_map(|r| r["run"].as_str()).collect();
    assert_eq!(runs, ["normalisation raw", "normalisation start", "normalisation chord"]);
    // Each run was trained and scored: a mean IoU of the segmented instances, at least one of them.
    for r in v.as_array().expect("runs") {
        assert!(r["instances"].as_u64().is_some_and(|n| n > 0), "{r}");
        assert!(r["mean_iou"].as_f64().is_some_and(|x| x > 0.0 && x <= 1.0), "{r}");
    }
    // A model file that is not one, and labels of another size: errors that name the file.
    let junk = tmp.path().join("junk.safetensors");
    std::fs::write(&junk, b"junk").expect("write");
    let o = heapscan(&[
        "geodesic",
        "segment",
        "--model",
        &s(&junk),
        "--depth",
        &s(&scene.join("depth.png")),
        "--out",
        &s(&out),
    ]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("junk.safetensors"));
    let small = tmp.path().join("small");
    small_rgbd(&small);
    let bad = scenes.join("scene_0001");
    std::fs::copy(small.join("scene_0001/labels.png"), bad.join("labels.png")).expect("copy");
    let o = heapscan(&[
        "geodesic",
        "train",
        "--scenes",
        &s(&bad),
        "--out",
        &s(&tmp.path().join("x.safetensors")),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("scene_0001") && err.contains("160x120"), "{err}");
}
