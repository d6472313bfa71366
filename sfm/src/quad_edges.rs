//! Sub-pixel edges of a quadrilateral in a photo: each edge's crossings of a grey level, a line through them,
//! the corners where the lines meet. Used for the sheet and card search ([`crate::sheet`]) and the printed
//! marker ([`crate::marker`]): corner detectors place a blurred edge where the grey levels change fastest,
//! which under the sRGB curve lies on the dark side of where the light changes, so that a dark square looks
//! smaller and a light one larger than it is.

use nalgebra::{Point2, Vector2};

use crate::marker::grey_at;
use crate::sheet::Quad;

/// Shortest side (px) of a quadrilateral whose corners are used: a sheet seen nearly edge-on is a sliver whose
/// width the blur decides.
const MIN_SIDE_PX: f64 = 10.0;

/// The outward unit normal of edge `k` (from corner k to k + 1).
pub(crate) fn outward(quad: &Quad, k: usize) -> Vector2<f64> {
    let centre = (quad[0].coords + quad[1].coords + quad[2].coords + quad[3].coords) / 4.0;
    let along = quad[(k + 1) % 4] - quad[k];
    let n = Vector2::new(-along.y, along.x) / along.norm().max(f64::MIN_POSITIVE);
    if n.dot(&(quad[k].coords - centre)) < 0.0 { -n } else { n }
}

/// The 8-bit grey level halfway between two levels in light: photos store grey levels through the sRGB curve,
/// whose middle lies well below the light's middle, so an edge's crossing of the plain mean of two grey levels
/// sits on the dark side of the true edge and a light object looks larger than it is.
pub(crate) fn srgb_midpoint(a: f64, b: f64) -> f64 {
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
pub(crate) const EDGE_SEARCH_PX: (f64, f64) = (1.5, 8.0);

/// Which side of a quadrilateral's edges is the lighter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Polarity {
    /// A light object on darker ground (a sheet of paper, a card).
    LightInside,
    /// A dark object on lighter ground (the printed marker's black square on its white margin).
    DarkInside,
}

/// The corners as the intersections of lines fitted to each edge's sub-pixel crossings of `level` (from the
/// quadrilateral's inside to its surround, of the given polarity: the first such crossing met going outwards):
/// far more exact than a corner detector on a shape a few pixels across, since every edge pools many
/// crossings, and placed where the light is halfway when `level` is [`srgb_midpoint`]. Each edge is searched
/// across up to `max_search_px` each way (within [`EDGE_SEARCH_PX`] and a share of the quadrilateral's extent).
/// `None` when an edge gives too few crossings or a corner moves by more than twice the search.
pub(crate) fn refine_edges(
    gray: &[u8],
    w: u32,
    h: u32,
    quad: &Quad,
    level: f64,
    polarity: Polarity,
    max_search_px: f64,
) -> Option<Quad> {
    let cap = max_search_px.clamp(EDGE_SEARCH_PX.0, EDGE_SEARCH_PX.1);
    let mut lines = Vec::with_capacity(4);
    for k in 0..4 {
        let (a, b) = (quad[k], quad[(k + 1) % 4]);
        let along = b - a;
        if along.norm() < MIN_SIDE_PX {
            return None;
        }
        let normal = outward(quad, k);
        let across = (quad[(k + 3) % 4] - quad[k]).norm().min((quad[(k + 2) % 4] - quad[(k + 1) % 4]).norm());
        let search = (EDGE_SEARCH_SHARE * across).clamp(EDGE_SEARCH_PX.0, cap);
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
                let crosses = |g0: f64, g1: f64| match polarity {
                    Polarity::LightInside => g0 >= level && g1 < level,
                    Polarity::DarkInside => g0 < level && g1 >= level,
                };
                if let (Some(g0), Some(g1)) = (previous, g)
                    && crosses(g0, g1)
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
        if (corner - quad[k]).norm() > 2.0 * cap {
            return None;
        }
        out[k] = corner;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_edge_level_is_the_middle_in_light_not_in_grey_levels() {
        // 0 and 255: the light's middle, 0.5, encodes to 188 of 255.
        assert!((srgb_midpoint(0.0, 255.0) - 187.5).abs() < 0.6, "{}", srgb_midpoint(0.0, 255.0));
        assert!((srgb_midpoint(120.0, 120.0) - 120.0).abs() < 1e-9);
        assert!(srgb_midpoint(120.0, 231.0) > (120.0 + 231.0) / 2.0);
    }

    /// A dark square with corners (40, 30) and (100, 90) on white (pixel centres at integers), blurred over
    /// 3 px in light and stored through the sRGB curve, as a camera makes it.
    fn blurred_dark_square() -> (Vec<u8>, u32, u32) {
        let (w, h) = (140u32, 120u32);
        let to_linear = |g: f64| ((g / 255.0 + 0.055) / 1.055).powf(2.4);
        let (dark, light) = (to_linear(30.0), to_linear(230.0));
        // Coverage of a pixel's 3 × 3 neighbourhood by the square, sampled finely: a box blur in light.
        let inside = |x: f64, y: f64| (40.0..100.0).contains(&x) && (30.0..90.0).contains(&y);
        let gray = (0..w * h)
            .map(|i| {
                let (px, py) = ((i % w) as f64, (i / w) as f64);
                let mut cover = 0.0;
                for a in 0..30 {
                    for b in 0..30 {
                        let (x, y) = (px - 1.5 + (a as f64 + 0.5) / 10.0, py - 1.5 + (b as f64 + 0.5) / 10.0);
                        cover += f64::from(u8::from(inside(x, y)));
                    }
                }
                let l = light + (dark - light) * cover / 900.0;
                let e = 1.055 * l.powf(1.0 / 2.4) - 0.055;
                (255.0 * e).round() as u8
            })
            .collect();
        (gray, w, h)
    }

    #[test]
    fn a_blurred_dark_square_is_found_at_its_true_size_where_the_light_is_halfway() {
        let (gray, w, h) = blurred_dark_square();
        let truth = [
            Point2::new(40.0, 30.0),
            Point2::new(100.0, 30.0),
            Point2::new(100.0, 90.0),
            Point2::new(40.0, 90.0),
        ];
        let start = truth.map(|p| p + Vector2::new(1.2, -0.8));
        let level = srgb_midpoint(30.0, 230.0);
        let found = refine_edges(&gray, w, h, &start, level, Polarity::DarkInside, 8.0).unwrap();
        for (f, t) in found.iter().zip(&truth) {
            assert!((f - t).norm() < 0.05, "{f} for {t}");
        }
        // At the plain mean of the grey levels the square comes out smaller: the bias this avoids.
        let plain = refine_edges(&gray, w, h, &start, 130.0, Polarity::DarkInside, 8.0).unwrap();
        let side = (plain[1] - plain[0]).norm();
        assert!(side < 60.0 - 0.5, "{side}");
        // Sought as a light object, its edges are not found where the dark square's are.
        let light = refine_edges(&gray, w, h, &start, level, Polarity::LightInside, 8.0);
        assert!(light.is_none_or(|q| (q[0] - truth[0]).norm() > 1.0), "{light:?}");
    }
}
