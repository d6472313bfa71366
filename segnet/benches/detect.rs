//! The whole Cascade Mask R-CNN R50-FPN (mmdetection layout, 13 classes, full width) on a 640 × 480 frame, kept
//! at its size: median time per frame. Weights are seeded random, scaled as `ci/segnet_parity/make_goldens.py`
//! scales them so that activations stay of order one and the detector returns its full 100 detections.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use candle_core::{Device, Tensor};
use criterion::{Criterion, criterion_group, criterion_main};
use heapscan_pointcloud::ColorImage;
use heapscan_segnet::resize::InputTransform;
use heapscan_segnet::{Detector, DetectorOptions, Weights};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use std::path::Path;

struct Gen {
    rng: StdRng,
    out: Vec<(String, Tensor)>,
}

impl Gen {
    fn normal(&mut self, name: &str, shape: &[usize], std: f32) {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| self.rng.sample::<f32, _>(StandardNormal) * std).collect();
        self.out.push((name.to_string(), Tensor::from_vec(v, shape, &Device::Cpu).unwrap()));
    }
    fn uniform(&mut self, name: &str, n: usize, lo: f32, hi: f32) {
        let v: Vec<f32> = (0..n).map(|_| self.rng.random_range(lo..hi)).collect();
        self.out.push((name.to_string(), Tensor::from_vec(v, n, &Device::Cpu).unwrap()));
    }
    fn conv(&mut self, name: &str, o: usize, c: usize, k: usize, bias: bool, gain: f32) {
        self.normal(&format!("{name}.weight"), &[o, c, k, k], gain / ((c * k * k) as f32).sqrt());
        if bias {
            self.normal(&format!("{name}.bias"), &[o], 0.1 * gain);
        }
    }
    fn bn(&mut self, name: &str, n: usize, last: bool) {
        let (lo, hi) = if last { (0.1, 0.3) } else { (0.5, 1.5) };
        self.uniform(&format!("{name}.weight"), n, lo, hi);
        self.normal(&format!("{name}.bias"), &[n], 0.1);
        self.normal(&format!("{name}.running_mean"), &[n], 0.1);
        self.uniform(&format!("{name}.running_var"), n, 0.5, 2.0);
    }
    fn linear(&mut self, name: &str, o: usize, i: usize, gain: f32) {
        self.normal(&format!("{name}.weight"), &[o, i], gain / (i as f32).sqrt());
        self.normal(&format!("{name}.bias"), &[o], 0.1 * gain);
    }
}

fn cascade_r50(classes: usize, seed: u64) -> Vec<(String, Tensor)> {
    let mut g = Gen { rng: StdRng::seed_from_u64(seed), out: Vec::new() };
    g.conv("backbone.conv1", 64, 3, 7, false, 1.0);
    g.bn("backbone.bn1", 64, false);
    let mut inplanes = 64;
    for (s, (planes, depth)) in [(64, 3), (128, 4), (256, 6), (512, 3)].into_iter().enumerate() {
        for b in 0..depth {
            let p = format!("backbone.layer{}.{b}", s + 1);
            g.conv(&format!("{p}.conv1"), planes, inplanes, 1, false, 1.0);
            g.bn(&format!("{p}.bn1"), planes, false);
            g.conv(&format!("{p}.conv2"), planes, planes, 3, false, 1.0);
            g.bn(&format!("{p}.bn2"), planes, false);
            g.conv(&format!("{p}.conv3"), planes * 4, planes, 1, false, 1.0);
            g.bn(&format!("{p}.bn3"), planes * 4, true);
            if b == 0 {
                g.conv(&format!("{p}.downsample.0"), planes * 4, inplanes, 1, false, 1.0);
                g.bn(&format!("{p}.downsample.1"), planes * 4, true);
            }
            inplanes = planes * 4;
        }
    }
    for (i, c) in [256, 512, 1024, 2048].into_iter().enumerate() {
        g.conv(&format!("neck.lateral_convs.{i}.conv"), 256, c, 1, true, 1.0);
        g.conv(&format!("neck.fpn_convs.{i}.conv"), 256, 256, 3, true, 1.0);
    }
    g.conv("rpn_head.rpn_conv", 256, 256, 3, true, 1.0);
    g.conv("rpn_head.rpn_cls", 3, 256, 1, true, 8.0);
    g.conv("rpn_head.rpn_reg", 12, 256, 1, true, 0.1);
    for s in 0..3 {
        let p = format!("roi_head.bbox_head.{s}");
        g.linear(&format!("{p}.shared_fcs.0"), 1024, 256 * 49, 1.0);
        g.linear(&format!("{p}.shared_fcs.1"), 1024, 1024, 1.0);
        g.linear(&format!("{p}.fc_cls"), classes + 1, 1024, 8.0);
        g.linear(&format!("{p}.fc_reg"), 4, 1024, 0.1);
        let m = format!("roi_head.mask_head.{s}");
        for k in 0..4 {
            g.conv(&format!("{m}.convs.{k}.conv"), 256, 256, 3, true, 1.0);
        }
        g.normal(&format!("{m}.upsample.weight"), &[256, 256, 2, 2], 1.0 / 256.0f32.sqrt());
        g.normal(&format!("{m}.upsample.bias"), &[256], 0.1);
        g.conv(&format!("{m}.conv_logits"), classes, 256, 1, true, 8.0);
    }
    g.out
}

fn frame() -> ColorImage {
    // A smooth gradient with a few flat patches (content does not change the work done).
    let (w, h) = (640u32, 480u32);
    let px = (0..w * h)
        .map(|i| {
            let (u, v) = (i % w, i / w);
            let patch = ((u / 80) + (v / 60)) % 3 == 0;
            if patch { [200, 120, 40] } else { [(u * 255 / w) as u8, (v * 255 / h) as u8, 90] }
        })
        .collect();
    ColorImage::from_pixels(w, h, px).unwrap()
}

fn bench(c: &mut Criterion) {
    let weights = Weights::from_tensors(Path::new("synthetic"), cascade_r50(13, 3)).unwrap();
    let options = DetectorOptions {
        transform: InputTransform { min_size: 480, max_size: 640, ..Default::default() },
        ..Default::default()
    };
    let detector = Detector::from_weights(&weights, options).unwrap();
    let image = frame();
    assert_eq!(detector.detect(&image).unwrap().len(), 100);
    let mut group = c.benchmark_group("cascade_mask_rcnn_r50_fpn");
    group.sample_size(10);
    group.bench_function("640x480", |b| b.iter(|| detector.detect(&image).unwrap()));
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
