//! One PatchMatch depth map (480×360, 4 source views, the default iterations) and the fusion of eight, on renders
//! of a `heap` fixture with its exact cameras.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use heapscan_fixtures::heap::{HeapOptions, generate};
use heapscan_sfm::camera::Camera;
use heapscan_sfm::dense::{DenseInput, DenseOptions, DenseView, SparsePoint, fuse, patch_match};

fn bench(c: &mut Criterion) {
    let scene =
        generate(7, &HeapOptions { width: 480, height: 360, views: 8, ..HeapOptions::default() }).unwrap();
    let views: Vec<DenseView> = (0..scene.cameras.len())
        .map(|i| {
            let cam = &scene.cameras[i];
            let k = cam.intrinsics;
            let camera = Camera::centred(k.width, k.height, k.fx);
            DenseView::from_rgb(&format!("v{i}"), &camera, cam.cam_from_world, &scene.render_photo(i), 480)
                .unwrap()
        })
        .collect();
    let sparse = scene
        .mesh
        .vertices
        .iter()
        .step_by(50)
        .map(|v| SparsePoint {
            point_in_world: *v,
            views: (0..scene.cameras.len()).filter(|&i| scene.visible(i, v).is_some()).collect(),
        })
        .filter(|p| p.views.len() >= 2)
        .collect();
    let input = DenseInput { views, sparse };
    let options = DenseOptions::default();
    let depth: Vec<f64> = input
        .sparse
        .iter()
        .filter(|p| p.views.contains(&3))
        .map(|p| (input.views[3].cam_from_world * p.point_in_world).z)
        .collect();
    let (lo, hi) = depth.iter().fold((f64::INFINITY, 0.0f64), |(l, h), &d| (l.min(d), h.max(d)));
    let mut group = c.benchmark_group("dense");
    group.sample_size(10);
    group.bench_function("patch_match_480x360_4_sources", |b| {
        b.iter(|| patch_match(&input.views, 3, &[2, 4, 1, 5], (0.8 * lo, 1.2 * hi), &options.patch_match))
    });
    let result = heapscan_sfm::dense::densify(&input, &options, &|_, _| {}).unwrap();
    group.bench_function("fuse_8_depth_maps_480x360", |b| {
        b.iter(|| fuse(&input.views, &result.maps, &options.fusion).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
