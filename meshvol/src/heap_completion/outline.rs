//! The heap's outline where its foot is hidden: an ellipse through the seen foot (algebraic least squares).

/// A conic that is an ellipse, as a centre and the quadratic form of `(p − centre)ᵀ Q (p − centre) = 1`, in grid
/// coordinates.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Ellipse {
    pub(crate) centre: (f64, f64),
    /// The quadratic form Q: its entries a, b, c of `a x² + b xy + c y²`.
    pub(crate) q: [f64; 3],
}

impl Ellipse {
    pub(crate) fn outside(&self, x: f64, y: f64, margin: f64) -> bool {
        self.radius(x, y) > 1.0 + margin
    }

    /// The elliptical radius of (x, y): 1 on the ellipse.
    pub(crate) fn radius(&self, x: f64, y: f64) -> f64 {
        let (dx, dy) = (x - self.centre.0, y - self.centre.1);
        (self.q[0] * dx * dx + self.q[1] * dx * dy + self.q[2] * dy * dy).max(0.0).sqrt()
    }

    pub(crate) fn semi_axes(&self) -> (f64, f64) {
        let [a, b, c] = self.q;
        let m = nalgebra::Matrix2::new(a, b / 2.0, b / 2.0, c);
        let e = m.symmetric_eigenvalues();
        let (l1, l2) = (e[0].max(e[1]), e[0].min(e[1]));
        (1.0 / l2.max(1e-300).sqrt(), 1.0 / l1.max(1e-300).sqrt())
    }
}

/// The ellipse through `points` by algebraic least squares (the conic with `f = −1` after centring on their
/// mean), `None` for fewer than 10 points or when the best conic is not an ellipse.
pub(crate) fn fit_ellipse(points: &[(f64, f64)]) -> Option<Ellipse> {
    if points.len() < 10 {
        return None;
    }
    let n = points.len() as f64;
    let (mx, my) = points.iter().fold((0.0, 0.0), |(a, b), p| (a + p.0 / n, b + p.1 / n));
    let scale = points.iter().map(|p| ((p.0 - mx).powi(2) + (p.1 - my).powi(2)).sqrt()).sum::<f64>() / n;
    if scale <= 0.0 {
        return None;
    }
    // a x² + b xy + c y² + d x + e y = 1 on centred, scaled coordinates.
    let mut ata = nalgebra::Matrix5::<f64>::zeros();
    let mut atb = nalgebra::Vector5::<f64>::zeros();
    for p in points {
        let (x, y) = ((p.0 - mx) / scale, (p.1 - my) / scale);
        let row = nalgebra::Vector5::new(x * x, x * y, y * y, x, y);
        ata += row * row.transpose();
        atb += row;
    }
    let [a, b, c, d, e]: [f64; 5] = ata.lu().solve(&atb)?.into();
    if b * b - 4.0 * a * c >= 0.0 || a <= 0.0 {
        return None;
    }
    // Centre where the gradient vanishes; then Q = [a b c] / (1 + value at the centre's offset).
    let det = 4.0 * a * c - b * b;
    let (cx, cy) = ((b * e - 2.0 * c * d) / det, (b * d - 2.0 * a * e) / det);
    // With p = centre + u the linear terms cancel: q(u) = 1 − q(centre) − l(centre) =: k.
    let k = 1.0 - (a * cx * cx + b * cx * cy + c * cy * cy) - (d * cx + e * cy);
    if k <= 0.0 {
        return None;
    }
    let s2 = scale * scale;
    Some(Ellipse { centre: (mx + cx * scale, my + cy * scale), q: [a / k / s2, b / k / s2, c / k / s2] })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_ellipse_is_recovered_from_part_of_its_outline() {
        // Centre (40, 30), semi-axes 20 and 10, rotated 30°; points over 220° of it.
        let (ca, sa) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        let pts: Vec<(f64, f64)> = (0..60)
            .map(|k| {
                let u = (220.0 * k as f64 / 59.0).to_radians();
                let (x, y) = (20.0 * u.cos(), 10.0 * u.sin());
                (40.0 + ca * x - sa * y, 30.0 + sa * x + ca * y)
            })
            .collect();
        let e = fit_ellipse(&pts).unwrap();
        assert!((e.centre.0 - 40.0).abs() < 1e-6 && (e.centre.1 - 30.0).abs() < 1e-6, "{e:?}");
        let (a, b) = e.semi_axes();
        assert!((a - 20.0).abs() < 1e-6 && (b - 10.0).abs() < 1e-6, "{a} {b}");
        assert!(
            !e.outside(40.0 + 19.0 * ca, 30.0 + 19.0 * sa, 0.0)
                && e.outside(40.0 + 21.0 * ca, 30.0 + 21.0 * sa, 0.0)
        );
        // A line is no ellipse.
        assert!(fit_ellipse(&(0..20).map(|k| (k as f64, 2.0 * k as f64)).collect::<Vec<_>>()).is_none());
    }
}
