//! Inference on a 640×480 single-class `bin` scene: one whole `segment` call (5 instances) with each preset —
//! accurate (star masks, 5 rounds of 4000 random endpoints), fast (hulls, 3 rounds of 1000) and the paper's
//! (one round of 1000) — the classifier's forward pass alone, and training on three 320×240 scenes.
#![allow(clippy::expect_used, missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use heapscan_fixtures::bin_scene::{BinOptions, BinScene, opening_mask, render_scene};
use heapscan_fixtures::items::ItemClass;
use heapscan_geodesic::{AnnotatedDepth, SegmentOptions, TrainOptions, segment, train};
use heapscan_pointcloud::Mask;
use heapscan_pointcloud::nalgebra::{Point3, Vector3};

type Shade = fn(&BinScene, u16, &Point3<f64>, &Vector3<f64>) -> [f64; 3];

fn scenes(width: u32, height: u32, range: std::ops::Range<u64>) -> Vec<AnnotatedDepth> {
    let opts = BinOptions {
        width,
        height,
        items_min: 8,
        items_max: 15,
        classes: vec![ItemClass::Taro],
        ..BinOptions::default()
    };
    range
        .map(|i| {
            let r = render_scene::<Shade>(3, i, &opts, None).expect("render");
            let roi =
                Mask::from_bools(width, height, &opening_mask(&r.scene.camera, &r.scene.bin)).expect("mask");
            AnnotatedDepth::new(format!("{i}"), r.depth, r.labels, Some(r.scene.camera.intrinsics))
                .expect("annotated")
                .with_roi(roi)
                .expect("roi")
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("geodesic");
    g.sample_size(10);
    let small = scenes(320, 240, 0..4);
    g.bench_function("train_3_images_320x240", |b| {
        b.iter(|| {
            train(black_box(&small[..3]), &small[3..], &TrainOptions::default(), |_| {}).expect("train")
        })
    });
    let big = scenes(640, 480, 0..5);
    let (net, _) = train(&big[..3], &big[3..4], &TrainOptions::default(), |_| {}).expect("train");
    let test = &big[4];
    // The classifier alone: 8192 profiles (the geodesics of about two accurate rounds).
    let rows: Vec<f32> = (0..8192 * 10).map(|i| ((i * 7919) % 1000) as f32 * 1e-5 - 0.005).collect();
    g.bench_function("classify_8192_profiles", |b| {
        b.iter(|| net.inside_probability(black_box(&rows)).expect("classify"))
    });
    for (name, options) in [
        ("segment_640x480_5_instances_accurate", SegmentOptions::default()),
        ("segment_640x480_5_instances_fast", SegmentOptions::fast()),
        ("segment_640x480_5_instances_paper", SegmentOptions::paper()),
    ] {
        let found = segment(&net, &test.depth, test.intrinsics.as_ref(), test.roi.as_ref(), &options)
            .expect("segment");
        assert_eq!(found.instances.len(), 5);
        g.bench_function(name, |b| {
            b.iter(|| {
                segment(&net, black_box(&test.depth), test.intrinsics.as_ref(), test.roi.as_ref(), &options)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
