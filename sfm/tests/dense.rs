//! Dense stereo on `heap` fixture photos with their exact cameras: depth maps against ray-cast truth depths and
//! the fused cloud against the true surface.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use heapscan_fixtures::heap::{HeapOptions, HeapScene, generate};
use heapscan_fixtures::raycast::Ray;
use heapscan_pointcloud::nalgebra::{Point3, Vector3};
use heapscan_sfm::camera::Camera;
use heapscan_sfm::dense::{DenseInput, DenseOptions, DenseView, SparsePoint, densify};

/// Share of fused points within `CLOSE_M` of the true surface.
const CLOSE_SHARE: f64 = 0.9;
/// Distance to the true surface that counts as close (m): about one pixel's footprint at these renders
/// (320×240, ~6 m away: 2.6 cm per pixel).
const CLOSE_M: f64 = 0.03;
/// Share of each view's pixels on the ground or the heap (not the sky) that dense stereo must confirm.
const CONFIRMED_SHARE: f64 = 0.25;

fn scene_input(scene: &HeapScene) -> DenseInput {
    let views = scene
        .cameras
        .iter()
        .enumerate()
        .map(|(i, cam)| {
            let k = cam.intrinsics;
            let camera = Camera { k1: 0.0, k2: 0.0, ..Camera::centred(k.width, k.height, k.fx) };
            DenseView::from_rgb(&format!("v{i}"), &camera, cam.cam_from_world, &scene.render_photo(i), 4096)
                .unwrap()
        })
        .collect();
    // Sparse points: samples of the true surface with the views that see them.
    let mut sparse = Vec::new();
    for (k, v) in scene.mesh.vertices.iter().enumerate().step_by(37) {
        let seen: Vec<usize> = (0..scene.cameras.len()).filter(|&i| scene.visible(i, v).is_some()).collect();
        if seen.len() >= 2 && k % 2 == 0 {
            sparse.push(SparsePoint { point_in_world: *v, views: seen });
        }
    }
    DenseInput { views, sparse }
}

fn surface_distance(scene: &HeapScene, p: &Point3<f64>) -> f64 {
    let ray = Ray { origin: Point3::new(p.x, p.y, 10.0), dir: -Vector3::z() };
    scene.trace(&ray).map_or(f64::INFINITY, |(_, t, _)| (p.z - (10.0 - t)).abs())
}

#[test]
fn dense_points_lie_on_the_true_surface() {
    let scene =
        generate(5, &HeapOptions { width: 320, height: 240, views: 8, ..HeapOptions::default() }).unwrap();
    let input = scene_input(&scene);
    let result = densify(&input, &DenseOptions::default(), &|_, _| {}).unwrap();
    let n = result.cloud.len();
    let mut distances: Vec<f64> =
        result.cloud.positions.iter().map(|p| surface_distance(&scene, &p.cast::<f64>())).collect();
    distances.sort_by(f64::total_cmp);
    let close = distances.partition_point(|&d| d < CLOSE_M);
    eprintln!("{n} points, {close} close, median {:.4} m; {:?}", distances[n / 2], result.views);
    assert!(close as f64 >= CLOSE_SHARE * n as f64, "{close} of {n} within {CLOSE_M} m");
    for (i, v) in result.views.iter().enumerate() {
        let cam = &scene.cameras[i];
        let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
        let seen =
            (0..w * h).filter(|k| scene.trace(&cam.ray((k % w) as f64, (k / w) as f64)).is_some()).count();
        let share = v.consistent_points as f64 / seen as f64;
        assert!(share >= CONFIRMED_SHARE, "{}: {share}", v.name);
    }
    // Normals face up on the ground and the heap's top.
    let normals = result.cloud.normals.as_ref().unwrap();
    let up = normals.iter().filter(|n| n.z > 0.5).count();
    assert!(up as f64 > 0.8 * n as f64, "{up} of {n} normals up");
}
