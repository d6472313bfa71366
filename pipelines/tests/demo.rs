//! The quick demo as a library call: every step's typed summary against the scenes' truth.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use heapscan_pipelines::demo::{DemoOptions, StepSummary, run_demo};
use heapscan_pipelines::progress::Silent;
use heapscan_sfm::ScaleSource;

#[test]
fn the_quick_demo_runs_every_pipeline_against_the_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let mut heard = Vec::new();
    let options = DemoOptions { out: out.clone(), seed: 7, quick: true };
    let report = run_demo(&options, &Silent, &mut |s| heard.push(s.step.clone())).unwrap();
    let names: Vec<&str> = report.steps.iter().map(|s| s.step.as_str()).collect();
    assert_eq!(names, heard.iter().map(String::as_str).collect::<Vec<_>>(), "each step is heard as it ends");
    assert_eq!(names.len(), 14, "{names:?}");
    let mut kinds = 0;
    for s in &report.steps {
        match &s.summary {
            StepSummary::Bin(b) | StepSummary::Rgbd(b) => {
                assert_eq!(b.scenes, 1);
                assert!(b.items >= 2 && b.visible_items >= 1 && b.visible_items <= b.items, "{b:?}");
            }
            StepSummary::Cloud(c) => {
                // Each instance's centroid against the fixture's truth.
                let errors: Vec<f64> =
                    c.frames[0].instances.iter().filter_map(|i| i.centroid_error_m).collect();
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
                assert!(
                    meshes.iter().all(|m| m.watertight && m.error_percent.is_some_and(|e| e.abs() < 0.1))
                );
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
        kinds += 1;
    }
    assert_eq!(kinds, 14);
    let json = serde_json::to_value(&report).unwrap();
    assert_eq!(json["steps"][11]["summary"]["kind"], "volume");
}
