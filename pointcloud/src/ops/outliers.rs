//! Statistical outlier removal (as PCL's `StatisticalOutlierRemoval` and Open3D's
//! `remove_statistical_outlier`): a point is kept when its mean distance to its k nearest neighbours is at most
//! the cloud-wide mean of that distance plus `std_ratio` standard deviations.

use nalgebra::Point3;
use rayon::prelude::*;

use crate::cloud::PointCloud;
use crate::error::{Error, Result};
use crate::ops::knn::KnnIndex;

/// Options of [`statistical_outlier_indices`]; defaults are Open3D's tutorial values.
#[derive(Debug, Clone, Copy)]
pub struct OutlierOptions {
    /// Neighbours per point.
    pub k: usize,
    /// Standard deviations above the mean distance beyond which a point is an outlier.
    pub std_ratio: f32,
}

impl Default for OutlierOptions {
    fn default() -> Self {
        Self { k: 20, std_ratio: 2.0 }
    }
}

/// Indices (ascending) of the points that are not statistical outliers.
///
/// # Errors
/// [`Error::Inconsistent`] for `k = 0`, a negative ratio or non-finite points.
pub fn statistical_outlier_indices(points: &[Point3<f32>], options: &OutlierOptions) -> Result<Vec<usize>> {
    if options.k == 0 || options.std_ratio.is_nan() || options.std_ratio < 0.0 {
        return Err(Error::inconsistent("outlier removal", "need k >= 1 and std_ratio >= 0"));
    }
    if points.len() <= options.k {
        return Ok((0..points.len()).collect());
    }
    let index = KnnIndex::new(points)?;
    let mean_dist: Vec<f64> = points
        .par_iter()
        .map(|p| {
            let nb = index.nearest(p, options.k + 1);
            nb.iter().skip(1).map(|n| (n.dist2 as f64).sqrt()).sum::<f64>() / options.k as f64
        })
        .collect();
    let n = mean_dist.len() as f64;
    let mu = mean_dist.iter().sum::<f64>() / n;
    let sigma = (mean_dist.iter().map(|d| (d - mu).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
    let limit = mu + options.std_ratio as f64 * sigma;
    Ok((0..points.len()).filter(|&i| mean_dist[i] <= limit).collect())
}

/// `cloud` without its statistical outliers.
///
/// # Errors
/// As [`statistical_outlier_indices`].
pub fn remove_statistical_outliers(cloud: &PointCloud, options: &OutlierOptions) -> Result<PointCloud> {
    cloud.validate()?;
    let keep = statistical_outlier_indices(&cloud.positions, options)?;
    Ok(cloud.select(&keep))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn removes_far_points_only() -> Result<()> {
        let mut pts: Vec<Point3<f32>> =
            (0..400).map(|i| Point3::new((i % 20) as f32 * 0.01, (i / 20) as f32 * 0.01, 1.0)).collect();
        pts.push(Point3::new(0.1, 0.1, 1.5));
        pts.push(Point3::new(-0.4, 0.0, 1.0));
        let keep = statistical_outlier_indices(&pts, &OutlierOptions::default())?;
        assert_eq!(keep, (0..400).collect::<Vec<_>>());
        Ok(())
    }
}
