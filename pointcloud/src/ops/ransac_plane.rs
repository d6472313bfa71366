//! RANSAC plane: the plane through the most points, refined by least squares on its inliers.

use nalgebra::{Point3, Unit, Vector3};

use super::normals::plane_fit;

/// A plane `normal · p = offset` found by [`ransac_plane`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneFit {
    /// Unit normal (sign arbitrary: orient it as the caller needs).
    pub normal: Vector3<f64>,
    /// Offset along the normal.
    pub offset: f64,
    /// Points within the threshold of the refined plane.
    pub inliers: usize,
}

/// SplitMix64: a seeded stream of indices.
fn next(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The plane through three random points (seeded) with the most points within `threshold`, over `iterations`
/// tries, then refined by least squares on those inliers; `None` for fewer than 3 points or only collinear
/// triples.
pub fn ransac_plane(
    points: &[Point3<f64>],
    threshold: f64,
    iterations: usize,
    seed: u64,
) -> Option<PlaneFit> {
    if points.len() < 3 {
        return None;
    }
    let (lo, hi) = points.iter().fold((points[0], points[0]), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    let scale2 = (hi - lo).norm_squared();
    let mut state = seed;
    let mut best: Option<(usize, Unit<Vector3<f64>>, f64)> = None;
    for _ in 0..iterations {
        let [a, b, c] = [0, 1, 2].map(|_| points[(next(&mut state) % points.len() as u64) as usize]);
        let n = (b - a).cross(&(c - a));
        if n.norm() < 1e-12 * scale2 {
            continue;
        }
        let n = Unit::new_normalize(n);
        let d = n.dot(&a.coords);
        let inliers = points.iter().filter(|p| (n.dot(&p.coords) - d).abs() <= threshold).count();
        if best.as_ref().is_none_or(|b| inliers > b.0) {
            best = Some((inliers, n, d));
        }
    }
    let (_, n, d) = best?;
    let (mut normal, mut offset) = (n.into_inner(), d);
    if let Some((m, centroid, _)) =
        plane_fit(points.iter().copied().filter(|p| (n.dot(&p.coords) - d).abs() <= threshold))
    {
        normal = m;
        offset = m.dot(&centroid.coords);
    }
    let inliers = points.iter().filter(|p| (normal.dot(&p.coords) - offset).abs() <= threshold).count();
    Some(PlaneFit { normal, offset, inliers })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_floor_under_clutter() {
        // 400 points on z = 0.5 x + 1 and 100 points scattered above it.
        let mut pts = Vec::new();
        for i in 0..400 {
            let (x, y) = ((i % 20) as f64 * 0.1, (i / 20) as f64 * 0.1);
            pts.push(Point3::new(x, y, 0.5 * x + 1.0));
        }
        for i in 0..100 {
            let (x, y) = ((i % 10) as f64 * 0.2, (i / 10) as f64 * 0.2);
            pts.push(Point3::new(x, y, 0.5 * x + 1.3 + 0.01 * i as f64));
        }
        let fit = ransac_plane(&pts, 1e-3, 200, 7).expect("plane");
        let expected = Vector3::new(-0.5, 0.0, 1.0).normalize();
        assert!(fit.normal.dot(&expected).abs() > 1.0 - 1e-9, "{fit:?}");
        assert!((fit.offset / fit.normal.dot(&expected) - 1.0 / 1.25f64.sqrt()).abs() < 1e-9);
        assert_eq!(fit.inliers, 400);
        assert!(ransac_plane(&pts[..2], 1e-3, 10, 1).is_none());
    }
}
