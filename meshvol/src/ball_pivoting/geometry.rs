//! The ball's geometry: where a ball of radius ρ touching three points sits, and how far it turns about an edge.

use heapscan_pointcloud::nalgebra::Point3;

/// The centre of the ball of radius `rho` through `a`, `b`, `c` on the side of the triangle's normal
/// `(b - a) × (c - a)`, or `None` when the triangle is degenerate or its circumradius exceeds `rho`.
pub(crate) fn ball_centre(
    a: &Point3<f64>,
    b: &Point3<f64>,
    c: &Point3<f64>,
    rho: f64,
) -> Option<Point3<f64>> {
    let (ab, ac) = (b - a, c - a);
    let normal = ab.cross(&ac);
    let n2 = normal.norm_squared();
    let scale = ab.norm_squared().max(ac.norm_squared());
    if n2.is_nan() || n2 <= 1e-20 * scale * scale {
        return None;
    }
    // Circumcentre: a + (|ac|² (n × ab) + |ab|² (ac × n)) / (2 |n|²).
    let offset = (normal.cross(&ab) * ac.norm_squared() + ac.cross(&normal) * ab.norm_squared()) / (2.0 * n2);
    let circumcentre = a + offset;
    let h2 = rho * rho - offset.norm_squared();
    if h2 < 0.0 {
        return None;
    }
    Some(circumcentre + normal / n2.sqrt() * h2.sqrt())
}

/// A pseudo-angle in `[0, 4)` of the direction `(cos, sin)` (any positive scale): it grows with the angle in
/// `[0, 2π)` (a quarter turn is 1, half a turn 2), cheaper than `atan2` and enough to order turns.
pub(crate) fn turn(cos: f64, sin: f64) -> f64 {
    let l1 = sin.abs() + cos.abs();
    if l1 == 0.0 {
        return 0.0;
    }
    // The position on the diamond |x| + |y| = 1, counter-clockwise from (1, 0).
    if sin >= 0.0 { 1.0 - cos / l1 } else { 3.0 + cos / l1 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ball_sits_on_the_normal_side_at_the_right_height() {
        // An equilateral triangle of circumradius 1 in z = 0; a ball of radius √2 sits at height 1.
        let r = 1.0f64;
        let p = |t: f64| Point3::new(r * t.cos(), r * t.sin(), 0.0);
        let (a, b, c) = (p(0.0), p(2.0 * std::f64::consts::PI / 3.0), p(4.0 * std::f64::consts::PI / 3.0));
        let centre = ball_centre(&a, &b, &c, 2f64.sqrt()).expect("ball fits");
        assert!((centre - Point3::new(0.0, 0.0, 1.0)).norm() < 1e-12, "{centre}");
        let below = ball_centre(&a, &c, &b, 2f64.sqrt()).expect("ball fits");
        assert!((below - Point3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        assert!(ball_centre(&a, &b, &c, 0.99).is_none());
        assert!(ball_centre(&a, &a, &c, 2.0).is_none());
    }

    #[test]
    fn turns_grow_with_the_angle() {
        let at = |t: f64| turn(t.cos(), t.sin());
        assert!((at(std::f64::consts::FRAC_PI_2) - 1.0).abs() < 1e-12);
        assert!((at(std::f64::consts::PI) - 2.0).abs() < 1e-12);
        assert!((at(3.0 * std::f64::consts::FRAC_PI_2) - 3.0).abs() < 1e-12);
        let turns: Vec<f64> = (0..64).map(|i| at(f64::from(i) / 64.0 * std::f64::consts::TAU)).collect();
        assert!(turns[0].abs() < 1e-12 && turns.windows(2).all(|w| w[1] > w[0]), "{turns:?}");
    }
}
