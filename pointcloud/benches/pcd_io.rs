//! Writing and reading a 100k-point binary PCD (positions, colours, normals).
#![allow(clippy::expect_used, missing_docs)]

mod common;

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use heapscan_pointcloud::{CloudFormat, PointCloud};

fn pcd_io(c: &mut Criterion) {
    let cloud = common::cloud();
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("cloud.pcd");
    c.bench_function("pcd_binary_write_100k", |b| {
        b.iter(|| cloud.write(black_box(&path), CloudFormat::PcdBinary).expect("write"))
    });
    cloud.write(&path, CloudFormat::PcdBinary).expect("write");
    c.bench_function("pcd_binary_read_100k", |b| {
        b.iter(|| PointCloud::read(black_box(&path)).expect("read"))
    });
}

criterion_group!(benches, pcd_io);
criterion_main!(benches);
