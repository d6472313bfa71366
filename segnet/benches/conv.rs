//! The detector's dominant layer, a 3×3 convolution of 256 channels, at the sizes a 640×480 frame gives: P2
//! (120×160, FPN output and RPN head) and a batch of 100 mask-head RoIs (14×14), against candle's own
//! convolution on the same data.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use candle_core::{Device, Tensor};
use criterion::{Criterion, criterion_group, criterion_main};
use heapscan_segnet::model::nhwc;

fn bench(c: &mut Criterion) {
    let dev = Device::Cpu;
    let w = Tensor::randn(0f32, 0.05, (256, 256, 3, 3), &dev).unwrap();
    let w_ohwc = w.permute((0, 2, 3, 1)).unwrap().contiguous().unwrap();
    let b = Tensor::zeros(256, candle_core::DType::F32, &dev).unwrap();
    let mut group = c.benchmark_group("conv3x3_256");
    group.sample_size(10);
    for (name, shape) in [("p2_120x160", (1, 256, 120, 160)), ("masks_100x14x14", (100, 256, 14, 14))] {
        let x = Tensor::randn(0f32, 1.0, shape, &dev).unwrap();
        let x_nhwc = nhwc::to_nhwc(&x).unwrap();
        group.bench_function(format!("{name}/heapscan_nhwc_faer"), |bch| {
            bch.iter(|| nhwc::conv2d(&x_nhwc, &w_ohwc, &b, 1, 1, true).unwrap())
        });
        let u = heapscan_segnet::model::winograd::transform_filter(
            &w.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            256,
            256,
        );
        let u = Tensor::from_vec(u, (16, 256, 256), &dev).unwrap();
        group.bench_function(format!("{name}/heapscan_winograd"), |bch| {
            bch.iter(|| heapscan_segnet::model::winograd::conv3x3(&x_nhwc, &u, &b, true).unwrap())
        });
        group.bench_function(format!("{name}/candle_conv2d"), |bch| {
            bch.iter(|| x.conv2d(&w, 1, 1, 1, 1).unwrap().relu().unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
