//! Times each stage of a detector on one image:
//! `cargo run --release --example profile -- MODEL IMAGE [MIN MAX [PROPOSALS]]`.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use candle_core::{Device, Tensor};
use heapscan_pointcloud::ColorImage;
use heapscan_segnet::resize::InputTransform;
use heapscan_segnet::{Detector, DetectorOptions, FeatureMaps};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let min = args.get(3).map_or(800, |s| s.parse().unwrap());
    let max = args.get(4).map_or(1333, |s| s.parse().unwrap());
    let proposals = args.get(5).map_or(1000, |s| s.parse().unwrap());
    let options = DetectorOptions {
        transform: InputTransform { min_size: min, max_size: max, ..Default::default() },
        rpn_post_nms_top_n: proposals,
        ..Default::default()
    };
    let d = Detector::load(args[1].as_ref(), options).unwrap();
    let img = ColorImage::read(args[2].as_ref()).unwrap();
    let mut best = [f64::INFINITY; 9];
    let mut detections = 0;
    for _ in 0..5 {
        let t = Instant::now();
        let (w, h) = (img.width() as usize, img.height() as usize);
        let rgb: Vec<f32> =
            (0..3).flat_map(|c| img.as_slice().iter().map(move |p| p[c] as f32 / 255.0)).collect();
        let input = d.options().transform.apply(&rgb, h, w);
        let x =
            Tensor::from_slice(&input.data, (1, 3, input.padded.0, input.padded.1), &Device::Cpu).unwrap();
        let t0 = t.elapsed().as_secs_f64() * 1e3;
        let (_, p) = d.features(&x).unwrap();
        let t1 = t.elapsed().as_secs_f64() * 1e3;
        let rpn = d.rpn_outputs(&p).unwrap();
        let t2 = t.elapsed().as_secs_f64() * 1e3;
        let props = d.proposals(&rpn, &input);
        let t3 = t.elapsed().as_secs_f64() * 1e3;
        let maps = FeatureMaps::from_nchw(&p[..4]).unwrap();
        let rois: Vec<_> = props.iter().map(|p| p.0).collect();
        let t3m = t.elapsed().as_secs_f64() * 1e3;
        let pooled = maps.pool(&rois, &d.conventions().box_pool, d.conventions(), false).unwrap();
        let t4 = t.elapsed().as_secs_f64() * 1e3;
        for s in 0..d.stages() {
            let _ = d.box_stage(s, &maps, &rois).unwrap();
        }
        let t5 = t.elapsed().as_secs_f64() * 1e3;
        let boxes: Vec<_> = rois.iter().take(100).copied().collect();
        let _ = d.mask_probabilities(&maps, &boxes, &vec![0; boxes.len()]).unwrap();
        let t6 = t.elapsed().as_secs_f64() * 1e3;
        let dets = d.detect(&img).unwrap();
        let t7 = t.elapsed().as_secs_f64() * 1e3;
        let now = [t0, t1 - t0, t2 - t1, t3 - t2, t3m - t3, t4 - t3m, t5 - t4, t6 - t5, t7 - t6];
        for (b, v) in best.iter_mut().zip(now) {
            *b = b.min(v);
        }
        assert_eq!(pooled.dims()[0], rois.len());
        detections = dets.len();
    }
    let names = [
        "input",
        "backbone+fpn",
        "rpn heads",
        "proposals",
        "feature maps",
        "one box pool",
        "box stages",
        "100 masks",
        "whole detect",
    ];
    let line: Vec<String> = names.iter().zip(best).map(|(n, v)| format!("{n} {v:.0}")).collect();
    println!("best of 5 (ms): {} ({detections} detections)", line.join(" | "));
}
