//! The demo's steps past the fixtures: each runs a stage or a pipeline through the library and scores it
//! against the scene's truth.

use std::path::Path;
use std::time::Instant;

use heapscan_fixtures::items::ItemClass;
use heapscan_meshvol::{
    BallPivotingOptions, GroundOptions, PoissonOptions, RenderOptions, RepairOptions, SurfaceMethod,
    fit_ground, measure, reconstruct_surface, remove_unused_vertices, render, repair, volume_above,
};
use heapscan_pointcloud::PointCloud;
use heapscan_pointcloud::colmap::ColmapModel;
use heapscan_pointcloud::io::png::write_rgb8;

use heapscan_fixtures::bin_scene::BinOptions;

use super::summary::{
    CloudOpsSummary, CueSummary, DetectorSummary, GeodesicSummary, HeapRegionSummary, MeshVolume,
    MethodScore, SfmStepSummary, StepSummary, SurfaceRow, VolumeStepSummary,
};
use crate::Result;
use crate::extract::{ExtractOptions, run_extract};
use crate::fixtures::{ShapesSummary, write_bins};
use crate::progress::Progress;
use crate::progress::Silent;
use crate::scenes::load_annotated_scenes;
use crate::volume::{VolumeOptions, measure_heap, read_marker_size, read_true_volume};

fn error_percent(v: Option<f64>, exact: f64) -> Option<f64> {
    v.map(|v| 100.0 * (v / exact - 1.0))
}

/// The heap fixture's true surface closed against its RANSAC-fitted ground, against the exact volume.
pub(crate) fn true_heap_volume(dir: &Path) -> Result<StepSummary> {
    let mesh = heapscan_meshvol::io::read_mesh(&dir.join("truth/heap.ply"))?;
    let plane = fit_ground(&mesh, &GroundOptions::default())?;
    let volume = volume_above(&mesh, &plane);
    let exact = read_true_volume(&dir.join("truth/scene.json"))?;
    Ok(StepSummary::Measure {
        meshes: vec![MeshVolume {
            name: "heap".into(),
            watertight: false,
            volume_m3: Some(volume),
            analytic_m3: exact,
            error_percent: error_percent(Some(volume), exact),
        }],
    })
}

/// Every shape mesh read back, checked, and its volume against the analytic one.
pub(crate) fn measure_shapes(shapes: &ShapesSummary) -> Result<StepSummary> {
    let mut meshes = Vec::new();
    for s in &shapes.shapes {
        let mesh = heapscan_meshvol::io::read_mesh(&shapes.out.join(format!("{}.ply", s.name)))?;
        let r = measure(&mesh);
        meshes.push(MeshVolume {
            name: s.name.clone(),
            watertight: r.topology.watertight,
            volume_m3: r.volume_m3,
            analytic_m3: s.volume_m3,
            error_percent: error_percent(r.volume_m3, s.volume_m3),
        });
    }
    Ok(StepSummary::Measure { meshes })
}

/// Normals and Poisson-disk subsampling on the sphere's noisy cloud: the estimated normals' angle to the true
/// ones the fixture stores, and the count kept.
pub(crate) fn cloud_ops(dir: &Path) -> Result<StepSummary> {
    use heapscan_pointcloud::ops::{
        NormalOptions, NormalOrientation, PoissonDiskOptions, estimate_normals, poisson_disk_subsample,
    };
    let cloud = PointCloud::read(&dir.join("sphere_cloud.ply"))?;
    let truth = cloud.normals.clone().unwrap_or_default();
    let estimated = estimate_normals(
        &cloud.positions,
        &NormalOptions { k: 30, orientation: NormalOrientation::SpanningTree },
    )?;
    let mean_deg = estimated
        .iter()
        .zip(&truth)
        .map(|(a, b)| f64::from(a.dot(b).clamp(-1.0, 1.0).acos().to_degrees()))
        .sum::<f64>()
        / truth.len().max(1) as f64;
    let kept = poisson_disk_subsample(&cloud, &PoissonDiskOptions::ratio(cloud.len(), 6))?.len();
    Ok(StepSummary::CloudOps(CloudOpsSummary {
        points: cloud.len(),
        normal_error_mean_deg: mean_deg,
        poisson_disk_kept: kept,
    }))
}

/// Surfaces from the shapes' noisy clouds by screened Poisson and ball pivoting (its small holes closed, as a
/// volume needs a closed surface), against the analytic volumes; meshes and pictures beside the clouds.
pub(crate) fn reconstruct_shapes(shapes: &ShapesSummary, depth: u32) -> Result<StepSummary> {
    let mut meshes = Vec::new();
    let poisson_options = PoissonOptions { depth, ..PoissonOptions::default() };
    for s in &shapes.shapes {
        let cloud = PointCloud::read(&shapes.out.join(format!("{}_cloud.ply", s.name)))?;
        let normals = cloud.normals.clone().unwrap_or_default();
        for method in [SurfaceMethod::Poisson, SurfaceMethod::Bpa] {
            let t = Instant::now();
            let mut mesh = reconstruct_surface(
                &cloud.positions,
                &normals,
                method,
                &poisson_options,
                &BallPivotingOptions::default(),
            )?;
            if method == SurfaceMethod::Bpa {
                repair(&mut mesh, &RepairOptions { fill_holes_max_edges: 40, ..Default::default() });
            }
            let seconds = t.elapsed().as_secs_f64();
            remove_unused_vertices(&mut mesh);
            let r = measure(&mesh);
            heapscan_meshvol::io::write_mesh(&shapes.out.join(format!("{}_{method}.ply", s.name)), &mesh)?;
            let picture =
                render(&mesh, &RenderOptions { width: 400, height: 300, ..RenderOptions::default() });
            write_rgb8(
                &shapes.out.join(format!("{}_{method}.png", s.name)),
                picture.width,
                picture.height,
                &picture.rgb,
            )?;
            meshes.push(SurfaceRow {
                name: s.name.clone(),
                method: if method == SurfaceMethod::Bpa { "bpa+fill".into() } else { method.name().into() },
                faces: r.topology.faces,
                seconds,
                boundary_edges: r.topology.boundary_edges,
                watertight: r.topology.watertight,
                volume_m3: r.volume_m3,
                analytic_m3: s.volume_m3,
                error_percent: error_percent(r.volume_m3, s.volume_m3),
            });
        }
    }
    Ok(StepSummary::Mesh { meshes })
}

/// Few-shot segmentation: the geodesic classifier trained on three single-class `bin` scenes (a fourth for
/// early stopping), held-out scenes segmented by the accurate preset, the paper's procedure and the baselines;
/// one overlay.
pub(crate) fn geodesic(root: &Path, seed: u64, quick: bool) -> Result<StepSummary> {
    use heapscan_geodesic::{Method, SegmentOptions, TrainOptions, evaluate, segment, train};
    let class = ItemClass::Taro;
    let make = |name: &str, seed: u64, count: u64| -> Result<Vec<heapscan_geodesic::AnnotatedDepth>> {
        let dir = root.join("geodesic").join(name);
        let o = BinOptions {
            width: 320,
            height: 240,
            items_min: 8,
            items_max: 15,
            classes: vec![class],
            ..BinOptions::default()
        };
        write_bins(&dir, seed, count, &o, false, &Silent)?;
        load_annotated_scenes(&[dir], None)
    };
    let train_set = make("train", seed, 4)?;
    let test = make("test", seed + 1, if quick { 4 } else { 10 })?;
    let t = Instant::now();
    let (net, report) = train(&train_set[..3], &train_set[3..], &TrainOptions::default(), |_| {})?;
    let train_seconds = t.elapsed().as_secs_f64();
    let options = SegmentOptions::default();
    let score = |name: &str, r: heapscan_geodesic::EvalReport| MethodScore {
        method: name.into(),
        mean_iou: r.mean_iou,
        matched_iou: r.matched_iou,
        instances: r.instances,
        ms_per_instance: r.ms_per_instance,
    };
    let mut methods = Vec::new();
    methods.push(score(Method::Geodesic.name(), evaluate(Method::Geodesic, Some(&net), &test, &options)?));
    // The paper's own procedure beside the default (accurate) preset: the convex hull of one round of 1000
    // endpoints.
    methods.push(score(
        "geodesic, paper",
        evaluate(Method::Geodesic, Some(&net), &test, &SegmentOptions::paper())?,
    ));
    for method in [Method::KMeans, Method::Gmm] {
        methods.push(score(method.name(), evaluate(method, Some(&net), &test, &options)?));
    }
    let first = &test[0];
    let seg = segment(&net, &first.depth, first.intrinsics.as_ref(), first.roi.as_ref(), &options)?;
    let overlay = root.join("geodesic/overlay.png");
    write_rgb8(&overlay, seg.width, seg.height, &heapscan_geodesic::overlay::overlay(&first.depth, &seg))?;
    Ok(StepSummary::Geodesic(GeodesicSummary {
        class: class.name().into(),
        train_images: 3,
        test_images: test.len(),
        train_seconds,
        best_epoch: report.best_epoch,
        methods,
        overlay,
    }))
}

/// Structure from motion on the heap photos, the marker setting the scale: cameras and points against the
/// fixture's true cameras, and what GPS alone would have given.
pub(crate) fn sfm(dir: &Path) -> Result<StepSummary> {
    let (photos, warnings) = heapscan_sfm::read_photo_dir(&dir.join("images"))?;
    let options = heapscan_sfm::SfmOptions {
        marker_size_m: read_marker_size(&dir.join("truth/scene.json"))?,
        ..heapscan_sfm::SfmOptions::default()
    };
    let result = heapscan_sfm::reconstruct(&photos, None, &options, &|_, _, _| {})?;
    heapscan_sfm::write_model(&result.reconstruction, &dir.join("sfm"))?;
    let truth = ColmapModel::read_text(&dir.join("truth"))?;
    let c = heapscan_sfm::evaluate::compare(&result.reconstruction, &truth);
    let (s, sc) = (&result.summary, &result.scale);
    // The model is in metres: its camera spread against the true one, and what GPS alone would have given.
    let gps_alone = sc.gps_scale.or((sc.source == heapscan_sfm::ScaleSource::Gps).then_some(sc.scale));
    Ok(StepSummary::Sfm(SfmStepSummary {
        images: s.images,
        registered: s.registered,
        points: s.points,
        mean_reprojection_error_px: s.mean_reprojection_error_px,
        rotation_error_mean_deg: c.as_ref().map(|c| c.rotation_error_mean_deg),
        centre_error_percent: c.as_ref().map(|c| 100.0 * c.centre_error_mean / c.scene_size),
        scale_source: sc.source,
        scale_error_percent: c.as_ref().map(|c| 100.0 * (1.0 / c.scale - 1.0)),
        gps_scale_error_percent: c
            .as_ref()
            .zip(gps_alone)
            .map(|(c, g)| 100.0 * (g / sc.scale / c.scale - 1.0)),
        model: dir.join("sfm"),
        warnings: warnings.into_iter().chain(result.warnings.iter().cloned()).collect(),
    }))
}

/// The whole photos → volume pipeline on the heap photos, against the exact volume; the outputs and the sheet
/// in `heap/volume/`.
pub(crate) fn volume(dir: &Path, quick: bool, progress: &dyn Progress) -> Result<StepSummary> {
    let scene = dir.join("truth/scene.json");
    let truth = read_true_volume(&scene)?;
    let mut options = VolumeOptions { marker_size_m: read_marker_size(&scene)?, ..VolumeOptions::default() };
    if quick {
        options.dense.max_image_size = 320;
    }
    let mut m = measure_heap(&dir.join("images"), &options, progress)?;
    m.report.id = "demo heap".into();
    m.report.compare_with_truth(truth);
    let out = dir.join("volume");
    m.write(&out)?;
    let r = &m.report;
    Ok(StepSummary::Volume(VolumeStepSummary {
        true_m3: truth,
        volume_m3: r.volume_m3,
        error_percent: 100.0 * (r.volume_m3 / truth - 1.0),
        interval_m3: r.uncertainty.interval_m3,
        covers: r.uncertainty.interval_m3.contains(truth),
        scale_source: r.scale_source,
        cues: r
            .scale_cues
            .cues
            .iter()
            .map(|c| {
                let alone =
                    c.factor.is_finite().then(|| r.volume_m3 * (c.factor / r.scale_cues.factor).powi(3));
                CueSummary {
                    kind: c.kind,
                    volume_alone_m3: alone,
                    error_percent: alone.map(|v| 100.0 * (v / truth - 1.0)),
                    volume_rel_std: c.rel_std.is_finite().then_some(3.0 * c.rel_std),
                    weight: c.weight,
                    detail: c.detail.clone(),
                }
            })
            .collect(),
        completed_percent: r
            .completion
            .as_ref()
            .map_or(0.0, |c| 100.0 * c.hidden_volume / r.volume_m3.max(1e-12)),
        seconds: r.seconds.total,
        sheet: out.join("sheet.png"),
        advice: r.advice.clone(),
    }))
}

/// Heap region: the MLP trained on another heap's photos, and edge density, on the demo heap's photos; box IoU
/// against the true heap extent.
pub(crate) fn heap_region(root: &Path, seed: u64) -> Result<StepSummary> {
    use heapscan_segnet::heap_region::{box_iou, edges, mlp, read_heap_set};
    let train_dir = root.join("heap_train");
    let o = heapscan_fixtures::heap::HeapOptions { width: 640, height: 480, ..Default::default() };
    heapscan_fixtures::heap::write_heap(&train_dir, seed + 1000, &o, &|_| {})?;
    let train = read_heap_set(&train_dir)?;
    let model = mlp::PatchMlp::train(&train, &mlp::MlpOptions::default(), &|_, _| {})?;
    let test = read_heap_set(&root.join("heap"))?;
    let (mut iou_mlp, mut iou_edges) = (Vec::new(), Vec::new());
    for p in &test {
        let Some(truth) = p.truth_box() else { continue };
        iou_mlp.push(model.find(&p.image)?.map_or(0.0, |r| box_iou(&r.bbox, &truth)));
        iou_edges.push(
            edges::find(&p.image, &edges::EdgeDensityOptions::default())?
                .map_or(0.0, |r| box_iou(&r.bbox, &truth)),
        );
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    Ok(StepSummary::HeapRegion(HeapRegionSummary {
        photos: iou_mlp.len(),
        trained_on: train.len(),
        mean_box_iou_mlp: mean(&iou_mlp),
        mean_box_iou_edges: mean(&iou_edges),
    }))
}

/// The compact Cascade Mask R-CNN trained on `rgbd` scenes, its COCO mask and box AP on held-out scenes, and
/// `extract` (detector → masks → per-class clouds) over those scenes with its frame rate.
pub(crate) fn detector(root: &Path, seed: u64, quick: bool, progress: &dyn Progress) -> Result<StepSummary> {
    use heapscan_pointcloud::coco::CocoDataset;
    use heapscan_pointcloud::coco_eval::{CocoResult, IouType, evaluate};
    use heapscan_segnet::coco_results::coco_results;
    use heapscan_segnet::training::{Dataset, ModelConfig, StepOptions, TrainOptions, Trainer};
    use heapscan_segnet::{Detector, DetectorOptions};
    let scenes = |name: &str, seed: u64, count: u64| -> Result<std::path::PathBuf> {
        let dir = root.join(name);
        let o = BinOptions { width: 320, height: 240, items_min: 2, items_max: 20, ..BinOptions::default() };
        write_bins(&dir, seed, count, &o, true, &Silent)?;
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
    let step = StepOptions {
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
    progress.begin("train", Some(steps as u64));
    let summary = trainer.train(&data, None, |r| progress.advance(r.step as u64));
    progress.end();
    let summary = summary?;
    let model = root.join("detector.safetensors");
    trainer.export(&model, 240, 320)?;

    let gt = CocoDataset::read(&test_dir.join("coco.json"))?;
    let transform =
        heapscan_segnet::resize::InputTransform { min_size: 240, max_size: 320, ..Default::default() };
    let detector = Detector::load(&model, DetectorOptions { transform, ..Default::default() })?;
    let categories: Vec<u64> = gt.categories.iter().map(|c| c.id).collect();
    let mut results = Vec::new();
    for im in &gt.images {
        let image = heapscan_pointcloud::ColorImage::read(&test_dir.join(&im.file_name))?;
        let dets = detector.detect(&image)?;
        results.extend(coco_results(im.id, &dets, im.width, im.height, 0.5, &categories));
    }
    let results: Vec<_> = results.iter().map(CocoResult::from_annotation).collect();
    let segm = evaluate(&gt, &results, IouType::Segm)?;
    let bbox = evaluate(&gt, &results, IouType::Bbox)?;
    let extracted = run_extract(
        &ExtractOptions::for_frames(model.clone(), test_dir, root.join("detector_clouds")),
        progress,
    )?;
    Ok(StepSummary::Detector(DetectorSummary {
        trained_on: data.samples.len(),
        steps: summary.steps,
        train_seconds: summary.seconds,
        final_loss: f64::from(summary.final_losses.total),
        held_out: gt.images.len(),
        mask_ap: segm.ap,
        mask_ap50: segm.ap50,
        box_ap: bbox.ap,
        extract_fps: extracted.fps,
        model,
    }))
}
