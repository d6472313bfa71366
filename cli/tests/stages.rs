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
    // Over the frames with the picks streamed live: the first pose of each frame's /grasp_poses is that frame's
    // first pick point, and the recording holds the same messages.
    let picked = tmp.path().join("picked");
    let mcap = tmp.path().join("picks.mcap");
    let (child, addr) = common::spawn_live(&[
        "--json",
        "geodesic",
        "segment",
        "--model",
        &s(&model),
        "--frames",
        &s(&scenes),
        "--out",
        &s(&picked),
        "--mcap",
        &s(&mcap),
        "--live",
        "127.0.0.1:0",
        "--wait-clients",
        "1",
    ]);
    let heard = common::listen(&addr);
    let o = child.wait_with_output().expect("wait");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(v["frames"], 3, "{v}");
    assert!(heard.len() >= 2 && v["live"]["clients"][0]["frames_sent"].as_u64() >= Some(2), "{v}");
    for (k, topics) in heard.values().enumerate() {
        let (schema, poses) = &topics["/grasp_poses"];
        assert_eq!(schema, "geometry_msgs/msg/PoseArray");
        let mut r = heapscan_pointcloud::ros2::CdrReader::new(poses).expect("CDR");
        let (_, _, _) = (r.i32().expect("sec"), r.u32().expect("nanosec"), r.string().expect("frame"));
        assert!(r.u32().expect("count") > 0);
        let first = [r.f64().expect("x"), r.f64().expect("y"), r.f64().expect("z")];
        // The frames heard are the last ones (the fixed topics are advertised before the first frame, so
        // usually all three; the cloud topic comes with the first frame, so its messages from the next).
        let frame = &v["per_frame"][3 - heard.len() + k];
        let pick: Vec<f64> =
            frame["pick_point_cam"].as_array().expect("pick").iter().filter_map(|x| x.as_f64()).collect();
        assert_eq!(first.to_vec(), pick, "{frame}");
        assert!(topics.contains_key("/overlay"));
        assert!(k == 0 || topics.keys().any(|t| t.starts_with("/pointcloud_")), "{:?}", topics.keys());
        let dir = picked.join(frame["frame"].as_str().expect("name"));
        assert!(dir.join("labels.png").exists() && dir.join("instances.json").exists());
    }
    assert_eq!(&std::fs::read(&mcap).expect("recording")[..5], b"\x89MCAP");
    let o = heapscan(&["--json", "geodesic", "eval", "--model", &s(&model), "--scenes", &s(&scene)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let methods: Vec<&str> =
        v.as_array().expect("reports").iter().filter_map(|r| r["method"].as_str()).collect();
    assert_eq!(methods, ["geodesic", "kmeans", "gmm", "watershed"]);
    // The presets and the mask shape are options; a preset's parts can be overridden.
    for extra in [&["--preset", "paper"][..], &["--preset", "fast", "--mask", "star", "--endpoints", "300"]] {
        let mut args = vec!["--json", "geodesic", "eval", "--method", "geodesic", "--model"];
        let (m, sc) = (s(&model), s(&scene));
        args.extend([m.as_str(), "--scenes", sc.as_str()]);
        args.extend(extra);
        let o = heapscan(&args);
        assert!(o.status.success(), "{extra:?}: {}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
        assert!(v[0]["mean_iou"].as_f64().is_some_and(|x| x > 0.0 && x <= 1.0), "{extra:?}: {v}");
    }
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

/// `heapscan sfm` on 640×480 renders: loose bounds (the fixture-scale figures are in BENCHMARKS.md).
const SMALL_SFM_ROTATION_DEG: f64 = 3.0;
/// Camera-centre error after alignment as a share of the scene, at 640×480.
const SMALL_SFM_CENTRE_SHARE: f64 = 0.01;
/// The default keypoint refinement brings the rotation error below this share of the one `--no-refine` gives
/// (measured 0.071° against 0.615° at 640 × 480).
const REFINED_ROTATION_SHARE: f64 = 0.5;

#[test]
fn sfm_registers_a_heap_walk_and_explains_what_it_cannot_use() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let s = |p: &Path| p.to_str().expect("utf-8").to_string();
    let heap = tmp.path().join("heap");
    let args = ["fixtures", "heap", "--out", &s(&heap), "--seed", "5", "--width", "640", "--height", "480"];
    assert!(heapscan(&args).status.success());
    let images = heap.join("images");
    // A corrupted photo among the good ones is reported by name and skipped.
    std::fs::write(images.join("IMG_0099.jpg"), [0xFFu8, 0xD8, 0xFF, 0xE1, 0x00]).expect("write");
    let model = tmp.path().join("model");
    let o = heapscan(&[
        "--json",
        "sfm",
        "--images",
        &s(&images),
        "--out",
        &s(&model),
        "--truth",
        &s(&heap.join("truth")),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("IMG_0099.jpg"));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(v["summary"]["registered"], 8, "{v}");
    assert_eq!(v["scale"]["source"], "gps");
    let c = &v["comparison"];
    assert!(c["rotation_error_mean_deg"].as_f64().expect("rotation") < SMALL_SFM_ROTATION_DEG, "{c}");
    let share = c["centre_error_mean"].as_f64().expect("centre") / c["scene_size"].as_f64().expect("size");
    assert!(share < SMALL_SFM_CENTRE_SHARE, "{c}");
    // The COLMAP model reads back with the points it reported.
    let o = heapscan(&["--json", "info", &s(&model)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let info: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(info[0]["images"], 8);
    assert_eq!(info[0]["points"], v["summary"]["points"]);
    for f in ["cameras.txt", "images.txt", "points3D.txt", "points3D.ply", "report.json"] {
        assert!(model.join(f).exists(), "{f} missing");
    }
    // With the keypoints where SIFT put them, not in sub-pixel agreement along each track, the cameras come out
    // farther from the truth.
    assert!(v["summary"]["refined"]["moved"].as_u64().is_some_and(|n| n > 100), "{}", v["summary"]);
    let plain_model = tmp.path().join("plain");
    let (im, pm, truth) = (s(&images), s(&plain_model), s(&heap.join("truth")));
    let o = heapscan(&["--json", "sfm", "--images", &im, "--out", &pm, "--truth", &truth, "--no-refine"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let plain: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(plain["summary"]["registered"], 8, "{plain}");
    assert_eq!(plain["summary"]["refined"]["moved"], 0, "{}", plain["summary"]);
    let rotation =
        |v: &serde_json::Value| v["comparison"]["rotation_error_mean_deg"].as_f64().expect("rotation");
    assert!(
        rotation(&v) < REFINED_ROTATION_SHARE * rotation(&plain),
        "{} vs {}",
        rotation(&v),
        rotation(&plain)
    );

    // Two photos of unrelated noise: a clear failure with advice, non-zero exit, no model written.
    let noise = tmp.path().join("noise");
    std::fs::create_dir_all(&noise).expect("mkdir");
    for (k, name) in ["a.png", "b.png"].iter().enumerate() {
        let img = image::RgbImage::from_fn(320, 240, |x, y| {
            let h = (x.wrapping_mul(2_654_435_761) ^ y.wrapping_mul(40_503) ^ (k as u32 * 97))
                .wrapping_mul(2_246_822_519);
            image::Rgb([(h >> 24) as u8, (h >> 16) as u8, (h >> 8) as u8])
        });
        img.save(noise.join(name)).expect("png");
    }
    let out = tmp.path().join("noise_model");
    let o = heapscan(&["sfm", "--images", &s(&noise), "--out", &s(&out)]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("overlap"), "{err}");
    assert!(!out.join("images.txt").exists());

    // A folder that does not exist, and a folder with one photo.
    let o = heapscan(&["sfm", "--images", &s(&tmp.path().join("missing")), "--out", &s(&out)]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("missing"));
    let one = tmp.path().join("one");
    std::fs::create_dir_all(&one).expect("mkdir");
    std::fs::copy(images.join("IMG_0001.jpg"), one.join("IMG_0001.jpg")).expect("copy");
    let o = heapscan(&["sfm", "--images", &s(&one), "--out", &s(&out)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("at least two"), "{err}");
}
