//! PCA normals on 100k points (k = 30, the Open3D default), oriented toward a viewpoint.
#![allow(clippy::expect_used, missing_docs)]

mod common;

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use heapscan_pointcloud::nalgebra::Point3;
use heapscan_pointcloud::ops::{NormalOptions, NormalOrientation, estimate_normals};

fn normals(c: &mut Criterion) {
    let cloud = common::cloud();
    let opts = NormalOptions { k: 30, orientation: NormalOrientation::TowardViewpoint(Point3::origin()) };
    let mut g = c.benchmark_group("normals_100k");
    g.sample_size(10);
    g.bench_function("knn30_viewpoint", |b| {
        b.iter(|| estimate_normals(black_box(&cloud.positions), &opts).expect("normals"))
    });
    g.finish();
}

criterion_group!(benches, normals);
criterion_main!(benches);
