//! The depth and registered-cloud routes on rgbd fixture scenes, against their exact truth.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::collections::BTreeMap;

use heapscan_fixtures::bin_scene::{BinOptions, RenderedScene, render_scene};
use heapscan_fixtures::rgbd::shade;
use heapscan_fixtures::sensor::SensorModel;
use heapscan_pointcloud::extract::{
    Backprojector, ExtractOptions, InstanceMask, extract_depth_frame, extract_from_organized,
    extract_through_contour, largest_contour, masks_from_labels,
};
use heapscan_pointcloud::nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use heapscan_pointcloud::{ColorImage, DepthImage, Mask};

/// Output points must equal the analytic back-projection z·((u − cx)/fx, (v − cy)/fy, 1) to this (m).
const ANALYTIC_TOL_M: f64 = 1e-6;
/// Centroid of an instance from noisy depth against the centroid from exact depth over the same pixels (m).
const CENTROID_TOL_M: f32 = 0.002;

fn scene(sensor: SensorModel, seed: u64) -> RenderedScene {
    let opts =
        BinOptions { width: 320, height: 240, items_min: 10, items_max: 10, sensor, ..BinOptions::default() };
    render_scene(seed, 1, &opts, Some(shade)).expect("render")
}

fn exact_sensor() -> SensorModel {
    SensorModel {
        sigma_at_1m: 0.0,
        quantum_m: 0.0,
        edge_jump_m: f64::INFINITY,
        slope_start_deg: 90.0,
        slope_full_deg: 91.0,
        fill_holes: false,
    }
}

fn classes(r: &RenderedScene) -> BTreeMap<u16, (u32, String)> {
    r.scene
        .items
        .iter()
        .map(|i| (i.id, (i.shape.class.category_id() as u32, i.shape.class.name().to_string())))
        .collect()
}

fn color(r: &RenderedScene) -> ColorImage {
    let k = r.scene.camera.intrinsics;
    ColorImage::from_pixels(k.width, k.height, r.color.clone().expect("colour")).expect("colour")
}

#[test]
fn depth_route_points_are_the_analytic_back_projection() {
    let r = scene(exact_sensor(), 3);
    let k = r.scene.camera.intrinsics;
    let masks = masks_from_labels(&r.labels, &classes(&r));
    assert!(masks.len() >= 5);
    let b = Backprojector::new(&k).expect("backprojector");
    let col = color(&r);
    let out =
        extract_depth_frame(&r.depth, &b, Some(&col), &masks, &ExtractOptions::default()).expect("extract");
    assert!(out.warnings.is_empty(), "{:?}", out.warnings);
    for inst in &out.instances {
        assert_eq!(inst.pixels.len(), inst.mask_pixels, "every masked pixel has depth here");
        for (&pix, p) in inst.pixels.iter().zip(&inst.cloud.positions) {
            let (u, v) = ((pix % k.width) as f64, (pix / k.width) as f64);
            let z = r.depth.as_slice()[pix as usize] as f64;
            let expect = Vector3::new(z * (u - k.cx) / k.fx, z * (v - k.cy) / k.fy, z);
            assert!((p.coords.cast::<f64>() - expect).norm() < ANALYTIC_TOL_M);
            assert_eq!(r.labels.as_slice()[pix as usize] as u32, inst.id, "only masked pixels are touched");
        }
        let colours = inst.cloud.colors.as_ref().expect("colours");
        assert!(
            inst.pixels.iter().zip(colours).all(|(&p, c)| col.as_slice()[p as usize] == *c),
            "true colour"
        );
    }
    // One cloud per class, holding exactly its instances' points.
    let total: usize = out.classes.iter().map(|c| c.cloud.len()).sum();
    assert_eq!(total, out.point_count());
    for c in &out.classes {
        let n: usize =
            out.instances.iter().filter(|i| i.class_id == c.class_id).map(|i| i.pixels.len()).sum();
        assert_eq!(c.cloud.len(), n, "class {}", c.class_name);
    }
}

#[test]
fn noisy_centroids_and_surfaces_match_the_truth() {
    let exact = scene(exact_sensor(), 4);
    let noisy = scene(SensorModel::default(), 4);
    let k = exact.scene.camera.intrinsics;
    let b = Backprojector::new(&k).expect("backprojector");
    let masks = masks_from_labels(&noisy.labels, &classes(&noisy));
    let opts = ExtractOptions { flying_jump_m: Some(0.01), ..ExtractOptions::default() };
    let out = extract_depth_frame(&noisy.depth, &b, None, &masks, &opts).expect("extract");
    let truth_depth =
        DepthImage::from_metres(k.width, k.height, exact.exact_depth_m.iter().map(|&d| d as f32).collect())
            .expect("depth");
    let mut checked = 0;
    for inst in out.instances.iter().filter(|i| i.pixels.len() > 200) {
        let truth: Vec<Point3<f32>> = inst
            .pixels
            .iter()
            .map(|&p| b.point(p % k.width, p / k.width, truth_depth.as_slice()[p as usize]))
            .collect();
        let mean = truth.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / truth.len() as f32;
        let got = Vector3::from(inst.summary.expect("summary").centroid);
        assert!(
            (got - mean).norm() < CENTROID_TOL_M,
            "instance {}: centroid off by {} m",
            inst.id,
            (got - mean).norm()
        );
        // Every point lies within the sensor's noise of the true surface along its ray.
        for (p, t) in inst.cloud.positions.iter().zip(&truth) {
            let sigma = noisy.truth.sensor.sigma_at_1m as f32 * t.z * t.z;
            assert!((p.z - t.z).abs() <= 6.0 * sigma + 0.0005 + 1e-6, "{} vs {}", p.z, t.z);
        }
        checked += 1;
    }
    assert!(checked >= 3, "{checked} instances checked");
}

#[test]
fn registered_cloud_and_contour_routes_agree_with_the_depth_route() {
    let r = scene(exact_sensor(), 5);
    let k = r.scene.camera.intrinsics;
    let b = Backprojector::new(&k).expect("backprojector");
    let col = color(&r);
    let organized = b.frame_cloud(&r.depth, Some(&col), true).expect("frame");
    let masks = masks_from_labels(&r.labels, &classes(&r));
    let depth_route =
        extract_depth_frame(&r.depth, &b, Some(&col), &masks, &ExtractOptions::default()).expect("extract");
    // The cloud lives in another frame (a rig 0.3 m to the side, turned 10°): the contour route is told how.
    let cam_from_cloud = Isometry3::from_parts(
        Translation3::new(0.3, -0.05, 0.02),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 10f32.to_radians()),
    );
    let moved = {
        let mut c = organized.dense();
        let cloud_from_cam = cam_from_cloud.inverse();
        c.positions.iter_mut().for_each(|p| *p = cloud_from_cam * *p);
        c
    };
    for (m, inst) in masks.iter().zip(&depth_route.instances) {
        let reg = extract_from_organized(&organized, &m.mask).expect("registered");
        assert_eq!(reg.positions, inst.cloud.positions, "instance {}: registered route = depth route", m.id);
        assert_eq!(reg.colors, inst.cloud.colors);
        let through = extract_through_contour(&moved, &m.mask, &k, &cam_from_cloud).expect("contour");
        // Pixels whose four neighbours are in the mask lie at least 0.7 px inside the contour (which runs through
        // boundary pixel centres): their points must all come through, whatever the rounding of the transform.
        let polygon = largest_contour(&m.mask).expect("contour");
        let interior = |p: u32| {
            let (u, v) = (p % k.width, p / k.width);
            [(u.wrapping_sub(1), v), (u + 1, v), (u, v.wrapping_sub(1)), (u, v + 1)]
                .iter()
                .all(|&(x, y)| m.mask.get(x, y))
                && polygon.contains(u as f64, v as f64)
        };
        let inside = inst.pixels.iter().filter(|&&p| interior(p)).count();
        assert!(
            through.len() >= inside,
            "instance {}: {} points through the contour, {inside} expected at least",
            m.id,
            through.len()
        );
        assert!(
            through.len() as f64 <= 1.1 * inst.pixels.len() as f64 + 20.0,
            "instance {}: few extra points",
            m.id
        );
    }
}

#[test]
fn organized_output_and_bad_input() {
    let r = scene(exact_sensor(), 6);
    let k = r.scene.camera.intrinsics;
    let b = Backprojector::new(&k).expect("backprojector");
    let mut masks = masks_from_labels(&r.labels, &classes(&r));
    let opts = ExtractOptions { organized: true, ..ExtractOptions::default() };
    let out = extract_depth_frame(&r.depth, &b, None, &masks, &opts).expect("extract");
    for inst in &out.instances {
        assert_eq!(inst.cloud.organized, Some((k.width, k.height)));
        assert_eq!(inst.cloud.dense().len(), inst.pixels.len());
        assert!(!inst.cloud.is_dense(), "honest is_dense");
    }
    // An empty mask: a warning and an empty cloud, not an error.
    masks.push(InstanceMask {
        id: 99,
        class_id: 1,
        class_name: "carrot".into(),
        score: None,
        mask: Mask::new(k.width, k.height),
    });
    let out = extract_depth_frame(&r.depth, &b, None, &masks, &ExtractOptions::default()).expect("extract");
    assert!(out.warnings.iter().any(|w| w.contains("instance 99") && w.contains("empty mask")));
    assert!(out.instances.last().expect("last").cloud.is_empty());
    // All-invalid depth: warnings, empty clouds.
    let blank =
        DepthImage::from_metres(k.width, k.height, vec![0.0; (k.width * k.height) as usize]).expect("depth");
    let out =
        extract_depth_frame(&blank, &b, None, &masks[..2], &ExtractOptions::default()).expect("extract");
    assert_eq!(out.point_count(), 0);
    assert!(out.warnings.iter().all(|w| w.contains("no valid depth")) && out.warnings.len() == 2);
    // Sizes that disagree: clear errors naming what is wrong.
    let small = DepthImage::from_metres(10, 10, vec![1.0; 100]).expect("depth");
    let err = extract_depth_frame(&small, &b, None, &masks, &ExtractOptions::default())
        .expect_err("depth size")
        .to_string();
    assert!(err.contains("depth") && err.contains("10x10"), "{err}");
    masks[0].mask = Mask::new(5, 5);
    let err = extract_depth_frame(&r.depth, &b, None, &masks, &ExtractOptions::default())
        .expect_err("mask size")
        .to_string();
    assert!(err.contains("mask of instance"), "{err}");
    let tiny = ColorImage::from_pixels(2, 2, vec![[0; 3]; 4]).expect("colour");
    let err = extract_depth_frame(&r.depth, &b, Some(&tiny), &masks[1..], &ExtractOptions::default())
        .expect_err("colour")
        .to_string();
    assert!(err.contains("colour"), "{err}");
}
