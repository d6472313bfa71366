//! Metric scale: a similarity (Umeyama's closed form inside RANSAC) that takes the reconstruction's camera
//! centres onto their GPS positions in the local East-North-Up frame, with the scale's uncertainty.
//!
//! Error model. A phone's GPS errs mostly by a bias shared by every fix of a capture that lasts a few minutes
//! (the satellites, the atmosphere and the multipath around one spot change slowly), plus a small noise from fix
//! to fix. The similarity's translation absorbs the shared bias, so only the per-photo noise moves the scale. Its
//! size is estimated from the alignment's residuals (3 per photo, 7 taken by the similarity), pooled with a
//! prior (`prior_noise_m` with the weight of `prior_dof` residuals; the EXIF `GPSHPositioningError` replaces
//! the prior where the photos carry it, an upper bound on the per-photo part since it counts the bias too).
//! Vertical noise is `vertical_noise_factor` times the horizontal one. The scale's relative standard deviation
//! is then first order in the residuals, `σ(log s)² = Σᵢ Σₐ σₐ² dᵢₐ² / (Σᵢ |dᵢ|²)²` with `dᵢ` the inlier
//! camera's GPS position about their mean, and never less than a bootstrap over the inlier cameras.

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng, rngs::StdRng};

use crate::error::{Error, Result};

/// `target = scale · rotation · source + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// Scale factor.
    pub scale: f64,
    /// Rotation and translation applied after scaling.
    pub isometry: Isometry3<f64>,
}

impl Similarity {
    /// Maps a point.
    pub fn apply(&self, p: &Point3<f64>) -> Point3<f64> {
        self.isometry * Point3::from(p.coords * self.scale)
    }
}

/// The least-squares similarity from `source` to `target` (Umeyama 1991); `None` for fewer than three
/// points or collinear ones.
pub fn umeyama(source: &[Point3<f64>], target: &[Point3<f64>]) -> Option<Similarity> {
    let n = source.len();
    if n < 3 || target.len() != n {
        return None;
    }
    let mean = |v: &[Point3<f64>]| v.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n as f64;
    let (ms, mt) = (mean(source), mean(target));
    let mut cov = Matrix3::zeros();
    let mut var = 0.0;
    for (s, t) in source.iter().zip(target) {
        let (ds, dt) = (s.coords - ms, t.coords - mt);
        cov += dt * ds.transpose();
        var += ds.norm_squared();
    }
    cov /= n as f64;
    var /= n as f64;
    if var <= f64::EPSILON {
        return None;
    }
    let svd = cov.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (u.determinant() * vt.determinant()) < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let sv = svd.singular_values;
    // Collinear sources leave the rotation about their line undetermined.
    if sv[1] <= 1e-9 * sv[0].max(f64::MIN_POSITIVE) {
        return None;
    }
    let r = u * d * vt;
    let scale = (sv[0] * d[(0, 0)] + sv[1] * d[(1, 1)] + sv[2] * d[(2, 2)]) / var;
    let rotation = UnitQuaternion::from_matrix(&r);
    let translation = mt - scale * (rotation * ms);
    (scale.is_finite() && scale > 0.0).then(|| Similarity {
        scale,
        isometry: Isometry3::from_parts(Translation3::from(translation), rotation),
    })
}

/// Options of the GPS alignment.
#[derive(Debug, Clone)]
pub struct GpsAlignOptions {
    /// Largest distance (m) between an aligned camera centre and its GPS position for an inlier.
    pub max_error_m: f64,
    /// RANSAC iterations.
    pub iterations: usize,
    /// Bootstrap resamples for the scale's uncertainty.
    pub bootstrap: usize,
    /// Seed of both.
    pub seed: u64,
    /// Prior per-photo GPS noise per horizontal axis (m), pooled with the residuals' estimate.
    pub prior_noise_m: f64,
    /// Weight of the prior, in residuals.
    pub prior_dof: f64,
    /// Vertical noise over horizontal noise (phones fix height worse than position).
    pub vertical_noise_factor: f64,
}

impl Default for GpsAlignOptions {
    fn default() -> Self {
        Self {
            max_error_m: 10.0,
            iterations: 500,
            bootstrap: 200,
            seed: 0x5ca1e,
            prior_noise_m: 1.5,
            prior_dof: 4.0,
            vertical_noise_factor: 1.5,
        }
    }
}

/// A fitted alignment.
#[derive(Debug, Clone)]
pub struct Alignment {
    /// The similarity.
    pub similarity: Similarity,
    /// Which correspondences fit.
    pub inliers: Vec<bool>,
    /// Root-mean-square distance of the inliers after alignment (m).
    pub rms_m: f64,
    /// Relative standard deviation of the scale (the error model above).
    pub scale_rel_std: f64,
    /// Per-photo GPS noise per horizontal axis (m): the residuals' estimate pooled with the prior.
    pub noise_m: f64,
}

/// Aligns `source` (reconstruction frame) onto `target` (metres) robustly.
///
/// # Errors
/// [`Error::Reconstruction`] with fewer than three correspondences or no consistent similarity.
pub fn align_robust(
    source: &[Point3<f64>],
    target: &[Point3<f64>],
    options: &GpsAlignOptions,
) -> Result<Alignment> {
    let n = source.len();
    if n < 3 || target.len() != n {
        return Err(Error::reconstruction(
            format!("{n} registered photos with GPS; a similarity needs 3"),
            "use photos with GPS in their EXIF, or place a marker of known size",
        ));
    }
    let mut rng = StdRng::seed_from_u64(options.seed);
    let residual = |s: &Similarity, i: usize| (s.apply(&source[i]) - target[i]).norm();
    let mut best: Option<(usize, f64, Vec<bool>)> = None;
    let all: Vec<usize> = (0..n).collect();
    let trial = |sample: &[usize], best: &mut Option<(usize, f64, Vec<bool>)>| {
        let s: Vec<_> = sample.iter().map(|&i| source[i]).collect();
        let t: Vec<_> = sample.iter().map(|&i| target[i]).collect();
        let Some(sim) = umeyama(&s, &t) else { return };
        let inliers: Vec<bool> = (0..n).map(|i| residual(&sim, i) <= options.max_error_m).collect();
        let count = inliers.iter().filter(|&&b| b).count();
        let sse: f64 = (0..n).filter(|&i| inliers[i]).map(|i| residual(&sim, i).powi(2)).sum();
        if best.as_ref().is_none_or(|(c, e, _)| count > *c || (count == *c && sse < *e)) {
            *best = Some((count, sse, inliers));
        }
    };
    trial(&all, &mut best);
    for _ in 0..options.iterations {
        let mut sample = [0usize; 3];
        for k in 0..3 {
            loop {
                let c = rng.random_range(0..n);
                if !sample[..k].contains(&c) {
                    sample[k] = c;
                    break;
                }
            }
        }
        trial(&sample, &mut best);
    }
    let Some((count, _, inliers)) = best.filter(|(c, _, _)| *c >= 3) else {
        return Err(Error::reconstruction(
            "the camera positions do not fit their GPS positions",
            "check that the photos come from one walk around one heap",
        ));
    };
    let idx: Vec<usize> = (0..n).filter(|&i| inliers[i]).collect();
    let pick = |v: &[Point3<f64>], ids: &[usize]| ids.iter().map(|&i| v[i]).collect::<Vec<_>>();
    let similarity = umeyama(&pick(source, &idx), &pick(target, &idx)).ok_or_else(|| {
        Error::reconstruction("degenerate camera layout for GPS alignment", "walk around the heap")
    })?;
    let rms_m = (idx.iter().map(|&i| residual(&similarity, i).powi(2)).sum::<f64>() / count as f64).sqrt();
    let mut log_scales = Vec::with_capacity(options.bootstrap);
    for _ in 0..options.bootstrap {
        let ids: Vec<usize> = (0..count).map(|_| idx[rng.random_range(0..count)]).collect();
        if let Some(s) = umeyama(&pick(source, &ids), &pick(target, &ids)) {
            log_scales.push(s.scale.ln());
        }
    }
    let bootstrap_rel_std = if log_scales.len() >= 2 {
        let m = log_scales.iter().sum::<f64>() / log_scales.len() as f64;
        (log_scales.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (log_scales.len() - 1) as f64).sqrt()
    } else {
        f64::INFINITY
    };
    let targets = pick(target, &idx);
    let noise_m = pooled_noise(&similarity, &pick(source, &idx), &targets, options);
    let scale_rel_std =
        first_order_rel_std(&targets, noise_m, options.vertical_noise_factor).max(bootstrap_rel_std);
    Ok(Alignment { similarity, inliers, rms_m, scale_rel_std, noise_m })
}

/// The per-photo horizontal noise (m): the residuals (vertical ones divided by the vertical factor) pooled with
/// the prior.
fn pooled_noise(
    similarity: &Similarity,
    source: &[Point3<f64>],
    target: &[Point3<f64>],
    options: &GpsAlignOptions,
) -> f64 {
    let f = options.vertical_noise_factor;
    let sse: f64 = source
        .iter()
        .zip(target)
        .map(|(s, t)| {
            let r = similarity.apply(s) - t;
            r.x * r.x + r.y * r.y + (r.z / f).powi(2)
        })
        .sum();
    let dof = (3 * source.len()) as f64 - 7.0;
    let prior = options.prior_dof.max(0.0);
    let weight = prior + dof.max(0.0);
    if weight <= 0.0 {
        return options.prior_noise_m;
    }
    ((prior * options.prior_noise_m.powi(2) + sse) / weight).sqrt()
}

/// First-order relative standard deviation of the scale for independent per-photo noise of `noise_m` per
/// horizontal axis (`vertical_factor` times that vertically) on the targets.
pub fn first_order_rel_std(targets: &[Point3<f64>], noise_m: f64, vertical_factor: f64) -> f64 {
    let n = targets.len().max(1) as f64;
    let mean = targets.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let (mut spread, mut var) = (0.0, 0.0);
    for t in targets {
        let d = t.coords - mean;
        spread += d.norm_squared();
        var += noise_m.powi(2) * (d.x * d.x + d.y * d.y + (vertical_factor * d.z).powi(2));
    }
    if spread <= f64::EPSILON { f64::INFINITY } else { var.sqrt() / spread }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth() -> Similarity {
        Similarity {
            scale: 2.5,
            isometry: Isometry3::from_parts(
                Translation3::new(10.0, -4.0, 1.0),
                UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
            ),
        }
    }

    fn ring(n: usize) -> Vec<Point3<f64>> {
        (0..n)
            .map(|i| {
                let a = i as f64 * 0.7;
                Point3::new(3.0 * a.cos(), 3.0 * a.sin(), 0.2 * (i % 3) as f64)
            })
            .collect()
    }

    #[test]
    fn exact_correspondences_give_the_similarity() {
        let src = ring(8);
        let t = truth();
        let dst: Vec<_> = src.iter().map(|p| t.apply(p)).collect();
        let s = umeyama(&src, &dst).unwrap();
        assert!((s.scale - 2.5).abs() < 1e-12);
        assert!(s.isometry.rotation.angle_to(&t.isometry.rotation) < 1e-12);
        assert!((s.isometry.translation.vector - t.isometry.translation.vector).norm() < 1e-10);
        let collinear: Vec<_> = (0..5).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        assert!(umeyama(&collinear, &collinear).is_none());
    }

    #[test]
    fn the_scale_spread_matches_the_error_model_and_a_shared_bias_does_not_move_the_scale() {
        use rand_distr::{Distribution, Normal};
        const NOISE_M: f64 = 0.5;
        const BIAS_M: f64 = 6.0;
        const TRIALS: usize = 300;
        // The predicted spread within this share of the observed one.
        const SPREAD_TOLERANCE: f64 = 0.2;
        let src = ring(12);
        let t = truth();
        let mut rng = StdRng::seed_from_u64(3);
        let h = Normal::new(0.0, NOISE_M).unwrap();
        let v = Normal::new(0.0, 1.5 * NOISE_M).unwrap();
        let bias = Normal::new(0.0, BIAS_M).unwrap();
        // The prior at the true noise: the residuals' estimate and the first-order spread are what is tested.
        let options = GpsAlignOptions { bootstrap: 20, prior_noise_m: NOISE_M, ..Default::default() };
        let (mut logs, mut predicted, mut noise) = (Vec::new(), 0.0, 0.0);
        for _ in 0..TRIALS {
            let b = Vector3::new(bias.sample(&mut rng), bias.sample(&mut rng), bias.sample(&mut rng));
            let dst: Vec<_> = src
                .iter()
                .map(|p| {
                    let e = Vector3::new(h.sample(&mut rng), h.sample(&mut rng), v.sample(&mut rng));
                    t.apply(p) + b + e
                })
                .collect();
            let a = align_robust(&src, &dst, &options).unwrap();
            logs.push((a.similarity.scale / 2.5).ln());
            predicted += a.scale_rel_std / TRIALS as f64;
            noise += a.noise_m / TRIALS as f64;
        }
        let mean = logs.iter().sum::<f64>() / TRIALS as f64;
        let observed = (logs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (TRIALS - 1) as f64).sqrt();
        assert!(mean.abs() < 3.0 * observed / (TRIALS as f64).sqrt(), "biased scale: {mean}");
        assert!(
            (predicted / observed - 1.0).abs() < SPREAD_TOLERANCE,
            "predicted {predicted}, observed {observed}"
        );
        assert!((noise / NOISE_M - 1.0).abs() < 0.1, "noise {noise}");
    }

    #[test]
    fn ransac_ignores_a_wild_gps_fix_and_reports_a_small_uncertainty() {
        let src = ring(10);
        let t = truth();
        let mut dst: Vec<_> = src.iter().map(|p| t.apply(p)).collect();
        dst[4] += Vector3::new(40.0, 0.0, 0.0);
        let exact = GpsAlignOptions { max_error_m: 1.0, prior_noise_m: 0.0, ..Default::default() };
        let a = align_robust(&src, &dst, &exact).unwrap();
        assert!(!a.inliers[4] && a.inliers.iter().filter(|&&b| b).count() == 9);
        assert!((a.similarity.scale - 2.5).abs() < 1e-9 && a.rms_m < 1e-9 && a.scale_rel_std < 1e-9);
    }
}
