//! `heapscan demo`: every pipeline end to end on scenes it makes itself.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use serde_json::json;

use super::cloud::{CloudArgs, extract};
use super::fixtures::{BinArgs, Common, HeapArgs, ShapesArgs, bin, heap, print_summary, shapes};

/// Arguments of `heapscan demo`.
#[derive(Args)]
pub struct DemoArgs {
    /// Folder for the demo's files (default: a temporary folder, removed afterwards).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Random seed of the scenes.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Smaller images (320x240 depth, 800x600 photos) for a shorter run.
    #[arg(long)]
    quick: bool,
}

/// Reads back every shape mesh, checks it and compares its volume with the analytic one.
fn measure_shapes(dir: &std::path::Path, summary: &serde_json::Value) -> Result<serde_json::Value> {
    let mut rows = Vec::new();
    for s in summary["shapes"].as_array().map(Vec::as_slice).unwrap_or_default() {
        let name = s["name"].as_str().unwrap_or("?");
        let mesh = heapscan_meshvol::io::read_mesh(&dir.join(format!("{name}.ply")))?;
        let r = heapscan_meshvol::measure(&mesh);
        let analytic = s["volume_m3"].as_f64().unwrap_or(f64::NAN);
        rows.push(json!({
            "name": name,
            "watertight": r.topology.watertight,
            "volume_m3": r.volume_m3,
            "analytic_m3": analytic,
            "error_percent": r.volume_m3.map(|v| 100.0 * (v / analytic - 1.0)),
        }));
    }
    Ok(json!({ "kind": "measure", "meshes": rows }))
}

/// The heap fixture's true surface closed against its RANSAC-fitted ground, against the exact volume.
fn heap_volume(dir: &std::path::Path) -> Result<serde_json::Value> {
    let mesh = heapscan_meshvol::io::read_mesh(&dir.join("truth/heap.ply"))?;
    let plane = heapscan_meshvol::fit_ground(&mesh, &heapscan_meshvol::GroundOptions::default())?;
    let volume = heapscan_meshvol::volume_above(&mesh, &plane);
    let truth: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("truth/scene.json"))?)?;
    let exact = truth["volume_m3"].as_f64().unwrap_or(f64::NAN);
    Ok(json!({
        "kind": "measure",
        "meshes": [{ "name": "heap", "watertight": false, "volume_m3": volume, "analytic_m3": exact, "error_percent": 100.0 * (volume / exact - 1.0) }],
    }))
}

/// Normals and Poisson-disk subsampling on the sphere's noisy cloud: the angle of the estimated normals to the
/// true ones (which the fixture stores) and the kept count.
fn cloud_ops(dir: &std::path::Path) -> Result<serde_json::Value> {
    use heapscan_pointcloud::ops::{
        NormalOptions, NormalOrientation, PoissonDiskOptions, estimate_normals, poisson_disk_subsample,
    };
    let cloud = heapscan_pointcloud::PointCloud::read(&dir.join("sphere_cloud.ply"))?;
    let truth = cloud.normals.clone().unwrap_or_default();
    let estimated = estimate_normals(
        &cloud.positions,
        &NormalOptions { k: 30, orientation: NormalOrientation::SpanningTree },
    )?;
    let mean_deg = estimated
        .iter()
        .zip(&truth)
        .map(|(a, b)| a.dot(b).clamp(-1.0, 1.0).acos().to_degrees() as f64)
        .sum::<f64>()
        / truth.len().max(1) as f64;
    let kept = poisson_disk_subsample(&cloud, &PoissonDiskOptions::ratio(cloud.len(), 6))?.len();
    Ok(
        json!({ "kind": "cloud_ops", "points": cloud.len(), "normal_error_mean_deg": mean_deg, "poisson_disk_kept": kept }),
    )
}

/// Surfaces from the shapes' noisy clouds by screened Poisson and ball pivoting, measured against the analytic
/// volumes; the meshes and their pictures are written beside the clouds.
fn reconstruct_shapes(
    dir: &std::path::Path,
    summary: &serde_json::Value,
    depth: u32,
) -> Result<serde_json::Value> {
    use heapscan_meshvol::{
        BallPivotingOptions, PoissonOptions, RenderOptions, ball_pivoting, poisson, render,
    };
    let mut rows = Vec::new();
    for s in summary["shapes"].as_array().map(Vec::as_slice).unwrap_or_default() {
        let name = s["name"].as_str().unwrap_or("?");
        let cloud = heapscan_pointcloud::PointCloud::read(&dir.join(format!("{name}_cloud.ply")))?;
        let normals = cloud.normals.clone().unwrap_or_default();
        let analytic = s["volume_m3"].as_f64().unwrap_or(f64::NAN);
        for method in ["poisson", "bpa+fill"] {
            let t = Instant::now();
            let mut mesh = if method == "poisson" {
                poisson(&cloud.positions, &normals, &PoissonOptions { depth, ..PoissonOptions::default() })?
                    .mesh
            } else {
                // The small holes a noisy cloud leaves are closed, as the volume needs a closed surface.
                let mut mesh =
                    ball_pivoting(&cloud.positions, &normals, &BallPivotingOptions::default())?.mesh;
                let fill = heapscan_meshvol::RepairOptions { fill_holes_max_edges: 40, ..Default::default() };
                heapscan_meshvol::repair(&mut mesh, &fill);
                mesh
            };
            let seconds = t.elapsed().as_secs_f64();
            heapscan_meshvol::remove_unused_vertices(&mut mesh);
            let r = heapscan_meshvol::measure(&mesh);
            let stem = if method == "poisson" { "poisson" } else { "bpa" };
            let file = dir.join(format!("{name}_{stem}.ply"));
            heapscan_meshvol::io::write_mesh(&file, &mesh)?;
            let picture =
                render(&mesh, &RenderOptions { width: 400, height: 300, ..RenderOptions::default() });
            heapscan_pointcloud::io::png::write_rgb8(
                &dir.join(format!("{name}_{stem}.png")),
                picture.width,
                picture.height,
                &picture.rgb,
            )?;
            rows.push(json!({
                "name": name,
                "method": method,
                "faces": r.topology.faces,
                "seconds": seconds,
                "boundary_edges": r.topology.boundary_edges,
                "watertight": r.topology.watertight,
                "volume_m3": r.volume_m3,
                "analytic_m3": analytic,
                "error_percent": r.volume_m3.map(|v| 100.0 * (v / analytic - 1.0)),
            }));
        }
    }
    Ok(json!({ "kind": "mesh", "meshes": rows }))
}

/// Few-shot segmentation: trains the geodesic classifier on three single-class `bin` scenes (a fourth for early
/// stopping), segments held-out scenes, writes one overlay and compares the paper's mean IoU with the baselines.
fn geodesic_step(root: &std::path::Path, seed: u64, quick: bool) -> Result<serde_json::Value> {
    use heapscan_fixtures::items::ItemClass;
    use heapscan_geodesic::{Method, SegmentOptions, TrainOptions, evaluate, segment, train};
    let class = ItemClass::Taro;
    let make = |name: &str, seed: u64, count: u64| -> Result<Vec<heapscan_geodesic::AnnotatedDepth>> {
        let dir = root.join("geodesic").join(name);
        let args = BinArgs {
            common: Common { out: dir.clone(), seed },
            count,
            width: 320,
            height: 240,
            items_min: 8,
            items_max: 15,
            fill_holes: false,
            classes: vec![class],
        };
        bin(&args, false)?;
        super::geodesic::load_scenes(&[dir], None)
    };
    let train_set = make("train", seed, 4)?;
    let test = make("test", seed + 1, if quick { 4 } else { 10 })?;
    let t = Instant::now();
    let (net, report) = train(&train_set[..3], &train_set[3..], &TrainOptions::default(), |_| {})?;
    let train_seconds = t.elapsed().as_secs_f64();
    let options = SegmentOptions::default();
    let mut rows = Vec::new();
    for method in [Method::Geodesic, Method::KMeans, Method::Gmm] {
        let r = evaluate(method, Some(&net), &test, &options)?;
        rows.push(json!({
            "method": method.name(), "mean_iou": r.mean_iou, "matched_iou": r.matched_iou,
            "instances": r.instances, "ms_per_instance": r.ms_per_instance,
        }));
    }
    // The paper's own procedure beside the default (accurate) preset: the convex hull of one round of 1000
    // endpoints.
    let r = evaluate(Method::Geodesic, Some(&net), &test, &SegmentOptions::paper())?;
    rows.insert(
        1,
        json!({
            "method": "geodesic, paper", "mean_iou": r.mean_iou, "matched_iou": r.matched_iou,
            "instances": r.instances, "ms_per_instance": r.ms_per_instance,
        }),
    );
    let first = &test[0];
    let seg = segment(&net, &first.depth, first.intrinsics.as_ref(), first.roi.as_ref(), &options)?;
    let overlay = root.join("geodesic/overlay.png");
    heapscan_pointcloud::io::png::write_rgb8(
        &overlay,
        seg.width,
        seg.height,
        &heapscan_geodesic::overlay::overlay(&first.depth, &seg),
    )?;
    Ok(json!({
        "kind": "geodesic", "class": class.name(), "train_images": 3, "test_images": test.len(),
        "train_seconds": train_seconds, "best_epoch": report.best_epoch, "methods": rows, "overlay": overlay,
    }))
}

/// Structure from motion on the heap photos: cameras and points against the fixture's true cameras.
fn sfm_step(dir: &std::path::Path) -> Result<serde_json::Value> {
    let (photos, warnings) = heapscan_sfm::read_photo_dir(&dir.join("images"))?;
    // The fixture placed a printed marker of known side beside the heap: it sets the scale.
    let scene: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("truth/scene.json"))?)?;
    let options = heapscan_sfm::SfmOptions {
        marker_size_m: scene["marker"]["size_m"].as_f64(),
        ..heapscan_sfm::SfmOptions::default()
    };
    let result = heapscan_sfm::reconstruct(&photos, None, &options, &|_, _, _| {})?;
    heapscan_sfm::write_model(&result.reconstruction, &dir.join("sfm"))?;
    let truth = heapscan_pointcloud::colmap::ColmapModel::read_text(&dir.join("truth"))?;
    let c = heapscan_sfm::evaluate::compare(&result.reconstruction, &truth);
    let s = &result.summary;
    let sc = &result.scale;
    // The model is in metres: its camera spread against the true one, and what GPS alone would have given.
    let scale_error = c.as_ref().map(|c| 100.0 * (1.0 / c.scale - 1.0));
    let gps_alone = sc.gps_scale.or((sc.source == "gps").then_some(sc.scale));
    let gps_error = c.as_ref().zip(gps_alone).map(|(c, g)| 100.0 * (g / sc.scale / c.scale - 1.0));
    let all_warnings: Vec<String> = warnings.into_iter().chain(result.warnings.iter().cloned()).collect();
    Ok(json!({
        "kind": "sfm", "images": s.images, "registered": s.registered, "points": s.points,
        "mean_reprojection_error_px": s.mean_reprojection_error_px,
        "rotation_error_mean_deg": c.as_ref().map(|c| c.rotation_error_mean_deg),
        "centre_error_percent": c.as_ref().map(|c| 100.0 * c.centre_error_mean / c.scene_size),
        "scale_source": sc.source, "scale_error_percent": scale_error, "gps_scale_error_percent": gps_error,
        "model": dir.join("sfm"), "warnings": all_warnings,
    }))
}

/// The whole photos → volume pipeline on the heap photos, against the exact volume.
fn volume_step(dir: &std::path::Path, quick: bool) -> Result<serde_json::Value> {
    use super::dense::DenseSettings;
    use super::volume::heap::{VolumeSettings, measure_heap};
    let scene: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("truth/scene.json"))?)?;
    let truth = scene["volume_m3"].as_f64().unwrap_or(f64::NAN);
    let d = heapscan_sfm::dense::DenseOptions::default();
    let settings = VolumeSettings {
        marker_size_m: scene["marker"]["size_m"].as_f64(),
        surface: super::mesh::Method::Poisson,
        dense: DenseSettings {
            dense_size: if quick { 320 } else { d.max_image_size },
            dense_iterations: d.patch_match.iterations,
            dense_sources: d.max_sources,
            window_radius: d.patch_match.window_radius,
            min_views: d.fusion.min_views,
            max_cost: d.fusion.max_cost,
            dense_seed: 0,
        },
        poisson_depth: 8,
        surface_points: 40_000,
        bootstrap: 100,
        complete: true,
        fill: heapscan_meshvol::heap_completion::Fill::Smooth,
        refine_focal: false,
        region: None,
        write: true,
    };
    let out = dir.join("volume");
    let o = measure_heap("demo heap", &dir.join("images"), &out, &settings)?;
    super::volume::write_report(&o, Some(truth), &out)?;
    let r = &o.report;
    let [lo, hi] = r.uncertainty.interval_m3;
    let completed = r.completion.as_ref().map_or(0.0, |c| 100.0 * c.hidden_volume / r.volume_m3.max(1e-12));
    Ok(json!({
        "kind": "volume", "true_m3": truth, "volume_m3": r.volume_m3, "error_percent": 100.0 * (r.volume_m3 / truth - 1.0),
        "interval_m3": [lo, hi], "covers": lo <= truth && truth <= hi, "scale_source": r.scale_source,
        "completed_percent": completed, "seconds": r.seconds[3], "sheet": out.join("sheet.png"), "advice": r.advice,
    }))
}

/// Heap region: the MLP trained on another heap's photos, and the edge-density finder, on the demo heap's photos;
/// box IoU against the true heap extent.
fn heap_region_step(root: &std::path::Path, seed: u64) -> Result<serde_json::Value> {
    use heapscan_segnet::heap_region::{box_iou, edges, mlp, read_heap_set};
    let train_dir = root.join("heap_train");
    let o = heapscan_fixtures::heap::HeapOptions { width: 640, height: 480, ..Default::default() };
    heapscan_fixtures::heap::write_heap(&train_dir, seed + 1000, &o, &|_| {})?;
    let train = read_heap_set(&train_dir)?;
    let model = mlp::PatchMlp::train(&train, &mlp::MlpOptions::default(), &|_, _| {})?;
    let test = read_heap_set(&root.join("heap"))?;
    let mut iou_mlp = Vec::new();
    let mut iou_edges = Vec::new();
    for p in &test {
        let Some(truth) = p.truth_box() else { continue };
        iou_mlp.push(model.find(&p.image)?.map_or(0.0, |r| box_iou(&r.bbox, &truth)));
        iou_edges.push(
            edges::find(&p.image, &edges::EdgeDensityOptions::default())?
                .map_or(0.0, |r| box_iou(&r.bbox, &truth)),
        );
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    Ok(json!({
        "kind": "heap-region", "photos": iou_mlp.len(), "trained_on": train.len(),
        "mean_box_iou_mlp": mean(&iou_mlp), "mean_box_iou_edges": mean(&iou_edges),
    }))
}

/// Detector: the compact Cascade Mask R-CNN trained on `rgbd` scenes, COCO mask and box AP on held-out scenes,
/// and `extract` (detector → masks → per-class clouds) over those scenes with its frame rate.
fn detector_step(root: &std::path::Path, seed: u64, quick: bool) -> Result<serde_json::Value> {
    use heapscan_pointcloud::coco::CocoDataset;
    use heapscan_pointcloud::coco_eval::{IouType, evaluate};
    use heapscan_segnet::training::{Dataset, ModelConfig, TrainOptions, Trainer};
    use heapscan_segnet::{Detector, DetectorOptions};
    let scenes = |name: &str, seed: u64, count: u64| -> Result<std::path::PathBuf> {
        let dir = root.join(name);
        let args = BinArgs {
            common: Common { out: dir.clone(), seed },
            count,
            width: 320,
            height: 240,
            items_min: 2,
            items_max: 20,
            fill_holes: false,
            classes: Vec::new(),
        };
        bin(&args, true)?;
        Ok(dir)
    };
    let (train_n, test_n, steps) = if quick { (6, 2, 60) } else { (20, 10, 400) };
    let train_dir = scenes("detector_train", seed + 2000, train_n)?;
    let test_dir = scenes("detector_test", seed + 3000, test_n)?;
    let data = Dataset::from_coco(&train_dir.join("coco.json"), &train_dir)?;
    let config = if quick {
        ModelConfig { widths: [8, 8, 16, 32], fpn_channels: 16, fc_features: 64, ..ModelConfig::compact(4) }
    } else {
        ModelConfig::compact(4)
    };
    // Lighter sampling than the full training (1000 proposals, 256 RoIs per stage) keeps the demo short.
    let step = heapscan_segnet::training::StepOptions {
        rpn_pre_nms_top_n: 1000,
        rpn_post_nms_top_n: 1000,
        roi_batch: 256,
        mask_rois: 32,
        ..Default::default()
    };
    let options = TrainOptions {
        iterations: steps,
        warmup: steps / 10,
        checkpoint_every: steps,
        step,
        ..Default::default()
    };
    let mut trainer = Trainer::new(config, data.class_names.clone(), options)?;
    let pb = crate::progress::bar(steps as u64, "train");
    let summary = trainer.train(&data, None, |r| pb.set_position(r.step as u64))?;
    pb.finish_and_clear();
    let model = root.join("detector.safetensors");
    trainer.export(&model, 240, 320)?;

    let gt = CocoDataset::read(&test_dir.join("coco.json"))?;
    let options = DetectorOptions {
        transform: heapscan_segnet::resize::InputTransform {
            min_size: 240,
            max_size: 320,
            ..Default::default()
        },
        ..Default::default()
    };
    let detector = Detector::load(&model, options)?;
    let mut results = Vec::new();
    for im in &gt.images {
        let image = heapscan_pointcloud::ColorImage::read(&test_dir.join(&im.file_name))?;
        let dets = detector.detect(&image)?;
        let categories: Vec<u64> = gt.categories.iter().map(|c| c.id).collect();
        results.extend(super::detect::results(im.id, &dets, im.width, im.height, 0.5, &categories));
    }
    let results: Vec<_> =
        results.iter().map(heapscan_pointcloud::coco_eval::CocoResult::from_annotation).collect();
    let segm = evaluate(&gt, &results, IouType::Segm)?;
    let bbox = evaluate(&gt, &results, IouType::Bbox)?;
    let extract_args = super::extract::ExtractArgs::for_frames(
        model.clone(),
        test_dir.clone(),
        root.join("detector_clouds"),
    );
    let extracted = super::extract::extract_frames(&extract_args)?;
    Ok(json!({
        "kind": "detector", "trained_on": data.samples.len(), "steps": summary.steps,
        "train_seconds": summary.seconds, "final_loss": summary.final_losses.total,
        "held_out": gt.images.len(), "mask_ap": segm.as_array()[0], "mask_ap50": segm.as_array()[1],
        "box_ap": bbox.as_array()[0], "extract_fps": extracted["fps"],
        "note": "a short demo training; BENCHMARKS.md has the full run (mask AP on 50 held-out 640x480 scenes)",
    }))
}

/// Runs `heapscan demo`.
pub fn run(args: &DemoArgs, json_out: bool) -> Result<()> {
    let tmp;
    let root = match &args.out {
        Some(p) => p.clone(),
        None => {
            tmp = tempfile::tempdir().context("creating a temporary folder")?;
            tmp.path().to_path_buf()
        }
    };
    let common = |name: &str| Common { out: root.join(name), seed: args.seed };
    let bin_args = |name: &str| BinArgs {
        common: common(name),
        count: 1,
        width: if args.quick { 320 } else { 640 },
        height: if args.quick { 240 } else { 480 },
        items_min: 2,
        items_max: 30,
        fill_holes: false,
        classes: Vec::new(),
    };
    let mut steps = Vec::new();
    let t = Instant::now();
    steps.push(("fixtures bin", bin(&bin_args("bin"), false)?, t.elapsed()));
    let t = Instant::now();
    steps.push(("fixtures rgbd", bin(&bin_args("rgbd"), true)?, t.elapsed()));
    let t = Instant::now();
    let cloud_args = CloudArgs::for_frames(root.join("rgbd"), root.join("clouds"));
    steps.push(("cloud (masks -> per-class clouds, MCAP)", extract(&cloud_args)?, t.elapsed()));
    let t = Instant::now();
    let heap_args = HeapArgs {
        common: common("heap"),
        width: if args.quick { 800 } else { 1600 },
        height: if args.quick { 600 } else { 1200 },
        views: 8,
        arc: 180.0,
        no_marker: false,
        gps_noise: 3.0,
    };
    steps.push(("fixtures heap", heap(&heap_args)?, t.elapsed()));
    let t = Instant::now();
    steps.push((
        "heap volume (true surface above the fitted ground)",
        heap_volume(&root.join("heap"))?,
        t.elapsed(),
    ));
    let t = Instant::now();
    let points = if args.quick { 2_000 } else { 20_000 };
    let shapes_summary = shapes(&ShapesArgs { common: common("shapes"), points, noise: 0.002 })?;
    steps.push(("fixtures shapes", shapes_summary.clone(), t.elapsed()));
    let t = Instant::now();
    let measured = measure_shapes(&root.join("shapes"), &shapes_summary)?;
    steps.push(("measure (meshes -> volume, watertight)", measured, t.elapsed()));
    let t = Instant::now();
    steps.push(("cloud ops (normals, Poisson disk 1:6)", cloud_ops(&root.join("shapes"))?, t.elapsed()));
    let t = Instant::now();
    steps.push((
        "geodesic (train on 3 depth images, segment held-out ones)",
        geodesic_step(&root, args.seed, args.quick)?,
        t.elapsed(),
    ));
    let t = Instant::now();
    let depth = if args.quick { 6 } else { 8 };
    let meshes = reconstruct_shapes(&root.join("shapes"), &shapes_summary, depth)?;
    steps.push(("mesh (screened Poisson and ball pivoting of the noisy clouds)", meshes, t.elapsed()));
    let t = Instant::now();
    steps.push((
        "sfm (8 heap photos -> cameras and points, COLMAP model)",
        sfm_step(&root.join("heap"))?,
        t.elapsed(),
    ));

    let t = Instant::now();
    steps.push((
        "volume (photos -> dense cloud -> surface -> metric volume, one command)",
        volume_step(&root.join("heap"), args.quick)?,
        t.elapsed(),
    ));

    let t = Instant::now();
    steps.push((
        "heap region (MLP trained on another heap's photos; edge density)",
        heap_region_step(&root, args.seed)?,
        t.elapsed(),
    ));

    let t = Instant::now();
    steps.push((
        "detector (compact Cascade Mask R-CNN trained on rgbd scenes; COCO AP; extract)",
        detector_step(&root, args.seed, args.quick)?,
        t.elapsed(),
    ));

    if json_out {
        let report: Vec<_> = steps
            .iter()
            .map(|(name, summary, dt)| json!({ "step": name, "seconds": dt.as_secs_f64(), "summary": summary }))
            .collect();
        outln!("{}", serde_json::to_string_pretty(&json!({ "out": root, "steps": report }))?);
    } else {
        outln!("heapscan demo in {}", root.display());
        for (name, summary, dt) in &steps {
            outln!("\n== {name} ({:.1} s)", dt.as_secs_f64());
            print_summary(summary, false);
        }
        if args.out.is_none() {
            outln!("\n(files removed; pass --out DIR to keep them)");
        }
    }
    Ok(())
}
