//! A picture of detections a person can check at a glance: each mask tinted in its class colour, its box
//! outlined, and a label with the class name and score (8×8 bitmap font).

use crate::Result;
use crate::detector::Detection;
use font8x8::{BASIC_FONTS, UnicodeFonts};
use heapscan_pointcloud::ColorImage;

/// Distinct class colours (cycled).
pub const PALETTE: [[u8; 3]; 10] = [
    [230, 25, 75],
    [60, 180, 75],
    [255, 225, 25],
    [0, 130, 200],
    [245, 130, 48],
    [145, 30, 180],
    [70, 240, 240],
    [240, 50, 230],
    [210, 245, 60],
    [250, 190, 190],
];

struct Canvas {
    w: i64,
    h: i64,
    px: Vec<[u8; 3]>,
}

impl Canvas {
    fn blend(&mut self, u: i64, v: i64, c: [u8; 3], alpha: f32) {
        if u >= 0 && v >= 0 && u < self.w && v < self.h {
            let p = &mut self.px[(v * self.w + u) as usize];
            for k in 0..3 {
                p[k] = (f32::from(p[k]) * (1.0 - alpha) + f32::from(c[k]) * alpha).round() as u8;
            }
        }
    }

    fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3], thickness: i64) {
        for t in 0..thickness {
            for u in x0..=x1 {
                self.blend(u, y0 + t, c, 1.0);
                self.blend(u, y1 - t, c, 1.0);
            }
            for v in y0..=y1 {
                self.blend(x0 + t, v, c, 1.0);
                self.blend(x1 - t, v, c, 1.0);
            }
        }
    }

    fn text(&mut self, x: i64, y: i64, s: &str, fg: [u8; 3], bg: [u8; 3]) {
        let width = 8 * s.chars().count() as i64;
        for v in y - 1..y + 9 {
            for u in x - 1..x + width + 1 {
                self.blend(u, v, bg, 0.85);
            }
        }
        for (i, ch) in s.chars().enumerate() {
            let glyph = BASIC_FONTS.get(ch).or_else(|| BASIC_FONTS.get('?')).unwrap_or([0; 8]);
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits & (1 << col) != 0 {
                        self.blend(x + 8 * i as i64 + col, y + row as i64, fg, 1.0);
                    }
                }
            }
        }
    }
}

/// The image with the detections drawn over it; `class_names[k]` labels class `k` (its index when absent).
///
/// # Errors
/// Only on an internal size mismatch.
pub fn overlay(
    image: &ColorImage,
    detections: &[Detection],
    class_names: &[String],
    mask_threshold: f32,
) -> Result<ColorImage> {
    let mut c =
        Canvas { w: i64::from(image.width()), h: i64::from(image.height()), px: image.as_slice().to_vec() };
    // Lowest score first, so the best detection is drawn on top.
    let mut order: Vec<&Detection> = detections.iter().collect();
    order.sort_by(|a, b| a.score.total_cmp(&b.score));
    for d in &order {
        let colour = PALETTE[d.class_index % PALETTE.len()];
        if let Some(m) = &d.mask {
            for r in 0..m.height {
                for col in 0..m.width {
                    if m.values[r * m.width + col] >= mask_threshold {
                        c.blend((m.x0 + col) as i64, (m.y0 + r) as i64, colour, 0.45);
                    }
                }
            }
        }
    }
    for d in &order {
        let colour = PALETTE[d.class_index % PALETTE.len()];
        let [x0, y0, x1, y1] = d.bbox.map(|v| v.round() as i64);
        c.rect(x0, y0, x1 - 1, y1 - 1, colour, 2);
        let name =
            class_names.get(d.class_index).cloned().unwrap_or_else(|| format!("class {}", d.class_index));
        let label = format!("{name} {:.2}", d.score);
        let ty = if y0 >= 11 { y0 - 10 } else { y0 + 3 };
        c.text(x0 + 1, ty, &label, [255, 255, 255], [0, 0, 0]);
    }
    Ok(ColorImage::from_pixels(image.width(), image.height(), c.px)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::paste::SoftMask;

    #[test]
    fn masks_are_tinted_boxes_outlined_and_labels_written() {
        let img = ColorImage::from_pixels(64, 48, vec![[100, 100, 100]; 64 * 48]).unwrap();
        let mask = SoftMask { x0: 20, y0: 20, width: 10, height: 10, values: vec![0.9; 100] };
        let det = Detection { bbox: [20.0, 20.0, 30.0, 30.0], score: 0.87, class_index: 1, mask: Some(mask) };
        let out = overlay(&img, &[det], &["a".into(), "b".into()], 0.5).unwrap();
        let green = PALETTE[1];
        // Box corner in the class colour; mask interior tinted toward it; far pixels untouched.
        assert_eq!(out.get(20, 20), green);
        let inside = out.get(25, 25);
        assert!(inside[1] > 100 && inside[0] < 100, "{inside:?}");
        assert_eq!(out.get(60, 45), [100, 100, 100]);
        // The label sits above the box: some white text pixels in rows 10..18.
        let white = (10..18)
            .flat_map(|v| (20..60).map(move |u| (u, v)))
            .filter(|&(u, v)| out.get(u, v) == [255, 255, 255])
            .count();
        assert!(white > 10, "{white}");
    }
}
