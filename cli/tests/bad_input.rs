//! Bad input through the binary: paths that are not UTF-8, sizes and numbers refused before any work, and
//! errors that name the file and the operating system's fault once.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use common::heapscan;

#[cfg(unix)]
#[test]
fn paths_that_are_not_utf8_work_and_errors_name_the_os_fault_once() {
    use std::ffi::{OsStr, OsString};
    use std::os::unix::ffi::OsStrExt;
    let run = |args: &[&OsStr]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_heapscan")).args(args).output().expect("run heapscan")
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let shapes = tmp.path().join("s");
    let o = heapscan(&["fixtures", "shapes", "--out", shapes.to_str().expect("utf-8"), "--points", "100"]);
    assert!(o.status.success());
    let dir = tmp.path().join(OsStr::from_bytes(b"d\xffr"));
    std::fs::create_dir_all(&dir).expect("mkdir");
    let mesh = dir.join("box.ply");
    std::fs::copy(shapes.join("box.ply"), &mesh).expect("copy");
    let shown = format!("d\u{fffd}r{}box.ply", std::path::MAIN_SEPARATOR);
    let json = OsStr::new("--json");
    for args in [
        vec![json, OsStr::new("info"), mesh.as_os_str()],
        vec![json, OsStr::new("measure"), OsStr::new("--mesh"), mesh.as_os_str()],
    ] {
        let o = run(&args);
        assert!(o.status.success(), "{args:?}: {}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON on stdout");
        assert!(v[0]["file"].as_str().is_some_and(|f| f.ends_with(&shown)), "{args:?}: {v}");
    }
    let pcd: OsString = dir.join("box.pcd").into_os_string();
    let o = run(&[json, OsStr::new("convert"), mesh.as_os_str(), &pcd]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON on stdout");
    assert!(v["output"].as_str().is_some_and(|f| f.ends_with("box.pcd") && f.contains('\u{fffd}')), "{v}");
    // A missing file: its name and the operating system's words, once.
    let missing = dir.join("intrinsics.json");
    let depth = shapes.join("box.ply");
    let args = [
        OsStr::new("cloud"),
        OsStr::new("--depth"),
        depth.as_os_str(),
        OsStr::new("--masks"),
        depth.as_os_str(),
        OsStr::new("--intrinsics"),
        missing.as_os_str(),
        OsStr::new("--out"),
        dir.as_os_str(),
    ];
    let o = run(&args);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(err.matches("os error 2").count(), 1, "{err}");
    let o = run(&[OsStr::new("info"), missing.as_os_str()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("intrinsics.json"), "{err}");
    assert_eq!(err.matches("os error 2").count(), 1, "{err}");
}

#[test]
fn sizes_and_numbers_that_would_exhaust_memory_or_mean_nothing_are_refused_before_work() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let shapes = tmp.path().join("s");
    let s = shapes.to_str().expect("utf-8");
    assert!(heapscan(&["fixtures", "shapes", "--out", s, "--points", "500"]).status.success());
    let (mesh, cloud) = (format!("{s}/box.ply"), format!("{s}/box_cloud.ply"));
    let out = tmp.path().join("out");
    let o = out.to_str().expect("utf-8");
    for (args, needle) in [
        (vec!["fixtures", "bin", "--out", o, "--width", "100000", "--height", "100000"], "8192"),
        (vec!["fixtures", "heap", "--out", o, "--width", "100000"], "8192"),
        (vec!["measure", "--mesh", &mesh, "--reference", &mesh, "--samples", "4000000000"], "--samples"),
        (vec!["mesh", "--cloud", &cloud, "--out", o, "--depth", "10", "--full-depth", "10"], "full_depth"),
        (vec!["normals", &cloud, o, "--viewpoint", "nan", "0", "0"], "finite"),
        // Numbers that used to be accepted with a meaningless result (found by ci/bad_options.sh).
        (vec!["mesh", "--cloud", &cloud, "--out", o, "--method", "bpa", "--radii", "nan"], "--radii"),
        (vec!["mesh", "--cloud", &cloud, "--out", o, "--scale", "1e300"], "scale"),
        (vec!["mesh", "--cloud", &cloud, "--out", o, "--trim", "1e20"], "trim"),
        (vec!["downsample", &cloud, o, "--outliers", "inf"], "--outliers"),
        (vec!["cloud", "--frames", s, "--out", o, "--flying", "nan"], "--flying"),
        (vec!["cloud", "--frames", s, "--out", o, "--depth-scale", "1e20"], "--depth-scale"),
        (vec!["geodesic", "eval", "--scenes", s, "--sampler", "systematic", "--zeta", "0"], "--zeta"),
        (vec!["sfm", "--images", s, "--out", o, "--max-error", "1e300"], "--max-error"),
        (vec!["volume", "--images", s, "--out", o, "--bootstrap", "0"], "bootstrap"),
        (vec!["fixtures", "bin", "--out", o, "--count", "0"], "--count"),
        (vec!["fixtures", "heap", "--out", o, "--gps-noise", "1e300"], "--gps-noise"),
    ] {
        let r = heapscan(&args);
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success() && err.contains(needle) && !err.contains("panicked"), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
}

#[test]
fn outputs_of_the_wrong_kind_are_refused_before_any_work() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let shapes = tmp.path().join("s");
    let s = shapes.to_str().expect("utf-8");
    assert!(heapscan(&["fixtures", "shapes", "--out", s, "--points", "500"]).status.success());
    let cloud = format!("{s}/box_cloud.ply");
    let mesh = tmp.path().join("m.ply");
    let m = mesh.to_str().expect("utf-8");
    let folder = tmp.path().to_str().expect("utf-8");
    let missing = tmp.path().join("missing");
    let gone = missing.to_str().expect("utf-8");
    for (args, needle) in [
        // A picture asked for in a folder's place: the mesh is not made (it used to be, then the render failed).
        (vec!["mesh", "--cloud", &cloud, "--out", m, "--render", folder], "--render"),
        (vec!["mesh", "--cloud", &cloud, "--out", &format!("{gone}/m.ply")], "does not exist"),
        // The recording's path is checked before the model or the frames are read.
        (vec!["extract", "--model", gone, "--frames", gone, "--out", gone, "--mcap", folder], "--mcap"),
        (vec!["dense", "--model", gone, "--images", gone, "--out", folder], "is a folder"),
    ] {
        let r = heapscan(&args);
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success() && err.contains(needle) && !err.contains("panicked"), "{args:?}: {err}");
        assert!(!mesh.exists() && !missing.exists(), "{args:?} wrote something");
    }
}

#[test]
fn a_rerun_into_the_same_folder_leaves_no_stale_outputs_and_a_failure_says_what_it_left() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let bins = tmp.path().join("bins");
    let b = bins.to_str().expect("utf-8");
    let scenes = |dir: &std::path::Path| {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .expect("listing")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with("scene_"))
            .collect();
        v.sort();
        v
    };
    let small = ["--width", "160", "--height", "120"];
    let run =
        |count: &str| heapscan(&[&["fixtures", "bin", "--out", b, "--count", count][..], &small].concat());
    assert!(run("3").status.success());
    assert_eq!(scenes(&bins).len(), 3);
    std::fs::write(bins.join("notes.txt"), b"mine").expect("write");
    assert!(run("1").status.success());
    // The two scenes only the first run wrote are gone; the user's file stays.
    assert_eq!(scenes(&bins).len(), 1, "{:?}", scenes(&bins));
    assert_eq!(std::fs::read(bins.join("notes.txt")).expect("kept"), b"mine");

    // Clouds of two frames, the second one broken: the first frame's clouds are left and the error says so.
    assert!(run("2").status.success());
    let second = &scenes(&bins)[1];
    std::fs::write(bins.join(second).join("depth.png"), b"not a png").expect("corrupt");
    let out = tmp.path().join("clouds");
    let o = out.to_str().expect("utf-8");
    let r = heapscan(&["cloud", "--frames", b, "--out", o]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success() && err.contains("depth.png") && !err.contains("panicked"), "{err}");
    assert!(err.contains("written before the failure are listed in"), "{err}");
    let manifest = std::fs::read_to_string(out.join(".heapscan-outputs")).expect("a manifest");
    let first = &scenes(&bins)[0];
    assert!(manifest.lines().all(|l| l.starts_with("cloud\t") && l.contains(first.as_str())), "{manifest}");
}
