//! The detector's dominant layer, a 3×3 convolution, at the sizes a 640×480 frame gives: P2 (120×160, FPN output
//! and RPN head) and a batch of 100 mask-head RoIs (14×14), with the 256 channels of the released models and the
//! 64 of the compact trained model, against candle's own convolution on the same data. The pairs decide
//! `WINOGRAD_MIN_CHANNELS` in `model/mod.rs`.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use candle_core::{Device, Tensor};
use criterion::{Criterion, criterion_group, criterion_main};
use heapscan_segnet::model::{channel_last, winograd};

fn bench(c: &mut Criterion) {
    let dev = Device::Cpu;
    for channels in [256, 64] {
        let w = Tensor::randn(0f32, 0.05, (channels, channels, 3, 3), &dev).unwrap();
        let w_ohwc = w.permute((0, 2, 3, 1)).unwrap().contiguous().unwrap();
        let b = Tensor::zeros(channels, candle_core::DType::F32, &dev).unwrap();
        let u = winograd::transform_filter(
            &w.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            channels,
            channels,
        );
        let u = Tensor::from_vec(u, (16, channels, channels), &dev).unwrap();
        let mut group = c.benchmark_group(format!("conv3x3_{channels}"));
        group.sample_size(10);
        for (name, (n, h, wd)) in [("p2_120x160", (1, 120, 160)), ("masks_100x14x14", (100, 14, 14))] {
            let x = Tensor::randn(0f32, 1.0, (n, channels, h, wd), &dev).unwrap();
            let x_nhwc = channel_last::to_nhwc(&x).unwrap();
            group.bench_function(format!("{name}/heapscan_nhwc_faer"), |bch| {
                bch.iter(|| channel_last::conv2d(&x_nhwc, &w_ohwc, &b, 1, 1, true).unwrap())
            });
            group.bench_function(format!("{name}/heapscan_winograd"), |bch| {
                bch.iter(|| winograd::conv3x3(&x_nhwc, &u, &b, true).unwrap())
            });
            group.bench_function(format!("{name}/candle_conv2d"), |bch| {
                bch.iter(|| x.conv2d(&w, 1, 1, 1, 1).unwrap().relu().unwrap())
            });
        }
        group.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
