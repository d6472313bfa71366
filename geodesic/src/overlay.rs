//! A picture of a segmentation like the paper's Fig. 5: the depth in grey (near is bright), each mask tinted,
//! its hull outlined (or, for masks that are not a hull, its boundary pixels), its endpoints dotted (inside red,
//! outside blue) and its seed crossed in white.

use heapscan_pointcloud::DepthImage;

use crate::segment::Segmentation;

const TINTS: [[u8; 3]; 6] =
    [[255, 200, 0], [0, 200, 120], [200, 0, 255], [0, 160, 255], [255, 90, 90], [160, 255, 60]];

/// RGB bytes (`width × height × 3`) of the overlay.
pub fn overlay(depth: &DepthImage, seg: &Segmentation) -> Vec<u8> {
    let (w, h) = (depth.width() as i64, depth.height() as i64);
    let d = depth.as_slice();
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for &z in d.iter().filter(|z| z.is_finite()) {
        lo = lo.min(z);
        hi = hi.max(z);
    }
    let span = (hi - lo).max(1e-6);
    let mut rgb: Vec<u8> = d
        .iter()
        .flat_map(|&z| {
            let g = if z.is_finite() { (40.0 + 200.0 * (hi - z) / span) as u8 } else { 0 };
            [g, g, g]
        })
        .collect();
    let mut put = |u: i64, v: i64, c: [u8; 3], alpha: f32| {
        if u >= 0 && v >= 0 && u < w && v < h {
            let i = 3 * (v * w + u) as usize;
            for k in 0..3 {
                rgb[i + k] = (f32::from(rgb[i + k]) * (1.0 - alpha) + f32::from(c[k]) * alpha) as u8;
            }
        }
    };
    for (i, &l) in seg.labels.iter().enumerate() {
        if l > 0 {
            put(i as i64 % w, i as i64 / w, TINTS[(l as usize - 1) % TINTS.len()], 0.35);
        }
    }
    // Masks without a hull: their boundary (pixels with a 4-neighbour of another label or off the image).
    let outlined: Vec<u16> = seg.instances.iter().filter(|i| i.hull.is_empty()).map(|i| i.id).collect();
    let label = |u: i64, v: i64| {
        if u < 0 || v < 0 || u >= w || v >= h { 0 } else { seg.labels[(v * w + u) as usize] }
    };
    for (i, &l) in seg.labels.iter().enumerate() {
        let (u, v) = (i as i64 % w, i as i64 / w);
        if l > 0
            && outlined.contains(&l)
            && [(-1, 0), (1, 0), (0, -1), (0, 1)].iter().any(|(du, dv)| label(u + du, v + dv) != l)
        {
            put(u, v, TINTS[(l as usize - 1) % TINTS.len()], 1.0);
        }
    }
    for inst in &seg.instances {
        let tint = TINTS[(inst.id as usize - 1) % TINTS.len()];
        for (e, inside) in &inst.endpoints {
            put(
                e[0].round() as i64,
                e[1].round() as i64,
                if *inside { [230, 30, 30] } else { [40, 80, 255] },
                1.0,
            );
        }
        let n = inst.hull.len();
        for k in 0..n {
            let (a, b) = (inst.hull[k], inst.hull[(k + 1) % n]);
            let steps = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).max(1);
            for s in 0..=steps {
                let t = s as f32 / steps as f32;
                put(
                    (a[0] + t * (b[0] - a[0])).round() as i64,
                    (a[1] + t * (b[1] - a[1])).round() as i64,
                    tint,
                    1.0,
                );
            }
        }
        let (su, sv) = (i64::from(inst.seed[0]), i64::from(inst.seed[1]));
        for o in -3..=3 {
            put(su + o, sv, [255, 255, 255], 1.0);
            put(su, sv + o, [255, 255, 255], 1.0);
        }
    }
    rgb
}
