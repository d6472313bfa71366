//! `heapscan volume` and `heapscan dense` from the command line: what they print, write and refuse. The
//! pipeline's answers against the truth are tested in heapscan-pipelines' tests.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use common::heapscan;

fn s(p: &std::path::Path) -> String {
    p.to_str().unwrap().to_string()
}

#[test]
fn volume_prints_the_heap_and_a_batch_table() {
    let tmp = tempfile::tempdir().unwrap();
    let heap = tmp.path().join("heap");
    let args = ["fixtures", "heap", "--out", &s(&heap), "--seed", "5", "--width", "640", "--height", "480"];
    assert!(heapscan(&args).status.success());
    let out = tmp.path().join("out");
    let (images, o, t) = (s(&heap.join("images")), s(&out), s(&heap.join("truth/scene.json")));
    let fast = ["--dense-size", "240", "--bootstrap", "10"];
    let mut args = vec!["volume", "--images", &images, "--out", &o, "--truth", &t, "--marker-size", "0.25"];
    args.extend(fast);
    let run = heapscan(&args);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let text = String::from_utf8_lossy(&run.stdout);
    // The heap is named after the fixture's folder, not `images`; every figure printed.
    assert!(text.starts_with("heap: volume ") && text.contains("scale from marker"), "{text}");
    assert!(
        text.contains("true volume") && text.contains("8 of 8 photos") && text.contains("poisson faces"),
        "{text}"
    );
    assert!(text.contains("seconds: ") && text.contains("note: "), "{text}");
    assert!(!text.contains("NaN"), "{text}");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["id"], "heap");
    let v = report["volume_m3"].as_f64().unwrap();
    assert!(text.contains(&format!("volume {v:.3} m³")), "{text}");

    // A batch of bad heaps: each row printed with its status, the run ends non-zero and says how many failed.
    std::fs::create_dir_all(tmp.path().join("empty")).unwrap();
    let manifest = tmp.path().join("heaps.json");
    let m = serde_json::json!({"heaps": [{"id": "missing", "images": "nowhere"}, {"id": "empty", "images": "empty"}]});
    std::fs::write(&manifest, m.to_string()).unwrap();
    let (mf, b) = (s(&manifest), s(&tmp.path().join("batch")));
    let run = heapscan(&["volume", "--batch", &mf, "--out", &b]);
    assert!(!run.status.success());
    let (text, err) = (String::from_utf8_lossy(&run.stdout), String::from_utf8_lossy(&run.stderr));
    assert!(text.lines().any(|l| l.starts_with("missing") && l.contains("failed")), "{text}");
    assert!(text.contains("0 measured, 0 skipped (finished before), 2 failed"), "{text}");
    assert!(err.contains("2 of 2 heaps failed") && err.contains("0 readable photo"), "{err}");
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
    // An output that is a file, or lies under one, is refused before any photo is read (the photos here
    // are missing, so an error about them would mean the check came too late).
    let file = tmp.path().join("a-file");
    std::fs::write(&file, b"x").unwrap();
    for bad in [file.clone(), file.join("sub")] {
        let o = heapscan(&["volume", "--images", &s(&tmp.path().join("missing")), "--out", &s(&bad)]);
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && e.contains("a-file") && !e.contains("missing"), "{e}");
    }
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
