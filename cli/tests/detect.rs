//! `heapscan detect` end to end on the committed parity checkpoint (random weights, mmdetection layout): COCO
//! results with decodable RLE masks, an overlay, a report; clear errors for files that are not what they claim.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use std::path::{Path, PathBuf};

use common::heapscan;
use heapscan_pointcloud::coco::CocoAnnotation;

fn goldens() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../ci/segnet_parity/goldens")
}

fn s(p: &Path) -> String {
    p.to_str().expect("utf-8").to_string()
}

#[test]
fn detect_writes_coco_results_and_an_overlay() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let model = s(&goldens().join("mmdet_cascade.pth"));
    let image = s(&goldens().join("image.png"));
    let args = [
        "--json",
        "detect",
        "--model",
        &model,
        "--image",
        &image,
        "--out",
        &s(&out),
        "--min-size",
        "192",
        "--max-size",
        "1000",
        "--class-names",
        "egg,rice,fish",
    ];
    let o = heapscan(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["layout"], "mmdetection");
    assert_eq!(report["stages"], 3);
    assert_eq!(report["classes"], 3);
    assert_eq!(report["detections"], 100);
    let results: Vec<CocoAnnotation> =
        serde_json::from_slice(&std::fs::read(out.join("detections.json")).unwrap()).unwrap();
    assert_eq!(results.len(), 100);
    let mut last = f64::INFINITY;
    for r in &results {
        let score = r.score.unwrap();
        assert!(score <= last && score > 0.05, "sorted by score above the threshold");
        last = score;
        assert!((1..=3).contains(&r.category_id));
        let mask = r.segmentation.to_mask().unwrap();
        assert_eq!((mask.width(), mask.height()), (200, 150));
        assert_eq!(mask.count() as f64, r.area);
        assert!(r.bbox[2] > 0.0 && r.bbox[3] > 0.0 && r.bbox[0] + r.bbox[2] <= 200.001);
    }
    assert_eq!(&std::fs::read(out.join("image_overlay.png")).unwrap()[1..4], b"PNG");
    assert!(out.join("report.json").exists());
    // Without --class-names the names come from the checkpoint's meta.CLASSES.
    let out2 = tmp.path().join("out2");
    let o = heapscan(&[
        "--json",
        "detect",
        "--model",
        &model,
        "--image",
        &image,
        "--out",
        &s(&out2),
        "--min-size",
        "192",
        "--max-size",
        "1000",
        "--no-overlay",
    ]);
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["class_names"], serde_json::json!(["egg", "rice", "fish"]));
}

#[test]
fn detect_names_bad_models_images_and_options() {
    let tmp = tempfile::tempdir().unwrap();
    let out = s(&tmp.path().join("out"));
    let model = s(&goldens().join("mmdet_cascade.pth"));
    let image = s(&goldens().join("image.png"));
    let fails = |args: &[&str], needle: &str| {
        let o = heapscan(args);
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(!o.status.success(), "{args:?} should fail");
        assert!(err.contains(needle), "{args:?}: {err}");
    };
    // A picture given as the model.
    fails(&["detect", "--model", &image, "--image", &image, "--out", &out], "image.png");
    // A model that does not exist; an empty folder of images.
    fails(&["detect", "--model", "nope.pth", "--image", &image, "--out", &out], "nope.pth");
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    fails(&["detect", "--model", &model, "--image", &s(&empty), "--out", &out], "no PNG");
    // A truncated image.
    let bad = tmp.path().join("bad.png");
    let bytes = std::fs::read(goldens().join("image.png")).unwrap();
    std::fs::write(&bad, &bytes[..bytes.len() / 3]).unwrap();
    fails(&["detect", "--model", &model, "--image", &s(&bad), "--out", &out], "bad.png");
    // Class names that do not fit the model.
    fails(
        &["detect", "--model", &model, "--image", &image, "--out", &out, "--class-names", "a,b"],
        "3 classes",
    );
    fails(&["detect", "--model", &model, "--image", &image, "--out", &out, "--nms", "2"], "nms");
}

#[test]
fn detect_eval_scores_the_truth_as_perfect_and_names_inconsistent_results() {
    let tmp = tempfile::tempdir().unwrap();
    common::small_rgbd(tmp.path());
    let gt_path = tmp.path().join("coco.json");
    let gt = heapscan_pointcloud::coco::CocoDataset::read(&gt_path).unwrap();
    assert!(!gt.annotations.is_empty());
    // The truth itself as detections (descending scores): AP and AR are 1 for masks and boxes.
    let results: Vec<serde_json::Value> = gt
        .annotations
        .iter()
        .enumerate()
        .map(|(i, a)| {
            serde_json::json!({"image_id": a.image_id, "category_id": a.category_id, "bbox": a.bbox,
                "segmentation": a.segmentation, "score": 1.0 - i as f64 * 0.01})
        })
        .collect();
    let res_path = tmp.path().join("results.json");
    std::fs::write(&res_path, serde_json::to_vec(&results).unwrap()).unwrap();
    let o = heapscan(&["--json", "detect", "eval", "--coco", &s(&gt_path), "--results", &s(&res_path)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for kind in ["segm", "bbox"] {
        assert_eq!(v[kind]["ap"], 1.0, "{v}");
        assert_eq!(v[kind]["ar100"], 1.0, "{v}");
    }
    // A result on an image the truth does not have.
    let mut bad = results.clone();
    bad[0]["image_id"] = serde_json::json!(999);
    std::fs::write(&res_path, serde_json::to_vec(&bad).unwrap()).unwrap();
    let o = heapscan(&["detect", "eval", "--coco", &s(&gt_path), "--results", &s(&res_path)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("results.json") && err.contains("999"), "{err}");
    // A results file that is not a list.
    std::fs::write(&res_path, b"{\"a\": 1}").unwrap();
    let o = heapscan(&["detect", "eval", "--coco", &s(&gt_path), "--results", &s(&res_path)]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("results.json"));
}

#[test]
fn extract_turns_detections_into_clouds_and_a_recording() {
    let tmp = tempfile::tempdir().unwrap();
    common::small_rgbd(tmp.path());
    let out = tmp.path().join("clouds");
    let mcap = tmp.path().join("clouds.mcap");
    let model = s(&goldens().join("mmdet_cascade.pth"));
    let args = [
        "--json",
        "extract",
        "--model",
        &model,
        "--frames",
        &s(tmp.path()),
        "--out",
        &s(&out),
        "--mcap",
        &s(&mcap),
        "--score-threshold",
        "0.3",
    ];
    let o = heapscan(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["frames"], 1);
    assert!(v["fps"].as_f64().unwrap() > 0.0);
    // Every instance cloud has at most one point per mask pixel, and the recording starts with MCAP's magic.
    let frame = &v["per_frame"][0];
    let instances = frame["instances"].as_array().unwrap();
    assert!(!instances.is_empty(), "{v}");
    let mut with_points = 0;
    for i in instances {
        let pixels = i["mask_pixels"].as_u64().unwrap();
        assert!(pixels > 0, "{i}");
        if let Some(points) = i["summary"]["points"].as_u64() {
            assert!(points <= pixels, "{i}");
            with_points += usize::from(points > 0);
        }
    }
    assert!(with_points > 0, "{v}");
    assert_eq!(&std::fs::read(&mcap).unwrap()[..5], b"\x89MCAP");
    // A folder without frames.
    let empty = tmp.path().join("nothing");
    std::fs::create_dir_all(&empty).unwrap();
    let o = heapscan(&["extract", "--model", &model, "--frames", &s(&empty), "--out", &s(&out)]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("no frame folders"));
}

#[test]
fn extract_runs_a_folder_of_frames_in_order_and_stops_at_a_broken_one() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = tmp.path().join("frames");
    let args =
        ["fixtures", "rgbd", "--out", &s(&frames), "--width", "160", "--height", "120", "--count", "3"];
    assert!(heapscan(&args).status.success());
    let out = tmp.path().join("clouds");
    let model = s(&goldens().join("mmdet_cascade.pth"));
    let run = || {
        heapscan(&[
            "--json",
            "extract",
            "--model",
            &model,
            "--frames",
            &s(&frames),
            "--out",
            &s(&out),
            "--score-threshold",
            "0.3",
        ])
    };
    let o = run();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["frames"], 3);
    // The writer keeps the frames' order, and each frame's clouds land in its own folder.
    let names: Vec<&str> =
        v["per_frame"].as_array().unwrap().iter().map(|f| f["frame"].as_str().unwrap()).collect();
    assert_eq!(names, ["scene_0001", "scene_0002", "scene_0003"]);
    for f in v["per_frame"].as_array().unwrap() {
        let dir = out.join(f["frame"].as_str().unwrap());
        let written = std::fs::read_dir(&dir).map_or(0, |d| d.count());
        assert_eq!(f["files"].as_u64().unwrap() as usize, written, "{dir:?}");
    }
    assert!(v["per_frame"].as_array().unwrap().iter().any(|f| f["files"].as_u64().unwrap() > 0), "{v}");
    let report = std::fs::read(out.join("report.json")).unwrap();
    // A truncated depth frame in the middle: a clear error naming it, and the last report left as it was.
    let depth = frames.join("scene_0002/depth.png");
    let bytes = std::fs::read(&depth).unwrap();
    std::fs::write(&depth, &bytes[..bytes.len() / 2]).unwrap();
    let o = run();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("scene_0002") && err.contains("depth.png"), "{err}");
    assert_eq!(std::fs::read(out.join("report.json")).unwrap(), report);
}

#[test]
fn detect_takes_image_ids_from_the_coco_file_by_path() {
    let tmp = tempfile::tempdir().unwrap();
    // Two scenes whose frames share a file name; a COCO file with the model's three categories.
    for n in ["scene_0001", "scene_0002"] {
        std::fs::create_dir_all(tmp.path().join(n)).unwrap();
        std::fs::copy(goldens().join("image.png"), tmp.path().join(n).join("color.png")).unwrap();
    }
    let coco = serde_json::json!({
        "images": [{"id": 7, "file_name": "scene_0001/color.png", "width": 200, "height": 150},
                   {"id": 9, "file_name": "scene_0002/color.png", "width": 200, "height": 150}],
        "annotations": [],
        "categories": [{"id": 11, "name": "a"}, {"id": 12, "name": "b"}, {"id": 13, "name": "c"}]
    });
    let coco_path = tmp.path().join("coco.json");
    std::fs::write(&coco_path, coco.to_string()).unwrap();
    let model = s(&goldens().join("mmdet_cascade.pth"));
    let out = tmp.path().join("out");
    let image = s(&tmp.path().join("scene_0002/color.png"));
    let args = [
        "detect",
        "--model",
        &model,
        "--image",
        &image,
        "--coco",
        &s(&coco_path),
        "--out",
        &s(&out),
        "--min-size",
        "192",
        "--max-size",
        "1000",
        "--no-overlay",
    ];
    let o = heapscan(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let results: Vec<CocoAnnotation> =
        serde_json::from_slice(&std::fs::read(out.join("detections.json")).unwrap()).unwrap();
    assert!(results.iter().all(|r| r.image_id == 9 && (11..=13).contains(&r.category_id)));
}

#[test]
fn extract_replays_a_recording_live_to_a_client_and_watches_a_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = tmp.path().join("frames");
    let recording = tmp.path().join("rgbd.mcap");
    let args = [
        "fixtures",
        "rgbd",
        "--out",
        &s(&frames),
        "--width",
        "160",
        "--height",
        "120",
        "--count",
        "3",
        "--recording",
        &s(&recording),
    ];
    let o = heapscan(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let model = s(&goldens().join("mmdet_cascade.pth"));
    let out = tmp.path().join("live");
    let (child, addr) = common::spawn_live(&[
        "--json",
        "extract",
        "--model",
        &model,
        "--replay",
        &s(&recording),
        "--rate",
        "0",
        "--out",
        &s(&out),
        "--score-threshold",
        "0.3",
        "--live",
        "127.0.0.1:0",
        "--wait-clients",
        "1",
    ]);
    let heard = common::listen(&addr);
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!((v["frames"].as_u64(), v["skipped"].as_u64()), (Some(3), Some(0)), "{v}");
    let client = &v["live"]["clients"][0];
    // The fixed topics are advertised before the first frame (the client, subscribing as soon as it hears of
    // them, usually gets all three frames); the clouds' topics come with the first frame.
    assert!(client["frames_sent"].as_u64().unwrap() >= 2 && client["frames_dropped"] == 0, "{v}");
    assert!(heard.len() >= 2, "{:?}", heard.keys());
    let mut clouds = 0;
    for (k, (time, topics)) in heard.iter().enumerate() {
        assert!(
            topics.contains_key("/overlay")
                && topics.contains_key("/grasp_poses")
                && topics.contains_key("/tf")
        );
        let frame = (time - 1_700_000_000_000_000_000) / 33_333_333;
        assert!(frame <= 2 && (k == 0 || frame > 0), "{time}");
        for (topic, (schema, payload)) in topics {
            if schema != "sensor_msgs/msg/PointCloud2" {
                continue;
            }
            let cloud = heapscan_pointcloud::ros2::decode_pointcloud2(payload).unwrap().0;
            let prefix = format!("class_{}_", topic.rsplit('_').next().unwrap());
            let dir = out.join(format!("frame_{frame:06}"));
            let file = std::fs::read_dir(&dir)
                .unwrap()
                .map(|e| e.unwrap().path())
                .find(|p| p.file_name().unwrap().to_str().unwrap().starts_with(&prefix))
                .unwrap();
            assert_eq!(
                heapscan_pointcloud::PointCloud::read(&file).unwrap().positions,
                cloud.positions,
                "{file:?}"
            );
            clouds += 1;
        }
    }
    assert!(clouds > 0, "{:?}", heard.keys());

    // A watched folder: frames moved in one by one while extract runs, each taken once, in order.
    let watched = tmp.path().join("watched");
    std::fs::create_dir_all(&watched).unwrap();
    let out = tmp.path().join("watch_out");
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_heapscan"))
        .args([
            "--json",
            "extract",
            "--model",
            &model,
            "--watch",
            &s(&watched),
            "--idle-exit",
            "3",
            "--out",
            &s(&out),
            "--score-threshold",
            "0.3",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    for i in 1..=3 {
        std::thread::sleep(std::time::Duration::from_millis(300));
        std::fs::rename(frames.join(format!("scene_{i:04}")), watched.join(format!("scene_{i:04}"))).unwrap();
    }
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let names: Vec<&str> =
        v["per_frame"].as_array().unwrap().iter().map(|f| f["frame"].as_str().unwrap()).collect();
    assert_eq!(names, ["scene_0001", "scene_0002", "scene_0003"], "{v}");
    // Options checked before work: a rate that is not a speed, a queue of no frames.
    for bad in
        [vec!["--replay", "x.mcap", "--rate=-1"], vec!["--frames", "x", "--live", "--queue-frames", "0"]]
    {
        let mut a = vec!["extract", "--model", &model, "--out", "o"];
        a.extend(bad.iter().copied());
        let o = heapscan(&a);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && (err.contains("rate") || err.contains("queue")), "{err}");
    }
}
