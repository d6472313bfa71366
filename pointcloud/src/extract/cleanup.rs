//! Mask-edge clean-up before back-projection: erosion, and rejection of "flying pixels" that straddle a depth
//! discontinuity (their depth mixes foreground and background).

use crate::depth::DepthImage;
use crate::mask::Mask;

/// The mask eroded by `radius_px` pixels (square structuring element): a pixel stays when every pixel within
/// Chebyshev distance `radius_px` is set. Pixels near the image border count their outside as unset.
pub fn erode(mask: &Mask, radius_px: u32) -> Mask {
    if radius_px == 0 {
        return mask.clone();
    }
    let (w, h) = (mask.width(), mask.height());
    // Separable: a pixel survives a pass when the run of set pixels through it reaches `radius_px` both ways.
    let mut horizontal = Mask::new(w, h);
    for v in 0..h {
        let row: Vec<bool> = (0..w).map(|u| mask.get(u, v)).collect();
        for (u, keep) in interior_of_runs(&row, radius_px as usize).into_iter().enumerate() {
            horizontal.set(u as u32, v, keep);
        }
    }
    let mut out = Mask::new(w, h);
    for u in 0..w {
        let col: Vec<bool> = (0..h).map(|v| horizontal.get(u, v)).collect();
        for (v, keep) in interior_of_runs(&col, radius_px as usize).into_iter().enumerate() {
            out.set(u, v as u32, keep);
        }
    }
    out
}

/// For a line of pixels: whether each set pixel has at least `r` set pixels on both sides in a row.
fn interior_of_runs(line: &[bool], r: usize) -> Vec<bool> {
    let mut before = vec![0usize; line.len()];
    let mut run = 0;
    for (i, &on) in line.iter().enumerate() {
        run = if on { run + 1 } else { 0 };
        before[i] = run;
    }
    let mut keep = vec![false; line.len()];
    run = 0;
    for i in (0..line.len()).rev() {
        run = if line[i] { run + 1 } else { 0 };
        keep[i] = before[i] > r && run > r;
    }
    keep
}

/// Clears the mask pixels whose depth differs from a valid 4-neighbour's by more than
/// `max(jump_m, relative · depth)`, and those without valid depth.
pub fn reject_flying_pixels(mask: &Mask, depth: &DepthImage, jump_m: f32, relative: f32) -> Mask {
    let mut out = mask.clone();
    for (u, v) in mask.pixels() {
        let Some(d) = depth.get(u, v) else {
            out.set(u, v, false);
            continue;
        };
        let limit = jump_m.max(relative * d);
        let neighbours = [(u.wrapping_sub(1), v), (u + 1, v), (u, v.wrapping_sub(1)), (u, v + 1)];
        if neighbours.iter().any(|&(x, y)| depth.get(x, y).is_some_and(|e| (e - d).abs() > limit)) {
            out.set(u, v, false);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erosion_of_a_rectangle_shrinks_each_side() {
        let mut m = Mask::new(20, 12);
        for v in 2..10 {
            for u in 3..15 {
                m.set(u, v, true);
            }
        }
        let e = erode(&m, 2);
        assert_eq!(e.bounding_box().map(|b| (b.x0, b.y0, b.x1, b.y1)), Some((5, 4, 13, 8)));
        assert_eq!(e.count(), 8 * 4);
        assert_eq!(erode(&m, 0), m);
        assert_eq!(erode(&m, 5).count(), 0);
    }

    #[test]
    fn flying_pixels_at_a_step_are_rejected() -> crate::Result<()> {
        // Left half at 1.0 m, right half at 1.5 m; the two columns at the step are flying.
        let d: Vec<f32> = (0..8 * 4).map(|i| if i % 8 < 4 { 1.0 } else { 1.5 }).collect();
        let depth = DepthImage::from_metres(8, 4, d)?;
        let mut m = Mask::new(8, 4);
        (0..8).for_each(|u| (0..4).for_each(|v| m.set(u, v, true)));
        let kept = reject_flying_pixels(&m, &depth, 0.05, 0.0);
        assert_eq!(kept.count(), 6 * 4);
        assert!(!kept.get(3, 0) && !kept.get(4, 0) && kept.get(2, 0) && kept.get(5, 0));
        Ok(())
    }
}
