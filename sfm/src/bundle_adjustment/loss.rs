//! Robust losses on the squared reprojection error `s = |r|²`, in the form ρ(s) that Ceres uses: the cost of
//! a residual is ½ ρ(s), and Gauss–Newton weights each residual by ρ'(s).

/// A robust loss with its scale `a` (px): errors below `a` count about quadratically, above less.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Loss {
    /// ρ(s) = s.
    Trivial,
    /// ρ(s) = s for s ≤ a², 2a√s − a² above.
    Huber(f64),
    /// ρ(s) = a² log(1 + s/a²).
    Cauchy(f64),
    /// ρ(s) = 2a² (√(1 + s/a²) − 1).
    SoftL1(f64),
}

impl Loss {
    /// ρ(s).
    pub fn rho(&self, s: f64) -> f64 {
        match *self {
            Self::Trivial => s,
            Self::Huber(a) => {
                if s <= a * a {
                    s
                } else {
                    2.0 * a * s.sqrt() - a * a
                }
            }
            Self::Cauchy(a) => a * a * (s / (a * a)).ln_1p(),
            Self::SoftL1(a) => 2.0 * a * a * ((1.0 + s / (a * a)).sqrt() - 1.0),
        }
    }

    /// ρ'(s), the weight of a residual in the Gauss–Newton step.
    pub fn weight(&self, s: f64) -> f64 {
        match *self {
            Self::Trivial => 1.0,
            Self::Huber(a) => {
                if s <= a * a {
                    1.0
                } else {
                    a / s.sqrt()
                }
            }
            Self::Cauchy(a) => 1.0 / (1.0 + s / (a * a)),
            Self::SoftL1(a) => 1.0 / (1.0 + s / (a * a)).sqrt(),
        }
    }

    /// Whether the scale is positive and finite.
    pub fn is_valid(&self) -> bool {
        match *self {
            Self::Trivial => true,
            Self::Huber(a) | Self::Cauchy(a) | Self::SoftL1(a) => a.is_finite() && a > 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_are_derivatives_and_small_errors_are_quadratic() {
        for loss in [Loss::Trivial, Loss::Huber(1.5), Loss::Cauchy(1.0), Loss::SoftL1(2.0)] {
            for s in [0.01, 0.5, 2.0, 9.0, 100.0] {
                let h = 1e-6 * s;
                let num = (loss.rho(s + h) - loss.rho(s - h)) / (2.0 * h);
                assert!((num - loss.weight(s)).abs() < 1e-6, "{loss:?} at {s}");
            }
            assert!((loss.rho(1e-6) - 1e-6).abs() < 1e-10, "{loss:?} is not quadratic near 0");
        }
        // Outliers weigh less under every robust loss.
        assert!(Loss::Cauchy(1.0).weight(100.0) < 0.01);
        assert!((Loss::Huber(1.0).weight(100.0) - 0.1).abs() < 1e-12);
    }
}
