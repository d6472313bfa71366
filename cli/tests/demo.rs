//! `heapscan demo --quick` end to end, run once: the table it prints and the typed report it writes, every step
//! against the scenes' truth.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use std::path::Path;

use common::heapscan;
use heapscan_pipelines::demo::{DemoReport, StepSummary};
use heapscan_sfm::ScaleSource;

/// The quick demo, run once as a user runs it: the table shows each step's real figures (a summary read back by
/// the wrong keys printed `null`), and the typed report it writes beside its files (`demo.json`, the library
/// call's `DemoReport`) holds every step's figures against the scenes' truth.
#[test]
fn the_quick_demo_prints_every_step_and_its_report_meets_the_truth() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("demo");
    let o = heapscan(&["demo", "--quick", "--out", out.to_str().expect("utf-8")]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(text.matches("\n== ").count(), 16, "{text}");
    for figure in [
        "1 scene(s) in",
        "err mm",
        "true volume",
        "spanning-tree normals",
        "geodesic, paper",
        "bpa+fill",
        "photos registered",
        "completed on the unseen side",
        "box IoU with the true heap",
        "mask AP",
        "frames/s",
        "measured in",
        "GeoJSON export: 1 heap(s)",
        "client received",
        "equal to the PLY files of their frames: yes",
    ] {
        assert!(text.contains(figure), "{figure}: {text}");
    }
    assert!(!text.contains("null") && !text.contains("NaN"), "{text}");
    assert!(out.join("heap/volume/sheet.png").exists());

    let report: DemoReport = serde_json::from_slice(
        &std::fs::read(out.join(heapscan_pipelines::demo::REPORT_FILE)).expect("demo.json"),
    )
    .expect("a DemoReport");
    // Each step printed as it ended, in the report's order; then the service step, which the library has not.
    let printed: Vec<&str> = text
        .split("\n== ")
        .skip(1)
        .map(|h| {
            h.lines().next().and_then(|l| l.rsplit_once(" (")).expect("a heading ending in its seconds").0
        })
        .collect();
    let names: Vec<&str> = report.steps.iter().map(|s| s.step.as_str()).collect();
    assert_eq!(names.len(), 14, "{names:?}");
    assert_eq!(&printed[..14], &names[..], "{text}");
    assert!(printed[14].starts_with("serve") && printed[15].starts_with("live"), "{printed:?}");
    for s in &report.steps {
        check_demo_step(&s.summary, &out);
    }
    let json: serde_json::Value = serde_json::from_slice(
        &std::fs::read(out.join(heapscan_pipelines::demo::REPORT_FILE)).expect("demo.json"),
    )
    .expect("JSON");
    assert_eq!(json["steps"][11]["summary"]["kind"], "volume");
}

/// One step of the quick demo against its scene's truth.
fn check_demo_step(summary: &StepSummary, out: &Path) {
    match summary {
        StepSummary::Bin(b) | StepSummary::Rgbd(b) => {
            assert_eq!(b.scenes, 1);
            assert!(b.items >= 2 && b.visible_items >= 1 && b.visible_items <= b.items, "{b:?}");
        }
        StepSummary::Cloud(c) => {
            // Each instance's centroid against the fixture's truth.
            let errors: Vec<f64> = c.frames[0].instances.iter().filter_map(|i| i.centroid_error_m).collect();
            assert!(!errors.is_empty() && errors.iter().all(|&e| e < 0.005), "{errors:?}");
            assert!(c.mcap.as_ref().is_some_and(|m| m.frames == 1 && m.file.exists()));
        }
        StepSummary::Heap(h) => assert!(h.photos == 8 && h.marker && h.volume_m3 > 0.0),
        StepSummary::Shapes(sh) => assert_eq!(sh.shapes.len(), 4),
        StepSummary::Measure { meshes } if meshes[0].name == "heap" => {
            // The true surface above its fitted ground: the exact volume.
            assert!(meshes[0].error_percent.is_some_and(|e| e.abs() < 1e-6), "{meshes:?}");
        }
        StepSummary::Measure { meshes } => {
            assert!(meshes.iter().all(|m| m.watertight && m.error_percent.is_some_and(|e| e.abs() < 0.1)));
        }
        StepSummary::CloudOps(c) => {
            assert!(c.normal_error_mean_deg < 5.0, "{c:?}");
            assert_eq!(c.poisson_disk_kept, c.points / 6);
        }
        StepSummary::Geodesic(g) => {
            // The accurate preset above the paper's procedure, which is above both baselines.
            let iou: Vec<f64> = g.methods.iter().map(|m| m.mean_iou).collect();
            assert_eq!(g.methods[1].method, "geodesic, paper");
            assert!(iou[0] > 0.75 && iou[0] > iou[1] && iou[1] > iou[2] && iou[1] > iou[3], "{iou:?}");
            assert!(g.overlay.exists());
        }
        StepSummary::Mesh { meshes } => {
            // Poisson at depth 6 on 2000 noisy points per shape; the box's edges round the most.
            assert_eq!(meshes.len(), 8);
            for m in meshes.iter().filter(|m| m.method == "poisson") {
                assert!(m.watertight && m.error_percent.is_some_and(|e| e.abs() < 3.0), "{m:?}");
            }
        }
        StepSummary::Sfm(x) => {
            assert_eq!(x.registered, 8, "{x:?}");
            assert!(x.rotation_error_mean_deg.is_some_and(|e| e < 2.0), "{x:?}");
            assert!(x.centre_error_percent.is_some_and(|e| e < 1.0), "{x:?}");
            // The marker sets the scale to within a few per cent.
            assert_eq!(x.scale_source, ScaleSource::Marker);
            assert!(x.scale_error_percent.is_some_and(|e| e.abs() < 8.0), "{x:?}");
        }
        StepSummary::Volume(v) => {
            assert!(v.error_percent.abs() < 20.0, "{v:?}");
            assert_eq!(v.covers, v.interval_m3.contains(v.true_m3));
            assert!(v.sheet.exists() && out.join("heap/volume/report.json").exists());
        }
        StepSummary::HeapRegion(h) => {
            // The MLP, trained on another heap, finds this one far better than edge density does.
            assert_eq!(h.photos, 8);
            assert!(h.mean_box_iou_mlp > 0.6 && h.mean_box_iou_mlp > h.mean_box_iou_edges, "{h:?}");
        }
        StepSummary::Detector(d) => {
            // A short run: the detector's accuracy is tested in segnet's tests and BENCHMARKS.md.
            assert_eq!((d.steps, d.held_out), (60, 2));
            assert!((0.0..=1.0).contains(&d.mask_ap) && (0.0..=1.0).contains(&d.box_ap), "{d:?}");
            assert!(d.extract_fps > 0.0 && d.model.exists());
            assert!(out.join("detector_clouds/report.json").exists());
        }
    }
}
