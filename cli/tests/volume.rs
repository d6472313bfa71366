//! `heapscan volume` end to end on a small `heap` fixture: photos → metric volume against the exact one, the
//! report, sheet and meshes it writes, a batch with a bad entry, resuming, and bad input. Loose bounds at this
//! size (960×720 photos, 320 px stereo; at 640×480 the marker is 25 px wide and the scale 7 % off); the fixture-scale figures are in BENCHMARKS.md.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use common::heapscan;

/// Relative volume error allowed at this small size.
const VOLUME_REL: f64 = 0.2;

fn s(p: &std::path::Path) -> String {
    p.to_str().unwrap().to_string()
}

#[test]
fn photos_become_a_volume_and_a_batch_keeps_going_past_a_bad_heap() {
    let tmp = tempfile::tempdir().unwrap();
    let heap = tmp.path().join("heap");
    let args = ["fixtures", "heap", "--out", &s(&heap), "--seed", "5", "--width", "960", "--height", "720"];
    assert!(heapscan(&args).status.success());
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(heap.join("truth/scene.json")).unwrap()).unwrap();
    let true_volume = truth["volume_m3"].as_f64().unwrap();
    let out = tmp.path().join("out");
    let fast = ["--dense-size", "320", "--bootstrap", "20"];
    let (images, o, t) = (s(&heap.join("images")), s(&out), s(&heap.join("truth/scene.json")));
    let mut args =
        vec!["--json", "volume", "--images", &images, "--out", &o, "--truth", &t, "--marker-size", "0.25"];
    args.extend(fast);
    let run = heapscan(&args);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let r: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let v = r["volume_m3"].as_f64().unwrap();
    assert!((v / true_volume - 1.0).abs() < VOLUME_REL, "{v} vs {true_volume}");
    assert_eq!(r["scale_source"], "marker");
    assert_eq!(r["photos"]["registered"], 8);
    let [lo, hi] = ["low", "high"].map(|k| r["uncertainty"]["interval_m3"][k].as_f64().unwrap());
    assert!(lo < v && v < hi, "{lo} {v} {hi}");
    assert!(r["completion"]["hidden_heap_cells"].as_u64().unwrap() > 0, "the far side was completed");
    // 180° of photos: the report says where to add photos.
    let advice = r["advice"].to_string();
    assert!(
        advice.contains("add photos from the side facing azimuth") && advice.contains("where none looked"),
        "{advice}"
    );
    for f in [
        "report.json",
        "sheet.png",
        "mesh.ply",
        "cloud.ply",
        "dense.ply",
        "sparse/cameras.txt",
        "sparse/images.txt",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
    let sheet = image::open(out.join("sheet.png")).unwrap();
    assert!(sheet.width() >= 1000 && sheet.height() >= 600);
    let info = heapscan(&["--json", "info", &s(&out.join("mesh.ply"))]);
    assert!(info.status.success(), "{}", String::from_utf8_lossy(&info.stderr));

    // A batch: the good heap, a missing folder, an empty one, photos that do not overlap (unrelated noise). The
    // good one is measured, the others fail with their reasons, the run ends non-zero, and both files list every
    // heap.
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let noise = tmp.path().join("noise");
    std::fs::create_dir_all(&noise).unwrap();
    for k in 0..3u32 {
        let img = image::RgbImage::from_fn(320, 240, |x, y| {
            let h = (x.wrapping_mul(2_654_435_761) ^ y.wrapping_mul(40_503) ^ (k * 97))
                .wrapping_mul(2_246_822_519);
            image::Rgb([(h >> 24) as u8, (h >> 16) as u8, (h >> 8) as u8])
        });
        img.save(noise.join(format!("n{k}.png"))).unwrap();
    }
    let manifest = tmp.path().join("heaps.json");
    let m = serde_json::json!({"heaps": [
        {"id": "good", "images": heap.join("images"), "marker_size_m": 0.25},
        {"id": "missing", "images": "nowhere/photos"},
        {"id": "empty", "images": "empty"},
        {"id": "noise", "images": "noise"},
    ]});
    std::fs::write(&manifest, m.to_string()).unwrap();
    let batch_out = tmp.path().join("batch");
    let (mf, b) = (s(&manifest), s(&batch_out));
    let mut args = vec!["volume", "--batch", &mf, "--out", &b];
    args.extend(fast);
    let run = heapscan(&args);
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("3 of 4 heaps failed"), "{stderr}");
    let csv = std::fs::read_to_string(batch_out.join("heaps.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5, "{csv}");
    let good = csv.lines().find(|l| l.starts_with("good,")).unwrap();
    assert!(good.contains(",ok,"), "{good}");
    assert!(
        csv.lines().any(|l| l.starts_with("missing,") && l.contains("failed") && l.contains("nowhere")),
        "{csv}"
    );
    assert!(
        csv.lines().any(|l| l.starts_with("empty,") && l.contains("failed") && l.contains("photo")),
        "{csv}"
    );
    assert!(batch_out.join("heaps.sqlite").exists() && batch_out.join("good/report.json").exists());
    // Again: the finished heap is skipped, the failed ones tried again.
    let run = heapscan(&args);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("good: finished before, skipped"), "{stderr}");
    assert!(stderr.contains("3 of 4 heaps failed"), "{stderr}");
}

#[test]
fn bad_volume_input_is_refused_with_the_reason() {
    let tmp = tempfile::tempdir().unwrap();
    let out = s(&tmp.path().join("out"));
    let o = heapscan(&["volume", "--images", &s(&tmp.path().join("missing")), "--out", &out]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing"));
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = heapscan(&["volume", "--images", &s(&empty), "--out", &out]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("0 readable photo"), "{e}");
    let o = heapscan(&["volume", "--images", &s(&empty), "--out", &out, "--marker-size", "0.001"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("marker"));
    let manifest = tmp.path().join("m.json");
    std::fs::write(
        &manifest,
        "{\"heaps\": [{\"id\": \"a\", \"images\": \"x\"}, {\"id\": \"a\", \"images\": \"y\"}]}",
    )
    .unwrap();
    let o = heapscan(&["volume", "--batch", &s(&manifest), "--out", &out]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("m.json") && e.contains("twice"), "{e}");
    let o = heapscan(&["volume", "--out", &out]);
    assert!(!o.status.success(), "--images or --batch is required");
}

#[test]
fn dense_makes_a_cloud_from_a_model_and_names_what_is_missing() {
    let tmp = tempfile::tempdir().unwrap();
    let heap = tmp.path().join("heap");
    let args = ["fixtures", "heap", "--out", &s(&heap), "--seed", "3", "--width", "640", "--height", "480"];
    assert!(heapscan(&args).status.success());
    let (images, model) = (heap.join("images"), tmp.path().join("model"));
    let o = heapscan(&["sfm", "--images", &s(&images), "--out", &s(&model)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cloud = tmp.path().join("dense.ply");
    let report = tmp.path().join("dense.json");
    let dense = |images: &str, model: &str| {
        heapscan(&[
            "--json",
            "dense",
            "--model",
            model,
            "--images",
            images,
            "--out",
            &s(&cloud),
            "--report",
            &s(&report),
            "--dense-size",
            "240",
        ])
    };
    let o = dense(&s(&images), &s(&model));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(r["points"].as_u64().unwrap() > 5000, "{r}");
    assert_eq!(r["views"].as_array().unwrap().len(), 8);
    let info = heapscan(&["--json", "info", &s(&cloud)]);
    let i = String::from_utf8_lossy(&info.stdout);
    assert!(info.status.success() && i.contains("normals") && i.contains("colors"), "{i}");
    assert!(report.exists());
    // A photo the model names is missing; no model at all.
    std::fs::remove_file(images.join("IMG_0003.jpg")).unwrap();
    let o = dense(&s(&images), &s(&model));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("IMG_0003.jpg"), "{e}");
    let o = dense(&s(&images), &s(&tmp.path().join("nothing")));
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("nothing"));
}
