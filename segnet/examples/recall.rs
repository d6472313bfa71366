//! Recall of the RPN's proposals and of the final detections for small (mask under 32² pixels) and larger true
//! instances of an `rgbd` fixture folder: the share of true boxes that the best proposal, or the best detection
//! scoring above 0.3, overlaps at IoU 0.5, 0.7 and 0.9.
//! `cargo run --release -p heapscan-segnet --example recall -- MODEL FOLDER [PROPOSALS]` (640 × 480 frames).
#![allow(clippy::expect_used, clippy::unwrap_used)]
use heapscan_segnet::resize::InputTransform;
use heapscan_segnet::training::Dataset;
use heapscan_segnet::{Detector, DetectorOptions};
use std::path::Path;

fn iou(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let i = iw * ih;
    i / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - i)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let proposals: usize = args.get(3).map_or(1000, |s| s.parse().unwrap());
    let options = DetectorOptions {
        transform: InputTransform { min_size: 480, max_size: 640, ..Default::default() },
        rpn_post_nms_top_n: proposals,
        ..Default::default()
    };
    let d = Detector::load(args[1].as_ref(), options).unwrap();
    let data = Dataset::from_coco(&Path::new(&args[2]).join("coco.json"), Path::new(&args[2])).unwrap();
    // [size][threshold]: true instances whose best proposal / best detection (score > 0.3, any class) reaches IoU t.
    let ts = [0.5f32, 0.7, 0.9];
    let mut n = [0usize; 2];
    let mut prop = [[0usize; 3]; 2];
    let mut det = [[0usize; 3]; 2];
    for s in &data.samples {
        let (dets, trace) = d.detect_normalised(&s.rgb, s.height, s.width).unwrap();
        for (b, m) in s.boxes.iter().zip(&s.masks) {
            let small = usize::from(m.count() >= 1024);
            n[small] += 1;
            let bp = trace.proposals.iter().map(|p| iou(&p.0, b)).fold(0.0, f32::max);
            let bd = dets.iter().filter(|x| x.score > 0.3).map(|x| iou(&x.bbox, b)).fold(0.0, f32::max);
            for (k, t) in ts.iter().enumerate() {
                prop[small][k] += usize::from(bp >= *t);
                det[small][k] += usize::from(bd >= *t);
            }
        }
    }
    for (i, name) in ["small", "medium+"].iter().enumerate() {
        let f = |c: usize| c as f64 / n[i] as f64;
        println!(
            "{name}: n {} proposals recall@.5/.7/.9 {:.3} {:.3} {:.3} | detections(score>.3) {:.3} {:.3} {:.3}",
            n[i],
            f(prop[i][0]),
            f(prop[i][1]),
            f(prop[i][2]),
            f(det[i][0]),
            f(det[i][1]),
            f(det[i][2])
        );
    }
}
