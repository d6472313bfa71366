//! The `heapscan` binary end to end: files, determinism, summaries and errors.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use std::path::Path;

use common::{heapscan, small_rgbd};

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    heapscan_fixtures::snapshot(dir).expect("snapshot")
}

#[test]
fn fixtures_write_the_documented_layout_identically_for_a_seed() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let cases: [(&str, &[&str], &[&str]); 4] = [
        (
            "bin",
            &["--count", "2", "--width", "160", "--height", "120"],
            &[
                "scene_0001/depth.png",
                "scene_0001/intrinsics.json",
                "scene_0001/labels.png",
                "scene_0001/scene.json",
                "scene_0002/depth.png",
            ],
        ),
        (
            "rgbd",
            &["--width", "160", "--height", "120"],
            &["coco.json", "scene_0001/color.png", "scene_0001/depth.png", "scene_0001/labels.png"],
        ),
        (
            "heap",
            &["--width", "200", "--height", "150", "--views", "3"],
            &[
                "images/IMG_0001.jpg",
                "images/IMG_0003.jpg",
                "truth/cameras.txt",
                "truth/images.txt",
                "truth/points3D.txt",
                "truth/heap.ply",
                "truth/scene.json",
            ],
        ),
        (
            "shapes",
            &["--points", "300"],
            &["shapes.json", "sphere.ply", "sphere_cloud.ply", "torus.ply", "box_cloud.ply", "capsule.ply"],
        ),
    ];
    for (kind, extra, expected) in cases {
        let mut outs = Vec::new();
        for run in ["a", "b"] {
            let out = tmp.path().join(format!("{kind}_{run}"));
            let mut args = vec!["fixtures", kind, "--out", out.to_str().expect("utf-8"), "--seed", "7"];
            args.extend_from_slice(extra);
            let o = heapscan(&args);
            assert!(o.status.success(), "{kind}: {}", String::from_utf8_lossy(&o.stderr));
            assert!(!o.stdout.is_empty(), "{kind} prints a summary");
            outs.push(files(&out));
        }
        for f in expected {
            assert!(outs[0].iter().any(|(name, _)| name == f), "{kind} writes {f}");
        }
        assert!(outs[0] == outs[1], "{kind}: the same seed gives identical bytes");
    }
}

#[test]
fn json_summary_and_bad_options_fail_cleanly() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("s");
    let o =
        heapscan(&["--json", "fixtures", "shapes", "--out", out.to_str().expect("utf-8"), "--points", "100"]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON on stdout");
    assert_eq!(v["shapes"].as_array().map(Vec::len), Some(4));

    let o = heapscan(&[
        "fixtures",
        "bin",
        "--out",
        out.to_str().expect("utf-8"),
        "--items-min",
        "5",
        "--items-max",
        "2",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("items"), "names the bad option: {err}");

    let o = heapscan(&["fixtures", "heap", "--out", out.to_str().expect("utf-8"), "--views", "0"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("views"));

    // An output path under a file cannot be created: a clear error, no panic.
    let file = tmp.path().join("plain-file");
    std::fs::write(&file, b"x").expect("write");
    let o = heapscan(&["fixtures", "shapes", "--out", file.join("sub").to_str().expect("utf-8")]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("plain-file") && !err.contains("panicked"), "{err}");
}

#[test]
fn convert_round_trips_and_rejects_bad_clouds() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let shapes = tmp.path().join("shapes");
    assert!(
        heapscan(&["fixtures", "shapes", "--out", shapes.to_str().expect("utf-8"), "--points", "200"])
            .status
            .success()
    );
    let src = shapes.join("torus_cloud.ply");
    let reference = heapscan_pointcloud::PointCloud::read(&src).expect("read");
    let mut previous = src.clone();
    for (name, ascii) in [("a.pcd", true), ("b.pcd", false), ("c.ply", true), ("d.ply", false)] {
        let out = tmp.path().join(name);
        let mut args = vec!["convert", previous.to_str().expect("utf-8"), out.to_str().expect("utf-8")];
        if ascii {
            args.push("--ascii");
        }
        let o = heapscan(&args);
        assert!(o.status.success(), "{name}: {}", String::from_utf8_lossy(&o.stderr));
        assert_eq!(heapscan_pointcloud::PointCloud::read(&out).expect("read"), reference, "{name}");
        previous = out;
    }
    let bad = tmp.path().join("bad.ply");
    let bytes = std::fs::read(&src).expect("read");
    std::fs::write(&bad, &bytes[..bytes.len() - 5]).expect("write");
    let o = heapscan(&[
        "convert",
        bad.to_str().expect("utf-8"),
        tmp.path().join("x.pcd").to_str().expect("utf-8"),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("bad.ply") && err.contains("truncated"), "{err}");
    assert!(!tmp.path().join("x.pcd").exists(), "nothing written on failure");
}

#[test]
fn info_describes_files_and_names_bad_ones() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let bin = tmp.path().join("bin");
    assert!(
        heapscan(&[
            "fixtures",
            "bin",
            "--out",
            bin.to_str().expect("utf-8"),
            "--width",
            "160",
            "--height",
            "120"
        ])
        .status
        .success()
    );
    let scene = bin.join("scene_0001");
    let depth = scene.join("depth.png");
    let o = heapscan(&[
        "--json",
        "info",
        depth.to_str().expect("utf-8"),
        scene.join("intrinsics.json").to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(v[0]["kind"], "depth image");
    let (lo, hi) = (v[0]["min_m"].as_f64().expect("min"), v[0]["max_m"].as_f64().expect("max"));
    assert!(lo > 0.3 && hi < 1.2 && lo < hi, "depths of a bin seen from 0.5-1 m: {lo}..{hi}");
    assert_eq!(v[1]["kind"], "intrinsics");
    assert_eq!(v[1]["width"], 160);
    // The label image is 16-bit too, but read as labels it lists the instances.
    let o = heapscan(&["--json", "info", "--labels", scene.join("labels.png").to_str().expect("utf-8")]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert!(v[0]["instances"].as_u64().expect("count") >= 1);
    // A truncated depth PNG: non-zero exit, the file named, the other file still described.
    let cut = tmp.path().join("cut.png");
    let bytes = std::fs::read(&depth).expect("read");
    std::fs::write(&cut, &bytes[..bytes.len() / 3]).expect("write");
    let o = heapscan(&["info", cut.to_str().expect("utf-8"), depth.to_str().expect("utf-8")]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("cut.png"));
    assert!(String::from_utf8_lossy(&o.stdout).contains("depth image"));
}

#[test]
fn cloud_writes_per_class_files_and_refuses_bad_input_without_touching_outputs() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let rgbd = tmp.path().join("rgbd");
    let s = |p: &Path| p.to_str().expect("utf-8").to_string();
    small_rgbd(&rgbd);
    let scene = rgbd.join("scene_0001");
    let out = tmp.path().join("out");
    let o = heapscan(&[
        "--json",
        "cloud",
        "--depth",
        &s(&scene.join("depth.png")),
        "--masks",
        &s(&scene.join("labels.png")),
        "--intrinsics",
        &s(&scene.join("intrinsics.json")),
        "--color",
        &s(&scene.join("color.png")),
        "--classes",
        &s(&scene.join("scene.json")),
        "--out",
        &s(&out),
        "--format",
        "ply",
        "--format",
        "pcd",
        "--format",
        "mcap",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let frame = &v["frames"][0];
    let classes = frame["classes"].as_array().expect("classes");
    assert!(!classes.is_empty());
    for c in classes {
        let stem = format!("class_{}_{}", c["class_id"], c["class"].as_str().expect("name"));
        let cloud =
            heapscan_pointcloud::PointCloud::read(&out.join(format!("{stem}.pcd"))).expect("class cloud");
        assert_eq!(cloud.len() as u64, c["points"].as_u64().expect("points"));
        assert!(out.join(format!("{stem}.ply")).exists());
    }
    assert!(out.join("clouds.mcap").exists() && out.join("summary.json").exists());
    let before = files(&out);

    // Bad inputs: a clear error naming the file, a non-zero exit, the earlier outputs untouched.
    let bad_cases: Vec<(Vec<String>, &str)> = vec![
        (vec!["--depth".into(), s(&scene.join("color.png"))], "16-bit"),
        (vec!["--masks".into(), s(&scene.join("color.png"))], "16-bit"),
        (vec!["--masks".into(), s(&rgbd.join("coco.json")), "--image-id".into(), "42".into()], "image id 42"),
    ];
    for (over, needle) in bad_cases {
        let mut args: Vec<String> = vec!["cloud".into(), "--out".into(), s(&out)];
        let mut given: std::collections::BTreeMap<String, String> = [
            ("--depth", scene.join("depth.png")),
            ("--masks", scene.join("labels.png")),
            ("--intrinsics", scene.join("intrinsics.json")),
        ]
        .into_iter()
        .map(|(k, p)| (k.to_string(), s(&p)))
        .collect();
        let mut extra = Vec::new();
        let mut it = over.into_iter();
        while let Some(k) = it.next() {
            let val = it.next().expect("value");
            if let Some(slot) = given.get_mut(&k) {
                *slot = val;
            } else {
                extra.push(k);
                extra.push(val);
            }
        }
        for (k, val) in given {
            args.push(k);
            args.push(val);
        }
        args.extend(extra);
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = heapscan(&refs);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} should fail");
        assert!(err.contains(needle) && !err.contains("panicked"), "{args:?}: {err}");
    }
    // Intrinsics of another size.
    let other = tmp.path().join("other.json");
    std::fs::write(
        &other,
        r#"{"width": 320, "height": 240, "intrinsic_matrix": [300, 0, 0, 0, 300, 0, 160, 120, 1]}"#,
    )
    .expect("write");
    let o = heapscan(&[
        "cloud",
        "--depth",
        &s(&scene.join("depth.png")),
        "--masks",
        &s(&scene.join("labels.png")),
        "--intrinsics",
        &s(&other),
        "--out",
        &s(&out),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("labels.png") && err.contains("320x240"), "{err}");
    assert!(files(&out) == before, "failed runs leave earlier outputs untouched");
}

#[test]
fn measure_reports_volumes_and_open_meshes() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let shapes = tmp.path().join("shapes");
    let s = |p: &Path| p.to_str().expect("utf-8").to_string();
    assert!(heapscan(&["fixtures", "shapes", "--out", &s(&shapes), "--points", "100"]).status.success());
    let stl = tmp.path().join("box.stl");
    let o = heapscan(&[
        "--json",
        "measure",
        "--mesh",
        &s(&shapes.join("box.ply")),
        "--repair",
        "--out",
        &s(&stl),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert!((v[0]["report"]["volume_m3"].as_f64().expect("volume") - 0.12).abs() < 1e-12);
    let o = heapscan(&["--json", "measure", "--mesh", &s(&stl)]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert!((v[0]["report"]["volume_m3"].as_f64().expect("volume") - 0.12).abs() < 1e-6, "STL round trip");
    // Distances from the sphere mesh to its own dense noisy cloud are of the order of the sample spacing.
    let dense = tmp.path().join("dense");
    assert!(heapscan(&["fixtures", "shapes", "--out", &s(&dense), "--points", "20000"]).status.success());
    let (mesh, cloud) = (s(&dense.join("sphere.ply")), s(&dense.join("sphere_cloud.ply")));
    let o = heapscan(&["--json", "measure", "--mesh", &mesh, "--reference", &cloud, "--samples", "20000"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let chamfer = v[0]["distance"]["chamfer"].as_f64().expect("chamfer");
    assert!(chamfer > 0.0 && chamfer < 0.01, "{chamfer}");
    // An open mesh: reported open, no volume.
    let open = tmp.path().join("open.obj");
    std::fs::write(&open, "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\n").expect("write");
    let o = heapscan(&["--json", "measure", "--mesh", &s(&open)]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(v[0]["report"]["topology"]["watertight"], false);
    assert_eq!(v[0]["report"]["topology"]["boundary_edges"], 3);
    assert!(v[0]["report"]["volume_m3"].is_null());
    // The heap fixture's open surface against the fitted ground gives the fixture's exact volume.
    let heap = tmp.path().join("heap");
    assert!(
        heapscan(&[
            "fixtures",
            "heap",
            "--out",
            &s(&heap),
            "--width",
            "64",
            "--height",
            "48",
            "--views",
            "2"
        ])
        .status
        .success()
    );
    let o = heapscan(&["--json", "measure", "--mesh", &s(&heap.join("truth/heap.ply")), "--ground", "auto"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let truth: serde_json::Value =
        serde_json::from_slice(&std::fs::read(heap.join("truth/scene.json")).expect("truth")).expect("JSON");
    let (got, want) = (
        v[0]["heap"]["volume_above_m3"].as_f64().expect("volume"),
        truth["volume_m3"].as_f64().expect("truth"),
    );
    assert!((got / want - 1.0).abs() < 1e-9, "{got} vs {want}");
    let o = heapscan(&["measure", "--mesh", &s(&heap.join("truth/heap.ply")), "--ground", "0,0,0,1"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("normal is zero"));
    let bad = tmp.path().join("bad.obj");
    std::fs::write(&bad, "v 0 0 0\nf 1 2 3\n").expect("write");
    let o = heapscan(&["measure", "--mesh", &s(&bad)]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("bad.obj") && err.contains("out of range"), "{err}");
}

#[test]
fn cloud_route_masks_registered_and_unregistered_clouds() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let s = |p: &Path| p.to_str().expect("utf-8").to_string();
    let rgbd = tmp.path().join("rgbd");
    small_rgbd(&rgbd);
    let scene = rgbd.join("scene_0001");
    let (depth, labels, k) =
        (s(&scene.join("depth.png")), s(&scene.join("labels.png")), s(&scene.join("intrinsics.json")));
    let frame = tmp.path().join("frame");
    assert!(
        heapscan(&[
            "cloud",
            "--depth",
            &depth,
            "--intrinsics",
            &k,
            "--organized",
            "--format",
            "pcd",
            "--out",
            &s(&frame)
        ])
        .status
        .success()
    );
    let organized = s(&frame.join("frame.pcd"));
    let points = |o: &std::process::Output| -> Vec<u64> {
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
        v["frames"][0]["instances"]
            .as_array()
            .expect("instances")
            .iter()
            .map(|i| i["summary"]["points"].as_u64().unwrap_or(0))
            .collect()
    };
    let by_depth = heapscan(&[
        "--json",
        "cloud",
        "--depth",
        &depth,
        "--masks",
        &labels,
        "--intrinsics",
        &k,
        "--out",
        &s(&tmp.path().join("a")),
    ]);
    let registered = heapscan(&[
        "--json",
        "cloud",
        "--route",
        "cloud",
        "--cloud",
        &organized,
        "--masks",
        &labels,
        "--intrinsics",
        &k,
        "--out",
        &s(&tmp.path().join("b")),
    ]);
    assert!(
        by_depth.status.success() && registered.status.success(),
        "{}",
        String::from_utf8_lossy(&registered.stderr)
    );
    assert_eq!(points(&by_depth), points(&registered), "the registered cloud gives the depth route's points");
    // The same cloud treated as unregistered (identity pose): the contour route keeps at least the interior points.
    let contour = heapscan(&[
        "--json",
        "cloud",
        "--route",
        "cloud",
        "--cloud",
        &organized,
        "--cam-from-cloud",
        "1",
        "0",
        "0",
        "0",
        "0",
        "0",
        "0",
        "--masks",
        &labels,
        "--intrinsics",
        &k,
        "--out",
        &s(&tmp.path().join("c")),
    ]);
    assert!(contour.status.success(), "{}", String::from_utf8_lossy(&contour.stderr));
    assert!(points(&contour).iter().sum::<u64>() > 0);
    // A cloud that is not organized cannot be used as registered.
    let dense = tmp.path().join("dense");
    assert!(
        heapscan(&["cloud", "--depth", &depth, "--intrinsics", &k, "--format", "pcd", "--out", &s(&dense)])
            .status
            .success()
    );
    let o = heapscan(&[
        "cloud",
        "--route",
        "cloud",
        "--cloud",
        &s(&dense.join("frame.pcd")),
        "--masks",
        &labels,
        "--intrinsics",
        &k,
        "--out",
        &s(&tmp.path().join("d")),
    ]);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("organized"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
