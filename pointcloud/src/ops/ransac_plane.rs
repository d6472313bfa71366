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
    ransac_plane_near(points, threshold, iterations, seed, None)
}

/// A direction a plane's normal must stay near: within `max_angle_deg` of `axis` (either sign).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalNear {
    /// The direction (any length but zero).
    pub axis: Vector3<f64>,
    /// Largest angle between the normal and the axis (degrees).
    pub max_angle_deg: f64,
}

/// [`ransac_plane`] over the tries whose plane's normal lies near `near` (a ground plane whose normal is near
/// where the cameras' up points, so that a wall with more points on it is not taken for the ground); the same
/// tries and answer as [`ransac_plane`] when `near` is `None`. `None` also when no try meets the constraint; the
/// best try unrefined when its least-squares refinement does not.
pub fn ransac_plane_near(
    points: &[Point3<f64>],
    threshold: f64,
    iterations: usize,
    seed: u64,
    near: Option<&NormalNear>,
) -> Option<PlaneFit> {
    let cos_limit = near.map(|c| (c.axis.normalize(), c.max_angle_deg.to_radians().cos()));
    let accept = |n: &Vector3<f64>| cos_limit.is_none_or(|(axis, limit)| n.dot(&axis).abs() >= limit);
    if points.len() < 3 {
        return None;
    }
    let (lo, hi) = points.iter().fold((points[0], points[0]), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    let scale2 = (hi - lo).norm_squared();
    let mut state = seed;
    let mut best: Option<(usize, Unit<Vector3<f64>>, f64)> = None;
    // The coordinates by axis, so that a try's distances are computed four or eight at a time.
    let axes: [Vec<f64>; 3] = [0, 1, 2].map(|k| points.iter().map(|p| p[k]).collect());
    for _ in 0..iterations {
        let [a, b, c] = [0, 1, 2].map(|_| points[(next(&mut state) % points.len() as u64) as usize]);
        let n = (b - a).cross(&(c - a));
        if n.norm() < 1e-12 * scale2 {
            continue;
        }
        let n = Unit::new_normalize(n);
        if !accept(&n) {
            continue;
        }
        let d = n.dot(&a.coords);
        let to_beat = best.as_ref().map(|b| b.0);
        if let Some(inliers) = inliers_beating(&axes, &n, d, threshold, to_beat) {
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
    if !accept(&normal) {
        // The refinement tilted past the limit: the best try's plane as it was.
        (normal, offset) = (n.into_inner(), d);
    }
    let inliers = points.iter().filter(|p| (normal.dot(&p.coords) - offset).abs() <= threshold).count();
    Some(PlaneFit { normal, offset, inliers })
}

/// Points of `axes` (x, y, z by axis) within `threshold` of the plane `n · p = d`, when more than `to_beat`;
/// `None` as soon as the points left could no longer make more. Distances as `n.dot(p) − d`, the same bits.
fn inliers_beating(
    axes: &[Vec<f64>; 3],
    n: &Vector3<f64>,
    d: f64,
    threshold: f64,
    to_beat: Option<usize>,
) -> Option<usize> {
    const CHUNK: usize = 256;
    let [xs, ys, zs] = axes;
    let len = xs.len();
    let mut inliers = 0usize;
    for start in (0..len).step_by(CHUNK) {
        let end = (start + CHUNK).min(len);
        inliers += xs[start..end]
            .iter()
            .zip(&ys[start..end])
            .zip(&zs[start..end])
            .map(|((&x, &y), &z)| usize::from((n.x * x + n.y * y + n.z * z - d).abs() <= threshold))
            .sum::<usize>();
        if to_beat.is_some_and(|b| inliers + (len - end) <= b) {
            return None;
        }
    }
    (to_beat.is_none_or(|b| inliers > b)).then_some(inliers)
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

    #[test]
    fn a_normal_held_near_an_axis_finds_the_floor_beside_a_larger_wall() {
        // 300 points on the floor z = 0 and 600 on the wall x = 2 (from z = 0 up): the wall has more.
        let mut pts = Vec::new();
        for i in 0..300 {
            pts.push(Point3::new((i % 20) as f64 * 0.1, (i / 20) as f64 * 0.1, 0.0));
        }
        for i in 0..600 {
            pts.push(Point3::new(2.0, (i % 30) as f64 * 0.1, 0.05 + (i / 30) as f64 * 0.1));
        }
        let free = ransac_plane(&pts, 0.01, 300, 3).unwrap();
        assert!(free.normal.x.abs() > 0.999, "{free:?}");
        let near = NormalNear { axis: Vector3::new(0.1, 0.0, 1.0), max_angle_deg: 30.0 };
        let floor = ransac_plane_near(&pts, 0.01, 300, 3, Some(&near)).unwrap();
        assert!(floor.normal.z.abs() > 0.999 && floor.offset.abs() < 1e-9, "{floor:?}");
        assert_eq!(floor.inliers, 300);
        // Unconstrained, the same answer as the plain call; and no plane of the floor alone faces sideways.
        assert_eq!(ransac_plane_near(&pts, 0.01, 300, 3, None), Some(free));
        let sideways = NormalNear { axis: Vector3::x(), max_angle_deg: 30.0 };
        assert_eq!(ransac_plane_near(&pts[..300], 0.01, 300, 3, Some(&sideways)), None);
    }

    #[test]
    fn abandoning_tries_that_cannot_win_keeps_every_count() {
        use rand::rngs::StdRng;
        use rand::{Rng, SeedableRng};
        // A noisy tilted floor under clutter, 1,000 points (a count that is not a multiple of the chunk).
        let mut rng = StdRng::seed_from_u64(3);
        let pts: Vec<Point3<f64>> = (0..1_000)
            .map(|i| {
                let (x, y) = (rng.random::<f64>() * 2.0, rng.random::<f64>() * 2.0);
                let lift = if i % 3 == 0 { rng.random::<f64>() * 0.3 } else { rng.random::<f64>() * 2e-3 };
                Point3::new(x, y, 0.2 * x - 0.1 * y + 1.0 + lift)
            })
            .collect();
        let axes: [Vec<f64>; 3] = [0, 1, 2].map(|k| pts.iter().map(|p| p[k]).collect());
        for (k, &[a, b, c]) in [[0usize, 1, 2], [3, 9, 27], [5, 500, 999], [1, 3, 6]].iter().enumerate() {
            let n = Unit::new_normalize((pts[b] - pts[a]).cross(&(pts[c] - pts[a])));
            let d = n.dot(&pts[a].coords);
            let full = pts.iter().filter(|p| (n.dot(&p.coords) - d).abs() <= 1e-3).count();
            assert_eq!(inliers_beating(&axes, &n, d, 1e-3, None), Some(full), "try {k}");
            for beat in [0, full / 2, full.saturating_sub(1), full, full + 1, 1_000] {
                let expected = (full > beat).then_some(full);
                assert_eq!(inliers_beating(&axes, &n, d, 1e-3, Some(beat)), expected, "try {k}, {beat}");
            }
        }
    }
}
