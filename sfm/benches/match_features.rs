//! Descriptor matching of two images of 8,192 SIFT descriptors each (COLMAP's default feature count).
#![allow(clippy::expect_used, clippy::unwrap_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use heapscan_sfm::features::{DESCRIPTOR_LEN, Features, Keypoint};
use heapscan_sfm::matching::{MatchOptions, match_features};
use rand::{Rng, SeedableRng, rngs::StdRng};

fn features(n: usize, seed: u64) -> Features {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut descriptors = Vec::with_capacity(n * DESCRIPTOR_LEN);
    for _ in 0..n {
        let d: Vec<f32> = (0..DESCRIPTOR_LEN).map(|_| rng.random::<f32>()).collect();
        let l = d.iter().map(|x| x * x).sum::<f32>().sqrt();
        descriptors.extend(d.iter().map(|x| x / l));
    }
    let keypoints = (0..n).map(|i| Keypoint { x: i as f32, y: 0.0, size: 2.0, angle: 0.0 }).collect();
    Features { keypoints, descriptors }
}

fn bench(c: &mut Criterion) {
    let (a, b) = (features(8192, 1), features(8192, 2));
    let options = MatchOptions::default();
    let mut group = c.benchmark_group("match_features");
    group.sample_size(10);
    group.bench_function("8192x8192", |bench| bench.iter(|| match_features(&a, &b, &options)));
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
