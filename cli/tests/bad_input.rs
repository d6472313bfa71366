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
    ] {
        let r = heapscan(&args);
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success() && err.contains(needle) && !err.contains("panicked"), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
}
