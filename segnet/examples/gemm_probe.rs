//! Probe: GFLOP/s of candle's matmul and conv2d at mask-head sizes.
#![allow(clippy::expect_used, clippy::unwrap_used)]
use candle_core::{Device, Tensor};
use std::time::Instant;
fn main() {
    let dev = Device::Cpu;
    let a = Tensor::randn(0f32, 1.0, (256, 2304), &dev).unwrap();
    let b = Tensor::randn(0f32, 1.0, (2304, 19600), &dev).unwrap();
    let _ = a.matmul(&b).unwrap();
    let t = Instant::now();
    let _ = a.matmul(&b).unwrap();
    let s = t.elapsed().as_secs_f64();
    println!(
        "matmul 256x2304x19600: {:.0} ms, {:.0} GFLOP/s",
        s * 1e3,
        2.0 * 256.0 * 2304.0 * 19600.0 / s / 1e9
    );
    {
        use faer::Mat;
        let a = Mat::<f32>::from_fn(256, 2304, |i, j| ((i * 7 + j * 3) % 11) as f32);
        let b = Mat::<f32>::from_fn(2304, 19600, |i, j| ((i * 5 + j) % 13) as f32);
        let mut c = Mat::<f32>::zeros(256, 19600);
        for _ in 0..2 {
            let t = Instant::now();
            faer::linalg::matmul::matmul(
                c.as_mut(),
                faer::Accum::Replace,
                a.as_ref(),
                b.as_ref(),
                1.0,
                faer::Par::rayon(0),
            );
            let s = t.elapsed().as_secs_f64();
            println!(
                "faer matmul: {:.0} ms, {:.0} GFLOP/s",
                s * 1e3,
                2.0 * 256.0 * 2304.0 * 19600.0 / s / 1e9
            );
        }
    }
    let x = Tensor::randn(0f32, 1.0, (100, 256, 14, 14), &dev).unwrap();
    let w = Tensor::randn(0f32, 1.0, (256, 256, 3, 3), &dev).unwrap();
    let _ = x.conv2d(&w, 1, 1, 1, 1).unwrap();
    let t = Instant::now();
    let _ = x.conv2d(&w, 1, 1, 1, 1).unwrap();
    let s = t.elapsed().as_secs_f64();
    println!(
        "conv2d 100x256x14x14 3x3: {:.0} ms, {:.0} GFLOP/s",
        s * 1e3,
        2.0 * 256.0 * 2304.0 * 19600.0 / s / 1e9
    );
    let bias = Tensor::zeros(256, candle_core::DType::F32, &dev).unwrap();
    for _ in 0..3 {
        let t = Instant::now();
        let _ = heapscan_segnet::model::gemm_ops::conv2d_gemm(&x, &w, &bias, 1, 1, true).unwrap();
        let s = t.elapsed().as_secs_f64();
        println!(
            "gemm conv 100x256x14x14 3x3: {:.0} ms, {:.0} GFLOP/s",
            s * 1e3,
            2.0 * 256.0 * 2304.0 * 19600.0 / s / 1e9
        );
    }
    let wd = Tensor::randn(0f32, 1.0, (256, 256, 2, 2), &dev).unwrap();
    for _ in 0..3 {
        let t = Instant::now();
        let _ = heapscan_segnet::model::gemm_ops::deconv2x2_gemm(&x, &wd, &bias, true).unwrap();
        let s = t.elapsed().as_secs_f64();
        println!(
            "deconv 100x256x14x14: {:.0} ms, {:.0} GFLOP/s",
            s * 1e3,
            2.0 * 1024.0 * 256.0 * 19600.0 / s / 1e9
        );
    }
    let x = Tensor::randn(0f32, 1.0, (1, 256, 120, 160), &dev).unwrap();
    for _ in 0..2 {
        let t = Instant::now();
        let _ = heapscan_segnet::model::gemm_ops::conv2d_gemm(&x, &w, &bias, 1, 1, true).unwrap();
        let s = t.elapsed().as_secs_f64();
        println!(
            "gemm conv 1x256x120x160 3x3: {:.0} ms, {:.0} GFLOP/s",
            s * 1e3,
            2.0 * 256.0 * 2304.0 * 19200.0 / s / 1e9
        );
    }
    let _ = x.conv2d(&w, 1, 1, 1, 1).unwrap();
    let t = Instant::now();
    let _ = x.conv2d(&w, 1, 1, 1, 1).unwrap();
    let s = t.elapsed().as_secs_f64();
    println!(
        "conv2d 1x256x120x160 3x3: {:.0} ms, {:.0} GFLOP/s",
        s * 1e3,
        2.0 * 256.0 * 2304.0 * 19200.0 / s / 1e9
    );
}
