//! Finding light, even quadrilaterals in a photo (sheets of paper, cards) and placing their edges to a fraction
//! of a pixel.

use super::*;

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
/// Shortest side (px) of a quadrilateral whose corners are used: a sheet seen nearly edge-on is a sliver whose
/// width the blur decides.
const MIN_SIDE_PX: f64 = 10.0;

/// The outward unit normal of edge `k` (from corner k to k + 1).
pub(super) fn outward(quad: &Quad, k: usize) -> Vector2<f64> {
    let centre = (quad[0].coords + quad[1].coords + quad[2].coords + quad[3].coords) / 4.0;
    let along = quad[(k + 1) % 4] - quad[k];
    let n = Vector2::new(-along.y, along.x) / along.norm().max(f64::MIN_POSITIVE);
    if n.dot(&(quad[k].coords - centre)) < 0.0 { -n } else { n }
}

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

/// The 8-bit grey level halfway between two levels in light: photos store grey levels through the sRGB curve,
/// whose middle lies well below the light's middle, so an edge's crossing of the plain mean of two grey levels
/// sits on the dark side of the true edge and a light object looks larger than it is.
pub(super) fn srgb_midpoint(a: f64, b: f64) -> f64 {
    let linear = |g: f64| {
        let c = (g / 255.0).clamp(0.0, 1.0);
        if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) }
    };
    let m = 0.5 * (linear(a) + linear(b));
    let encoded = if m <= 0.003_130_8 { 12.92 * m } else { 1.055 * m.powf(1.0 / 2.4) - 0.055 };
    255.0 * encoded
}

/// Samples along each edge where the grey level crosses `level`.
const EDGE_SAMPLES: usize = 24;
/// How far across an edge (px, each way) the crossing is looked for: this share of the quadrilateral's extent
/// across the edge (so that the search never reaches the opposite edge), within the bounds below.
const EDGE_SEARCH_SHARE: f64 = 0.3;
/// Bounds of that distance (px): the corners found first may be a few pixels off on a large quadrilateral.
const EDGE_SEARCH_PX: (f64, f64) = (1.5, 8.0);

/// The corners as the intersections of lines fitted to each edge's sub-pixel crossings of `level` (the
/// quadrilateral's light inside against its darker surround): far more exact than a corner detector on a
/// shape a few pixels across, since every edge pools many crossings. `None` when an edge gives too few.
pub(super) fn refine_edges(gray: &[u8], w: u32, h: u32, quad: &Quad, level: f64) -> Option<Quad> {
    let mut lines = Vec::with_capacity(4);
    for k in 0..4 {
        let (a, b) = (quad[k], quad[(k + 1) % 4]);
        let along = b - a;
        if along.norm() < MIN_SIDE_PX {
            return None;
        }
        let normal = outward(quad, k);
        let across = (quad[(k + 3) % 4] - quad[k]).norm().min((quad[(k + 2) % 4] - quad[(k + 1) % 4]).norm());
        let search = (EDGE_SEARCH_SHARE * across).clamp(EDGE_SEARCH_PX.0, EDGE_SEARCH_PX.1);
        let mut points = Vec::with_capacity(EDGE_SAMPLES);
        for i in 0..EDGE_SAMPLES {
            // Away from the corners, where the other edge's blur mixes in.
            let t = 0.15 + 0.7 * (i as f64 + 0.5) / EDGE_SAMPLES as f64;
            let p = a + along * t;
            let steps = (2.0 * search / 0.1) as usize;
            let at = |j: usize| p + normal * (-search + 0.1 * j as f64);
            let mut previous = grey_at(gray, w, h, &at(0));
            for j in 1..=steps {
                let g = grey_at(gray, w, h, &at(j));
                if let (Some(g0), Some(g1)) = (previous, g)
                    && g0 >= level
                    && g1 < level
                {
                    let f = (g0 - level) / (g0 - g1);
                    points.push(at(j - 1) + normal * 0.1 * f);
                    break;
                }
                previous = g;
            }
        }
        if points.len() < EDGE_SAMPLES / 2 {
            return None;
        }
        // Total least squares: the line through the mean along the points' main direction.
        let n = points.len() as f64;
        let mean = points.iter().fold(Vector2::zeros(), |s, p| s + p.coords) / n;
        let cov = points.iter().fold(nalgebra::Matrix2::zeros(), |s, p| {
            let d = p.coords - mean;
            s + d * d.transpose()
        });
        let eig = cov.symmetric_eigen();
        let dir = if eig.eigenvalues[0] > eig.eigenvalues[1] {
            eig.eigenvectors.column(0)
        } else {
            eig.eigenvectors.column(1)
        };
        lines.push((Point2::from(mean), Vector2::new(dir[0], dir[1])));
    }
    let mut out = *quad;
    for k in 0..4 {
        // Corner k lies on the edges k − 1 and k.
        let (p, d) = lines[(k + 3) % 4];
        let (q, e) = lines[k];
        let det = d.x * (-e.y) - d.y * (-e.x);
        if det.abs() < 1e-6 {
            return None;
        }
        let r = q - p;
        let s = (r.x * (-e.y) - r.y * (-e.x)) / det;
        let corner = p + d * s;
        // A corner that moves by more than the search distance was not this quadrilateral's.
        if (corner - quad[k]).norm() > 2.0 * EDGE_SEARCH_PX.1 {
            return None;
        }
        out[k] = corner;
    }
    Some(out)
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
            if let Some(q) = refine_edges(gray, width, height, &q, level)
                .and_then(|q| refine_edges(gray, width, height, &q, level))
            {
                out.push(q);
            }
        }
    }
    Ok(out)
}
