//! Metric scale from a printed square marker of known side: a black square holding a 4×4 bit pattern inside a
//! one-cell black border, on white (6 × 6 cells). Our own detector on OpenCV's contours: dark convex
//! quadrilaterals, corners refined to sub-pixel, the 6 × 6 grid read through the square's homography (a dark
//! border and a light surround required), the pattern's rotation fixing which corner is which; the same
//! pattern seen in two or more registered photos is triangulated, and its mean side gives the scale.

use nalgebra::{Matrix3, Point2, Vector2, Vector3};
use opencv::core::{Mat, Point, Point2f, Size, TermCriteria, Vector};
use opencv::prelude::*;

use crate::error::{Error, Result};
use crate::photo::Photo;
use crate::quad_edges::{Polarity, refine_edges, srgb_midpoint};
use crate::reconstruction::Reconstruction;
use crate::triangulation::{View, triangulate};

/// Cells along the marker's side (border included).
const CELLS: usize = 6;
/// Smallest marker in a photo (px², area of the quadrilateral).
const MIN_AREA_PX: f64 = 150.0;
/// Smallest grey-level difference between the light surround and the dark border.
const MIN_CONTRAST: f64 = 30.0;
/// Largest reprojection error (px) of a triangulated marker corner.
const MAX_CORNER_ERROR_PX: f64 = 3.0;
/// Fewest bits of each colour in a pattern: a square dark or light all over inside is no marker.
const MIN_PATTERN_BITS: u32 = 2;
/// Smallest cell (px, the square's shortest side over 6) whose edges are refined where the light is halfway: a
/// marker seen nearly edge-on has a border too thin to cross cleanly (and its corners, refined or not, are
/// off by a pixel or two); such views are measured only when fewer than two views show larger cells.
const MIN_REFINED_CELL_PX: f64 = 5.0;
/// Largest move (px) of a corner by that refinement: it corrects the blur's bias, a fraction of a pixel; a
/// larger move found another edge.
const MAX_REFINE_SHIFT_PX: f64 = 1.5;

/// One marker seen in one photo.
#[derive(Debug, Clone)]
pub struct MarkerDetection {
    /// The 4×4 inner bits in canonical rotation, row-major, 1 = white.
    pub code: u16,
    /// Corners (px) in the canonical order.
    pub corners: [Point2<f64>; 4],
    /// The pattern's cell (px): the square's shortest side over 6.
    pub cell_px: f64,
}

/// The marker measured in the reconstruction.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MarkerScale {
    /// The pattern.
    pub code: u16,
    /// Registered photos it was measured in (those with the larger cells, when two or more have them).
    pub views: usize,
    /// Its mean side in the reconstruction's units.
    pub side: f64,
    /// Factor that makes the side `size_m`.
    pub scale: f64,
    /// Relative standard error of the scale (spread of the four sides).
    pub scale_rel_std: f64,
}

pub(crate) fn grey_at(gray: &[u8], width: u32, height: u32, p: &Point2<f64>) -> Option<f64> {
    let (x, y) = (p.x, p.y);
    if x < 0.0 || y < 0.0 || x > width as f64 - 2.0 || y > height as f64 - 2.0 {
        return None;
    }
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let at = |u: usize, v: usize| gray[v * width as usize + u] as f64;
    Some(
        at(x0, y0) * (1.0 - fx) * (1.0 - fy)
            + at(x0 + 1, y0) * fx * (1.0 - fy)
            + at(x0, y0 + 1) * (1.0 - fx) * fy
            + at(x0 + 1, y0 + 1) * fx * fy,
    )
}

/// The homography from square coordinates ([0, side]², corner k at the k-th unit-square corner × side) to
/// pixels.
pub(crate) fn square_homography(corners: &[Point2<f64>; 4], side: f64) -> Option<Matrix3<f64>> {
    let src = [(0.0, 0.0), (side, 0.0), (side, side), (0.0, side)];
    // Direct linear transform with h33 = 1: 8 equations, 8 unknowns.
    let mut a = nalgebra::SMatrix::<f64, 8, 8>::zeros();
    let mut b = nalgebra::SVector::<f64, 8>::zeros();
    for k in 0..4 {
        let ((x, y), (u, v)) = (src[k], (corners[k].x, corners[k].y));
        a.set_row(
            2 * k,
            &nalgebra::RowSVector::<f64, 8>::from_row_slice(&[x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]),
        );
        a.set_row(
            2 * k + 1,
            &nalgebra::RowSVector::<f64, 8>::from_row_slice(&[0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]),
        );
        b[2 * k] = u;
        b[2 * k + 1] = v;
    }
    let h = a.lu().solve(&b)?;
    Some(Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0))
}

pub(crate) fn map(h: &Matrix3<f64>, x: f64, y: f64) -> Point2<f64> {
    let p = h * Vector3::new(x, y, 1.0);
    Point2::new(p.x / p.z, p.y / p.z)
}

/// Mean grey of a cell (3 × 3 samples inside it).
fn cell(gray: &[u8], w: u32, h: u32, hom: &Matrix3<f64>, r: f64, c: f64) -> Option<f64> {
    let mut sum = 0.0;
    for dy in [0.3, 0.5, 0.7] {
        for dx in [0.3, 0.5, 0.7] {
            sum += grey_at(gray, w, h, &map(hom, c + dx, r + dy))?;
        }
    }
    Some(sum / 9.0)
}

/// The code read with the corner order shifted by one (the grid's origin moved to the old corner 1): the new
/// bit (r', c') is the old bit (c', 3 − r').
fn rotate(code: u16) -> u16 {
    let mut out = 0u16;
    for r in 0..4 {
        for c in 0..4 {
            if code >> (r * 4 + c) & 1 == 1 {
                let (nr, nc) = (3 - c, r);
                out |= 1 << (nr * 4 + nc);
            }
        }
    }
    out
}

/// Reads a candidate quadrilateral; `None` when it is not a marker.
fn read(gray: &[u8], w: u32, h: u32, corners: [Point2<f64>; 4]) -> Option<MarkerDetection> {
    let hom = square_homography(&corners, CELLS as f64)?;
    let mut border = Vec::new();
    let mut inner = [0.0f64; 16];
    for r in 0..CELLS {
        for c in 0..CELLS {
            let v = cell(gray, w, h, &hom, r as f64, c as f64)?;
            if r == 0 || c == 0 || r == CELLS - 1 || c == CELLS - 1 {
                border.push(v);
            } else {
                inner[(r - 1) * 4 + (c - 1)] = v;
            }
        }
    }
    // The light surround: half a cell outside each side's middle cells.
    let mut surround = Vec::new();
    for k in 1..CELLS - 1 {
        let t = k as f64 + 0.5;
        for (x, y) in [(t, -0.5), (t, CELLS as f64 + 0.5), (-0.5, t), (CELLS as f64 + 0.5, t)] {
            surround.push(grey_at(gray, w, h, &map(&hom, x, y))?);
        }
    }
    let dark = border.iter().sum::<f64>() / border.len() as f64;
    let light = surround.iter().sum::<f64>() / surround.len() as f64;
    if light - dark < MIN_CONTRAST {
        return None;
    }
    let threshold = 0.5 * (dark + light);
    if border.iter().any(|&v| v > threshold) || surround.iter().any(|&v| v < threshold) {
        return None;
    }
    let mut code = 0u16;
    for (k, &v) in inner.iter().enumerate() {
        if v > threshold {
            code |= 1 << k;
        }
    }
    // A square nearly all dark or all light inside is a dark patch (a bag, a shadow), not a printed pattern.
    let white = code.count_ones();
    if white < MIN_PATTERN_BITS || 16 - white < MIN_PATTERN_BITS {
        return None;
    }
    // Canonical rotation: the smallest code; corners shifted to match.
    let (mut best, mut shift, mut c) = (code, 0usize, code);
    for s in 1..4 {
        c = rotate(c);
        if c < best {
            best = c;
            shift = s;
        }
    }
    let corners: [Point2<f64>; 4] = std::array::from_fn(|k| corners[(k + shift) % 4]);
    // The corners again from the square's outer edges, where the light is halfway between border and margin
    // (cornerSubPix places them on the dark side: the square 1.5 % small in 1600 × 1200 photos); the search
    // stays within the border cell. Kept as they are when the cells are too small for that, an edge is not
    // clean, or a corner would move by more than a correction of the blur's bias does.
    let cell_px = (0..4).map(|k| (corners[(k + 1) % 4] - corners[k]).norm()).fold(f64::INFINITY, f64::min)
        / CELLS as f64;
    let level = srgb_midpoint(dark, light);
    let refined = (cell_px >= MIN_REFINED_CELL_PX)
        .then(|| refine_edges(gray, w, h, &corners, level, Polarity::DarkInside, 0.8 * cell_px))
        .flatten()
        .and_then(|c| refine_edges(gray, w, h, &c, level, Polarity::DarkInside, 0.8 * cell_px))
        .filter(|c| c.iter().zip(&corners).all(|(a, b)| (a - b).norm() <= MAX_REFINE_SHIFT_PX));
    let corners = refined.unwrap_or(corners);
    Some(MarkerDetection { code: best, corners, cell_px })
}

/// A grey photo as an OpenCV image (copied).
///
/// # Errors
/// [`Error::OpenCv`] when OpenCV fails.
pub(crate) fn gray_mat(gray: &[u8], width: u32, height: u32) -> Result<Mat> {
    Mat::new_rows_cols_with_data(height as i32, width as i32, gray)
        .and_then(|m| m.try_clone())
        .map_err(Error::opencv("wrap image"))
}

/// OpenCV's adaptive threshold against the mean over a `block`-pixel window (made odd, at least 3), less
/// `offset`; `kind` is `THRESH_BINARY` or `THRESH_BINARY_INV`.
///
/// # Errors
/// [`Error::OpenCv`] when OpenCV fails.
pub(crate) fn local_threshold(image: &Mat, block: i32, offset: f64, kind: i32) -> Result<Mat> {
    let mut binary = Mat::default();
    opencv::imgproc::adaptive_threshold(
        image,
        &mut binary,
        255.0,
        opencv::imgproc::ADAPTIVE_THRESH_MEAN_C,
        kind,
        (block | 1).max(3),
        offset,
    )
    .map_err(Error::opencv("adaptiveThreshold"))?;
    Ok(binary)
}

/// Convex quadrilaterals traced in a binary image: OpenCV's contours (`mode`, e.g. `RETR_LIST`) simplified by
/// approxPolyDP to `epsilon` of their perimeter, corners in one winding for every photo (negative signed area
/// in image coordinates), each with its area (px²).
///
/// # Errors
/// [`Error::OpenCv`] when OpenCV fails.
pub(crate) fn convex_quads(binary: &Mat, mode: i32, epsilon: f64) -> Result<Vec<(Vec<Point2f>, f64)>> {
    let mut contours = Vector::<Vector<Point>>::new();
    opencv::imgproc::find_contours(
        binary,
        &mut contours,
        mode,
        opencv::imgproc::CHAIN_APPROX_SIMPLE,
        Point::new(0, 0),
    )
    .map_err(Error::opencv("findContours"))?;
    let mut out = Vec::new();
    for contour in contours.iter() {
        if contour.len() < 4 {
            continue;
        }
        let perimeter = opencv::imgproc::arc_length(&contour, true).map_err(Error::opencv("arcLength"))?;
        let mut quad = Vector::<Point>::new();
        opencv::imgproc::approx_poly_dp(&contour, &mut quad, epsilon * perimeter, true)
            .map_err(Error::opencv("approxPolyDP"))?;
        if quad.len() != 4
            || !opencv::imgproc::is_contour_convex(&quad).map_err(Error::opencv("isContourConvex"))?
        {
            continue;
        }
        let signed = opencv::imgproc::contour_area(&quad, true).map_err(Error::opencv("contourArea"))?;
        let mut pts: Vec<Point2f> = quad.iter().map(|p| Point2f::new(p.x as f32, p.y as f32)).collect();
        if signed > 0.0 {
            pts.reverse();
        }
        out.push((pts, signed.abs()));
    }
    Ok(out)
}

/// Finds markers in a grey photo.
///
/// # Errors
/// [`Error::OpenCv`] when OpenCV fails.
pub fn detect_markers(gray: &[u8], width: u32, height: u32) -> Result<Vec<MarkerDetection>> {
    let image = gray_mat(gray, width, height)?;
    // Local thresholds at two window sizes (a window much larger than the marker's cells sees the black
    // square as dark against its white margin; a smaller one separates markers that are small in the photo).
    let long = width.max(height) as i32;
    let mut quads = Vec::new();
    for block in [51, (long / 10) | 1] {
        let binary = local_threshold(&image, block, 10.0, opencv::imgproc::THRESH_BINARY_INV)?;
        quads.extend(convex_quads(&binary, opencv::imgproc::RETR_LIST, 0.03)?);
    }
    let mut out = Vec::new();
    for (pts, area) in quads {
        if area < MIN_AREA_PX {
            continue;
        }
        // The refinement window stays within a third of a cell, so that the pattern's own corners next to the
        // border do not pull the square's corners inwards.
        let shortest = (0..4)
            .map(|k| {
                let (a, b) = (pts[k], pts[(k + 1) % 4]);
                ((a.x - b.x).powi(2) + (a.y - b.y).powi(2)).sqrt()
            })
            .fold(f32::INFINITY, f32::min);
        let half_window = ((shortest / CELLS as f32) / 3.0).clamp(1.0, 5.0).round() as i32;
        let mut refined: Vector<Point2f> = pts.into_iter().collect();
        let criteria = TermCriteria::new(3, 30, 0.01).map_err(Error::opencv("TermCriteria"))?;
        opencv::imgproc::corner_sub_pix(
            &image,
            &mut refined,
            Size::new(half_window, half_window),
            Size::new(-1, -1),
            criteria,
        )
        .map_err(Error::opencv("cornerSubPix"))?;
        let c: Vec<Point2<f64>> = refined.iter().map(|p| Point2::new(p.x as f64, p.y as f64)).collect();
        if let Some(d) = read(gray, width, height, [c[0], c[1], c[2], c[3]]) {
            out.push(d);
        }
    }
    out.sort_by_key(|d| d.code);
    out.dedup_by(|a, b| a.code == b.code && (a.corners[0] - b.corners[0]).norm() < 3.0);
    Ok(out)
}

/// Finds the marker in the registered photos and measures it; `None` when no pattern is seen in two photos
/// and triangulates consistently.
///
/// # Errors
/// [`Error::OpenCv`] when OpenCV fails.
pub fn measure_marker(rec: &Reconstruction, photos: &[Photo], size_m: f64) -> Result<Option<MarkerScale>> {
    let mut seen: Vec<(usize, MarkerDetection)> = Vec::new();
    for (i, (image, photo)) in rec.images.iter().zip(photos).enumerate() {
        if image.is_registered() {
            for d in detect_markers(&photo.gray, photo.width, photo.height)? {
                seen.push((i, d));
            }
        }
    }
    let mut codes: Vec<u16> = seen.iter().map(|(_, d)| d.code).collect();
    codes.sort_unstable();
    codes.dedup();
    let mut best: Option<(MarkerScale, f64)> = None;
    for code in codes {
        let mut views: Vec<&(usize, MarkerDetection)> = seen.iter().filter(|(_, d)| d.code == code).collect();
        if views.len() < 2 {
            continue;
        }
        if views.iter().filter(|(_, d)| d.cell_px >= MIN_REFINED_CELL_PX).count() >= 2 {
            views.retain(|(_, d)| d.cell_px >= MIN_REFINED_CELL_PX);
        }
        let mut corners = Vec::new();
        for k in 0..4 {
            // Triangulate from every view, dropping the worst while any is off by more than the threshold.
            let mut used: Vec<&(usize, MarkerDetection)> = views.clone();
            let point = loop {
                let v: Vec<View> = used
                    .iter()
                    .filter_map(|(i, d)| {
                        let image = &rec.images[*i];
                        let normalised: Vector2<f64> = rec.cameras[image.camera].unproject(&d.corners[k]);
                        Some(View { cam_from_world: image.cam_from_world?, normalised })
                    })
                    .collect();
                let Some(x) = triangulate(&v) else { break None };
                let errors: Vec<f64> = used
                    .iter()
                    .map(|(i, d)| {
                        let image = &rec.images[*i];
                        image
                            .cam_from_world
                            .and_then(|pose| rec.cameras[image.camera].project(&(pose * x)))
                            .map_or(f64::INFINITY, |px| (px - d.corners[k]).norm())
                    })
                    .collect();
                let (worst, e) = errors
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1.total_cmp(b.1))
                    .map(|(i, e)| (i, *e))
                    .unwrap_or((0, 0.0));
                if e <= MAX_CORNER_ERROR_PX {
                    break Some(x);
                }
                if used.len() <= 2 {
                    break None;
                }
                used.remove(worst);
            };
            let Some(x) = point else { break };
            corners.push(x);
        }
        if corners.len() < 4 {
            continue;
        }
        let sides: Vec<f64> = (0..4).map(|k| (corners[(k + 1) % 4] - corners[k]).norm()).collect();
        let side = sides.iter().sum::<f64>() / 4.0;
        let sd = (sides.iter().map(|s| (s - side).powi(2)).sum::<f64>() / 3.0).sqrt();
        let m = MarkerScale {
            code,
            views: views.len(),
            side,
            scale: size_m / side,
            scale_rel_std: sd / side / 2.0,
        };
        // The pattern seen in the most photos; of two seen alike, the one measured larger in them.
        let cells = views.iter().map(|(_, d)| d.cell_px).sum::<f64>() / views.len() as f64;
        if best
            .as_ref()
            .is_none_or(|(b, b_cells)| m.views > b.views || (m.views == b.views && cells > *b_cells))
        {
            best = Some((m, cells));
        }
    }
    Ok(best.map(|(m, _)| m))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_quarter_turns_give_the_code_back() {
        for code in [0x1234u16, 0x8001, 0xFFFE, 0x0F0F] {
            let r = rotate(rotate(rotate(rotate(code))));
            assert_eq!(r, code);
            assert_ne!(rotate(0x0001), 0x0001);
        }
    }

    #[test]
    fn a_drawn_marker_is_found_with_its_corners_in_any_rotation() {
        // A 6-cell marker of 20 px cells on white at (100, 80), bits from a fixed code.
        let (w, h) = (320u32, 260u32);
        let code: u16 = 0b1011_0010_0110_1001;
        let draw_code = |code: u16, turns: usize| {
            let mut img = vec![230u8; (w * h) as usize];
            for y in 0..120 {
                for x in 0..120 {
                    let (r, c) = (y / 20, x / 20);
                    let mut white = false;
                    if (1..5).contains(&r) && (1..5).contains(&c) {
                        let (mut rr, mut cc) = (r - 1, c - 1);
                        for _ in 0..turns {
                            (rr, cc) = (cc, 3 - rr);
                        }
                        white = code >> (rr * 4 + cc) & 1 == 1;
                    }
                    img[((80 + y) * w + 100 + x) as usize] = if white { 230 } else { 20 };
                }
            }
            img
        };
        let draw = |turns: usize| draw_code(code, turns);
        let square = [(99.5, 79.5), (219.5, 79.5), (219.5, 199.5), (99.5, 199.5)];
        let mut codes = Vec::new();
        let mut first = Vec::new();
        for turns in 0..4 {
            let found = detect_markers(&draw(turns), w, h).unwrap();
            assert_eq!(found.len(), 1, "turn {turns}: {found:?}");
            let d = &found[0];
            for c in &d.corners {
                let near = [(99.5, 79.5), (219.5, 79.5), (219.5, 199.5), (99.5, 199.5)]
                    .iter()
                    .any(|(x, y)| (c.x - x).abs() < 1.0 && (c.y - y).abs() < 1.0);
                assert!(near, "corner {c} off the square");
            }
            codes.push(d.code);
            let index = square
                .iter()
                .position(|(x, y)| (d.corners[0].x - x).abs() < 1.0 && (d.corners[0].y - y).abs() < 1.0);
            first.push(index.expect("corner 0 on the square"));
        }
        assert!(codes.iter().all(|&c| c == codes[0]), "{codes:?}");
        // Each drawing turn rotates the pattern a quarter turn counter-clockwise on screen (top-left to
        // bottom-left): the pattern's own corner 0 must follow it.
        for (t, &i) in first.iter().enumerate() {
            assert_eq!(i, (first[0] + 4 - t) % 4, "turn {t}: corner 0 at {i}, {first:?}");
        }
        // A square dark all over inside, or with one light bit, is a dark patch: no marker.
        assert!(detect_markers(&draw_code(0, 0), w, h).unwrap().is_empty());
        assert!(detect_markers(&draw_code(1 << 5, 0), w, h).unwrap().is_empty());
    }
}
