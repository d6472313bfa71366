//! One Levenberg–Marquardt iteration of bundle adjustment on 50 cameras and 20,000 points (synthetic, seeded).
#![allow(clippy::expect_used, clippy::unwrap_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use heapscan_sfm::bundle_adjustment::{BundleConfig, BundleOptions, bundle_adjust};
use heapscan_sfm::synthetic::{SyntheticOptions, synthetic_problem};

fn bench(c: &mut Criterion) {
    let options = SyntheticOptions { cameras: 50, points: 20_000, ..SyntheticOptions::default() };
    let (start, _) = synthetic_problem(&options);
    let observations: usize = start.points.values().map(|p| p.track.len()).sum();
    eprintln!("{} cameras, {} points, {observations} observations", start.images.len(), start.points.len());
    let config = BundleConfig::global(&start);
    let one = BundleOptions { max_iterations: 1, ..BundleOptions::default() };
    let mut group = c.benchmark_group("bundle_adjustment");
    group.sample_size(10);
    group.bench_function("50_cameras_20k_points_per_iteration", |b| {
        b.iter_batched(
            || start.clone(),
            |mut rec| bundle_adjust(&mut rec, &config, &one),
            criterion::BatchSize::LargeInput,
        )
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
