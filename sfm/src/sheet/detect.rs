//! Finding light, even quadrilaterals in a photo (sheets of paper, cards) and placing their edges to a fraction
//! of a pixel.

use super::*;
use crate::quad_edges::{EDGE_SEARCH_PX, Polarity, outward, refine_edges, srgb_midpoint};

/// Mean and standard deviation of the grey levels at the homography's samples over `[lo, hi]²` of the unit
/// square, or `None` when one falls outside the photo.
pub(super) fn sample_grey(gray: &[u8], w: u32, h: u32, quad: &Quad, lo: f64, hi: f64) -> Option<(f64, f64)> {
    let hom = square_homography(quad, 1.0)?;
    let mut v = Vec::with_capacity(25);
    for i in 0..5 {
        for j in 0..5 {
            let (x, y) = (lo + (hi - lo) * i as f64 / 4.0, lo + (hi - lo) * j as f64 / 4.0);
            v.push(grey_at(gray, w, h, &map(&hom, x, y))?);
        }
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let sd = (v.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt();
    Some((mean, sd))
}

/// How far outside each edge (px) the surround is sampled: past the blur of a photo's edge.
const SURROUND_PX: f64 = 3.0;

/// The surround's mean grey: samples [`SURROUND_PX`] outside each edge.
pub(super) fn surround_grey(gray: &[u8], w: u32, h: u32, quad: &Quad) -> Option<f64> {
    let mut sum = 0.0;
    let mut n = 0.0;
    for k in 0..4 {
        let (a, b) = (quad[k], quad[(k + 1) % 4]);
        let out = outward(quad, k) * SURROUND_PX;
        for i in 0..16 {
            let t = (i as f64 + 0.5) / 16.0;
            sum += grey_at(gray, w, h, &(a + (b - a) * t + out))?;
            n += 1.0;
        }
    }
    Some(sum / n)
}

/// Finds light, even quadrilaterals in a grey photo.
///
/// # Errors
/// [`crate::Error::OpenCv`] when OpenCV fails.
pub fn detect_light_quads(gray: &[u8], width: u32, height: u32) -> Result<Vec<Quad>> {
    let image = gray_mat(gray, width, height)?;
    // Lighter than the local mean over a window much larger than the object.
    let long = width.max(height) as i32;
    let binary = local_threshold(&image, long / 4, -MIN_CONTRAST, opencv::imgproc::THRESH_BINARY)?;
    let max_area = MAX_AREA_SHARE * width as f64 * height as f64;
    let mut out = Vec::new();
    for (pts, area) in convex_quads(&binary, opencv::imgproc::RETR_EXTERNAL, 0.04)? {
        if !(MIN_AREA_PX..=max_area).contains(&area) {
            continue;
        }
        let c: Vec<Point2<f64>> = pts.iter().map(|p| Point2::new(p.x as f64, p.y as f64)).collect();
        let q: Quad = [c[0], c[1], c[2], c[3]];
        let (Some((inside, sd)), Some(around)) =
            (sample_grey(gray, width, height, &q, 0.2, 0.8), surround_grey(gray, width, height, &q))
        else {
            continue;
        };
        if inside - around >= MIN_CONTRAST && sd <= MAX_INSIDE_SD {
            // Twice: the second pass samples along the edges the first one found.
            // Corners from edge lines only: a quadrilateral too thin for them is not measured.
            let level = srgb_midpoint(inside, around);
            if let Some(q) =
                refine_edges(gray, width, height, &q, level, Polarity::LightInside, EDGE_SEARCH_PX.1)
                    .and_then(|q| {
                        refine_edges(gray, width, height, &q, level, Polarity::LightInside, EDGE_SEARCH_PX.1)
                    })
            {
                out.push(q);
            }
        }
    }
    Ok(out)
}
