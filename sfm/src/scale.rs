//! Metric scale: a similarity (Umeyama's closed form inside RANSAC) that takes the reconstruction's camera
//! centres onto their GPS positions in the local East-North-Up frame, with the scale's uncertainty by
//! bootstrap over the inlier cameras.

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
}

impl Default for GpsAlignOptions {
    fn default() -> Self {
        Self { max_error_m: 10.0, iterations: 500, bootstrap: 200, seed: 0x5ca1e }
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
    /// Relative standard deviation of the scale (bootstrap).
    pub scale_rel_std: f64,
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
    let scale_rel_std = if log_scales.len() >= 2 {
        let m = log_scales.iter().sum::<f64>() / log_scales.len() as f64;
        (log_scales.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (log_scales.len() - 1) as f64).sqrt()
    } else {
        f64::INFINITY
    };
    Ok(Alignment { similarity, inliers, rms_m, scale_rel_std })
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
    fn ransac_ignores_a_wild_gps_fix_and_reports_a_small_uncertainty() {
        let src = ring(10);
        let t = truth();
        let mut dst: Vec<_> = src.iter().map(|p| t.apply(p)).collect();
        dst[4] += Vector3::new(40.0, 0.0, 0.0);
        let a =
            align_robust(&src, &dst, &GpsAlignOptions { max_error_m: 1.0, ..Default::default() }).unwrap();
        assert!(!a.inliers[4] && a.inliers.iter().filter(|&&b| b).count() == 9);
        assert!((a.similarity.scale - 2.5).abs() < 1e-9 && a.rms_m < 1e-9 && a.scale_rel_std < 1e-9);
    }
}
