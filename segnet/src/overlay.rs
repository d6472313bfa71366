//! A picture of detections a person can check at a glance: each mask tinted in its class colour, its box
//! outlined, and a label with the class name and score (8×8 bitmap font).

use crate::Result;
use crate::detector::Detection;
use heapscan_pointcloud::ColorImage;
use heapscan_pointcloud::draw::Canvas;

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
    let mut c = Canvas::from_image(image);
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
    Ok(c.into_image()?)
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
