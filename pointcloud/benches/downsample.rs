//! Voxel and Poisson-disk (1:6, the garbage paper's ratio) downsampling of 100k points.
#![allow(clippy::expect_used, missing_docs)]

mod common;

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use heapscan_pointcloud::ops::{PoissonDiskOptions, poisson_disk_subsample, voxel_downsample};

fn downsample(c: &mut Criterion) {
    let cloud = common::cloud();
    let mut g = c.benchmark_group("downsample_100k");
    g.sample_size(10);
    g.bench_function("voxel_5mm", |b| b.iter(|| voxel_downsample(black_box(&cloud), 0.005).expect("voxel")));
    let opts = PoissonDiskOptions::ratio(cloud.len(), 6);
    g.bench_function("poisson_disk_1_to_6", |b| {
        b.iter(|| poisson_disk_subsample(black_box(&cloud), &opts).expect("poisson"))
    });
    g.finish();
}

criterion_group!(benches, downsample);
criterion_main!(benches);
