//! The depth route on a 640×480 rgbd fixture frame with 10 masks, and full-frame back-projection.
#![allow(clippy::expect_used, missing_docs)]

use std::collections::BTreeMap;
use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use heapscan_fixtures::bin_scene::{BinOptions, render_scene};
use heapscan_fixtures::rgbd::shade;
use heapscan_pointcloud::ColorImage;
use heapscan_pointcloud::extract::{Backprojector, ExtractOptions, extract_depth_frame, masks_from_labels};

fn depth_route(c: &mut Criterion) {
    let opts = BinOptions { items_min: 10, items_max: 10, ..BinOptions::default() };
    let r = render_scene(7, 1, &opts, Some(shade)).expect("render");
    let k = r.scene.camera.intrinsics;
    let color = ColorImage::from_pixels(k.width, k.height, r.color.clone().expect("colour")).expect("colour");
    let masks = masks_from_labels(&r.labels, &BTreeMap::new());
    assert_eq!(masks.len(), 10, "ten visible items");
    let b = Backprojector::new(&k).expect("backprojector");
    let mut g = c.benchmark_group("depth_route_640x480");
    g.bench_function("10_masks", |bench| {
        bench.iter(|| {
            extract_depth_frame(black_box(&r.depth), &b, Some(&color), &masks, &ExtractOptions::default())
                .expect("extract")
        })
    });
    g.bench_function("full_frame", |bench| {
        bench.iter(|| b.frame_cloud(black_box(&r.depth), None, false).expect("frame"))
    });
    g.bench_function("full_frame_coloured", |bench| {
        bench.iter(|| b.frame_cloud(black_box(&r.depth), Some(&color), false).expect("frame"))
    });
    let mut reused = heapscan_pointcloud::PointCloud::default();
    g.bench_function("full_frame_reused_buffer", |bench| {
        bench.iter(|| b.frame_cloud_into(black_box(&r.depth), None, false, &mut reused).expect("frame"))
    });
    g.finish();
}

criterion_group!(benches, depth_route);
criterion_main!(benches);
