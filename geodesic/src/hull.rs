//! Convex hulls of image points and their rasterisation.

/// The convex hull of points (Andrew's monotone chain), counter-clockwise in image coordinates, without
/// collinear points; fewer than three distinct points give what there is.
pub fn convex_hull(points: &[[f32; 2]]) -> Vec<[f32; 2]> {
    let mut p: Vec<[f32; 2]> =
        points.iter().copied().filter(|q| q[0].is_finite() && q[1].is_finite()).collect();
    p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross =
        |o: [f32; 2], a: [f32; 2], b: [f32; 2]| (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
    let mut hull: Vec<[f32; 2]> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f32; 2]>> =
            if pass == 0 { Box::new(p.iter()) } else { Box::new(p.iter().rev()) };
        for &q in iter {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0 {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop();
    }
    hull
}

/// Whether pixel centre `(u, v)` lies inside or on the convex polygon `hull` (counter-clockwise).
pub fn contains(hull: &[[f32; 2]], u: f32, v: f32) -> bool {
    if hull.len() < 3 {
        return false;
    }
    (0..hull.len()).all(|i| {
        let (a, b) = (hull[i], hull[(i + 1) % hull.len()]);
        (b[0] - a[0]) * (v - a[1]) - (b[1] - a[1]) * (u - a[0]) >= -1e-4
    })
}

/// The pixels of a `width × height` image inside the convex polygon, row-major.
pub fn rasterise(hull: &[[f32; 2]], width: u32, height: u32) -> Vec<bool> {
    let mut out = vec![false; (width * height) as usize];
    if hull.len() < 3 {
        return out;
    }
    let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
    for p in hull {
        for a in 0..2 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let u0 = lo[0].floor().max(0.0) as u32;
    let v0 = lo[1].floor().max(0.0) as u32;
    let u1 = (hi[0].ceil().max(0.0) as u32).min(width.saturating_sub(1));
    let v1 = (hi[1].ceil().max(0.0) as u32).min(height.saturating_sub(1));
    for v in v0..=v1 {
        for u in u0..=u1 {
            if contains(hull, u as f32, v as f32) {
                out[(v * width + u) as usize] = true;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hull_of_a_square_with_inner_points_is_its_corners() {
        let pts = [[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0], [2.0, 2.0], [1.0, 3.0], [2.0, 0.0]];
        let hull = convex_hull(&pts);
        assert_eq!(hull.len(), 4, "{hull:?}");
        let mask = rasterise(&hull, 8, 8);
        // 5 × 5 pixel centres lie in [0, 4]².
        assert_eq!(mask.iter().filter(|m| **m).count(), 25);
        assert!(mask[2 * 8 + 2] && !mask[5 * 8 + 5]);
    }

    #[test]
    fn degenerate_inputs_give_empty_masks() {
        assert!(rasterise(&convex_hull(&[[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]), 4, 4).iter().all(|m| !m));
        assert!(convex_hull(&[]).is_empty());
    }
}
