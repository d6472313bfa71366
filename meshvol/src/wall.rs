//! A wall the heap was dumped against: a vertical plane that a large share of the points standing on the ground
//! lie on. Tried as planes through two random points above the ground and the ground's normal (so every try is
//! exactly vertical), the one with the most points within the inlier distance kept when those points are
//! many, a large share of what stands on the ground, and span a wall's height. The heap ends at a wall: what
//! lies on it or behind it (away from the cameras) is not heap, and the side no photo saw is completed up to it
//! ([`crate::complete_heap`]).

use heapscan_pointcloud::nalgebra::{Point3, Vector3};
use heapscan_pointcloud::ops::plane_fit;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::ground::Plane;

/// Options of [`find_wall`].
#[derive(Debug, Clone, Copy)]
pub struct WallOptions {
    /// A point stands on the ground when it is higher than this many inlier distances above it.
    pub min_height_factor: f64,
    /// A point lies on the wall when it is within this many inlier distances of its plane.
    pub inlier_factor: f64,
    /// Fewest points on a wall.
    pub min_points: usize,
    /// Least share of the points standing on the ground that lie on a wall (a heap's flank cut by a vertical
    /// plane gives a thin band of a few per cent).
    pub min_share: f64,
    /// Least height the wall's points span (from their 5th to their 95th percentile above the ground), as a
    /// multiple of the inlier distance.
    pub min_span_factor: f64,
    /// Largest angle (degrees) between the refitted wall and the vertical.
    pub max_tilt_deg: f64,
    /// Points up to this many inlier distances behind the wall's face count as its noise (farther ones are
    /// something else seen past its end).
    pub max_thickness_factor: f64,
    /// RANSAC tries.
    pub iterations: usize,
    /// Seed of the tries.
    pub seed: u64,
}

impl Default for WallOptions {
    fn default() -> Self {
        Self {
            min_height_factor: 3.0,
            inlier_factor: 1.5,
            min_points: 200,
            min_share: 0.15,
            min_span_factor: 15.0,
            max_tilt_deg: 10.0,
            max_thickness_factor: 6.0,
            iterations: 400,
            seed: 11,
        }
    }
}

/// A wall found by [`find_wall`].
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Wall {
    /// Its face, the normal horizontal and pointing to the side the cameras are on: points with negative
    /// height above this plane lie behind the wall.
    pub plane: Plane,
    /// Points within the inlier distance of it.
    pub points: usize,
    /// Their share of the points standing on the ground.
    pub share: f64,
    /// Height its points span above the ground (5th to 95th percentile).
    pub height_span: f64,
    /// How far in front of its face points still belong to the wall: the 95th percentile of the points' depth
    /// behind it (dense stereo's noise on the wall), at least the inlier distance.
    pub inlier_distance: f64,
}

impl Wall {
    /// Whether `p` lies on the wall or behind it: within [`Self::inlier_distance`] of its face or past it.
    pub fn hides(&self, p: &Point3<f64>) -> bool {
        self.plane.height(p) < self.inlier_distance
    }
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Looks for a wall among `points` standing on `ground` (inlier distance `inlier`, as the ground was fitted
/// with); `viewpoint` (where the cameras are, e.g. their centroid) says which side is the wall's front. `None`
/// when no vertical plane holds enough of the points.
pub fn find_wall(
    points: &[Point3<f64>],
    ground: &Plane,
    viewpoint: &Point3<f64>,
    inlier: f64,
    options: &WallOptions,
) -> Option<Wall> {
    let up = Vector3::from(ground.normal);
    let standing: Vec<Point3<f64>> =
        points.iter().copied().filter(|p| ground.height(p) > options.min_height_factor * inlier).collect();
    if standing.len() < options.min_points.max(2) {
        return None;
    }
    let near = options.inlier_factor * inlier;
    let count =
        |n: &Vector3<f64>, d: f64| standing.iter().filter(|p| (n.dot(&p.coords) - d).abs() <= near).count();
    let mut rng = StdRng::seed_from_u64(options.seed);
    let mut best: Option<(usize, Vector3<f64>, f64)> = None;
    for _ in 0..options.iterations {
        let (a, b) =
            (standing[rng.random_range(0..standing.len())], standing[rng.random_range(0..standing.len())]);
        let n = (b - a).cross(&up);
        if n.norm() < 10.0 * near {
            // Two points closer than a few inlier distances along the ground fix no direction.
            continue;
        }
        let n = n.normalize();
        let d = n.dot(&a.coords);
        let k = count(&n, d);
        if best.is_none_or(|(bk, _, _)| k > bk) {
            best = Some((k, n, d));
        }
    }
    let (_, n, d) = best?;
    let on: Vec<Point3<f64>> =
        standing.iter().copied().filter(|p| (n.dot(&p.coords) - d).abs() <= near).collect();
    let (mut normal, centroid, _) = plane_fit(on.iter().copied())?;
    if normal.dot(&up).abs() > options.max_tilt_deg.to_radians().sin() {
        return None;
    }
    if normal.dot(&(viewpoint - centroid)) < 0.0 {
        normal = -normal;
    }
    let plane = Plane { normal: normal.into(), offset: normal.dot(&centroid.coords) };
    let on: Vec<&Point3<f64>> = standing.iter().filter(|p| plane.height(p).abs() <= near).collect();
    let share = on.len() as f64 / standing.len() as f64;
    let mut heights: Vec<f64> = on.iter().map(|p| ground.height(p)).collect();
    heights.sort_by(f64::total_cmp);
    if on.len() < options.min_points || share < options.min_share {
        return None;
    }
    let height_span = percentile(&heights, 0.95) - percentile(&heights, 0.05);
    if height_span < options.min_span_factor * inlier {
        return None;
    }
    // How thick dense stereo made the wall: nothing real lies just behind a wall (it hides what is there), so
    // the points there are its noise, and as many stray in front of it.
    let mut behind: Vec<f64> = standing
        .iter()
        .map(|p| -plane.height(p))
        .filter(|&d| d > 0.0 && d < options.max_thickness_factor * near)
        .collect();
    behind.sort_by(f64::total_cmp);
    let thickness = if behind.len() >= 20 { percentile(&behind, 0.95).max(near) } else { near };
    Some(Wall { plane, points: on.len(), share, height_span, inlier_distance: thickness })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat() -> Plane {
        Plane { normal: [0.0, 0.0, 1.0], offset: 0.0 }
    }

    /// A dome of radius 1.5 and height 1 at the origin, sampled every 4 cm, its part past y = −0.8 cut off.
    fn dome(cut: Option<f64>) -> Vec<Point3<f64>> {
        let mut pts = Vec::new();
        for i in -40..=40 {
            for j in -40..=40 {
                let (x, y) = (i as f64 * 0.04, j as f64 * 0.04);
                let r = (x * x + y * y).sqrt() / 1.5;
                if r < 1.0 && cut.is_none_or(|c| y > c) {
                    pts.push(Point3::new(x, y, 1.0 - r * r));
                }
            }
        }
        pts
    }

    /// A wall along y = −0.82, 2.4 high and 6 wide, sampled every 5 cm.
    fn wall() -> Vec<Point3<f64>> {
        (0..120)
            .flat_map(|i| {
                (0..48).map(move |k| Point3::new(-3.0 + i as f64 * 0.05, -0.82, 0.025 + k as f64 * 0.05))
            })
            .collect()
    }

    #[test]
    fn a_wall_behind_a_heap_is_found_facing_the_cameras() {
        let mut pts = dome(Some(-0.8));
        pts.extend(wall());
        let viewpoint = Point3::new(0.0, 5.0, 1.4);
        let w = find_wall(&pts, &flat(), &viewpoint, 0.01, &WallOptions::default()).expect("wall");
        assert!((w.plane.normal[1] - 1.0).abs() < 1e-6 && (w.plane.offset + 0.82).abs() < 1e-6, "{w:?}");
        // Every wall point but its lowest row (under the height that stands on the ground).
        assert_eq!(w.points, 120 * 47);
        assert!(w.height_span > 2.0, "{w:?}");
        // The heap stands in front of it; the wall's own points and what lies behind are hidden.
        assert!(w.hides(&Point3::new(0.0, -0.82, 1.0)) && w.hides(&Point3::new(0.0, -2.0, 0.1)));
        assert!(!w.hides(&Point3::new(0.0, -0.7, 0.5)));
        // Seen from the other side, the normal turns round.
        let behind = find_wall(&pts, &flat(), &Point3::new(0.0, -5.0, 1.4), 0.01, &WallOptions::default());
        assert!(behind.is_some_and(|b| (b.plane.normal[1] + 1.0).abs() < 1e-6));
    }

    #[test]
    fn a_heap_alone_or_a_low_kerb_is_no_wall() {
        let viewpoint = Point3::new(0.0, 5.0, 1.4);
        assert!(find_wall(&dome(None), &flat(), &viewpoint, 0.01, &WallOptions::default()).is_none());
        // A kerb 10 cm high along the same line: many points, but no wall's height.
        let mut pts = dome(None);
        pts.extend(
            wall()
                .into_iter()
                .filter(|p| p.z < 0.1)
                .flat_map(|p| (0..8).map(move |k| Point3::new(p.x + 0.006 * k as f64, p.y, p.z))),
        );
        assert!(find_wall(&pts, &flat(), &viewpoint, 0.01, &WallOptions::default()).is_none());
    }
}
